//! Validation on a held-out set: KITTI D1-all and EPE of the left disparity.
//!
//! Metric rules come from `stereodnn-metrics` (D1 outlier: error > 3 px and > 5 % of the truth; EPE:
//! mean absolute error), aggregated as ratios of sums over the whole set. The truth is the sample's
//! dense `disp_left` when it has one, else its LIDAR; samples with neither are skipped. The estimate is
//! dense (every pixel valid), so no background interpolation is involved.

use crate::TrainError;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use stereodnn_core::{DisparityMap, Readout};
use stereodnn_data::{StereoDataset, StereoSample};
use stereodnn_metrics::epe::{epe_counts, EpeCounts};
use stereodnn_metrics::is_d1_outlier;
use stereodnn_model::StereoNet;

/// Validation metrics over a set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValMetrics {
    /// Mean absolute disparity error, px.
    pub epe_px: f64,
    /// D1-all, % of truth pixels.
    pub d1_pct: f64,
    /// Truth pixels counted.
    pub pixels: u64,
    /// Samples with a truth.
    pub samples: usize,
}

/// Runs `net` (left view only, disparity read out by `readout`) on every sample of `val` and scores it.
///
/// `net` should be a validation copy (`Module::valid`) on a plain device; `device` is where the inputs go.
pub fn validate(
    net: &StereoNet,
    val: &dyn StereoDataset,
    device: &Device,
    readout: Readout,
) -> Result<ValMetrics, TrainError> {
    score_predictions(val, |s| {
        let (w, h) = (s.width(), s.height());
        let left = Tensor::<4>::from_data(TensorData::new(s.left.data().to_vec(), [1, 3, h, w]), device);
        let right = Tensor::<4>::from_data(TensorData::new(s.right.data().to_vec(), [1, 3, h, w]), device);
        let pred =
            net.try_infer_left_with(left, right, readout).map_err(|e| TrainError::Model(e.to_string()))?;
        pred.into_data()
            .try_to_vec::<f32>()
            .map_err(|e| TrainError::Model(format!("reading the prediction: {e:?}")))
    })
}

/// Scores any predictor of the dense left disparity (px, row-major `H × W`) on every sample of `val`
/// that has a truth, with the rules of [`validate`]. Predictors other than a [`StereoNet`] (the
/// monocular baseline of the experiments) are scored through this too.
pub fn score_predictions(
    val: &dyn StereoDataset,
    mut predict: impl FnMut(&StereoSample) -> Result<Vec<f32>, TrainError>,
) -> Result<ValMetrics, TrainError> {
    let mut epe = EpeCounts::default();
    let (mut outliers, mut pixels, mut samples) = (0u64, 0u64, 0usize);
    for i in 0..val.len() {
        let s = val.get(i).map_err(|e| TrainError::Data(e.to_string()))?;
        let Some(gt) = s.disp_left.clone().or_else(|| s.lidar_left.clone()) else { continue };
        let values = predict(&s)?;
        let est = DisparityMap::from_dense(s.width(), s.height(), values)
            .map_err(|e| TrainError::Model(format!("prediction for {}: {e}", s.name)))?;
        epe.add(&epe_counts(&est, &gt, None));
        for (k, ok) in gt.valid().iter().enumerate() {
            if *ok {
                pixels += 1;
                outliers += u64::from(is_d1_outlier(est.values_px()[k], gt.values_px()[k]));
            }
        }
        samples += 1;
    }
    if pixels == 0 {
        return Err(TrainError::Data(format!("validation set {} has no truth pixels", val.name())));
    }
    Ok(ValMetrics {
        epe_px: epe.epe_px().unwrap_or(f64::NAN),
        d1_pct: 100.0 * outliers as f64 / pixels as f64,
        pixels,
        samples,
    })
}
