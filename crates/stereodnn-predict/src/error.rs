//! The predictor's error type.

use std::path::PathBuf;
use thiserror::Error;

/// Everything that can go wrong choosing, loading or running a model.
#[derive(Debug, Error)]
pub enum PredictError {
    /// No model was named and this build bundles none.
    #[error("this build has no embedded default model; pass --model FILE.safetensors")]
    NoDefaultModel,
    /// The name is neither a bundled model nor an existing file.
    #[error("--model {spec}: neither a bundled model ({bundled}) nor an existing weights file")]
    UnknownModel {
        /// What was asked for.
        spec: String,
        /// The bundled names, comma-separated (or "none in this build").
        bundled: String,
    },
    /// The weights file could not be read.
    #[error("reading model {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The weights are not a network this build can run.
    #[error("loading model {label}: {reason}")]
    Invalid {
        /// The model's label.
        label: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The runtime refused the weights.
    #[error("loading model {label}")]
    Load {
        /// The model's label.
        label: String,
        /// Cause.
        #[source]
        source: stereodnn_runtime::RuntimeError,
    },
    /// The maximum disparity asked for does not suit the model.
    #[error("model {label} at --max-disp {max_disp_px}")]
    MaxDisparity {
        /// The model's label.
        label: String,
        /// What was asked for.
        max_disp_px: usize,
        /// Cause.
        #[source]
        source: stereodnn_runtime::RuntimeError,
    },
    /// A refinement pools the mirrored pair's estimate, which a left-only network cannot give.
    #[error(
        "model {label} is a {preset} network, trained for the left view only: it gives no estimate \
         from the mirrored pair (--refine mirror-median); use --refine median (the default)"
    )]
    NoRightView {
        /// The model's label.
        label: String,
        /// Its preset.
        preset: stereodnn_core::Preset,
    },
    /// Running the runtime network failed.
    #[error(transparent)]
    Runtime(#[from] stereodnn_runtime::RuntimeError),
    /// The refinement refused its settings or the maps it was given.
    #[error(transparent)]
    Refine(#[from] stereodnn_refine::RefineError),
    /// Another engine (the Burn model, in the binary) failed.
    #[error(transparent)]
    Engine(Box<dyn std::error::Error + Send + Sync>),
}
