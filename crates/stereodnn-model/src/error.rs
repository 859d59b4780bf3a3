//! Errors of the model crate.

use std::path::PathBuf;

/// Everything that can go wrong when configuring a network or reading / writing its weights.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A maximum disparity the network cannot use.
    #[error("{input}: max disparity {max_disp} px must be an even number from 2 to 2048")]
    InvalidMaxDisp {
        /// Where the value came from.
        input: String,
        /// The value given.
        max_disp: usize,
    },
    /// A network whose weights depend on D (ML-argmax) cannot change its maximum disparity.
    #[error("preset {preset} cannot change its max disparity from {current} to {requested}: its aggregator weights depend on D")]
    FixedMaxDisp {
        /// The network's preset.
        preset: String,
        /// The network's D.
        current: usize,
        /// The D asked for.
        requested: usize,
    },
    /// An input image pair the network cannot use.
    #[error("invalid input: {reason}")]
    InvalidInput {
        /// What is wrong.
        reason: String,
    },
    /// A device name that is not known or not compiled in.
    #[error("unknown or unavailable device {name:?}: {reason}")]
    UnknownDevice {
        /// The name given.
        name: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// Reading or writing a weights file failed at the file-system level.
    #[error("cannot {action} weights file {path}: {source}")]
    Io {
        /// "read" or "write".
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Writing a weights file failed.
    #[error("cannot write weights file {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
    /// The file is not a valid safetensors file (truncated, bad header, ...).
    #[error("weights file {path} is not a valid safetensors file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The metadata is missing a key or has an unusable value.
    #[error("weights file {path}: metadata {key:?} {reason}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The metadata key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A tensor the network needs is not in the file.
    #[error("weights file {path} (preset {preset}): missing tensor {name:?}")]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The preset named in the metadata.
        preset: String,
        /// The tensor name.
        name: String,
    },
    /// The file holds a tensor the network does not have (usually another variant).
    #[error("weights file {path} (preset {preset}): unexpected tensor {name:?} (file of another variant?)")]
    UnexpectedTensor {
        /// The file.
        path: PathBuf,
        /// The preset named in the metadata.
        preset: String,
        /// The tensor name.
        name: String,
    },
    /// A tensor has the wrong shape or dtype.
    #[error("weights file {path}: tensor {name:?} has {found}, expected {expected}")]
    TensorMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// What the file holds.
        found: String,
        /// What the network needs.
        expected: String,
    },
    /// A tensor holds NaN or infinite values.
    #[error("weights file {path}: tensor {name:?} holds {count} non-finite values")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// How many values are NaN or infinite.
        count: usize,
    },
    /// Weights files that cannot be averaged together (none given, or of different networks).
    #[error("cannot average weights files: {reason}")]
    Average {
        /// What is wrong, naming the files.
        reason: String,
    },
    /// The file holds another preset than the caller asked for.
    #[error("weights file {path} holds preset {found}, expected {expected}")]
    WrongPreset {
        /// The file.
        path: PathBuf,
        /// The preset the caller asked for.
        expected: String,
        /// The preset named in the metadata.
        found: String,
    },
}

impl From<stereodnn_core::CoreError> for ModelError {
    fn from(e: stereodnn_core::CoreError) -> Self {
        match e {
            stereodnn_core::CoreError::InvalidMaxDisparity { input, max_disp_px } => {
                ModelError::InvalidMaxDisp { input, max_disp: max_disp_px }
            }
            other => ModelError::InvalidInput { reason: other.to_string() },
        }
    }
}
