//! Export of the stereo networks (Smolyanskiy et al. 2018, see `stereodnn-model`) to standard
//! ONNX, opset 17, with static shapes.
//!
//! The graph has inputs `left` and `right` (float32 `[1, 3, H, W]`, RGB in [0, 1]) and output
//! `disparity` (float32 `[1, 1, H, W]`, left disparity in pixels). The padding rules of
//! docs/WEIGHTS.md (edge padding of H and W, extra cost-volume planes, cropping) are inside the
//! graph, so any H and W can be exported. Only standard operators are used: Conv, ConvTranspose,
//! Elu, Add, Concat, Pad, Slice, Unsqueeze, Expand, Gather, Mul, ReduceSum, Reshape, Neg,
//! Softmax, Sigmoid; the peak readout ([`Readout::Peak`], what `stereodnn infer` uses) adds
//! ArgMin, Cast, Sub, Abs, LessOrEqual, ReduceMin, Exp, Where and Div. With
//! `StereoNetConfig::fused_first_layer` (the default) the first 3D conv of a concat volume is
//! computed without building the copied half of the volume (see [`export`]). The protobuf is
//! written with `prost` from messages that mirror `onnx.proto` ([`proto`]).
//!
//! ```no_run
//! use stereodnn_onnx::{export_file, ExportSize, Readout};
//! let summary = export_file(
//!     "tiny.safetensors".as_ref(),
//!     ExportSize { height: 161, width: 513 },
//!     Readout::DEFAULT,
//!     "tiny.onnx".as_ref(),
//! )?;
//! println!("{} nodes, ops {:?}", summary.nodes, summary.op_types);
//! # Ok::<(), stereodnn_onnx::OnnxError>(())
//! ```
//!
//! [`ort`] runs exported graphs in ONNX Runtime through the Python helpers under `scripts/`
//! (used by the equivalence test and the ONNX Runtime timing).
#![deny(missing_docs)]

pub mod bench;
pub mod error;
pub mod export;
mod graph;
pub mod ort;
pub mod proto;
pub mod weights;

pub use error::OnnxError;
pub use export::{
    build_model, export, export_file, export_net, write_model, ExportSize, ExportSummary, INPUT_NAMES,
    IR_VERSION, OPSET, OUTPUT_NAME,
};
pub use stereodnn_core::Readout;
pub use weights::{check_weights, expected_tensors, read_weights_file, WeightTensor, Weights, WeightsFile};
