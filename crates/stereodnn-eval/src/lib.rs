//! Evaluation of stereo predictors on datasets, with each benchmark's own metrics.
//!
//! The predictor is any `FnMut(&ImageRgb, &ImageRgb) -> Result<DisparityMap, E>` (the pure-Rust
//! runtime and the Burn model both fit), so this crate does not depend on a network.
//!
//! Data flow of one model ([`evaluate`]):
//! 1. each sample of a [`StereoDataset`] (optionally a split / the first N) is loaded;
//! 2. the pair is resized by [`EvalOptions::scale`] (1 = full size), the predictor runs
//!    (timed alone);
//! 3. the prediction is brought back to the ground truth's resolution as Middlebury's evaldisp
//!    does (nearest pixel, values times the factor: [`to_resolution`]) and, for KITTI, quantised
//!    to the 1/256 px steps of the benchmark's PNG ([`quantize_kitti_png`]) so that the numbers
//!    are those of the submitted files;
//! 4. `stereodnn-metrics` counts the image, and its photometric error (which needs no truth);
//!    the dataset's values are ratios of the summed counts (as the KITTI devkit does), never means
//!    of per-image ratios; without any truth, images are ranked by the photometric error;
//! 5. [`ImageSink`]s see every prediction: [`ImageWriter`] (colour disparity, KITTI error map,
//!    optional raw PFM) and [`KittiSubmission`] (`disp_0/NNNNNN_10.png`).
//!
//! A [`ModelReport`] per model goes into an [`EvalReport`], which prints the dataset's table
//! ([`EvalReport::table`], a row per model) and writes `metrics.json`, a per-image CSV sorted
//! worst first and an index page of the worst ten ([`write_report`]).
//!
//! | protocol | datasets | table |
//! |---|---|---|
//! | [`Protocol::Kitti`] | KITTI 2015 / 2012 | D1-bg / D1-fg / D1-all over noc and all, density, EPE |
//! | [`Protocol::Middlebury`] | Middlebury 2014, MiddEval3 | bad-0.5 / 1 / 2 / 4, invalid, avgerr at gt resolution, per region |
//! | [`Protocol::Dense`] | SceneFlow, synthetic | EPE, bad-1 / 3, D1-all, density, per region |
#![deny(missing_docs)]

mod outputs;
mod report;
mod result;
mod run;
pub mod split;

pub use outputs::{file_stem_for, ImageSink, ImageWriter, KittiSubmission};
pub use report::{model_slugs, scale_label, write_report, EvalReport, Inference, WORST_SHOWN};
pub use result::{ImageResult, ModelReport, Protocol, PHOTOMETRIC_METRIC};
pub use run::{evaluate, quantize_kitti_png, to_resolution, EvalOptions};

use std::path::PathBuf;
pub use stereodnn_data::StereoDataset;

/// Errors of an evaluation; each names the image, file or setting involved.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Loading a sample failed.
    #[error(transparent)]
    Data(#[from] stereodnn_data::DataError),
    /// Reading or writing a file failed.
    #[error(transparent)]
    Io(#[from] stereodnn_io::IoError),
    /// The predictor failed on an image.
    #[error("predicting {image}: {message}")]
    Predict {
        /// The image's name.
        image: String,
        /// The predictor's error, with its causes.
        message: String,
    },
    /// The prediction or the truth of an image cannot be compared.
    #[error("scoring {image}: {source}")]
    Metrics {
        /// The image's name.
        image: String,
        /// What did not match.
        #[source]
        source: stereodnn_metrics::MetricsError,
    },
    /// A folder could not be created or a file written.
    #[error("{path}: {source}")]
    File {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A setting that makes no sense, or a split naming images the dataset lacks.
    #[error("{0}")]
    Config(String),
    /// Encoding the JSON report failed.
    #[error("encoding the JSON report: {0}")]
    Json(#[from] serde_json::Error),
}
