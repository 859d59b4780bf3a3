//! The numeric kernels of stereodnn, shared by the inference runtime and the training step: no
//! network plan and no training framework here, only layers on buffers.
//!
//! - [`simd`]: the instruction set ([`Isa`], a token only detection hands out) and the
//!   register-blocked micro-kernel every convolution runs on (AVX-512, AVX2 + FMA, portable).
//! - [`volume`]: the activation layout, a zero-padded channels-last [`Volume`].
//! - [`conv`]: direct 2D/3D convolutions, the stride-2 transposed 3D convolution and the
//!   upsampler, with fused bias, ELU and residual add-then-ELU.
//! - [`first_layer`]: the first 3D convolution straight from two feature maps (the 4D concat
//!   volume is never built), and the correlation volume.
//! - [`half_store`]: activations packed to binary16 between the passes that write and read them.
//! - [`soft_argmax()`]: the readout of disparity (and its confidence) from the upsampled cost.
//! - [`ncdhw`]: the convolutions and ELU on planar batches `[n][c][d][h][w]`, and their vector
//!   weight gradient, for the training step's custom ops.
//! - [`upsampler_planar`]: the upsampler (`ci → 1` transposed convolution) and its input gradient
//!   on planar batches, for the training step.
//! - [`wgrad`]: weight gradients of any (transposed) convolution, the vector kernel where it
//!   applies and blocked GEMMs elsewhere.
//! - [`winograd`]: the 3×3×3 and 3×3 stride-1 convolutions by Winograd's minimal filtering,
//!   F(2, 3) along depth and F(4, 3) in the plane: 6× (3D) and 4× (2D) fewer multiplications.
//! - [`reference`](mod@reference): naive, obviously-correct versions (f64 sums) that the tests check each kernel
//!   against, and deterministic test inputs.
#![deny(missing_docs)]

pub mod conv;
pub mod first_layer;
pub mod half_store;
pub mod ncdhw;
pub mod reference;
pub mod simd;
mod soft_argmax;
pub mod upsampler_planar;
pub mod volume;
pub mod wgrad;
pub mod winograd;

#[cfg(test)]
pub(crate) mod testutil;

pub use simd::Isa;
pub use soft_argmax::soft_argmax;
pub use volume::{Volume, VolumeShape};

use thiserror::Error;

/// A kernel called with buffers that do not fit it (a bug in the caller, reported rather than
/// read out of bounds).
#[derive(Debug, Error)]
pub enum KernelError {
    /// The shapes of a layer's inputs and outputs disagree.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which layer / argument.
        what: String,
        /// What it needed.
        expected: String,
        /// What it got.
        got: String,
    },
}
