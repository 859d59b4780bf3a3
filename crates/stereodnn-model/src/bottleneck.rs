//! The 3D encoder-decoder over the cost volume (paper layers 12–21), with skip additions.

use burn::nn::conv::{Conv3d, ConvTranspose3d};
use burn::prelude::*;

use stereodnn_core::LayerTable;

use crate::layers::{conv3d_of, deconv3d_of, elu, Gain};
use crate::train_ops;

/// One encoder stage s: conv_a, conv_b (stride 1, output kept as skip_s), conv_c (stride 2).
#[derive(Module, Debug)]
pub struct DownStage {
    /// 3×3×3 conv s1, ELU.
    pub conv_a: Conv3d,
    /// 3×3×3 conv s1, ELU; output is the skip of this stage.
    pub conv_b: Conv3d,
    /// 3×3×3 conv s2, ELU.
    pub conv_c: Conv3d,
}

/// The two stride-1 convs at the coarsest level (layers 16, 17).
#[derive(Module, Debug)]
pub struct MidStage {
    /// 3×3×3 conv s1, ELU.
    pub conv_a: Conv3d,
    /// 3×3×3 conv s1, ELU.
    pub conv_b: Conv3d,
}

/// One decoder stage s: deconv w_{s+1} → w_s, ELU, add skip_s, ELU.
#[derive(Module, Debug)]
pub struct UpStage {
    /// 3×3×3 transposed conv s2 (exact 2×), ELU.
    pub deconv: ConvTranspose3d,
}

/// Encoder-decoder with widths `w`: `down.{s}` and `up.{s}` for s < len − 1, then `mid`.
/// Tensor names `matching.down.{s}.conv_a`, ... (docs/WEIGHTS.md).
#[derive(Module, Debug)]
pub struct Bottleneck {
    /// Encoder stages, finest first.
    pub down: Vec<DownStage>,
    /// Coarsest level.
    pub mid: MidStage,
    /// Decoder stages; `up[s]` produces the level of `down[s]` (applied coarsest first).
    pub up: Vec<UpStage>,
}

impl Bottleneck {
    /// A randomly initialized encoder-decoder with the matching layers of `table`; `volume_scale`
    /// is the typical magnitude of the volume's values relative to the features' (1 for concat),
    /// by which the first conv's initial weights are divided.
    pub fn new(table: &LayerTable, volume_scale: f64, device: &Device) -> Self {
        let first = Gain(Gain::HE.0 / volume_scale);
        let down = table
            .down
            .iter()
            .enumerate()
            .map(|(s, stage)| DownStage {
                conv_a: conv3d_of(&stage.conv_a, if s == 0 { first } else { Gain::HE }, device),
                conv_b: conv3d_of(&stage.conv_b, Gain::HE, device),
                conv_c: conv3d_of(&stage.conv_c, Gain::HE, device),
            })
            .collect();
        let mid_gain = if table.down.is_empty() { first } else { Gain::HE };
        let mid = MidStage {
            conv_a: conv3d_of(&table.mid[0], mid_gain, device),
            conv_b: conv3d_of(&table.mid[1], Gain::HE, device),
        };
        let up = table.up.iter().map(|l| UpStage { deconv: deconv3d_of(l, Gain::HE, device) }).collect();
        Self { down, mid, up }
    }

    /// The first conv applied to the volume (`down.0.conv_a`, or `mid.conv_a` without stages).
    pub fn first_conv(&self) -> &Conv3d {
        self.down.first().map_or(&self.mid.conv_a, |s| &s.conv_a)
    }

    /// The first conv, to replace it.
    pub(crate) fn first_conv_mut(&mut self) -> &mut Conv3d {
        match self.down.first_mut() {
            Some(stage) => &mut stage.conv_a,
            None => &mut self.mid.conv_a,
        }
    }

    /// Full encoder-decoder on a volume.
    ///
    /// # Shapes
    /// - volume: `[B, C, P, h, w]` (P, h, w multiples of 2^S) → `[B, w_0, P, h, w]`
    pub fn forward(&self, volume: Tensor<5>) -> Tensor<5> {
        let first = train_ops::conv3d_elu(self.first_conv(), volume);
        self.forward_after_first(first)
    }

    /// The encoder-decoder after its first conv + ELU (computed by the caller, e.g. fused).
    ///
    /// # Shapes
    /// - first: `[B, w_0 (w_S without stages), P, h, w]` → `[B, w_0, P, h, w]`
    pub fn forward_after_first(&self, first: Tensor<5>) -> Tensor<5> {
        let mut x = first;
        let mut skips = Vec::with_capacity(self.down.len());
        for (s, stage) in self.down.iter().enumerate() {
            if s > 0 {
                x = train_ops::conv3d_elu(&stage.conv_a, x); // [B, w_s, P/2^s, h/2^s, w/2^s]
            }
            let b = train_ops::conv3d_elu(&stage.conv_b, x);
            skips.push(b.clone());
            x = train_ops::conv3d_elu(&stage.conv_c, b); // [B, w_{s+1}, P/2^{s+1}, ...]
        }
        if !self.down.is_empty() {
            x = train_ops::conv3d_elu(&self.mid.conv_a, x);
        }
        x = train_ops::conv3d_elu(&self.mid.conv_b, x); // [B, w_S, P/2^S, h/2^S, w/2^S]
        for (stage, skip) in self.up.iter().zip(skips).rev() {
            x = elu(train_ops::deconv3d_elu(&stage.deconv, x) + skip); // [B, w_s, P/2^s, ...]
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::{conv3d, deconv3d};
    use stereodnn_core::{Architecture, MaxDisparity, Preset};

    fn table(widths: &[usize]) -> LayerTable {
        let arch = Architecture { widths: widths.to_vec(), ..Preset::Tiny.architecture() };
        arch.layers(MaxDisparity::new(8, "test").unwrap()).unwrap()
    }
    use burn::tensor::Distribution;

    #[test]
    fn shapes_through_stages() {
        let device = Device::flex();
        let net = Bottleneck::new(&table(&[2, 3, 4]), 1.0, &device);
        let v = Tensor::<5>::random([1, 64, 4, 8, 12], Distribution::Default, &device);
        assert_eq!(net.forward(v).dims(), [1, 2, 4, 8, 12]);
        let flat = Bottleneck::new(&table(&[2]), 1.0, &device);
        let v = Tensor::<5>::random([1, 64, 3, 5, 7], Distribution::Default, &device);
        assert_eq!(flat.forward(v).dims(), [1, 2, 3, 5, 7]);
    }

    #[test]
    fn stride2_conv_and_deconv_sizes() {
        let device = Device::flex();
        let down = conv3d(1, 1, 2, Gain::HE, &device);
        let up = deconv3d(1, 1, Gain::HE, &device);
        for n in [2usize, 4, 6, 10] {
            let x = Tensor::<5>::zeros([1, 1, n, n, 2 * n], &device);
            let y = down.forward(x);
            assert_eq!(y.dims(), [1, 1, n / 2, n / 2, n]);
            assert_eq!(up.forward(y).dims(), [1, 1, n, n, 2 * n]);
        }
    }

    /// The deconv places input i at output 2i (padding 1, output padding 1): a unit impulse at
    /// input i with a kernel that is 1 only at its centre lands exactly at 2i.
    #[test]
    fn deconv_alignment() {
        let device = Device::flex();
        let mut up = deconv3d(1, 1, Gain::HE, &device);
        let mut k = vec![0.0f32; 27];
        k[13] = 1.0;
        up.weight =
            burn::module::Param::from_data(burn::tensor::TensorData::new(k, [1, 1, 3, 3, 3]), &device);
        up.bias = None;
        let mut x = vec![0.0f32; 3 * 3 * 3];
        x[(2 * 3 + 1) * 3 + 1] = 1.0; // (d, y, x) = (2, 1, 1)
        let x = Tensor::<5>::from_data(burn::tensor::TensorData::new(x, [1, 1, 3, 3, 3]), &device);
        let y = up.forward(x).into_data().try_into_vec_as::<f32>().unwrap();
        assert_eq!(y.len(), 6 * 6 * 6);
        let at = |d: usize, r: usize, c: usize| y[(d * 6 + r) * 6 + c];
        assert_eq!(at(4, 2, 2), 1.0);
        assert_eq!(y.iter().sum::<f32>(), 1.0);
    }
}
