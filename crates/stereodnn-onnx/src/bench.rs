//! ONNX Runtime timing of the paper's Table 5 rows, for `stereodnn bench --vs-onnxruntime` and
//! `scripts/bench_ort.py --table5`.
//!
//! Models are exported with random weights (Burn initialization; the timing does not depend on
//! the values) and timed in a fresh Python process each ([`crate::ort::bench_model`]).

use std::path::{Path, PathBuf};

use stereodnn_core::Readout;
use stereodnn_model::{device_from_name, Preset, StereoNetConfig};

use crate::error::OnnxError;
use crate::export::{export_net, ExportSize};
use crate::ort::{bench_model, OrtTiming};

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

/// Exports `row` with random weights to `dir/<row.file_name()>` unless that file exists;
/// returns its path.
pub fn export_random(row: &BenchRow, dir: &Path) -> Result<PathBuf, OnnxError> {
    let path = dir.join(row.file_name());
    if path.is_file() {
        return Ok(path);
    }
    std::fs::create_dir_all(dir).map_err(|e| OnnxError::Runtime {
        what: "bench export".into(),
        reason: format!("cannot create {}: {e}", dir.display()),
    })?;
    let config = StereoNetConfig::preset(row.preset, row.max_disp);
    let device = device_from_name("cpu").map_err(OnnxError::Config)?;
    let net = config.try_init(&device).map_err(OnnxError::Config)?;
    export_net(&net, ExportSize { height: row.height, width: row.width }, row.readout, &path)?;
    Ok(path)
}

/// Exports (if needed) and times `row` in ONNX Runtime with `threads` intra-op threads.
pub fn time_row(
    python: &Path,
    row: &BenchRow,
    dir: &Path,
    threads: usize,
    min_runs: usize,
    budget_s: f64,
) -> Result<OrtTiming, OnnxError> {
    let model = export_random(row, dir)?;
    bench_model(python, &model, threads, min_runs, budget_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_and_exports_once() {
        assert_eq!(TABLE5[3].label(), "baseline 1025x321x136");
        assert_eq!(TABLE5[0].file_name(), "tiny_513x161x48_peak6.onnx");
        assert_eq!(BenchRow { readout: Readout::Full, ..TABLE5[0] }.file_name(), "tiny_513x161x48.onnx");
        let dir = tempfile::tempdir().unwrap();
        let row =
            BenchRow { preset: Preset::Tiny, width: 20, height: 9, max_disp: 8, readout: Readout::DEFAULT };
        let p = export_random(&row, dir.path()).unwrap();
        let first = std::fs::metadata(&p).unwrap().modified().unwrap();
        assert_eq!(export_random(&row, dir.path()).unwrap(), p);
        assert_eq!(std::fs::metadata(&p).unwrap().modified().unwrap(), first, "exported twice");
    }
}
