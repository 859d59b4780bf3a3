//! From cost `[B, D, H, W]` to disparity `[B, 1, H, W]` in pixels (paper layers 23–28).

use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, softmax};
use burn::tensor::TensorData;

use stereodnn_core::Readout;

use stereodnn_core::network::{Activation, LayerKind};
use stereodnn_core::LayerTable;

use crate::layers::{conv2d_of, Gain};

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

/// Soft argmax over the planes within `radius_px` of the least-cost plane only ([`Readout::Peak`]):
/// `Σ_{|d−k|≤r} d · e^{c_k − c_d} / Σ_{|d−k|≤r} e^{c_k − c_d}`, `k = argmin_d cost`. Inference only: the
/// window moves with the argmin, which has no gradient.
///
/// # Shapes
/// - cost: `[B, D, H, W]` → `[B, 1, H, W]`
pub fn soft_argmax_peak(cost: Tensor<4>, radius_px: usize) -> Tensor<4> {
    let (planes, outside) = outside_peak_window(&cost, radius_px);
    let least = cost.clone().min_dim(1); // [B, 1, H, W]
    let weights = (least - cost).exp().mask_fill(outside, 0.0); // [B, D, H, W], 1 at the peak
    (weights.clone() * planes).sum_dim(1) / weights.sum_dim(1) // [B, 1, H, W]
}

/// The probability mass that `softmax(−cost)` puts within `readout`'s window of the least-cost
/// plane: the network's confidence in the disparity the readout gives (1 with [`Readout::Full`],
/// whose window is every plane). Inference only, like [`soft_argmax_peak`].
///
/// # Shapes
/// - cost: `[B, D, H, W]` → `[B, 1, H, W]`
pub fn peak_mass(cost: Tensor<4>, readout: Readout) -> Tensor<4> {
    let (_, outside) = outside_peak_window(&cost, readout.window_radius_px(cost.dims()[1]));
    softmax(cost.neg(), 1).mask_fill(outside, 0.0).sum_dim(1) // [B, 1, H, W]
}

/// The plane indices `[1, D, 1, 1]` and where each plane lies outside `radius_px` of its pixel's
/// least-cost plane, `[B, D, H, W]`.
fn outside_peak_window(cost: &Tensor<4>, radius_px: usize) -> (Tensor<4>, Tensor<4, Bool>) {
    let d = cost.dims()[1];
    let values: Vec<f32> = (0..d).map(|i| i as f32).collect();
    let planes = Tensor::<4>::from_data(TensorData::new(values, [1, d, 1, 1]), &cost.device());
    let peak = cost.clone().argmin(1).float(); // [B, 1, H, W]
                                               // Plane indices are small integers, exact in f32: |d − k| > r is exact.
    let outside = (planes.clone() - peak).abs().greater_elem(radius_px as f32); // [B, D, H, W]
    (planes, outside)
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
    /// A randomly initialized aggregator with the table's `aggregator` layers, for its D cost
    /// planes.
    pub fn new(table: &LayerTable, device: &Device) -> Self {
        let convs = table
            .aggregator
            .iter()
            .filter(|l| l.kind == LayerKind::Conv2d)
            .map(|l| {
                let gain = if l.activation == Activation::ScaledSigmoid { Gain::LOGITS } else { Gain::HE };
                conv2d_of(l, gain, device)
            })
            .collect();
        Self { convs, max_disp: table.max_disp.px() }
    }

    /// Disparity with the paper's readout (the one training uses).
    ///
    /// # Shapes
    /// - cost: `[B, D, H, W]` → disparity_px `[B, 1, H, W]`
    pub fn forward(&self, cost: Tensor<4>) -> Tensor<4> {
        self.forward_with(cost, Readout::Full)
    }

    /// Disparity with the soft-argmax `readout` (ignored by ML-argmax, which regresses it).
    ///
    /// # Shapes
    /// - cost: `[B, D, H, W]` → disparity_px `[B, 1, H, W]`
    pub fn forward_with(&self, cost: Tensor<4>, readout: Readout) -> Tensor<4> {
        let Some((last, hidden)) = self.convs.split_last() else {
            return match readout {
                Readout::Full => soft_argmax(cost),
                Readout::Peak { radius_px } => soft_argmax_peak(cost, radius_px),
            };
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
    use crate::config::{AggregatorKind, Preset};
    use stereodnn_core::{Architecture, MaxDisparity};

    fn aggregator(kind: AggregatorKind, max_disp: usize, device: &Device) -> Aggregator {
        let arch = Architecture { aggregator: kind, ..Preset::Tiny.architecture() };
        Aggregator::new(&arch.layers(MaxDisparity::new(max_disp, "test").unwrap()).unwrap(), device)
    }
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
    fn the_peak_readout_matches_naive() {
        let device = Device::flex();
        let (b, d, p) = (2, 9, 12);
        let cost = Tensor::<4>::random([b, d, 3, 4], Distribution::Normal(0.0, 2.0), &device);
        let c = cost.clone().into_data().try_into_vec_as::<f32>().unwrap();
        for radius in [0, 2, 9] {
            let got = soft_argmax_peak(cost.clone(), radius).into_data().try_into_vec_as::<f32>().unwrap();
            for i in 0..b {
                for q in 0..p {
                    let at = |k: usize| c[(i * d + k) * p + q] as f64;
                    let k = (1..d).fold(0, |k, j| if at(j) < at(k) { j } else { k });
                    let window = k.saturating_sub(radius)..=(k + radius).min(d - 1);
                    let z: f64 = window.clone().map(|j| (at(k) - at(j)).exp()).sum();
                    let want: f64 = window.map(|j| j as f64 * (at(k) - at(j)).exp() / z).sum();
                    let g = got[i * p + q] as f64;
                    assert!((g - want).abs() < 1e-4, "radius {radius}: {g} vs {want}");
                }
            }
        }
    }

    #[test]
    fn the_peak_readout_has_gradients_inside_its_window_only() {
        let device = Device::flex().autodiff();
        let mut c = vec![10.0f32; 16];
        c[5] = 0.0; // the peak
        for (d, v) in [(3, 1.0), (7, 2.0), (12, 0.5)] {
            c[d] = v;
        }
        let cost = Tensor::<4>::from_data(TensorData::new(c, [1, 16, 1, 1]), &device).require_grad();
        let grads = soft_argmax_peak(cost.clone(), 2).sum().backward();
        let g = cost.grad(&grads).unwrap().into_data().try_into_vec_as::<f32>().unwrap();
        for (d, v) in g.iter().enumerate() {
            if (3..=7).contains(&d) {
                assert!(v.abs() > 1e-6 || d == 5, "plane {d} in the window has no gradient");
            } else {
                assert_eq!(*v, 0.0, "plane {d} outside the window has gradient {v}");
            }
        }
    }

    #[test]
    fn the_readout_reaches_soft_argmax_and_not_ml_argmax() {
        let device = Device::flex();
        // Two modes, 60 % at plane 2 and 40 % at plane 12: the full readout lands between them.
        let mut c = vec![30.0f32; 16];
        c[2] = -(0.6f32).ln();
        c[12] = -(0.4f32).ln();
        let cost = Tensor::<4>::from_data(TensorData::new(c, [1, 16, 1, 1]), &device);
        let soft = aggregator(AggregatorKind::SoftArgmax, 16, &device);
        let full = soft.forward(cost.clone()).into_scalar::<f32>();
        let peak = soft.forward_with(cost.clone(), Readout::Peak { radius_px: 3 }).into_scalar::<f32>();
        assert!((full - 6.0).abs() < 1e-3 && (peak - 2.0).abs() < 1e-3, "full {full}, peak {peak}");
        let ml = aggregator(AggregatorKind::MlArgmax, 16, &device);
        let a = ml.forward(cost.clone()).into_scalar::<f32>();
        let b = ml.forward_with(cost, Readout::Peak { radius_px: 3 }).into_scalar::<f32>();
        assert_eq!(a, b);
    }

    #[test]
    fn ml_argmax_shape_and_range() {
        let device = Device::flex();
        let agg = aggregator(AggregatorKind::MlArgmax, 6, &device);
        assert_eq!(agg.convs.len(), 5);
        let cost = Tensor::<4>::random([2, 6, 5, 7], Distribution::Normal(0.0, 3.0), &device);
        let d = agg.forward(cost);
        assert_eq!(d.dims(), [2, 1, 5, 7]);
        let v = d.into_data().try_into_vec_as::<f32>().unwrap();
        assert!(v.iter().all(|x| x.is_finite() && (0.0..=6.0).contains(x)));
    }
}
