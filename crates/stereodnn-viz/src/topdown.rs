//! Bird's-eye (top-down) view of a point cloud, as the paper's Fig. 3: looking down the camera's
//! `y` axis, lateral `x` to the right, depth `z` upwards (far at the top), metric grid lines.
//! Points are drawn with the mean colour of the points falling in each pixel; an optional
//! second cloud (ground truth or LIDAR) is drawn over them in green.

use crate::PointCloud;

/// Layout of a top-down view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopDownConfig {
    /// Largest image side in pixels; one metre has the same length in x and z, so the other
    /// side follows from the ranges.
    pub width_px: usize,
    /// Lateral range `(min, max)` in metres; `None` = from the points (1st–99th percentile).
    pub x_range_m: Option<(f32, f32)>,
    /// Depth range `(min, max)` in metres; `None` = from the points (1st–99th percentile).
    pub z_range_m: Option<(f32, f32)>,
    /// Grid spacing in metres; `None` = a 1-2-5 step giving about 5–10 lines across.
    pub grid_step_m: Option<f32>,
    /// Each point paints a square of `2r + 1` pixels (0 = single pixels).
    pub point_radius_px: usize,
}

impl Default for TopDownConfig {
    fn default() -> Self {
        Self { width_px: 640, x_range_m: None, z_range_m: None, grid_step_m: None, point_radius_px: 1 }
    }
}

/// A rendered view: interleaved RGB8 and the geometry actually used.
#[derive(Debug, Clone, PartialEq)]
pub struct TopDownView {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Interleaved RGB8, `[H, W, 3]`.
    pub rgb: Vec<u8>,
    /// Lateral range drawn, metres.
    pub x_range_m: (f32, f32),
    /// Depth range drawn, metres.
    pub z_range_m: (f32, f32),
    /// Grid spacing, metres.
    pub grid_step_m: f32,
}

/// Colour of the overlaid ground-truth / LIDAR points.
pub const OVERLAY_GREEN: [u8; 3] = [0, 255, 0];
const GRID: [u8; 3] = [70, 70, 70];
const GRID_MAJOR: [u8; 3] = [120, 120, 120];
const MAX_SIDE_PX: usize = 8192;

fn percentile_range(values: &mut [f32], lo: f64, hi: f64) -> Option<(f32, f32)> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f32::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    Some((at(lo), at(hi)))
}

/// A 1-2-5 step with at most 10 intervals over `span`.
fn nice_step(span: f32) -> f32 {
    let raw = (span / 10.0).max(1e-3);
    let mag = 10f32.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag)
}

/// Renders the view of `cloud` with `overlay` (if any) in green.
pub fn render_topdown(
    cloud: &PointCloud,
    overlay: Option<&PointCloud>,
    config: &TopDownConfig,
) -> TopDownView {
    let all = || cloud.points_m.iter().chain(overlay.map(|o| o.points_m.as_slice()).unwrap_or(&[]));
    let mut xs: Vec<f32> = all().map(|p| p[0]).filter(|v| v.is_finite()).collect();
    let mut zs: Vec<f32> = all().map(|p| p[2]).filter(|v| v.is_finite()).collect();
    let widen = |(a, b): (f32, f32)| {
        let m = ((b - a) * 0.05).max(0.1);
        (a - m, b + m)
    };
    let x_range =
        config.x_range_m.unwrap_or_else(|| percentile_range(&mut xs, 0.01, 0.99).map_or((-5.0, 5.0), widen));
    let z_range =
        config.z_range_m.unwrap_or_else(|| percentile_range(&mut zs, 0.01, 0.99).map_or((0.0, 10.0), widen));
    let x_span = (x_range.1 - x_range.0).max(1e-3);
    let z_span = (z_range.1 - z_range.0).max(1e-3);
    let side = config.width_px.clamp(16, MAX_SIDE_PX) as f32;
    let px_per_m = (side / x_span).min(side / z_span);
    let width = ((x_span * px_per_m).round() as usize).clamp(16, MAX_SIDE_PX);
    let height = ((z_span * px_per_m).round() as usize).clamp(16, MAX_SIDE_PX);
    let pz_per_m = height as f32 / z_span;
    let step = config
        .grid_step_m
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or_else(|| nice_step(x_span.max(z_span)));
    let mut rgb = vec![0u8; 3 * width * height];
    let put = |rgb: &mut Vec<u8>, x: usize, y: usize, c: [u8; 3]| {
        rgb[3 * (y * width + x)..3 * (y * width + x) + 3].copy_from_slice(&c);
    };
    // Grid: lines at multiples of the step; every fifth line (and x = 0) brighter.
    let lines = |lo: f32, hi: f32| {
        let first = (lo / step).ceil() as i64;
        let last = (hi / step).floor() as i64;
        (first..=last.min(first + 10_000)).map(move |k| (k, k as f32 * step))
    };
    for (k, xm) in lines(x_range.0, x_range.1) {
        let col = ((xm - x_range.0) * px_per_m) as usize;
        if col < width {
            let c = if k % 5 == 0 { GRID_MAJOR } else { GRID };
            (0..height).for_each(|y| put(&mut rgb, col, y, c));
        }
    }
    for (k, zm) in lines(z_range.0, z_range.1) {
        let row = ((z_range.1 - zm) * pz_per_m) as usize;
        if row < height {
            let c = if k % 5 == 0 { GRID_MAJOR } else { GRID };
            (0..width).for_each(|x| put(&mut rgb, x, row, c));
        }
    }
    let r = config.point_radius_px.min(16) as i64;
    // The pixels a point paints: its cell and the square of radius r around it.
    let cells = |p: &[f32; 3]| {
        let col = ((p[0] - x_range.0) * px_per_m).floor();
        let row = ((z_range.1 - p[2]) * pz_per_m).floor();
        // Non-finite coordinates land far outside the image (saturating casts) and paint nothing.
        let (col, row) =
            if col.is_finite() && row.is_finite() { (col as i64, row as i64) } else { (-1000, -1000) };
        (-r..=r)
            .flat_map(move |dy| (-r..=r).map(move |dx| (col + dx, row + dy)))
            .filter(move |&(c, rr)| c >= 0 && rr >= 0 && (c as usize) < width && (rr as usize) < height)
            .map(move |(c, rr)| rr as usize * width + c as usize)
    };
    let mut sums = vec![[0u32; 4]; width * height];
    for (p, c) in cloud.points_m.iter().zip(&cloud.colors) {
        for i in cells(p) {
            let s = &mut sums[i];
            s[0] += u32::from(c[0]);
            s[1] += u32::from(c[1]);
            s[2] += u32::from(c[2]);
            s[3] += 1;
        }
    }
    for (i, s) in sums.iter().enumerate() {
        if s[3] > 0 {
            let n = s[3];
            let c = [s[0] / n, s[1] / n, s[2] / n].map(|v| v.max(40) as u8);
            rgb[3 * i..3 * i + 3].copy_from_slice(&c);
        }
    }
    if let Some(o) = overlay {
        for p in &o.points_m {
            for i in cells(p) {
                rgb[3 * i..3 * i + 3].copy_from_slice(&OVERLAY_GREEN);
            }
        }
    }
    TopDownView { width, height, rgb, x_range_m: x_range, z_range_m: z_range, grid_step_m: step }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_points_and_overlay() {
        let cloud =
            PointCloud { points_m: vec![[0.5, 0.0, 9.5], [-0.5, 0.0, 0.5]], colors: vec![[200, 10, 10]; 2] };
        let gt = PointCloud { points_m: vec![[0.25, 0.0, 5.0]], colors: vec![[0, 0, 0]] };
        let cfg = TopDownConfig {
            width_px: 500,
            x_range_m: Some((-1.0, 1.0)),
            z_range_m: Some((0.0, 10.0)),
            grid_step_m: Some(1.0),
            point_radius_px: 0,
        };
        let v = render_topdown(&cloud, Some(&gt), &cfg);
        assert_eq!((v.width, v.height), (100, 500)); // 50 px per metre both ways
        let at = |x: usize, y: usize| &v.rgb[3 * (y * v.width + x)..3 * (y * v.width + x) + 3];
        // Far point (z = 9.5 m) near the top, right of centre; near point near the bottom, left.
        assert_eq!(at(75, 25), &[200, 40, 40]);
        assert_eq!(at(25, 475), &[200, 40, 40]);
        assert_eq!(at(62, 250), &OVERLAY_GREEN);
        // Grid line at x = 0 m (column 50) and z = 3 m (row 350); background black elsewhere.
        assert_eq!(at(50, 10), &GRID_MAJOR);
        assert_eq!(at(10, 350), &GRID);
        assert_eq!(at(10, 10), &[0, 0, 0]);
        // Automatic ranges cover the points.
        let auto = render_topdown(&cloud, None, &TopDownConfig::default());
        assert!(auto.x_range_m.0 < -0.5 && auto.x_range_m.1 > 0.5 && auto.z_range_m.1 > 9.5);
        assert_eq!(nice_step(23.0), 5.0);
        assert!((nice_step(0.7) - 0.1).abs() < 1e-6);
    }
}
