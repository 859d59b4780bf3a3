//! The KITTI devkit's log-colour error map (`log_colormap.h`, `DisparityImage::errorImage`).

use stereodnn_core::DisparityMap;
use stereodnn_metrics::interpolate_background;

/// Rows `(lo, hi, R, G, B)`: a pixel with normalised error `lo ≤ n < hi` gets `(R, G, B)`.
pub const KITTI_ERROR_COLORS: [(f64, f64, u8, u8, u8); 10] = [
    (0.0, 0.0625, 49, 54, 149),
    (0.0625, 0.125, 69, 117, 180),
    (0.125, 0.25, 116, 173, 209),
    (0.25, 0.5, 171, 217, 233),
    (0.5, 1.0, 224, 243, 248),
    (1.0, 2.0, 254, 224, 144),
    (2.0, 4.0, 253, 174, 97),
    (4.0, 8.0, 244, 109, 67),
    (8.0, 16.0, 215, 48, 39),
    (16.0, 1e9, 165, 0, 38),
];

/// Normalised error `n = min(|e| / 3, 20 · |e| / |d_gt|)`; `n ≥ 1` exactly at a D1 outlier.
pub fn normalised_error(d_est_px: f32, d_gt_px: f32) -> f64 {
    let err = f64::from((d_est_px - d_gt_px).abs());
    let mag = f64::from(d_gt_px.abs());
    (err / 3.0).min(20.0 * err / mag)
}

/// Colour of a normalised error (black if it falls in no row, e.g. NaN).
pub fn error_rgb(n: f64) -> [u8; 3] {
    KITTI_ERROR_COLORS
        .iter()
        .find(|(lo, hi, ..)| n >= *lo && n < *hi)
        .map(|&(_, _, r, g, b)| [r, g, b])
        .unwrap_or([0, 0, 0])
}

/// The devkit's error image of an estimate against the ground truth (`gt`, KITTI's `disp_occ`),
/// as interleaved RGB8. The estimate's holes are filled first ([`interpolate_background`]);
/// pixels without ground truth stay black; where `noc` is given and false the colour is halved
/// (truncated, as the devkit's `uint8 *= 0.5`).
///
/// With `devkit_dilation` each pixel paints its 3×3 neighbourhood and the image border is
/// skipped, exactly as the devkit's PNGs look; without it every pixel is drawn alone.
/// The caller checks that all inputs have `gt`'s size.
pub fn kitti_error_image(
    est: &DisparityMap,
    gt: &DisparityMap,
    noc: Option<&[bool]>,
    devkit_dilation: bool,
) -> Vec<u8> {
    let (w, h) = (gt.width(), gt.height());
    let filled = interpolate_background(est);
    let mut out = vec![0u8; 3 * w * h];
    let (ys, xs) =
        if devkit_dilation { (1..h.saturating_sub(1), 1..w.saturating_sub(1)) } else { (0..h, 0..w) };
    for y in ys {
        for x in xs.clone() {
            let i = y * w + x;
            let Some(d_gt) = gt.get(x, y) else { continue };
            let d_est = if filled.valid()[i] { filled.values_px()[i] } else { -1.0 };
            let mut rgb = error_rgb(normalised_error(d_est, d_gt));
            if noc.is_some_and(|m| !m[i]) {
                rgb = rgb.map(|c| (f64::from(c) * 0.5) as u8);
            }
            if devkit_dilation {
                for y2 in y - 1..=y + 1 {
                    for x2 in x - 1..=x + 1 {
                        out[3 * (y2 * w + x2)..3 * (y2 * w + x2) + 3].copy_from_slice(&rgb);
                    }
                }
            } else {
                out[3 * i..3 * i + 3].copy_from_slice(&rgb);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlier_boundary_and_halving() {
        // 3.5 px off 10 px: n = min(1.1667, 7) → row [1, 2): an outlier colour.
        assert_eq!(error_rgb(normalised_error(13.5, 10.0)), [254, 224, 144]);
        // 4 px off 100 px: n = min(1.333, 0.8) = 0.8 → below 1: not an outlier (4 % < 5 %).
        assert_eq!(error_rgb(normalised_error(104.0, 100.0)), [224, 243, 248]);
        assert_eq!(error_rgb(0.0), [49, 54, 149]);
        assert_eq!(error_rgb(1e12), [0, 0, 0]);
        let gt = DisparityMap::new(3, 1, vec![10.0, 10.0, 0.0], vec![true, true, false]).unwrap();
        let est = DisparityMap::new(3, 1, vec![10.0, 100.0, 5.0], vec![true, true, true]).unwrap();
        let img = kitti_error_image(&est, &gt, Some(&[true, false, true]), false);
        // err 90 on 10: n = min(30, 180) = 30 → last row, halved: 165/2 = 82.
        assert_eq!(img, vec![49, 54, 149, 82, 0, 19, 0, 0, 0]);
        // Devkit dilation on a 3×3 image: only the centre is drawn, over its whole neighbourhood.
        let gt = DisparityMap::from_dense(3, 3, vec![10.0; 9]).unwrap();
        let img = kitti_error_image(&gt, &gt, None, true);
        assert!(img.chunks(3).all(|p| p == [49, 54, 149]));
    }
}
