//! Reading the disparity files that `score` and `colorize` are given, with the checks both make.

use anyhow::{bail, Context, Result};
use std::path::Path;
use stereodnn_core::DisparityMap;
use stereodnn_io::{masks, DisparityFormat, DisparityHint};

/// Reads a disparity file and multiplies it by `scale`.
pub fn read_scaled(path: &Path, scale: f32, what: &str) -> Result<(DisparityMap, DisparityFormat)> {
    let (mut d, fmt) = stereodnn_io::read_disparity_with_format(path, DisparityHint::default())
        .with_context(|| format!("reading the {what}"))?;
    if scale != 1.0 {
        d.scale_values(scale);
    }
    Ok((d, fmt))
}

/// Refuses a disparity map with negative valid values (a disparity of a rectified pair is ≥ 0;
/// negatives mean a corrupt or mis-signed file) and, unless `allow_empty`, one with no valid pixel
/// (NaN and ±inf are the formats' "unknown" and are invalid pixels, not errors).
pub fn check_disparity_values(path: &Path, d: &DisparityMap, what: &str, allow_empty: bool) -> Result<()> {
    let (w, values, valid) = (d.width(), d.values_px(), d.valid());
    let mut negatives = (0usize, None);
    for (i, (v, ok)) in values.iter().zip(valid).enumerate() {
        if *ok && *v < 0.0 {
            negatives.0 += 1;
            negatives.1.get_or_insert((i % w, i / w, *v));
        }
    }
    if let (n, Some((x, y, v))) = negatives {
        bail!(
            "{}: {what} has {n} negative disparities (first {v} px at x={x}, y={y}); disparities must be \
             ≥ 0 (NaN or inf mark unknown pixels)",
            path.display()
        );
    }
    if !allow_empty && d.valid_count() == 0 {
        bail!(
            "{}: {what} has no valid pixel ({}×{}, all NaN, inf or 0)",
            path.display(),
            d.width(),
            d.height()
        );
    }
    Ok(())
}

/// Reads a non-occlusion mask and checks its size.
pub fn read_noc(path: &Path, width: usize, height: usize) -> Result<Vec<bool>> {
    let (w, h, m) = masks::read_noc_mask(path).context("reading the non-occlusion mask")?;
    if (w, h) != (width, height) {
        bail!("{}: non-occlusion mask is {w}×{h} but the ground truth is {width}×{height}", path.display());
    }
    Ok(m)
}
