//! Layer constructors with the padding conventions of the network contract (docs/WEIGHTS.md) and
//! the initialization the network trains from.
//!
//! Initialization: weights normal with std `gain · sqrt(2 / fan_in)` (He et al. 2015), biases zero.
//! Burn's default (PyTorch's: uniform, std `1 / sqrt(3 · fan_in)`) shrinks the signal's variance by
//! about 6× per ELU layer: through the ~13 layers of `tiny` the disparity at initialization hardly
//! depended on the images (0.005 px change when the right image was replaced by the left), and even
//! the correlation variant did not learn random-dot pairs in 300 steps, which it does in 200 with
//! this one. `fan_in` counts the taps that reach one output: for a stride-2
//! transposed conv 1/8 of the 27, on average.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{Initializer, PaddingConfig2d, PaddingConfig3d};
use burn::prelude::*;
use stereodnn_core::network::{Layer, LayerKind};

/// How large a layer's initial weights are, relative to He's `sqrt(2 / fan_in)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Gain(pub f64);

impl Gain {
    /// Layers followed by ELU.
    pub const HE: Gain = Gain(1.0);
    /// The second conv of a residual block: its output is added to the block's input, so a full-size
    /// branch would double the variance at each of the 8 blocks.
    pub const RESIDUAL: Gain = Gain(0.5);
    /// Layers with no activation after them: std `sqrt(1 / fan_in)` keeps the variance (He's
    /// factor 2 makes up for what a rectifier removes).
    pub const LINEAR: Gain = Gain(std::f64::consts::FRAC_1_SQRT_2);
    /// The layer that outputs the matching cost (the soft argmax's logits): small, so that the
    /// soft argmax starts far from one-hot (a saturated soft argmax has no gradient).
    pub const LOGITS: Gain = Gain(0.1);

    fn normal(self, fan_in: usize) -> Initializer {
        Initializer::Normal { mean: 0.0, std: self.0 * (2.0 / fan_in as f64).sqrt() }
    }
}

fn zero_bias(
    bias: Option<Param<Tensor<1>>>,
    channels_out: usize,
    device: &Device,
) -> Option<Param<Tensor<1>>> {
    bias.map(|_| Initializer::Zeros.init([channels_out], device))
}

/// 2D conv, square kernel `k`, stride `stride`, symmetric padding `k / 2`, with bias.
pub(crate) fn conv2d(
    channels_in: usize,
    channels_out: usize,
    k: usize,
    stride: usize,
    gain: Gain,
    device: &Device,
) -> Conv2d {
    conv2d_padded((channels_in, channels_out), k, stride, k / 2, gain, device)
}

/// The 2D conv of a table row ([`LayerKind::Conv2d`], or one conv of a
/// [`LayerKind::ResidualBlock`]): its channels, kernel, stride and padding.
pub(crate) fn conv2d_of(layer: &Layer, gain: Gain, device: &Device) -> Conv2d {
    let channels = (layer.channels_in, layer.channels_out);
    conv2d_padded(channels, layer.kernel, layer.stride, layer.padding, gain, device)
}

fn conv2d_padded(
    (channels_in, channels_out): (usize, usize),
    k: usize,
    stride: usize,
    p: usize,
    gain: Gain,
    device: &Device,
) -> Conv2d {
    let mut conv = Conv2dConfig::new([channels_in, channels_out], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_initializer(gain.normal(channels_in * k * k))
        .init(device);
    conv.bias = zero_bias(conv.bias, channels_out, device);
    conv
}

/// 3D conv 3×3×3, padding 1, stride `stride` on all axes, with bias.
#[cfg(test)]
pub(crate) fn conv3d(
    channels_in: usize,
    channels_out: usize,
    stride: usize,
    gain: Gain,
    device: &Device,
) -> Conv3d {
    conv3d_padded((channels_in, channels_out), 3, stride, 1, gain, device)
}

/// The 3D conv of a table row ([`LayerKind::Conv3d`]).
pub(crate) fn conv3d_of(layer: &Layer, gain: Gain, device: &Device) -> Conv3d {
    debug_assert_eq!(layer.kind, LayerKind::Conv3d, "{}", layer.name);
    let channels = (layer.channels_in, layer.channels_out);
    conv3d_padded(channels, layer.kernel, layer.stride, layer.padding, gain, device)
}

fn conv3d_padded(
    (channels_in, channels_out): (usize, usize),
    k: usize,
    stride: usize,
    p: usize,
    gain: Gain,
    device: &Device,
) -> Conv3d {
    let mut conv = Conv3dConfig::new([channels_in, channels_out], [k; 3])
        .with_stride([stride; 3])
        .with_padding(PaddingConfig3d::Explicit(p, p, p))
        .with_initializer(gain.normal(channels_in * k * k * k))
        .init(device);
    conv.bias = zero_bias(conv.bias, channels_out, device);
    conv
}

/// 3D transposed conv 3×3×3, stride 2, padding 1, output padding 1 (exact 2×), with bias.
#[cfg(test)]
pub(crate) fn deconv3d(
    channels_in: usize,
    channels_out: usize,
    gain: Gain,
    device: &Device,
) -> ConvTranspose3d {
    deconv3d_padded((channels_in, channels_out), 3, 2, 1, gain, device)
}

/// The transposed 3D conv of a table row ([`LayerKind::ConvTranspose3d`]).
pub(crate) fn deconv3d_of(layer: &Layer, gain: Gain, device: &Device) -> ConvTranspose3d {
    debug_assert_eq!(layer.kind, LayerKind::ConvTranspose3d, "{}", layer.name);
    let channels = (layer.channels_in, layer.channels_out);
    deconv3d_padded(channels, layer.kernel, layer.stride, layer.padding, gain, device)
}

fn deconv3d_padded(
    (channels_in, channels_out): (usize, usize),
    k: usize,
    stride: usize,
    p: usize,
    gain: Gain,
    device: &Device,
) -> ConvTranspose3d {
    // Each output voxel receives (k/stride)³ taps per input channel on average (27/8 for 3, 2).
    let fan_in = (channels_in * k * k * k).div_ceil(stride * stride * stride);
    // Output padding stride − 1 makes the output exactly `stride` times the input.
    let mut conv = ConvTranspose3dConfig::new([channels_in, channels_out], [k; 3])
        .with_stride([stride; 3])
        .with_padding([p; 3])
        .with_padding_out([stride - 1; 3])
        .with_initializer(gain.normal(fan_in))
        .init(device);
    conv.bias = zero_bias(conv.bias, channels_out, device);
    conv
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
