//! The runtime's error type.

use thiserror::Error;

/// Everything that can go wrong loading weights or running the network.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// The weights file could not be read.
    #[error("cannot read weights {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The file is not a valid safetensors file.
    #[error("weights {path}: not a safetensors file: {reason}")]
    Format {
        /// File (or `<memory>`).
        path: String,
        /// What the parser said.
        reason: String,
    },
    /// A metadata key is missing or has a value this runtime does not understand.
    #[error("weights metadata {key}: {reason}")]
    Metadata {
        /// The metadata key.
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// The network preset named in the weights is not known.
    #[error(transparent)]
    UnknownPreset(stereodnn_core::CoreError),
    /// The weights are for another preset than the one asked for.
    #[error("weights are for preset {found}, but {expected} was asked for")]
    WrongVariant {
        /// What the caller asked for.
        expected: String,
        /// What the file holds.
        found: String,
    },
    /// A tensor the preset needs is absent.
    #[error("weights: missing tensor {0}")]
    MissingTensor(String),
    /// A tensor has the wrong shape.
    #[error("weights: tensor {name} has shape {got:?}, expected {expected:?}")]
    TensorShape {
        /// Tensor name.
        name: String,
        /// Shape needed.
        expected: Vec<usize>,
        /// Shape found.
        got: Vec<usize>,
    },
    /// A tensor is not f32.
    #[error("weights: tensor {name} has dtype {dtype}, expected F32")]
    TensorDtype {
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// A tensor contains NaN or infinity.
    #[error("weights: tensor {name} contains a non-finite value at index {index}")]
    NonFinite {
        /// Tensor name.
        name: String,
        /// First bad element.
        index: usize,
    },
    /// The input images (or the requested size) cannot be used.
    #[error("bad input size: {0}")]
    BadSize(String),
    /// A setting of a filter is out of its range.
    #[error("{0}")]
    BadSetting(String),
    /// A kernel was called with mismatching volumes (a bug in the caller).
    #[error(transparent)]
    Kernel(#[from] stereodnn_kernels::KernelError),
}

impl From<stereodnn_core::CoreError> for RuntimeError {
    /// A value core refused (a maximum disparity): the request cannot be run.
    fn from(e: stereodnn_core::CoreError) -> Self {
        RuntimeError::BadSize(e.to_string())
    }
}

impl From<stereodnn_core::weights_format::WeightsError> for RuntimeError {
    fn from(e: stereodnn_core::weights_format::WeightsError) -> Self {
        use stereodnn_core::weights_format::WeightsError as W;
        match e {
            W::Format { reason } => RuntimeError::Format { path: "<memory>".into(), reason },
            W::Metadata { key, reason } => RuntimeError::Metadata { key: key.to_string(), reason },
            W::UnknownPreset(e) => RuntimeError::UnknownPreset(e),
            W::InvalidMaxDisparity(e) => RuntimeError::Metadata {
                key: stereodnn_core::weights_format::KEY_MAX_DISP.into(),
                reason: e.to_string(),
            },
            W::MissingTensor { name } => RuntimeError::MissingTensor(name),
            W::TensorDtype { name, dtype } => RuntimeError::TensorDtype { name, dtype },
            W::TensorShape { name, expected, found } => {
                RuntimeError::TensorShape { name, expected, got: found }
            }
            W::NonFinite { name, index, .. } => RuntimeError::NonFinite { name, index },
        }
    }
}
