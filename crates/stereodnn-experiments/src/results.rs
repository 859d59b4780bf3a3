//! What an experiment gives: each arm × seed's scores, their mean and spread per arm, and the
//! whole `results.json` (shared by the run that makes them and the report that draws them).
//!
//! `results.json` of a one-seed experiment without real pairs has exactly the keys it had before
//! seeds existed (the committed small-budget runs); `seed`, `real`, `seeds`, `summary` and `sgbm`
//! appear only when used.

use crate::real::{RealScores, SgbmReference};
use crate::score::Score;
use crate::spec::ExperimentKind;
use serde::{Deserialize, Serialize};

/// One trained and scored arm (with one seed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmResult {
    /// `model/loss`.
    pub name: String,
    /// `mono` or the stereo preset.
    pub model: String,
    /// λ preset.
    pub loss: String,
    /// Weights of the network.
    pub params: usize,
    /// Score of the untrained network (same seed).
    pub untrained: Score,
    /// Score after the last step (the reported number; not the best-of-run).
    pub val: Score,
    /// Total loss of the last step.
    pub final_loss: Option<f32>,
    /// Mean seconds per training step.
    pub step_s: f64,
    /// Wall-clock seconds of the arm (training and the scorings).
    pub wall_s: f64,
    /// The paper's D1-all % for this arm (Table 2/3, KITTI), if it has one.
    pub paper_d1_pct: Option<f64>,
    /// The arm's run directory (log, curves), relative to the output directory.
    pub run_dir: String,
    /// The seed of this run, in experiments of several seeds (one seed: `budget.seed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Scores on the real pairs, when the experiment has some.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub real: Option<RealScores>,
}

/// Mean and spread of one metric over the seeds of an arm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Runs (seeds).
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n − 1 in the denominator); 0 for one run.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (`None` when empty).
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some(Self { n, mean, std, min, max })
    }
}

/// One real pair's D1-all over the seeds of an arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairSpread {
    /// The pair.
    pub pair: String,
    /// D1-all, %.
    pub d1_pct: Spread,
}

/// An arm over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmSummary {
    /// `model/loss`.
    pub name: String,
    /// `mono` or the stereo preset.
    pub model: String,
    /// λ preset.
    pub loss: String,
    /// Weights of the network.
    pub params: usize,
    /// The seeds (`None` entries: a one-seed run, whose seed is `budget.seed`).
    pub seeds: Vec<Option<u64>>,
    /// Held-out D1-all, %.
    pub d1_pct: Spread,
    /// Held-out EPE, px.
    pub epe_px: Spread,
    /// Held-out D1-all of the untrained networks, %.
    pub untrained_d1_pct: Spread,
    /// Total loss of the last step.
    pub final_loss: Option<Spread>,
    /// Seconds per step.
    pub step_s: Spread,
    /// Mean D1-all over the real pairs (one value per seed), %.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub real_d1_pct: Option<Spread>,
    /// Each real pair's D1-all.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub real_pairs: Vec<PairSpread>,
    /// The paper's D1-all %, if it has one.
    pub paper_d1_pct: Option<f64>,
}

/// The runs of `arms` grouped by arm name (in the order names first appear), with mean and spread.
pub fn summarize(arms: &[ArmResult]) -> Vec<ArmSummary> {
    let mut names: Vec<&str> = Vec::new();
    for a in arms {
        if !names.contains(&a.name.as_str()) {
            names.push(&a.name);
        }
    }
    names
        .into_iter()
        .filter_map(|name| {
            let runs: Vec<&ArmResult> = arms.iter().filter(|a| a.name == name).collect();
            let first = runs.first()?;
            let of =
                |f: &dyn Fn(&ArmResult) -> f64| Spread::of(&runs.iter().map(|a| f(a)).collect::<Vec<_>>());
            let losses: Vec<f64> = runs.iter().filter_map(|a| a.final_loss.map(f64::from)).collect();
            let reals: Vec<&RealScores> = runs.iter().filter_map(|a| a.real.as_ref()).collect();
            // Only when every seed was scored on the same pairs: a spread over fewer would mislead.
            let real_complete =
                reals.len() == runs.len() && reals.iter().all(|r| r.pairs.len() == reals[0].pairs.len());
            let (real_d1_pct, real_pairs) = if real_complete && !reals.is_empty() {
                let means: Vec<f64> = reals.iter().map(|r| r.mean_d1_pct).collect();
                let pairs = (0..reals[0].pairs.len())
                    .filter_map(|k| {
                        let v: Vec<f64> = reals.iter().map(|r| r.pairs[k].d1_pct).collect();
                        Some(PairSpread { pair: reals[0].pairs[k].pair.clone(), d1_pct: Spread::of(&v)? })
                    })
                    .collect();
                (Spread::of(&means), pairs)
            } else {
                (None, Vec::new())
            };
            Some(ArmSummary {
                name: name.to_string(),
                model: first.model.clone(),
                loss: first.loss.clone(),
                params: first.params,
                seeds: runs.iter().map(|a| a.seed).collect(),
                d1_pct: of(&|a| a.val.d1_pct)?,
                epe_px: of(&|a| a.val.epe_px)?,
                untrained_d1_pct: of(&|a| a.untrained.d1_pct)?,
                final_loss: if losses.len() == runs.len() { Spread::of(&losses) } else { None },
                step_s: of(&|a| a.step_s)?,
                real_d1_pct,
                real_pairs,
                paper_d1_pct: first.paper_d1_pct,
            })
        })
        .collect()
}

/// Everything `results.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExperimentResults {
    /// The experiment.
    pub experiment: ExperimentKind,
    /// Budget and data of every arm.
    pub budget: serde_json::Value,
    /// Where it ran.
    pub machine: String,
    /// The arms, in table order (each arm's seeds together, in seed order).
    pub arms: Vec<ArmResult>,
    /// Wall-clock seconds of the whole experiment (this session: arms done by an earlier session
    /// of a resumed run count by their own `wall_s` only).
    pub total_s: f64,
    /// `topdown.png` when written.
    pub topdown: Option<String>,
    /// The seeds, in experiments of several.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seeds: Vec<u64>,
    /// Mean and spread per arm, in experiments of several seeds or with real pairs.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub summary: Vec<ArmSummary>,
    /// OpenCV SGBM on the real pairs, when its scores were given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sgbm: Option<SgbmReference>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm(name: &str, seed: u64, d1: f64, epe: f64, real: Option<[f64; 2]>) -> ArmResult {
        let s = |d1_pct, epe_px| Score { epe_px, d1_pct, pixels: 100, samples: 2 };
        ArmResult {
            name: name.into(),
            model: name.split('/').next().unwrap().into(),
            loss: name.split('/').nth(1).unwrap().into(),
            params: 7,
            untrained: s(80.0, 4.0),
            val: s(d1, epe),
            final_loss: Some(0.25),
            step_s: 1.0,
            wall_s: 3.0,
            paper_d1_pct: Some(8.8),
            run_dir: format!("runs/x/seed-{seed}"),
            seed: Some(seed),
            real: real.map(|[a, b]| {
                RealScores::new(vec![
                    crate::real::RealPairScore { pair: "p".into(), max_disp_px: 64, d1_pct: a, epe_px: 1.0 },
                    crate::real::RealPairScore { pair: "q".into(), max_disp_px: 32, d1_pct: b, epe_px: 1.0 },
                ])
            }),
        }
    }

    #[test]
    fn spread_by_hand() {
        // 1, 2, 4: mean 7/3; squared deviations 16/9 + 1/9 + 25/9 = 42/9, over n − 1 = 2: 7/3.
        let s = Spread::of(&[1.0, 2.0, 4.0]).unwrap();
        assert_eq!((s.n, s.min, s.max), (3, 1.0, 4.0));
        assert!((s.mean - 7.0 / 3.0).abs() < 1e-12);
        assert!((s.std - (7.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let one = Spread::of(&[5.5]).unwrap();
        assert_eq!((one.mean, one.std, one.min, one.max), (5.5, 0.0, 5.5, 5.5));
        assert!(Spread::of(&[]).is_none());
    }

    #[test]
    fn summaries_group_seeds_by_arm_in_order() {
        let arms = vec![
            arm("baseline/lidar", 42, 10.0, 1.0, Some([20.0, 40.0])),
            arm("baseline/lidar", 43, 14.0, 2.0, Some([30.0, 50.0])),
            arm("tiny/photo", 42, 50.0, 3.0, None),
            arm("baseline/lidar", 44, 12.0, 3.0, Some([10.0, 30.0])),
        ];
        let s = summarize(&arms);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].name, "baseline/lidar");
        assert_eq!(s[0].seeds, vec![Some(42), Some(43), Some(44)]);
        // D1 10, 14, 12: mean 12, deviations −2, 2, 0: std √(8/2) = 2.
        assert_eq!((s[0].d1_pct.mean, s[0].d1_pct.std), (12.0, 2.0));
        assert_eq!((s[0].epe_px.mean, s[0].epe_px.std), (2.0, 1.0));
        // Real: per-seed means 30, 40, 20 → mean 30, std 10; pair p: 20, 30, 10 → 20 ± 10.
        let real = s[0].real_d1_pct.unwrap();
        assert_eq!((real.mean, real.std), (30.0, 10.0));
        assert_eq!(s[0].real_pairs[0].pair, "p");
        assert_eq!((s[0].real_pairs[0].d1_pct.mean, s[0].real_pairs[0].d1_pct.std), (20.0, 10.0));
        assert_eq!((s[1].d1_pct.n, s[1].d1_pct.std), (1, 0.0));
        assert!(s[1].real_d1_pct.is_none());
    }

    #[test]
    fn one_seed_results_keep_the_keys_of_the_committed_runs() {
        let mut a = arm("baseline/lidar", 42, 10.0, 1.0, None);
        a.seed = None;
        let res = ExperimentResults {
            experiment: ExperimentKind::Supervision,
            budget: serde_json::json!({}),
            machine: "m".into(),
            arms: vec![a],
            total_s: 1.0,
            topdown: None,
            seeds: Vec::new(),
            summary: Vec::new(),
            sgbm: None,
        };
        let v = serde_json::to_value(&res).unwrap();
        let sorted = |o: &serde_json::Value| {
            let mut k: Vec<String> = o.as_object().unwrap().keys().cloned().collect();
            k.sort();
            k
        };
        let keys = sorted(&v);
        assert_eq!(keys, ["arms", "budget", "experiment", "machine", "topdown", "total_s"]);
        let arm_keys = sorted(&v["arms"][0]);
        assert_eq!(
            arm_keys,
            [
                "final_loss",
                "loss",
                "model",
                "name",
                "paper_d1_pct",
                "params",
                "run_dir",
                "step_s",
                "untrained",
                "val",
                "wall_s"
            ]
        );
    }
}
