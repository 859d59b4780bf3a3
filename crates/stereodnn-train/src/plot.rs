//! A PNG of the training curves, rasterised by hand (no plotting dependency).
//!
//! Two panels, x = step. Top: training losses on a log10 scale — total (black), E_image (blue),
//! E_lidar (red), E_lr (green), E_ds (orange), each a moving average over 1 % of the run. Bottom:
//! validation EPE in px (purple, left scale) and D1-all in % (teal, its own scale). The minimum and
//! maximum of each scale and the last step are printed with a 3×5 pixel font.

use crate::TrainError;
use std::path::Path;
use stereodnn_viz::canvas::Canvas;

/// One point of a curve.
pub type Point = (f64, f64);

/// Curves of a run, as read from its log.
#[derive(Clone, Debug, Default)]
pub struct Curves {
    /// Training loss curves: (name, colour, points).
    pub train: Vec<(String, [u8; 3], Vec<Point>)>,
    /// Validation EPE, px.
    pub val_epe: Vec<Point>,
    /// Validation D1-all, %.
    pub val_d1: Vec<Point>,
}

const W: usize = 900;
const H: usize = 600;
const MARGIN_L: usize = 60;
const MARGIN_R: usize = 20;
const PANEL_H: usize = 260;
const TOP1: usize = 20;
const TOP2: usize = 320;

/// Colours of the curves.
pub const COLOURS: [[u8; 3]; 7] = [
    [0, 0, 0],
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [23, 190, 207],
];

fn fmt_num(v: f64) -> String {
    if v != 0.0 && (v.abs() < 0.01 || v.abs() >= 1e5) {
        format!("{v:.1e}")
    } else if v.abs() < 10.0 {
        format!("{v:.3}")
    } else {
        format!("{v:.1}")
    }
}

fn smooth(points: &[Point], window: usize) -> Vec<Point> {
    if window <= 1 {
        return points.to_vec();
    }
    let mut out = Vec::with_capacity(points.len());
    let mut sum = 0.0;
    for i in 0..points.len() {
        sum += points[i].1;
        if i >= window {
            sum -= points[i - window].1;
        }
        out.push((points[i].0, sum / (i + 1).min(window) as f64));
    }
    out
}

struct Panel {
    top: usize,
    x_max: f64,
}

impl Panel {
    fn map(&self, x: f64, y_norm: f64) -> (i64, i64) {
        let pw = (W - MARGIN_L - MARGIN_R) as f64;
        let px = MARGIN_L as f64 + (x / self.x_max.max(1.0)) * pw;
        let py = (self.top + PANEL_H) as f64 - y_norm.clamp(0.0, 1.0) * PANEL_H as f64;
        (px.round() as i64, py.round() as i64)
    }

    fn curve(
        &self,
        canvas: &mut Canvas,
        points: &[Point],
        lo: f64,
        hi: f64,
        f: impl Fn(f64) -> f64,
        c: [u8; 3],
    ) {
        let span = (hi - lo).max(1e-12);
        let mut prev: Option<(i64, i64)> = None;
        for &(x, y) in points {
            let v = f(y);
            if !v.is_finite() {
                prev = None;
                continue;
            }
            let p = self.map(x, (v - lo) / span);
            if let Some(q) = prev {
                canvas.line(q, p, c);
            } else {
                canvas.put(p.0, p.1, c);
            }
            prev = Some(p);
        }
    }
}

fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    (lo <= hi).then_some(if hi - lo < 1e-12 { (lo - 0.5, hi + 0.5) } else { (lo, hi) })
}

/// Draws `text` at `(x, y)` in the canvas font.
fn label(canvas: &mut Canvas, x: usize, y: usize, text: &str, colour: [u8; 3]) {
    canvas.text(x as i64, y as i64, text, 1, colour);
}

/// Renders `curves` to an RGB buffer of `900 × 600`.
pub fn render(curves: &Curves) -> (usize, usize, Vec<u8>) {
    let mut canvas = Canvas::new(W, H, [255, 255, 255]);
    let x_max = curves
        .train
        .iter()
        .flat_map(|(_, _, p)| p.iter().map(|q| q.0))
        .chain(curves.val_epe.iter().map(|q| q.0))
        .fold(1.0f64, f64::max);
    let grey = [160, 160, 160];
    let top = Panel { top: TOP1, x_max };
    let bottom = Panel { top: TOP2, x_max };
    let corner = |x: usize, y: usize| (x as i64, y as i64);
    canvas.outline(corner(MARGIN_L, TOP1), corner(W - MARGIN_R, TOP1 + PANEL_H), grey);
    canvas.outline(corner(MARGIN_L, TOP2), corner(W - MARGIN_R, TOP2 + PANEL_H), grey);

    // Training losses, log10.
    let n = curves.train.iter().map(|(_, _, p)| p.len()).max().unwrap_or(0);
    let window = (n / 100).max(1);
    let smoothed: Vec<_> = curves.train.iter().map(|(_, c, p)| (*c, smooth(p, window))).collect();
    let positive = |v: f64| if v > 0.0 { v.log10() } else { f64::NAN };
    if let Some((lo, hi)) = range(smoothed.iter().flat_map(|(_, p)| p.iter().map(|q| positive(q.1)))) {
        for (c, p) in &smoothed {
            top.curve(&mut canvas, p, lo, hi, positive, *c);
        }
        label(&mut canvas, 4, TOP1, &fmt_num(10f64.powf(hi)), [0, 0, 0]);
        label(&mut canvas, 4, TOP1 + PANEL_H - 10, &fmt_num(10f64.powf(lo)), [0, 0, 0]);
    }
    for (i, (_, c, _)) in curves.train.iter().enumerate() {
        let x = MARGIN_L + 10 + i * 30;
        for dy in 0..4 {
            canvas.line((x as i64, (TOP1 + 8 + dy) as i64), (x as i64 + 20, (TOP1 + 8 + dy) as i64), *c);
        }
    }

    // Validation.
    let ident = |v: f64| v;
    if let Some((lo, hi)) = range(curves.val_epe.iter().map(|q| q.1)) {
        bottom.curve(&mut canvas, &curves.val_epe, lo, hi, ident, COLOURS[5]);
        label(&mut canvas, 4, TOP2, &fmt_num(hi), COLOURS[5]);
        label(&mut canvas, 4, TOP2 + PANEL_H - 10, &fmt_num(lo), COLOURS[5]);
    }
    if let Some((lo, hi)) = range(curves.val_d1.iter().map(|q| q.1)) {
        bottom.curve(&mut canvas, &curves.val_d1, lo, hi, ident, COLOURS[6]);
        label(&mut canvas, 4, TOP2 + 14, &format!("{}%", fmt_num(hi)), COLOURS[6]);
        label(&mut canvas, 4, TOP2 + PANEL_H - 24, &format!("{}%", fmt_num(lo)), COLOURS[6]);
    }
    label(
        &mut canvas,
        W - MARGIN_R - 60,
        TOP2 + PANEL_H + 6,
        &format!("{}", x_max.round() as u64),
        [0, 0, 0],
    );
    label(&mut canvas, MARGIN_L, TOP2 + PANEL_H + 6, "0", [0, 0, 0]);
    (W, H, canvas.rgb)
}

/// Renders `curves` and writes the PNG atomically.
pub fn write_plot(path: &Path, curves: &Curves) -> Result<(), TrainError> {
    let (w, h, rgb) = render(curves);
    stereodnn_io::write_rgb_png(path, w, h, &rgb)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_curves_in_their_colours() {
        let train = vec![(
            "total".to_string(),
            COLOURS[1],
            (0..200).map(|i| (i as f64, 1.0 / (1.0 + i as f64))).collect(),
        )];
        let curves = Curves {
            train,
            val_epe: vec![(0.0, 5.0), (100.0, 3.0), (199.0, 2.0)],
            val_d1: vec![(0.0, 50.0), (100.0, 30.0), (199.0, 25.0)],
        };
        let (w, h, rgb) = render(&curves);
        assert_eq!(rgb.len(), w * h * 3);
        let count = |c: [u8; 3]| rgb.chunks_exact(3).filter(|p| *p == c).count();
        assert!(count(COLOURS[1]) > 200, "loss curve drawn");
        assert!(count(COLOURS[5]) > 100, "EPE curve drawn");
        assert!(count(COLOURS[6]) > 100, "D1 curve drawn");
        // The loss curve starts high and ends low in the top panel.
        let first_y = (0..H).find(|&y| rgb[(y * W + MARGIN_L) * 3..][..3] == COLOURS[1]).unwrap();
        assert!(first_y < TOP1 + 10);
        let empty = render(&Curves::default()).2;
        assert!(empty.chunks_exact(3).all(|p| p != COLOURS[1]));
    }
}
