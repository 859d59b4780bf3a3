//! Scoring a predictor on the held-out set with the same rules as the trainer's validation
//! (`stereodnn_train::validate`): truth = dense `disp_left`, else LIDAR; D1-all = error > 3 px and > 5 %;
//! EPE = mean absolute error; ratios of sums over the whole set.

use crate::ExperimentError;
use serde::{Deserialize, Serialize};
use stereodnn_data::{StereoDataset, StereoSample};

/// Metrics of one arm on the held-out set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Mean absolute disparity error, px.
    pub epe_px: f64,
    /// D1-all, % of truth pixels.
    pub d1_pct: f64,
    /// Truth pixels counted.
    pub pixels: u64,
    /// Samples with a truth.
    pub samples: usize,
}

impl From<stereodnn_train::validate::ValMetrics> for Score {
    fn from(m: stereodnn_train::validate::ValMetrics) -> Self {
        Self { epe_px: m.epe_px, d1_pct: m.d1_pct, pixels: m.pixels, samples: m.samples }
    }
}

/// Scores `predict` (the dense left disparity, px, row-major `H × W`) on every sample of `val` that
/// has a truth, with the trainer's validation rules (`stereodnn_train::validate::score_predictions`).
pub fn score(
    val: &dyn StereoDataset,
    mut predict: impl FnMut(&StereoSample) -> Result<Vec<f32>, ExperimentError>,
) -> Result<Score, ExperimentError> {
    let mut failure = None;
    let result = stereodnn_train::validate::score_predictions(val, |s| {
        predict(s).map_err(|e| {
            let msg = e.to_string();
            failure = Some(e);
            stereodnn_train::TrainError::Model(msg)
        })
    });
    match (result, failure) {
        (_, Some(e)) => Err(e),
        (Ok(m), None) => Ok(m.into()),
        (Err(e), None) => Err(ExperimentError::Data(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Tensor, TensorData};
    use stereodnn_data::synth::{SynthConfig, SynthDataset};
    use stereodnn_model::{Preset, StereoNetConfig};

    fn set() -> SynthDataset {
        let cfg = SynthConfig { width: 32, height: 16, max_disp: 7.0, ..SynthConfig::default() };
        SynthDataset::new(cfg, 5, 2).unwrap()
    }

    #[test]
    fn the_truth_scores_zero_and_a_constant_scores_by_hand() {
        let ds = set();
        let perfect = score(&ds, |s| Ok(s.disp_left.as_ref().unwrap().values_px().to_vec())).unwrap();
        assert_eq!(perfect.epe_px, 0.0);
        assert_eq!(perfect.d1_pct, 0.0);
        assert_eq!(perfect.samples, 2);
        // A constant prediction: compare with a naive count.
        let c = 100.0f32;
        let got = score(&ds, |s| Ok(vec![c; s.width() * s.height()])).unwrap();
        let (mut sum, mut n, mut bad) = (0f64, 0u64, 0u64);
        for i in 0..ds.len() {
            let gt = ds.get(i).unwrap().disp_left.unwrap();
            for (v, ok) in gt.values_px().iter().zip(gt.valid()) {
                if *ok {
                    let e = (c - v).abs();
                    sum += f64::from(e);
                    n += 1;
                    bad += u64::from(e > 3.0 && e > 0.05 * v.abs());
                }
            }
        }
        assert_eq!(got.pixels, n);
        assert!((got.epe_px - sum / n as f64).abs() < 1e-4);
        assert!((got.d1_pct - 100.0 * bad as f64 / n as f64).abs() < 1e-9);
    }

    #[test]
    fn agrees_with_the_trainer_validation_on_a_stereo_net() {
        let ds = set();
        let device = Device::flex();
        device.seed(3);
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let want =
            stereodnn_train::validate::validate(&net, &ds, &device, stereodnn_core::Readout::Full).unwrap();
        let got = score(&ds, |s| {
            let t = |img: &stereodnn_core::ImageRgb| {
                Tensor::<4>::from_data(
                    TensorData::new(img.data().to_vec(), [1, 3, s.height(), s.width()]),
                    &device,
                )
            };
            Ok(net.infer_left(t(&s.left), t(&s.right)).into_data().try_to_vec::<f32>().unwrap())
        })
        .unwrap();
        assert_eq!(Score::from(want), got);
    }
}
