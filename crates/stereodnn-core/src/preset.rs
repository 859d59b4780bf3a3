//! The seven network variants of the paper, named once for every crate: the training model, the
//! runtime, the ONNX export and the CLI read a network's structure from here.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::CoreError;

/// The network variants of the paper (appendix tables 6–11, Table 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Table 6: residual tower, concat volume, 4-stage bottleneck, soft argmax.
    Baseline,
    /// Table 7: baseline with the machine-learned argmax.
    MlArgmax,
    /// Table 8: baseline with a correlation (1-channel) volume.
    Correlation,
    /// Table 9: baseline without the encoder-decoder stages (only layers 16, 17).
    NoBottleneck,
    /// Baseline, trained and run on the left view only (no right disparity).
    SingleTower,
    /// Table 10: 4 plain 2D convs, 2-stage bottleneck [32, 64, 128].
    Small,
    /// Table 11: 4 plain 2D convs, 2-stage bottleneck [16, 32, 64].
    Tiny,
}

impl Preset {
    /// All presets, in the paper's order.
    pub const ALL: [Preset; 7] = [
        Preset::Baseline,
        Preset::MlArgmax,
        Preset::Correlation,
        Preset::NoBottleneck,
        Preset::SingleTower,
        Preset::Small,
        Preset::Tiny,
    ];

    /// The preset's name on the command line, in configs and in weights metadata.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Baseline => "baseline",
            Preset::MlArgmax => "ml-argmax",
            Preset::Correlation => "correlation",
            Preset::NoBottleneck => "no-bottleneck",
            Preset::SingleTower => "single-tower",
            Preset::Small => "small",
            Preset::Tiny => "tiny",
        }
    }

    /// Widths of the 3D encoder-decoder; `len − 1` stride-2 stages.
    pub fn widths(self) -> &'static [usize] {
        match self {
            Preset::Small => &[32, 64, 128],
            Preset::Tiny => &[16, 32, 64],
            Preset::NoBottleneck => &[32],
            Preset::Baseline | Preset::MlArgmax | Preset::Correlation | Preset::SingleTower => {
                &[32, 64, 64, 64, 128]
            }
        }
    }

    /// Whether the feature tower has 8 residual blocks (else 4 plain convolutions).
    pub fn residual_tower(self) -> bool {
        !matches!(self, Preset::Small | Preset::Tiny)
    }

    /// Whether the cost volume is a correlation (else a concatenation).
    pub fn correlation(self) -> bool {
        self == Preset::Correlation
    }

    /// Whether the aggregator is the ML-argmax (else the soft argmax).
    pub fn ml_argmax(self) -> bool {
        self == Preset::MlArgmax
    }

    /// Whether training runs both towers for a right-view disparity too (all but single-tower;
    /// inference is the same).
    pub fn twin(self) -> bool {
        self != Preset::SingleTower
    }

    /// Number of stride-2 3D stages `S`.
    pub fn stages(self) -> usize {
        self.widths().len() - 1
    }

    /// Input sizes are padded to multiples of this (`2^(S+1)`).
    pub fn size_multiple(self) -> usize {
        size_multiple(self.stages())
    }

    /// Padded input size `(Hp, Wp)` for an input of `height` × `width`.
    pub fn padded_size(self, height: usize, width: usize) -> (usize, usize) {
        padded_size(self.stages(), height, width)
    }

    /// Half-resolution disparity planes `P` for a maximum disparity `D`.
    pub fn volume_planes(self, max_disp: usize) -> usize {
        volume_planes(self.stages(), max_disp)
    }
}

/// The multiple that the input of a network with `stages` stride-2 3D stages is padded to,
/// `2^(S+1)`: the tower halves the image once and each stage once more.
pub fn size_multiple(stages: usize) -> usize {
    1 << (stages + 1)
}

/// Padded input size `(Hp, Wp)` of a `height` × `width` input for a network with `stages` stages.
pub fn padded_size(stages: usize, height: usize, width: usize) -> (usize, usize) {
    let m = size_multiple(stages);
    (height.div_ceil(m) * m, width.div_ceil(m) * m)
}

/// Half-resolution disparity planes `P` of a network with `stages` stages for a maximum
/// disparity `D`: D/2 rounded up to a multiple of `2^S`, so every stage halves a whole number of
/// planes.
pub fn volume_planes(stages: usize, max_disp: usize) -> usize {
    let m = 1 << stages;
    (max_disp / 2).div_ceil(m) * m
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = CoreError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| CoreError::UnknownPreset {
            name: s.to_string(),
            expected: Preset::ALL.map(Preset::name).join(", "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_valid_ones() {
        for p in Preset::ALL {
            assert_eq!(p.to_string().parse::<Preset>().unwrap(), p);
        }
        let err = "huge".parse::<Preset>().unwrap_err().to_string();
        assert!(err.contains("\"huge\"") && err.contains("no-bottleneck") && err.contains("tiny"), "{err}");
    }

    #[test]
    fn serde_names_are_the_command_line_names() {
        // Configs and checkpoints store presets through serde; they must read like the CLI.
        #[derive(Serialize, Deserialize)]
        struct Holder {
            preset: Preset,
        }
        for p in Preset::ALL {
            let text = serde_json::to_string(&Holder { preset: p }).unwrap();
            assert_eq!(text, format!("{{\"preset\":\"{}\"}}", p.name()));
            assert_eq!(serde_json::from_str::<Holder>(&text).unwrap().preset, p);
        }
    }

    #[test]
    fn the_tables_structure() {
        assert_eq!(Preset::Small.widths(), &[32, 64, 128]);
        assert_eq!(Preset::Tiny.stages(), 2);
        assert_eq!(Preset::Baseline.stages(), 4);
        assert!(!Preset::Tiny.residual_tower() && Preset::NoBottleneck.residual_tower());
        assert!(Preset::ALL.iter().filter(|p| !p.twin()).eq([&Preset::SingleTower]));
        assert_eq!(Preset::Tiny.size_multiple(), 8);
        assert_eq!(Preset::Tiny.padded_size(33, 64), (40, 64));
        assert_eq!(Preset::Tiny.volume_planes(10), 8); // 5 planes padded to a multiple of 4
        assert_eq!(Preset::Baseline.volume_planes(96), 48);
        assert_eq!(Preset::Baseline.volume_planes(136), 80);
        assert_eq!(Preset::NoBottleneck.volume_planes(10), 5);
    }
}
