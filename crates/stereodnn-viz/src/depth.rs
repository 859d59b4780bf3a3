//! Depth from disparity, and the 16-bit depth PNG (`metres × 256`, `0` = invalid) of the KITTI
//! depth-completion archives.

use crate::VizError;
use std::path::Path;
use stereodnn_core::{DisparityMap, StereoCalibration};

/// Depth in metres of every pixel (`focal_px · baseline_m / (d + doffs_px)`), `None` where the
/// disparity is invalid or `d + doffs ≤ 0` (at infinity).
pub fn depth_from_disparity(disp: &DisparityMap, calib: &StereoCalibration) -> Vec<Option<f32>> {
    disp.values_px()
        .iter()
        .zip(disp.valid())
        .map(|(d, ok)| if *ok { calib.depth_m(*d) } else { None })
        .collect()
}

/// 16-bit codes of depths: `round(z · 256)` clamped to `[1, 65535]` (so at most 255.996 m),
/// `0` where invalid.
pub fn encode_depth_values(depth_m: &[Option<f32>]) -> Vec<u16> {
    depth_m.iter().map(|z| z.map_or(0, |z| (z * 256.0).round().clamp(1.0, 65535.0) as u16)).collect()
}

/// Writes a 16-bit depth PNG (`metres × 256`), atomically.
pub fn write_depth_png(
    path: &Path,
    width: usize,
    height: usize,
    depth_m: &[Option<f32>],
) -> Result<(), VizError> {
    stereodnn_io::kitti_png::write_u16_png(path, width, height, &encode_depth_values(depth_m))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_and_png_codes() {
        let calib = StereoCalibration::new(100.0, 1.0, 1.0, 0.5, 0.0).unwrap();
        let d = DisparityMap::new(3, 1, vec![10.0, 0.0, 0.1], vec![true, true, false]).unwrap();
        let z = depth_from_disparity(&d, &calib);
        assert_eq!(z, vec![Some(5.0), None, None]);
        assert_eq!(encode_depth_values(&[Some(5.0), None, Some(1000.0), Some(0.0)]), vec![1280, 0, 65535, 1]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("depth.png");
        write_depth_png(&p, 3, 1, &z).unwrap();
        let back = stereodnn_io::read_kitti_disparity(&p).unwrap();
        assert_eq!(back.get(0, 0), Some(5.0));
        assert_eq!(back.get(1, 0), None);
    }
}
