//! The ONNX graph of a stereo network (left disparity), following docs/WEIGHTS.md exactly.
//!
//! ```text
//! left, right [1,3,H,W] ─Concat(batch)→ [2,3,H,W] ─Pad(edge)→ [2,3,Hp,Wp]
//!   ─feature tower (Conv, Elu, Add)→ [2,F,h,w] ─Slice→ f_L, f_R [1,F,h,w]
//!   ─slid right features: f_R zero-padded on the left by P−1 columns, P Slices, Concat on the
//!      plane axis → [1,F,P,h,w]
//!   ─cost volume + first 3D conv:
//!      concat, fused (default, `config.fused_first_layer`): the copied half f_L is the same on
//!        every plane, so its part of the 3×3×3 conv is three 2D Convs (depth-summed kernels for
//!        the first, inner and last plane) Gathered to the P planes, plus a 3D Conv of the slid
//!        half only (F instead of 2F channels) → [1,w_0,P,h,w]; same result, half the MACs;
//!      concat, unfused: Concat(Expand(f_L), slid) → [1,2F,P,h,w], 3D Conv;
//!      correlation: ReduceSum_c(f_L · slid) → [1,1,P,h,w], 3D Conv
//!   ─matching (3D Conv, ConvTranspose, Elu, Add) ─upsampler ConvTranspose→ [1,1,2P,Hp,Wp]
//!   ─Reshape, Slice planes 0..D−1→ cost [1,D,Hp,Wp]
//!   ─aggregator: soft argmax (Neg, Softmax, Mul, ReduceSum) or ML-argmax (Conv, Elu, Sigmoid, Mul)
//!   ─Slice (crop)→ disparity [1,1,H,W]
//! ```

use std::collections::BTreeSet;
use std::path::Path;

use prost::Message;
use stereodnn_core::network::{Activation, CostVolumeKind, Layer, LayerKind, LayerTable};
use stereodnn_core::Readout;
use stereodnn_model::{AggregatorKind, StereoNet, StereoNetConfig};

use crate::error::OnnxError;
use crate::graph::{value_info, Attr, GraphBuilder};
use crate::proto::{ModelProto, OperatorSetIdProto, StringStringEntryProto};
use crate::weights::{check_weights, read_weights_file, Weights};

/// ONNX operator set the graph is written for.
pub const OPSET: i64 = 17;
/// IR version matching [`OPSET`] (ONNX 1.12).
pub const IR_VERSION: i64 = 8;
/// Names of the graph inputs (float32 `[1, 3, H, W]`, RGB in [0, 1]).
pub const INPUT_NAMES: [&str; 2] = ["left", "right"];
/// Name of the graph output (float32 `[1, 1, H, W]`, left disparity in pixels).
pub const OUTPUT_NAME: &str = "disparity";

/// Static input size of an exported graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExportSize {
    /// Image height H in pixels.
    pub height: usize,
    /// Image width W in pixels.
    pub width: usize,
}

/// What an export produced.
#[derive(Clone, Debug)]
pub struct ExportSummary {
    /// The network structure that was exported.
    pub config: StereoNetConfig,
    /// Input size.
    pub size: ExportSize,
    /// Padded size `(Hp, Wp)` inside the graph.
    pub padded: (usize, usize),
    /// Half-resolution disparity planes P of the cost volume.
    pub volume_planes: usize,
    /// Number of nodes.
    pub nodes: usize,
    /// Operator types used, sorted.
    pub op_types: Vec<String>,
    /// Number of float parameters (weights + biases).
    pub parameters: usize,
    /// Size of the encoded model in bytes.
    pub bytes: usize,
}

/// Builds the graph for `config` with `weights` (checked first) at a static input size.
pub fn build_model(
    config: &StereoNetConfig,
    weights: &Weights,
    size: ExportSize,
    readout: Readout,
) -> Result<ModelProto, OnnxError> {
    let table = config.layer_table().map_err(OnnxError::Config)?;
    check_weights(config, weights, "in memory")?;
    let ExportSize { height, width } = size;
    if height == 0 || width == 0 {
        return Err(OnnxError::InputSize {
            height,
            width,
            reason: "height and width must be positive".into(),
        });
    }
    if height > 1 << 16 || width > 1 << 16 {
        return Err(OnnxError::InputSize { height, width, reason: "larger than 65536 pixels".into() });
    }
    let max_disp_px = table.max_disp.px();
    let mut net =
        NetBuilder { g: GraphBuilder::default(), weights, added: BTreeSet::new(), readout, max_disp_px };
    let disparity = net.network(config, &table, size);
    let mut g = net.g;
    if !g.rename_last_output(&disparity, OUTPUT_NAME) {
        // Unreachable with the builder above (the crop or the aggregator is always last), kept
        // so that a future change cannot silently produce a graph without its output.
        g.node("Identity", &[&disparity], vec![], OUTPUT_NAME);
    }
    let image_doc = "RGB, float32 in [0, 1] (8-bit value / 255), planar [1, 3, H, W], rectified";
    let inputs = INPUT_NAMES
        .iter()
        .map(|n| value_info(n, &[1, 3, height, width], &format!("{n} image: {image_doc}")))
        .collect();
    let outputs = vec![value_info(
        OUTPUT_NAME,
        &[1, 1, height, width],
        "left disparity in pixels: left pixel x matches right pixel x - d",
    )];
    let graph = g.finish(&format!("stereodnn_{}", config.preset), inputs, outputs);
    let meta = [
        ("stereodnn.preset", config.preset.to_string()),
        ("stereodnn.max_disp", config.max_disp.to_string()),
        ("stereodnn.input", "rgb01".to_string()),
        ("stereodnn.height", height.to_string()),
        ("stereodnn.width", width.to_string()),
        ("stereodnn.readout", readout_label(config, readout)),
    ];
    Ok(ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto { domain: Some(String::new()), version: Some(OPSET) }],
        producer_name: Some("stereodnn".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        domain: None,
        model_version: Some(1),
        doc_string: Some(format!(
            "stereodnn {} network (Smolyanskiy et al. 2018), max disparity {} px, input {}x{} (HxW)",
            config.preset, config.max_disp, height, width
        )),
        graph: Some(graph),
        metadata_props: meta
            .into_iter()
            .map(|(k, v)| StringStringEntryProto { key: Some(k.into()), value: Some(v) })
            .collect(),
    })
}

/// Encodes `model` and writes it atomically to `path`; returns the number of bytes.
pub fn write_model(model: &ModelProto, path: &Path) -> Result<usize, OnnxError> {
    let bytes = model.encode_to_vec();
    stereodnn_io::atomic::write_atomic(path, &bytes)
        .map_err(|source| OnnxError::Write { path: path.to_path_buf(), source })?;
    Ok(bytes.len())
}

/// The `stereodnn.readout` metadata: `full`, `peak:R` or, for ML-argmax, `none`.
fn readout_label(config: &StereoNetConfig, readout: Readout) -> String {
    match (config.aggregator, readout) {
        (AggregatorKind::MlArgmax, _) => "none".into(),
        (_, Readout::Full) => "full".into(),
        (_, Readout::Peak { radius_px }) => format!("peak:{radius_px}"),
    }
}

/// Exports `config` with `weights` to `out` at a static input size, soft-argmax networks with
/// `readout`.
pub fn export(
    config: &StereoNetConfig,
    weights: &Weights,
    size: ExportSize,
    readout: Readout,
    out: &Path,
) -> Result<ExportSummary, OnnxError> {
    let model = build_model(config, weights, size, readout)?;
    let bytes = write_model(&model, out)?;
    Ok(summarize(config, weights, size, &model, bytes))
}

/// Exports a Burn network (its configuration and current parameters) to `out`.
pub fn export_net(
    net: &StereoNet,
    size: ExportSize,
    readout: Readout,
    out: &Path,
) -> Result<ExportSummary, OnnxError> {
    export(net.config(), &Weights::from_net(net), size, readout, out)
}

/// Reads a weights file (preset and max disparity from its metadata) and exports it to `out`.
pub fn export_file(
    weights_path: &Path,
    size: ExportSize,
    readout: Readout,
    out: &Path,
) -> Result<ExportSummary, OnnxError> {
    let file = read_weights_file(weights_path)?;
    export(&file.config, &file.weights, size, readout, out)
}

fn summarize(
    config: &StereoNetConfig,
    weights: &Weights,
    size: ExportSize,
    model: &ModelProto,
    bytes: usize,
) -> ExportSummary {
    let nodes = model.graph.as_ref().map_or(&[][..], |g| &g.node[..]);
    let op_types: BTreeSet<String> = nodes.iter().filter_map(|n| n.op_type.clone()).collect();
    ExportSummary {
        config: config.clone(),
        size,
        padded: config.padded_size(size.height, size.width),
        volume_planes: config.volume_planes(),
        nodes: nodes.len(),
        op_types: op_types.into_iter().collect(),
        parameters: weights.tensors.values().map(|t| t.values.len()).sum(),
        bytes,
    }
}

/// Graph builder with access to the weights; each layer's tensors become initializers named as
/// in the weights file (`features.conv1.weight`, ...).
struct NetBuilder<'a> {
    g: GraphBuilder,
    weights: &'a Weights,
    added: BTreeSet<String>,
    readout: Readout,
    /// D, the scale of the ML-argmax's sigmoid.
    max_disp_px: usize,
}

impl NetBuilder<'_> {
    fn param(&mut self, name: String) -> String {
        if self.added.insert(name.clone()) {
            // `check_weights` ran before building: every name used here is present.
            if let Some(t) = self.weights.tensors.get(&name) {
                self.g.f32_const(&name, &t.shape, &t.values);
            }
        }
        name
    }

    /// Convolution `name` of table row `layer` (Conv, or ConvTranspose that doubles every axis),
    /// then the row's activation.
    fn conv(&mut self, x: &str, name: &str, layer: &Layer) -> String {
        let y = self.conv_linear(x, name, layer);
        self.activation(&y, layer.activation)
    }

    /// [`NetBuilder::conv`] without the activation.
    fn conv_linear(&mut self, x: &str, name: &str, layer: &Layer) -> String {
        let w = self.param(format!("{name}.weight"));
        let b = self.param(format!("{name}.bias"));
        let spatial =
            if layer.kind == LayerKind::Conv2d || layer.kind == LayerKind::ResidualBlock { 2 } else { 3 };
        let (k, stride, pad) = (layer.kernel as i64, layer.stride as i64, layer.padding as i64);
        let mut attrs = vec![
            ("kernel_shape", Attr::Ints(vec![k; spatial])),
            ("strides", Attr::Ints(vec![stride; spatial])),
            ("pads", Attr::Ints(vec![pad; 2 * spatial])),
        ];
        if layer.kind == LayerKind::ConvTranspose3d {
            // Output padding stride − 1 makes the output exactly `stride` times the input.
            attrs.push(("output_padding", Attr::Ints(vec![stride - 1; spatial])));
        }
        attrs.push(("dilations", Attr::Ints(vec![1; spatial])));
        attrs.push(("group", Attr::Int(1)));
        if layer.kind == LayerKind::ConvTranspose3d {
            self.g.node("ConvTranspose", &[x, &w, &b], attrs, "deconv")
        } else {
            self.g.node("Conv", &[x, &w, &b], attrs, "conv")
        }
    }

    fn activation(&mut self, x: &str, activation: Activation) -> String {
        match activation {
            Activation::Identity => x.to_string(),
            Activation::Elu => self.g.elu(x),
            Activation::ScaledSigmoid => {
                let sig = self.g.node("Sigmoid", &[x], vec![], "sigmoid");
                let scale = self.g.f32_const("aggregator.max_disp_px", &[1], &[self.max_disp_px as f32]);
                self.g.node("Mul", &[&sig, &scale], vec![], "disparity_px")
            }
        }
    }

    /// The whole network; returns the name of the disparity value `[1, 1, H, W]`.
    fn network(&mut self, config: &StereoNetConfig, table: &LayerTable, size: ExportSize) -> String {
        let (height, width) = (size.height, size.width);
        let (hp, wp) = config.padded_size(height, width);
        let (h, w) = (hp / 2, wp / 2);
        let planes = config.volume_planes();
        let d = config.max_disp;

        // Both images through the shared tower as one batch of 2.
        let mut x = self.g.node("Concat", &["left", "right"], vec![("axis", Attr::Int(0))], "images"); // [2,3,H,W]
        if (hp, wp) != (height, width) {
            let pads =
                self.g.i64_const("pads", &[0, 0, 0, 0, 0, 0, (hp - height) as i64, (wp - width) as i64]);
            x = self.g.node("Pad", &[&x, &pads], vec![("mode", Attr::Str("edge"))], "padded");
            // [2,3,Hp,Wp]
        }
        x = self.features(table, &x); // [2,F,h,w]
        let f_left = self.g.slice(&x, &[0], &[1], &[0], "f_left"); // [1,F,h,w]
        let f_right = self.g.slice(&x, &[1], &[2], &[0], "f_right"); // [1,F,h,w]

        let stack = self.slid_planes(&f_right, planes, w); // [1,F,P,h,w]
        let first_layer = table.first_conv3d();
        let kind = table.cost_volume_kind();
        let first = if kind == CostVolumeKind::Concat && config.fused_first_layer {
            self.fused_first_conv(&f_left, &stack, &first_layer.name, planes, (h, w))
        // [1,w_0,P,h,w]
        } else {
            let volume = self.cost_volume(kind, &f_left, &stack, planes, h, w);
            self.conv(&volume, &first_layer.name, first_layer) // [1,w_0,P,h,w]
        };
        let cost = self.matching(table, &first); // [1,1,2P,Hp,Wp]
        let shape = self.g.i64_const("shape", &[1, (2 * planes) as i64, hp as i64, wp as i64]);
        let mut cost = self.g.node("Reshape", &[&cost, &shape], vec![], "cost"); // [1,2P,Hp,Wp]
        if 2 * planes > d {
            cost = self.g.slice(&cost, &[0], &[d as i64], &[1], "cost_d"); // [1,D,Hp,Wp]
        }
        let disparity = self.aggregator(table, &cost); // [1,1,Hp,Wp]
        if (hp, wp) != (height, width) {
            self.g.slice(&disparity, &[0, 0], &[height as i64, width as i64], &[2, 3], "disparity_crop")
        } else {
            disparity
        }
    }

    /// # Shapes
    /// - x: `[2, 3, Hp, Wp]` → `[2, F, Hp/2, Wp/2]`
    fn features(&mut self, table: &LayerTable, x: &str) -> String {
        let mut x = x.to_string();
        for layer in table.feature_layers() {
            x = match layer.conv_names().as_slice() {
                [a, b] => {
                    // A residual block: conv_a with ELU, conv_b, plus the block's input.
                    let y = self.conv_linear(&x, a, layer);
                    let y = self.g.elu(&y);
                    let y = self.conv_linear(&y, b, layer);
                    let sum = self.g.node("Add", &[&y, &x], vec![], "residual");
                    self.activation(&sum, layer.activation)
                }
                _ => self.conv(&x, &layer.name, layer),
            };
        }
        x
    }

    /// The right features slid for every plane: plane j holds `f_R(x − j)`, 0 where x < j.
    ///
    /// # Shapes
    /// - f_right: `[1, F, h, w]` → `[1, F, P, h, w]`
    fn slid_planes(&mut self, f_right: &str, planes: usize, w: usize) -> String {
        let axis2 = self.g.i64_const("axes", &[2]);
        let right5 = self.g.node("Unsqueeze", &[f_right, &axis2], vec![], "f_right5"); // [1,F,1,h,w]
                                                                                       // Zero columns on the left: column P−1+x of `padded` is f_R(x); columns < P−1 are 0.
        let padded = if planes > 1 {
            let pads = self.g.i64_const("pads", &[0, 0, 0, 0, (planes - 1) as i64, 0, 0, 0, 0, 0]);
            self.g.node("Pad", &[&right5, &pads], vec![("mode", Attr::Str("constant"))], "f_right_pad")
        } else {
            right5
        }; // [1,F,1,h,w+P−1]
        let slid: Vec<String> = (0..planes)
            .map(|j| {
                let start = (planes - 1 - j) as i64;
                self.g.slice(&padded, &[start], &[start + w as i64], &[4], "f_right_shift")
                // [1,F,1,h,w]
            })
            .collect();
        let slid_refs: Vec<&str> = slid.iter().map(String::as_str).collect();
        self.g.node("Concat", &slid_refs, vec![("axis", Attr::Int(2))], "f_right_planes")
        // [1,F,P,h,w]
    }

    /// Left-view volume: plane j pairs `f_L(x)` with `stack` plane j = `f_R(x − j)`.
    ///
    /// # Shapes
    /// - f_left: `[1, F, h, w]`, stack: `[1, F, P, h, w]` → `[1, 2F, P, h, w]` (concat) or
    ///   `[1, 1, P, h, w]` (correlation)
    fn cost_volume(
        &mut self,
        kind: CostVolumeKind,
        f_left: &str,
        stack: &str,
        planes: usize,
        h: usize,
        w: usize,
    ) -> String {
        let axis2 = self.g.i64_const("axes", &[2]);
        let left5 = self.g.node("Unsqueeze", &[f_left, &axis2], vec![], "f_left5"); // [1,F,1,h,w]
        match kind {
            CostVolumeKind::Concat => {
                let shape = self.g.i64_const(
                    "shape",
                    &[1, stereodnn_core::FEATURES as i64, planes as i64, h as i64, w as i64],
                );
                let own = self.g.node("Expand", &[&left5, &shape], vec![], "f_left_planes"); // [1,F,P,h,w]
                self.g.node("Concat", &[&own, stack], vec![("axis", Attr::Int(1))], "volume")
                // [1,2F,P,h,w]
            }
            CostVolumeKind::Correlation => {
                let prod = self.g.node("Mul", &[&left5, stack], vec![], "corr_prod"); // [1,F,P,h,w]
                let axis1 = self.g.i64_const("axes", &[1]);
                self.g.node("ReduceSum", &[&prod, &axis1], vec![("keepdims", Attr::Int(1))], "volume")
                // [1,1,P,h,w]
            }
        }
    }

    /// First 3D conv + ELU of a concat volume without building the volume (same result).
    ///
    /// The copied half `f_L` is the same on every plane, so its 3×3×3 conv is a 2D conv with the
    /// kernel summed over depth, except on the first and last planes where the zero padding of
    /// the plane axis drops one depth tap: three 2D convs (kernels W_L[1]+W_L[2],
    /// W_L[0]+W_L[1]+W_L[2], W_L[0]+W_L[1]) gathered to the P planes. The slid half keeps its
    /// 3D conv, with F instead of 2F input channels.
    ///
    /// # Shapes
    /// - f_left: `[1, F, h, w]`, stack: `[1, F, P, h, w]` → `[1, w_0, P, h, w]`
    fn fused_first_conv(
        &mut self,
        f_left: &str,
        stack: &str,
        layer: &str,
        planes: usize,
        hw: (usize, usize),
    ) -> String {
        let f = stereodnn_core::FEATURES;
        let (weight, bias) = match (
            self.weights.tensors.get(&format!("{layer}.weight")),
            self.weights.tensors.get(&format!("{layer}.bias")),
        ) {
            (Some(w), Some(b)) => (w.clone(), b.clone()),
            // `check_weights` ran before building; unreachable for checked weights.
            _ => return stack.to_string(),
        };
        let o = weight.shape[0];
        let at =
            |oc: usize, c: usize, kd: usize, k: usize| weight.values[((oc * 2 * f + c) * 3 + kd) * 9 + k];
        // Depth taps of the copied half per piece: first plane, inner planes, last plane.
        let pieces: Vec<Vec<usize>> =
            if planes == 1 { vec![vec![1]] } else { vec![vec![1, 2], vec![0, 1, 2], vec![0, 1]] };
        let n = pieces.len();
        let mut w_left = Vec::with_capacity(o * n * f * 9); // [O·n, F, 3, 3], row oc·n + piece
        let mut b_left = Vec::with_capacity(o * n);
        for oc in 0..o {
            for taps in &pieces {
                for c in 0..f {
                    for k in 0..9 {
                        w_left.push(taps.iter().map(|&kd| at(oc, c, kd, k)).sum::<f32>());
                    }
                }
                b_left.push(bias.values[oc]);
            }
        }
        let mut w_right = Vec::with_capacity(o * f * 27); // [O, F, 3, 3, 3]
        for oc in 0..o {
            for c in f..2 * f {
                let start = (oc * 2 * f + c) * 27;
                w_right.extend_from_slice(&weight.values[start..start + 27]);
            }
        }
        let wl = self.g.f32_const(&format!("{layer}.weight.fused_left"), &[o * n, f, 3, 3], &w_left);
        let bl = self.g.f32_const(&format!("{layer}.bias.fused_left"), &[o * n], &b_left);
        let wr = self.g.f32_const(&format!("{layer}.weight.fused_right"), &[o, f, 3, 3, 3], &w_right);

        let conv2 = vec![
            ("kernel_shape", Attr::Ints(vec![3; 2])),
            ("strides", Attr::Ints(vec![1; 2])),
            ("pads", Attr::Ints(vec![1; 4])),
        ];
        let own = self.g.node("Conv", &[f_left, &wl, &bl], conv2, "fused_left"); // [1,O·n,h,w]
        let shape = self.g.i64_const("shape", &[1, o as i64, n as i64, hw.0 as i64, hw.1 as i64]);
        let own = self.g.node("Reshape", &[&own, &shape], vec![], "fused_left5"); // [1,O,n,h,w]
        let index: Vec<i64> = (0..planes)
            .map(|j| {
                if n == 1 || j == 0 {
                    0
                } else if j + 1 == planes {
                    2
                } else {
                    1
                }
            })
            .collect();
        let index = self.g.i64_const("plane_pieces", &index);
        let own = self.g.node("Gather", &[&own, &index], vec![("axis", Attr::Int(2))], "fused_left_planes"); // [1,O,P,h,w]
        let conv3 = vec![
            ("kernel_shape", Attr::Ints(vec![3; 3])),
            ("strides", Attr::Ints(vec![1; 3])),
            ("pads", Attr::Ints(vec![1; 6])),
        ];
        let slid = self.g.node("Conv", &[stack, &wr], conv3, "fused_right"); // [1,O,P,h,w]
        let sum = self.g.node("Add", &[&slid, &own], vec![], "fused_first");
        self.g.elu(&sum)
    }

    /// 3D encoder-decoder and upsampler.
    ///
    /// # Shapes
    /// - first: output of the first 3D conv + ELU (`down.0.conv_a`, or `mid.conv_a` without
    ///   stages), `[1, w_0, P, h, w]` → cost `[1, 1, 2P, 2h, 2w]`
    fn matching(&mut self, table: &LayerTable, first: &str) -> String {
        let first_layer = &table.first_conv3d().name;
        let sources: BTreeSet<&str> =
            table.matching_layers().filter_map(|l| l.skip.as_ref()).map(|s| s.from.as_str()).collect();
        let mut outputs: std::collections::BTreeMap<&str, String> = Default::default();
        let mut x = first.to_string();
        for layer in table.matching_layers() {
            if &layer.name != first_layer {
                x = self.conv(&x, &layer.name, layer); // [1,w,P/2^s,h/2^s,w/2^s]
            }
            if let Some(skip) = &layer.skip {
                let from = outputs.get(skip.from.as_str()).cloned().unwrap_or_default();
                let sum = self.g.node("Add", &[&x, &from], vec![], "skip_add");
                x = self.activation(&sum, skip.activation);
            }
            if sources.contains(layer.name.as_str()) {
                outputs.insert(&layer.name, x.clone());
            }
        }
        let u = &table.upsampler;
        self.conv(&x, &u.name, u)
    }

    /// # Shapes
    /// - cost: `[1, D, Hp, Wp]` → disparity_px `[1, 1, Hp, Wp]`
    fn aggregator(&mut self, table: &LayerTable, cost: &str) -> String {
        let d = table.max_disp.px();
        match table.aggregator.as_slice() {
            [soft] if soft.kind == LayerKind::SoftArgmax => {
                let values: Vec<f32> = (0..d).map(|k| k as f32).collect();
                let disp_values = self.g.f32_const("aggregator.disparity_values_px", &[1, d, 1, 1], &values);
                let axis1 = self.g.i64_const("axes", &[1]);
                let keep = || vec![("keepdims", Attr::Int(1))];
                let Readout::Peak { radius_px } = self.readout else {
                    let neg = self.g.node("Neg", &[cost], vec![], "neg_cost");
                    let prob = self.g.node("Softmax", &[&neg], vec![("axis", Attr::Int(1))], "prob"); // [1,D,Hp,Wp]
                    let weighted = self.g.node("Mul", &[&prob, &disp_values], vec![], "weighted");
                    return self.g.node("ReduceSum", &[&weighted, &axis1], keep(), "disparity_px");
                };
                // The peak readout: e^(c_k − c_d) over |d − k| ≤ r, k the first least-cost plane
                // (ArgMin's default), renormalized. Opset 17's ReduceMin takes its axes as an
                // attribute.
                let mut arg = keep();
                arg.push(("axis", Attr::Int(1)));
                let peak = self.g.node("ArgMin", &[cost], arg, "peak_index"); // [1,1,Hp,Wp] int64
                let peak = self.g.node("Cast", &[&peak], vec![("to", Attr::Int(1))], "peak_px"); // float
                let offset = self.g.node("Sub", &[&disp_values, &peak], vec![], "peak_offset"); // [1,D,Hp,Wp]
                let distance = self.g.node("Abs", &[&offset], vec![], "peak_distance");
                let radius = self.g.f32_const("aggregator.peak_radius_px", &[1], &[radius_px as f32]);
                let inside = self.g.node("LessOrEqual", &[&distance, &radius], vec![], "in_window");
                let mut min = keep();
                min.push(("axes", Attr::Ints(vec![1])));
                let least = self.g.node("ReduceMin", &[cost], min, "least_cost"); // [1,1,Hp,Wp]
                let shifted = self.g.node("Sub", &[&least, cost], vec![], "shifted_cost"); // ≤ 0
                let e = self.g.node("Exp", &[&shifted], vec![], "peak_weight");
                let zero = self.g.f32_const("aggregator.zero", &[1], &[0.0]);
                let w = self.g.node("Where", &[&inside, &e, &zero], vec![], "window_weight");
                let weighted = self.g.node("Mul", &[&w, &disp_values], vec![], "weighted");
                let num = self.g.node("ReduceSum", &[&weighted, &axis1], keep(), "weighted_sum");
                let den = self.g.node("ReduceSum", &[&w, &axis1], keep(), "weight_sum");
                self.g.node("Div", &[&num, &den], vec![], "disparity_px")
            }
            // The ML-argmax: convs [1,D,Hp,Wp] … [1,1,Hp,Wp], the last one's D · sigmoid.
            convs => convs.iter().fold(cost.to_string(), |x, layer| self.conv(&x, &layer.name, layer)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::{expected_tensors, WeightTensor};
    use stereodnn_model::Preset;

    fn weights(config: &StereoNetConfig) -> Weights {
        let tensors = expected_tensors(config)
            .into_iter()
            .map(|(name, shape)| {
                let n = shape.iter().product();
                (name, WeightTensor { shape, values: (0..n).map(|i| (i % 7) as f32 * 0.01).collect() })
            })
            .collect();
        Weights { tensors }
    }

    #[test]
    fn every_preset_builds_with_standard_ops_and_round_trips() {
        let standard: BTreeSet<&str> = [
            "Add",
            "Concat",
            "Conv",
            "ConvTranspose",
            "Elu",
            "Expand",
            "Gather",
            "Mul",
            "Neg",
            "Pad",
            "ReduceSum",
            "Reshape",
            "Sigmoid",
            "Slice",
            "Softmax",
            "Unsqueeze",
        ]
        .into();
        let configs = Preset::ALL.into_iter().flat_map(|p| {
            [true, false].map(|fused| StereoNetConfig::preset(p, 12).with_fused_first_layer(fused))
        });
        for config in configs {
            let preset = config.preset;
            let w = weights(&config);
            let model =
                build_model(&config, &w, ExportSize { height: 30, width: 45 }, Readout::Full).unwrap();
            let bytes = model.encode_to_vec();
            let back = ModelProto::decode(&bytes[..]).unwrap();
            assert_eq!(back, model, "{preset}");
            let graph = back.graph.unwrap();
            // Every parameter is an initializer, plus the soft-argmax disparity values.
            // The fused first conv stores its kernels split (`<name>.fused_left` / `.fused_right`).
            let inits: BTreeSet<&str> = graph.initializer.iter().filter_map(|t| t.name.as_deref()).collect();
            for name in w.tensors.keys() {
                let fused = format!("{name}.fused_left");
                assert!(
                    inits.contains(name.as_str()) || inits.contains(fused.as_str()),
                    "{preset}: {name} not in graph"
                );
            }
            // Topological order: each node's inputs are graph inputs, initializers or earlier outputs.
            let mut known: BTreeSet<String> = inits.iter().map(|s| s.to_string()).collect();
            known.extend(INPUT_NAMES.iter().map(|s| s.to_string()));
            for node in &graph.node {
                let op = node.op_type.as_deref().unwrap();
                assert!(standard.contains(op), "{preset}: non-standard op {op}");
                for i in &node.input {
                    assert!(known.contains(i), "{preset}: {op} reads {i} before it exists");
                }
                known.extend(node.output.iter().cloned());
            }
            assert_eq!(graph.node.last().unwrap().output, vec![OUTPUT_NAME.to_string()]);
            assert!(known.contains(OUTPUT_NAME));
        }
    }

    #[test]
    fn volume_has_one_slice_per_plane_and_sizes_need_no_pad() {
        let config = StereoNetConfig::preset(Preset::Tiny, 10); // P = 8 planes (5 padded to 4k)
        let w = weights(&config);
        let model = build_model(&config, &w, ExportSize { height: 16, width: 24 }, Readout::Full).unwrap();
        let graph = model.graph.unwrap();
        let count = |op: &str| graph.node.iter().filter(|n| n.op_type.as_deref() == Some(op)).count();
        // 8 plane shifts + 2 feature halves + the cost planes (16 > 10); no crop at a multiple of 8.
        assert_eq!(count("Slice"), 8 + 2 + 1);
        // Only the volume's zero padding: 16 x 24 needs no image padding.
        assert_eq!(count("Pad"), 1);
        let err = build_model(&config, &w, ExportSize { height: 0, width: 24 }, Readout::Full).unwrap_err();
        assert!(matches!(err, OnnxError::InputSize { .. }), "{err}");
        let mut bad = w.clone();
        bad.tensors.remove("features.conv1.bias");
        assert!(build_model(&config, &bad, ExportSize { height: 16, width: 24 }, Readout::Full).is_err());
    }
}
