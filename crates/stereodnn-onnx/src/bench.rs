//! ONNX Runtime timing of the paper's Table 5 rows, for `stereodnn bench --vs-onnxruntime` and
//! `scripts/bench_ort.py --table5`.
//!
//! Models are exported with random weights (Burn initialization; the timing does not depend on
//! the values) and timed in a fresh Python process each ([`crate::ort::OrtSession`]).

use std::path::{Path, PathBuf};

use stereodnn_model::{device_from_name, StereoNetConfig};

use crate::error::OnnxError;
use crate::export::{export_net, ExportSize};
use crate::ort::{bench_model, OrtSession, OrtTiming};

pub use stereodnn_core::table5::{BenchRow, TABLE5};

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

/// Exports `row` (if needed) and starts an ONNX Runtime session timing it with `threads`
/// intra-op threads ([`OrtSession`]), warm and ready for requests.
pub fn start_row(python: &Path, row: &BenchRow, dir: &Path, threads: usize) -> Result<OrtSession, OnnxError> {
    OrtSession::start(python, &export_random(row, dir)?, threads)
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
    bench_model(python, &export_random(row, dir)?, threads, min_runs, budget_s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_core::{Preset, Readout};

    #[test]
    fn exports_once() {
        let dir = tempfile::tempdir().unwrap();
        let row =
            BenchRow { preset: Preset::Tiny, width: 20, height: 9, max_disp: 8, readout: Readout::DEFAULT };
        let p = export_random(&row, dir.path()).unwrap();
        let first = std::fs::metadata(&p).unwrap().modified().unwrap();
        assert_eq!(export_random(&row, dir.path()).unwrap(), p);
        assert_eq!(std::fs::metadata(&p).unwrap().modified().unwrap(), first, "exported twice");
    }
}
