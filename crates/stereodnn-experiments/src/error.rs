//! The error type of the experiments crate.

use std::path::PathBuf;

/// What can go wrong while running an experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A setting that cannot work.
    #[error("experiment setting {key}: {reason}")]
    Config {
        /// The setting.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// Training or validating one arm failed.
    #[error("arm {arm}: {source}")]
    Train {
        /// The arm's name.
        arm: String,
        /// The training error.
        #[source]
        source: stereodnn_train::TrainError,
    },
    /// A network error (building, running, loading weights).
    #[error("arm {arm}: network: {reason}")]
    Model {
        /// The arm's name.
        arm: String,
        /// What failed.
        reason: String,
    },
    /// A data error.
    #[error("data: {0}")]
    Data(String),
    /// Writing an output file failed.
    #[error("cannot write {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl ExperimentError {
    pub(crate) fn write(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        Self::Write { path: path.to_path_buf(), reason: e.to_string() }
    }
}
