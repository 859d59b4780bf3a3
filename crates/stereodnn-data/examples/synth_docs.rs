//! Writes the documentation images of the synthetic generator:
//! `docs/images/synth_left.png`, `synth_right.png`, `synth_disp_kitti.png` (left truth in the
//! KITTI colour map) and `synth_lidar_overlay.png` (LIDAR points, coloured the same way, on
//! the darkened left image).
//!
//! Run from the workspace root: `cargo run -p stereodnn-data --example synth_docs [-- OUT_DIR SEED INDEX]`.

use std::path::PathBuf;
use stereodnn_data::synth::{generate, SynthConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(args.get(1).map_or("docs/images", |s| s.as_str()));
    let seed: u64 = args.get(2).map_or(Ok(7), |s| s.parse())?;
    let index: u64 = args.get(3).map_or(Ok(0), |s| s.parse())?;
    std::fs::create_dir_all(&out)?;
    let cfg = SynthConfig { width: 1024, height: 320, ..SynthConfig::default() };
    let s = generate(&cfg, seed, index)?;
    let (w, h) = (s.width(), s.height());
    let left = s.left.to_interleaved_u8();
    stereodnn_io::write_rgb_png(&out.join("synth_left.png"), w, h, &left)?;
    stereodnn_io::write_rgb_png(&out.join("synth_right.png"), w, h, &s.right.to_interleaved_u8())?;
    let disp = s.disp_left.as_ref().ok_or("no disparity")?;
    let max_disp = cfg.max_disp;
    let mut rgb = Vec::with_capacity(3 * w * h);
    for y in 0..h {
        for x in 0..w {
            rgb.extend_from_slice(
                &disp.get(x, y).map_or([0, 0, 0], |d| stereodnn_viz::kitti_rgb(d / max_disp)),
            );
        }
    }
    stereodnn_io::write_rgb_png(&out.join("synth_disp_kitti.png"), w, h, &rgb)?;
    let lidar = s.lidar_left.as_ref().ok_or("no LIDAR")?;
    let mut overlay: Vec<u8> = left.iter().map(|v| (f32::from(*v) * 0.45) as u8).collect();
    for y in 0..h {
        for x in 0..w {
            if let Some(d) = lidar.get(x, y) {
                overlay[3 * (y * w + x)..3 * (y * w + x) + 3]
                    .copy_from_slice(&stereodnn_viz::kitti_rgb(d / max_disp));
            }
        }
    }
    stereodnn_io::write_rgb_png(&out.join("synth_lidar_overlay.png"), w, h, &overlay)?;
    let n = (w * h) as f32;
    println!(
        "wrote {}: disparity {:.2}..{:.2} px, LIDAR density {:.2} %, noc {:.1} %",
        out.display(),
        disp.values_px().iter().cloned().fold(f32::INFINITY, f32::min),
        disp.max_valid().unwrap_or(0.0),
        100.0 * lidar.valid_count() as f32 / n,
        100.0 * s.noc_mask.as_ref().map_or(0, |m| m.iter().filter(|v| **v).count()) as f32 / n,
    );
    Ok(())
}
