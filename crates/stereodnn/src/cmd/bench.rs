//! `stereodnn bench`: inference time of the paper's Table 5 rows on the runtime and on the Burn
//! model (same weights), optionally beside ONNX Runtime, and training-step time (`--train`).

#[cfg(feature = "burn")]
use crate::predict::EngineChoice;
use crate::predict::{ModelSource, ReadoutArgs, RefineArgs, Refinement};
use anyhow::{bail, Result};
use std::time::Instant;
use stereodnn_core::table5::{BenchRow, TABLE5};
use stereodnn_core::{ImageRgb, Preset, Readout};
use stereodnn_predict::DisparityEngine;
use stereodnn_runtime::bench::{InferenceTimer, MAX_BUDGET_RUNS};
use stereodnn_runtime::{Engine, Isa, Network};

/// Arguments of `stereodnn bench`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A preset name (random weights) or a weights file; default: the Table 5 rows.
    #[arg(long)]
    pub model: Option<String>,
    /// Input height, px (with --width and --max-disp: one row instead of Table 5).
    #[arg(long, requires_all = ["width", "max_disp"])]
    pub height: Option<usize>,
    /// Input width, px.
    #[arg(long, requires_all = ["height", "max_disp"])]
    pub width: Option<usize>,
    /// Maximum disparity, px.
    #[arg(long)]
    pub max_disp: Option<usize>,
    /// Engines to time (builds without the Burn engine time the runtime only).
    #[cfg_attr(feature = "burn", arg(long, value_enum, default_value_t = BenchEngines::Both))]
    #[cfg_attr(not(feature = "burn"), arg(long, value_enum, default_value_t = BenchEngines::Runtime))]
    pub engine: BenchEngines,
    /// Where the Burn engine (and --train) runs: cpu, wgpu (cargo feature `wgpu`), cuda or cuda:N
    /// (feature `cuda`), or auto (a GPU where there is one, else the CPU). The runtime and ONNX
    /// Runtime columns stay on the CPU.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Timed runs per row (after one warm-up run); with --budget-s the least.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Also time ONNX Runtime on the exported graph (same weights' preset, same size, 2 threads).
    #[arg(long)]
    pub vs_onnxruntime: bool,
    /// Seconds of timed runs per row for the runtime and for ONNX Runtime each (at least
    /// --repeats runs, at most 1000; the median is over all of them), so that both columns sample
    /// the machine over as long a window; with --vs-onnxruntime the runtime's and ONNX Runtime's
    /// runs alternate in slices of about 10 s, so both sample the same minutes (the Burn column
    /// is timed after them) [default: 0, or 60 with --vs-onnxruntime].
    #[arg(long, conflicts_with = "train")]
    pub budget_s: Option<f64>,
    /// Time training steps instead: tiny and small at 512×256×64 and 256×128×64, or the preset of
    /// --model, and --width/--height/--max-disp where given (with the full readout, training's
    /// default: --readout is refused here).
    #[arg(long, conflicts_with_all = ["readout", "peak_radius_px", "refine", "refine_radius_px", "refine_sigma_color", "no_planes", "no_border_fill"])]
    pub train: bool,
    /// One JSON object per row on stdout.
    #[arg(long)]
    pub json: bool,
    /// The runtime's memory budget in GiB, as `infer --mem-limit-gib` sets it (default 1 GB, or
    /// the available memory if less): as much of the full-size 3D level's skip as fits is kept,
    /// the rest recomputed.
    #[arg(long)]
    pub mem_limit_gib: Option<f64>,
    /// The readout timed on every engine (the commands' default unless told).
    #[command(flatten)]
    pub readout: ReadoutArgs,
    /// The refinement timed after the runtime's network (its own column: the other engines'
    /// columns are the network alone, as Table 5 is).
    #[command(flatten)]
    pub refine: RefineArgs,
}

/// The Burn model's median time (ms) and peak memory (bytes) on a row.
type BurnTiming = (f64, Option<u64>);
/// ONNX Runtime's median time (ms), peak memory (MiB) and timed runs on a row.
type OrtColumn = (f64, f64, usize);

/// ONNX Runtime's column of one row: its session while the row is timed (none without
/// `--vs-onnxruntime`, or in a build without Burn, which cannot export the graph), then the column.
#[derive(Debug, Default)]
struct OrtTimer {
    #[cfg(feature = "burn")]
    session: Option<stereodnn_onnx::ort::OrtSession>,
    column: Option<OrtColumn>,
}

impl OrtTimer {
    /// The row's session, exported if need be, when `python` (ONNX Runtime's) is given.
    #[cfg(feature = "burn")]
    fn start(python: Option<&std::path::Path>, row: &BenchRow, dir: &std::path::Path) -> Result<OrtTimer> {
        let session = match python {
            Some(py) => Some(stereodnn_onnx::bench::start_row(py, row, dir, 2)?),
            None => None,
        };
        Ok(OrtTimer { session, column: None })
    }

    /// One slice of timed runs `(least runs, seconds, most runs)`, if there is a session.
    #[cfg_attr(not(feature = "burn"), allow(unused_variables))]
    fn time(&mut self, (min_runs, budget_s, max_runs): (usize, f64, usize)) -> Result<()> {
        #[cfg(feature = "burn")]
        if let Some(session) = self.session.as_mut() {
            session.time(min_runs, budget_s, max_runs)?;
        }
        Ok(())
    }

    /// Ends the session and keeps its column: median ms, peak MiB, runs.
    fn finish(&mut self) -> Result<()> {
        #[cfg(feature = "burn")]
        if let Some(session) = self.session.take() {
            let o = session.finish()?;
            self.column = Some((o.median_ms, o.peak_rss_mib, o.runs));
        }
        Ok(())
    }
}

/// Which engines a bench times.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchEngines {
    /// The pure-Rust runtime.
    Runtime,
    /// The Burn model.
    Burn,
    /// Both, with the speed-up.
    Both,
}

/// A training-step row (training has no readout to choose: it is the config's).
#[cfg(feature = "burn")]
struct TrainRow {
    preset: Preset,
    width: usize,
    height: usize,
    max_disp: usize,
}

/// A deterministic textured pair (the right view shifted by 8 px) of `width × height`.
fn bench_pair(width: usize, height: usize) -> Result<(ImageRgb, ImageRgb)> {
    let value = |x: usize, y: usize, c: usize| {
        let h =
            (x as u64).wrapping_mul(0x9E37_79B9) ^ (y as u64).wrapping_mul(0x85EB_CA6B) ^ (c as u64 * 0xC2B2);
        ((h.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) % 256) as f32 / 255.0
    };
    let mut l = vec![0.0f32; 3 * width * height];
    let mut r = vec![0.0f32; 3 * width * height];
    for c in 0..3 {
        for y in 0..height {
            for x in 0..width {
                let i = (c * height + y) * width + x;
                l[i] = value(x / 2, y / 2, c);
                r[i] = value((x + 8) / 2, y / 2, c);
            }
        }
    }
    Ok((ImageRgb::from_planar(width, height, l)?, ImageRgb::from_planar(width, height, r)?))
}

/// The weights a row is timed with: a bundled model or a file (`--model`), else random weights of
/// the row's preset (Burn's initialisation where the build has Burn, so that the Burn and ONNX
/// columns time the same file; otherwise [`random_network`]'s). `None`: the runtime's own random
/// network.
fn row_weights(model: Option<&str>, row: &BenchRow) -> Result<(Option<Vec<u8>>, String)> {
    if let Some(spec) = model {
        if spec.parse::<Preset>().is_err() {
            let source = ModelSource::resolve(Some(spec))?;
            return Ok((Some(source.bytes().to_vec()), source.label()));
        }
    }
    #[cfg(feature = "burn")]
    {
        let device = stereodnn_model::device_from_name("cpu")?;
        let net = stereodnn_model::StereoNetConfig::preset(row.preset, row.max_disp).try_init(&device)?;
        let meta = stereodnn_model::WeightsMeta::for_config(net.config());
        Ok((Some(stereodnn_model::weights::to_bytes(&net, &meta)?), "random weights".into()))
    }
    #[cfg(not(feature = "burn"))]
    {
        let _ = row;
        Ok((None, "random weights".into()))
    }
}

/// A network of `preset` with random weights, each tensor's values uniform with spread
/// `1 / √fan_in` (so activations neither vanish nor overflow: the time does not depend on the
/// values, but denormals and infinities would slow some kernels).
fn random_network(preset: Preset, max_disp: usize) -> Result<Network> {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    Ok(Network::from_fn(preset, max_disp, Isa::detect(), |_, shape| {
        let fan_in: usize = shape.iter().skip(1).product::<usize>().max(1);
        let spread = (1.0 / fan_in as f64).sqrt() as f32;
        (0..shape.iter().product::<usize>())
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                ((state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * spread
            })
            .collect()
    })?)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(feature = "burn")]
fn time_burn(
    device: &str,
    bytes: &[u8],
    row: &BenchRow,
    left: &ImageRgb,
    right: &ImageRgb,
    repeats: usize,
) -> Result<BurnTiming> {
    let source = ModelSource::File("bench".into(), bytes.to_vec());
    let mut p =
        crate::predict::load(&source, &EngineChoice::Burn(device.into()), Some(row.max_disp), row.readout)?;
    stereodnn_core::process::reset_peak_rss();
    p.predict(left, right)?;
    let mut times = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        p.predict(left, right)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok((median(times), stereodnn_core::process::peak_rss_bytes()))
}

/// Median time of `refine` on the runtime's disparity of the pair, ms: the filter, and with the
/// mirrored pair its network run too (all that the refinement adds to the network's time).
fn time_refine(
    refine: Refinement,
    engine: &mut Engine,
    left: &ImageRgb,
    right: &ImageRgb,
    repeats: usize,
) -> Result<f64> {
    let confident = refine.uses_confidence();
    let raw = engine.estimate(left, right, false, confident)?;
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t = Instant::now();
        refine.apply(&raw, left, || engine.estimate(left, right, true, confident))?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(times))
}

fn rows(args: &Args, readout: Readout) -> Result<Vec<BenchRow>> {
    if let (Some(height), Some(width), Some(max_disp)) = (args.height, args.width, args.max_disp) {
        let preset = match args.model.as_deref() {
            Some(s) => match s.parse() {
                Ok(p) => p,
                Err(_) => Network::from_bytes(ModelSource::resolve(Some(s))?.bytes(), None)?.preset(),
            },
            None => Preset::Tiny,
        };
        return Ok(vec![BenchRow { preset, width, height, max_disp, readout }]);
    }
    let only = match args.model.as_deref().map(str::parse::<Preset>) {
        Some(Ok(p)) => Some(p),
        Some(Err(_)) => bail!("--model FILE needs --height, --width and --max-disp"),
        None => None,
    };
    Ok(TABLE5
        .iter()
        .filter(|r| only.is_none_or(|o| o == r.preset))
        .map(|r| BenchRow { readout, ..*r })
        .collect())
}

/// The training rows: the four (tiny and small at 512×256 and 256×128, D = 64), or one
/// preset, or one size.
#[cfg(feature = "burn")]
fn train_rows(args: &Args) -> Result<Vec<TrainRow>> {
    let presets = match args.model.as_deref() {
        Some(s) => vec![s.parse::<Preset>().map_err(|_| {
            anyhow::anyhow!(
                "--train times a preset from random weights: --model must be a preset name, got {s:?}"
            )
        })?],
        None => vec![Preset::Tiny, Preset::Small],
    };
    let sizes = match (args.width, args.height) {
        (Some(w), Some(h)) => vec![(w, h)],
        _ => vec![(512, 256), (256, 128)],
    };
    let max_disp = args.max_disp.unwrap_or(64);
    Ok(presets
        .iter()
        .flat_map(|&preset| {
            sizes.iter().map(move |&(width, height)| TrainRow { preset, width, height, max_disp })
        })
        .collect())
}

#[cfg(feature = "burn")]
fn run_train(args: &Args) -> Result<()> {
    let rows = train_rows(args)?;
    if !args.json {
        println!("Device: {}.", device_line(&args.device)?);
        println!(
            "| preset | size | s/step | steps/s | CPU s/step | forward s | backward s | loss s | peak MiB |"
        );
        println!("|---|---|---:|---:|---:|---:|---:|---:|---:|");
    }
    for TrainRow { preset, width, height, max_disp } in rows {
        let t = stereodnn_train::bench::train_step_timing(
            preset,
            max_disp,
            width,
            height,
            1,
            args.repeats.max(1),
            &args.device,
        )?;
        if args.json {
            println!("{}", serde_json::to_string(&t)?);
        } else {
            println!(
                "| {} | {}×{}×{} | {:.2} | {:.3} | {} | {:.2} | {:.2} | {:.3} | {} |",
                t.preset,
                width,
                height,
                max_disp,
                t.mean.step_s,
                t.steps_per_s,
                t.cpu_s_per_step.map_or("n/a".into(), |c| format!("{c:.2}")),
                t.mean.forward_s,
                t.mean.backward_s,
                t.mean.loss_s,
                t.peak_rss_bytes.map_or("n/a".into(), |b| format!("{:.0}", b as f64 / 1048576.0)),
            );
        }
    }
    Ok(())
}

/// `device` as the Burn engine opens it: its name and the adapter's (an unknown or absent
/// device is the error here, before any row runs).
#[cfg(feature = "burn")]
fn device_line(device: &str) -> Result<String> {
    let opened = stereodnn_model::device_from_name(device)?;
    Ok(format!("{device} = {}", stereodnn_model::device_label(&opened)))
}

/// Seconds of one slice of timed runs with `--vs-onnxruntime`, and the most slices of a row.
const SLICE_S: f64 = 10.0;
const MAX_SLICES: usize = 6;

/// Slices that the runtime's and ONNX Runtime's timed runs alternate in with `--vs-onnxruntime`:
/// one per [`SLICE_S`] of the budget, at most [`MAX_SLICES`], so that a drift of the machine's
/// speed within the minute reaches both columns alike (a row whose runs are longer than a slice
/// gets one a slice).
fn interleaved_slices(budget_s: f64) -> usize {
    ((budget_s / SLICE_S).round() as usize).clamp(1, MAX_SLICES)
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    if args.repeats == 0 {
        bail!("--repeats must be at least 1");
    }
    crate::pair::check_mem_limit(args.mem_limit_gib)?;
    #[cfg(feature = "burn")]
    if args.train {
        return run_train(&args);
    }
    #[cfg(not(feature = "burn"))]
    if args.train || args.vs_onnxruntime || args.engine != BenchEngines::Runtime || args.device != "cpu" {
        bail!(
            "--train, --vs-onnxruntime, --device and --engine burn|both need the Burn engine: this stereodnn \
             was built without it (cargo feature `burn`)"
        );
    }
    let budget_s = args.budget_s.unwrap_or(if args.vs_onnxruntime { 60.0 } else { 0.0 });
    if !(budget_s >= 0.0 && budget_s.is_finite()) {
        bail!("--budget-s {budget_s}: want a number of seconds ≥ 0");
    }
    #[cfg(feature = "burn")]
    let python = if args.vs_onnxruntime {
        use anyhow::Context;
        Some(stereodnn_onnx::ort::ensure_python().context("preparing ONNX Runtime (scripts/onnx_venv.sh)")?)
    } else {
        None
    };
    let onnx_dir = std::env::temp_dir().join(format!("stereodnn-bench-{}", std::process::id()));
    let readout = args.readout.readout()?;
    let refine = args.refine.refine()?;
    if !args.json {
        println!("Readout: {readout} (ML-argmax has none). Refinement: {}.", Refinement::label(refine));
        #[cfg(feature = "burn")]
        if args.engine != BenchEngines::Runtime {
            // The Burn peak column is the process's resident memory: on a GPU, the host side only.
            println!("Burn engine on {}.", device_line(&args.device)?);
        }
        println!(
            "| row | runtime ms | runtime GFLOP/s | runtime peak MiB | refine ms | Burn ms | Burn peak MiB | speed-up | ORT ms | ORT peak MiB | runtime vs ORT |"
        );
        println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    }
    let mib = |b: Option<u64>| b.map_or("n/a".to_string(), |b| format!("{:.0}", b as f64 / 1048576.0));
    let rows = rows(&args, readout)?;
    // Every row's graph is exported before anything is timed: the export's heap would otherwise
    // count in the runtime's peak memory of the row it ran beside.
    #[cfg(feature = "burn")]
    if python.is_some() {
        for row in &rows {
            stereodnn_onnx::bench::export_random(row, &onnx_dir)?;
        }
    }
    for row in rows {
        let label = row.label();
        let (bytes, weights) = row_weights(args.model.as_deref(), &row)?;
        let (left, right) = bench_pair(row.width, row.height)?;
        // ONNX Runtime's session, started (and warm) before the runtime is timed, so that the
        // two engines' runs can alternate.
        #[cfg(feature = "burn")]
        let mut ort = OrtTimer::start(python.as_deref(), &row, &onnx_dir)?;
        #[cfg(not(feature = "burn"))]
        let mut ort = OrtTimer::default();
        let slices = if args.vs_onnxruntime { interleaved_slices(budget_s) } else { 1 };
        let slice = (args.repeats.div_ceil(slices), budget_s / slices as f64, MAX_BUDGET_RUNS / slices);
        let (rt, refine_ms) = if args.engine != BenchEngines::Burn {
            let net = match &bytes {
                Some(b) => Network::from_bytes(b, None)?,
                None => random_network(row.preset, row.max_disp)?,
            };
            let mut engine = Engine::new(net.with_max_disp(row.max_disp)?.with_readout(row.readout))
                .with_memory_budget(crate::pair::memory_budget(args.mem_limit_gib));
            let mut timer = InferenceTimer::new(&mut engine, &left, &right, 1)?;
            // With ONNX Runtime, the runtime's runs and its alternate in slices of the budget,
            // each slice with its share of the runs' cap.
            for _ in 0..slices {
                timer.time(slice.0, slice.1, slice.2)?;
                ort.time(slice)?;
            }
            let timing = timer.finish()?;
            // ONNX Runtime's process (gigabytes at the large rows) ends before anything else runs.
            ort.finish()?;
            let refine_ms = match refine {
                Some(r) => Some(time_refine(r, &mut engine, &left, &right, args.repeats)?),
                None => None,
            };
            (Some(timing), refine_ms)
        } else {
            ort.time((args.repeats, budget_s, MAX_BUDGET_RUNS))?;
            ort.finish()?;
            (None, None)
        };
        let ort = ort.column;
        #[cfg(feature = "burn")]
        let burn = match &bytes {
            Some(b) if args.engine != BenchEngines::Runtime => {
                Some(time_burn(&args.device, b, &row, &left, &right, args.repeats)?)
            }
            _ => None,
        };
        #[cfg(not(feature = "burn"))]
        let burn: Option<BurnTiming> = None;
        if args.json {
            let json = serde_json::json!({
                "row": label,
                "weights": weights,
                "readout": row.readout.to_string(),
                "runtime_ms": rt.as_ref().map(|t| t.median_ms),
                "runtime_runs": rt.as_ref().map(|t| t.repeats),
                "runtime_gflops": rt.as_ref().map(|t| t.effective_gflops),
                "runtime_peak_bytes": rt.as_ref().and_then(|t| t.peak_rss_bytes),
                "runtime_isa": rt.as_ref().map(|t| format!("{:?}", t.isa)),
                "runtime_memory_plan": rt.as_ref().and_then(|t| t.memory_plan).map(|p| p.to_string()),
                "runtime_estimated_peak_bytes": rt.as_ref().map(|t| t.estimated_peak_bytes),
                "refine_ms": refine_ms,
                "burn_ms": burn.map(|b| b.0),
                "burn_peak_bytes": burn.and_then(|b| b.1),
                "ort_ms": ort.map(|o| o.0),
                "ort_peak_mib": ort.map(|o| o.1),
                "ort_runs": ort.map(|o| o.2),
            });
            println!("{json}");
        } else {
            let f = |v: Option<f64>, p: usize| v.map_or("n/a".to_string(), |v| format!("{v:.p$}"));
            let rt_ms = rt.as_ref().map(|t| t.median_ms);
            println!(
                "| {label} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                f(rt_ms, 0),
                f(rt.as_ref().map(|t| t.effective_gflops), 1),
                mib(rt.as_ref().and_then(|t| t.peak_rss_bytes)),
                f(refine_ms, 0),
                f(burn.map(|b| b.0), 0),
                mib(burn.and_then(|b| b.1)),
                f(rt_ms.zip(burn.map(|b| b.0)).map(|(r, b)| b / r), 2),
                f(ort.map(|o| o.0), 0),
                ort.map_or("n/a".into(), |o| format!("{:.0}", o.1)),
                f(rt_ms.zip(ort.map(|o| o.0)).map(|(r, o)| o / r), 2),
            );
        }
    }
    let _ = std::fs::remove_dir_all(&onnx_dir);
    Ok(())
}
