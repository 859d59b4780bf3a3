//! The error type of the training crate.

use std::path::PathBuf;

/// Everything that can go wrong while configuring, running or resuming a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration value is missing or invalid.
    #[error("config: `{key}`: {reason}")]
    Config {
        /// The dotted key, e.g. `optim.lr`.
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// A setting of `adapt` is invalid (named as its command-line option, without the dashes).
    #[error("--{option}: {reason}")]
    Option {
        /// The option, e.g. `max-disp`.
        option: String,
        /// What was wrong.
        reason: String,
    },
    /// A config file could not be parsed.
    #[error("config file {path}: {reason}")]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        reason: String,
    },
    /// A checkpoint is missing, incomplete or does not match the run.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint directory or file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// A file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The data crate failed to produce a batch.
    #[error("data: {0}")]
    Data(String),
    /// The model crate failed (building, saving or loading weights).
    #[error("model: {0}")]
    Model(String),
    /// Checking weights without truth (photometric error, left-right consistency) failed.
    #[error("validation: {0}")]
    Validation(String),
    /// Writing an output file failed.
    #[error(transparent)]
    Output(#[from] stereodnn_io::IoError),
    /// Training diverged (a non-finite loss).
    #[error("training diverged at step {step}: loss is {value}")]
    Diverged {
        /// The step at which the loss became non-finite.
        step: u64,
        /// The loss value.
        value: f32,
    },
}

impl TrainError {
    /// An [`TrainError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TrainError::Io { path: path.into(), source }
    }
}
