//! A Fig. 3-like comparison: disparity maps and top-down (bird's-eye) point clouds of several
//! predictors for one held-out pair, with the ground truth overlaid in green.

use crate::ExperimentError;
use std::path::Path;
use stereodnn_core::{DisparityMap, StereoCalibration};
use stereodnn_data::StereoSample;
use stereodnn_viz::canvas::{text_width, Canvas, GLYPH_H};
use stereodnn_viz::topdown::{render_topdown, TopDownConfig};
use stereodnn_viz::{colorize, point_cloud_from_disparity, Colormap, PointCloud};

const BG: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [30, 30, 30];
const PANEL_W: usize = 300;
const GAP: usize = 12;

fn rgb_canvas(width: usize, height: usize, rgb: Vec<u8>) -> Canvas {
    Canvas { width, height, rgb }
}

/// Nearest-neighbour resize of a canvas to `width` px wide (aspect kept).
fn resize(c: &Canvas, width: usize) -> Canvas {
    let height = (c.height * width).div_ceil(c.width.max(1)).max(1);
    let mut out = Canvas::new(width, height, BG);
    for y in 0..height {
        for x in 0..width {
            let (sx, sy) =
                ((x * c.width / width).min(c.width - 1), (y * c.height / height).min(c.height - 1));
            let i = 3 * (sy * c.width + sx);
            out.put(x as i64, y as i64, [c.rgb[i], c.rgb[i + 1], c.rgb[i + 2]]);
        }
    }
    out
}

fn cloud(
    disp: &DisparityMap,
    calib: &StereoCalibration,
    s: &StereoSample,
) -> Result<PointCloud, ExperimentError> {
    point_cloud_from_disparity(disp, calib, Some(&s.left), None)
        .map_err(|e| ExperimentError::Data(e.to_string()))
}

/// Renders the comparison: column 0 is the left image and the dense truth's top-down view (green); each
/// further column a predictor's disparity (KITTI colours, scaled to `max_disp_px`) and its top-down
/// view with the sample's LIDAR (or, without LIDAR, the truth) overlaid in green. All top-down views
/// share the truth's ranges.
pub fn render_comparison(
    sample: &StereoSample,
    predictions: &[(String, Vec<f32>)],
    max_disp_px: f32,
) -> Result<Canvas, ExperimentError> {
    let (w, h) = (sample.width(), sample.height());
    let calib = sample.calib.ok_or_else(|| {
        ExperimentError::Data(format!("{} has no calibration: no point cloud", sample.name))
    })?;
    let gt = sample
        .disp_left
        .clone()
        .or_else(|| sample.lidar_left.clone())
        .ok_or_else(|| ExperimentError::Data(format!("{} has no truth", sample.name)))?;
    // The green overlay: the sparse LIDAR when the sample has it (as in Fig. 3), so that the prediction
    // stays visible between its points; the ranges come from the dense truth.
    let overlay = sample.lidar_left.clone().unwrap_or_else(|| gt.clone());
    let overlay_cloud = cloud(&overlay, &calib, sample)?;
    let gt_cloud = cloud(&gt, &calib, sample)?;
    let base = TopDownConfig { width_px: PANEL_W, point_radius_px: 1, ..TopDownConfig::default() };
    // Ranges from the truth alone, then fixed for every panel.
    let gt_view = render_topdown(&PointCloud::default(), Some(&gt_cloud), &base);
    let fixed = TopDownConfig {
        x_range_m: Some(gt_view.x_range_m),
        z_range_m: Some(gt_view.z_range_m),
        grid_step_m: Some(gt_view.grid_step_m),
        ..base
    };
    let left = resize(&rgb_canvas(w, h, s_interleaved(sample)), PANEL_W);
    let mut columns: Vec<(String, Canvas, Canvas)> = vec![(
        format!("LEFT IMAGE / TRUTH  GRID {} M", gt_view.grid_step_m),
        left,
        rgb_canvas(gt_view.width, gt_view.height, gt_view.rgb.clone()),
    )];
    for (label, values) in predictions {
        let disp = DisparityMap::from_dense(w, h, values.clone())
            .map_err(|e| ExperimentError::Data(format!("prediction {label}: {e}")))?;
        let top = resize(&rgb_canvas(w, h, colorize(&disp, Colormap::Kitti, max_disp_px)), PANEL_W);
        let view = render_topdown(&cloud(&disp, &calib, sample)?, Some(&overlay_cloud), &fixed);
        columns.push((label.clone(), top, rgb_canvas(view.width, view.height, view.rgb)));
    }
    let row1 = columns.iter().map(|c| c.1.height).max().unwrap_or(0);
    let row2 = columns.iter().map(|c| c.2.height).max().unwrap_or(0);
    let label_h = GLYPH_H + 8;
    let width = GAP + columns.len() * (PANEL_W + GAP);
    let height = GAP + label_h + row1 + GAP + row2 + GAP + label_h;
    let mut canvas = Canvas::new(width, height, BG);
    for (k, (label, top, bottom)) in columns.iter().enumerate() {
        let x = (GAP + k * (PANEL_W + GAP)) as i64;
        let lx = x + (PANEL_W as i64 - text_width(label, 1) as i64).max(0) / 2;
        canvas.text(lx, GAP as i64, label, 1, INK);
        let y1 = (GAP + label_h) as i64;
        canvas.blit(x, y1, top);
        canvas.blit(x, y1 + (row1 + GAP) as i64, bottom);
    }
    let foot =
        "TOP-DOWN VIEWS: DEPTH UP, LATERAL RIGHT. PREDICTION IN IMAGE COLOURS, LIDAR (OR TRUTH) IN GREEN";
    canvas.text(GAP as i64, (height - label_h + 2) as i64, foot, 1, INK);
    Ok(canvas)
}

fn s_interleaved(s: &StereoSample) -> Vec<u8> {
    s.left.to_interleaved_u8()
}

/// Renders the comparison and writes it as PNG.
pub fn write_comparison(
    path: &Path,
    sample: &StereoSample,
    predictions: &[(String, Vec<f32>)],
    max_disp_px: f32,
) -> Result<(), ExperimentError> {
    let c = render_comparison(sample, predictions, max_disp_px)?;
    stereodnn_io::write_rgb_png(path, c.width, c.height, &c.rgb).map_err(|e| ExperimentError::write(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_data::synth::{SynthConfig, SynthDataset};
    use stereodnn_data::StereoDataset;

    #[test]
    fn the_truth_as_prediction_paints_the_same_cloud_under_the_green() {
        let cfg = SynthConfig { width: 48, height: 24, max_disp: 7.0, ..SynthConfig::default() };
        let s = SynthDataset::new(cfg, 2, 1).unwrap().get(0).unwrap();
        let gt = s.disp_left.as_ref().unwrap().values_px().to_vec();
        let far: Vec<f32> = gt.iter().map(|d| (d * 0.5).max(0.1)).collect();
        let c = render_comparison(&s, &[("TRUTH".into(), gt), ("HALF".into(), far)], 8.0).unwrap();
        assert_eq!(c.width, GAP + 3 * (PANEL_W + GAP));
        let green = c.rgb.chunks(3).filter(|p| p == &[0, 255, 0]).count();
        assert!(green > 0);
        assert!(render_comparison(&StereoSample { calib: None, ..s }, &[], 8.0).is_err());
    }
}
