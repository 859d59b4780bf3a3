//! From cost `[B, D, H, W]` to disparity `[B, 1, H, W]` in pixels (paper layers 23–28).

use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, softmax};
use burn::tensor::TensorData;

use crate::config::AggregatorKind;
use crate::layers::{conv2d, Gain};

/// Soft argmax: `sum_d d · softmax(−cost)_d`, d = 0..D−1.
///
/// # Shapes
/// - cost: `[B, D, H, W]` → `[B, 1, H, W]`
pub fn soft_argmax(cost: Tensor<4>) -> Tensor<4> {
    let d = cost.dims()[1];
    let values: Vec<f32> = (0..d).map(|i| i as f32).collect();
    let disparities = Tensor::<4>::from_data(TensorData::new(values, [1, d, 1, 1]), &cost.device());
    let probs = softmax(cost.neg(), 1); // [B, D, H, W]
    (probs * disparities).sum_dim(1) // [B, 1, H, W]
}

/// The aggregator: no tensors for soft argmax; `aggregator.convs.{0..4}` for ML-argmax.
#[derive(Module, Debug)]
pub struct Aggregator {
    /// ML-argmax: 4 × conv 3×3 D→D (ELU), then conv 3×3 D→1. Empty for soft argmax.
    pub convs: Vec<Conv2d>,
    /// Maximum disparity D (the number of cost planes and the sigmoid's scale).
    pub max_disp: usize,
}

impl Aggregator {
    /// A randomly initialized aggregator for `max_disp` cost planes.
    pub fn new(kind: AggregatorKind, max_disp: usize, device: &Device) -> Self {
        let convs = match kind {
            AggregatorKind::SoftArgmax => Vec::new(),
            AggregatorKind::MlArgmax => (0..5)
                .map(|i| {
                    let (out, gain) = if i < 4 { (max_disp, Gain::HE) } else { (1, Gain::LOGITS) };
                    conv2d(max_disp, out, 3, 1, gain, device)
                })
                .collect(),
        };
        Self { convs, max_disp }
    }

    /// # Shapes
    /// - cost: `[B, D, H, W]` → disparity_px `[B, 1, H, W]`
    pub fn forward(&self, cost: Tensor<4>) -> Tensor<4> {
        let Some((last, hidden)) = self.convs.split_last() else {
            return soft_argmax(cost);
        };
        let mut x = cost;
        for conv in hidden {
            x = crate::train_ops::conv2d_module_elu(conv, x); // [B, D, H, W]
        }
        sigmoid(crate::train_ops::conv2d_module(last, x)).mul_scalar(self.max_disp as f32)
        // [B, 1, H, W]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn soft_argmax_matches_naive() {
        let device = Device::flex();
        let cost = Tensor::<4>::random([2, 5, 3, 4], Distribution::Normal(0.0, 2.0), &device);
        let c = cost.clone().into_data().try_into_vec_as::<f32>().unwrap();
        let got = soft_argmax(cost).into_data().try_into_vec_as::<f32>().unwrap();
        assert_eq!(got.len(), 2 * 3 * 4);
        for b in 0..2 {
            for p in 0..12 {
                let v: Vec<f64> = (0..5).map(|d| -c[(b * 5 + d) * 12 + p] as f64).collect();
                let m = v.iter().cloned().fold(f64::MIN, f64::max);
                let z: f64 = v.iter().map(|x| (x - m).exp()).sum();
                let want: f64 = v.iter().enumerate().map(|(d, x)| d as f64 * (x - m).exp() / z).sum();
                assert!((got[b * 12 + p] as f64 - want).abs() < 1e-5, "{} vs {want}", got[b * 12 + p]);
            }
        }
    }

    #[test]
    fn soft_argmax_of_a_sharp_minimum_is_its_index() {
        let device = Device::flex();
        let mut c = vec![50.0f32; 8];
        c[3] = 0.0;
        let cost = Tensor::<4>::from_data(TensorData::new(c, [1, 8, 1, 1]), &device);
        let d = soft_argmax(cost).into_scalar::<f32>();
        assert!((d - 3.0).abs() < 1e-4, "{d}");
    }

    #[test]
    fn ml_argmax_shape_and_range() {
        let device = Device::flex();
        let agg = Aggregator::new(AggregatorKind::MlArgmax, 6, &device);
        assert_eq!(agg.convs.len(), 5);
        let cost = Tensor::<4>::random([2, 6, 5, 7], Distribution::Normal(0.0, 3.0), &device);
        let d = agg.forward(cost);
        assert_eq!(d.dims(), [2, 1, 5, 7]);
        let v = d.into_data().try_into_vec_as::<f32>().unwrap();
        assert!(v.iter().all(|x| x.is_finite() && (0.0..=6.0).contains(x)));
    }
}
