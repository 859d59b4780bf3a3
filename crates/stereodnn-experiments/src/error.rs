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
    /// A real pair that cannot be read or scored.
    #[error("real pair {pair}: {reason}")]
    RealPair {
        /// The pair's name.
        pair: String,
        /// What is wrong.
        reason: String,
    },
    /// The SGBM reference file cannot be used.
    #[error("SGBM reference {path}: {reason}")]
    Sgbm {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The output folder holds a run made with other options, which a rerun must not mix in.
    #[error(
        "{out} holds an experiment made with other options ({differences}; stored in {out}/{file}): \
         rerun with those options to continue it, or choose another --out"
    )]
    OptionsMismatch {
        /// The output folder.
        out: PathBuf,
        /// The stored options file's name.
        file: String,
        /// `key: stored → asked` for each option that differs.
        differences: String,
    },
    /// Stopped by the stop flag (Ctrl-C, SIGTERM); the finished arms and the checkpoint stay.
    #[error("stopped in arm {arm} at step {step}: rerun the same command to continue ({out})")]
    Interrupted {
        /// The arm (with its seed) that was training.
        arm: String,
        /// Steps it had done.
        step: u64,
        /// The output folder.
        out: PathBuf,
    },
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
