//! The final 3D deconvolution to full resolution (paper layer 22).

use burn::nn::conv::ConvTranspose3d;
use burn::prelude::*;

use stereodnn_core::network::Layer;

use crate::layers::{deconv3d_of, Gain};

/// `upsampler.deconv`: w_0 → 1 channel, stride 2, no ELU.
#[derive(Module, Debug)]
pub struct Upsampler {
    /// 3×3×3 transposed conv s2 (exact 2×).
    pub deconv: ConvTranspose3d,
}

impl Upsampler {
    /// A randomly initialized upsampler with the table's `upsampler` layer.
    pub fn new(layer: &Layer, device: &Device) -> Self {
        // Its output is the matching cost (logits of the soft argmax), initialized small.
        Self { deconv: deconv3d_of(layer, Gain::LOGITS, device) }
    }

    /// # Shapes
    /// - x: `[B, w_0, P, h, w]` → cost `[B, 2P, 2h, 2w]` (plane k = disparity k px)
    pub fn forward(&self, x: Tensor<5>) -> Tensor<4> {
        let y = crate::train_ops::deconv3d(&self.deconv, x); // [B, 1, 2P, 2h, 2w]
        let [b, _, d, h, w] = y.dims();
        y.reshape([b, d, h, w])
    }
}
