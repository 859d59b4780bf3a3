//! The whole network: padding, shared feature tower, cost volume per view, matching, upsampler,
//! aggregator, cropping.

use burn::prelude::*;
use burn::tensor::ops::PadMode;
use stereodnn_core::Readout;

use crate::aggregator::Aggregator;
use crate::bottleneck::Bottleneck;
use crate::config::{AggregatorKind, CostVolumeKind, StereoNetConfig};
use crate::cost_volume::{CostVolume, View};
use crate::error::ModelError;
use crate::features::{FeaturePair, FeatureTower};
use crate::fused::fused_concat_conv3d;
use crate::layers::elu;
use crate::upsampler::Upsampler;

/// Disparities in pixels at input resolution.
#[derive(Clone, Debug)]
pub struct StereoOutput {
    /// Left-view disparity, `[B, 1, H, W]`: left pixel x matches right pixel x − d.
    pub left_px: Tensor<4>,
    /// Right-view disparity, `[B, 1, H, W]`: right pixel x matches left pixel x + d. `None` for
    /// single-tower networks.
    pub right_px: Option<Tensor<4>>,
}

/// A stereo network of the paper. Build with [`StereoNetConfig::init`] or
/// [`crate::weights::load`]. Field names are the weight-name prefixes of docs/WEIGHTS.md.
#[derive(Module, Debug)]
pub struct StereoNet {
    /// Feature tower, shared by both images.
    pub features: FeatureTower,
    /// 3D encoder-decoder, shared by both views.
    pub matching: Bottleneck,
    /// Final deconvolution to full resolution.
    pub upsampler: Upsampler,
    /// Cost → disparity.
    pub aggregator: Aggregator,
    /// The structure (not stored as tensors).
    #[module(skip)]
    pub config: StereoNetConfig,
}

impl StereoNetConfig {
    /// A randomly initialized network on `device`.
    ///
    /// # Panics
    /// If the configuration is invalid (see [`StereoNetConfig::validate`]; use
    /// [`StereoNetConfig::try_init`] to get the error instead).
    pub fn init(&self, device: &Device) -> StereoNet {
        match self.try_init(device) {
            Ok(net) => net,
            Err(err) => panic!("StereoNetConfig::init: {err}"),
        }
    }

    /// A randomly initialized network on `device`, or why the configuration is invalid.
    pub fn try_init(&self, device: &Device) -> Result<StereoNet, ModelError> {
        let table = self.layer_table()?;
        Ok(StereoNet {
            features: FeatureTower::new(&table.features, device),
            matching: Bottleneck::new(&table, self.volume_scale(), device),
            upsampler: Upsampler::new(&table.upsampler, device),
            aggregator: Aggregator::new(&table, device),
            config: self.clone(),
        })
    }
}

/// `x` `[N, C, Hp, Wp]` cut to its top-left `[N, C, h, w]` (the size before padding).
fn crop_to(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    let [n, c, hp, wp] = x.dims();
    if (hp, wp) == (h, w) {
        x
    } else {
        x.slice([0..n, 0..c, 0..h, 0..w])
    }
}

impl StereoNet {
    /// The network's structure.
    pub fn config(&self) -> &StereoNetConfig {
        &self.config
    }

    /// This network with every weight taken from `warm`, a network of the same structure but for
    /// its cost volume, except the first 3D conv, which reads the volume and keeps its own weights.
    ///
    /// The concat presets do not learn to match from random weights on the budgets we train with
    /// (random-dot pairs: none in 4600 steps, here and in an independent PyTorch copy), while the
    /// same network with a correlation volume learns within a few hundred steps; starting the concat
    /// network from the correlation network's features and 3D stack, it matches within ~200 more.
    pub fn warm_started_from(mut self, warm: StereoNet) -> Result<StereoNet, ModelError> {
        let (a, b) = (&self.config, &warm.config);
        if a.preset != b.preset
            || a.max_disp != b.max_disp
            || a.widths != b.widths
            || a.features != b.features
        {
            return Err(ModelError::InvalidInput {
                reason: format!(
                    "a {} network with D = {} cannot start from a {} network with D = {}",
                    a.preset, a.max_disp, b.preset, b.max_disp
                ),
            });
        }
        let first = self.matching.first_conv().clone();
        self.features = warm.features;
        self.upsampler = warm.upsampler;
        self.aggregator = warm.aggregator;
        self.matching = warm.matching;
        *self.matching.first_conv_mut() = first;
        Ok(self)
    }

    /// This concat network with its first 3D conv turned into a feature difference: each output
    /// channel weighs the reference half of the volume by `G` and the other half by `−G` on the
    /// centre disparity plane of its kernel (0 on the other two), `G` being the reference half of
    /// its current centre plane. The layer then responds to `f_ref − f_other(d)`, which vanishes
    /// where the features match, from the first step on.
    ///
    /// Why: after [`Self::warm_started_from`], a fresh first conv feeds the trained 3D stack a
    /// signal with no matching in it, and the concat network may settle on the image-independent
    /// mean disparity before it learns to match: on our random dots it did in every run of
    /// one trial (tiny and small, three seeds, both kernels), while the same stage had taken off
    /// before the warm start was added.
    ///
    /// # Shapes
    /// - first conv weight `[C_out, 2F, 3, 3, 3]` → the same shape
    ///
    /// # Errors
    /// [`ModelError::InvalidInput`] for a correlation network (its volume has one channel).
    pub fn with_difference_first_conv(mut self) -> Result<StereoNet, ModelError> {
        if self.config.cost_volume != CostVolumeKind::Concat {
            return Err(ModelError::InvalidInput {
                reason: format!(
                    "a difference first conv needs a concat volume; this {} network has a {} volume",
                    self.config.preset,
                    self.config.cost_volume.name()
                ),
            });
        }
        let f = self.config.volume_channels() / 2;
        let conv = self.matching.first_conv_mut();
        conv.weight = conv.weight.clone().map(|w| {
            // A fresh leaf, tracked as the old one was (training) or not (inference devices).
            let tracked = w.is_require_grad();
            let centre = w.clone().narrow(1, 0, f).narrow(2, 1, 1);
            let zero = centre.zeros_like();
            let reference = Tensor::cat(vec![zero.clone(), centre, zero], 2);
            Tensor::cat(vec![reference.clone(), reference.neg()], 1).detach().set_require_grad(tracked)
        });
        Ok(self)
    }

    /// Switches the fused first layer on or off (the result is the same up to float rounding).
    pub fn with_fused_first_layer(mut self, fused: bool) -> Self {
        self.config.fused_first_layer = fused;
        self
    }

    /// The same network (same weights) run at maximum disparity `max_disp`: the cost volume gets
    /// `max_disp / 2` planes (padded as the stages need) and the aggregator D values.
    ///
    /// Soft-argmax networks have no weight that depends on D, so any even D ≥ 2 works and the
    /// weights file stays the same apart from its `stereodnn.max_disp` metadata. ML-argmax
    /// networks (aggregator weights `[D, D, 3, 3]`) only accept their own D.
    ///
    /// # Errors
    /// [`ModelError::InvalidMaxDisp`] if `max_disp` is odd or < 2; [`ModelError::FixedMaxDisp`]
    /// for an ML-argmax network asked for another D.
    pub fn with_max_disp(mut self, max_disp: usize) -> Result<StereoNet, ModelError> {
        let mut config = self.config.clone();
        config.max_disp = max_disp;
        config.validate()?;
        if max_disp != self.config.max_disp && self.config.aggregator != AggregatorKind::SoftArgmax {
            return Err(ModelError::FixedMaxDisp {
                preset: self.config.preset.to_string(),
                current: self.config.max_disp,
                requested: max_disp,
            });
        }
        self.config = config;
        self.aggregator.max_disp = max_disp;
        Ok(self)
    }

    /// Checks that `left` and `right` are a usable pair: `[B, 3, H, W]`, same shape, B, H, W ≥ 1.
    pub fn check_inputs(&self, left: &Tensor<4>, right: &Tensor<4>) -> Result<(), ModelError> {
        let (l, r) = (left.dims(), right.dims());
        if l != r {
            return Err(ModelError::InvalidInput {
                reason: format!("left image {l:?} and right image {r:?} differ in shape"),
            });
        }
        if l[1] != 3 || l[0] == 0 || l[2] == 0 || l[3] == 0 {
            return Err(ModelError::InvalidInput {
                reason: format!("images must be [B, 3, H, W] with B, H, W >= 1, got {l:?}"),
            });
        }
        Ok(())
    }

    /// Left and, for twin networks, right disparity.
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]`, RGB in [0, 1] → disparities `[B, 1, H, W]` in pixels
    ///
    /// # Panics
    /// If the inputs fail [`StereoNet::check_inputs`] (use [`StereoNet::try_forward`]).
    pub fn forward(&self, left: Tensor<4>, right: Tensor<4>) -> StereoOutput {
        match self.try_forward(left, right) {
            Ok(out) => out,
            Err(err) => panic!("StereoNet::forward: {err}"),
        }
    }

    /// [`StereoNet::forward`], with invalid inputs reported as an error.
    pub fn try_forward(&self, left: Tensor<4>, right: Tensor<4>) -> Result<StereoOutput, ModelError> {
        self.try_forward_with(left, right, Readout::Full)
    }

    /// [`StereoNet::try_forward`] with another soft-argmax readout (its gradients reach only the
    /// cost planes inside the window).
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]` → disparities `[B, 1, H, W]` in pixels
    pub fn try_forward_with(
        &self,
        left: Tensor<4>,
        right: Tensor<4>,
        readout: Readout,
    ) -> Result<StereoOutput, ModelError> {
        let views: &[View] = if self.config.twin { &[View::Left, View::Right] } else { &[View::Left] };
        let mut disp = self.disparities(left, right, views, readout)?;
        let right_px = if self.config.twin { disp.pop() } else { None };
        let left_px = disp.remove(0);
        Ok(StereoOutput { left_px, right_px })
    }

    /// Left disparity only (one matching tower: about half the cost of a twin forward).
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]` → `[B, 1, H, W]`
    ///
    /// # Panics
    /// If the inputs fail [`StereoNet::check_inputs`] (use [`StereoNet::try_infer_left`]).
    pub fn infer_left(&self, left: Tensor<4>, right: Tensor<4>) -> Tensor<4> {
        match self.try_infer_left(left, right) {
            Ok(out) => out,
            Err(err) => panic!("StereoNet::infer_left: {err}"),
        }
    }

    /// [`StereoNet::infer_left`], with invalid inputs reported as an error.
    pub fn try_infer_left(&self, left: Tensor<4>, right: Tensor<4>) -> Result<Tensor<4>, ModelError> {
        self.try_infer_left_with(left, right, Readout::Full)
    }

    /// [`StereoNet::try_infer_left`] with another soft-argmax readout (inference only).
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]` → `[B, 1, H, W]`
    pub fn try_infer_left_with(
        &self,
        left: Tensor<4>,
        right: Tensor<4>,
        readout: Readout,
    ) -> Result<Tensor<4>, ModelError> {
        self.try_infer_view_with(left, right, View::Left, readout)
    }

    /// The disparity of one view only (one matching tower), with a soft-argmax readout (inference
    /// only). The right view is computed for any preset; single-tower networks were not trained for it.
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]` → `[B, 1, H, W]`
    pub fn try_infer_view_with(
        &self,
        left: Tensor<4>,
        right: Tensor<4>,
        view: View,
        readout: Readout,
    ) -> Result<Tensor<4>, ModelError> {
        Ok(self.disparities(left, right, &[view], readout)?.remove(0))
    }

    /// [`StereoNet::try_infer_view_with`] and the network's confidence per pixel: the softmax mass
    /// in the readout's window ([`crate::aggregator::peak_mass`]); `None` for ML-argmax networks.
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]` → disparity `[B, 1, H, W]`, confidence `[B, 1, H, W]`
    pub fn try_infer_view_with_confidence(
        &self,
        left: Tensor<4>,
        right: Tensor<4>,
        view: View,
        readout: Readout,
    ) -> Result<(Tensor<4>, Option<Tensor<4>>), ModelError> {
        let [_, _, h, w] = left.dims();
        let cost = self.costs(left, right, &[view])?; // [B, D, Hp, Wp]
        let crop = |x| crop_to(x, h, w);
        let confidence = match self.config.aggregator {
            AggregatorKind::MlArgmax => None,
            AggregatorKind::SoftArgmax => Some(crop(crate::aggregator::peak_mass(cost.clone(), readout))),
        };
        Ok((crop(self.aggregator.forward_with(cost, readout)), confidence))
    }

    /// Disparity of each requested view, `[B, 1, H, W]` each; the views go through the matching
    /// network as one batch.
    fn disparities(
        &self,
        left: Tensor<4>,
        right: Tensor<4>,
        views: &[View],
        readout: Readout,
    ) -> Result<Vec<Tensor<4>>, ModelError> {
        let [b, _, h, w] = left.dims();
        let cost = self.costs(left, right, views)?;
        let disp = crop_to(self.aggregator.forward_with(cost, readout), h, w); // [V·B, 1, H, W]
        Ok((0..views.len()).map(|v| disp.clone().narrow(0, v * b, b)).collect())
    }

    /// The upsampled cost of each requested view, `[V·B, D, Hp, Wp]` (padded size), views in order.
    fn costs(&self, left: Tensor<4>, right: Tensor<4>, views: &[View]) -> Result<Tensor<4>, ModelError> {
        self.check_inputs(&left, &right)?;
        let [_, _, h, w] = left.dims();
        let (hp, wp) = self.config.padded_size(h, w);
        let pad = |x: Tensor<4>| {
            if (hp, wp) == (h, w) {
                x
            } else {
                x.pad([(0, hp - h), (0, wp - w)], PadMode::Edge) // [B, 3, Hp, Wp]
            }
        };
        let features = self.features.forward_pair(pad(left), pad(right)); // [B, F, Hp/2, Wp/2] x2
        let planes = self.config.volume_planes();
        let first: Vec<Tensor<5>> =
            views.iter().map(|&view| self.first_layer(&features, view, planes)).collect();
        let x = self.matching.forward_after_first(Tensor::cat(first, 0)); // [V·B, w_0, P, h, w]
        Ok(self.upsampler.forward(x).narrow(1, 0, self.config.max_disp)) // [V·B, D, Hp, Wp]
    }

    /// The first 3D conv + ELU of the matching network for one view, fused for concat volumes.
    ///
    /// # Shapes
    /// - features: `[B, F, h, w]` each → `[B, w_0, P, h, w]`
    pub fn first_layer(&self, features: &FeaturePair, view: View, planes: usize) -> Tensor<5> {
        let conv = self.matching.first_conv();
        let pre = if self.config.fused_first_layer && self.config.cost_volume == CostVolumeKind::Concat {
            fused_concat_conv3d(features, view, conv, planes)
        } else {
            conv.forward(CostVolume::build(features, self.config.cost_volume, view, planes).tensor)
        };
        elu(pre)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use burn::module::Module;
    use burn::tensor::Distribution;
    use std::time::Instant;

    fn max_abs_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    fn all_finite(t: &Tensor<4>) -> bool {
        t.clone().into_data().try_into_vec_as::<f32>().unwrap().iter().all(|v| v.is_finite())
    }

    #[test]
    fn param_count_equals_module_params() {
        let device = Device::flex();
        for preset in Preset::ALL {
            let config = StereoNetConfig::preset(preset, 96);
            let net = config.init(&device);
            assert_eq!(net.num_params(), config.layer_table().unwrap().param_count(), "{preset}");
        }
    }

    /// At initialization the disparity must already depend on the images: otherwise training has no
    /// matching signal to follow. With Burn's default initialization, replacing the right image
    /// changed tiny's output by 0.005 px at D = 16, this one by 0.09 px.
    #[test]
    fn initial_disparity_depends_on_the_right_image() {
        let device = Device::flex();
        device.seed(11);
        let d = 16;
        let (h, w) = (32, 64);
        let left = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        let right = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        let other = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        for preset in [Preset::Tiny, Preset::Small, Preset::Baseline, Preset::MlArgmax] {
            let net = StereoNetConfig::preset(preset, d).init(&device);
            let a = net.infer_left(left.clone(), right.clone());
            let b = net.infer_left(left.clone(), other.clone());
            let change_px = (a - b).abs().mean().into_scalar::<f32>();
            eprintln!("{preset}: the right image changes the disparity by {change_px:.3} px");
            assert!(
                change_px > 0.003 * d as f32,
                "{preset}: right image changes the output by {change_px} px"
            );
        }
    }

    /// A warm start keeps every weight of the other network but the first 3D conv, and refuses a
    /// network of another structure.
    #[test]
    fn warm_start_takes_all_but_the_first_conv() {
        use crate::config::CostVolumeKind;
        let device = Device::flex();
        device.seed(21);
        let mut corr = StereoNetConfig::preset(Preset::Tiny, 8);
        corr.cost_volume = CostVolumeKind::Correlation;
        let warm = corr.init(&device);
        let fresh = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let first = fresh.matching.first_conv().weight.val();
        let net = fresh.warm_started_from(warm.clone()).unwrap();
        assert_eq!(net.config().cost_volume, CostVolumeKind::Concat);
        let same = |a: Tensor<4>, b: Tensor<4>| max_abs_diff(a, b) == 0.0;
        assert!(same(net.features.conv1.weight.val(), warm.features.conv1.weight.val()));
        let first_now = net.matching.first_conv().weight.val();
        assert_eq!((first_now.clone() - first).abs().max().into_scalar::<f32>(), 0.0);
        assert_eq!(first_now.dims()[1], 2 * crate::FEATURES);
        let up = |n: &StereoNet| n.upsampler.deconv.weight.val();
        assert_eq!((up(&net) - up(&warm)).abs().max().into_scalar::<f32>(), 0.0);
        let small = StereoNetConfig::preset(Preset::Small, 8).init(&device);
        assert!(small.warm_started_from(warm).is_err());
    }

    #[test]
    fn difference_first_conv_cancels_on_equal_halves() {
        use crate::config::CostVolumeKind;
        let device = Device::flex();
        device.seed(5);
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let before = net.matching.first_conv().weight.val();
        let net = net.with_difference_first_conv().unwrap();
        let w = net.matching.first_conv().weight.val();
        let [c_out, c_in, kd, kh, kw] = w.dims();
        assert_eq!([c_out, c_in, kd, kh, kw], before.dims());
        let f = c_in / 2;
        let v = |t: Tensor<5>| t.into_data().try_into_vec_as::<f32>().unwrap();
        let (w_all, b_all) = (v(w), v(before));
        let at =
            |o: usize, c: usize, d: usize, y: usize, x: usize| (((o * c_in + c) * kd + d) * kh + y) * kw + x;
        let mut nonzero = 0;
        for o in 0..c_out {
            for c in 0..f {
                for d in 0..kd {
                    for y in 0..kh {
                        for x in 0..kw {
                            let (r, other) = (w_all[at(o, c, d, y, x)], w_all[at(o, c + f, d, y, x)]);
                            // Equal halves cancel: a volume with f_ref = f_other gives 0.
                            assert_eq!(r, -other);
                            if d == 1 {
                                assert_eq!(r, b_all[at(o, c, d, y, x)]);
                                nonzero += usize::from(r != 0.0);
                            } else {
                                assert_eq!(r, 0.0);
                            }
                        }
                    }
                }
            }
        }
        assert!(nonzero > c_out * f * kh * kw / 2, "the centre plane keeps its initial weights");
        let mut corr = StereoNetConfig::preset(Preset::Tiny, 8);
        corr.cost_volume = CostVolumeKind::Correlation;
        let err = corr.init(&device).with_difference_first_conv().err().unwrap();
        assert!(err.to_string().contains("correlation volume"), "{err}");
    }

    /// Every preset, odd input size, small D: finite disparities of the input's shape, for the
    /// right view too (except single-tower).
    #[test]
    fn forward_every_preset_odd_size() {
        let device = Device::flex();
        let (h, w) = (19, 37);
        let left = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        let right = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        for preset in Preset::ALL {
            let start = Instant::now();
            let net = StereoNetConfig::preset(preset, 8).init(&device);
            let out = net.forward(left.clone(), right.clone());
            assert_eq!(out.left_px.dims(), [1, 1, h, w], "{preset}");
            assert!(all_finite(&out.left_px), "{preset}");
            match (preset, &out.right_px) {
                (Preset::SingleTower, None) => {}
                (Preset::SingleTower, Some(_)) => panic!("single-tower returned a right disparity"),
                (_, Some(r)) => {
                    assert_eq!(r.dims(), [1, 1, h, w], "{preset}");
                    assert!(all_finite(r), "{preset}");
                }
                (_, None) => panic!("{preset}: no right disparity"),
            }
            let v = out.left_px.into_data().try_into_vec_as::<f32>().unwrap();
            assert!(v.iter().all(|d| (0.0..=8.0).contains(d)), "{preset}: disparity out of [0, D]");
            eprintln!("{preset}: forward {:?}", start.elapsed());
        }
    }

    #[test]
    fn fused_and_naive_networks_agree_and_infer_left_matches() {
        let device = Device::flex();
        device.seed(3);
        let net = StereoNetConfig::preset(Preset::Tiny, 12).init(&device);
        let left = Tensor::<4>::random([2, 3, 13, 21], Distribution::Default, &device);
        let right = Tensor::<4>::random([2, 3, 13, 21], Distribution::Default, &device);
        let fused = net.forward(left.clone(), right.clone());
        let only_left = net.infer_left(left.clone(), right.clone());
        let naive = net.clone().with_fused_first_layer(false).forward(left, right);
        assert!(max_abs_diff(fused.left_px.clone(), naive.left_px) < 1e-4);
        assert!(max_abs_diff(fused.right_px.unwrap(), naive.right_px.unwrap()) < 1e-4);
        assert!(max_abs_diff(fused.left_px, only_left) < 1e-5);
    }

    /// The right disparity is the left disparity of the mirrored, swapped pair (same weights).
    #[test]
    fn right_view_is_mirrored_left_view() {
        let device = Device::flex();
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let left = Tensor::<4>::random([1, 3, 16, 24], Distribution::Default, &device);
        let right = Tensor::<4>::random([1, 3, 16, 24], Distribution::Default, &device);
        let out = net.forward(left.clone(), right.clone());
        // Mirroring is exact only if the weights are mirror-symmetric; check instead that the
        // right output equals running the matching on the right-view volume by hand.
        let features = net.features.forward_pair(left, right);
        let vol =
            CostVolume::build(&features, CostVolumeKind::Concat, View::Right, net.config.volume_planes());
        let x = net.matching.forward(vol.tensor);
        let by_hand = net.aggregator.forward(net.upsampler.forward(x).narrow(1, 0, 8));
        assert!(max_abs_diff(out.right_px.unwrap(), by_hand) < 1e-4);
    }

    /// Padding: an odd-sized input gives the top-left crop of the result on its edge-padded
    /// version, and the output keeps the input's size.
    #[test]
    fn odd_sizes_are_padded_and_cropped() {
        let device = Device::flex();
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let (h, w) = (11, 29);
        let (hp, wp) = net.config.padded_size(h, w);
        assert_eq!((hp, wp), (16, 32));
        let left = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        let right = Tensor::<4>::random([1, 3, h, w], Distribution::Default, &device);
        let small = net.infer_left(left.clone(), right.clone());
        assert_eq!(small.dims(), [1, 1, h, w]);
        let pad = |x: Tensor<4>| x.pad([(0, hp - h), (0, wp - w)], PadMode::Edge);
        let big = net.infer_left(pad(left), pad(right));
        assert_eq!(big.dims(), [1, 1, hp, wp]);
        assert!(max_abs_diff(small, big.slice([0..1, 0..1, 0..h, 0..w])) < 1e-5);
    }

    /// A soft-argmax network at another D equals a network built at that D with the same weights;
    /// ML-argmax only keeps its own D; odd or too small D are rejected.
    #[test]
    fn with_max_disp_changes_d_only() {
        let device = Device::flex();
        device.seed(5);
        let net8 = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let left = Tensor::<4>::random([1, 3, 16, 24], Distribution::Default, &device);
        let right = Tensor::<4>::random([1, 3, 16, 24], Distribution::Default, &device);
        let net12 = net8.clone().with_max_disp(12).unwrap();
        assert_eq!(net12.config().max_disp, 12);
        assert_eq!(net12.config().volume_planes(), 8);
        assert_eq!(net12.aggregator.max_disp, 12);
        // Same weights loaded into a network configured for D = 12 from the start.
        let fresh12 =
            StereoNetConfig::preset(Preset::Tiny, 12).init(&device).load_record(net8.clone().into_record());
        let a = net12.forward(left.clone(), right.clone());
        let b = fresh12.forward(left.clone(), right.clone());
        assert!(max_abs_diff(a.left_px.clone(), b.left_px) < 1e-6);
        assert!(max_abs_diff(a.right_px.unwrap(), b.right_px.unwrap()) < 1e-6);
        let v = a.left_px.into_data().try_into_vec_as::<f32>().unwrap();
        assert!(v.iter().all(|d| (0.0..=11.0).contains(d)));
        // Back to D = 8 gives the original network's output.
        let back = net12.with_max_disp(8).unwrap();
        let orig = net8.infer_left(left.clone(), right.clone());
        assert!(max_abs_diff(back.infer_left(left, right), orig) < 1e-6);
        for bad in [0, 1, 7] {
            assert!(matches!(net8.clone().with_max_disp(bad), Err(ModelError::InvalidMaxDisp { .. })));
        }
        let ml = StereoNetConfig::preset(Preset::MlArgmax, 8).init(&device);
        assert!(ml.clone().with_max_disp(8).is_ok());
        let err = ml.with_max_disp(10).unwrap_err();
        assert!(matches!(err, ModelError::FixedMaxDisp { current: 8, requested: 10, .. }), "{err}");
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let device = Device::flex();
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let a = Tensor::<4>::zeros([1, 3, 8, 8], &device);
        let b = Tensor::<4>::zeros([1, 3, 8, 9], &device);
        assert!(matches!(net.try_forward(a.clone(), b), Err(ModelError::InvalidInput { .. })));
        let gray = Tensor::<4>::zeros([1, 1, 8, 8], &device);
        assert!(net.try_infer_left(gray.clone(), gray).is_err());
        assert!(StereoNetConfig::preset(Preset::Tiny, 9).try_init(&device).is_err());
    }
}
