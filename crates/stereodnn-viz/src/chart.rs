//! Grouped bar charts drawn by hand into an RGB buffer (one panel per metric, stacked), written with
//! `stereodnn_io::write_rgb_png`.

use crate::canvas::{text_width, Canvas, GLYPH_H};
use crate::VizError;
use std::path::Path;

/// One metric panel: `values[group][series]` (`None`: no bar).
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    /// Axis label, e.g. `D1-all (%)`.
    pub label: String,
    /// Values by group, then series.
    pub values: Vec<Vec<Option<f64>>>,
}

/// A grouped bar chart.
#[derive(Clone, Debug, PartialEq)]
pub struct BarChart {
    /// Title line.
    pub title: String,
    /// Group names (x axis).
    pub groups: Vec<String>,
    /// Series names and colours (legend).
    pub series: Vec<(String, [u8; 3])>,
    /// Panels, drawn top to bottom.
    pub panels: Vec<Panel>,
}

/// Series colours.
pub const SERIES_COLOURS: [[u8; 3]; 4] = [[70, 130, 220], [230, 140, 40], [60, 170, 90], [200, 70, 70]];
const BG: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [30, 30, 30];
const GRID: [u8; 3] = [225, 225, 225];

const BAR_W: usize = 22;
const PANEL_H: usize = 180;
const LEFT: usize = 56;
const RIGHT: usize = 16;

/// A 1-2-5 rounded upper bound of the axis for `max`.
fn axis_max(max: f64) -> f64 {
    if !(max.is_finite() && max > 0.0) {
        return 1.0;
    }
    let mag = 10f64.powf(max.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * mag).find(|v| *v >= max * 1.08).unwrap_or(10.0 * mag)
}

fn fmt_value(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Renders `chart`.
pub fn render(chart: &BarChart) -> Canvas {
    let ns = chart.series.len().max(1);
    let label_w = chart.groups.iter().map(|g| text_width(g, 1)).max().unwrap_or(0);
    let group_w = (ns * BAR_W + 20).max(label_w + 10);
    let plot_w = chart.groups.len().max(1) * group_w;
    let legend_w: usize = chart.series.iter().map(|(n, _)| 20 + text_width(n, 1) + 16).sum();
    let width = (LEFT + plot_w + RIGHT).max(text_width(&chart.title, 2) + 20).max(legend_w + 20);
    let top = 12 + 2 * GLYPH_H + 10 + GLYPH_H + 14; // title, legend
    let per_panel = PANEL_H + GLYPH_H + 34; // plot, group labels, panel label
    let height = top + chart.panels.len() * per_panel + 6;
    let mut c = Canvas::new(width, height, BG);
    c.text(10, 10, &chart.title, 2, INK);
    // Legend.
    let mut lx = 10i64;
    let ly = (12 + 2 * GLYPH_H + 10) as i64;
    for (name, colour) in &chart.series {
        c.fill_rect(lx, ly, lx + 12, ly + GLYPH_H as i64, *colour);
        c.text(lx + 16, ly, name, 1, INK);
        lx += (20 + text_width(name, 1) + 16) as i64;
    }
    for (pi, panel) in chart.panels.iter().enumerate() {
        let y0 = (top + pi * per_panel) as i64 + 14; // top of the plot area
        let y1 = y0 + PANEL_H as i64; // x axis
        c.text(10, y0 - 12, &panel.label, 1, INK);
        let max =
            panel
                .values
                .iter()
                .flatten()
                .flatten()
                .fold(0f64, |m, v| if v.is_finite() { m.max(*v) } else { m });
        let amax = axis_max(max);
        let to_y = |v: f64| y1 - ((v / amax).clamp(0.0, 1.0) * PANEL_H as f64).round() as i64;
        for k in 0..=4 {
            let v = amax * k as f64 / 4.0;
            let y = to_y(v);
            c.fill_rect(LEFT as i64, y, (LEFT + plot_w) as i64, y + 1, if k == 0 { INK } else { GRID });
            let s = fmt_value(v);
            c.text(LEFT as i64 - 6 - text_width(&s, 1) as i64, y - 3, &s, 1, INK);
        }
        c.fill_rect(LEFT as i64, y0, LEFT as i64 + 1, y1 + 1, INK);
        for (gi, group) in chart.groups.iter().enumerate() {
            let gx = (LEFT + gi * group_w) as i64;
            let bars_w = (ns * BAR_W) as i64;
            let bx0 = gx + (group_w as i64 - bars_w) / 2;
            for (si, (_, colour)) in chart.series.iter().enumerate() {
                let Some(v) = panel.values.get(gi).and_then(|g| g.get(si)).copied().flatten() else {
                    continue;
                };
                let bx = bx0 + (si * BAR_W) as i64;
                if v.is_finite() {
                    let y = to_y(v);
                    c.fill_rect(bx + 2, y, bx + BAR_W as i64 - 2, y1, *colour);
                    let s = fmt_value(v);
                    let tx = bx + (BAR_W as i64 - text_width(&s, 1) as i64) / 2;
                    c.text(tx, y - GLYPH_H as i64 - 3, &s, 1, INK);
                } else {
                    c.text(bx + 4, y1 - GLYPH_H as i64 - 3, "NAN", 1, INK);
                }
            }
            let tx = gx + (group_w as i64 - text_width(group, 1) as i64) / 2;
            c.text(tx, y1 + 6, group, 1, INK);
        }
    }
    c
}

/// Renders `chart` and writes it as PNG (atomically).
pub fn write_chart(path: &Path, chart: &BarChart) -> Result<(), VizError> {
    let c = render(chart);
    Ok(stereodnn_io::write_rgb_png(path, c.width, c.height, &c.rgb)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taller_values_draw_taller_bars() {
        let chart = BarChart {
            title: "T".into(),
            groups: vec!["a".into(), "b".into()],
            series: vec![("s".into(), SERIES_COLOURS[0])],
            panels: vec![Panel { label: "D1".into(), values: vec![vec![Some(1.0)], vec![Some(3.0)]] }],
        };
        let c = render(&chart);
        // Count bar pixels per column half.
        let count = |x0: usize, x1: usize| {
            (0..c.height)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|(x, y)| c.rgb[3 * (y * c.width + x)..3 * (y * c.width + x) + 3] == SERIES_COLOURS[0])
                .count()
        };
        let mid = LEFT + (c.width - LEFT - RIGHT) / 2;
        let (a, b) = (count(LEFT, mid), count(mid, c.width));
        assert!(a > 0 && b > 2 * a, "bar areas {a} and {b}");
        assert_eq!(axis_max(3.0), 5.0);
        assert_eq!(axis_max(0.0), 1.0);
    }
}
