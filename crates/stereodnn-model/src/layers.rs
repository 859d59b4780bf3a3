//! Layer constructors with the padding conventions of the network contract (docs/WEIGHTS.md).

use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{PaddingConfig2d, PaddingConfig3d};
use burn::prelude::*;

/// 2D conv, square kernel `k`, stride `stride`, symmetric padding `k / 2`, with bias.
pub(crate) fn conv2d(
    channels_in: usize,
    channels_out: usize,
    k: usize,
    stride: usize,
    device: &Device,
) -> Conv2d {
    let p = k / 2;
    Conv2dConfig::new([channels_in, channels_out], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .init(device)
}

/// 3D conv 3×3×3, padding 1, stride `stride` on all axes, with bias.
pub(crate) fn conv3d(channels_in: usize, channels_out: usize, stride: usize, device: &Device) -> Conv3d {
    Conv3dConfig::new([channels_in, channels_out], [3, 3, 3])
        .with_stride([stride; 3])
        .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
        .init(device)
}

/// 3D transposed conv 3×3×3, stride 2, padding 1, output padding 1 (exact 2×), with bias.
pub(crate) fn deconv3d(channels_in: usize, channels_out: usize, device: &Device) -> ConvTranspose3d {
    ConvTranspose3dConfig::new([channels_in, channels_out], [3, 3, 3])
        .with_stride([2; 3])
        .with_padding([1; 3])
        .with_padding_out([1; 3])
        .init(device)
}

/// ELU with α = 1: `x` for x > 0, `exp(x) − 1` otherwise.
///
/// In training on flex one fused op ([`crate::train_ops`]) whose backward keeps only the output. Elsewhere
/// `relu(x) + exp(min(x, 0)) − 1` rather than Burn's `activation::elu`, which evaluates `exp(x)`
/// everywhere: for x ≳ 88 that is infinite and its backward gives `0 · inf = NaN` (seen in
/// training after a few Adam steps).
pub fn elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if let Some(y) = crate::train_ops::elu(&x) {
        return y;
    }
    elu_composed(x)
}

/// The composed form of [`elu`], for backends without the fused op.
pub(crate) fn elu_composed<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let negative = x.clone().clamp_max(0.0).exp().sub_scalar(1.0);
    burn::tensor::activation::relu(x) + negative
}

/// Parameters of a 2D conv `k`×`k` (weights + bias).
pub(crate) fn conv2d_params(channels_in: usize, channels_out: usize, k: usize) -> usize {
    channels_in * channels_out * k * k + channels_out
}

/// Parameters of a 3D conv or deconv 3×3×3 (weights + bias).
pub(crate) fn conv3d_params(channels_in: usize, channels_out: usize) -> usize {
    channels_in * channels_out * 27 + channels_out
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn elu_values_and_finite_gradients() {
        let device = Device::flex().autodiff();
        let xs = vec![-30.0f32, -1.0, 0.0, 0.5, 100.0, 1000.0];
        let x = Tensor::<1>::from_data(TensorData::new(xs.clone(), [6]), &device).require_grad();
        let y = elu(x.clone());
        let got = y.clone().into_data().try_into_vec_as::<f32>().unwrap();
        for (g, v) in got.iter().zip(&xs) {
            let want = if *v > 0.0 { *v } else { v.exp() - 1.0 };
            assert!((g - want).abs() < 1e-6, "elu({v}) = {g}, want {want}");
        }
        let grads = y.sum().backward();
        let g = x.grad(&grads).unwrap().into_data().try_into_vec_as::<f32>().unwrap();
        for (g, v) in g.iter().zip(&xs) {
            let want = if *v > 0.0 { 1.0 } else { v.exp() };
            assert!((g - want).abs() < 1e-6, "elu'({v}) = {g}, want {want}");
        }
    }

    #[test]
    fn fused_elu_equals_the_composed_form() {
        use burn::tensor::Distribution;
        let device = Device::flex().autodiff();
        let x = Tensor::<3>::random([3, 17, 29], Distribution::Normal(0.0, 3.0), &device).require_grad();
        let probe = Tensor::<3>::random([3, 17, 29], Distribution::Normal(0.0, 1.0), &device);
        let fused = crate::train_ops::elu(&x).expect("flex takes the fused path");
        let composed = elu_composed(x.clone());
        let diff = (fused.clone() - composed.clone()).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-5, "forward differs by {diff}");
        let gf = x.grad(&(fused * probe.clone()).sum().backward()).expect("grad");
        let gc = x.grad(&(composed * probe).sum().backward()).expect("grad");
        let diff = (gf - gc).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-5, "gradient differs by {diff}");
    }
}
