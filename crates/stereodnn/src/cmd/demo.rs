//! `stereodnn demo`: the default model on the bundled Aloe pair, scored against its ground truth.
//!
//! The pair is Middlebury 2006 "Aloe" at quarter resolution (320×277), embedded in the binary so
//! the demo runs from any folder (see `fixtures/aloe/README.md` for provenance and licence).

use crate::pair::{check_out_dir, check_scale, infer_pair, load_predictor, write_outputs};
use crate::predict::{EngineArgs, ReadoutArgs, RefineArgs, Refinement};
use anyhow::{Context, Result};
use std::path::PathBuf;

const ALOE_LEFT: &[u8] = include_bytes!("../../../../fixtures/aloe/left.png");
const ALOE_RIGHT: &[u8] = include_bytes!("../../../../fixtures/aloe/right.png");
const ALOE_GT: &[u8] = include_bytes!("../../../../fixtures/aloe/gt_disp.png");

/// Maximum disparity of the demo (the Aloe ground truth spans about 11–53 px at this size).
const DEMO_MAX_DISP: usize = 64;

/// Arguments of `stereodnn demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder (created if missing).
    #[arg(long, default_value = "stereodnn-demo")]
    pub out: PathBuf,
    /// Bundled model name or a weights file; default: the embedded default model.
    #[arg(long)]
    pub model: Option<String>,
    #[command(flatten)]
    pub engine: EngineArgs,
    #[command(flatten)]
    pub readout: ReadoutArgs,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Resize the pair by S before the network (in (0, 4]), with the maximum disparity scaled
    /// alike; scored at the pair's size. For studying scale; the figures quoted are at 1.
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Print the scores as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    check_scale(args.scale)?;
    // Check the output folder and load the model before writing anything: a bad --out or --model
    // leaves no files behind.
    check_out_dir(&args.out)?;
    // The networks take an even maximum disparity.
    let max_disp = (((DEMO_MAX_DISP as f64 * args.scale) / 2.0).round() as usize * 2).max(2);
    let refine = args.refine.refine()?;
    let mut predictor = load_predictor(
        args.model.as_deref(),
        &args.engine.choice()?,
        args.readout.readout()?,
        Some(max_disp),
        320,
    )?
    .with_refine(refine)?
    .with_right_context(args.refine.right_context_px());
    let input = args.out.join("input");
    std::fs::create_dir_all(&input).with_context(|| format!("creating {}", input.display()))?;
    let (left, right, gt) = (input.join("left.png"), input.join("right.png"), input.join("gt_disp.png"));
    for (path, bytes) in [(&left, ALOE_LEFT), (&right, ALOE_RIGHT), (&gt, ALOE_GT)] {
        stereodnn_io::atomic::write_atomic(path, bytes)?;
    }
    let result = infer_pair(&mut predictor, &left, &right, args.scale, None)?;
    let written =
        write_outputs(&args.out, &result, DEMO_MAX_DISP as f32, stereodnn_viz::Colormap::Kitti, None)?;

    let gt_disp = stereodnn_io::read_kitti_disparity(&gt)?;
    let counts = stereodnn_metrics::evaluate_image(
        "aloe",
        &result.disparity,
        &gt_disp,
        &stereodnn_metrics::EvalMasks::default(),
        &stereodnn_metrics::EvalConfig::default(),
    )?;
    let error_rgb = stereodnn_viz::kitti_error_image(&result.disparity, &gt_disp, None, false);
    let error_path = args.out.join("error.png");
    stereodnn_io::write_rgb_png(&error_path, gt_disp.width(), gt_disp.height(), &error_rgb)?;
    let s = counts.all.summary();
    let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2} %"));
    if args.json {
        let json = serde_json::json!({
            "model": predictor.name(),
            "preset": predictor.preset().to_string(),
            "max_disp": predictor.max_disp(),
            "readout": predictor.readout(),
            "refine": refine.map(|m| serde_json::json!({
                "kind": "weighted-median",
                "radius_px": m.filter.radius_px(),
                "sigma_color_levels": m.filter.sigma_color_levels(),
                "mirrored_pair": m.mirrored_pair,
                "confidence_exponent": m.filter.confidence_exponent(),
                "planes": m.planes.is_some(),
                "border_fill_run_px": m.border.map(|b| b.run_px()),
            })),
            "scale": args.scale,
            "network_ms": result.network_ms,
            "d1_all_pct": s.d1_all_pct,
            "bad_2_pct": s.mb_bad_2_pct,
            "epe_px": s.epe_px,
        });
        println!("{json}");
    } else {
        let at = if args.scale == 1.0 {
            String::new()
        } else {
            format!(", network at {} size", stereodnn_eval::scale_label(args.scale))
        };
        println!("Aloe (Middlebury 2006, 320×277, max disparity {} px{at})", predictor.max_disp());
        println!(
            "model       {}: {} preset, D = {} px",
            predictor.label(),
            predictor.preset(),
            predictor.max_disp()
        );
        if let Some(readout) = predictor.readout() {
            println!("readout     {readout}");
        }
        println!("refinement  {}", Refinement::label(refine));
        let with = if refine.is_some() { " (with the refinement)" } else { "" };
        println!("network     {:.0} ms{with}", result.network_ms);
        println!("D1-all      {}   (KITTI rule, background interpolation)", pct(s.d1_all_pct));
        println!("bad-2       {}   (Middlebury)", pct(s.mb_bad_2_pct));
        println!("EPE         {}", s.epe_px.map_or("n/a".to_string(), |v| format!("{v:.3} px")));
        println!("outputs     {}", args.out.display());
        for p in written.iter().chain(std::iter::once(&error_path)) {
            println!("  {}", p.display());
        }
    }
    Ok(())
}
