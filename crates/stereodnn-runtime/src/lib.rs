//! Fast pure-Rust CPU inference for the stereo networks of Smolyanskiy et al. (2018).
//!
//! No training framework: weights come from the safetensors files of `stereodnn-model`
//! (see `docs/WEIGHTS.md`), the network is run with hand-written SIMD kernels.
#![deny(missing_docs)]

pub mod bench;
pub mod conv;
pub mod engine;
pub mod error;
pub mod first_layer;
pub mod net;
pub mod reference;
pub mod simd;
pub mod volume;

#[cfg(test)]
mod tests_net;
#[cfg(test)]
pub(crate) mod testutil;

pub use engine::{estimate_peak_bytes, Engine};
pub use error::RuntimeError;
pub use net::{Network, Preset};
pub use simd::Isa;
pub use volume::Volume;
