//! The 2D feature tower (paper layers 1–10), shared by the left and right images.

use burn::nn::conv::Conv2d;
use burn::prelude::*;

use stereodnn_core::network::{FeatureLayers, Layer};

use crate::layers::{conv2d_of, elu, Gain};
use crate::train_ops::{conv2d_module, conv2d_module_elu};

/// Feature maps of both images, `[B, F, H/2, W/2]` each.
#[derive(Clone, Debug)]
pub struct FeaturePair {
    /// Features of the left image.
    pub left: Tensor<4>,
    /// Features of the right image.
    pub right: Tensor<4>,
}

/// Residual block (layers 2a, 2b): `ELU(x + conv_b(ELU(conv_a(x))))`.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    /// 3×3 conv, ELU.
    pub conv_a: Conv2d,
    /// 3×3 conv, no ELU before the addition.
    pub conv_b: Conv2d,
}

impl ResidualBlock {
    fn new(block: &Layer, device: &Device) -> Self {
        // conv_a maps the block's input to its output channels, conv_b keeps them (same as the
        // input's, for the addition).
        let conv_b = Layer { channels_in: block.channels_out, ..block.clone() };
        Self {
            conv_a: conv2d_of(block, Gain::HE, device),
            conv_b: conv2d_of(&conv_b, Gain::RESIDUAL, device),
        }
    }

    /// # Shapes
    /// - x: `[B, F, h, w]` → `[B, F, h, w]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = conv2d_module_elu(&self.conv_a, x.clone());
        elu(conv2d_module(&self.conv_b, y) + x)
    }
}

/// The feature tower: `features.conv1`, then either residual `blocks` and `conv_out`, or plain
/// `convs`. Weight names follow docs/WEIGHTS.md.
#[derive(Module, Debug)]
pub struct FeatureTower {
    /// 5×5 stride-2 conv 3→F, ELU (layer 1).
    pub conv1: Conv2d,
    /// Residual blocks (residual towers; empty otherwise).
    pub blocks: Vec<ResidualBlock>,
    /// Plain 3×3 convs with ELU (small / tiny; empty otherwise).
    pub convs: Vec<Conv2d>,
    /// Final 3×3 conv without ELU (layer 10; residual towers only).
    pub conv_out: Option<Conv2d>,
}

impl FeatureTower {
    /// A randomly initialized tower with the layers of a table.
    pub fn new(layers: &FeatureLayers, device: &Device) -> Self {
        Self {
            conv1: conv2d_of(&layers.conv1, Gain::HE, device),
            blocks: layers.blocks.iter().map(|b| ResidualBlock::new(b, device)).collect(),
            convs: layers.convs.iter().map(|c| conv2d_of(c, Gain::HE, device)).collect(),
            conv_out: layers.conv_out.as_ref().map(|c| conv2d_of(c, Gain::LINEAR, device)),
        }
    }

    /// # Shapes
    /// - image: `[B, 3, H, W]` (H, W even) → `[B, F, H/2, W/2]`
    pub fn forward(&self, image: Tensor<4>) -> Tensor<4> {
        let mut x = conv2d_module_elu(&self.conv1, image); // [B, F, H/2, W/2]
        for block in &self.blocks {
            x = block.forward(x);
        }
        for conv in &self.convs {
            x = conv2d_module_elu(conv, x);
        }
        if let Some(conv_out) = &self.conv_out {
            x = conv2d_module(conv_out, x);
        }
        x
    }

    /// Both images through the same weights in one batch.
    ///
    /// # Shapes
    /// - left, right: `[B, 3, H, W]` → [`FeaturePair`] of `[B, F, H/2, W/2]`
    pub fn forward_pair(&self, left: Tensor<4>, right: Tensor<4>) -> FeaturePair {
        let batch = left.dims()[0];
        let both = self.forward(Tensor::cat(vec![left, right], 0)); // [2B, F, h, w]
        FeaturePair { left: both.clone().narrow(0, 0, batch), right: both.narrow(0, batch, batch) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_core::network::FeatureTowerKind;
    use stereodnn_core::{Architecture, Preset, FEATURES};

    #[test]
    fn shapes_and_shared_weights() {
        let device = Device::flex();
        let d = stereodnn_core::MaxDisparity::new(8, "test").unwrap();
        for kind in [FeatureTowerKind::Residual { blocks: 2 }, FeatureTowerKind::Plain { convs: 4 }] {
            let arch = Architecture { features: kind, ..Preset::Tiny.architecture() };
            let tower = FeatureTower::new(&arch.layers(d).unwrap().features, &device);
            let left = Tensor::<4>::random([2, 3, 8, 12], burn::tensor::Distribution::Default, &device);
            let right = Tensor::<4>::random([2, 3, 8, 12], burn::tensor::Distribution::Default, &device);
            let pair = tower.forward_pair(left.clone(), right.clone());
            assert_eq!(pair.left.dims(), [2, FEATURES, 4, 6]);
            // The pair is the tower applied to each image separately.
            let l = tower.forward(left);
            let r = tower.forward(right);
            let dl = (pair.left - l).abs().max().into_scalar::<f32>();
            let dr = (pair.right - r).abs().max().into_scalar::<f32>();
            assert!(dl < 1e-5 && dr < 1e-5, "{dl} {dr}");
        }
    }
}
