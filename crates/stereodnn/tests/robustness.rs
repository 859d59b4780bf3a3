//! Bad inputs against the real binary (issue 10, table in docs/ROBUSTNESS.md).
//!
//! Every refusal must be: exit status 2, exactly one `stereodnn: error: …` line on stderr naming
//! the input and the problem (informational `stereodnn: …` lines before it are allowed), no panic
//! text, and no file left in the output folder. Inputs that must work (grey with colour, NaN/inf
//! as unknown pixels) are checked to work.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

// ---------------------------------------------------------------------------------------------
// Running the binary and checking a refusal.

struct Outcome {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn run(args: &[&str]) -> Outcome {
    let out = Command::new(env!("CARGO_BIN_EXE_stereodnn"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .expect("running stereodnn");
    Outcome {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

/// All files (not folders) under `dir`, recursively; empty if it does not exist.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                out.extend(files_under(&path));
            } else {
                out.push(path);
            }
        }
    }
    out
}

fn no_panic(case: &str, o: &Outcome) {
    for text in [&o.stderr, &o.stdout] {
        assert!(
            !text.contains("panicked")
                && !text.contains("RUST_BACKTRACE")
                && !text.contains("stack backtrace"),
            "{case}: panic text:\n{text}"
        );
    }
}

/// Checks a refusal: status 2, one error line containing every needle, no panic, no files in
/// `out_dir` (if given).
fn refused(case: &str, o: &Outcome, needles: &[&str], out_dir: Option<&Path>) -> String {
    no_panic(case, o);
    assert_eq!(o.code, Some(2), "{case}: exit status {:?}, stderr:\n{}", o.code, o.stderr);
    let lines: Vec<&str> = o.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    let errors: Vec<&&str> = lines.iter().filter(|l| l.starts_with("stereodnn: error: ")).collect();
    assert_eq!(errors.len(), 1, "{case}: want one error line, stderr:\n{}", o.stderr);
    assert_eq!(
        lines.last(),
        errors.first().copied(),
        "{case}: the error must be the last line:\n{}",
        o.stderr
    );
    for l in &lines {
        assert!(l.starts_with("stereodnn: "), "{case}: stray stderr line {l:?}:\n{}", o.stderr);
    }
    let line = errors[0].to_string();
    for n in needles {
        assert!(line.contains(n), "{case}: error line lacks {n:?}:\n{line}");
    }
    if let Some(dir) = out_dir {
        let left = files_under(dir);
        assert!(left.is_empty(), "{case}: files left behind: {left:?}");
    }
    line
}

fn worked(case: &str, o: &Outcome) {
    no_panic(case, o);
    assert_eq!(o.code, Some(0), "{case}: exit status {:?}, stderr:\n{}", o.code, o.stderr);
}

// ---------------------------------------------------------------------------------------------
// Inputs written by the tests.

/// Shared read-only inputs, made once per test binary.
struct Fixtures {
    _dir: tempfile::TempDir,
    root: PathBuf,
    weights: PathBuf,
}

fn fixtures() -> &'static Fixtures {
    static F: OnceLock<Fixtures> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let weights = root.join("tiny.safetensors");
        let device = stereodnn_model::device_from_name("cpu").unwrap();
        let net = stereodnn_model::StereoNetConfig::preset(stereodnn_model::Preset::Tiny, 16).init(&device);
        stereodnn_model::weights::save(
            &net,
            &weights,
            &stereodnn_model::WeightsMeta::for_config(net.config()),
        )
        .unwrap();
        write_rgb(&root.join("left.png"), 64, 32, 0);
        write_rgb(&root.join("right.png"), 64, 32, 3);
        write_grey(&root.join("grey.png"), 64, 32);
        write_rgb(&root.join("narrow.png"), 48, 32, 0);
        write_rgb(&root.join("one.png"), 1, 1, 0);
        std::fs::write(root.join("afile"), b"a regular file, not a folder\n").unwrap();
        Fixtures { _dir: dir, root, weights }
    })
}

fn fx(name: &str) -> PathBuf {
    fixtures().root.join(name)
}

fn texture(x: u32, y: u32, c: u32, shift: u32) -> u8 {
    let x = x + shift;
    ((x * 37 + y * 11 + c * 71 + (x * y) % 13 * 17) % 256) as u8
}

fn write_rgb(path: &Path, w: u32, h: u32, shift: u32) {
    image::RgbImage::from_fn(w, h, |x, y| image::Rgb([0, 1, 2].map(|c| texture(x, y, c, shift))))
        .save(path)
        .unwrap();
}

fn write_grey(path: &Path, w: u32, h: u32) {
    image::GrayImage::from_fn(w, h, |x, y| image::Luma([texture(x, y, 0, 3)])).save(path).unwrap();
}

/// CRC-32 (PNG, ISO 3309), bitwise.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for b in bytes {
        crc ^= u32::from(*b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_be_bytes().to_vec();
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
    out
}

/// A PNG whose IHDR (valid CRC) claims `w × h` RGB8 pixels, with a tiny IDAT.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    out.extend(png_chunk(b"IHDR", &ihdr));
    // A stored (uncompressed) zlib stream of one zero byte.
    out.extend(png_chunk(b"IDAT", &[0x78, 0x01, 0x01, 0x01, 0x00, 0xFE, 0xFF, 0x00, 0x00, 0x01, 0x00, 0x01]));
    out.extend(png_chunk(b"IEND", &[]));
    out
}

/// A real JPEG whose SOF0 frame header is patched to claim `w × h`.
fn jpeg_claiming(w: u16, h: u16) -> Vec<u8> {
    let mut bytes = jpeg_bytes(64, 32);
    let sof = bytes.windows(2).position(|m| m == [0xFF, 0xC0]).expect("baseline JPEG has SOF0");
    bytes[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    bytes[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    bytes
}

fn jpeg_bytes(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([0, 1, 2].map(|c| texture(x, y, c, 0))));
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgb8(img).write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

fn pfm_bytes(w: usize, h: usize, scale: &str, values: &[f32], little: bool) -> Vec<u8> {
    let mut out = format!("Pf\n{w} {h}\n{scale}\n").into_bytes();
    for v in values {
        out.extend_from_slice(&if little { v.to_le_bytes() } else { v.to_be_bytes() });
    }
    out
}

fn npy_bytes(h: usize, w: usize, descr: &str, values: &[f32]) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({h}, {w}), }}");
    let pad = (64 - (10 + dict.len() + 1) % 64) % 64;
    let header = format!("{dict}{}\n", " ".repeat(pad));
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The safetensors file split into its JSON header and its data.
fn split_safetensors(bytes: &[u8]) -> (serde_json::Map<String, serde_json::Value>, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (header.as_object().unwrap().clone(), bytes[8 + n..].to_vec())
}

fn join_safetensors(header: &serde_json::Map<String, serde_json::Value>, data: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out
}

// 8×4 disparity maps for score / colorize.
const W: usize = 8;
const H: usize = 4;

fn good_values() -> Vec<f32> {
    (0..W * H).map(|i| 1.0 + (i % 5) as f32 * 2.5).collect()
}

// ---------------------------------------------------------------------------------------------
// infer: images.

fn infer(left: &Path, right: &Path, out: &Path, extra: &[&str]) -> Outcome {
    let w = &fixtures().weights;
    let mut args = vec!["infer", "--left", p(left), "--right", p(right), "--model", p(w), "--out", p(out)];
    args.extend_from_slice(extra);
    run(&args)
}

#[test]
fn infer_refuses_bad_images() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    let png = std::fs::read(fx("left.png")).unwrap();
    let jpg = jpeg_bytes(64, 32);
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        ("text.png", b"hello, I am not an image\n".to_vec(), &["text.png", "not a readable image"]),
        ("empty.png", Vec::new(), &["empty.png", "not a readable image"]),
        ("trunc.png", png[..png.len() / 2].to_vec(), &["trunc.png", "not a readable image"]),
        ("trunc.jpg", jpg[..jpg.len() / 2].to_vec(), &["trunc.jpg", "not a readable image"]),
        ("huge.png", png_claiming(100_000, 100_000), &["huge.png", "100000×100000", "exceeds"]),
        ("huge.jpg", jpeg_claiming(65_535, 65_535), &["huge.jpg", "65535×65535", "exceeds"]),
        ("zero.png", png_claiming(0, 32), &["zero.png"]),
    ];
    for (name, bytes, needles) in &cases {
        let bad = d.join(name);
        std::fs::write(&bad, bytes).unwrap();
        // As the left image (read first, before the model) and as the right one (after).
        let out = d.join(format!("out-left-{name}"));
        refused(&format!("left {name}"), &infer(&bad, &fx("right.png"), &out, &[]), needles, Some(&out));
        let out = d.join(format!("out-right-{name}"));
        refused(&format!("right {name}"), &infer(&fx("left.png"), &bad, &out, &[]), needles, Some(&out));
    }
    let out = d.join("out-missing");
    let o = infer(&d.join("missing.png"), &fx("right.png"), &out, &[]);
    refused("missing left", &o, &["missing.png", "No such file"], Some(&out));
    let o = infer(&fx("left.png"), &d.join("missing-right.png"), &out, &[]);
    refused("missing right", &o, &["missing-right.png", "No such file"], Some(&out));
    let o = infer(&fx("left.png"), &fx("narrow.png"), &out, &[]);
    refused("different sizes", &o, &["narrow.png", "64×32", "48×32"], Some(&out));
    let o = infer(&fx("one.png"), &fx("one.png"), &out, &[]);
    refused("1×1", &o, &["one.png", "1×1", "larger than the image width"], Some(&out));
    let o = infer(&fx("left.png"), d, &out, &[]);
    refused("file and folder", &o, &["--left and --right"], Some(&out));
}

#[test]
fn infer_promotes_grey_to_colour() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    let o = infer(&fx("grey.png"), &fx("right.png"), &out, &[]);
    worked("grey left, colour right", &o);
    let mut names: Vec<String> =
        files_under(&out).iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["disparity.pfm", "disparity.png", "disparity_color.png"], "{:?}", o.stderr);
    let o = infer(&fx("left.png"), &fx("grey.png"), &out, &[]);
    worked("colour left, grey right", &o);
    assert_eq!(files_under(&out).len(), 3, "no temporary files left");
}

#[test]
fn infer_refuses_bad_max_disp() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    let (l, r) = (fx("left.png"), fx("right.png"));
    for (d, needles) in [
        ("0", &["max disparity 0", "even"][..]),
        ("-2", &["-2", "--max-disp"][..]),
        ("7", &["max disparity 7", "even"][..]),
        ("66", &["--max-disp 66", "larger than the image width", "64 px"][..]),
        ("100000", &["--max-disp 100000", "from 2 to 2048"][..]),
    ] {
        let o = infer(&l, &r, &out, &["--max-disp", d]);
        refused(&format!("--max-disp {d}"), &o, needles, Some(&out));
    }
    // --scale makes the network image narrower than the max disparity.
    let o = infer(&l, &r, &out, &["--max-disp", "48", "--scale", "0.5"]);
    refused("--max-disp 48 at scale 0.5", &o, &["larger than the image width", "32 px"], Some(&out));
    for s in ["0", "-1", "NaN", "5"] {
        let o = infer(&l, &r, &out, &["--scale", s]);
        refused(&format!("--scale {s}"), &o, &["--scale"], Some(&out));
    } // A window radius means nothing to the full readout: refused, not ignored.
    let o = infer(&l, &r, &out, &["--readout", "full", "--peak-radius-px", "3"]);
    refused(
        "--peak-radius-px with --readout full",
        &o,
        &["--peak-radius-px 3", "--readout peak"],
        Some(&out),
    );
    let o = infer(&l, &r, &out, &["--peak-radius-px", "-1"]);
    refused("--peak-radius-px -1", &o, &["--peak-radius-px"], Some(&out));
    let o = infer(&l, &r, &out, &["--refine", "none", "--refine-radius-px", "3"]);
    refused(
        "--refine-radius-px with --refine none",
        &o,
        &["--refine-radius-px", "--refine median"],
        Some(&out),
    );
    let o = infer(&l, &r, &out, &["--refine", "none", "--no-planes"]);
    refused("--no-planes with --refine none", &o, &["--no-planes", "--refine median"], Some(&out));
    for (flag, v, needle) in [
        ("--refine-radius-px", "0", "radius 0 px"),
        ("--refine-radius-px", "-1", "--refine-radius-px"),
        ("--refine-sigma-color", "0", "colour sigma 0"),
        ("--refine-sigma-color", "NaN", "colour sigma NaN"),
    ] {
        let o = infer(&l, &r, &out, &[flag, v]);
        refused(&format!("{flag} {v}"), &o, &[needle], Some(&out));
    }
}

#[test]
fn infer_memory_guard_names_the_estimate_and_a_way_out() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    let (l, r) = (fx("left.png"), fx("right.png"));
    let o = infer(&l, &r, &out, &["--mem-limit-gib", "0.001"]);
    let line = refused(
        "--mem-limit-gib 0.001",
        &o,
        &["64×32", "max disparity 16", "needs about", "MiB", "1.0 MiB limit", "--scale", "--max-disp"],
        Some(&out),
    );
    // The estimate is a real number, not 0.
    assert!(!line.contains("about 0.0"), "{line}");
    for v in ["0", "-1", "NaN", "inf"] {
        let o = infer(&l, &r, &out, &["--mem-limit-gib", v]);
        refused(&format!("--mem-limit-gib {v}"), &o, &["--mem-limit-gib", "positive"], Some(&out));
    }
    // A generous limit runs.
    worked("--mem-limit-gib 4", &infer(&l, &r, &out, &["--mem-limit-gib", "4"]));
}

/// Devices the build or the machine lacks, and a GPU asked of the CPU-only runtime, are refused
/// in one line (the test binary is built without the `wgpu` and `cuda` features).
#[test]
fn infer_refuses_devices_it_cannot_use() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    let (l, r) = (fx("left.png"), fx("right.png"));
    if !cfg!(feature = "wgpu") {
        let o = infer(&l, &r, &out, &["--device", "wgpu"]);
        refused("--device wgpu", &o, &["\"wgpu\"", "no wgpu support", "`wgpu`"], Some(&out));
    }
    if !cfg!(feature = "cuda") {
        let o = infer(&l, &r, &out, &["--device", "cuda:0"]);
        refused("--device cuda:0", &o, &["\"cuda:0\"", "no CUDA support"], Some(&out));
    }
    let o = infer(&l, &r, &out, &["--device", "tpu"]);
    refused("--device tpu", &o, &["\"tpu\"", "cpu, wgpu, cuda"], Some(&out));
    let o = infer(&l, &r, &out, &["--engine", "runtime", "--device", "wgpu"]);
    refused("--engine runtime --device wgpu", &o, &["--device wgpu", "CPU only"], Some(&out));
    // The CPU by name is the default runtime; auto without a GPU is too.
    worked("--device cpu", &infer(&l, &r, &out, &["--device", "cpu"]));
    if !cfg!(any(feature = "wgpu", feature = "cuda")) {
        worked("--device auto", &infer(&l, &r, &out, &["--device", "auto"]));
    }
}

#[test]
fn infer_refuses_unwritable_output_folders() {
    let t = tempfile::tempdir().unwrap();
    let (l, r) = (fx("left.png"), fx("right.png"));
    // We run as root: permissions do not stop us, a regular file in the path does.
    let under_file = fx("afile").join("sub");
    let o = infer(&l, &r, &under_file, &[]);
    refused("--out under a file", &o, &["afile", "is a file, not a folder"], None);
    let o = infer(&l, &r, &fx("afile"), &[]);
    refused("--out is a file", &o, &["afile", "is a file, not a folder"], None);
    assert_eq!(std::fs::read(fx("afile")).unwrap(), b"a regular file, not a folder\n");
    // An output name taken by a folder: the rename fails, no temporary file is left, and the
    // outputs written before it are taken back (no half set).
    for name in ["disparity.png", "disparity_color.png"] {
        let out = t.path().join(format!("out-{name}"));
        std::fs::create_dir_all(out.join(name).join("x")).unwrap();
        let o = infer(&l, &r, &out, &[]);
        refused(&format!("{name} is a folder"), &o, &[name], None);
        assert!(files_under(&out).is_empty(), "{:?}", files_under(&out));
    }
}

// ---------------------------------------------------------------------------------------------
// infer: weights files.

#[test]
fn infer_refuses_bad_weights() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    let good = std::fs::read(&fixtures().weights).unwrap();
    let (header, data) = split_safetensors(&good);
    let with_meta = |key: &str, value: &str| {
        let mut h = header.clone();
        h.get_mut("__metadata__").unwrap()[key] = serde_json::Value::String(value.into());
        join_safetensors(&h, &data)
    };
    let mut bad_shape = header.clone();
    bad_shape["features.conv1.weight"]["shape"] = serde_json::json!([32, 3, 25, 1]);
    let mut nan = data.clone();
    let offset = header["features.conv1.bias"]["data_offsets"][0].as_u64().unwrap() as usize;
    nan[offset..offset + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let mut extra = header.clone();
    let mut extra_data = data.clone();
    extra.insert(
        "not.a.layer".into(),
        serde_json::json!({"dtype": "F32", "shape": [1], "data_offsets": [data.len(), data.len() + 4]}),
    );
    extra_data.extend_from_slice(&1.0f32.to_le_bytes());
    let cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        ("truncated.safetensors", good[..good.len() / 2].to_vec(), vec!["not a valid safetensors file"]),
        ("stub.safetensors", good[..20].to_vec(), vec!["not a valid safetensors file"]),
        ("image.safetensors", std::fs::read(fx("left.png")).unwrap(), vec!["not a valid safetensors file"]),
        (
            "variant.safetensors",
            with_meta("stereodnn.preset", "small"),
            vec!["matching.down.0.conv_a.weight"],
        ),
        ("unknown.safetensors", with_meta("stereodnn.preset", "huge-net"), vec!["huge-net"]),
        ("version.safetensors", with_meta("stereodnn.format_version", "9"), vec!["format_version"]),
        ("oddd.safetensors", with_meta("stereodnn.max_disp", "15"), vec!["max_disp"]),
        (
            "shape.safetensors",
            join_safetensors(&bad_shape, &data),
            vec!["features.conv1.weight", "[32, 3, 25, 1]"],
        ),
        ("nan.safetensors", join_safetensors(&header, &nan), vec!["features.conv1.bias", "non-finite"]),
        ("extra.safetensors", join_safetensors(&extra, &extra_data), vec!["not.a.layer"]),
    ];
    for (name, bytes, needles) in &cases {
        let path = d.join(name);
        std::fs::write(&path, bytes).unwrap();
        let mut needles = needles.clone();
        needles.push(name);
        for engine in ["runtime", "burn"] {
            let out = d.join(format!("out-{name}-{engine}"));
            let o = run(&[
                "infer",
                "--left",
                p(&fx("left.png")),
                "--right",
                p(&fx("right.png")),
                "--model",
                p(&path),
                "--engine",
                engine,
                "--out",
                p(&out),
            ]);
            refused(&format!("{name} ({engine})"), &o, &needles, Some(&out));
        }
    }
    // A complete ml-argmax file whose metadata claims D = 100000: the Burn model's reader would
    // allocate its 360 GB aggregator before comparing shapes (an abort); it must be a refusal.
    let device = stereodnn_model::device_from_name("cpu").unwrap();
    let ml = stereodnn_model::StereoNetConfig::preset(stereodnn_model::Preset::MlArgmax, 16).init(&device);
    let ml_bytes =
        stereodnn_model::weights::to_bytes(&ml, &stereodnn_model::WeightsMeta::for_config(ml.config()))
            .unwrap();
    let (mut ml_header, ml_data) = split_safetensors(&ml_bytes);
    ml_header.get_mut("__metadata__").unwrap()["stereodnn.max_disp"] = "100000".into();
    let big_d = d.join("ml_argmax_d100000.safetensors");
    std::fs::write(&big_d, join_safetensors(&ml_header, &ml_data)).unwrap();
    for engine in ["runtime", "burn"] {
        let out = d.join(format!("out-big-d-{engine}"));
        let (l, r) = (fx("left.png"), fx("right.png"));
        let args = ["infer", "--left", p(&l), "--right", p(&r), "--model", p(&big_d), "--engine", engine];
        let o = run(&[&args[..], &["--out", p(&out)]].concat());
        let needles = ["ml_argmax_d100000.safetensors", "stereodnn.max_disp", "100000", "from 2 to 2048"];
        refused(&format!("ml-argmax D=100000 ({engine})"), &o, &needles, Some(&out));
    }

    // A single-tower network has no trained right view: `--refine mirror-median` (which needs one)
    // is refused with the way out, on both engines, and the default (`median`) runs.
    let single =
        stereodnn_model::StereoNetConfig::preset(stereodnn_model::Preset::SingleTower, 16).init(&device);
    let single_path = d.join("single.safetensors");
    stereodnn_model::weights::save(
        &single,
        &single_path,
        &stereodnn_model::WeightsMeta::for_config(single.config()),
    )
    .unwrap();
    for engine in ["runtime", "burn"] {
        let out = d.join(format!("out-single-{engine}"));
        let (l, r) = (fx("left.png"), fx("right.png"));
        let args =
            ["infer", "--left", p(&l), "--right", p(&r), "--model", p(&single_path), "--engine", engine];
        let o = run(&[&args[..], &["--refine", "mirror-median", "--out", p(&out)]].concat());
        refused(
            &format!("single-tower, mirror-median ({engine})"),
            &o,
            &["single-tower", "--refine median"],
            Some(&out),
        );
        let o = run(&[&args[..], &["--out", p(&out)]].concat());
        worked(&format!("single-tower, default median ({engine})"), &o);
    }

    let out = d.join("out-missing");
    let nope = d.join("nope.safetensors");
    let (l, r) = (fx("left.png"), fx("right.png"));
    let o = run(&["infer", "--left", p(&l), "--right", p(&r), "--model", p(&nope), "--out", p(&out)]);
    refused("missing weights", &o, &["nope.safetensors", "neither a bundled model"], Some(&out));
}

// ---------------------------------------------------------------------------------------------
// Calibration files (infer and colorize).

#[test]
fn bad_calibration_files_are_refused() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    let mb =
        |body: &str| format!("cam0=[700 0 30; 0 700 16; 0 0 1]\ncam1=[700 0 30; 0 700 16; 0 0 1]\n{body}");
    let kitti = |p2: &str, p3: &str| {
        format!(
            "P_rect_00: 7 0 6 0 0 7 1 0 0 0 1 0\nP_rect_01: 7 0 6 -3 0 7 1 0 0 0 1 0\n\
             P_rect_02: {p2}\nP_rect_03: {p3}\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
        )
    };
    let cases: Vec<(&str, String, &[&str])> = vec![
        ("mb_nobaseline.txt", mb("doffs=0\n"), &["missing key baseline"]),
        ("mb_word.txt", mb("baseline=far\n"), &["baseline", "\"far\" is not a number"]),
        ("mb_nan.txt", mb("baseline=nan\n"), &["baseline", "not finite"]),
        ("mb_negative.txt", mb("baseline=-5\n"), &["baseline must be > 0"]),
        (
            "mb_short.txt",
            "cam0=[700 0 30; 0 700]\ncam1=[1]\nbaseline=1\n".into(),
            &["cam0", "expected 9 numbers"],
        ),
        (
            "kitti_missing.txt",
            "P_rect_02: 7 0 6 0.7 0 7 1 0 0 0 1 0\nR_rect_00: 1 0 0 0 1 0 0 0 1\n".into(),
            &["missing key P_rect_00"],
        ),
        (
            "kitti_word.txt",
            kitti("721 0 32 0 0 721 16 0 0 0 1 0", "721 0 32 abc 0 721 16 0 0 0 1 0"),
            &["P_rect_03", "\"abc\" is not a number"],
        ),
        (
            "kitti_focal0.txt",
            kitti("0 0 32 0 0 721 16 0 0 0 1 0", "0 0 32 -387 0 721 16 0 0 0 1 0"),
            &["focal length", "> 0"],
        ),
        (
            "kitti_nobaseline.txt",
            kitti("721 0 32 0 0 721 16 0 0 0 1 0", "721 0 32 0 0 721 16 0 0 0 1 0"),
            &["baseline must be > 0"],
        ),
        ("notes.txt", "just some notes\n".into(), &["not a known calibration file"]),
    ];
    let disp = d.join("d.pfm");
    std::fs::write(&disp, pfm_bytes(W, H, "-1", &good_values(), true)).unwrap();
    for (name, text, needles) in &cases {
        let path = d.join(name);
        std::fs::write(&path, text).unwrap();
        let mut needles = needles.to_vec();
        needles.push(name);
        let out = d.join(format!("out-{name}"));
        let o = infer(&fx("left.png"), &fx("right.png"), &out, &["--calib", p(&path)]);
        refused(&format!("infer --calib {name}"), &o, &needles, Some(&out));
        std::fs::create_dir_all(&out).unwrap();
        let o = run(&[
            "colorize",
            "--disp",
            p(&disp),
            "--out",
            p(&out.join("c.png")),
            "--ply",
            p(&out.join("c.ply")),
            "--calib",
            p(&path),
        ]);
        refused(&format!("colorize --calib {name}"), &o, &needles, Some(&out));
    }
    let out = d.join("out-missing");
    let o = infer(&fx("left.png"), &fx("right.png"), &out, &["--calib", p(&d.join("none.txt"))]);
    refused("missing calibration", &o, &["none.txt", "No such file"], Some(&out));
    // A good file works and gives the geometry outputs.
    let good = d.join("good.txt");
    std::fs::write(&good, mb("baseline=100\n")).unwrap();
    let out = d.join("out-good");
    worked("good calibration", &infer(&fx("left.png"), &fx("right.png"), &out, &["--calib", p(&good)]));
    assert_eq!(files_under(&out).len(), 6, "{:?}", files_under(&out));
}

// ---------------------------------------------------------------------------------------------
// score and colorize: PFM and NPY values and headers.

#[test]
fn score_and_colorize_handle_bad_disparity_files() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    let write = |name: &str, bytes: Vec<u8>| {
        let path = d.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    };
    let good = good_values();
    let mut holes = good.clone();
    holes[0] = f32::NAN;
    holes[1] = f32::INFINITY;
    holes[2] = f32::NEG_INFINITY;
    let negative: Vec<f32> = good.iter().map(|v| -v).collect();
    let all_nan = vec![f32::NAN; W * H];
    let gt_pfm = write("gt.pfm", pfm_bytes(W, H, "-1", &good, true));
    let gt_npy = write("gt.npy", npy_bytes(H, W, "<f4", &good));

    // Must work: NaN and ±inf are unknown pixels (not scored, drawn black).
    let holes_pfm = write("holes.pfm", pfm_bytes(W, H, "-1", &holes, true));
    let holes_npy = write("holes.npy", npy_bytes(H, W, "<f4", &holes));
    let big_endian = write("be.pfm", pfm_bytes(W, H, "1.0", &holes, false));
    for (pred, gt) in
        [(&holes_pfm, &gt_pfm), (&holes_npy, &gt_npy), (&gt_pfm, &holes_pfm), (&big_endian, &gt_npy)]
    {
        let o = run(&["score", "--pred", p(pred), "--gt", p(gt), "--json"]);
        worked(&format!("score {pred:?} vs {gt:?}"), &o);
        let v: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
        let pixels = v["counts"]["all"]["kitti"]["pixels_all"].as_u64();
        assert!(pixels == Some(32) || pixels == Some(29), "{}", o.stdout);
    }
    let out = d.join("c.png");
    worked("colorize holes", &run(&["colorize", "--disp", p(&holes_npy), "--out", p(&out)]));
    assert!(out.is_file());
    // A negative prediction is a wrong prediction: scored, not refused.
    let neg_pfm = write("neg.pfm", pfm_bytes(W, H, "-1", &negative, true));
    worked("negative prediction", &run(&["score", "--pred", p(&neg_pfm), "--gt", p(&gt_pfm)]));

    // Refused.
    let neg_npy = write("neg.npy", npy_bytes(H, W, "<f4", &negative));
    let nan_pfm = write("nan.pfm", pfm_bytes(W, H, "-1", &all_nan, true));
    let nan_npy = write("nan.npy", npy_bytes(H, W, "<f4", &all_nan));
    let wrong_endian = write("swapped.pfm", pfm_bytes(W, H, "1.0", &good, true));
    let mut short = pfm_bytes(W, H, "-1", &good, true);
    short.truncate(40);
    let short_pfm = write("short.pfm", short);
    let header_only = write("header.pfm", b"Pf\n8 4\n".to_vec());
    let huge_pfm = write("huge.pfm", pfm_bytes(100_000, 100_000, "-1", &good, true));
    let colour_pfm = write(
        "colour.pfm",
        format!("PF\n{W} {H}\n-1\n").into_bytes().into_iter().chain(vec![0; 4 * 3 * W * H]).collect(),
    );
    let mut short_npy = npy_bytes(H, W, "<f4", &good);
    short_npy.truncate(short_npy.len() - 6);
    let short_npy = write("short.npy", short_npy);
    let f8_npy = write("f8.npy", npy_bytes(H, W, "<f8", &good));
    let huge_npy = write("huge.npy", npy_bytes(100_000, 100_000, "<f4", &good));
    let text = write("text.pfm", b"not a disparity file".to_vec());
    let as_gt: Vec<(&PathBuf, Vec<&str>)> = vec![
        (&neg_pfm, vec!["negative disparities", "first -11 px at x=0, y=0"]),
        (&neg_npy, vec!["negative disparities"]),
        (&nan_pfm, vec!["no valid pixel"]),
        (&nan_npy, vec!["no valid pixel"]),
        (&wrong_endian, vec!["byte order", "big-endian"]),
        (&short_pfm, vec!["PFM truncated"]),
        (&header_only, vec!["missing scale"]),
        (&huge_pfm, vec!["100000×100000", "exceeds"]),
        (&colour_pfm, vec!["3-channel"]),
        (&short_npy, vec!["NPY data truncated"]),
        (&f8_npy, vec!["<f8", "float32"]),
        (&huge_npy, vec!["100000×100000", "exceeds"]),
        (&text, vec!["does not start with Pf"]),
    ];
    let cdir = d.join("colorize-out");
    std::fs::create_dir_all(&cdir).unwrap();
    for (path, needles) in &as_gt {
        let name = path.file_name().unwrap().to_str().unwrap();
        let mut needles = needles.clone();
        needles.push(name);
        let o = run(&["score", "--pred", p(&gt_pfm), "--gt", p(path)]);
        refused(&format!("score --gt {name}"), &o, &needles, None);
        let o = run(&["colorize", "--disp", p(path), "--out", p(&cdir.join("c.png"))]);
        refused(&format!("colorize {name}"), &o, &needles, Some(&cdir));
        let o = run(&[
            "colorize",
            "--disp",
            p(&gt_pfm),
            "--out",
            p(&cdir.join("c.png")),
            "--error-vs",
            p(path),
            "--error-out",
            p(&cdir.join("e.png")),
        ]);
        refused(&format!("colorize --error-vs {name}"), &o, &needles, Some(&cdir));
        // As a prediction, everything but the value checks is refused the same way.
        if !needles.iter().any(|n| n.contains("negative") || n.contains("no valid")) {
            let o = run(&["score", "--pred", p(path), "--gt", p(&gt_pfm)]);
            refused(&format!("score --pred {name}"), &o, &needles, None);
        }
    }
    let o = run(&["score", "--pred", p(&gt_pfm), "--gt", p(&d.join("missing.pfm"))]);
    refused("score missing gt", &o, &["missing.pfm", "No such file"], None);
    let small = write("small.pfm", pfm_bytes(3, 2, "-1", &[1.0; 6], true));
    let o = run(&["score", "--pred", p(&small), "--gt", p(&gt_pfm)]);
    refused("score size mismatch", &o, &["small.pfm", "does not match"], None);
    let o = run(&["colorize", "--disp", p(&gt_pfm), "--out", p(&fx("afile").join("c.png"))]);
    refused("colorize --out under a file", &o, &["afile", "is a file, not a folder"], None);
}

// ---------------------------------------------------------------------------------------------
// demo, synth, export-onnx: output folders and models.

#[test]
fn demo_synth_export_refuse_without_leaving_files() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    let trunc = d.join("trunc.safetensors");
    let good = std::fs::read(&fixtures().weights).unwrap();
    std::fs::write(&trunc, &good[..good.len() - 100]).unwrap();

    let out = d.join("demo");
    let o = run(&["demo", "--model", p(&trunc), "--out", p(&out)]);
    refused("demo truncated model", &o, &["trunc.safetensors", "not a valid safetensors file"], Some(&out));
    assert!(!out.exists(), "demo made its folder before loading the model");
    let o = run(&["demo", "--model", p(&fixtures().weights), "--out", p(&fx("afile").join("demo"))]);
    refused("demo --out under a file", &o, &["afile", "is a file, not a folder"], None);
    let o = run(&["demo", "--scale", "9", "--out", p(&out)]);
    refused("demo --scale 9", &o, &["--scale 9", "(0, 4]"], Some(&out));
    // A scale whose 64·S is odd runs with the even maximum disparity next to it.
    let o = run(&["demo", "--model", "tiny-synth-v6", "--scale", "0.9", "--json", "--out", p(&out)]);
    assert_eq!(o.code, Some(0), "demo --scale 0.9: {}", o.stderr);
    let json: serde_json::Value = serde_json::from_str(&o.stdout).expect("demo --json");
    assert_eq!((json["max_disp"].as_u64(), json["scale"].as_f64()), (Some(58), Some(0.9)));
    let disp = stereodnn_io::read_kitti_disparity(&out.join("disparity.png")).unwrap();
    assert_eq!((disp.width(), disp.height()), (320, 277));

    let o = run(&[
        "synth",
        "--out",
        p(&fx("afile").join("s")),
        "--count",
        "1",
        "--width",
        "32",
        "--height",
        "16",
    ]);
    refused("synth --out under a file", &o, &["afile"], None);
    let out = d.join("synth");
    for (args, needle) in [
        (&["--width", "0"][..], "0×16"),
        (&["--width", "32", "--max-disp", "-1"][..], "max disparity"),
        (&["--width", "32", "--lidar-density", "2"][..], "density"),
    ] {
        let mut a = vec!["synth", "--out", p(&out), "--count", "1", "--height", "16", "--quiet"];
        a.extend_from_slice(args);
        refused(&format!("synth {args:?}"), &run(&a), &[needle], Some(&out));
    }
    let o = run(&["synth", "--out", p(&out), "--count", "0", "--quiet"]);
    refused("synth --count 0", &o, &["--count"], Some(&out));
    assert!(!out.exists(), "synth made its folder for a refused request");

    let out = d.join("onnx");
    std::fs::create_dir_all(&out).unwrap();
    let onnx = out.join("m.onnx");
    let o = run(&["export-onnx", "--model", p(&trunc), "--height", "32", "--width", "64", "--out", p(&onnx)]);
    refused("export truncated model", &o, &["trunc.safetensors"], Some(&out));
    let o = run(&[
        "export-onnx",
        "--model",
        "tiny",
        "--height",
        "32",
        "--width",
        "64",
        "--max-disp",
        "7",
        "--out",
        p(&onnx),
    ]);
    refused("export odd max disparity", &o, &["max disparity 7"], Some(&out));
    let o = run(&["export-onnx", "--model", "tiny", "--height", "0", "--width", "64", "--out", p(&onnx)]);
    refused("export zero height", &o, &["--height"], Some(&out));
    let o = run(&[
        "export-onnx",
        "--model",
        "tiny",
        "--height",
        "32",
        "--width",
        "64",
        "--out",
        p(&fx("afile").join("m.onnx")),
    ]);
    refused("export --out under a file", &o, &["afile"], None);
}

#[test]
fn usage_errors_are_one_line() {
    let o = run(&["infer", "--left", "a.png"]);
    refused("missing --right", &o, &["--right"], None);
    let o = run(&["infer", "--left", "a.png", "--right", "b.png", "--frobnicate"]);
    refused("unknown flag", &o, &["--frobnicate"], None);
    let o = run(&["score", "--pred", "a", "--gt", "b", "--gt-scale", "-1"]);
    refused("negative --gt-scale", &o, &["--gt-scale"], None);
    let o = run(&["infer", "--help"]);
    worked("--help", &o);
    assert!(o.stdout.contains("--mem-limit-gib"), "{}", o.stdout);
}
