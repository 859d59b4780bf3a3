//! `stereodnn colorize`: colour map of a disparity file, optionally its KITTI error map against a
//! ground truth, its depth PNG, its point cloud (PLY) and a bird's-eye view of it.
//!
//! Every output is computed before the first one is written, and each is written atomically, so
//! a bad input leaves no output behind.

use crate::disparity_input::{check_disparity_values, read_noc, read_scaled};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use stereodnn_core::StereoCalibration;
use stereodnn_viz::{colormap, Colormap, TopDownConfig};

/// Arguments of `stereodnn colorize`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Disparity file (KITTI 16-bit PNG, Middlebury 8-bit PNG, PFM, NPY).
    #[arg(long)]
    pub disp: PathBuf,
    /// Colour map PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// kitti (the devkit's map) or paper (KRYGCBMW, ΔE-spaced).
    #[arg(long, default_value = "kitti")]
    pub colormap: Colormap,
    /// Disparity drawn as the last colour (default: the largest valid disparity).
    #[arg(long)]
    pub max_disp: Option<f32>,
    /// Multiply the disparity values by this after reading.
    #[arg(long, default_value_t = 1.0)]
    pub disp_scale: f32,
    /// Ground truth for the KITTI error map (needs --error-out).
    #[arg(long, requires = "error_out")]
    pub error_vs: Option<PathBuf>,
    /// KITTI error map PNG to write (needs --error-vs).
    #[arg(long, requires = "error_vs")]
    pub error_out: Option<PathBuf>,
    /// Multiply the ground-truth values (of --error-vs and --overlay) by this after reading.
    #[arg(long, default_value_t = 1.0)]
    pub gt_scale: f32,
    /// Non-occlusion mask for the error map (occluded pixels drawn at half brightness).
    #[arg(long, requires = "error_vs")]
    pub noc_mask: Option<PathBuf>,
    /// Draw the error map as the devkit's PNGs look (each pixel paints 3×3, border skipped).
    #[arg(long, requires = "error_vs")]
    pub devkit_dilation: bool,
    /// Bird's-eye view PNG of the point cloud to write (needs a calibration).
    #[arg(long)]
    pub topdown: Option<PathBuf>,
    /// Disparity file whose points are drawn in green over the bird's-eye view (ground truth, LIDAR).
    #[arg(long, requires = "topdown")]
    pub overlay: Option<PathBuf>,
    /// Longest side of the bird's-eye view in pixels (x and z share one metric scale).
    #[arg(long, default_value_t = 640)]
    pub topdown_width: usize,
    /// Grid spacing of the bird's-eye view in metres (default: a 1-2-5 step).
    #[arg(long)]
    pub grid_m: Option<f32>,
    /// Binary PLY point cloud to write (needs a calibration).
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// 16-bit depth PNG (metres × 256, 0 = invalid) to write (needs a calibration).
    #[arg(long)]
    pub depth_png: Option<PathBuf>,
    /// Left image giving the points their colours (same size as the disparity).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Drop points farther than this (metres).
    #[arg(long)]
    pub max_depth_m: Option<f32>,
    /// Focal length in pixels (with --baseline-m; or use --calib).
    #[arg(long, conflicts_with = "calib", requires = "baseline_m")]
    pub focal_px: Option<f64>,
    /// Baseline in metres.
    #[arg(long, conflicts_with = "calib", requires = "focal_px")]
    pub baseline_m: Option<f64>,
    /// `cx_right − cx_left` in pixels (Middlebury doffs; 0 for KITTI).
    #[arg(long, conflicts_with = "calib", default_value_t = 0.0)]
    pub doffs_px: f64,
    /// Principal point x in pixels (default: the image centre).
    #[arg(long, conflicts_with = "calib")]
    pub cx_px: Option<f64>,
    /// Principal point y in pixels (default: the image centre).
    #[arg(long, conflicts_with = "calib")]
    pub cy_px: Option<f64>,
    /// Calibration file: Middlebury calib.txt, KITTI calib_cam_to_cam.txt, or a JSON rig.
    #[arg(long)]
    pub calib: Option<PathBuf>,
}

fn check_positive(name: &str, v: f32) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        bail!("{name} must be a positive number, got {v}");
    }
    Ok(())
}

fn check_out_dir(path: &Path) -> Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if parent.exists() && !parent.is_dir() {
        bail!("{}: {} is a file, not a folder", path.display(), parent.display());
    }
    if !parent.is_dir() {
        bail!("{}: output folder {} does not exist", path.display(), parent.display());
    }
    Ok(())
}

/// An RGB8 image waiting to be written.
struct RgbOutput {
    path: PathBuf,
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    note: String,
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    check_positive("--disp-scale", args.disp_scale)?;
    check_positive("--gt-scale", args.gt_scale)?;
    if let Some(m) = args.max_disp {
        check_positive("--max-disp", m)?;
    }
    if let Some(m) = args.max_depth_m {
        check_positive("--max-depth-m", m)?;
    }
    let outputs: Vec<&PathBuf> =
        [Some(&args.out), args.error_out.as_ref(), args.topdown.as_ref(), args.ply.as_ref()]
            .into_iter()
            .chain([args.depth_png.as_ref()])
            .flatten()
            .collect();
    for (i, p) in outputs.iter().enumerate() {
        check_out_dir(p)?;
        if outputs[..i].contains(p) {
            bail!("{}: given as two different outputs", p.display());
        }
    }
    let (disp, _) = read_scaled(&args.disp, args.disp_scale, "disparity")?;
    check_disparity_values(&args.disp, &disp, "disparity", false)?;
    let (w, h) = (disp.width(), disp.height());
    let max_disp = args.max_disp.unwrap_or_else(|| colormap::default_max_disp(&disp));
    let mut writes = vec![RgbOutput {
        path: args.out.clone(),
        width: w,
        height: h,
        rgb: stereodnn_viz::colorize(&disp, args.colormap, max_disp),
        note: format!("{} colour map, max {max_disp} px", args.colormap),
    }];

    if let (Some(gt_path), Some(err_out)) = (&args.error_vs, &args.error_out) {
        let (gt, _) = read_scaled(gt_path, args.gt_scale, "ground truth")?;
        check_disparity_values(gt_path, &gt, "ground truth", false)?;
        if (gt.width(), gt.height()) != (w, h) {
            bail!(
                "{}: ground truth is {}×{} but the disparity is {w}×{h}",
                gt_path.display(),
                gt.width(),
                gt.height()
            );
        }
        let noc = args.noc_mask.as_deref().map(|p| read_noc(p, w, h)).transpose()?;
        let rgb = stereodnn_viz::kitti_error_image(&disp, &gt, noc.as_deref(), args.devkit_dilation);
        writes.push(RgbOutput {
            path: err_out.clone(),
            width: w,
            height: h,
            rgb,
            note: "KITTI error map".into(),
        });
    }

    let wants_geometry = args.topdown.is_some() || args.ply.is_some() || args.depth_png.is_some();
    let calib = match (&args.calib, args.focal_px, args.baseline_m) {
        (Some(path), _, _) => {
            Some(stereodnn_io::calib::read_stereo_calibration(path).context("reading the calibration")?)
        }
        (None, Some(f), Some(b)) => Some(
            StereoCalibration::new(
                f,
                args.cx_px.unwrap_or(w as f64 / 2.0),
                args.cy_px.unwrap_or(h as f64 / 2.0),
                b,
                args.doffs_px,
            )
            .context("--focal-px / --baseline-m / --doffs-px")?,
        ),
        _ => None,
    };
    let mut ply_cloud = None;
    let mut depth = None;
    if wants_geometry {
        let Some(calib) = calib else {
            bail!("--topdown, --ply and --depth-png need a calibration: --calib FILE or --focal-px F --baseline-m B");
        };
        let image = match &args.image {
            Some(p) => {
                let img = stereodnn_io::read_image(p).context("reading the image")?;
                if (img.width(), img.height()) != (w, h) {
                    bail!(
                        "{}: image is {}×{} but the disparity is {w}×{h}",
                        p.display(),
                        img.width(),
                        img.height()
                    );
                }
                Some(img)
            }
            None => None,
        };
        let cloud =
            stereodnn_viz::point_cloud_from_disparity(&disp, &calib, image.as_ref(), args.max_depth_m)?;
        if let Some(path) = &args.topdown {
            let overlay = match &args.overlay {
                Some(p) => {
                    let (o, _) = read_scaled(p, args.gt_scale, "overlay")?;
                    check_disparity_values(p, &o, "overlay", true)?;
                    if (o.width(), o.height()) != (w, h) {
                        bail!(
                            "{}: overlay is {}×{} but the disparity is {w}×{h}",
                            p.display(),
                            o.width(),
                            o.height()
                        );
                    }
                    Some(stereodnn_viz::point_cloud_from_disparity(&o, &calib, None, args.max_depth_m)?)
                }
                None => None,
            };
            let cfg = TopDownConfig {
                width_px: args.topdown_width,
                grid_step_m: args.grid_m,
                ..Default::default()
            };
            let view = stereodnn_viz::render_topdown(&cloud, overlay.as_ref(), &cfg);
            let note = format!(
                "bird's-eye view {}×{}: x {:.2}..{:.2} m, z {:.2}..{:.2} m, grid {} m, {} points",
                view.width,
                view.height,
                view.x_range_m.0,
                view.x_range_m.1,
                view.z_range_m.0,
                view.z_range_m.1,
                view.grid_step_m,
                cloud.len()
            );
            writes.push(RgbOutput {
                path: path.clone(),
                width: view.width,
                height: view.height,
                rgb: view.rgb,
                note,
            });
        }
        if args.depth_png.is_some() {
            depth = Some(stereodnn_viz::depth_from_disparity(&disp, &calib));
        }
        ply_cloud = Some(cloud);
    }

    // Everything is computed: write.
    for o in &writes {
        stereodnn_io::write_rgb_png(&o.path, o.width, o.height, &o.rgb)?;
        println!("wrote {} ({})", o.path.display(), o.note);
    }
    if let (Some(path), Some(depth)) = (&args.depth_png, &depth) {
        stereodnn_viz::write_depth_png(path, w, h, depth)?;
        println!("wrote {} (depth, metres × 256)", path.display());
    }
    if let (Some(path), Some(cloud)) = (&args.ply, &ply_cloud) {
        stereodnn_viz::write_ply(path, cloud)?;
        println!("wrote {} ({} points)", path.display(), cloud.len());
    }
    Ok(())
}
