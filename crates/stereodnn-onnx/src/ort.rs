//! ONNX Runtime through the Python helpers of this repository (`scripts/onnx_venv.sh`,
//! `scripts/ort_run.py`, `scripts/bench_ort.py`): run an exported graph on given inputs, and
//! time it. ONNX Runtime comes from PyPI into `<repo>/.venv`, created on first use.
//!
//! Arrays cross the process boundary as `.npy` files (float32, little-endian, C order).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::error::OnnxError;

/// The repository root: `STEREODNN_REPO` if set, else the checkout this crate was built from.
pub fn repo_root() -> PathBuf {
    match std::env::var_os("STEREODNN_REPO") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."),
    }
}

/// Path of a helper script under `<repo>/scripts/`.
pub fn script(name: &str) -> PathBuf {
    repo_root().join("scripts").join(name)
}

fn runtime_err(what: &str, reason: impl Into<String>) -> OnnxError {
    OnnxError::Runtime { what: what.to_string(), reason: reason.into() }
}

fn run_checked(what: &str, cmd: &mut Command) -> Result<String, OnnxError> {
    let out = cmd.output().map_err(|e| runtime_err(what, format!("cannot start: {e}")))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stdout = String::from_utf8_lossy(&out.stdout);
        return Err(runtime_err(what, format!("{}: {}{}", out.status, stderr.trim(), stdout.trim())));
    }
    String::from_utf8(out.stdout).map_err(|_| runtime_err(what, "output is not UTF-8"))
}

/// Creates the virtual environment with onnxruntime, numpy and onnx if it is missing
/// (`scripts/onnx_venv.sh`, needs python3 and PyPI the first time); returns its python.
pub fn ensure_python() -> Result<PathBuf, OnnxError> {
    let sh = script("onnx_venv.sh");
    let stdout = run_checked("scripts/onnx_venv.sh", Command::new("bash").arg(&sh))?;
    let python = stdout.lines().last().map(str::trim).unwrap_or_default();
    if python.is_empty() {
        return Err(runtime_err("scripts/onnx_venv.sh", "printed no python path"));
    }
    Ok(PathBuf::from(python))
}

/// A float32 array for `.npy` exchange.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    /// Shape, C order.
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub values: Vec<f32>,
}

/// Encodes `array` as a version 1.0 `.npy` file (`<f4`, C order).
pub fn encode_npy(array: &Array) -> Vec<u8> {
    let dims: Vec<String> = array.shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat(total.div_ceil(64) * 64 - total));
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(array.values.iter().flat_map(|v| v.to_le_bytes()));
    out
}

/// Decodes a `.npy` file holding little-endian float32 in C order (versions 1–3).
pub fn decode_npy(bytes: &[u8], what: &str) -> Result<Array, OnnxError> {
    let bad = |reason: &str| runtime_err(what, format!("bad .npy: {reason}"));
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("no NUMPY magic"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => {
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        _ => return Err(bad("unsupported version")),
    };
    let header = bytes.get(start..start + header_len).ok_or_else(|| bad("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("header not UTF-8"))?;
    if !header.contains("'descr': '<f4'") || !header.contains("'fortran_order': False") {
        return Err(bad(&format!("expected little-endian float32 in C order, header {header:?}")));
    }
    let shape_text = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split('(').nth(1))
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad("no shape"))?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| bad("shape is not integers")))
        .collect::<Result<Vec<_>, _>>()?;
    let data = &bytes[start + header_len..];
    let n: usize = shape.iter().product();
    if data.len() != 4 * n {
        return Err(bad(&format!("shape {shape:?} needs {} bytes of data, found {}", 4 * n, data.len())));
    }
    let values = data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    Ok(Array { shape, values })
}

/// Options of [`run_model`].
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// Also validate the model with `onnx.checker.check_model(full_check=True)`.
    pub check: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self { threads: 2, check: true }
    }
}

/// Runs `model` in ONNX Runtime (CPU) on the named inputs; returns its `disparity` output.
pub fn run_model(
    python: &Path,
    model: &Path,
    inputs: &[(&str, &Array)],
    options: &RunOptions,
) -> Result<Array, OnnxError> {
    let tmp = tempfile::tempdir().map_err(|e| runtime_err("temp dir", format!("{e}")))?;
    let dir = tmp.path();
    let mut cmd = Command::new(python);
    cmd.arg(script("ort_run.py")).arg("--model").arg(model);
    for (name, array) in inputs {
        let path = dir.join(format!("{name}.npy"));
        std::fs::write(&path, encode_npy(array)).map_err(|e| runtime_err("ort_run.py", format!("{e}")))?;
        cmd.arg("--input").arg(format!("{name}={}", path.display()));
    }
    let out_path = dir.join("output.npy");
    cmd.arg("--output").arg(&out_path).arg("--threads").arg(options.threads.to_string());
    if options.check {
        cmd.arg("--check");
    }
    let result = run_checked("scripts/ort_run.py", &mut cmd).and_then(|_| {
        let bytes =
            std::fs::read(&out_path).map_err(|e| runtime_err("ort_run.py", format!("no output: {e}")))?;
        decode_npy(&bytes, "ort_run.py output")
    });
    result
}

/// One ONNX Runtime timing of a model (from `scripts/bench_ort.py --json`).
#[derive(Clone, Debug, PartialEq)]
pub struct OrtTiming {
    /// Median wall time of one `run`, milliseconds.
    pub median_ms: f64,
    /// Fastest run, milliseconds.
    pub min_ms: f64,
    /// Median CPU time of one run over all threads, milliseconds (about `threads · median_ms`
    /// on an idle machine; a load-independent measure of the work).
    pub median_cpu_ms: f64,
    /// Timed runs (after warm-up).
    pub runs: usize,
    /// Peak resident memory of the timing process, MiB (Python + ONNX Runtime + model).
    pub peak_rss_mib: f64,
    /// Resident memory before the session was created, MiB (Python + ONNX Runtime imported).
    pub base_rss_mib: f64,
    /// Intra-op threads used.
    pub threads: usize,
}

/// Times `model` in ONNX Runtime in a fresh Python process (`scripts/bench_ort.py --json`):
/// `threads` intra-op threads, one inter-op thread, sequential execution, all graph optimizations,
/// random inputs in [0, 1]; at least `min_runs` timed runs after one warm-up, more while
/// `budget_s` seconds of timing are not used up.
pub fn bench_model(
    python: &Path,
    model: &Path,
    threads: usize,
    min_runs: usize,
    budget_s: f64,
) -> Result<OrtTiming, OnnxError> {
    let stdout = run_checked(
        "scripts/bench_ort.py",
        Command::new(python)
            .arg(script("bench_ort.py"))
            .arg("--json")
            .arg("--model")
            .arg(model)
            .arg("--threads")
            .arg(threads.to_string())
            .arg("--min-runs")
            .arg(min_runs.to_string())
            .arg("--budget-s")
            .arg(budget_s.to_string()),
    )?;
    let line = stdout.lines().rev().find(|l| l.trim_start().starts_with('{')).unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(line)
        .map_err(|e| runtime_err("bench_ort.py", format!("bad JSON {line:?}: {e}")))?;
    let num = |k: &str| {
        v.get(k)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| runtime_err("bench_ort.py", format!("no {k}")))
    };
    Ok(OrtTiming {
        median_ms: num("median_ms")?,
        min_ms: num("min_ms")?,
        median_cpu_ms: num("median_cpu_ms")?,
        runs: num("runs")? as usize,
        peak_rss_mib: num("peak_rss_mib")?,
        base_rss_mib: num("base_rss_mib")?,
        threads: num("threads")? as usize,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trip_and_header_alignment() {
        for shape in [vec![5], vec![1, 1, 2, 3], vec![0, 4]] {
            let n = shape.iter().product();
            let a = Array { shape: shape.clone(), values: (0..n).map(|i| i as f32 - 0.5).collect() };
            let bytes = encode_npy(&a);
            let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            assert_eq!((10 + header_len) % 64, 0);
            assert_eq!(decode_npy(&bytes, "t").unwrap(), a);
        }
        let mut bytes = encode_npy(&Array { shape: vec![2], values: vec![1.0, 2.0] });
        bytes.pop();
        assert!(decode_npy(&bytes, "t").is_err());
        assert!(decode_npy(b"nonsense!!!!", "t").is_err());
    }
}
