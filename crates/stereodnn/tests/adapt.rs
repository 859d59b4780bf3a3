//! `stereodnn adapt` end to end: the real binary on the bundled Aloe pair with the tiny model and a
//! few steps (seconds), its refusals of bad input, and what an interrupted run leaves behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};
use stereodnn_train::adapt::{
    work_dir_for, KEY_ADAPT_BASE, KEY_ADAPT_INTERRUPTED, KEY_ADAPT_LOSS, KEY_ADAPT_PAIRS, KEY_ADAPT_STEPS,
    KEY_ADAPT_STEPS_RUN,
};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stereodnn"));
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

fn aloe(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/aloe").join(name)
}

/// `adapt` on Aloe with the tiny model: D = 16 and 96×64 crops keep a step near 0.1 s.
fn adapt(out: &Path, extra: &[&str]) -> Command {
    let mut c = bin();
    c.arg("adapt")
        .arg("--left")
        .arg(aloe("left.png"))
        .arg("--right")
        .arg(aloe("right.png"))
        .args(["--model", "tiny-synth-v6", "--max-disp", "16", "--crop", "96x64", "--quiet", "--out"])
        .arg(out)
        .args(extra);
    c
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(cmd: &mut Command) -> Output {
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{cmd:?} failed:\n{}", stderr(&o));
    o
}

fn meta(path: &Path) -> stereodnn_model::WeightsMeta {
    stereodnn_model::weights::read_meta(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every file under `dir`, recursively.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn adapting_aloe_writes_weights_that_infer_loads_with_their_provenance() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("aloe.safetensors");
    let o = ok(&mut adapt(&out, &["--steps", "3", "--val-every", "1"]));
    let text = stderr(&o);
    assert!(text.contains("photometric") && text.contains("LR-inconsistent"), "{text}");
    let m = meta(&out);
    assert_eq!(m.extra.get(KEY_ADAPT_BASE).map(String::as_str), Some("tiny-synth-v6"));
    assert_eq!(m.extra.get(KEY_ADAPT_STEPS_RUN).map(String::as_str), Some("3"));
    assert_eq!(m.extra.get(KEY_ADAPT_PAIRS).map(String::as_str), Some("1"));
    assert_eq!(m.extra.get(KEY_ADAPT_LOSS).map(String::as_str), Some("photo"));
    assert_eq!(m.extra.get(KEY_ADAPT_INTERRUPTED).map(String::as_str), Some("false"));
    let kept: u64 = m.extra[KEY_ADAPT_STEPS].parse().unwrap();
    assert!(kept <= 3, "kept step {kept}");
    assert_eq!(m.max_disp, 16);
    // The run's work folder goes with a normal end.
    assert!(!work_dir_for(&out).exists());
    assert_eq!(files_under(dir.path()), vec![out.clone()]);

    let inferred = dir.path().join("infer");
    ok(bin()
        .arg("infer")
        .arg("--left")
        .arg(aloe("left.png"))
        .arg("--right")
        .arg(aloe("right.png"))
        .arg("--model")
        .arg(&out)
        .arg("--out")
        .arg(&inferred));
    assert!(inferred.join("disparity.png").is_file());
    // And --check scores it without writing anything.
    let o = ok(bin()
        .args(["adapt", "--check", "--max-disp", "16", "--left"])
        .arg(aloe("left.png"))
        .arg("--right")
        .arg(aloe("right.png"))
        .arg("--model")
        .arg(&out));
    assert!(String::from_utf8_lossy(&o.stdout).starts_with("photometric "), "{o:?}");
}

#[test]
fn test_time_adapts_on_the_pair_then_infers_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tt");
    let o = ok(&mut adapt(&out, &["--test-time", "--steps", "2"]));
    assert!(stderr(&o).contains("inferred with the adapted weights"), "{}", stderr(&o));
    for f in ["disparity.png", "disparity.pfm", "disparity_color.png", "adapted.safetensors"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert_eq!(meta(&out.join("adapted.safetensors")).extra[KEY_ADAPT_STEPS_RUN], "2");
    assert!(!work_dir_for(&out.join("adapted.safetensors")).exists());
    // The pair it infers only: folders are refused before anything is written.
    let (l, r) = (dir.path().join("l"), dir.path().join("r"));
    for (d, shift) in [(&l, 2), (&r, 0)] {
        std::fs::create_dir_all(d).unwrap();
        write_png(&d.join("a.png"), 64, 48, shift);
    }
    let o = bin()
        .args(["adapt", "--test-time", "--quiet", "--model", "tiny-synth-v6", "--left"])
        .arg(&l)
        .arg("--right")
        .arg(&r)
        .arg("--out")
        .arg(dir.path().join("tt2"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--test-time"), "{}", stderr(&o));
    assert!(!dir.path().join("tt2").exists());
}

#[test]
fn sparse_depth_named_after_the_left_image_adds_the_lidar_term() {
    let dir = tempfile::tempdir().unwrap();
    // Aloe's truth stands in for a depth sensor's disparities: the file is named after `left.png`.
    let lidar = dir.path().join("lidar");
    std::fs::create_dir_all(&lidar).unwrap();
    std::fs::copy(aloe("gt_disp.png"), lidar.join("left.png")).unwrap();
    let out = dir.path().join("w.safetensors");
    ok(&mut adapt(&out, &["--steps", "2", "--lidar", lidar.to_str().unwrap()]));
    assert!(meta(&out).extra[KEY_ADAPT_LOSS].starts_with("lidar+photo"));
    // A file of another size is refused.
    write_png(&lidar.join("left.png"), 64, 48, 0);
    let o = adapt(&dir.path().join("v.safetensors"), &["--steps", "2", "--lidar", lidar.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

fn write_png(path: &Path, w: u32, h: u32, shift: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let v = ((x + shift).wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503)) >> 7;
        image::Rgb([v as u8, (v >> 8) as u8, (v >> 16) as u8])
    });
    img.save(path).unwrap();
}

/// Exit status 2, one line on stderr naming `needle`, and no file in `dir` but `keep`.
fn refused(case: &str, o: &Output, needle: &str, dir: &Path, keep: &[PathBuf]) {
    let text = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{case}: {:?}\n{text}", o.status);
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let errors: Vec<&&str> = lines.iter().filter(|l| l.starts_with("stereodnn: error: ")).collect();
    assert_eq!(errors.len(), 1, "{case}: want one error line:\n{text}");
    assert!(lines.iter().all(|l| l.starts_with("stereodnn: ")), "{case}: stray lines:\n{text}");
    assert!(!text.contains("panicked"), "{case}:\n{text}");
    assert!(errors[0].contains(needle), "{case}: {:?} lacks {needle:?}", errors[0]);
    let mut left = files_under(dir);
    left.retain(|p| !keep.iter().any(|k| p.starts_with(k)));
    assert!(left.is_empty(), "{case}: files left behind: {left:?}");
}

#[test]
fn bad_inputs_exit_2_with_one_line_and_leave_no_output() {
    let t = tempfile::tempdir().unwrap();
    let inputs = t.path().join("inputs");
    for d in ["empty_l", "empty_r", "seq_l", "seq_r"] {
        std::fs::create_dir_all(inputs.join(d)).unwrap();
    }
    let (l, r) = (inputs.join("l.png"), inputs.join("r_narrow.png"));
    write_png(&l, 64, 48, 2);
    write_png(&r, 60, 48, 0);
    // A sequence whose second pair has another size.
    write_png(&inputs.join("seq_l/a.png"), 64, 48, 2);
    write_png(&inputs.join("seq_r/a.png"), 64, 48, 0);
    write_png(&inputs.join("seq_l/b.png"), 48, 48, 2);
    write_png(&inputs.join("seq_r/b.png"), 48, 48, 0);
    std::fs::write(inputs.join("empty_l/notes.txt"), "no images").unwrap();
    let corrupt = inputs.join("corrupt.safetensors");
    std::fs::write(&corrupt, b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all").unwrap();
    let afile = inputs.join("afile");
    std::fs::write(&afile, "a regular file").unwrap();
    let keep = [inputs.clone()];

    let out_dir = t.path().join("out");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("w.safetensors");
    let run = |left: &Path, right: &Path, out: &Path, extra: &[&str]| {
        bin()
            .args(["adapt", "--quiet", "--steps", "2", "--left"])
            .arg(left)
            .arg("--right")
            .arg(right)
            .arg("--out")
            .arg(out)
            .args(extra)
            .output()
            .unwrap()
    };
    let aloe_run = |out: &Path, extra: &[&str]| run(&aloe("left.png"), &aloe("right.png"), out, extra);
    let tiny = ["--model", "tiny-synth-v6", "--max-disp", "16", "--crop", "96x64"];

    let o = run(&inputs.join("empty_l"), &inputs.join("empty_r"), &out, &tiny);
    refused("no pairs", &o, "no image here has a file of the same name", t.path(), &keep);
    let o = run(&l, &r, &out, &tiny);
    refused("mismatched sizes", &o, "r_narrow.png", t.path(), &keep);
    let o = run(&inputs.join("seq_l"), &inputs.join("seq_r"), &out, &tiny);
    refused("sizes across pairs", &o, "one camera", t.path(), &keep);
    let o = aloe_run(&out, &["--model", "missing.safetensors"]);
    refused("missing model", &o, "missing.safetensors", t.path(), &keep);
    let o = aloe_run(&out, &["--model", corrupt.to_str().unwrap()]);
    refused("corrupt model", &o, "corrupt.safetensors", t.path(), &keep);
    let o = aloe_run(&afile.join("w.safetensors"), &tiny);
    refused("output under a file", &o, "afile", t.path(), &keep);
    let o = aloe_run(&out_dir, &tiny);
    refused("output is a folder", &o, "is a folder", t.path(), &keep);
    let mut odd = tiny.to_vec();
    odd[3] = "15";
    let o = aloe_run(&out, &odd);
    refused("odd max disparity", &o, "15", t.path(), &keep);
    let mut wide = tiny.to_vec();
    wide[3] = "128";
    let o = aloe_run(&out, &wide);
    refused("D over the crop", &o, "crop", t.path(), &keep);
    let mut crop = tiny.to_vec();
    crop[5] = "96";
    let o = aloe_run(&out, &crop);
    refused("bad crop", &o, "expected WxH", t.path(), &keep);
    crop[5] = "400x64";
    let o = aloe_run(&out, &crop);
    refused("crop over the frame", &o, "larger than the 320×277 frames", t.path(), &keep);
    let o = aloe_run(&out, &[&tiny[..], &["--holdout", "1"]].concat());
    refused("all pairs held back", &o, "--holdout", t.path(), &keep);
    let o = aloe_run(&out, &[&tiny[..], &["--resume"]].concat());
    refused("nothing to resume", &o, "resume", t.path(), &keep);
    let o = aloe_run(&out, &[&tiny[..], &["--lidar", inputs.join("empty_l").to_str().unwrap()]].concat());
    refused("no LIDAR file", &o, "--lidar", t.path(), &keep);
}

fn kill(pid: u32, signal: &str) {
    let status = Command::new("kill").args([signal, &pid.to_string()]).status().unwrap();
    assert!(status.success(), "kill {signal} {pid}");
}

/// Waits until the run's work folder holds a checkpoint (written after the base model's check).
fn wait_for_checkpoint(child: &mut std::process::Child, work: &Path) {
    let t0 = Instant::now();
    while !work.join("checkpoints").join("latest").is_file() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before its first checkpoint");
        assert!(t0.elapsed() < Duration::from_secs(120), "no checkpoint after 120 s");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn ctrl_c_keeps_the_best_so_far_and_the_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w.safetensors");
    let work = work_dir_for(&out);
    let mut child = adapt(&out, &["--steps", "100000", "--val-every", "2"]).spawn().unwrap();
    wait_for_checkpoint(&mut child, &work);
    std::thread::sleep(Duration::from_millis(800));
    kill(child.id(), "-INT");
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("--resume"), "{}", stderr(&o));
    let m = meta(&out);
    assert_eq!(m.extra[KEY_ADAPT_INTERRUPTED], "true");
    let stopped: u64 = m.extra[KEY_ADAPT_STEPS_RUN].parse().unwrap();
    assert!((1..100000).contains(&stopped), "stopped at {stopped}");
    assert!(work.is_dir(), "the work folder stays for --resume");
    // A fresh run over it is refused; --resume continues to a new, higher budget.
    let o = adapt(&out, &["--steps", "3"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--resume"), "{}", stderr(&o));
    let target = (stopped + 2).to_string();
    ok(&mut adapt(&out, &["--steps", &target, "--val-every", "2", "--resume"]));
    let m = meta(&out);
    assert_eq!(m.extra[KEY_ADAPT_STEPS_RUN], target);
    assert_eq!(m.extra[KEY_ADAPT_INTERRUPTED], "false");
    assert!(!work.exists());
}

#[test]
fn a_killed_run_never_leaves_a_partial_weights_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w.safetensors");
    let work = work_dir_for(&out);
    // Kill moments varied from the clock, so that they land in steps, checks and writes.
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as u64;
    for k in 0..2u64 {
        let delay_ms = nanos / (k + 1) % 400;
        eprintln!("kill {k}: {delay_ms} ms after the first checkpoint");
        let extra: &[&str] = if k == 0 {
            &["--steps", "100000", "--val-every", "1"]
        } else {
            &["--steps", "100000", "--val-every", "1", "--resume"]
        };
        let mut child = adapt(&out, extra).spawn().unwrap();
        wait_for_checkpoint(&mut child, &work);
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().unwrap();
        let _ = child.wait();
        // No output yet (only Ctrl-C or the end writes it), and no half-written one.
        assert!(!out.exists(), "kill {k}: an output appeared");
        let stray: Vec<PathBuf> =
            files_under(dir.path()).into_iter().filter(|p| !p.starts_with(&work)).collect();
        assert!(stray.is_empty(), "kill {k}: {stray:?}");
    }
    // The kept checkpoint resumes to a loadable file.
    ok(&mut adapt(&out, &["--steps", "1", "--resume"]));
    stereodnn_model::weights::load(&out, &burn::tensor::Device::flex()).unwrap();
}
