//! The paper's experiments (Smolyanskiy et al. 2018, Sec. 4), rerunnable on any dataset the loaders read:
//!
//! - [`ExperimentKind::Supervision`] (Table 2): LIDAR vs photometric vs both, for no-bottleneck,
//!   correlation and baseline, plus the monocular baseline trained photometrically (MonoDepth's row).
//! - [`ExperimentKind::Architecture`] (Table 3): the seven presets at lidar+photo.
//! - [`ExperimentKind::MonoVsStereo`] (Table 2's MonoDepth row, Fig. 2–3): the monocular network of
//!   `stereodnn_model::mono` against a stereo preset, with a top-down point-cloud picture like Fig. 3.
//!
//! Every arm is trained with the same config apart from the network and the λ preset (same data, crops,
//! steps, learning rate and seed), then scored (D1-all, EPE of the left disparity against the dense truth,
//! or LIDAR where there is no dense truth) on the same held-out set, and optionally on real pairs with
//! truth ([`real`]). With several seeds each arm runs once per seed and the tables give mean ± spread
//! ([`results::summarize`]). Outputs: `results.json`, `table.md`, `chart.png` (and `topdown.png` for
//! mono-vs-stereo); each arm's training log, curves and scores are kept under `runs/<arm>/` (one seed)
//! or `runs/<arm>/seed-<S>/`. A killed run continues where it stopped when rerun ([`run`]).
#![deny(missing_docs)]

mod error;
pub mod mono_train;
pub mod options;
pub mod paper;
pub mod real;
pub mod report;
pub mod results;
pub mod run;
pub mod score;
pub mod spec;
pub mod topdown;

pub use error::ExperimentError;
pub use real::RealPair;
pub use results::{ArmResult, ArmSummary, ExperimentResults, Spread};
pub use run::{run_experiment, run_experiment_until};
pub use spec::{Arm, ArmModel, DataChoice, ExperimentConfig, ExperimentKind};
