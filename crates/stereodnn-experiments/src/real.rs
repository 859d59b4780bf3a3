//! Scoring on real pairs with truth: each arm's final weights on the project's real validation set
//! (the bundled Aloe fixture and five Middlebury scenes, as `scripts/real_validation.py` uses them)
//! or on any folders of the same form, and OpenCV SGBM's scores on them as a reference row.
//!
//! Rules, those of `stereodnn score` (the metrics crate's `Evaluator`): KITTI D1-all with the
//! devkit's background interpolation over every pixel with truth, and the EPE of the hole-filled
//! estimate. A stereo network runs on the pure-Rust runtime at the pair's maximum disparity
//! (ML-argmax only at its trained one: its aggregator is built for that D), with the runtime's
//! default readout and no refinement: the raw network output. The mono network runs on Burn at
//! its trained D (its output is a sigmoid times that D).

use crate::ExperimentError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use stereodnn_core::{DisparityMap, ImageRgb, Readout};
use stereodnn_metrics::{EvalConfig, EvalMasks, Evaluator};
use stereodnn_predict::{ModelSource, Predictor};

/// The Aloe fixture's maximum disparity, px (a quarter of Middlebury Aloe; the real validation's D).
pub const ALOE_MAX_DISP_PX: usize = 64;
/// The scenes of `middlebury-small` in the real validation set.
pub const MIDDLEBURY_SMALL_SCENES: [&str; 5] = ["cloth3", "teddy", "tsukuba", "venus", "wood2"];
/// Truth file names a pair folder may hold, in the order they are looked for.
pub const TRUTH_FILES: [&str; 3] = ["disp.png", "gt_disp.png", "disp0.pfm"];
/// The file holding a pair folder's maximum disparity (px, one integer).
pub const MAX_DISP_FILE: &str = "max_disp";

/// One real pair with truth.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RealPair {
    /// Name in tables (the folder's name).
    pub name: String,
    /// Left image.
    pub left: PathBuf,
    /// Right image.
    pub right: PathBuf,
    /// Left disparity truth (any format `stereodnn_io::read_disparity` reads).
    pub truth: PathBuf,
    /// Maximum disparity the pair is scored at, px.
    pub max_disp_px: usize,
}

fn pair_err(pair: &str, reason: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::RealPair { pair: pair.into(), reason: reason.to_string() }
}

impl RealPair {
    /// The pair in `dir`: `left.png`, `right.png`, a truth of [`TRUTH_FILES`] and the maximum
    /// disparity from the [`MAX_DISP_FILE`] file, else `max_disp_px`.
    pub fn from_dir(dir: &Path, max_disp_px: Option<usize>) -> Result<Self, ExperimentError> {
        let name = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into());
        let file = |f: &str| {
            let p = dir.join(f);
            if p.is_file() {
                Ok(p)
            } else {
                Err(pair_err(&name, format!("{} is missing", p.display())))
            }
        };
        let (left, right) = (file("left.png")?, file("right.png")?);
        let truth = TRUTH_FILES.iter().map(|f| dir.join(f)).find(|p| p.is_file()).ok_or_else(|| {
            pair_err(&name, format!("{} holds no truth ({})", dir.display(), TRUTH_FILES.join(", ")))
        })?;
        let max_path = dir.join(MAX_DISP_FILE);
        let max_disp_px = if max_path.is_file() {
            let text = std::fs::read_to_string(&max_path).map_err(|e| pair_err(&name, e))?;
            text.trim().parse::<usize>().map_err(|_| {
                pair_err(
                    &name,
                    format!("{}: {:?} is not a whole number of pixels", max_path.display(), text.trim()),
                )
            })?
        } else {
            max_disp_px.ok_or_else(|| pair_err(&name, format!("{} is missing", max_path.display())))?
        };
        if max_disp_px < 2 {
            return Err(pair_err(&name, format!("maximum disparity {max_disp_px} px is too small")));
        }
        Ok(Self { name, left, right, truth, max_disp_px })
    }

    /// The six pairs of the project's real validation (`scripts/real_validation.py`): `fixtures/aloe`
    /// at D = 64 and the five scenes of `../shared/data/middlebury-small`, both relative to `repo`.
    pub fn standard_set(repo: &Path) -> Result<Vec<Self>, ExperimentError> {
        let mut v = vec![Self::from_dir(&repo.join("fixtures").join("aloe"), Some(ALOE_MAX_DISP_PX))?];
        let small = repo.join("..").join("shared").join("data").join("middlebury-small");
        for scene in MIDDLEBURY_SMALL_SCENES {
            v.push(Self::from_dir(&small.join(scene), None)?);
        }
        Ok(v)
    }
}

/// A pair read into memory.
pub struct LoadedPair {
    /// Where it came from.
    pub pair: RealPair,
    /// Left image.
    pub left: ImageRgb,
    /// Right image.
    pub right: ImageRgb,
    /// Left disparity truth.
    pub truth: DisparityMap,
}

/// Reads `pairs` (images and truths; sizes checked).
pub fn load_pairs(pairs: &[RealPair]) -> Result<Vec<LoadedPair>, ExperimentError> {
    pairs
        .iter()
        .map(|p| {
            let images =
                stereodnn_io::read_stereo_pair(&p.left, &p.right).map_err(|e| pair_err(&p.name, e))?;
            let truth = stereodnn_io::read_disparity(&p.truth, stereodnn_io::DisparityHint::default())
                .map_err(|e| pair_err(&p.name, e))?;
            let (left, right) = images.into_parts();
            let (w, h) = (left.width(), left.height());
            if (truth.width(), truth.height()) != (w, h) {
                return Err(pair_err(
                    &p.name,
                    format!("truth is {}×{}, the images {w}×{h}", truth.width(), truth.height()),
                ));
            }
            Ok(LoadedPair { pair: p.clone(), left, right, truth })
        })
        .collect()
}

/// One pair's scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealPairScore {
    /// The pair's name.
    pub pair: String,
    /// Maximum disparity the estimate was made at, px.
    pub max_disp_px: usize,
    /// KITTI D1-all, % of truth pixels.
    pub d1_pct: f64,
    /// EPE of the hole-filled estimate, px.
    pub epe_px: f64,
}

/// The scores of one network on every real pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealScores {
    /// Per pair, in the order of the pairs.
    pub pairs: Vec<RealPairScore>,
    /// Mean of the pairs' D1-all (each pair counts once, as in `scripts/real_validation.py`), %.
    pub mean_d1_pct: f64,
}

impl RealScores {
    /// The scores of `pairs` with their mean.
    pub fn new(pairs: Vec<RealPairScore>) -> Self {
        let mean_d1_pct = pairs.iter().map(|p| p.d1_pct).sum::<f64>() / pairs.len().max(1) as f64;
        Self { pairs, mean_d1_pct }
    }
}

/// Scores one estimate of `pair` made at `max_disp_px`.
pub fn score_map(
    pair: &LoadedPair,
    estimate: &DisparityMap,
    max_disp_px: usize,
) -> Result<RealPairScore, ExperimentError> {
    let name = &pair.pair.name;
    let mut ev = Evaluator::new(EvalConfig::default());
    ev.add(name, estimate, &pair.truth, &EvalMasks::default()).map_err(|e| pair_err(name, e))?;
    let all = ev.summary().all;
    let (Some(d1_pct), Some(epe_px)) = (all.d1_all_pct, all.epe_filled_px) else {
        return Err(pair_err(name, "the truth has no valid pixel"));
    };
    Ok(RealPairScore { pair: name.clone(), max_disp_px, d1_pct, epe_px })
}

/// Scores a stereo network's weights file on `pairs` with the runtime (raw output, see the module
/// documentation).
pub fn score_stereo_weights(weights: &Path, pairs: &[LoadedPair]) -> Result<RealScores, ExperimentError> {
    let bytes = std::fs::read(weights).map_err(|e| ExperimentError::Model {
        arm: weights.display().to_string(),
        reason: format!("reading the weights: {e}"),
    })?;
    let source = ModelSource::File(weights.to_path_buf(), bytes);
    let mut scores = Vec::with_capacity(pairs.len());
    for p in pairs {
        let name = &p.pair.name;
        let mut predictor =
            Predictor::runtime(&source, None, Readout::DEFAULT).map_err(|e| pair_err(name, e))?;
        if predictor.max_disp_is_free() && predictor.max_disp() != p.pair.max_disp_px {
            predictor = Predictor::runtime(&source, Some(p.pair.max_disp_px), Readout::DEFAULT)
                .map_err(|e| pair_err(name, e))?;
        }
        let estimate = predictor.predict(&p.left, &p.right).map_err(|e| pair_err(name, e))?;
        scores.push(score_map(p, &estimate, predictor.max_disp())?);
    }
    Ok(RealScores::new(scores))
}

/// Scores the dense left disparities `predict` gives (px, row-major, the left image's size) at
/// `max_disp_px` on `pairs`.
pub fn score_dense(
    pairs: &[LoadedPair],
    max_disp_px: usize,
    mut predict: impl FnMut(&LoadedPair) -> Result<Vec<f32>, ExperimentError>,
) -> Result<RealScores, ExperimentError> {
    let mut scores = Vec::with_capacity(pairs.len());
    for p in pairs {
        let (w, h) = (p.left.width(), p.left.height());
        let values = predict(p)?;
        let n = values.len();
        let estimate =
            DisparityMap::new(w, h, values, vec![true; n]).map_err(|e| pair_err(&p.pair.name, e))?;
        scores.push(score_map(p, &estimate, max_disp_px)?);
    }
    Ok(RealScores::new(scores))
}

/// OpenCV SGBM's scores on the real pairs, read from `scripts/real_validation.py --json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SgbmReference {
    /// The JSON file.
    pub source: PathBuf,
    /// SGBM's scores, in the order of the experiment's pairs.
    pub scores: RealScores,
}

/// Reads SGBM's rows for `pairs` from `path` (a `scripts/real_validation.py --json` file: a list
/// of `{"pair", "max_disp", "sgbm": {"d1_pct", "epe_px", …}, …}`). Every pair must have a row made
/// at the same maximum disparity.
pub fn read_sgbm_json(path: &Path, pairs: &[RealPair]) -> Result<SgbmReference, ExperimentError> {
    let bad = |reason: String| ExperimentError::Sgbm { path: path.to_path_buf(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&text).map_err(|e| bad(format!("not a list of rows: {e}")))?;
    let mut scores = Vec::with_capacity(pairs.len());
    for p in pairs {
        let row = rows
            .iter()
            .find(|r| r["pair"].as_str() == Some(p.name.as_str()))
            .ok_or_else(|| bad(format!("no row for the pair {}", p.name)))?;
        let max_disp = row["max_disp"].as_u64();
        if max_disp != Some(p.max_disp_px as u64) {
            return Err(bad(format!(
                "{}: SGBM ran at max_disp {max_disp:?}, the experiment scores it at {}",
                p.name, p.max_disp_px
            )));
        }
        let num = |key: &str| {
            row["sgbm"][key].as_f64().ok_or_else(|| bad(format!("{}: no number sgbm.{key}", p.name)))
        };
        scores.push(RealPairScore {
            pair: p.name.clone(),
            max_disp_px: p.max_disp_px,
            d1_pct: num("d1_pct")?,
            epe_px: num("epe_px")?,
        });
    }
    Ok(SgbmReference { source: path.to_path_buf(), scores: RealScores::new(scores) })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A pair folder of `w × h` with a constant truth of `truth_px` (KITTI 16-bit PNG).
    pub(crate) fn write_pair(dir: &Path, w: usize, h: usize, truth_px: f32, max_disp: Option<usize>) {
        std::fs::create_dir_all(dir).unwrap();
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
        stereodnn_io::write_rgb_png(&dir.join("left.png"), w, h, &rgb).unwrap();
        stereodnn_io::write_rgb_png(&dir.join("right.png"), w, h, &rgb).unwrap();
        let truth = DisparityMap::new(w, h, vec![truth_px; w * h], vec![true; w * h]).unwrap();
        stereodnn_io::write_kitti_disparity(&dir.join("gt_disp.png"), &truth).unwrap();
        if let Some(d) = max_disp {
            std::fs::write(dir.join(MAX_DISP_FILE), format!("{d}\n")).unwrap();
        }
    }

    #[test]
    fn pair_folders_are_read_and_errors_name_the_pair() {
        let dir = tempfile::tempdir().unwrap();
        write_pair(&dir.path().join("flat"), 8, 4, 10.0, Some(32));
        let p = RealPair::from_dir(&dir.path().join("flat"), None).unwrap();
        assert_eq!((p.name.as_str(), p.max_disp_px), ("flat", 32));
        assert!(p.truth.ends_with("gt_disp.png"));
        // Without a max_disp file the given default is used, and without either it is an error.
        std::fs::remove_file(dir.path().join("flat").join(MAX_DISP_FILE)).unwrap();
        assert_eq!(RealPair::from_dir(&dir.path().join("flat"), Some(64)).unwrap().max_disp_px, 64);
        let e = RealPair::from_dir(&dir.path().join("flat"), None).unwrap_err().to_string();
        assert!(e.contains("flat") && e.contains(MAX_DISP_FILE), "{e}");
        let e = RealPair::from_dir(&dir.path().join("none"), None).unwrap_err().to_string();
        assert!(e.contains("left.png"), "{e}");
    }

    #[test]
    fn d1_and_epe_of_constant_estimates_by_hand() {
        let dir = tempfile::tempdir().unwrap();
        write_pair(&dir.path().join("flat"), 8, 4, 10.0, Some(32));
        let pairs = load_pairs(&[RealPair::from_dir(&dir.path().join("flat"), None).unwrap()]).unwrap();
        // Error 2 px (≤ 3 px): no pixel is bad; error 10 px (> 3 px and > 5 % of 10): all are.
        let near = score_dense(&pairs, 32, |_| Ok(vec![12.0; 32])).unwrap();
        assert_eq!((near.pairs[0].d1_pct, near.pairs[0].epe_px), (0.0, 2.0));
        let far = score_dense(&pairs, 32, |_| Ok(vec![20.0; 32])).unwrap();
        assert_eq!((far.pairs[0].d1_pct, far.pairs[0].epe_px), (100.0, 10.0));
        // The mean counts every pair once.
        let two = RealScores::new(vec![near.pairs[0].clone(), far.pairs[0].clone()]);
        assert_eq!(two.mean_d1_pct, 50.0);
    }

    #[test]
    fn sgbm_rows_are_matched_by_pair_and_disparity() {
        let dir = tempfile::tempdir().unwrap();
        let pair = |name: &str, d| RealPair {
            name: name.into(),
            left: "l".into(),
            right: "r".into(),
            truth: "t".into(),
            max_disp_px: d,
        };
        let json = dir.path().join("sgbm.json");
        std::fs::write(
            &json,
            r#"[{"pair": "aloe", "max_disp": 64, "ours": {"d1_pct": 1}, "sgbm": {"d1_pct": 12.5, "epe_px": 2.0}},
                {"pair": "teddy", "max_disp": 64, "sgbm": {"d1_pct": 7.5, "epe_px": 1.0}}]"#,
        )
        .unwrap();
        let r = read_sgbm_json(&json, &[pair("teddy", 64), pair("aloe", 64)]).unwrap();
        assert_eq!(r.scores.pairs[0].pair, "teddy");
        assert_eq!(r.scores.mean_d1_pct, 10.0);
        let e = read_sgbm_json(&json, &[pair("venus", 32)]).unwrap_err().to_string();
        assert!(e.contains("venus") && e.contains("sgbm.json"), "{e}");
        let e = read_sgbm_json(&json, &[pair("aloe", 96)]).unwrap_err().to_string();
        assert!(e.contains("96"), "{e}");
    }
}
