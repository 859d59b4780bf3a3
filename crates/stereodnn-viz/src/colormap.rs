//! Disparity colour maps: the KITTI devkit's (`io_disp.h`, `writeFalseColors`) and the paper's
//! KRYGCBMW map (Smolyanskiy et al. 2018, Fig. 5).

use std::sync::OnceLock;
use stereodnn_core::DisparityMap;

/// Which colour map to draw disparities with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Colormap {
    /// The KITTI devkit's map (black → blue → red → magenta → green → cyan → yellow → white).
    #[default]
    Kitti,
    /// The paper's map: black, red, yellow, green, cyan, blue, magenta, white, spaced by CIE76 ΔE.
    Paper,
}

impl std::str::FromStr for Colormap {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "kitti" => Ok(Self::Kitti),
            "paper" => Ok(Self::Paper),
            other => Err(format!("unknown colour map {other:?} (expected kitti or paper)")),
        }
    }
}

impl std::fmt::Display for Colormap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Kitti => "kitti",
            Self::Paper => "paper",
        })
    }
}

/// The devkit's table: (R, G, B, weight); weights sum to 1000.
const KITTI_MAP: [[f32; 4]; 8] = [
    [0.0, 0.0, 0.0, 114.0],
    [0.0, 0.0, 1.0, 185.0],
    [1.0, 0.0, 0.0, 114.0],
    [1.0, 0.0, 1.0, 174.0],
    [0.0, 1.0, 0.0, 114.0],
    [0.0, 1.0, 1.0, 185.0],
    [1.0, 1.0, 0.0, 114.0],
    [1.0, 1.0, 1.0, 0.0],
];

/// KITTI colour of a normalised value `val = d / max_disp` (clamped to `[0, 1]`), computed
/// with the devkit's `float` arithmetic and truncation to `u8`. `1` is white.
pub fn kitti_rgb(val: f32) -> [u8; 3] {
    let val = if val.is_nan() { 0.0 } else { val.clamp(0.0, 1.0) };
    let sum: f32 = KITTI_MAP.iter().map(|m| m[3]).sum();
    let mut cumsum = [0.0f32; 8];
    let mut weights = [0.0f32; 8];
    for i in 0..7 {
        weights[i] = sum / KITTI_MAP[i][3];
        cumsum[i + 1] = cumsum[i] + KITTI_MAP[i][3] / sum;
    }
    let Some(i) = (0..7).find(|&i| val < cumsum[i + 1]) else {
        // The devkit would read past its table here; the value is the last vertex.
        return [255, 255, 255];
    };
    let w = (1.0 - f64::from((val - cumsum[i]) * weights[i])) as f32;
    let (a, b) = (KITTI_MAP[i], KITTI_MAP[i + 1]);
    let ch = |c: usize| ((f64::from(w * a[c]) + (1.0 - f64::from(w)) * f64::from(b[c])) * 255.0) as u8;
    [ch(0), ch(1), ch(2)]
}

/// The vertices of the paper's map, walked in this order: K R Y G C B M W.
pub const PAPER_VERTICES: [[f32; 3]; 8] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [1.0, 1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 1.0, 1.0],
    [0.0, 0.0, 1.0],
    [1.0, 0.0, 1.0],
    [1.0, 1.0, 1.0],
];

/// CIE 1976 L*a*b* of an sRGB colour in `[0, 1]` (D65 white).
pub fn srgb_to_lab(rgb: [f32; 3]) -> [f64; 3] {
    let lin = |c: f32| {
        let c = f64::from(c);
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let (r, g, b) = (lin(rgb[0]), lin(rgb[1]), lin(rgb[2]));
    let x = 0.4124564 * r + 0.3575761 * g + 0.1804375 * b;
    let y = 0.2126729 * r + 0.7151522 * g + 0.0721750 * b;
    let z = 0.0193339 * r + 0.1191920 * g + 0.9503041 * b;
    let f = |t: f64| {
        let d = 6.0 / 29.0;
        if t > d * d * d {
            t.cbrt()
        } else {
            t / (3.0 * d * d) + 4.0 / 29.0
        }
    };
    let (fx, fy, fz) = (f(x / 0.95047), f(y / 1.0), f(z / 1.08883));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// CIE76 colour difference (Euclidean distance in L*a*b*).
pub fn delta_e76(a: [f32; 3], b: [f32; 3]) -> f64 {
    let (la, lb) = (srgb_to_lab(a), srgb_to_lab(b));
    ((la[0] - lb[0]).powi(2) + (la[1] - lb[1]).powi(2) + (la[2] - lb[2]).powi(2)).sqrt()
}

/// Where each vertex of the paper's map sits in `[0, 1]`: segment lengths proportional to
/// their ΔE76, so that equal steps of disparity look about equally different.
pub fn paper_stops() -> &'static [f64; 8] {
    static STOPS: OnceLock<[f64; 8]> = OnceLock::new();
    STOPS.get_or_init(|| {
        let mut stops = [0.0; 8];
        for i in 0..7 {
            stops[i + 1] = stops[i] + delta_e76(PAPER_VERTICES[i], PAPER_VERTICES[i + 1]);
        }
        let total = stops[7];
        for s in &mut stops {
            *s /= total;
        }
        stops[7] = 1.0;
        stops
    })
}

/// The paper's colour of a normalised value `t` (clamped to `[0, 1]`): piecewise linear in RGB
/// between the vertices K R Y G C B M W placed at [`paper_stops`], rounded to `u8`.
pub fn paper_rgb(t: f32) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { f64::from(t.clamp(0.0, 1.0)) };
    let stops = paper_stops();
    let i = (0..7).find(|&i| t <= stops[i + 1]).unwrap_or(6);
    let u = ((t - stops[i]) / (stops[i + 1] - stops[i])).clamp(0.0, 1.0);
    let (a, b) = (PAPER_VERTICES[i], PAPER_VERTICES[i + 1]);
    let ch = |c: usize| ((f64::from(a[c]) * (1.0 - u) + f64::from(b[c]) * u) * 255.0).round() as u8;
    [ch(0), ch(1), ch(2)]
}

/// Colours a disparity map as interleaved RGB8 (`[H, W, 3]`), `d / max_disp_px` through the
/// chosen map; invalid pixels are black (as the devkit draws them).
pub fn colorize(disp: &DisparityMap, colormap: Colormap, max_disp_px: f32) -> Vec<u8> {
    let max = if max_disp_px.is_finite() && max_disp_px > 0.0 { max_disp_px } else { 1.0 };
    let mut out = Vec::with_capacity(3 * disp.values_px().len());
    for (d, ok) in disp.values_px().iter().zip(disp.valid()) {
        let rgb = match (ok, colormap) {
            (false, _) => [0, 0, 0],
            (true, Colormap::Kitti) => kitti_rgb(d / max),
            (true, Colormap::Paper) => paper_rgb(d / max),
        };
        out.extend_from_slice(&rgb);
    }
    out
}

/// The devkit's default scale: the largest valid disparity, at least 1 px.
pub fn default_max_disp(disp: &DisparityMap) -> f32 {
    disp.max_valid().unwrap_or(1.0).max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_check_values() {
        assert_eq!(kitti_rgb(0.0), [0, 0, 0]);
        assert_eq!(kitti_rgb(0.5), [127, 127, 127]);
        assert_eq!(kitti_rgb(1.0), [255, 255, 255]);
        assert_eq!(kitti_rgb(2.0), [255, 255, 255]);
        // At the second vertex (cumsum 0.114) the colour is pure blue.
        let blue = kitti_rgb(0.114);
        assert!(blue[0] == 0 && blue[1] == 0 && blue[2] >= 254, "{blue:?}");
        // Half way through the first segment: half blue, truncated.
        assert_eq!(kitti_rgb(0.057), [0, 0, 127]);
    }

    #[test]
    fn lab_and_paper_map() {
        let red = srgb_to_lab([1.0, 0.0, 0.0]);
        for (got, want) in red.iter().zip([53.24, 80.09, 67.20]) {
            assert!((got - want).abs() < 0.05, "{red:?}");
        }
        assert!((delta_e76([0.0; 3], [1.0; 3]) - 100.0).abs() < 1e-3);
        let stops = paper_stops();
        assert_eq!(stops[0], 0.0);
        assert_eq!(stops[7], 1.0);
        assert!(stops.windows(2).all(|w| w[1] > w[0]));
        // Segment shares are proportional to ΔE: K→R is ΔE ≈ 117.3 of the total.
        let total: f64 = (0..7).map(|i| delta_e76(PAPER_VERTICES[i], PAPER_VERTICES[i + 1])).sum();
        assert!((stops[1] - delta_e76([0.0; 3], [1.0, 0.0, 0.0]) / total).abs() < 1e-12);
        assert_eq!(paper_rgb(0.0), [0, 0, 0]);
        assert_eq!(paper_rgb(1.0), [255, 255, 255]);
        for (i, v) in PAPER_VERTICES.iter().enumerate() {
            let got = paper_rgb(stops[i] as f32);
            let want = v.map(|c| (c * 255.0) as u8);
            assert!(got.iter().zip(want).all(|(g, w)| g.abs_diff(w) <= 1), "vertex {i}: {got:?}");
        }
        // Half way along K→R is half red, no other channel.
        assert_eq!(paper_rgb((stops[1] / 2.0) as f32), [128, 0, 0]);
    }

    #[test]
    fn colorize_marks_invalid_black() {
        let d = DisparityMap::new(3, 1, vec![0.0, 5.0, 10.0], vec![false, true, true]).unwrap();
        let rgb = colorize(&d, Colormap::Kitti, 10.0);
        assert_eq!(rgb, vec![0, 0, 0, 127, 127, 127, 255, 255, 255]);
        assert_eq!(default_max_disp(&d), 10.0);
        assert_eq!("paper".parse::<Colormap>(), Ok(Colormap::Paper));
        assert!("jet".parse::<Colormap>().is_err());
    }
}
