//! `stereodnn score`: the official metrics of one predicted disparity file against a ground
//! truth file (KITTI 16-bit PNG, Middlebury 8-bit PNG, PFM or NPY, recognised by content).

use crate::disparity_input::{check_disparity_values, read_noc, read_scaled};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::PathBuf;
use stereodnn_io::masks;
use stereodnn_metrics::{
    match_resolution, EvalConfig, EvalMasks, Evaluator, ImageCounts, RegionSummary, Summary,
};

/// Arguments of `stereodnn score`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Predicted disparity (KITTI 16-bit PNG, Middlebury 8-bit PNG, PFM, NPY). At 1/2 or 1/4 of
    /// the ground truth's size it is upsampled as Middlebury's evaldisp does (nearest, values × s).
    #[arg(long)]
    pub pred: PathBuf,
    /// Ground-truth disparity (same formats); its invalid pixels are not evaluated.
    #[arg(long)]
    pub gt: PathBuf,
    /// Non-occlusion mask: KITTI disp_noc_0 (16-bit, non-zero), Middlebury mask0nocc (8-bit, 255),
    /// or a PFM/NPY whose finite pixels are non-occluded. Adds the "noc" rows.
    #[arg(long)]
    pub noc_mask: Option<PathBuf>,
    /// KITTI object map (8-bit PNG, 0 = background) for D1-bg / D1-fg; without it all is background.
    #[arg(long)]
    pub obj_map: Option<PathBuf>,
    /// Multiply the ground-truth values by this after reading (e.g. 0.333 for an 8-bit
    /// Middlebury third-size PNG, whose values are disparity × 3).
    #[arg(long, default_value_t = 1.0)]
    pub gt_scale: f32,
    /// Multiply the predicted values by this after reading.
    #[arg(long, default_value_t = 1.0)]
    pub pred_scale: f32,
    /// Middlebury: clip valid predictions to [0, MAX_DISP] px (ground-truth resolution), as
    /// evaldisp clips to ndisp.
    #[arg(long)]
    pub max_disp: Option<f32>,
    /// Print JSON (counts and values) instead of the table.
    #[arg(long)]
    pub json: bool,
}

fn check_scale(name: &str, s: f32) -> Result<()> {
    if !(s.is_finite() && s > 0.0) {
        bail!("{name} must be a positive number, got {s}");
    }
    Ok(())
}

#[derive(Serialize)]
struct Report<'a> {
    pred: String,
    gt: String,
    pred_format: String,
    gt_format: String,
    width: usize,
    height: usize,
    pred_upscale: usize,
    max_disp_px: Option<f32>,
    summary: &'a Summary,
    counts: &'a ImageCounts,
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.4}"))
}

fn table(summary: &Summary) -> String {
    let mut out = String::new();
    let rows: Vec<(&str, &RegionSummary)> =
        std::iter::once(("all", &summary.all)).chain(summary.noc.as_ref().map(|n| ("noc", n))).collect();
    out.push_str(&format!(
        "{:<6}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n",
        "KITTI", "D1-bg%", "D1-fg%", "D1-all%", "density%", "EPE px", "EPE-fill", "bad-1%", "bad-3%"
    ));
    for (name, r) in &rows {
        out.push_str(&format!(
            "{:<6}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n",
            name,
            cell(r.d1_bg_pct),
            cell(r.d1_fg_pct),
            cell(r.d1_all_pct),
            cell(r.density_pct),
            cell(r.epe_px),
            cell(r.epe_filled_px),
            cell(r.bad_1_pct),
            cell(r.bad_3_pct)
        ));
    }
    out.push_str(&format!(
        "{:<6}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n",
        "MB", "bad-0.5%", "bad-1%", "bad-2%", "bad-4%", "invalid%", "totbad2%", "avgerr"
    ));
    for (name, r) in &rows {
        out.push_str(&format!(
            "{:<6}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n",
            name,
            cell(r.mb_bad_0_5_pct),
            cell(r.mb_bad_1_pct),
            cell(r.mb_bad_2_pct),
            cell(r.mb_bad_4_pct),
            cell(r.mb_invalid_pct),
            cell(r.mb_totbad_2_pct),
            cell(r.mb_avgerr_px)
        ));
    }
    out
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    check_scale("--gt-scale", args.gt_scale)?;
    check_scale("--pred-scale", args.pred_scale)?;
    if let Some(m) = args.max_disp {
        check_scale("--max-disp", m)?;
    }
    let (gt, gt_fmt) = read_scaled(&args.gt, args.gt_scale, "ground truth")?;
    check_disparity_values(&args.gt, &gt, "ground truth", false)?;
    // A prediction may be anything: wrong values are what the metrics measure.
    let (pred, pred_fmt) = read_scaled(&args.pred, args.pred_scale, "prediction")?;
    let (w, h) = (gt.width(), gt.height());
    let (pred, upscale) = match_resolution(&pred, w, h).with_context(|| {
        format!("{}: prediction does not match the ground truth {}", args.pred.display(), args.gt.display())
    })?;
    let noc = args.noc_mask.as_deref().map(|p| read_noc(p, w, h)).transpose()?;
    let obj = match args.obj_map.as_deref() {
        Some(p) => {
            let (ow, oh, o) = masks::read_obj_map(p).context("reading the object map")?;
            if (ow, oh) != (w, h) {
                bail!("{}: object map is {ow}×{oh} but the ground truth is {w}×{h}", p.display());
            }
            Some(o)
        }
        None => None,
    };
    let mut ev = Evaluator::new(EvalConfig { max_disp_px: args.max_disp });
    let name = args.pred.display().to_string();
    let masks = EvalMasks { noc: noc.as_deref(), obj_map: obj.as_deref() };
    ev.add(&name, &pred, &gt, &masks).context("scoring")?;
    let summary = ev.summary();
    let counts = &ev.images()[0];
    if args.json {
        let report = Report {
            pred: args.pred.display().to_string(),
            gt: args.gt.display().to_string(),
            pred_format: pred_fmt.to_string(),
            gt_format: gt_fmt.to_string(),
            width: w,
            height: h,
            pred_upscale: upscale,
            max_disp_px: args.max_disp,
            summary: &summary,
            counts,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let up = if upscale > 1 { format!(", prediction upsampled ×{upscale}") } else { String::new() };
        println!(
            "pred {} ({pred_fmt}) vs gt {} ({gt_fmt}), {w}×{h}, {} gt pixels{up}",
            args.pred.display(),
            args.gt.display(),
            counts.all.kitti.pixels_all
        );
        print!("{}", table(&summary));
    }
    Ok(())
}
