//! The rows of the paper's Table 5 (inference time per preset at a resolution W × H × D), the
//! configurations `stereodnn bench` times on every engine.

use crate::{Preset, Readout};

/// One timing configuration: a preset at an input size and maximum disparity, with a readout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BenchRow {
    /// The network.
    pub preset: Preset,
    /// Input width W in pixels.
    pub width: usize,
    /// Input height H in pixels.
    pub height: usize,
    /// Maximum disparity D in pixels.
    pub max_disp: usize,
    /// The soft argmax's readout (ignored by ML-argmax); the commands' default is what users run.
    pub readout: Readout,
}

/// The rows of the paper's Table 5 (resolution W x H x D), with the commands' default readout.
pub const TABLE5: [BenchRow; 4] = [
    BenchRow { preset: Preset::Tiny, width: 513, height: 161, max_disp: 48, readout: Readout::DEFAULT },
    BenchRow { preset: Preset::Small, width: 513, height: 161, max_disp: 48, readout: Readout::DEFAULT },
    BenchRow { preset: Preset::Small, width: 1025, height: 321, max_disp: 96, readout: Readout::DEFAULT },
    BenchRow { preset: Preset::Baseline, width: 1025, height: 321, max_disp: 136, readout: Readout::DEFAULT },
];

impl BenchRow {
    /// `"tiny 513x161x48"`.
    pub fn label(&self) -> String {
        format!("{} {}x{}x{}", self.preset, self.width, self.height, self.max_disp)
    }

    /// `"tiny_513x161x48.onnx"` with the full readout (the name `scripts/bench_ort.py --table5`
    /// uses too, and exports so), `"tiny_513x161x48_peak6.onnx"` with the peak readout: an
    /// exported file is reused, so its name says which graph it holds.
    pub fn file_name(&self) -> String {
        let readout = match self.readout {
            Readout::Full => String::new(),
            Readout::Peak { radius_px } => format!("_peak{radius_px}"),
        };
        format!("{}_{}x{}x{}{readout}.onnx", self.preset, self.width, self.height, self.max_disp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_and_file_names_say_the_row_and_readout() {
        assert_eq!(TABLE5[3].label(), "baseline 1025x321x136");
        assert_eq!(TABLE5[0].file_name(), "tiny_513x161x48_peak6.onnx");
        assert_eq!(BenchRow { readout: Readout::Full, ..TABLE5[0] }.file_name(), "tiny_513x161x48.onnx");
    }
}
