//! `stereodnn rectify`: a raw pair from a calibrated stereo camera made a rectified pair (OpenCV's
//! stereoRectify with alpha 0, bilinear remap), with the rectified rig in `rectification.json`.

use crate::pair::{
    check_out_dir, encode_rectification_json, encode_rgb_png, load_stereo_calib, read_rectified_pair,
    write_all_or_nothing,
};
use anyhow::Result;
use std::path::PathBuf;

/// Arguments of `stereodnn rectify`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// The stereo calibration: one OpenCV FileStorage file (YAML or JSON: K1 D1 K2 D2 R T, image
    /// size; T in metres) or two ROS camera_info files (left, right).
    #[arg(long, num_args = 1..=2, value_name = "FILE", required = true)]
    pub stereo_calib: Vec<PathBuf>,
    /// Raw left image.
    #[arg(long)]
    pub left: PathBuf,
    /// Raw right image.
    #[arg(long)]
    pub right: PathBuf,
    /// Output folder (created if missing): left.png, right.png, rectification.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    check_out_dir(&args.out)?;
    let rig = load_stereo_calib(&args.stereo_calib)?;
    let rectifier = rig.rectifier()?;
    let (left, right) = read_rectified_pair(&rig, &rectifier, &args.left, &args.right)?;
    // Everything is encoded before the first file is written, and written all or nothing.
    let files = vec![
        ("left.png", encode_rgb_png(&left, "left.png")?),
        ("right.png", encode_rgb_png(&right, "right.png")?),
        ("rectification.json", encode_rectification_json(&rig)?),
    ];
    write_all_or_nothing(&args.out, files)?;
    eprintln!("stereodnn: rectified pair → {}", args.out.display());
    Ok(())
}
