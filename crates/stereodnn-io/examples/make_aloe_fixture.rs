//! Builds the quarter-resolution Aloe fixture (`fixtures/aloe/`) from the full-size Middlebury
//! 2006 Aloe pair (1282×1110 JPEGs and an 8-bit `gt.png`, disparity scale 1, 0 = unknown).
//!
//! ```text
//! cargo run -p stereodnn-io --example make_aloe_fixture -- ../shared/data/middlebury-aloe fixtures/aloe
//! ```
//!
//! Method (deterministic, so the fixture is reproducible):
//! 1. crop the full-size images to 1280×1108 (drop the last 2 columns and rows, so that the
//!    size is an exact multiple of 4 and pixel coordinates stay unchanged);
//! 2. images: 4×4 box average (the exact area filter of a 4× reduction), rounded to 8 bits,
//!    written as `left.png` / `right.png` (320×277);
//! 3. ground truth: nearest sample (`gt(4x + 2, 4y + 2)`, no averaging across depth edges),
//!    disparity × 0.25 (exact: the reduction is exactly 4×), 0 = unknown kept invalid (never
//!    interpolated), written as a KITTI 16-bit PNG `gt_disp.png` so quarter pixels survive.

use std::path::{Path, PathBuf};
use stereodnn_core::DisparityMap;

const FACTOR: usize = 4;

fn fail(msg: String) -> ! {
    eprintln!("make_aloe_fixture: error: {msg}");
    std::process::exit(2)
}

fn open(path: &Path) -> image::DynamicImage {
    image::open(path).unwrap_or_else(|e| fail(format!("{}: {e}", path.display())))
}

fn box_reduce(img: &image::RgbImage, w: usize, h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(3 * w * h);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let mut sum = 0u32;
                for dy in 0..FACTOR {
                    for dx in 0..FACTOR {
                        sum +=
                            u32::from(img.get_pixel((FACTOR * x + dx) as u32, (FACTOR * y + dy) as u32)[c]);
                    }
                }
                let n = (FACTOR * FACTOR) as u32;
                out.push(((sum + n / 2) / n) as u8);
            }
        }
    }
    out
}

fn main() {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [src, dst] = args.as_slice() else {
        fail("usage: make_aloe_fixture <middlebury-aloe folder> <output folder>".into())
    };
    let left = open(&src.join("left.jpg")).into_rgb8();
    let right = open(&src.join("right.jpg")).into_rgb8();
    let gt = match open(&src.join("gt.png")) {
        image::DynamicImage::ImageLuma8(g) => g,
        other => fail(format!("gt.png must be 8-bit grey, found {:?}", other.color())),
    };
    let (fw, fh) = (left.width() as usize, left.height() as usize);
    for (name, w, h) in [("right.jpg", right.width(), right.height()), ("gt.png", gt.width(), gt.height())] {
        if (w as usize, h as usize) != (fw, fh) {
            fail(format!("{name} is {w}×{h}, left.jpg is {fw}×{fh}"));
        }
    }
    let (w, h) = (fw / FACTOR, fh / FACTOR);
    std::fs::create_dir_all(dst).unwrap_or_else(|e| fail(format!("{}: {e}", dst.display())));
    for (name, img) in [("left.png", &left), ("right.png", &right)] {
        let rgb = box_reduce(img, w, h);
        stereodnn_io::write_rgb_png(&dst.join(name), w, h, &rgb).unwrap_or_else(|e| fail(e.to_string()));
    }
    let mut values = Vec::with_capacity(w * h);
    let mut valid = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let v = gt.get_pixel((FACTOR * x + FACTOR / 2) as u32, (FACTOR * y + FACTOR / 2) as u32)[0];
            values.push(f32::from(v) / FACTOR as f32);
            valid.push(v > 0);
        }
    }
    let disp = DisparityMap::new(w, h, values, valid).unwrap_or_else(|e| fail(e.to_string()));
    stereodnn_io::write_kitti_disparity(&dst.join("gt_disp.png"), &disp)
        .unwrap_or_else(|e| fail(e.to_string()));
    println!(
        "wrote {}/{{left,right}}.png and gt_disp.png: {w}×{h} (from {fw}×{fh}), {} of {} gt pixels valid, range {:.2}–{:.2} px",
        dst.display(),
        disp.valid_count(),
        w * h,
        disp.values_px().iter().zip(disp.valid()).filter(|(_, v)| **v).map(|(d, _)| *d).fold(f32::INFINITY, f32::min),
        disp.max_valid().unwrap_or(0.0)
    );
}
