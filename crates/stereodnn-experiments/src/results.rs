//! What an experiment gives: each arm's scores and the whole `results.json` (shared by the run
//! that makes them and the report that draws them).

use crate::score::Score;
use crate::spec::ExperimentKind;
use serde::{Deserialize, Serialize};

/// One trained and scored arm.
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
    /// Wall-clock seconds of the arm (training and both scorings).
    pub wall_s: f64,
    /// The paper's D1-all % for this arm (Table 2/3, KITTI), if it has one.
    pub paper_d1_pct: Option<f64>,
    /// The arm's run directory (log, curves), relative to the output directory.
    pub run_dir: String,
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
    /// The arms, in table order.
    pub arms: Vec<ArmResult>,
    /// Wall-clock seconds of the whole experiment.
    pub total_s: f64,
    /// `topdown.png` when written.
    pub topdown: Option<String>,
}
