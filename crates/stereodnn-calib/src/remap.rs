//! The undistort-rectify maps (OpenCV's `initUndistortRectifyMap(K, D, R, P, size, CV_32FC1)`)
//! and the bilinear remap of an image through them.

use crate::linalg::{Mat3, Mat34};
use crate::rectify::Rectification;
use crate::rig::{CameraModel, ImageSize};
use crate::CalibError;
use std::path::Path;
use stereodnn_core::ImageRgb;

/// For every pixel of the rectified image, the pixel of the raw image it shows (`f32`, as
/// OpenCV's `CV_32FC1` maps), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RectifyMap {
    size: ImageSize,
    map_x_px: Vec<f32>,
    map_y_px: Vec<f32>,
}

impl RectifyMap {
    /// The map of one camera (`None` for an empty size or a singular `P · R`), as `cv::initUndistortRectifyMap(K, D, R, P, size, CV_32FC1)`: the
    /// rectified pixel `(j, i)` is the ray `(P[:, :3] · R)⁻¹ · (j, i, 1)` of the raw camera, seen
    /// through its distortion and `K`.
    pub fn new(camera: &CameraModel, r: &Mat3, p: &Mat34, size: ImageSize) -> Option<Self> {
        let (w, h) = (size.width_px, size.height_px);
        if w == 0 || h == 0 {
            return None;
        }
        let (_, ir) = Rectification::pixel_from_raw_ray(p, r)?;
        let mut map_x_px = Vec::with_capacity(w * h);
        let mut map_y_px = Vec::with_capacity(w * h);
        for i in 0..h {
            let row = i as f64;
            for j in 0..w {
                let col = j as f64;
                let rx = ir[0][0] * col + ir[0][1] * row + ir[0][2];
                let ry = ir[1][0] * col + ir[1][1] * row + ir[1][2];
                let rw = ir[2][0] * col + ir[2][1] * row + ir[2][2];
                let inv_w = 1.0 / rw;
                let (u, v) = camera.project_normalized(rx * inv_w, ry * inv_w);
                map_x_px.push(u as f32);
                map_y_px.push(v as f32);
            }
        }
        Some(Self { size, map_x_px, map_y_px })
    }

    /// The map's (the rectified image's) size.
    pub fn size(&self) -> ImageSize {
        self.size
    }

    /// Raw x of every rectified pixel, row-major, px.
    pub fn map_x_px(&self) -> &[f32] {
        &self.map_x_px
    }

    /// Raw y of every rectified pixel, row-major, px.
    pub fn map_y_px(&self) -> &[f32] {
        &self.map_y_px
    }

    /// `image` seen through the map: bilinear interpolation, taps outside the image black
    /// (OpenCV's `remap(…, INTER_LINEAR, BORDER_CONSTANT, 0)`, without its 1/32-pixel
    /// quantization of the map). The image may have any size; the result has the map's.
    pub fn remap(&self, image: &ImageRgb) -> ImageRgb {
        let (w, h) = (self.size.width_px, self.size.height_px);
        let n = w * h;
        let mut data = vec![0.0f32; 3 * n];
        for c in 0..3 {
            let plane = image.plane(c);
            let out = &mut data[c * n..(c + 1) * n];
            for (i, v) in out.iter_mut().enumerate() {
                *v = bilinear_black(plane, image.width(), image.height(), self.map_x_px[i], self.map_y_px[i]);
            }
        }
        ImageRgb::from_planar(w, h, data)
            .expect("the buffer has the map's size, which `new` checked is not empty")
    }
}

/// The bilinear sample of a `w × h` plane at `(x, y)`, each of the four taps 0 outside the plane;
/// 0 for a non-finite position.
#[inline]
pub fn bilinear_black(plane: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    if !(x.is_finite() && y.is_finite()) {
        return 0.0;
    }
    let (x0f, y0f) = (x.floor(), y.floor());
    // Far outside: every tap is outside (and the casts below stay in range).
    if x0f < -1.0 || y0f < -1.0 || x0f >= w as f32 || y0f >= h as f32 {
        return 0.0;
    }
    let (ax, ay) = (x - x0f, y - y0f);
    let (x0, y0) = (x0f as i64, y0f as i64);
    let tap = |xi: i64, yi: i64| -> f32 {
        if xi < 0 || yi < 0 || xi >= w as i64 || yi >= h as i64 {
            0.0
        } else {
            plane[yi as usize * w + xi as usize]
        }
    };
    let top = tap(x0, y0) * (1.0 - ax) + tap(x0 + 1, y0) * ax;
    let bottom = tap(x0, y0 + 1) * (1.0 - ax) + tap(x0 + 1, y0 + 1) * ax;
    top * (1.0 - ay) + bottom * ay
}

/// Both cameras' maps: turns raw pairs of the calibration's size into rectified pairs.
#[derive(Debug, Clone)]
pub struct StereoRectifier {
    left: RectifyMap,
    right: RectifyMap,
}

impl StereoRectifier {
    /// The maps of both cameras of a rectification.
    pub fn new(
        left: &CameraModel,
        right: &CameraModel,
        rect: &Rectification,
        path: &Path,
    ) -> Result<Self, CalibError> {
        let singular = || CalibError::Degenerate {
            path: path.to_path_buf(),
            message: "P[:, :3] · R is singular".into(),
        };
        Ok(Self {
            left: RectifyMap::new(left, &rect.r1, &rect.p1, rect.size).ok_or_else(singular)?,
            right: RectifyMap::new(right, &rect.r2, &rect.p2, rect.size).ok_or_else(singular)?,
        })
    }

    /// The left camera's map.
    pub fn left_map(&self) -> &RectifyMap {
        &self.left
    }

    /// The right camera's map.
    pub fn right_map(&self) -> &RectifyMap {
        &self.right
    }

    /// The rectified pair of a raw pair (the caller checks the images' size against the
    /// calibration first: see [`crate::CalibratedRig::check_image_size`]).
    pub fn rectify(&self, left: &ImageRgb, right: &ImageRgb) -> (ImageRgb, ImageRgb) {
        (self.left.remap(left), self.right.remap(right))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{rotation_from_vector, IDENTITY};
    use crate::Distortion;

    /// The naive reference: the four neighbours found by rounding down in `f64`, weights written
    /// out, everything outside black.
    fn naive_bilinear(plane: &[f32], w: usize, h: usize, x: f64, y: f64) -> f64 {
        let (x0, y0) = (x.floor(), y.floor());
        let mut sum = 0.0;
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            let (xi, yi) = (x0 + dx, y0 + dy);
            let weight = (1.0 - (x - xi).abs()) * (1.0 - (y - yi).abs());
            if xi >= 0.0 && yi >= 0.0 && xi < w as f64 && yi < h as f64 {
                sum += weight * f64::from(plane[yi as usize * w + xi as usize]);
            }
        }
        sum
    }

    fn test_image(w: usize, h: usize) -> ImageRgb {
        let data = (0..3 * w * h).map(|i| ((i * 37 % 101) as f32) / 100.0).collect();
        ImageRgb::from_planar(w, h, data).unwrap()
    }

    #[test]
    fn bilinear_matches_the_naive_reference_inside_and_at_the_border() {
        let (w, h) = (7, 5);
        let img = test_image(w, h);
        let plane = img.plane(1);
        let mut s = 12345u64;
        for _ in 0..2000 {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let x = ((s >> 33) as f64 / (1u64 << 31) as f64) * (w as f64 + 3.0) - 1.5;
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let y = ((s >> 33) as f64 / (1u64 << 31) as f64) * (h as f64 + 3.0) - 1.5;
            let (xf, yf) = (x as f32, y as f32);
            let got = bilinear_black(plane, w, h, xf, yf);
            let want = naive_bilinear(plane, w, h, f64::from(xf), f64::from(yf));
            assert!((f64::from(got) - want).abs() < 1e-5, "({x}, {y}): {got} vs {want}");
        }
        assert_eq!(bilinear_black(plane, w, h, 3.0, 2.0), plane[2 * w + 3]);
        assert_eq!(bilinear_black(plane, w, h, f32::NAN, 2.0), 0.0);
        assert_eq!(bilinear_black(plane, w, h, -5.0, 2.0), 0.0);
        assert_eq!(bilinear_black(plane, w, h, 1e30, 2.0), 0.0);
    }

    #[test]
    fn identity_map_reproduces_the_image_and_a_shift_moves_it() {
        let (w, h) = (9, 6);
        let size = ImageSize { width_px: w, height_px: h };
        let k = [[10.0, 0.0, 4.0], [0.0, 10.0, 3.0], [0.0, 0.0, 1.0]];
        let cam = CameraModel { k, distortion: Distortion::NONE };
        let p = [[10.0, 0.0, 4.0, 0.0], [0.0, 10.0, 3.0, 0.0], [0.0, 0.0, 1.0, 0.0]];
        let map = RectifyMap::new(&cam, &IDENTITY, &p, size).unwrap();
        let img = test_image(w, h);
        let out = map.remap(&img);
        for (a, b) in out.data().iter().zip(img.data()) {
            assert!((a - b).abs() < 1e-6);
        }
        // Rectified principal point one pixel right: rectified pixel x shows raw x − 1.
        let p_shift = [[10.0, 0.0, 5.0, 0.0], [0.0, 10.0, 3.0, 0.0], [0.0, 0.0, 1.0, 0.0]];
        let out = RectifyMap::new(&cam, &IDENTITY, &p_shift, size).unwrap().remap(&img);
        assert_eq!(out.get(0, 0, 2), 0.0);
        assert!((out.get(0, 5, 2) - img.get(0, 4, 2)).abs() < 1e-6);
    }

    #[test]
    fn map_inverts_the_forward_projection() {
        // A rectified pixel's raw position, undistorted and rotated back, lands on that pixel.
        let k = [[400.0, 0.0, 160.0], [0.0, 405.0, 118.0], [0.0, 0.0, 1.0]];
        let distortion = Distortion::from_coefficients(&[-0.22, 0.06, 0.0008, -0.0005, 0.0]).unwrap();
        let cam = CameraModel { k, distortion };
        let r = rotation_from_vector(&[0.01, -0.02, 0.005]);
        let p = [[380.0, 0.0, 150.0, 0.0], [0.0, 380.0, 120.0, 0.0], [0.0, 0.0, 1.0, 0.0]];
        let size = ImageSize { width_px: 320, height_px: 240 };
        let map = RectifyMap::new(&cam, &r, &p, size).unwrap();
        let (m, _) = Rectification::pixel_from_raw_ray(&p, &r).unwrap();
        for (j, i) in [(0usize, 0usize), (160, 120), (319, 239), (40, 200)] {
            let idx = i * 320 + j;
            let (u, v) = (f64::from(map.map_x_px()[idx]), f64::from(map.map_y_px()[idx]));
            let (x, y) = cam.undistort_pixel(u, v, 100);
            let hmg = crate::linalg::mat_vec(&m, &[x, y, 1.0]);
            let (pj, pi) = (hmg[0] / hmg[2], hmg[1] / hmg[2]);
            assert!(
                (pj - j as f64).abs() < 1e-3 && (pi - i as f64).abs() < 1e-3,
                "({j}, {i}) → ({pj}, {pi})"
            );
        }
    }
}
