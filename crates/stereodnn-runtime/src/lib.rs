//! Fast pure-Rust CPU inference for the stereo networks of Smolyanskiy et al. (2018).
//!
//! No training framework: the weights come from the safetensors files written by `stereodnn-model`
//! (tensor names, shapes, metadata, padding rules: docs/WEIGHTS.md) and the network runs on
//! hand-written SIMD kernels (AVX-512 or AVX2 chosen at run time, portable fallback), spread over the
//! rayon pool. The left view is computed, or the right view on request ([`Engine::infer_view`],
//! [`Engine::infer_mirrored`]).
//!
//! ```no_run
//! use stereodnn_core::ImageRgb;
//! use stereodnn_runtime::{Engine, Preset};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut engine = Engine::from_file("tiny.safetensors".as_ref(), Some(Preset::Tiny))?;
//! let left = ImageRgb::filled(513, 161, [0.5, 0.5, 0.5])?; // planar RGB in [0, 1]
//! let right = left.clone();
//! let disparity = engine.infer(&left, &right)?; // px, left view, 513 × 161
//! # Ok(()) }
//! ```
//!
//! # Layout
//! Activations are [`Volume`]s (from `stereodnn-kernels`, like every kernel): channels-last `[d][h][w][c]` with a zero border (1 voxel for the
//! 3D volumes, 2 pixels for feature maps) and channels padded to the kernel tile width. A
//! convolution tap is then a pointer offset and every layer is an implicit GEMM (no im2col).
//!
//! # Data flow (one frame, [`Engine::infer`])
//! 1. Both images are copied into padded channels-last buffers (edge replication to multiples of
//!    `2^(S+1)`).
//! 2. Feature towers ([`stereodnn_kernels::conv::Conv`], 2D), for the left and the right image.
//! 3. The first 3D convolution straight from the two feature maps
//!    ([`stereodnn_kernels::first_layer`]): the 4D concat volume is never built. Correlation
//!    presets build their one-channel volume directly, a few planes at a time.
//! 4. 3D encoder-decoder ([`stereodnn_kernels::conv::Conv`], [`stereodnn_kernels::conv::Deconv3d`]
//!    with fused ELU / skip-add-ELU). Its full-size level runs in slabs of a few planes; its skip
//!    (conv_b's output) is kept for the decoder as far as the memory budget allows and the rest
//!    recomputed ([`MemoryPlan`]; [`engine`] docs, "Memory").
//! 5. Upsampler ([`stereodnn_kernels::conv::Upsampler`]) written cropped into the cost, then soft
//!    argmax ([`engine::soft_argmax`], over all planes as the paper and training do, or around the
//!    peak: [`Network::with_readout`]; the same pass gives the window's probability mass, the
//!    confidence that `stereodnn_refine::WeightedMedian::apply_votes` can weigh by) or the
//!    ML-argmax convolutions; disparity cropped to the input size.
//!
//! Every buffer is allocated once per input size and reused ([`Engine`]), buffers that are never
//! live together sharing memory (a liveness-based arena); [`plan_memory`] and
//! [`estimate_peak_bytes`] predict the plan and memory of a request without allocating it.
#![deny(missing_docs)]

mod arena;
pub mod bench;
pub mod engine;
pub mod error;
pub mod net;

#[cfg(test)]
mod tests_net;
#[cfg(test)]
mod tests_stream;
#[cfg(test)]
pub(crate) mod testutil;

pub use engine::{
    estimate_peak_bytes, plan_memory, Engine, MemoryPlan, View, DEFAULT_MEMORY_BUDGET_BYTES, PROCESS_BYTES,
};
pub use error::RuntimeError;
pub use net::{Network, Preset, Readout};
pub use stereodnn_kernels::{Isa, Volume};
