//! End-to-end tests of `stereodnn eval`.
//!
//! 1. On a set written by `stereodnn synth`, eval's per-image counts equal those of
//!    `stereodnn score` run on each saved prediction, and eval's totals and percentages equal the
//!    score counts summed by hand (ratio of sums).
//! 2. `infer --scale S` writes the very prediction that `eval --scale S` scores.
//! 3. A KITTI 2015 layout written here goes through `--submit`: the submitted 16-bit PNGs score
//!    exactly as eval scored the predictions, and a `testing/` split is submitted at each
//!    image's own size.
//! 4. A folder of pairs without truth is ranked by the photometric error, at any `--scale`.
//!
//! The model is a Tiny network with random weights, saved by `stereodnn_model::weights::save`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use stereodnn_core::DisparityMap;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stereodnn"))
}

/// Runs the binary, asserts success, returns stdout.
fn run_ok(args: &[&str]) -> String {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "stereodnn {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A Tiny network (max disparity 16) with random weights.
fn random_model(dir: &Path) -> PathBuf {
    use stereodnn_model::weights::{save, WeightsMeta};
    use stereodnn_model::{Preset, StereoNetConfig};
    let device = stereodnn_model::device_from_name("cpu").unwrap();
    let net = StereoNetConfig::preset(Preset::Tiny, 16).init(&device);
    let path = dir.join("tiny-random.safetensors");
    save(&net, &path, &WeightsMeta::for_config(net.config())).unwrap();
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `stereodnn synth` of `count` pairs of `width × height`, max disparity 14, into `dir/synth`.
fn synth_set(dir: &Path, count: &str, width: &str, height: &str, extra: &[&str]) -> PathBuf {
    let synth = dir.join("synth");
    let args = [
        "synth",
        "--out",
        s(&synth),
        "--count",
        count,
        "--width",
        width,
        "--height",
        height,
        "--max-disp",
        "14",
    ];
    run_ok(&[&args[..], extra].concat());
    synth
}

/// `stereodnn score --json` of one prediction against a KITTI-layout folder's truth.
fn score(pred: &Path, training: &Path, file: &str) -> Value {
    let gt = training.join("disp_occ_0").join(file);
    let noc = training.join("disp_noc_0").join(file);
    let obj = training.join("obj_map").join(file);
    let text = run_ok(&[
        "score",
        "--pred",
        s(pred),
        "--gt",
        s(&gt),
        "--noc-mask",
        s(&noc),
        "--obj-map",
        s(&obj),
        "--json",
    ]);
    serde_json::from_str(&text).unwrap()
}

/// Sums the numeric leaves of counters (`{"kitti": {...}, "middlebury": {...}, "epe": {...}}`).
fn add_counts(total: &mut Value, c: &Value) {
    match (total, c) {
        (Value::Object(t), Value::Object(c)) => {
            for (k, v) in c {
                add_counts(t.entry(k.clone()).or_insert(Value::Null), v);
            }
        }
        (Value::Array(t), Value::Array(c)) => {
            for (t, c) in t.iter_mut().zip(c) {
                add_counts(t, c);
            }
        }
        (t @ Value::Null, c) => *t = c.clone(),
        (t, c) => {
            *t = if let (Some(a), Some(b)) = (t.as_u64(), c.as_u64()) {
                Value::from(a + b)
            } else {
                Value::from(t.as_f64().unwrap() + c.as_f64().unwrap())
            }
        }
    }
}

fn f(v: &Value, path: &[&str]) -> f64 {
    path.iter().fold(v, |v, k| &v[*k]).as_f64().unwrap_or_else(|| panic!("{path:?} missing in {v}"))
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(1.0)
}

/// The percentages a region's summed counters give, computed here from the definitions.
fn check_region(summary: &Value, counts: &Value) {
    let pct = |num: &[&str], den: &[&str]| 100.0 * f(counts, num) / f(counts, den);
    let cases = [
        ("d1_bg_pct", pct(&["kitti", "outliers_bg"], &["kitti", "pixels_bg"])),
        ("d1_all_pct", pct(&["kitti", "outliers_all"], &["kitti", "pixels_all"])),
        ("density_pct", pct(&["kitti", "pixels_est"], &["kitti", "pixels_all"])),
        ("epe_px", f(counts, &["epe", "sum_abs_err_px"]) / f(counts, &["epe", "pixels"])),
        ("bad_1_pct", pct(&["epe", "bad_1"], &["epe", "pixels"])),
        ("bad_3_pct", pct(&["epe", "bad_3"], &["epe", "pixels"])),
    ];
    for (key, want) in cases {
        let got = f(summary, &[key]);
        assert!(close(got, want), "{key}: eval says {got}, the summed score counts give {want}");
    }
    if f(counts, &["kitti", "pixels_fg"]) > 0.0 {
        let want = pct(&["kitti", "outliers_fg"], &["kitti", "pixels_fg"]);
        assert!(close(f(summary, &["d1_fg_pct"]), want));
    }
}

#[test]
fn eval_equals_score_image_by_image_on_a_synthetic_set() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let synth = synth_set(dir.path(), "4", "128", "64", &["--seed", "5", "--quiet"]);
    let out = dir.path().join("out");
    let text = run_ok(&[
        "eval",
        "--dataset",
        "synthetic",
        "--root",
        s(&synth),
        "--model",
        s(&model),
        "--out",
        s(&out),
        "--save-pred",
        "--json",
    ]);
    let report: Value = serde_json::from_str(&text).unwrap();
    let m = &report["models"][0];
    assert_eq!(m["model"], "tiny-random");
    assert_eq!(m["images_scored"], 4);
    let images = m["images"].as_array().unwrap();
    assert_eq!(images.len(), 4);

    let training = synth.join("training");
    let (mut all, mut noc) = (Value::Null, Value::Null);
    for img in images {
        let name = img["name"].as_str().unwrap();
        let pred = out.join("tiny-random/pred").join(format!("{name}.pfm"));
        let scored = score(&pred, &training, &format!("{name}.png"));
        // Per image: every counter identical (the error sums too: same f32 inputs, same order).
        assert_eq!(scored["counts"]["all"], img["counts"]["all"], "{name} (all)");
        assert_eq!(scored["counts"]["noc"], img["counts"]["noc"], "{name} (noc)");
        assert_eq!(scored["summary"], img["summary"], "{name}");
        add_counts(&mut all, &scored["counts"]["all"]);
        add_counts(&mut noc, &scored["counts"]["noc"]);
    }
    // Dataset: the hand-summed counts are eval's totals, and its values are their ratios.
    for (mine, theirs) in [(&all, &m["totals_all"]), (&noc, &m["totals_noc"])] {
        for key in ["outliers_bg", "pixels_bg", "outliers_fg", "pixels_fg", "outliers_all", "pixels_all"] {
            assert_eq!(mine["kitti"][key], theirs["kitti"][key], "{key}");
        }
        assert_eq!(mine["epe"]["bad_3"], theirs["epe"]["bad_3"]);
        assert_eq!(mine["middlebury"]["bad"], theirs["middlebury"]["bad"]);
        assert!(close(f(mine, &["epe", "sum_abs_err_px"]), f(theirs, &["epe", "sum_abs_err_px"])));
    }
    check_region(&m["summary"]["all"], &all);
    check_region(&m["summary"]["noc"], &noc);
    assert!(f(&all, &["kitti", "pixels_all"]) > 4.0 * 128.0 * 64.0 * 0.9, "the truth should be dense");

    // The --out folder: metrics.json as printed, a CSV row per image, an error map per image, and a
    // page whose every image exists.
    let saved: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(saved, report);
    let csv = std::fs::read_to_string(out.join("tiny-random/per_image.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    let epe: Vec<f64> = csv.lines().skip(1).map(|l| l.split(',').nth(10).unwrap().parse().unwrap()).collect();
    assert!(epe.windows(2).all(|w| w[0] >= w[1]), "CSV not sorted worst first: {epe:?}");
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    let srcs: Vec<&str> = html.split("src=\"").skip(1).map(|t| &t[..t.find('"').unwrap()]).collect();
    assert_eq!(srcs.len(), 12);
    for src in srcs {
        assert!(out.join(src).is_file(), "{src} is missing");
    }

    // The table: one row for the model, with the EPE of the totals.
    let table =
        run_ok(&["eval", "--dataset", "synthetic", "--root", s(&synth), "--model", s(&model), "--quiet"]);
    let epe = format!("{:.3}", f(&m["summary"]["all"], &["epe_px"]));
    assert!(table.lines().any(|l| l.starts_with("tiny-random") && l.contains(&epe)), "{table}");
}

#[test]
fn infer_at_a_scale_predicts_what_eval_at_that_scale_scores() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    // 128×64 at 0.75 runs the network at 96×48: a factor where nearest-centre and evaldisp's floor
    // sampling pick different source pixels, so two resamplers could not both pass.
    let synth = synth_set(dir.path(), "2", "128", "64", &["--seed", "8", "--quiet"]);
    let out = dir.path().join("eval");
    let args = ["eval", "--dataset", "synthetic", "--root", s(&synth), "--model", s(&model)];
    let scaled = ["--scale", "0.75", "--max-disp", "16"];
    run_ok(&[&args[..], &scaled, &["--out", s(&out), "--save-pred", "--quiet"]].concat());
    let training = synth.join("training");
    for name in ["000000_10", "000001_10"] {
        let file = format!("{name}.png");
        let infer_out = dir.path().join(format!("infer-{name}"));
        run_ok(&[
            "infer",
            "--left",
            s(&training.join("image_2").join(&file)),
            "--right",
            s(&training.join("image_3").join(&file)),
            "--model",
            s(&model),
            "--scale",
            "0.75",
            "--max-disp",
            "16",
            "--out",
            s(&infer_out),
        ]);
        let read = |p: PathBuf| stereodnn_io::pfm::read_pfm(&p).unwrap();
        let inferred: DisparityMap = read(infer_out.join("disparity.pfm"));
        let evaluated = read(out.join("tiny-random/pred").join(format!("{name}.pfm")));
        assert_eq!((inferred.width(), inferred.height()), (128, 64));
        assert_eq!(inferred.values_px(), evaluated.values_px(), "{name}");
        assert_eq!(inferred.valid(), evaluated.valid(), "{name}");
    }
}

#[test]
fn the_readout_and_the_refinement_reach_both_engines_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let synth = synth_set(dir.path(), "1", "96", "48", &["--seed", "12", "--quiet"]);
    let image = |view: &str| synth.join("training").join(view).join("000000_10.png");
    let (left, right) = (image("image_2"), image("image_3"));
    let infer = |tag: &str, extra: &[&str]| -> Vec<f32> {
        let out = dir.path().join(format!("infer-{tag}"));
        let args =
            ["infer", "--left", s(&left), "--right", s(&right), "--model", s(&model), "--max-disp", "16"];
        run_ok(&[&args[..], extra, &["--out", s(&out)]].concat());
        stereodnn_io::pfm::read_pfm(&out.join("disparity.pfm")).unwrap().values_px().to_vec()
    };
    // The mirrored pair pooled (`mirror-median`), without the border fill, for the library check below.
    let peak = infer("peak", &["--refine", "mirror-median", "--no-border-fill"]);
    let default = infer("default", &[]);
    // `median` is the weighted median of the network's own map, guided by the left image.
    let raw = infer("raw", &["--refine", "none"]);
    let single = infer("median", &["--refine", "median", "--no-border-fill"]);
    let guide = stereodnn_io::read_image(&left).unwrap();
    let raw_map = DisparityMap::from_dense(96, 48, raw.clone()).unwrap();
    let filter = stereodnn_refine::WeightedMedian::DEFAULT;
    // Both are followed by the plane fits over plain segments unless --no-planes.
    let planes = stereodnn_refine::SegmentPlanes::DEFAULT;
    let refined = filter.apply(&raw_map, &guide).unwrap();
    let unplaned = infer("median-no-planes", &["--refine", "median", "--no-planes", "--no-border-fill"]);
    assert_eq!(refined.values_px(), &unplaned[..], "infer's median is not the library's");
    let planed = planes.apply(&refined, &guide).unwrap();
    assert_eq!(planed.values_px(), &single[..], "infer's median and planes are not the library's");
    // The default is `median` with the out-of-view fill of the left border last.
    let filled = stereodnn_refine::OutOfViewFill::DEFAULT.apply(&planed).unwrap();
    assert_eq!(filled.values_px(), &default[..], "infer's default is not the library's median, planes, fill");
    assert!(raw != single, "the refinement changed nothing");
    // `mirror-median` pools the mirrored pair's estimate into the same filter, each vote weighted
    // by the network's confidence.
    let readout = stereodnn_core::Readout::Peak { radius_px: stereodnn_core::Readout::DEFAULT_RADIUS_PX };
    let net = stereodnn_runtime::Network::load(&model, None).unwrap().with_readout(readout);
    let mut engine = stereodnn_runtime::Engine::new(net);
    let right_img = stereodnn_io::read_image(&right).unwrap();
    let first = engine.infer_view_with_confidence(&guide, &right_img, stereodnn_runtime::View::Left).unwrap();
    assert_eq!(first.disparity.values_px(), &raw[..]);
    let second = engine.infer_mirrored_with_confidence(&guide, &right_img).unwrap();
    let pooled = filter.apply_votes(&[first.vote(), second.vote()], &guide).unwrap();
    let pooled = planes.apply(&pooled, &guide).unwrap();
    assert_eq!(pooled.values_px(), &peak[..], "infer's mirror-median is not the library's");
    assert!(single != peak, "the mirrored pair changed nothing");
    let colour_only = filter.apply_pooled(&[&first.disparity, &second.disparity], &guide).unwrap();
    let colour_only = planes.apply(&colour_only, &guide).unwrap();
    assert!(colour_only.values_px() != &peak[..], "the confidences changed nothing");
    let narrow = infer(
        "narrow",
        &[
            "--refine",
            "mirror-median",
            "--no-border-fill",
            "--refine-radius-px",
            "1",
            "--refine-sigma-color",
            "5",
        ],
    );
    assert!(narrow != peak, "--refine-radius-px / --refine-sigma-color are ignored");
    let full = infer("full", &["--readout", "full"]);
    // The median keeps the taps' whole values; the plane fits would not.
    let argmax = infer("argmax", &["--peak-radius-px", "0", "--no-planes"]);
    let gap = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(gap(&default, &full) > 0.1, "the default (peak) readout equals the full one");
    assert!(argmax.iter().all(|d| d.fract() == 0.0), "radius 0 is the plain argmax");
    // The Burn model reads out alike. Only the full readout without refinement is close
    // everywhere: the peak readout may flip where two disparities nearly tie, and the weighted
    // median may pick a neighbour's vote where two nearly tie in weight (the random weights
    // differ per run, so some runs have such ties), so compare the median gap there.
    let full_raw = infer("full-raw", &["--readout", "full", "--refine", "none"]);
    let full_burn_raw =
        infer("full-burn-raw", &["--readout", "full", "--engine", "burn", "--refine", "none"]);
    let gap_raw = gap(&full_raw, &full_burn_raw);
    assert!(gap_raw < 1e-3, "full, unrefined: runtime and Burn differ by {gap_raw}");
    let median_gap = |a: &[f32], b: &[f32]| {
        let mut diffs: Vec<f32> = a.iter().zip(b).map(|(x, y)| (x - y).abs()).collect();
        diffs.sort_by(f32::total_cmp);
        diffs[diffs.len() / 2]
    };
    let full_burn = infer("full-burn", &["--readout", "full", "--engine", "burn"]);
    assert!(full_burn_raw != full_burn, "the Burn engine skips the refinement");
    let full_median = median_gap(&full, &full_burn);
    assert!(full_median < 1e-3, "full: runtime and Burn differ, median {full_median}");
    let peak_burn = infer("peak-burn", &["--engine", "burn"]);
    let peak_median = median_gap(&default, &peak_burn);
    assert!(peak_median < 1e-3, "peak: runtime and Burn differ, median {peak_median}");
    // eval scores what infer writes, readout included.
    let out = dir.path().join("eval");
    for (readout, want) in [("full", &full), ("peak", &default)] {
        let args = ["eval", "--dataset", "synthetic", "--root", s(&synth), "--model", s(&model)];
        let opts = ["--max-disp", "16", "--readout", readout, "--save-pred", "--quiet", "--out", s(&out)];
        let table = run_ok(&[&args[..], &opts].concat());
        assert!(table.contains("ms/img includes the weighted median (radius 3 px"), "{table}");
        let pred = stereodnn_io::pfm::read_pfm(&out.join("tiny-random/pred/000000_10.pfm")).unwrap();
        assert_eq!(pred.values_px(), &want[..], "{readout}");
        // metrics.json says how its predictions were made.
        let metrics: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
        let inference = &metrics["inference"];
        assert!(
            inference["refinement"].as_str().unwrap().starts_with("weighted median (radius 3 px"),
            "{inference}"
        );
        let want_readout =
            if readout == "full" { "full soft argmax" } else { "soft argmax within ±6 px of the peak" };
        assert_eq!(inference["readout"], want_readout, "{inference}");
    }
}

#[test]
fn a_folder_without_truth_is_scored_photometrically_at_any_scale() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let synth = synth_set(dir.path(), "2", "96", "48", &[]);
    let folder = dir.path().join("pairs");
    std::fs::create_dir(&folder).unwrap();
    for name in ["000000_10", "000001_10"] {
        let training = synth.join("training");
        std::fs::copy(
            training.join("image_2").join(format!("{name}.png")),
            folder.join(format!("{name}_left.png")),
        )
        .unwrap();
        std::fs::copy(
            training.join("image_3").join(format!("{name}.png")),
            folder.join(format!("{name}_right.png")),
        )
        .unwrap();
    }
    let eval = |scale: &str| -> Value {
        let args = ["eval", "--dataset", "folder", "--root", s(&folder), "--model", s(&model), "--json"];
        serde_json::from_str(&run_ok(&[&args[..], &["--scale", scale, "--quiet"]].concat())).unwrap()
    };
    for scale in ["1", "0.75"] {
        let report = eval(scale);
        assert_eq!(report["ranked_by"], "photometric error (no truth)");
        let m = &report["models"][0];
        assert_eq!((m["images_run"].as_u64(), m["images_scored"].as_u64()), (Some(2), Some(0)));
        assert_eq!(m["scale"].as_f64(), scale.parse().ok());
        let photo = m["photometric"].as_f64().unwrap();
        assert!(photo > 0.0 && photo < 1.0, "{photo}");
        for img in m["images"].as_array().unwrap() {
            assert!(img["summary"].is_null());
            assert!(img["photometric"]["pixels"].as_u64().unwrap() > 0, "{img}");
            assert_eq!((img["width"].as_u64(), img["height"].as_u64()), (Some(96), Some(48)));
        }
    }
    // --downscale N is --scale 1/N.
    let args = ["eval", "--dataset", "folder", "--root", s(&folder), "--model", s(&model), "--json"];
    let halved: Value =
        serde_json::from_str(&run_ok(&[&args[..], &["--downscale", "2", "--quiet"]].concat())).unwrap();
    let half = eval("0.5");
    assert_eq!(halved["models"][0]["scale"], 0.5);
    assert_eq!(halved["models"][0]["totals_photometric"], half["models"][0]["totals_photometric"]);
    // The table shows the photometric block only, and bad scales are refused with status 2.
    let table =
        run_ok(&["eval", "--dataset", "folder", "--root", s(&folder), "--model", s(&model), "--quiet"]);
    assert!(table.contains("photometric") && !table.contains("EPE px"), "{table}");
    for bad in [&["--scale", "0"][..], &["--scale", "5"], &["--scale", "0.5", "--downscale", "2"]] {
        let args = ["eval", "--dataset", "folder", "--root", s(&folder), "--model", s(&model)];
        let out = bin().args([&args[..], bad].concat()).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

/// Deterministic bytes (64-bit LCG).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        self.0 >> 33
    }
}

/// Writes a KITTI 2015 frame: textured pair with a right view shifted by ~6 px, semi-dense truth
/// (holes), a noc subset, an object map; `with_truth = false` for `testing/`.
fn write_frame(split: &Path, id: &str, w: usize, h: usize, seed: u64, with_truth: bool) {
    let mut rng = Lcg(seed);
    let tex: Vec<u8> = (0..(w + 8) * h * 3).map(|_| (rng.next() % 256) as u8).collect();
    let view = |shift: usize| -> Vec<u8> {
        let mut out = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let i = (y * (w + 8) + x + shift) * 3;
                out.extend_from_slice(&tex[i..i + 3]);
            }
        }
        out
    };
    let file = format!("{id}_10.png");
    for (folder, shift) in [("image_2", 0), ("image_3", 6)] {
        std::fs::create_dir_all(split.join(folder)).unwrap();
        stereodnn_io::write_rgb_png(&split.join(folder).join(&file), w, h, &view(shift)).unwrap();
    }
    if !with_truth {
        return;
    }
    let (mut values, mut valid, mut noc, mut obj) = (vec![], vec![], vec![], vec![]);
    for y in 0..h {
        for x in 0..w {
            values.push(2.0 + (x as f32 * 0.37 + y as f32 * 0.11) % 12.0);
            valid.push(rng.next() % 10 < 7);
            noc.push(x > 4);
            obj.push(u8::from(y < h / 3 && x > w / 2));
        }
    }
    let occ = DisparityMap::new(w, h, values, valid).unwrap();
    for (folder, map) in [("disp_occ_0", occ.clone()), ("disp_noc_0", occ.masked(&noc).unwrap())] {
        std::fs::create_dir_all(split.join(folder)).unwrap();
        stereodnn_io::write_kitti_disparity(&split.join(folder).join(&file), &map).unwrap();
    }
    std::fs::create_dir_all(split.join("obj_map")).unwrap();
    image::GrayImage::from_raw(w as u32, h as u32, obj)
        .unwrap()
        .save(split.join("obj_map").join(&file))
        .unwrap();
}

#[test]
fn kitti_submission_round_trips_through_score() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let root = dir.path().join("kitti");
    let training = root.join("training");
    // KITTI's widths differ from frame to frame: so do these.
    write_frame(&training, "000000", 100, 40, 1, true);
    write_frame(&training, "000001", 97, 37, 2, true);
    write_frame(&root.join("testing"), "000000", 90, 38, 3, false);
    write_frame(&root.join("testing"), "000001", 101, 41, 4, false);

    let sub = dir.path().join("sub");
    let text = run_ok(&[
        "eval",
        "--dataset",
        "kitti2015",
        "--root",
        s(&root),
        "--subset",
        "training",
        "--model",
        s(&model),
        "--submit",
        s(&sub),
        "--json",
    ]);
    let report: Value = serde_json::from_str(&text).unwrap();
    let m = &report["models"][0];
    assert_eq!(m["protocol"], "kitti");
    assert_eq!(m["quantized_kitti"], true);
    let images = m["images"].as_array().unwrap();
    assert_eq!(images.len(), 2);
    for img in images {
        let name = img["name"].as_str().unwrap();
        let png = sub.join("disp_0").join(format!("{name}.png"));
        let d = stereodnn_io::read_kitti_disparity(&png).unwrap();
        assert_eq!(
            (d.width() as u64, d.height() as u64),
            (img["width"].as_u64().unwrap(), img["height"].as_u64().unwrap())
        );
        let scored = score(&png, &training, &format!("{name}.png"));
        assert_eq!(scored["counts"]["all"], img["counts"]["all"], "{name} (all)");
        assert_eq!(scored["counts"]["noc"], img["counts"]["noc"], "{name} (noc)");
        assert!(img["counts"]["all"]["kitti"]["pixels_fg"].as_u64().unwrap() > 0);
    }

    // Without --subset, --submit takes the testing images (no truth), each at its own size.
    let sub2 = dir.path().join("sub2");
    let text = run_ok(&[
        "eval",
        "--dataset",
        "kitti2015",
        "--root",
        s(&root),
        "--model",
        s(&model),
        "--submit",
        s(&sub2),
        "--json",
    ]);
    let report: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(report["models"][0]["images_scored"], 0);
    assert_eq!(report["models"][0]["images_run"], 2);
    for (id, w, h) in [("000000", 90, 38), ("000001", 101, 41)] {
        let d = stereodnn_io::read_kitti_disparity(&sub2.join(format!("disp_0/{id}_10.png"))).unwrap();
        assert_eq!((d.width(), d.height()), (w, h));
        assert!(d.valid_count() > 0);
    }

    // A split picks frames by id; one naming a frame the set lacks, and --submit on a non-KITTI
    // set, are errors.
    let split = dir.path().join("split.txt");
    std::fs::write(&split, "# val\n000001\n").unwrap();
    let text = run_ok(&[
        "eval",
        "--dataset",
        "kitti2015",
        "--root",
        s(&root),
        "--model",
        s(&model),
        "--split",
        s(&split),
        "--json",
    ]);
    let report: Value = serde_json::from_str(&text).unwrap();
    let names: Vec<&Value> =
        report["models"][0]["images"].as_array().unwrap().iter().map(|i| &i["name"]).collect();
    assert_eq!(names, [&Value::from("000001_10")]);
    std::fs::write(&split, "000001\n000042\n").unwrap();
    for args in [
        vec![
            "eval",
            "--dataset",
            "kitti2015",
            "--root",
            s(&root),
            "--model",
            s(&model),
            "--split",
            s(&split),
        ],
        vec![
            "eval",
            "--dataset",
            "synthetic",
            "--root",
            s(&root),
            "--model",
            s(&model),
            "--submit",
            s(&sub2),
        ],
    ] {
        let out = bin().args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("000042") || err.contains("--submit"), "{err}");
    }
}
