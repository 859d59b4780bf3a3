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
//! or LIDAR where there is no dense truth) on the same held-out set. Outputs: `results.json`, `table.md`,
//! `chart.png` (and `topdown.png` for mono-vs-stereo); each arm's training log and curves are kept under
//! `runs/<arm>/`.
#![deny(missing_docs)]

mod error;
pub mod mono_train;
pub mod paper;
pub mod report;
pub mod results;
pub mod run;
pub mod score;
pub mod spec;
pub mod topdown;

pub use error::ExperimentError;
pub use results::{ArmResult, ExperimentResults};
pub use run::run_experiment;
pub use spec::{Arm, ArmModel, DataChoice, ExperimentConfig, ExperimentKind};
