//! Point clouds from disparity and calibration, written as binary little-endian PLY.

use crate::VizError;

use std::path::Path;
use stereodnn_core::{DisparityMap, ImageRgb, StereoCalibration};

/// Points in the left camera's frame (`x` right, `y` down, `z` forward, metres) with colours.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// `[x, y, z]` in metres, camera frame.
    pub points_m: Vec<[f32; 3]>,
    /// RGB8 colour of each point.
    pub colors: Vec<[u8; 3]>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points_m.len()
    }

    /// Whether there is no point.
    pub fn is_empty(&self) -> bool {
        self.points_m.is_empty()
    }
}

/// Back-projects every valid disparity: `z = f·B/(d + doffs)`, `x = (u − cx)·z/f`,
/// `y = (v − cy)·z/f`. Colours come from `image` (same size as `disp`) or are white. Points
/// farther than `max_depth_m` are dropped.
pub fn point_cloud_from_disparity(
    disp: &DisparityMap,
    calib: &StereoCalibration,
    image: Option<&ImageRgb>,
    max_depth_m: Option<f32>,
) -> Result<PointCloud, VizError> {
    let (w, h) = (disp.width(), disp.height());
    if let Some(img) = image {
        if (img.width(), img.height()) != (w, h) {
            return Err(VizError::SizeMismatch {
                what: "image",
                width: img.width(),
                height: img.height(),
                disp_width: w,
                disp_height: h,
            });
        }
    }
    let mut cloud = PointCloud::default();
    let (f, cx, cy) = (calib.focal_px, calib.cx_px, calib.cy_px);
    for y in 0..h {
        for x in 0..w {
            let Some(z) = disp.get(x, y).and_then(|d| calib.depth_m(d)) else { continue };
            if max_depth_m.is_some_and(|m| z > m) {
                continue;
            }
            let z64 = f64::from(z);
            let px = ((x as f64 - cx) * z64 / f) as f32;
            let py = ((y as f64 - cy) * z64 / f) as f32;
            cloud.points_m.push([px, py, z]);
            let rgb = match image {
                Some(img) => [0, 1, 2].map(|c| (img.get(c, x, y).clamp(0.0, 1.0) * 255.0).round() as u8),
                None => [255, 255, 255],
            };
            cloud.colors.push(rgb);
        }
    }
    Ok(cloud)
}

/// The PLY header of a cloud of `n` coloured points.
fn ply_header(n: usize) -> String {
    format!(
        "ply\nformat binary_little_endian 1.0\ncomment stereodnn point cloud: left camera frame, x right, y down, z forward, metres\n\
         element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
}

/// The bytes of a binary little-endian PLY (`float x y z`, `uchar red green blue`) of `cloud`.
pub fn encode_ply(cloud: &PointCloud) -> Result<Vec<u8>, VizError> {
    if cloud.colors.len() != cloud.points_m.len() {
        return Err(VizError::Config(format!(
            "point cloud has {} points but {} colours",
            cloud.points_m.len(),
            cloud.colors.len()
        )));
    }
    let header = ply_header(cloud.len());
    let mut out = Vec::with_capacity(header.len() + 15 * cloud.len());
    out.extend_from_slice(header.as_bytes());
    for (p, c) in cloud.points_m.iter().zip(&cloud.colors) {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(c);
    }
    Ok(out)
}

/// Writes a binary little-endian PLY (`float x y z`, `uchar red green blue`), atomically.
pub fn write_ply(path: &Path, cloud: &PointCloud) -> Result<(), VizError> {
    let bytes = encode_ply(cloud)?;
    stereodnn_io::atomic::write_atomic(path, &bytes)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_projection_and_ply_layout() {
        let calib = StereoCalibration::new(100.0, 1.0, 0.0, 0.5, 0.0).unwrap();
        let d = DisparityMap::new(2, 1, vec![10.0, 25.0], vec![true, true]).unwrap();
        let img = ImageRgb::from_interleaved_u8(2, 1, &[255, 0, 0, 0, 0, 255]).unwrap();
        let cloud = point_cloud_from_disparity(&d, &calib, Some(&img), None).unwrap();
        // z = 100·0.5/10 = 5 m at u = 0: x = (0 − 1)·5/100 = −0.05 m.
        assert_eq!(cloud.points_m, vec![[-0.05, 0.0, 5.0], [0.0, 0.0, 2.0]]);
        assert_eq!(cloud.colors, vec![[255, 0, 0], [0, 0, 255]]);
        assert_eq!(point_cloud_from_disparity(&d, &calib, None, Some(3.0)).unwrap().len(), 1);
        let wrong = ImageRgb::filled(3, 1, [0.0; 3]).unwrap();
        assert!(point_cloud_from_disparity(&d, &calib, Some(&wrong), None).is_err());

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.ply");
        write_ply(&p, &cloud).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let header = ply_header(2);
        assert!(bytes.starts_with(header.as_bytes()));
        let body = &bytes[header.len()..];
        assert_eq!(body.len(), 2 * 15);
        assert_eq!(f32::from_le_bytes(body[8..12].try_into().unwrap()), 5.0);
        assert_eq!(&body[12..15], &[255, 0, 0]);
    }
}
