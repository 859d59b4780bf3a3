//! Errors of the ONNX exporter.

use std::path::PathBuf;

/// Everything that can go wrong when reading weights, building the graph, writing the file or
/// running ONNX Runtime through the helper scripts.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The network configuration cannot be built (bad max disparity, widths, ...).
    #[error("invalid network configuration")]
    Config(#[source] stereodnn_model::ModelError),
    /// The requested input size cannot be exported.
    #[error("invalid input size {height}x{width} (H x W): {reason}")]
    InputSize {
        /// Input height in pixels.
        height: usize,
        /// Input width in pixels.
        width: usize,
        /// What is wrong.
        reason: String,
    },
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The weights file is not a valid safetensors file.
    #[error("weights file {path} is not a valid safetensors file: {reason}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A metadata entry of the weights file is missing or has a bad value.
    #[error("weights file {path}: metadata {key:?}: {reason}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The metadata key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A tensor the network needs is not in the weights.
    #[error("weights {source_name}: missing tensor {name:?} (expected shape {expected:?})")]
    MissingTensor {
        /// File name or other description of the weights.
        source_name: String,
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
    },
    /// The weights hold a tensor the network does not have.
    #[error("weights {source_name}: unexpected tensor {name:?} (not part of preset {preset})")]
    UnexpectedTensor {
        /// File name or other description of the weights.
        source_name: String,
        /// Tensor name.
        name: String,
        /// The preset being exported.
        preset: String,
    },
    /// A tensor has the wrong shape.
    #[error("weights {source_name}: tensor {name:?} has shape {found:?}, expected {expected:?}")]
    TensorShape {
        /// File name or other description of the weights.
        source_name: String,
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is not float32.
    #[error("weights {source_name}: tensor {name:?} has dtype {found}, expected F32")]
    TensorDtype {
        /// File name or other description of the weights.
        source_name: String,
        /// Tensor name.
        name: String,
        /// Dtype in the file.
        found: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("weights {source_name}: tensor {name:?} holds a non-finite value at flat index {index}")]
    NonFinite {
        /// File name or other description of the weights.
        source_name: String,
        /// Tensor name.
        name: String,
        /// First offending element.
        index: usize,
    },
    /// Writing the ONNX file failed.
    #[error("cannot write ONNX model {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: stereodnn_io::IoError,
    },
    /// Setting up or running ONNX Runtime (Python helper scripts) failed.
    #[error("ONNX Runtime helper {what} failed: {reason}")]
    Runtime {
        /// The script or step.
        what: String,
        /// What went wrong (exit status, stderr).
        reason: String,
    },
}
