//! A PNG of the training curves, rasterised by hand (no plotting dependency).
//!
//! Two panels, x = step. Top: training losses on a log10 scale — total (black), E_image (blue),
//! E_lidar (red), E_lr (green), E_ds (orange), each a moving average over 1 % of the run. Bottom:
//! validation EPE in px (purple, left scale) and D1-all in % (teal, its own scale). The minimum and
//! maximum of each scale and the last step are printed with a 3×5 pixel font.

use crate::TrainError;
use std::path::Path;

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

struct Canvas {
    rgb: Vec<u8>,
}

impl Canvas {
    fn new() -> Self {
        Self { rgb: vec![255; W * H * 3] }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = (y as usize * W + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
        // Bresenham.
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.put(x, y, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    fn rect(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, c: [u8; 3]) {
        let (x0, y0, x1, y1) = (x0 as i64, y0 as i64, x1 as i64, y1 as i64);
        self.line((x0, y0), (x1, y0), c);
        self.line((x1, y0), (x1, y1), c);
        self.line((x1, y1), (x0, y1), c);
        self.line((x0, y1), (x0, y0), c);
    }

    fn text(&mut self, x: usize, y: usize, s: &str, c: [u8; 3]) {
        let mut cx = x as i64;
        for ch in s.chars() {
            let glyph = glyph(ch);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.put(cx + 2 * col as i64 + ox, y as i64 + 2 * row as i64 + oy, c);
                        }
                    }
                }
            }
            cx += 8;
        }
    }
}

/// 3×5 glyphs for numbers and a few letters (rows top to bottom, 3 bits each).
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        'e' => [0b111, 0b101, 0b111, 0b100, 0b111],
        '%' => [0b101, 0b001, 0b010, 0b100, 0b101],
        'p' => [0b111, 0b101, 0b111, 0b100, 0b100],
        'x' => [0b000, 0b101, 0b010, 0b101, 0b000],
        _ => [0; 5],
    }
}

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

/// Renders `curves` to an RGB buffer of `900 × 600`.
pub fn render(curves: &Curves) -> (usize, usize, Vec<u8>) {
    let mut canvas = Canvas::new();
    let x_max = curves
        .train
        .iter()
        .flat_map(|(_, _, p)| p.iter().map(|q| q.0))
        .chain(curves.val_epe.iter().map(|q| q.0))
        .fold(1.0f64, f64::max);
    let grey = [160, 160, 160];
    let top = Panel { top: TOP1, x_max };
    let bottom = Panel { top: TOP2, x_max };
    canvas.rect(MARGIN_L, TOP1, W - MARGIN_R, TOP1 + PANEL_H, grey);
    canvas.rect(MARGIN_L, TOP2, W - MARGIN_R, TOP2 + PANEL_H, grey);

    // Training losses, log10.
    let n = curves.train.iter().map(|(_, _, p)| p.len()).max().unwrap_or(0);
    let window = (n / 100).max(1);
    let smoothed: Vec<_> = curves.train.iter().map(|(_, c, p)| (*c, smooth(p, window))).collect();
    let positive = |v: f64| if v > 0.0 { v.log10() } else { f64::NAN };
    if let Some((lo, hi)) = range(smoothed.iter().flat_map(|(_, p)| p.iter().map(|q| positive(q.1)))) {
        for (c, p) in &smoothed {
            top.curve(&mut canvas, p, lo, hi, positive, *c);
        }
        canvas.text(4, TOP1, &fmt_num(10f64.powf(hi)), [0, 0, 0]);
        canvas.text(4, TOP1 + PANEL_H - 10, &fmt_num(10f64.powf(lo)), [0, 0, 0]);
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
        canvas.text(4, TOP2, &fmt_num(hi), COLOURS[5]);
        canvas.text(4, TOP2 + PANEL_H - 10, &fmt_num(lo), COLOURS[5]);
    }
    if let Some((lo, hi)) = range(curves.val_d1.iter().map(|q| q.1)) {
        bottom.curve(&mut canvas, &curves.val_d1, lo, hi, ident, COLOURS[6]);
        canvas.text(4, TOP2 + 14, &format!("{}%", fmt_num(hi)), COLOURS[6]);
        canvas.text(4, TOP2 + PANEL_H - 24, &format!("{}%", fmt_num(lo)), COLOURS[6]);
    }
    canvas.text(W - MARGIN_R - 60, TOP2 + PANEL_H + 6, &format!("{}", x_max.round() as u64), [0, 0, 0]);
    canvas.text(MARGIN_L, TOP2 + PANEL_H + 6, "0", [0, 0, 0]);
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
