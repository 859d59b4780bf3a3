//! Bouguet's stereo rectification exactly as OpenCV 5.1 computes it:
//! `cv2.stereoRectify(K1, D1, K2, D2, (w, h), R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)`.
//!
//! The steps, in OpenCV's order (`modules/stereo/src/stereo_geom.cpp`):
//! 1. half of the relative rotation each way: `r_r = Rodrigues(−½ · Rodrigues(R))`;
//! 2. a global rotation `wR` turning `t = r_r · T` onto the x axis (the y axis for a vertical
//!    rig), so `R1 = wR · r_rᵀ`, `R2 = wR · r_r`;
//! 3. the new focal length: the mean of the cameras' `fy` (`fx` for a vertical rig);
//! 4. the new principal points: the image centre minus the mean of the four image corners,
//!    undistorted and projected through `R_k` with that focal length — in `float32`, as OpenCV
//!    holds these points; with `CALIB_ZERO_DISPARITY` both cameras get the average;
//! 5. the scale `s0` (alpha = 0) that makes the rectified image show only valid pixels: from the
//!    inscribed rectangle of the 32 border points of a 9×9 grid (corners included), in `f64`,
//!    undistorted (5 iterations) into the rectified frame (OpenCV's `getUndistortRectangles`;
//!    4.x used all 81 grid points in `float32`);
//! 6. `P1`, `P2` with the scaled focal length, `P2`'s `Tx · f`, and the reprojection matrix `Q`.

use crate::linalg::{cross, inverse, mat_mul, mat_vec, norm, rotation_from_vector, transpose};
use crate::linalg::{vector_from_rotation, Mat3, Mat34, Mat4, Vec3};
use crate::rig::{in_memory, CameraModel, ImageSize, StereoRig};
use crate::{CalibError, UNDISTORT_ITERATIONS};
use serde::{Deserialize, Serialize};
use std::path::Path;
use stereodnn_core::StereoCalibration;

/// The rectification of a stereo rig: rotations from each raw camera's frame to the common
/// rectified frame, the rectified cameras' projection matrices and the disparity-to-depth
/// matrix, all as OpenCV returns them.
#[derive(Debug, Clone, PartialEq)]
pub struct Rectification {
    /// `R1`: rotation from the raw left camera's frame to the rectified frame.
    pub r1: Mat3,
    /// `R2`: rotation from the raw right camera's frame to the rectified frame.
    pub r2: Mat3,
    /// `P1`: projection of the rectified left camera, `[[f, 0, cx1, 0], [0, f, cy, 0], [0, 0, 1, 0]]`.
    pub p1: Mat34,
    /// `P2`: projection of the rectified right camera, `[[f, 0, cx2, Tx·f], [0, f, cy, 0], [0, 0, 1, 0]]`.
    pub p2: Mat34,
    /// `Q`: `[x, y, disparity, 1] ↦ [X, Y, Z, W]` in the rectified left frame.
    pub q: Mat4,
    /// The size of the rectified (and the raw) images.
    pub size: ImageSize,
}

/// What `rectification.json` holds: the rectified rig's numbers and the matrices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RectificationSummary {
    /// Focal length of the rectified cameras (`P1[0][0]`), px.
    pub focal_px: f64,
    /// Baseline `|P2[0][3] / P2[0][0]|`, in the unit of the calibration's `T` (metres).
    pub baseline_m: f64,
    /// Rectified image width, px.
    pub width: usize,
    /// Rectified image height, px.
    pub height: usize,
    /// Principal point x of the rectified left camera (`P1[0][2]`), px.
    pub cx_px: f64,
    /// Principal point y of the rectified left camera (`P1[1][2]`), px.
    pub cy_px: f64,
    /// `cx_right − cx_left` of the rectified cameras (0 for OpenCV's CALIB_ZERO_DISPARITY), px.
    pub doffs_px: f64,
    /// How the rectification was obtained.
    pub method: String,
    /// `R1`, row-major.
    #[serde(rename = "R1")]
    pub r1: Mat3,
    /// `R2`, row-major.
    #[serde(rename = "R2")]
    pub r2: Mat3,
    /// `P1`, row-major.
    #[serde(rename = "P1")]
    pub p1: Mat34,
    /// `P2`, row-major.
    #[serde(rename = "P2")]
    pub p2: Mat34,
    /// `Q`, row-major.
    #[serde(rename = "Q")]
    pub q: Mat4,
}

/// The disparity-to-depth matrix of two rectified projections (OpenCV's layout): `tx` is
/// `P2[idx][3] / f`, the right camera's offset along the baseline axis `idx` (0 = x).
pub(crate) fn reprojection_matrix(p1: &Mat34, p2: &Mat34, idx: usize) -> Mat4 {
    let f = p1[0][0];
    let tx = p2[idx][3] / p2[idx][idx];
    let (cx1, cy1) = (p1[0][2], p1[1][2]);
    let offset = if idx == 0 { cx1 - p2[0][2] } else { cy1 - p2[1][2] };
    [[1.0, 0.0, 0.0, -cx1], [0.0, 1.0, 0.0, -cy1], [0.0, 0.0, 0.0, f], [0.0, 0.0, -1.0 / tx, offset / tx]]
}

/// The mean of the four image corners, undistorted, rotated by `r` and projected with focal
/// length `fc` and principal point 0 — each stage rounded to `float32` where OpenCV stores it
/// (`undistortPoints` into a `CV_32FC2` array, `convertPointsToHomogeneous` into `CV_32FC3`,
/// `projectPoints` into `CV_32FC2`), the mean accumulated in `f64` as `cv::mean` does.
fn mean_projected_corner(cam: &CameraModel, r: &Mat3, fc: f64, size: ImageSize) -> (f64, f64) {
    let (nx, ny) = (size.width_px as f64, size.height_px as f64);
    let corners = [(0.0, 0.0), (nx - 1.0, 0.0), (0.0, ny - 1.0), (nx - 1.0, ny - 1.0)];
    let (mut sum_x, mut sum_y) = (0.0f64, 0.0f64);
    for (u, v) in corners {
        let (u, v) = (f64::from(u as f32), f64::from(v as f32));
        let (x, y) = cam.undistort_pixel(u, v, UNDISTORT_ITERATIONS);
        let point = [f64::from(x as f32), f64::from(y as f32), 1.0];
        let rotated = mat_vec(r, &point);
        let inv_z = if rotated[2] != 0.0 { 1.0 / rotated[2] } else { 1.0 };
        let (px, py) = (rotated[0] * inv_z * fc, rotated[1] * inv_z * fc);
        sum_x += f64::from(px as f32);
        sum_y += f64::from(py as f32);
    }
    (sum_x / 4.0, sum_y / 4.0)
}

/// An axis-aligned rectangle `(x, y, width, height)`, as OpenCV's `Rect_<double>`.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x: f64,
    y: f64,
    width: f64,
    height: f64,
}

/// The inscribed rectangle of the image border seen in the rectified frame `P · R` (OpenCV 5's
/// `getUndistortRectangles`: the 32 border points of a 9×9 grid, corners included, in `f64`).
fn inner_rectangle(cam: &CameraModel, r: &Mat3, p: &Mat34, size: ImageSize) -> Rect {
    const N: usize = 9;
    let p3: Mat3 = [[p[0][0], p[0][1], p[0][2]], [p[1][0], p[1][1], p[1][2]], [p[2][0], p[2][1], p[2][2]]];
    let rr = mat_mul(&p3, r);
    let step_x = (size.width_px as f64 - 1.0) / (N - 1) as f64;
    let step_y = (size.height_px as f64 - 1.0) / (N - 1) as f64;
    let (mut ix0, mut ix1, mut iy0, mut iy1) =
        (-f64::from(f32::MAX), f64::from(f32::MAX), -f64::from(f32::MAX), f64::from(f32::MAX));
    for gy in 0..N {
        for gx in 0..N {
            // Border points only: the inner points cannot bound the rectangle. (5.1's
            // stereoRectify keeps the corners; measured against cv2, see tests/opencv.rs.)
            if !(gx == 0 || gx == N - 1 || gy == 0 || gy == N - 1) {
                continue;
            }
            let (x, y) = cam.undistort_pixel(gx as f64 * step_x, gy as f64 * step_y, UNDISTORT_ITERATIONS);
            let xx = rr[0][0] * x + rr[0][1] * y + rr[0][2];
            let yy = rr[1][0] * x + rr[1][1] * y + rr[1][2];
            let ww = 1.0 / (rr[2][0] * x + rr[2][1] * y + rr[2][2]);
            let (px, py) = (xx * ww, yy * ww);
            if gx == 0 {
                ix0 = ix0.max(px);
            }
            if gx == N - 1 {
                ix1 = ix1.min(px);
            }
            if gy == 0 {
                iy0 = iy0.max(py);
            }
            if gy == N - 1 {
                iy1 = iy1.min(py);
            }
        }
    }
    Rect { x: ix0, y: iy0, width: ix1 - ix0, height: iy1 - iy0 }
}

/// The rectification of `rig` as `cv2.stereoRectify(..., flags=CALIB_ZERO_DISPARITY, alpha=0)`.
pub fn stereo_rectify(rig: &StereoRig) -> Result<Rectification, CalibError> {
    stereo_rectify_named(rig, &in_memory())
}

/// [`stereo_rectify`], naming `path` in errors.
pub(crate) fn stereo_rectify_named(rig: &StereoRig, path: &Path) -> Result<Rectification, CalibError> {
    let degenerate =
        |message: &str| CalibError::Degenerate { path: path.to_path_buf(), message: message.into() };
    let size = rig.size;
    let t_raw = &rig.right_from_left_translation_m;

    // 1. Half the rotation each way.
    let om =
        vector_from_rotation(&rig.right_from_left_rotation).ok_or_else(|| degenerate("R is singular"))?;
    let r_r = rotation_from_vector(&om.map(|v| v * -0.5));
    let t = mat_vec(&r_r, t_raw);

    // 2. The global rotation putting the baseline on the x (or y) axis.
    let idx = if t[0].abs() > t[1].abs() { 0 } else { 1 };
    let c = t[idx];
    let nt = norm(&t);
    if nt == 0.0 {
        return Err(degenerate("T is zero"));
    }
    let mut uu: Vec3 = [0.0; 3];
    uu[idx] = if c > 0.0 { 1.0 } else { -1.0 };
    let mut ww = cross(&t, &uu);
    let nw = norm(&ww);
    if nw > 0.0 {
        // Clamped: rounding can put |c| / |t| a hair above 1 for a baseline on the axis.
        let angle = (c.abs() / nt).min(1.0).acos();
        ww = ww.map(|v| v * angle / nw);
    }
    let w_r = rotation_from_vector(&ww);
    let r1 = mat_mul(&w_r, &transpose(&r_r));
    let r2 = mat_mul(&w_r, &r_r);
    let t = mat_vec(&r2, t_raw);

    // 3. The new focal length (newImgSize = imageSize, so OpenCV's ratio is ½).
    let other = idx ^ 1;
    let mut fc_new = (rig.left.k[other][other] + rig.right.k[other][other]) * 0.5;

    // 4. The principal points, averaged (CALIB_ZERO_DISPARITY).
    let (nx, ny) = (size.width_px as f64, size.height_px as f64);
    let mut cc = [(0.0, 0.0); 2];
    for (k, (cam, r)) in [(&rig.left, &r1), (&rig.right, &r2)].into_iter().enumerate() {
        let (ax, ay) = mean_projected_corner(cam, r, fc_new, size);
        cc[k] = ((nx - 1.0) / 2.0 - ax, (ny - 1.0) / 2.0 - ay);
    }
    let cc_mean = ((cc[0].0 + cc[1].0) * 0.5, (cc[0].1 + cc[1].1) * 0.5);
    let t_idx = t[idx];
    let mut p1: Mat34 = [[fc_new, 0.0, cc_mean.0, 0.0], [0.0, fc_new, cc_mean.1, 0.0], [0.0, 0.0, 1.0, 0.0]];
    let mut p2 = p1;
    p2[idx][3] = t_idx * fc_new;

    // 5. alpha = 0: the scale that keeps only valid pixels, from both cameras' inscribed
    // rectangles.
    let inner1 = inner_rectangle(&rig.left, &r1, &p1, size);
    let inner2 = inner_rectangle(&rig.right, &r2, &p2, size);
    // OpenCV rescales the principal points to the new image size (the same size here, so only
    // the rounding of `w · c / w` remains).
    let rescale = |v: f64, n: f64| n * v / n;
    let (cx0, cy0) = cc_mean;
    let (cx, cy) = (rescale(cx0, nx), rescale(cy0, ny));
    let scale_for = |r: &Rect| {
        (cx / (cx0 - r.x))
            .max(cy / (cy0 - r.y))
            .max((nx - 1.0 - cx) / (r.x + r.width - cx0))
            .max((ny - 1.0 - cy) / (r.y + r.height - cy0))
    };
    let s = scale_for(&inner2).max(scale_for(&inner1));
    if !(s.is_finite() && s > 0.0) {
        return Err(degenerate("the rectified images have no valid area (distortion or rotation too large)"));
    }

    // 6. The final projections and Q.
    fc_new *= s;
    p1[0][0] = fc_new;
    p1[1][1] = fc_new;
    p1[0][2] = cx;
    p1[1][2] = cy;
    p2[0][0] = fc_new;
    p2[1][1] = fc_new;
    p2[0][2] = cx;
    p2[1][2] = cy;
    p2[idx][3] *= s;
    let q = reprojection_matrix(&p1, &p2, idx);
    let all = r1.iter().chain(&r2).flatten().chain(p1.iter().chain(&p2).flatten());
    if all.into_iter().any(|v| !v.is_finite()) {
        return Err(degenerate("non-finite rectification"));
    }
    Ok(Rectification { r1, r2, p1, p2, q, size })
}

impl Rectification {
    /// Whether the cameras are stacked vertically (the baseline on the rectified y axis).
    pub fn is_vertical(&self) -> bool {
        self.p2[1][3] != 0.0 && self.p2[0][3] == 0.0
    }

    /// The rectified rig as depth from disparity needs it: focal length `P1[0][0]`, principal
    /// point from `P1`, baseline `|P2[0][3] / P2[0][0]|` (in the unit of `T`: metres), `doffs`
    /// `P2[0][2] − P1[0][2]` (0 with CALIB_ZERO_DISPARITY). Refused for a vertical rig and for
    /// a right camera that is left of the left one (disparities would be negative).
    pub fn stereo_calibration(&self, path: &Path) -> Result<StereoCalibration, CalibError> {
        let degenerate = |message: String| CalibError::Degenerate { path: path.to_path_buf(), message };
        if self.is_vertical() {
            return Err(degenerate(
                "the cameras are one above the other (vertical stereo); the network needs a \
                 horizontal pair"
                    .into(),
            ));
        }
        let tx = self.p2[0][3] / self.p2[0][0];
        if tx > 0.0 {
            return Err(degenerate(format!(
                "the second camera is left of the first (P2[0][3] / P2[0][0] = {tx} > 0): swap the \
                 cameras"
            )));
        }
        StereoCalibration::new(
            self.p1[0][0],
            self.p1[0][2],
            self.p1[1][2],
            -tx,
            self.p2[0][2] - self.p1[0][2],
        )
        .map_err(|e| degenerate(e.to_string()))
    }

    /// The summary written to `rectification.json`; `method` says where the matrices came from.
    pub fn summary(&self, method: &str) -> RectificationSummary {
        RectificationSummary {
            focal_px: self.p1[0][0],
            baseline_m: (self.p2[0][3] / self.p2[0][0]).abs(),
            width: self.size.width_px,
            height: self.size.height_px,
            cx_px: self.p1[0][2],
            cy_px: self.p1[1][2],
            doffs_px: self.p2[0][2] - self.p1[0][2],
            method: method.to_string(),
            r1: self.r1,
            r2: self.r2,
            p1: self.p1,
            p2: self.p2,
            q: self.q,
        }
    }

    /// `P[:, :3] · R` of one camera and its inverse (rectified pixel → raw camera ray).
    pub(crate) fn pixel_from_raw_ray(p: &Mat34, r: &Mat3) -> Option<(Mat3, Mat3)> {
        let p3: Mat3 =
            [[p[0][0], p[0][1], p[0][2]], [p[1][0], p[1][1], p[1][2]], [p[2][0], p[2][1], p[2][2]]];
        let m = mat_mul(&p3, r);
        Some((m, inverse(&m)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::IDENTITY;
    use crate::Distortion;

    fn camera(fx: f64, fy: f64, cx: f64, cy: f64, d: &[f64]) -> CameraModel {
        CameraModel {
            k: [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]],
            distortion: Distortion::from_coefficients(d).unwrap(),
        }
    }

    const SIZE: ImageSize = ImageSize { width_px: 640, height_px: 480 };

    #[test]
    fn an_ideal_rig_rectifies_to_itself() {
        // Identical cameras without distortion, side by side: R1 = R2 = I, f and c unchanged
        // (the corners' mean is the centre, the inscribed rectangle the image).
        let cam = camera(500.0, 500.0, 319.5, 239.5, &[]);
        let rig = StereoRig::new(cam, cam, IDENTITY, [-0.12, 0.0, 0.0], SIZE).unwrap();
        let r = stereo_rectify(&rig).unwrap();
        assert_eq!(r.r1, IDENTITY);
        assert_eq!(r.r2, IDENTITY);
        assert!((r.p1[0][0] - 500.0).abs() < 1e-9, "{:?}", r.p1);
        assert!((r.p1[0][2] - 319.5).abs() < 1e-9 && (r.p1[1][2] - 239.5).abs() < 1e-9);
        assert!((r.p2[0][3] + 0.12 * 500.0).abs() < 1e-9);
        let calib = r.stereo_calibration(Path::new("x")).unwrap();
        assert!((calib.baseline_m - 0.12).abs() < 1e-12 && calib.doffs_px == 0.0);
        // Q maps (x, y, d) to the point at depth f·b/d.
        let (x, y, d) = (100.0, 50.0, 25.0);
        let q = &r.q;
        let w = q[3][2] * d + q[3][3];
        let z = q[2][3] / w;
        assert!((z - 500.0 * 0.12 / d).abs() < 1e-9, "{z}");
        let (xw, yw) = ((x + q[0][3]) / w, (y + q[1][3]) / w);
        assert!((xw - (x - 319.5) * z / 500.0).abs() < 1e-9);
        assert!((yw - (y - 239.5) * z / 500.0).abs() < 1e-9);
        let s = r.summary("test");
        assert_eq!((s.width, s.height), (640, 480));
        assert!((s.baseline_m - 0.12).abs() < 1e-12);
    }

    #[test]
    fn rectified_rays_of_one_point_share_a_row() {
        // The defining property: a 3D point projects to the same row in both rectified images,
        // at the disparity f·b/Z.
        let left = camera(520.0, 515.0, 330.0, 235.0, &[-0.2, 0.05, 0.001, -0.001, 0.0]);
        let right = camera(510.0, 512.0, 310.0, 245.0, &[-0.15, 0.02, 0.0, 0.001, 0.0]);
        let rot = rotation_from_vector(&[0.02, -0.03, 0.01]);
        let t = [-0.2, 0.01, 0.005];
        let rig = StereoRig::new(left, right, rot, t, SIZE).unwrap();
        let r = stereo_rectify(&rig).unwrap();
        let point_left = [0.3, -0.2, 3.0];
        let point_right = {
            let p = mat_vec(&rot, &point_left);
            [p[0] + t[0], p[1] + t[1], p[2] + t[2]]
        };
        let project = |p: &Mat34, rot: &Mat3, x: &Vec3| {
            let y = mat_vec(rot, x);
            let h = [0, 1, 2].map(|i| p[i][0] * y[0] + p[i][1] * y[1] + p[i][2] * y[2] + p[i][3]);
            (h[0] / h[2], h[1] / h[2])
        };
        // P2 holds the baseline for points in the rectified *left* frame: rotate the point
        // into the rectified frame through the left camera.
        let (u1, v1) = project(&r.p1, &r.r1, &point_left);
        let (u2, v2) = project(&r.p2, &r.r1, &point_left);
        let (u2b, v2b) = project(&r.p1, &r.r2, &point_right);
        assert!((v1 - v2).abs() < 1e-9 && (v1 - v2b).abs() < 1e-9, "{v1} {v2} {v2b}");
        assert!((u2 - u2b).abs() < 1e-9, "{u2} {u2b}");
        assert!(u1 > u2);
    }

    #[test]
    fn vertical_and_swapped_rigs_are_refused_for_depth() {
        let cam = camera(500.0, 500.0, 319.5, 239.5, &[]);
        let vertical = StereoRig::new(cam, cam, IDENTITY, [0.0, -0.1, 0.0], SIZE).unwrap();
        let r = stereo_rectify(&vertical).unwrap();
        assert!(r.is_vertical());
        assert!(r.stereo_calibration(Path::new("v.yaml")).unwrap_err().to_string().contains("vertical"));
        let swapped = StereoRig::new(cam, cam, IDENTITY, [0.1, 0.0, 0.0], SIZE).unwrap();
        let e = stereo_rectify(&swapped).unwrap().stereo_calibration(Path::new("s.yaml")).unwrap_err();
        assert!(e.to_string().contains("swap"), "{e}");
    }
}
