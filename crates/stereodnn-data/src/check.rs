//! Checks of ground truth by warping: `left(x, y)` against `right(x − d(x, y), y)`.

use stereodnn_core::{DisparityMap, ImageRgb};

/// Keys cubic convolution kernel (a = −0.5, Catmull–Rom).
#[inline]
fn keys(t: f32) -> f32 {
    let t = t.abs();
    if t < 1.0 {
        1.5 * t * t * t - 2.5 * t * t + 1.0
    } else if t < 2.0 {
        -0.5 * t * t * t + 2.5 * t * t - 4.0 * t + 2.0
    } else {
        0.0
    }
}

/// Photometric error of a left-view disparity: the mean absolute difference, in grey levels
/// (0–255, averaged over the three channels), between `left(x, y)` and the right image
/// interpolated along its row (cubic) at `x − d(x, y)`.
///
/// Only pixels with a valid disparity, `mask` true (if given) and all four interpolation taps
/// inside the image count; returns `(mae_levels, pixels)`. Images and map must share a size
/// (`None` otherwise).
pub fn warp_mae(
    left: &ImageRgb,
    right: &ImageRgb,
    disp: &DisparityMap,
    mask: Option<&[bool]>,
) -> Option<(f64, usize)> {
    let (w, h) = (left.width(), left.height());
    if (right.width(), right.height()) != (w, h) || (disp.width(), disp.height()) != (w, h) {
        return None;
    }
    if mask.is_some_and(|m| m.len() != w * h) || w < 4 {
        return None;
    }
    let (mut sum, mut n) = (0.0f64, 0usize);
    for y in 0..h {
        for x in 0..w {
            let Some(d) = disp.get(x, y) else { continue };
            if mask.is_some_and(|m| !m[y * w + x]) {
                continue;
            }
            let xr = x as f32 - d;
            if xr < 1.0 || xr > (w - 3) as f32 {
                continue;
            }
            let x0 = xr.floor() as usize;
            let t = xr - x0 as f32;
            for c in 0..3 {
                let mut r = 0.0;
                for k in 0..4 {
                    r += right.get(c, x0 + k - 1, y) * keys(t - (k as f32 - 1.0));
                }
                sum += f64::from((left.get(c, x, y) - r.clamp(0.0, 1.0)).abs()) * 255.0;
            }
            n += 1;
        }
    }
    Some((sum / (3 * n.max(1)) as f64, n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn shifted_random_dots_warp_exactly() {
        // The classic fixture: right = left shifted by 3 px; the error is 0 with d = 3, large with d = 4.
        let (w, h) = (40, 8);
        let mut data = vec![0.0; 3 * w * h];
        for (i, v) in data.iter_mut().enumerate() {
            *v = ((i * 7919) % 251) as f32 / 250.0;
        }
        let right = ImageRgb::from_planar(w, h, data).unwrap();
        let mut left = right.clone();
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    left.set(c, x, y, right.get(c, x.saturating_sub(3), y));
                }
            }
        }
        let d3 = DisparityMap::from_dense(w, h, vec![3.0; w * h]).unwrap();
        let d4 = DisparityMap::from_dense(w, h, vec![4.0; w * h]).unwrap();
        let (e3, n) = warp_mae(&left, &right, &d3, None).unwrap();
        assert!(e3 < 1e-4 && n > 200, "{e3} {n}");
        assert!(warp_mae(&left, &right, &d4, None).unwrap().0 > 30.0);
        assert!(warp_mae(&left, &right, &d3, Some(&[true; 3])).is_none());
    }

    fn aloe_check(left: &ImageRgb, right: &ImageRgb, gt: &DisparityMap, what: &str) {
        let (mae, n) = warp_mae(left, right, gt, None).unwrap();
        eprintln!("{what}: warp MAE {mae:.2} grey levels over {n} px");
        assert!(n > gt.valid_count() / 2);
        assert!(mae < 10.0, "{what}: warp MAE {mae:.2}");
        // A truth off by 2 px must look clearly worse.
        let mut off = gt.clone();
        let values: Vec<f32> = gt.values_px().iter().map(|d| d + 2.0).collect();
        off = DisparityMap::new(off.width(), off.height(), values, off.valid().to_vec()).unwrap();
        assert!(warp_mae(left, right, &off, None).unwrap().0 > 1.3 * mae);
    }

    #[test]
    fn aloe_ground_truth_warps_under_10_levels() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        // Full resolution, lossy JPEG, 8-bit gt (scale 1), from the shared data folder.
        let full = root.join("../shared/data/middlebury-aloe");
        let mut checked = 0;
        if full.join("gt.png").is_file() {
            let left = stereodnn_io::read_image(&full.join("left.jpg")).unwrap();
            let right = stereodnn_io::read_image(&full.join("right.jpg")).unwrap();
            let gt =
                stereodnn_io::middlebury_png::read_middlebury_disparity(&full.join("gt.png"), 1.0).unwrap();
            aloe_check(&left, &right, &gt, "Aloe 1282×1110");
            checked += 1;
        }
        // Quarter resolution fixture of the repository.
        let q = root.join("fixtures/aloe");
        if q.join("gt_disp.png").is_file() {
            let left = stereodnn_io::read_image(&q.join("left.png")).unwrap();
            let right = stereodnn_io::read_image(&q.join("right.png")).unwrap();
            let gt = stereodnn_io::read_kitti_disparity(&q.join("gt_disp.png")).unwrap();
            aloe_check(&left, &right, &gt, "Aloe 320×277");
            checked += 1;
        }
        if checked == 0 {
            eprintln!("Aloe pair not found: skipped");
        }
    }
}
