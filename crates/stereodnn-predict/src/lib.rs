//! From a model to a refined disparity map, whatever runs the network.
//!
//! - [`ModelSource`]: which weights (the embedded default, a bundled model by name, or a file).
//! - [`Refinement`]: what runs after the network (the weighted median over one estimate or pooled
//!   with the mirrored pair's, then plane fits over plain regions).
//! - [`Predictor`]: a loaded network behind the [`DisparityEngine`] trait (the pure-Rust runtime
//!   here; the binary adds the Burn model when built with it), its readout and refinement.
//!
//! ```no_run
//! use stereodnn_core::{ImageRgb, Readout};
//! use stereodnn_predict::{ModelSource, Predictor, Refinement};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let source = ModelSource::resolve(None)?; // the embedded default
//! let mut predictor =
//!     Predictor::runtime(&source, None, Readout::DEFAULT)?.with_refine(Some(Refinement::DEFAULT))?;
//! let left = ImageRgb::filled(320, 240, [0.5, 0.5, 0.5])?;
//! let disparity = predictor.predict(&left, &left.clone())?; // px, left view
//! # let _ = disparity; Ok(()) }
//! ```
#![deny(missing_docs)]

mod error;
mod model;
mod predictor;
mod refinement;

pub use error::PredictError;
pub use model::{EmbeddedModel, ModelSource, EMBEDDED};
pub use predictor::{auto_max_disp, max_disp_for_width, DisparityEngine, Predictor};
pub use refinement::Refinement;
