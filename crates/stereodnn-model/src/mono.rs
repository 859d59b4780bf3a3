//! A monocular baseline in the spirit of MonoDepth (Godard et al. 2017): one image in, the disparity of
//! the left **and** the right view out, so that it can be trained with the same photometric,
//! left-right and smoothness terms as the stereo networks (the right image is only used by the loss).
//!
//! Structure (a small 2D encoder-decoder with skip connections, all convs 3×3, ELU except the head):
//!
//! ```text
//! left [B,3,H,W] ── pad (edge) to multiples of 8 ──▶
//!   enc.0: conv s2 3→c, conv c→c            [B, c,  H/2, W/2]
//!   enc.1: conv s2 c→2c, conv 2c→2c         [B, 2c, H/4, W/4]
//!   enc.2: conv s2 2c→4c, conv 4c→4c        [B, 4c, H/8, W/8]
//!   dec.2: deconv s2 4c→2c, cat enc.1, conv 4c→2c    [B, 2c, H/4, W/4]
//!   dec.1: deconv s2 2c→c,  cat enc.0, conv 2c→c     [B, c,  H/2, W/2]
//!   dec.0: deconv s2 c→c,   cat input, conv (c+3)→c  [B, c,  H, W]
//!   head: conv c→2, sigmoid × D             [B, 2, H, W] ── crop ──▶ left_px, right_px [B,1,H,W]
//! ```
//!
//! Deconvolutions are 3×3, stride 2, padding 1, output padding 1 (exact 2×), as in the stereo networks.

use burn::nn::conv::{Conv2d, ConvTranspose2d, ConvTranspose2dConfig};
use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use burn::tensor::ops::PadMode;

use crate::error::ModelError;
use crate::layers::{conv2d, elu, Gain};

/// Configuration of the monocular network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MonoNetConfig {
    /// Largest disparity the output can reach, px (the head is `sigmoid × max_disp`).
    pub max_disp: usize,
    /// Channels of the first encoder stage `c` (then 2c, 4c).
    pub channels: usize,
}

impl MonoNetConfig {
    /// The default width (`c = 16`) for `max_disp` px.
    pub fn new(max_disp: usize) -> Self {
        Self { max_disp, channels: 16 }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.max_disp == 0 {
            return Err(ModelError::InvalidInput {
                reason: "the mono head's max_disp must be at least 1 px".into(),
            });
        }
        if self.channels == 0 {
            return Err(ModelError::InvalidInput {
                reason: "mono network: channels must be at least 1".into(),
            });
        }
        Ok(())
    }

    /// Builds the network (random initialisation on `device`).
    pub fn try_init(&self, device: &Device) -> Result<MonoNet, ModelError> {
        self.validate()?;
        let c = self.channels;
        let deconv = |i: usize, o: usize| {
            ConvTranspose2dConfig::new([i, o], [3, 3])
                .with_stride([2, 2])
                .with_padding([1, 1])
                .with_padding_out([1, 1])
                .init(device)
        };
        Ok(MonoNet {
            enc_down: vec![
                conv2d(3, c, 3, 2, Gain::HE, device),
                conv2d(c, 2 * c, 3, 2, Gain::HE, device),
                conv2d(2 * c, 4 * c, 3, 2, Gain::HE, device),
            ],
            enc_conv: vec![
                conv2d(c, c, 3, 1, Gain::HE, device),
                conv2d(2 * c, 2 * c, 3, 1, Gain::HE, device),
                conv2d(4 * c, 4 * c, 3, 1, Gain::HE, device),
            ],
            dec_up: vec![deconv(c, c), deconv(2 * c, c), deconv(4 * c, 2 * c)],
            dec_conv: vec![
                conv2d(c + 3, c, 3, 1, Gain::HE, device),
                conv2d(2 * c, c, 3, 1, Gain::HE, device),
                conv2d(4 * c, 2 * c, 3, 1, Gain::HE, device),
            ],
            head: conv2d(c, 2, 3, 1, Gain::LINEAR, device),
            max_disp: self.max_disp,
            channels: c,
        })
    }

    /// Number of weights and biases.
    pub fn param_count(&self) -> usize {
        let c = self.channels;
        let conv = |i: usize, o: usize| i * o * 9 + o;
        conv(3, c)
            + conv(c, c)
            + conv(c, 2 * c)
            + conv(2 * c, 2 * c)
            + conv(2 * c, 4 * c)
            + conv(4 * c, 4 * c)
            + conv(4 * c, 2 * c)
            + conv(4 * c, 2 * c)
            + conv(2 * c, c)
            + conv(2 * c, c)
            + conv(c, c)
            + conv(c + 3, c)
            + conv(c, 2)
    }
}

/// Output of [`MonoNet::forward`].
#[derive(Clone, Debug)]
pub struct MonoOutput {
    /// Left-view disparity, px, `[B, 1, H, W]`.
    pub left_px: Tensor<4>,
    /// Right-view disparity, px, `[B, 1, H, W]`.
    pub right_px: Tensor<4>,
}

/// The monocular network (see the module documentation).
#[derive(Module, Debug)]
pub struct MonoNet {
    /// Stride-2 convs of the encoder stages 0..3.
    enc_down: Vec<Conv2d>,
    /// Stride-1 convs of the encoder stages.
    enc_conv: Vec<Conv2d>,
    /// Deconvs of the decoder stages (index = the resolution level they produce).
    dec_up: Vec<ConvTranspose2d>,
    /// Convs after the skip concatenation.
    dec_conv: Vec<Conv2d>,
    /// Output conv (2 channels: left, right).
    head: Conv2d,
    /// D, px.
    max_disp: usize,
    /// c.
    channels: usize,
}

impl MonoNet {
    /// The configuration this network was built from.
    pub fn config(&self) -> MonoNetConfig {
        MonoNetConfig { max_disp: self.max_disp, channels: self.channels }
    }

    /// Left and right disparity from the left image `[B, 3, H, W]` (any H, W ≥ 1).
    pub fn try_forward(&self, left: Tensor<4>) -> Result<MonoOutput, ModelError> {
        let [b, c, h, w] = left.dims();
        if c != 3 || b == 0 || h == 0 || w == 0 {
            return Err(ModelError::InvalidInput {
                reason: format!("mono network: input of shape {:?}, expected [B, 3, H, W]", [b, c, h, w]),
            });
        }
        let (hp, wp) = (h.div_ceil(8) * 8, w.div_ceil(8) * 8);
        let x = if (hp, wp) != (h, w) { left.pad([(0, hp - h), (0, wp - w)], PadMode::Edge) } else { left };
        // Encoder.
        let mut skips = vec![x.clone()]; // level 0: input; level k: output of enc stage k-1
        let mut y = x;
        for (down, conv) in self.enc_down.iter().zip(&self.enc_conv) {
            y = elu(conv.forward(elu(down.forward(y))));
            skips.push(y.clone());
        }
        // Decoder: from level 3 down to level 0.
        for level in (0..3).rev() {
            let up = elu(self.dec_up[level].forward(y)); // [B, ·, H/2^level, W/2^level]
            let cat = Tensor::cat(vec![up, skips[level].clone()], 1);
            y = elu(self.dec_conv[level].forward(cat));
        }
        let out = sigmoid(self.head.forward(y)).mul_scalar(self.max_disp as f32); // [B, 2, Hp, Wp]
        let out = out.slice([0..b, 0..2, 0..h, 0..w]);
        Ok(MonoOutput { left_px: out.clone().slice_dim(1, 0..1), right_px: out.slice_dim(1, 1..2) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn shapes_range_and_param_count() {
        let device = Device::flex();
        let cfg = MonoNetConfig { max_disp: 12, channels: 4 };
        let net = cfg.try_init(&device).unwrap();
        assert_eq!(net.num_params(), cfg.param_count());
        let v: Vec<f32> = (0..3 * 13 * 21).map(|i| ((i * 37) % 101) as f32 / 100.0).collect();
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, 3, 13, 21]), &device);
        let out = net.try_forward(x).unwrap();
        assert_eq!(out.left_px.dims(), [1, 1, 13, 21]);
        assert_eq!(out.right_px.dims(), [1, 1, 13, 21]);
        let vals = out.left_px.into_data().try_to_vec::<f32>().unwrap();
        assert!(vals.iter().all(|d| *d > 0.0 && *d < 12.0));
        let bad = Tensor::<4>::zeros([1, 1, 8, 8], &device);
        assert!(net.try_forward(bad).is_err());
        assert!(MonoNetConfig { max_disp: 0, channels: 4 }.try_init(&device).is_err());
    }
}
