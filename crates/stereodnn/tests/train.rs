//! `stereodnn train` end to end: the real binary, killed with SIGKILL, resumed, compared bit for bit.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stereodnn"));
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

/// A tiny run: 48×24 synthetic pairs, 32×24 crops, D = 8, `steps` steps, checkpoints every `every`.
fn write_config(dir: &Path, steps: u64, every: u64) -> PathBuf {
    let path = dir.join("run.toml");
    let text = format!(
        r#"
[model]
preset = "tiny"
max_disp = 8

[data.train]
kind = "synthetic"
count = 6
width = 48
height = 24
seed = 3

[data.val]
kind = "synthetic"
count = 1
width = 48
height = 24
seed = 4

[batch]
size = 1
crop_width = 32
crop_height = 24

[loss]
preset = "lidar+photo"

[optim]
lr = 1e-3

[run]
steps = {steps}
seed = 11
val_every = 0
checkpoint_every = {every}
keep_checkpoints = 100
progress = false
"#
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn run_ok(cmd: &mut Command) {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{:?} failed: {}", cmd, String::from_utf8_lossy(&out.stderr));
}

fn weights(path: &Path) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let (net, _) = stereodnn_model::weights::load(path, &burn::tensor::Device::flex()).unwrap();
    stereodnn_model::weights::named_tensors(&net)
}

fn final_weights(run: &Path, step: u64) -> PathBuf {
    run.join("checkpoints").join(format!("step-{step:08}")).join("weights.safetensors")
}

fn assert_same_weights(a: &Path, b: &Path) {
    let (wa, wb) = (weights(a), weights(b));
    assert_eq!(wa.len(), wb.len());
    for ((na, sa, va), (nb, sb, vb)) in wa.iter().zip(&wb) {
        assert_eq!((na, sa), (nb, sb));
        let max_diff = va.iter().zip(vb).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(va == vb, "{na}: weights differ (max |Δ| = {max_diff:e})");
    }
}

fn latest(run: &Path) -> Option<String> {
    std::fs::read_to_string(run.join("checkpoints").join("latest")).ok().map(|s| s.trim().to_string())
}

fn sigkill(child: &mut Child) {
    // std's Child::kill sends SIGKILL on Unix.
    child.kill().unwrap();
    let status = child.wait().unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(9), "the process was killed, not finished ({status:?})");
    }
}

#[test]
fn sigkill_after_a_checkpoint_then_resume_gives_the_same_weights_as_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let (n, half) = (16u64, 8u64);
    let cfg = write_config(dir.path(), n, half);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));

    // N steps in one go.
    run_ok(bin().args(["train", "--quiet", "--config"]).arg(&cfg).arg("--out").arg(&a));

    // N/2, SIGKILL as soon as the checkpoint is there, then N/2 more with --resume.
    let mut child =
        bin().args(["train", "--quiet", "--config"]).arg(&cfg).arg("--out").arg(&b).spawn().unwrap();
    let t0 = Instant::now();
    while latest(&b).as_deref() != Some("step-00000008") {
        assert!(child.try_wait().unwrap().is_none(), "training ended before its step-8 checkpoint");
        assert!(t0.elapsed() < Duration::from_secs(60), "no checkpoint after 60 s");
        std::thread::sleep(Duration::from_millis(2));
    }
    sigkill(&mut child);
    assert!(!final_weights(&b, n).exists(), "the kill came after the end of the run");
    run_ok(bin().args(["train", "--quiet", "--resume"]).arg(&b));

    assert_same_weights(&final_weights(&a, n), &final_weights(&b, n));
    // The resumed log has each step exactly once, with the same losses as the uninterrupted run.
    let losses = |run: &Path| -> Vec<(u64, String)> {
        std::fs::read_to_string(run.join("train.jsonl"))
            .unwrap()
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter(|v| v["kind"] == "train")
            .map(|v| (v["step"].as_u64().unwrap(), v["loss"].to_string()))
            .collect()
    };
    let (la, lb) = (losses(&a), losses(&b));
    assert_eq!(la.len(), n as usize);
    assert_eq!(la, lb);
    // best.safetensors is loadable weights.
    weights(&b.join("best.safetensors"));
}

#[test]
fn sigkill_at_random_moments_never_leaves_a_corrupt_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let n = 12u64;
    let cfg = write_config(dir.path(), n, 1);
    let run = dir.path().join("run");
    // Delays after the first checkpoint, varied from the clock so that kills land in different phases
    // (data, forward, backward, inside a checkpoint write); printed for reproduction.
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as u64;
    let mut resumed = false;
    for k in 0..3u64 {
        let delay_ms = 5 + (nanos / (k + 1)) % 120;
        eprintln!("kill {k}: {delay_ms} ms after the next checkpoint");
        let mut cmd = bin();
        cmd.args(["train", "--quiet"]);
        if resumed {
            cmd.arg("--resume").arg(&run);
        } else {
            cmd.arg("--config").arg(&cfg).arg("--out").arg(&run);
        }
        let before = latest(&run);
        let mut child = cmd.spawn().unwrap();
        let t0 = Instant::now();
        while latest(&run) == before {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "no checkpoint after 60 s");
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(delay_ms));
        let _ = child.kill();
        let _ = child.wait();
        resumed = true;
        // Every checkpoint on disk is complete and loads.
        let root = run.join("checkpoints");
        let all = stereodnn_train::checkpoint::list_checkpoints(&root).unwrap();
        assert!(!all.is_empty());
        for (step, ck) in all {
            let device = burn::tensor::Device::flex().autodiff();
            let cfg = stereodnn_train::trainer::resume_config(&ck, &[]).unwrap();
            let optim = stereodnn_train::trainer::optimizer(&cfg);
            let loaded = stereodnn_train::checkpoint::load_checkpoint(&ck, &device, optim)
                .unwrap_or_else(|e| panic!("checkpoint {step} after kill {k}: {e}"));
            assert_eq!(loaded.state.step, step);
        }
    }
    run_ok(bin().args(["train", "--quiet", "--resume"]).arg(&run));
    assert!(final_weights(&run, n).is_file());
}

#[test]
fn bad_configs_fail_with_one_clear_line() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), 4, 2);
    for (args, needle) in [
        (vec!["--set", "model.max_disp=7"], "model.max_disp"),
        (vec!["--set", "loss.preset=unsupervised"], "loss.preset"),
        (vec!["--set", "run.stepz=3"], "stepz"),
    ] {
        let out = bin().args(["train", "--quiet", "--config"]).arg(&cfg).args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.starts_with("stereodnn: error:") && err.contains(needle), "{args:?}: {err}");
    }
    let out = bin().args(["train", "--resume"]).arg(dir.path().join("missing")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = bin().args(["train", "--config"]).arg(dir.path().join("missing.toml")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.toml"));
}

#[test]
fn average_of_a_run_is_the_mean_of_its_kept_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), 6, 2);
    let run = dir.path().join("run");
    run_ok(bin().args(["train", "--quiet", "--config"]).arg(&cfg).arg("--out").arg(&run));
    let avg = dir.path().join("avg.safetensors");
    let out = bin().args(["average", "--out"]).arg(&avg).arg(&run).stdout(Stdio::piped()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("averaged 3 weights files of tiny D=8 (training steps 2, 4, 6)"), "{text}");

    let sources: Vec<_> = [2, 4, 6].map(|s| weights(&final_weights(&run, s))).into();
    let mean = weights(&avg);
    assert_eq!(mean.len(), sources[0].len());
    let mut moved = false;
    for (i, (name, _, values)) in mean.iter().enumerate() {
        for (j, v) in values.iter().enumerate() {
            let naive = sources.iter().map(|w| w[i].2[j] as f64).sum::<f64>() / 3.0;
            assert!((*v as f64 - naive).abs() <= 1e-6 * naive.abs().max(1.0), "{name}[{j}]: {v} vs {naive}");
            moved |= sources[0][i].2[j] != sources[2][i].2[j];
        }
    }
    assert!(moved, "training changed no weight, so the test shows nothing");
    // The same mean from the checkpoint folders named one by one.
    let again = dir.path().join("again.safetensors");
    let ck = |s: u64| final_weights(&run, s).parent().unwrap().to_path_buf();
    run_ok(bin().args(["average", "--out"]).arg(&again).arg(ck(2)).arg(ck(4)).arg(final_weights(&run, 6)));
    assert_same_weights(&again, &avg);

    // Fewer than two files, a file given twice, a missing input: exit 2, nothing written.
    let bad = dir.path().join("bad.safetensors");
    for inputs in [vec![ck(2)], vec![ck(2), final_weights(&run, 2)], vec![ck(2), dir.path().join("missing")]]
    {
        let out = bin().args(["average", "--out"]).arg(&bad).args(&inputs).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{inputs:?}");
        assert!(String::from_utf8_lossy(&out.stderr).starts_with("stereodnn: error:"));
        assert!(!bad.exists(), "{inputs:?} left a file behind");
    }
}
