//! ONNX Runtime through the Python helpers of this repository (`scripts/onnx_venv.sh`,
//! `scripts/ort_run.py`, `scripts/bench_ort.py`): run an exported graph on given inputs, and
//! time it. ONNX Runtime comes from PyPI into `<repo>/.venv`, created on first use.
//!
//! Arrays cross the process boundary as `.npy` files (float32, little-endian, C order).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::error::OnnxError;

/// The repository root, whose `scripts/` and `.venv` the helpers use: `STEREODNN_REPO` if set,
/// else the nearest folder holding `scripts/onnx_venv.sh` above the current directory, then
/// above the executable (a binary run from `target/…` of a checkout). Never the build machine's
/// path: a binary copied elsewhere must not reach into a checkout it was built from.
pub fn repo_root() -> Result<PathBuf, OnnxError> {
    if let Some(p) = std::env::var_os("STEREODNN_REPO") {
        return Ok(PathBuf::from(p));
    }
    let is_root = |d: &Path| d.join("scripts").join("onnx_venv.sh").is_file();
    let starts = [std::env::current_dir().ok(), std::env::current_exe().ok()];
    starts
        .iter()
        .flatten()
        .find_map(|start| start.ancestors().find(|d| is_root(d)).map(Path::to_path_buf))
        .ok_or_else(|| {
            runtime_err(
                "scripts/onnx_venv.sh",
                "not found above the current directory or the executable; run from a stereodnn checkout or set STEREODNN_REPO",
            )
        })
}

/// Path of a helper script under `<repo>/scripts/`.
pub fn script(name: &str) -> Result<PathBuf, OnnxError> {
    Ok(repo_root()?.join("scripts").join(name))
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
    let sh = script("onnx_venv.sh")?;
    let stdout = run_checked("scripts/onnx_venv.sh", Command::new("bash").arg(&sh))?;
    let python = stdout.lines().last().map(str::trim).unwrap_or_default();
    if python.is_empty() {
        return Err(runtime_err("scripts/onnx_venv.sh", "printed no python path"));
    }
    Ok(PathBuf::from(python))
}

pub use stereodnn_io::npy::NpyArray as Array;

/// The `.npy` bytes of `array`.
fn encode_npy(array: &Array) -> Vec<u8> {
    stereodnn_io::npy::encode_npy_array(array)
}

/// The array of `.npy` bytes that `what` wrote.
fn decode_npy(bytes: &[u8], what: &str) -> Result<Array, OnnxError> {
    stereodnn_io::npy::decode_npy_array(Path::new(what), bytes)
        .map_err(|e| runtime_err(what, format!("bad .npy: {e}")))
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
    cmd.arg(script("ort_run.py")?).arg("--model").arg(model);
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

/// One ONNX Runtime timing of a model (the summary `scripts/bench_ort.py` prints).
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

/// ONNX Runtime timing `model` on request in its own Python process (`scripts/bench_ort.py
/// --serve`), so that a caller can interleave these runs with its own and both sample the machine
/// over the same minutes: `threads` intra-op threads, one inter-op thread, sequential execution,
/// all graph optimizations, random inputs in [0, 1], one warm-up run before the first request.
pub struct OrtSession {
    child: std::process::Child,
    stdin: std::process::ChildStdin,
    stdout: std::io::BufReader<std::process::ChildStdout>,
}

impl std::fmt::Debug for OrtSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OrtSession(process {})", self.child.id())
    }
}

/// What the session's errors name.
const SERVE: &str = "bench_ort.py --serve";

impl OrtSession {
    /// Starts the process and waits until its session is loaded and warm.
    pub fn start(python: &Path, model: &Path, threads: usize) -> Result<OrtSession, OnnxError> {
        use std::process::Stdio;
        let mut child = Command::new(python)
            .arg(script("bench_ort.py")?)
            .arg("--serve")
            .arg("--model")
            .arg(model)
            .arg("--threads")
            .arg(threads.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| runtime_err(SERVE, format!("cannot start: {e}")))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(runtime_err(SERVE, "no pipes"));
        };
        let mut session = OrtSession { child, stdin, stdout: std::io::BufReader::new(stdout) };
        let ready = session.reply()?;
        if ready.get("ready").and_then(serde_json::Value::as_bool) != Some(true) {
            return Err(runtime_err(SERVE, format!("not ready: {ready}")));
        }
        Ok(session)
    }

    /// The next JSON line the process prints (lines that are not JSON objects, such as a
    /// library's notice, are passed over).
    fn reply(&mut self) -> Result<serde_json::Value, OnnxError> {
        use std::io::BufRead;
        loop {
            let mut line = String::new();
            let n =
                self.stdout.read_line(&mut line).map_err(|e| runtime_err(SERVE, format!("reading: {e}")))?;
            if n == 0 {
                let status = self.child.wait().map_or_else(|e| e.to_string(), |s| s.to_string());
                return Err(runtime_err(SERVE, format!("exited ({status}) without an answer")));
            }
            if line.trim_start().starts_with('{') {
                return serde_json::from_str(&line)
                    .map_err(|e| runtime_err(SERVE, format!("bad JSON {line:?}: {e}")));
            }
        }
    }

    fn request(&mut self, line: &str) -> Result<serde_json::Value, OnnxError> {
        use std::io::Write;
        // The CLI leaves SIGPIPE at its default, so writing to a process that has died (the
        // kernel's out-of-memory killer, say) would end this one without a word: ask first.
        if let Ok(Some(status)) = self.child.try_wait() {
            return Err(runtime_err(SERVE, format!("exited ({status}) before the request {line:?}")));
        }
        writeln!(self.stdin, "{line}")
            .and_then(|()| self.stdin.flush())
            .map_err(|e| runtime_err(SERVE, format!("writing: {e}")))?;
        self.reply()
    }

    /// At least `min_runs` timed runs, more while `budget_s` seconds of timing are left, at
    /// most `max_runs` unless `min_runs` asks for more; returns their wall milliseconds.
    pub fn time(&mut self, min_runs: usize, budget_s: f64, max_runs: usize) -> Result<Vec<f64>, OnnxError> {
        if !(budget_s >= 0.0 && budget_s.is_finite()) {
            return Err(runtime_err(SERVE, format!("time budget {budget_s} s: want a finite number ≥ 0")));
        }
        let v = self.request(&format!("time {min_runs} {budget_s} {max_runs}"))?;
        let bad = || runtime_err(SERVE, format!("no list of times in {v}"));
        let times = v.get("times_ms").and_then(serde_json::Value::as_array).ok_or_else(bad)?;
        times.iter().map(|t| t.as_f64().ok_or_else(bad)).collect()
    }

    /// Ends the process; the timing of every run it made.
    pub fn finish(mut self) -> Result<OrtTiming, OnnxError> {
        let v = self.request("done")?;
        let status = self.child.wait().map_err(|e| runtime_err(SERVE, e.to_string()))?;
        if !status.success() {
            return Err(runtime_err(SERVE, format!("{status}")));
        }
        let num = |k: &str| {
            v.get(k).and_then(serde_json::Value::as_f64).ok_or_else(|| runtime_err(SERVE, format!("no {k}")))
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
}

impl Drop for OrtSession {
    fn drop(&mut self) {
        // A session dropped on an error path must not leave its process behind.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Most timed runs of [`bench_model`] (`MAX_RUNS` of `scripts/bench_ort.py`).
pub const MAX_RUNS: usize = 1000;

/// Times `model` in ONNX Runtime in a fresh Python process ([`OrtSession`]): at least `min_runs`
/// timed runs after one warm-up, more while `budget_s` seconds of timing are not used up (at
/// most [`MAX_RUNS`] unless `min_runs` asks for more).
pub fn bench_model(
    python: &Path,
    model: &Path,
    threads: usize,
    min_runs: usize,
    budget_s: f64,
) -> Result<OrtTiming, OnnxError> {
    let mut session = OrtSession::start(python, model, threads)?;
    session.time(min_runs, budget_s, MAX_RUNS)?;
    session.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_is_found_from_inside_it_and_never_from_the_build_path() {
        let here = std::env::current_dir().unwrap();
        let root = repo_root().unwrap();
        assert!(here.starts_with(&root) && root.join("scripts/onnx_venv.sh").is_file(), "{}", root.display());
        assert!(script("ort_run.py").unwrap().is_file());
        assert!(!include_str!("ort.rs").contains(concat!("CARGO_MANIFEST", "_DIR")));
    }
}
