//! The training step's own ops on the flex backend: convolutions (3D, transposed 3D, 2D, each
//! optionally followed by ELU), their input, weight and bias gradients, ELU, and the first
//! layer's plane assembly ([`crate::fused`]).
//!
//! Burn's autodiff would compute these with flex's im2col + GEMM and, for the weight gradient,
//! a generic fallback that dominated the training step (docs/PERF_TRAINING.md). Here the forward
//! and input gradients run on the runtime's micro-kernels ([`stereodnn_kernels::ncdhw`]), the
//! weight gradient on [`stereodnn_kernels::wgrad`], as a Burn backend extension with handwritten backward
//! steps. The values are those of the ordinary modules (tests below compare outputs and all three
//! gradients with Burn's own ops). Each op adds its wall time to a counter
//! ([`take_op_times`]) so a step's time can be split by op.
//!
//! Only autodiff flex tensors (training) take these ops. Inference on plain flex, other devices
//! (CUDA) and configurations the kernels do not cover (groups, dilation, non-explicit padding, no
//! bias on a module) fall back to the module's `forward`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::ops::{ConvOptions, ConvTransposeOptions, FloatTensorOps, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, AutodiffBackend, Backend, Flex, TensorMetadata};
use burn::nn::conv::{Conv2d, Conv3d, ConvTranspose3d};
use burn::nn::{PaddingConfig2d, PaddingConfig3d};
use burn::prelude::*;
use burn::tensor::{DType, Shape, TensorData};

use rayon::prelude::*;

use stereodnn_kernels::ncdhw::{self, BatchConv};
use stereodnn_kernels::upsampler_planar;
use stereodnn_kernels::wgrad::{self, ConvGeometry};
use stereodnn_kernels::Isa;

use crate::fused::{self, Assembly, Partials};

/// Convolutions with a fast weight gradient (flex, and autodiff over flex).
#[backend_extension(Flex, Autodiff)]
pub trait TrainConvOps: Backend {
    /// `conv3d(x, weight, bias, options)`, then ELU if `elu`.
    fn train_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<3>,
        elu: bool,
    ) -> FloatTensor<Self>;
    /// `conv_transpose3d(x, weight, bias, options)`, then ELU if `elu`.
    fn train_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
        elu: bool,
    ) -> FloatTensor<Self>;
    /// `conv2d(x, weight, bias, options)`, then ELU if `elu`.
    fn train_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
        elu: bool,
    ) -> FloatTensor<Self>;
    /// [`wgrad::weight_grad`] of two 5-D tensors: `[a, b, kd, kh, kw]`.
    fn conv_weight_grad(
        coarse: FloatTensor<Self>,
        fine: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self>;
    /// A convolution's bias gradient: the sum of the output gradient `[n, c, ..]` over all but
    /// the channel axis.
    fn train_bias_grad(grad: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Input gradient of [`TrainConvOps::train_conv3d`].
    fn train_conv3d_x_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<3>,
    ) -> FloatTensor<Self>;
    /// Input gradient of [`TrainConvOps::train_conv_transpose3d`].
    fn train_conv_transpose3d_x_backward(
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
    ) -> FloatTensor<Self>;
    /// Input gradient of [`TrainConvOps::train_conv2d`].
    fn train_conv2d_x_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self>;
    /// [`fused::assemble_forward`]: own, edge `[B, O, 3, h, w]`, slid `[B, O, 3, h, w+1]`, bias
    /// `[O]` → `[B, O, P, h, w]`.
    fn assemble_planes(
        own: FloatTensor<Self>,
        slid: FloatTensor<Self>,
        edge: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        assembly: Assembly,
    ) -> FloatTensor<Self>;
    /// [`fused::assemble_backward`]: the gradients of own, slid, edge and bias.
    fn assemble_planes_backward(
        grad: FloatTensor<Self>,
        assembly: Assembly,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
    /// ELU (α = 1) in one pass; its backward needs only the output.
    fn train_elu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `grad · ELU'(x)` from the output `y = ELU(x)`: 1 where y > 0, else y + 1 (= eˣ).
    fn elu_backward(output: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn dims5(t: &impl TensorMetadata) -> [usize; 5] {
    let s = t.shape();
    [s[0], s[1], s[2], s[3], s[4]]
}

/// The ops of [`TrainConvOps`] on flex, for [`take_op_times`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Op {
    TrainConv3d,
    TrainConvTranspose3d,
    TrainConv2d,
    TrainConv3dXBackward,
    TrainConvTranspose3dXBackward,
    TrainConv2dXBackward,
    ConvWeightGrad,
    TrainBiasGrad,
    AssemblePlanes,
    AssemblePlanesBackward,
    TrainElu,
    EluBackward,
}

impl Op {
    const ALL: [Op; 12] = [
        Op::TrainConv3d,
        Op::TrainConvTranspose3d,
        Op::TrainConv2d,
        Op::TrainConv3dXBackward,
        Op::TrainConvTranspose3dXBackward,
        Op::TrainConv2dXBackward,
        Op::ConvWeightGrad,
        Op::TrainBiasGrad,
        Op::AssemblePlanes,
        Op::AssemblePlanesBackward,
        Op::TrainElu,
        Op::EluBackward,
    ];
}

const OPS: usize = Op::ALL.len();
static OP_NANOS: [std::sync::atomic::AtomicU64; OPS] = [const { std::sync::atomic::AtomicU64::new(0) }; OPS];
static OP_CALLS: [std::sync::atomic::AtomicU64; OPS] = [const { std::sync::atomic::AtomicU64::new(0) }; OPS];
static OP_FALLBACKS: [std::sync::atomic::AtomicU64; OPS] =
    [const { std::sync::atomic::AtomicU64::new(0) }; OPS];

/// Runs Burn's generic kernel for a call of `op` whose shape our kernels do not cover, counting it:
/// such a call is correct but several times slower, and a run should be able to say so
/// ([`take_op_fallbacks`]).
fn fallback<T>(op: Op, f: impl FnOnce() -> T) -> T {
    OP_FALLBACKS[op as usize].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    f()
}

/// The ops that ran on Burn's generic kernels since the last call (then reset), with their call
/// counts; empty when every call took our kernels.
pub fn take_op_fallbacks() -> Vec<(Op, u64)> {
    use std::sync::atomic::Ordering::Relaxed;
    Op::ALL
        .iter()
        .map(|&op| (op, OP_FALLBACKS[op as usize].swap(0, Relaxed)))
        .filter(|&(_, calls)| calls > 0)
        .collect()
}

/// Runs one op, adding its wall time to the op's counter (two clock reads per op, against the
/// milliseconds an op takes: the counters stay on in training).
fn timed<T>(op: Op, f: impl FnOnce() -> T) -> T {
    let start = std::time::Instant::now();
    let out = f();
    let nanos = u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX);
    OP_NANOS[op as usize].fetch_add(nanos, std::sync::atomic::Ordering::Relaxed);
    OP_CALLS[op as usize].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    out
}

/// Seconds and calls of each flex op of this module since the last call (then reset): where a
/// training step's time goes, against the rest (Burn's own ops and autodiff bookkeeping).
pub fn take_op_times() -> Vec<(Op, f64, u64)> {
    use std::sync::atomic::Ordering::Relaxed;
    Op::ALL
        .iter()
        .map(|&op| {
            (op, OP_NANOS[op as usize].swap(0, Relaxed) as f64 * 1e-9, OP_CALLS[op as usize].swap(0, Relaxed))
        })
        .collect()
}

impl TrainConvOps for Flex {
    fn train_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<3>,
        elu: bool,
    ) -> FloatTensor<Self> {
        timed(Op::TrainConv3d, || {
            let fast = rt_geometry(&options).and_then(|(stride, pad)| {
                let (w, wd) = (contiguous(weight.clone()), dims5(&weight));
                let b = contiguous(bias.clone());
                let layer = BatchConv {
                    weight: w.storage::<f32>(),
                    weight_dims: wd,
                    bias: Some(b.storage::<f32>()),
                    stride_d: stride.0,
                    stride_hw: stride.1,
                    pad_d: pad.0,
                    pad_hw: pad.1,
                    elu,
                };
                rt_conv(x.clone(), dims5(&x), &layer, None)
            });
            fast.unwrap_or_else(|| {
                fallback(Op::TrainConv3d, || elu_if(elu, Self::conv3d(x, weight, Some(bias), options)))
            })
        })
    }

    fn train_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
        elu: bool,
    ) -> FloatTensor<Self> {
        timed(Op::TrainConvTranspose3d, || {
            let fast = is_deconv2x(&options, &weight).then(|| {
                let (w, co) = (contiguous(weight.clone()), weight.shape()[1]);
                let b = contiguous(bias.clone());
                if co == 1 {
                    rt_upsampler(x.clone(), w.storage::<f32>(), b.storage::<f32>()[0], elu)
                } else {
                    rt_deconv(x.clone(), w.storage::<f32>(), co, Some(b.storage::<f32>()), elu)
                }
            });
            fast.flatten().unwrap_or_else(|| {
                fallback(Op::TrainConvTranspose3d, || {
                    elu_if(elu, Self::conv_transpose3d(x, weight, Some(bias), options))
                })
            })
        })
    }

    fn train_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
        elu: bool,
    ) -> FloatTensor<Self> {
        timed(Op::TrainConv2d, || {
            let fast = rt_geometry(&lift(&options)).and_then(|(stride, pad)| {
                let (w, ws) = (contiguous(weight.clone()), weight.shape());
                let b = contiguous(bias.clone());
                let xs = x.shape();
                let xd = [xs[0], xs[1], 1, xs[2], xs[3]];
                let wd = [ws[0], ws[1], 1, ws[2], ws[3]];
                let layer = BatchConv {
                    weight: w.storage::<f32>(),
                    weight_dims: wd,
                    bias: Some(b.storage::<f32>()),
                    stride_d: stride.0,
                    stride_hw: stride.1,
                    pad_d: pad.0,
                    pad_hw: pad.1,
                    elu,
                };
                rt_conv(x.clone(), xd, &layer, Some(4))
            });
            fast.unwrap_or_else(|| {
                fallback(Op::TrainConv2d, || elu_if(elu, Self::conv2d(x, weight, Some(bias), options)))
            })
        })
    }

    fn train_conv3d_x_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<3>,
    ) -> FloatTensor<Self> {
        timed(Op::TrainConv3dXBackward, || {
            let xd = dims5(&x);
            conv_x_grad(xd, &weight, dims5(&weight), &grad, dims5(&grad), &options, None).unwrap_or_else(
                || fallback(Op::TrainConv3dXBackward, || Self::conv3d_x_backward(x, weight, grad, options)),
            )
        })
    }

    fn train_conv_transpose3d_x_backward(
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
    ) -> FloatTensor<Self> {
        timed(Op::TrainConvTranspose3dXBackward, || {
            // The input gradient of the exact-2x transposed convolution is the stride-2 convolution
            // with the same weight tensor read as [out = its c_in][in = its c_out].
            let fast = is_deconv2x(&options, &weight).then(|| {
                let (w, wd) = (contiguous(weight.clone()), dims5(&weight));
                if wd[1] == 1 {
                    return rt_upsampler_x_grad(grad.clone(), w.storage::<f32>(), wd[0]);
                }
                let layer = BatchConv {
                    weight: w.storage::<f32>(),
                    weight_dims: wd,
                    bias: None,
                    stride_d: 2,
                    stride_hw: 2,
                    pad_d: 1,
                    pad_hw: 1,
                    elu: false,
                };
                rt_conv(grad.clone(), dims5(&grad), &layer, None)
            });
            fast.flatten().unwrap_or_else(|| {
                fallback(Op::TrainConvTranspose3dXBackward, || {
                    Self::conv_transpose3d_x_backward(weight, grad, options)
                })
            })
        })
    }

    fn train_conv2d_x_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        timed(Op::TrainConv2dXBackward, || {
            let (xs, ws, gs) = (x.shape(), weight.shape(), grad.shape());
            let xd = [xs[0], xs[1], 1, xs[2], xs[3]];
            let wd = [ws[0], ws[1], 1, ws[2], ws[3]];
            let gd = [gs[0], gs[1], 1, gs[2], gs[3]];
            conv_x_grad(xd, &weight, wd, &grad, gd, &lift(&options), Some(4)).unwrap_or_else(|| {
                fallback(Op::TrainConv2dXBackward, || Self::conv2d_x_backward(x, weight, grad, options))
            })
        })
    }

    fn conv_weight_grad(
        coarse: FloatTensor<Self>,
        fine: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self> {
        timed(Op::ConvWeightGrad, || {
            let (cd, fd) = (dims5(&coarse), dims5(&fine));
            let device = coarse.device();
            let coarse = contiguous(coarse);
            let fine = contiguous(fine);
            let grad = wgrad::weight_grad(coarse.storage::<f32>(), cd, fine.storage::<f32>(), fd, geometry);
            let [k0, k1, k2] = geometry.kernel;
            Self::float_from_data(TensorData::new(grad, [cd[1], fd[1], k0, k1, k2]), &device)
        })
    }

    fn train_bias_grad(grad: FloatTensor<Self>) -> FloatTensor<Self> {
        timed(Op::TrainBiasGrad, || {
            // Burn's default swaps the batch and channel axes first, a full copy of the gradient.
            let (shape, device) = (grad.shape(), grad.device());
            let (n, c) = (shape[0], shape[1]);
            let inner: usize = shape.iter().skip(2).product();
            let grad = contiguous(grad);
            let data = grad.storage::<f32>();
            let parts: Vec<f64> =
                (0..n * c).into_par_iter().map(|i| sum(&data[i * inner..][..inner])).collect();
            let sums: Vec<f32> =
                (0..c).map(|ch| (0..n).map(|b| parts[b * c + ch]).sum::<f64>() as f32).collect();
            Self::float_from_data(TensorData::new(sums, [c]), &device)
        })
    }

    fn assemble_planes(
        own: FloatTensor<Self>,
        slid: FloatTensor<Self>,
        edge: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        assembly: Assembly,
    ) -> FloatTensor<Self> {
        timed(Op::AssemblePlanes, || {
            let [b, o, _, h, w] = dims5(&own);
            let device = own.device();
            let (own, slid, edge, bias) =
                (contiguous(own), contiguous(slid), contiguous(edge), contiguous(bias));
            let out = fused::assemble_forward(
                own.storage::<f32>(),
                slid.storage::<f32>(),
                edge.storage::<f32>(),
                bias.storage::<f32>(),
                [b, o, h, w],
                assembly,
            );
            Self::float_from_data(TensorData::new(out, [b, o, assembly.planes, h, w]), &device)
        })
    }

    fn assemble_planes_backward(
        grad: FloatTensor<Self>,
        assembly: Assembly,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        timed(Op::AssemblePlanesBackward, || {
            let [b, o, _, h, w] = dims5(&grad);
            let device = grad.device();
            let grad = contiguous(grad);
            let (own, slid, edge, bias) =
                fused::assemble_backward(grad.storage::<f32>(), [b, o, h, w], assembly);
            let tensor = |data: Vec<f32>, shape: Vec<usize>| {
                Self::float_from_data(TensorData::new(data, shape), &device)
            };
            (
                tensor(own, vec![b, o, 3, h, w]),
                tensor(slid, vec![b, o, 3, h, w + 1]),
                tensor(edge, vec![b, o, 3, h, w]),
                tensor(bias, vec![o]),
            )
        })
    }

    fn train_elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        timed(Op::TrainElu, || {
            let (shape, device) = (x.shape(), x.device());
            let mut x = contiguous(x);
            // In place when nothing else holds the input (its backward needs only the output).
            if let Some(values) = x.try_storage_mut::<f32>() {
                ncdhw::elu_in_place(Isa::detect(), values);
                return x;
            }
            let out = ncdhw::elu(Isa::detect(), x.storage::<f32>());
            Self::float_from_data(TensorData::new(out, shape), &device)
        })
    }

    fn elu_backward(output: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        timed(Op::EluBackward, || {
            let (shape, device) = (grad.shape(), grad.device());
            let y = contiguous(output);
            let mut g = contiguous(grad);
            // The incoming gradient is consumed here: scale it in place when nothing else holds
            // it (the usual case), rather than write a fresh tensor of the same size. At D = 192
            // a full-size level is 400 MB, and first touching new pages made this pass take 17×
            // its share of D = 64 (docs/PERF_TRAINING.md). Same arithmetic, same bits.
            if let Some(gs) = g.try_storage_mut::<f32>() {
                gs.par_iter_mut()
                    .zip(y.storage::<f32>().par_iter())
                    .with_min_len(1 << 14)
                    .for_each(|(g, &y)| *g = elu_grad(*g, y));
                return g;
            }
            let out: Vec<f32> = y
                .storage::<f32>()
                .par_iter()
                .zip(g.storage::<f32>().par_iter())
                .with_min_len(1 << 14)
                .map(|(&y, &g)| elu_grad(g, y))
                .collect();
            Self::float_from_data(TensorData::new(out, shape), &device)
        })
    }
}

/// The gradient through ELU (α = 1) of `grad`, from the ELU's output `y`: ELU′ is 1 above 0 and
/// `y + 1` (= eˣ) below.
fn elu_grad(grad: f32, y: f32) -> f32 {
    if y > 0.0 {
        grad
    } else {
        grad * (y + 1.0)
    }
}

/// Sum of a slice: 16 f32 lanes over blocks of 4096 values (vectorized), blocks added in f64, in
/// a fixed order.
pub(crate) fn sum(values: &[f32]) -> f64 {
    values
        .chunks(4096)
        .map(|block| {
            let mut lanes = [0.0f32; 16];
            let mut rows = block.chunks_exact(16);
            for row in &mut rows {
                lanes.iter_mut().zip(row).for_each(|(l, &v)| *l += v);
            }
            let tail: f32 = rows.remainder().iter().sum();
            lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + f64::from(tail)
        })
        .sum()
}

fn reshape<B: Backend>(t: FloatTensor<B>, dims: &[usize]) -> FloatTensor<B> {
    B::float_reshape(t, Shape::from(dims.to_vec()))
}

/// The tensor as contiguous f32 storage starting at offset 0.
fn contiguous(t: FloatTensor<Flex>) -> FloatTensor<Flex> {
    let t = if t.dtype() == DType::F32 { t } else { Flex::float_cast(t, burn::tensor::FloatDType::F32) };
    if t.is_contiguous() && t.layout().start_offset() == 0 {
        t
    } else {
        t.to_contiguous()
    }
}

/// A 2D convolution's options as those of a 3D one over a depth of 1.
fn lift(o: &ConvOptions<2>) -> ConvOptions<3> {
    ConvOptions {
        stride: [1, o.stride[0], o.stride[1]],
        padding: [(0, 0), o.padding[0], o.padding[1]],
        dilation: [1, o.dilation[0], o.dilation[1]],
        groups: o.groups,
    }
}

/// `((stride_d, stride_hw), (pad_d, pad_hw))` when the runtime's kernels cover the options: no
/// groups or dilation, symmetric padding, the same stride and padding on h and w.
fn rt_geometry(o: &ConvOptions<3>) -> Option<((usize, usize), (usize, usize))> {
    let p = o.padding;
    let ok = o.groups == 1
        && o.dilation == [1; 3]
        && p.iter().all(|(a, b)| a == b)
        && o.stride[1] == o.stride[2]
        && p[1].0 == p[2].0;
    ok.then_some(((o.stride[0], o.stride[1]), (p[0].0, p[1].0)))
}

/// Whether a transposed convolution is the runtime's exact-2x one (3x3x3, stride 2, padding 1,
/// output padding 1) with enough output channels to fill a vector tile.
fn is_deconv2x(o: &ConvTransposeOptions<3>, weight: &FloatTensor<Flex>) -> bool {
    let ws = weight.shape();
    o.groups == 1
        && o.dilation == [1; 3]
        && o.stride == [2; 3]
        && o.padding == [1; 3]
        && o.padding_out == [1; 3]
        && (ws[2], ws[3], ws[4]) == (3, 3, 3)
        // Vector blocks of output channels, or the one output channel of the upsampler
        // ([`stereodnn_kernels::upsampler_planar`]).
        && (ws[1] >= 8 || ws[1] == 1)
}

/// The kernels' convolution `layer` of a planar flex tensor; `rank = Some(4)` returns
/// `[n, c, h, w]`.
fn rt_conv(
    x: FloatTensor<Flex>,
    xd: [usize; 5],
    layer: &BatchConv,
    rank: Option<usize>,
) -> Option<FloatTensor<Flex>> {
    let device = x.device();
    let x = contiguous(x);
    let (out, od) = ncdhw::conv(Isa::detect(), x.storage::<f32>(), xd, layer).ok()?;
    let shape: Vec<usize> = if rank == Some(4) { vec![od[0], od[1], od[3], od[4]] } else { od.to_vec() };
    Some(Flex::float_from_data(TensorData::new(out, shape), &device))
}

/// The runtime's exact-2x transposed convolution (then ELU if `elu`) of a planar flex tensor.
fn rt_deconv(
    x: FloatTensor<Flex>,
    weight: &[f32],
    co: usize,
    bias: Option<&[f32]>,
    elu: bool,
) -> Option<FloatTensor<Flex>> {
    let (device, xd) = (x.device(), dims5(&x));
    let x = contiguous(x);
    let (out, od) = ncdhw::deconv2x(Isa::detect(), x.storage::<f32>(), xd, weight, co, bias, elu).ok()?;
    Some(Flex::float_from_data(TensorData::new(out, od.to_vec()), &device))
}

/// The upsampler (`ci → 1` exact-2x transposed convolution) of a planar flex tensor, planar
/// throughout ([`stereodnn_kernels::upsampler_planar`]).
fn rt_upsampler(x: FloatTensor<Flex>, weight: &[f32], bias: f32, elu: bool) -> Option<FloatTensor<Flex>> {
    let (device, xd) = (x.device(), dims5(&x));
    let x = contiguous(x);
    let (mut out, od) =
        upsampler_planar::forward(Isa::detect(), x.storage::<f32>(), xd, weight, bias).ok()?;
    if elu {
        ncdhw::elu_in_place(Isa::detect(), &mut out);
    }
    Some(Flex::float_from_data(TensorData::new(out, od.to_vec()), &device))
}

/// The input gradient of [`rt_upsampler`]: `grad` `[n, 1, 2d, 2h, 2w]` → `[n, ci, d, h, w]`.
fn rt_upsampler_x_grad(grad: FloatTensor<Flex>, weight: &[f32], ci: usize) -> Option<FloatTensor<Flex>> {
    let (device, [n, one, d2, h2, w2]) = (grad.device(), dims5(&grad));
    if one != 1 || d2 % 2 + h2 % 2 + w2 % 2 != 0 {
        return None;
    }
    let xd = [n, ci, d2 / 2, h2 / 2, w2 / 2];
    let grad = contiguous(grad);
    let out = upsampler_planar::input_grad(Isa::detect(), grad.storage::<f32>(), xd, weight).ok()?;
    Some(Flex::float_from_data(TensorData::new(out, xd.to_vec()), &device))
}

/// `ELU(t)` where `elu` (the fallback of the fused conv + ELU ops).
fn elu_if(elu: bool, t: FloatTensor<Flex>) -> FloatTensor<Flex> {
    if elu {
        Flex::train_elu(t)
    } else {
        t
    }
}

/// The input gradient of a convolution with the runtime's kernels: for stride 1, the convolution
/// of the output gradient with the flipped, transposed kernel and padding `k - 1 - p`; for the
/// stride-2 3x3x3 padding-1 convolution of an even-sized input, the exact-2x transposed
/// convolution with the same weight tensor. `None` for anything else (or a size mismatch).
fn conv_x_grad(
    xd: [usize; 5],
    weight: &FloatTensor<Flex>,
    wd: [usize; 5],
    grad: &FloatTensor<Flex>,
    gd: [usize; 5],
    options: &ConvOptions<3>,
    rank: Option<usize>,
) -> Option<FloatTensor<Flex>> {
    let ((sd, shw), (pd, phw)) = rt_geometry(options)?;
    let [co, ci, kd, kh, kw] = wd;
    let w = contiguous(weight.clone());
    let w = w.storage::<f32>();
    let out = if (sd, shw) == (1, 1) {
        if kh != kw || pd >= kd || phw >= kh {
            return None;
        }
        let taps = kd * kh * kw;
        let mut flipped = vec![0.0f32; w.len()];
        for o in 0..co {
            for i in 0..ci {
                for t in 0..taps {
                    flipped[(i * co + o) * taps + (taps - 1 - t)] = w[(o * ci + i) * taps + t];
                }
            }
        }
        let layer = BatchConv {
            weight: &flipped,
            weight_dims: [ci, co, kd, kh, kw],
            bias: None,
            stride_d: 1,
            stride_hw: 1,
            pad_d: kd - 1 - pd,
            pad_hw: kh - 1 - phw,
            elu: false,
        };
        rt_conv(grad.clone(), gd, &layer, rank)?
    } else if (sd, shw, pd, phw, kd, kh, kw) == (2, 2, 1, 1, 3, 3, 3)
        && [xd[2], xd[3], xd[4]] == [2 * gd[2], 2 * gd[3], 2 * gd[4]]
        && ci >= 8
    {
        rt_deconv(grad.clone(), w, ci, None, false)?
    } else {
        return None;
    };
    let want: Vec<usize> = if rank == Some(4) { vec![xd[0], xd[1], xd[3], xd[4]] } else { xd.to_vec() };
    (out.shape().to_vec() == want).then_some(out)
}

/// One convolution-like op of [`TrainConvOps`]: its forward and its input and weight gradients
/// from the saved input and weight (the bias gradient, the same for all, and the shared autodiff
/// plumbing are in [`ConvBackward`]).
trait ConvKind<B: TrainConvOps>: Send + Sync + core::fmt::Debug + 'static {
    type Options: Clone + Send + core::fmt::Debug + 'static;
    fn forward(
        x: FloatTensor<B>,
        w: FloatTensor<B>,
        b: FloatTensor<B>,
        o: Self::Options,
        elu: bool,
    ) -> FloatTensor<B>;
    fn x_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: Self::Options) -> FloatTensor<B>;
    fn w_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: &Self::Options) -> FloatTensor<B>;
}

#[derive(Debug)]
struct Conv3dKind;
#[derive(Debug)]
struct Deconv3dKind;
#[derive(Debug)]
struct Conv2dKind;

impl<B: TrainConvOps> ConvKind<B> for Conv3dKind {
    type Options = ConvOptions<3>;
    fn forward(
        x: FloatTensor<B>,
        w: FloatTensor<B>,
        b: FloatTensor<B>,
        o: Self::Options,
        elu: bool,
    ) -> FloatTensor<B> {
        B::train_conv3d(x, w, b, o, elu)
    }
    fn x_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: Self::Options) -> FloatTensor<B> {
        B::train_conv3d_x_backward(x, w, g, o)
    }
    fn w_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: &Self::Options) -> FloatTensor<B> {
        let ws = w.shape();
        let kernel = [ws[2], ws[3], ws[4]];
        let geometry = ConvGeometry { kernel, stride: o.stride, pad: o.padding.map(|(begin, _)| begin) };
        B::conv_weight_grad(g, x, geometry)
    }
}

impl<B: TrainConvOps> ConvKind<B> for Deconv3dKind {
    type Options = ConvTransposeOptions<3>;
    fn forward(
        x: FloatTensor<B>,
        w: FloatTensor<B>,
        b: FloatTensor<B>,
        o: Self::Options,
        elu: bool,
    ) -> FloatTensor<B> {
        B::train_conv_transpose3d(x, w, b, o, elu)
    }
    fn x_grad(_: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: Self::Options) -> FloatTensor<B> {
        B::train_conv_transpose3d_x_backward(w, g, o)
    }
    fn w_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: &Self::Options) -> FloatTensor<B> {
        let ws = w.shape();
        let geometry = ConvGeometry { kernel: [ws[2], ws[3], ws[4]], stride: o.stride, pad: o.padding };
        // The transposed convolution's input is the coarse side.
        B::conv_weight_grad(x, g, geometry)
    }
}

impl<B: TrainConvOps> ConvKind<B> for Conv2dKind {
    type Options = ConvOptions<2>;
    fn forward(
        x: FloatTensor<B>,
        w: FloatTensor<B>,
        b: FloatTensor<B>,
        o: Self::Options,
        elu: bool,
    ) -> FloatTensor<B> {
        B::train_conv2d(x, w, b, o, elu)
    }
    fn x_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: Self::Options) -> FloatTensor<B> {
        B::train_conv2d_x_backward(x, w, g, o)
    }
    fn w_grad(x: FloatTensor<B>, w: FloatTensor<B>, g: FloatTensor<B>, o: &Self::Options) -> FloatTensor<B> {
        let (ws, xs, gs) = (w.shape(), x.shape(), g.shape());
        let geometry = ConvGeometry {
            kernel: [1, ws[2], ws[3]],
            stride: [1, o.stride[0], o.stride[1]],
            pad: [0, o.padding[0].0, o.padding[1].0],
        };
        // A 2D convolution is a 3D one over a depth of 1.
        let coarse = reshape::<B>(g, &[gs[0], gs[1], 1, gs[2], gs[3]]);
        let fine = reshape::<B>(x, &[xs[0], xs[1], 1, xs[2], xs[3]]);
        reshape::<B>(B::conv_weight_grad(coarse, fine, geometry), &[ws[0], ws[1], ws[2], ws[3]])
    }
}

/// The backward step of a [`ConvKind`]: input and weight saved as checkpoints, and the output
/// when an ELU follows (its derivative needs only the output).
#[derive(Debug)]
struct ConvBackward<K>(core::marker::PhantomData<K>);

impl<B: TrainConvOps, K: ConvKind<B>> Backward<B, 3> for ConvBackward<K> {
    type State = (NodeId, NodeId, K::Options, Option<B::FloatTensorPrimitive>);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x_id, w_id, options, elu_out) = ops.state;
        let grad = match elu_out {
            Some(y) => B::elu_backward(y, grad),
            None => grad,
        };
        let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_id);
        let w = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(w_id);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, K::x_grad(x.clone(), w.clone(), grad.clone(), options.clone()));
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, K::w_grad(x, w, grad.clone(), &options));
        }
        if let Some(node) = node_b {
            grads.register::<B>(node.id, B::train_bias_grad(grad));
        }
    }
}

/// A [`ConvKind`] on autodiff tensors: the inner forward, with its backward step registered when
/// any input is tracked.
fn autodiff_conv<B: TrainConvOps, C: CheckpointStrategy, K: ConvKind<B>>(
    x: FloatTensor<Autodiff<B, C>>,
    weight: FloatTensor<Autodiff<B, C>>,
    bias: FloatTensor<Autodiff<B, C>>,
    options: K::Options,
    elu: bool,
) -> FloatTensor<Autodiff<B, C>> {
    let op = ConvBackward::<K>(core::marker::PhantomData);
    let run =
        |o| K::forward(x.primitive().clone(), weight.primitive().clone(), bias.primitive().clone(), o, elu);
    match op.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
        OpsKind::Tracked(mut prep) => {
            let (x_id, w_id) = (prep.checkpoint(&x), prep.checkpoint(&weight));
            let out = run(options.clone());
            prep.finish((x_id, w_id, options, elu.then(|| out.clone())), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(run(options)),
    }
}

impl<B: TrainConvOps, C: CheckpointStrategy> TrainConvOps for Autodiff<B, C> {
    fn train_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<3>,
        elu: bool,
    ) -> FloatTensor<Self> {
        autodiff_conv::<B, C, Conv3dKind>(x, weight, bias, options, elu)
    }

    fn train_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
        elu: bool,
    ) -> FloatTensor<Self> {
        autodiff_conv::<B, C, Deconv3dKind>(x, weight, bias, options, elu)
    }

    fn train_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
        elu: bool,
    ) -> FloatTensor<Self> {
        autodiff_conv::<B, C, Conv2dKind>(x, weight, bias, options, elu)
    }

    fn conv_weight_grad(
        coarse: FloatTensor<Self>,
        fine: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self> {
        // A constant of the graph: only backward passes call this, on the inner backend.
        let out = B::conv_weight_grad(Self::inner(coarse), Self::inner(fine), geometry);
        <Self as AutodiffBackend>::from_inner(out)
    }

    fn train_conv3d_x_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<3>,
    ) -> FloatTensor<Self> {
        let g = B::train_conv3d_x_backward(Self::inner(x), Self::inner(weight), Self::inner(grad), options);
        <Self as AutodiffBackend>::from_inner(g)
    }

    fn train_conv_transpose3d_x_backward(
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
    ) -> FloatTensor<Self> {
        let g = B::train_conv_transpose3d_x_backward(Self::inner(weight), Self::inner(grad), options);
        <Self as AutodiffBackend>::from_inner(g)
    }

    fn train_conv2d_x_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        let g = B::train_conv2d_x_backward(Self::inner(x), Self::inner(weight), Self::inner(grad), options);
        <Self as AutodiffBackend>::from_inner(g)
    }

    fn assemble_planes(
        own: FloatTensor<Self>,
        slid: FloatTensor<Self>,
        edge: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        assembly: Assembly,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct AssembleBackward;

        impl<B: TrainConvOps> Backward<B, 4> for AssembleBackward {
            type State = Assembly;

            fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, _: &mut Checkpointer) {
                let grad = grads.consume::<B>(&ops.node);
                let (own, slid, edge, bias) = B::assemble_planes_backward(grad, ops.state);
                for (parent, g) in ops.parents.into_iter().zip([own, slid, edge, bias]) {
                    if let Some(node) = parent {
                        grads.register::<B>(node.id, g);
                    }
                }
            }
        }

        let run = || {
            B::assemble_planes(
                own.primitive().clone(),
                slid.primitive().clone(),
                edge.primitive().clone(),
                bias.primitive().clone(),
                assembly,
            )
        };
        // Linear in its inputs: the backward needs none of them.
        let prep = AssembleBackward.prepare::<C>([own.node(), slid.node(), edge.node(), bias.node()]);
        match prep.compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(assembly, run()),
            OpsKind::UnTracked(prep) => prep.finish(run()),
        }
    }

    fn train_bias_grad(grad: FloatTensor<Self>) -> FloatTensor<Self> {
        <Self as AutodiffBackend>::from_inner(B::train_bias_grad(Self::inner(grad)))
    }

    fn assemble_planes_backward(
        grad: FloatTensor<Self>,
        assembly: Assembly,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (own, slid, edge, bias) = B::assemble_planes_backward(Self::inner(grad), assembly);
        let lift = <Self as AutodiffBackend>::from_inner;
        (lift(own), lift(slid), lift(edge), lift(bias))
    }

    fn train_elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct EluBackward;

        impl<B: TrainConvOps> Backward<B, 1> for EluBackward {
            type State = B::FloatTensorPrimitive;

            fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
                let [node_x] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                if let Some(node) = node_x {
                    grads.register::<B>(node.id, B::elu_backward(ops.state, grad));
                }
            }
        }

        // Keeping the output (which the next layer keeps anyway) instead of the input and the
        // intermediates of relu + exp − 1 saves both time and activation memory.
        match EluBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = B::train_elu(x.primitive().clone());
                prep.finish(out.clone(), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::train_elu(x.primitive().clone())),
        }
    }

    fn elu_backward(output: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        let out = B::elu_backward(Self::inner(output), Self::inner(grad));
        <Self as AutodiffBackend>::from_inner(out)
    }
}

/// Sets flush-to-zero and denormals-are-zero on this thread and every rayon worker (x86-64; a
/// no-op elsewhere).
///
/// A trained network's activations and gradients underflow into denormal floats (ELU tails,
/// soft-argmax probabilities), which the CPU handles in slow microcode: the same training step took
/// 1.1 s from random weights and 1.7–2.8 s from trained ones. Values below 1.2e-38 do not matter to
/// training, so they are flushed.
pub fn flush_denormals_to_zero() {
    fn set() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: only the FTZ (bit 15) and DAZ (bit 6) bits of this thread's MXCSR change; both
        // are supported by every x86-64 CPU with SSE2/SSE3 and affect only sub-normal results.
        #[allow(deprecated)]
        unsafe {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            _mm_setcsr(_mm_getcsr() | 0x8040);
        }
    }
    set();
    rayon::broadcast(|_| set());
}

/// Sets up this process for training steps: [`keep_freed_memory`] first (it must precede the
/// rayon pool's first allocations), then [`flush_denormals_to_zero`] on every thread.
pub fn prepare_for_training() {
    keep_freed_memory();
    flush_denormals_to_zero();
}

/// Tells glibc's allocator to keep freed memory for reuse instead of returning it to the kernel
/// (Linux with glibc; a no-op elsewhere). Call once, before training.
///
/// A training step allocates and frees tens of activation-sized buffers (67–134 MB at 512×256×64).
/// glibc serves every allocation over 32 MB with a fresh `mmap` and unmaps it on free, so each
/// buffer is page-faulted and zeroed by the kernel again, step after step: a fifth of the step's
/// CPU time in the profile. With `mmap` off, no trimming and one arena, buffers are reused from
/// the heap: tiny at 512×256×64 went from 7.9 to 6.5 s per step, peak memory 1.27 → 1.40 GB.
/// One arena only takes effect for threads that have not allocated yet: call it before the rayon
/// pool starts.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is safe to call at any time.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// Whether the extension serves `device`: flex with autodiff. Inference on plain flex keeps Burn's
/// own ops, so that `--engine burn` and the runtime-versus-Burn benchmark stay what they say.
fn on_flex(device: &Device) -> bool {
    device.is_autodiff() && device.clone().inner() == Device::flex() && !burn_ops_only()
}

/// `STEREODNN_BURN_OPS=1` trains with Burn's own ops only: the reference to compare a run of
/// these kernels against (about 2–4× slower).
fn burn_ops_only() -> bool {
    static FLAG: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *FLAG.get_or_init(|| std::env::var("STEREODNN_BURN_OPS").is_ok_and(|v| v == "1"))
}

fn is_f32<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32
}

/// ELU (α = 1) in one pass on flex; `None` where the extension does not apply.
pub(crate) fn elu<const D: usize>(x: &Tensor<D>) -> Option<Tensor<D>> {
    if !on_flex(&x.device()) || !is_f32(x) {
        return None;
    }
    let out = <burn::backend::Dispatch as TrainConvOps>::train_elu(x.clone().into_dispatch());
    Some(Tensor::from_dispatch(out))
}

/// The plane assembly of the fused first layer in one pass (flex training only; `None` elsewhere).
pub(crate) fn assemble_planes(
    partials: &Partials,
    bias: Option<Tensor<1>>,
    assembly: Assembly,
) -> Option<Tensor<5>> {
    let own = &partials.own;
    if !on_flex(&own.device()) || !is_f32(own) || !is_f32(&partials.slid) || !is_f32(&partials.edge) {
        return None;
    }
    let bias = bias.unwrap_or_else(|| Tensor::zeros([own.dims()[1]], &own.device()));
    let out = <burn::backend::Dispatch as TrainConvOps>::assemble_planes(
        own.clone().into_dispatch(),
        partials.slid.clone().into_dispatch(),
        partials.edge.clone().into_dispatch(),
        bias.into_dispatch(),
        assembly,
    );
    Some(Tensor::from_dispatch(out))
}

/// `elu(t)` where `elu` (the path of the fused ops where the extension does not apply).
fn then_elu<const D: usize>(elu: bool, t: Tensor<D>) -> Tensor<D> {
    if elu {
        crate::layers::elu(t)
    } else {
        t
    }
}

/// `conv.forward(x)`, with the fast weight gradient where it applies.
pub fn conv3d(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    conv3d_then(conv, x, false)
}

/// `elu(conv.forward(x))` as one op where the extension applies (the ELU runs on each output tile,
/// and its gradient is folded into the convolution's backward).
pub fn conv3d_elu(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    conv3d_then(conv, x, true)
}

fn conv3d_then(conv: &Conv3d, x: Tensor<5>, elu: bool) -> Tensor<5> {
    let (Some(bias), PaddingConfig3d::Explicit(pd, ph, pw)) = (&conv.bias, &conv.padding) else {
        return then_elu(elu, conv.forward(x));
    };
    if !on_flex(&x.device()) || !is_f32(&x) || conv.groups != 1 || conv.dilation != [1; 3] {
        return then_elu(elu, conv.forward(x));
    }
    let options = ConvOptions::new(conv.stride, [*pd, *ph, *pw], [1; 3], 1);
    let out = <burn::backend::Dispatch as TrainConvOps>::train_conv3d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
        options,
        elu,
    );
    Tensor::from_dispatch(out)
}

/// `deconv.forward(x)`, with the fast weight gradient where it applies.
pub fn deconv3d(deconv: &ConvTranspose3d, x: Tensor<5>) -> Tensor<5> {
    deconv3d_then(deconv, x, false)
}

/// `elu(deconv.forward(x))` as one op where the extension applies.
pub fn deconv3d_elu(deconv: &ConvTranspose3d, x: Tensor<5>) -> Tensor<5> {
    deconv3d_then(deconv, x, true)
}

fn deconv3d_then(deconv: &ConvTranspose3d, x: Tensor<5>, elu: bool) -> Tensor<5> {
    let Some(bias) = &deconv.bias else { return then_elu(elu, deconv.forward(x)) };
    if !on_flex(&x.device()) || !is_f32(&x) || deconv.groups != 1 || deconv.dilation != [1; 3] {
        return then_elu(elu, deconv.forward(x));
    }
    let options = ConvTransposeOptions::new(deconv.stride, deconv.padding, deconv.padding_out, [1; 3], 1);
    let out = <burn::backend::Dispatch as TrainConvOps>::train_conv_transpose3d(
        x.into_dispatch(),
        deconv.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
        options,
        elu,
    );
    Tensor::from_dispatch(out)
}

/// `conv.forward(x)` of a 2D module, with the fast weight gradient where it applies.
pub fn conv2d_module(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    conv2d_module_then(conv, x, false)
}

/// `elu(conv.forward(x))` of a 2D module as one op where the extension applies.
pub fn conv2d_module_elu(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    conv2d_module_then(conv, x, true)
}

fn conv2d_module_then(conv: &Conv2d, x: Tensor<4>, elu: bool) -> Tensor<4> {
    let (Some(bias), PaddingConfig2d::Explicit(top, left, bottom, right)) = (&conv.bias, &conv.padding)
    else {
        return then_elu(elu, conv.forward(x));
    };
    if top != bottom || left != right || conv.groups != 1 || conv.dilation != [1; 2] {
        return then_elu(elu, conv.forward(x));
    }
    let options = ConvOptions::new(conv.stride, [*top, *left], [1; 2], 1);
    conv2d_then(x, conv.weight.val(), Some(bias.val()), options, elu)
}

/// `burn::tensor::module::conv2d`, with the fast weight gradient where it applies (a missing bias
/// is a zero constant).
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    conv2d_then(x, weight, bias, options, false)
}

fn conv2d_then(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
    elu: bool,
) -> Tensor<4> {
    if !on_flex(&x.device()) || !is_f32(&x) || options.groups != 1 || options.dilation != [1; 2] {
        return then_elu(elu, burn::tensor::module::conv2d(x, weight, bias, options));
    }
    let bias = bias.unwrap_or_else(|| Tensor::zeros([weight.dims()[0]], &x.device()));
    let out = <burn::backend::Dispatch as TrainConvOps>::train_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        options,
        elu,
    );
    Tensor::from_dispatch(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers;
    use burn::module::Param;

    fn random<const D: usize>(dims: [usize; D], seed: u64, device: &Device) -> Tensor<D> {
        let v = stereodnn_kernels::reference::xorshift_values(dims.iter().product(), seed);
        Tensor::from_data(TensorData::new(v, dims), device)
    }

    /// Burn's own ELU: the reference of the fused conv + ELU ops.
    fn burn_elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
        burn::tensor::activation::elu(x, 1.0)
    }

    fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b).abs().max().into_scalar::<f32>()
    }

    /// Output and the gradients of input, weight and bias of `fast` and `reference` agree.
    fn compare<const D: usize, const K: usize>(
        x: Tensor<D>,
        weight: &Param<Tensor<K>>,
        bias: &Param<Tensor<1>>,
        probe_seed: u64,
        fast: impl Fn(Tensor<D>) -> Tensor<D>,
        reference: impl Fn(Tensor<D>) -> Tensor<D>,
    ) {
        let device = x.device();
        let x = x.require_grad();
        let (yf, yr) = (fast(x.clone()), reference(x.clone()));
        assert!(max_diff(yf.clone().detach(), yr.clone().detach()) < 1e-4, "forward");
        let probe = random(yf.dims(), probe_seed, &device.clone().inner());
        let probe = Tensor::<D>::from_data(probe.into_data(), &device);
        let gf = (yf * probe.clone()).sum().backward();
        let gr = (yr * probe).sum().backward();
        let d = |a: Option<Tensor<D>>, b: Option<Tensor<D>>| max_diff(a.expect("grad"), b.expect("grad"));
        assert!(d(x.grad(&gf), x.grad(&gr)) < 1e-3, "input gradient");
        let dw = max_diff(weight.grad(&gf).expect("w grad"), weight.grad(&gr).expect("w grad"));
        assert!(dw < 1e-3, "weight gradient differs by {dw}");
        let db = max_diff(bias.grad(&gf).expect("b grad"), bias.grad(&gr).expect("b grad"));
        assert!(db < 1e-3, "bias gradient differs by {db}");
    }

    #[test]
    fn conv3d_equals_the_module_forward_and_backward() {
        let device = Device::flex().autodiff();
        assert!(on_flex(&device), "the comparison must take the extension path");
        // (c_in, c_out, stride, input): the runtime's kernels for the forward and both input
        // gradients (stride 1: flipped kernel; stride 2 of an even grid with c_in ≥ 8: the 2×
        // transposed kernel), then the fallbacks (odd grid, few channels).
        let cases = [
            (8, 4, 1, [2, 8, 4, 6, 8]),
            (8, 16, 2, [2, 8, 4, 6, 8]),
            (3, 4, 1, [1, 3, 5, 6, 9]),
            (3, 4, 2, [1, 3, 5, 6, 9]),
        ];
        for (ci, co, stride, dims) in cases {
            let conv = layers::conv3d(ci, co, stride, layers::Gain::HE, &device);
            let x = random(dims, 3, &device);
            let b = conv.bias.clone().expect("bias");
            compare(x.clone(), &conv.weight, &b, 4, |x| conv3d(&conv, x), |x| conv.forward(x));
            compare(x, &conv.weight, &b, 4, |x| conv3d_elu(&conv, x), |x| burn_elu(conv.forward(x)));
        }
        // The first two cases do take the runtime's input gradient.
        let flex = Device::flex();
        let primitive = |t: Tensor<5>| Flex::float_from_data(t.into_data(), &Default::default());
        for (ci, co, stride, dims) in &cases[..2] {
            let w = primitive(random([*co, *ci, 3, 3, 3], 1, &flex));
            let g_dims = [dims[0], *co, dims[2] / stride, dims[3] / stride, dims[4] / stride];
            let g = primitive(random(g_dims, 2, &flex));
            let options = ConvOptions::new([*stride; 3], [1; 3], [1; 3], 1);
            assert!(conv_x_grad(*dims, &w, dims5(&w), &g, g_dims, &options, None).is_some());
        }
    }

    #[test]
    fn deconv3d_equals_the_module_forward_and_backward() {
        let device = Device::flex().autodiff();
        // 4 → 8: the runtime's 2× kernel and its stride-2 input gradient; 4 → 1: the planar
        // upsampler kernel and its input gradient; 4 → 3: flex.
        for co in [8, 1, 3] {
            let deconv = layers::deconv3d(4, co, layers::Gain::HE, &device);
            let x = random([2, 4, 2, 3, 4], 5, &device);
            let b = deconv.bias.clone().expect("bias");
            compare(x.clone(), &deconv.weight, &b, 6, |x| deconv3d(&deconv, x), |x| deconv.forward(x));
            let reference = |x| burn_elu(deconv.forward(x));
            compare(x, &deconv.weight, &b, 6, |x| deconv3d_elu(&deconv, x), reference);
        }
    }

    #[test]
    fn shapes_our_kernels_do_not_cover_are_counted_as_fallbacks() {
        // 4 → 3 output channels: too few for the runtime's 2× transposed kernel, so Burn's runs.
        let device = Device::flex().autodiff();
        let deconv = layers::deconv3d(4, 3, layers::Gain::HE, &device);
        let _ = deconv3d(&deconv, random([1, 4, 2, 3, 4], 5, &device));
        let counted = take_op_fallbacks();
        // Other tests of this binary may add to the counters at the same time, never take them.
        assert!(
            counted.iter().any(|&(op, calls)| op == Op::TrainConvTranspose3d && calls >= 1),
            "{counted:?}"
        );
        assert!(counted.iter().all(|&(_, calls)| calls > 0), "{counted:?}");
    }

    #[test]
    fn conv2d_equals_the_module_forward_and_backward() {
        let device = Device::flex().autodiff();
        for (k, stride) in [(3, 1), (5, 2)] {
            let conv = layers::conv2d(3, 5, k, stride, layers::Gain::HE, &device);
            let x = random([2, 3, 11, 14], 7, &device);
            let b = conv.bias.clone().expect("bias");
            compare(x.clone(), &conv.weight, &b, 8, |x| conv2d_module(&conv, x), |x| conv.forward(x));
            compare(x, &conv.weight, &b, 8, |x| conv2d_module_elu(&conv, x), |x| burn_elu(conv.forward(x)));
        }
    }

    #[test]
    fn unpadded_conv2d_without_bias_equals_burn() {
        // The fused first layer's `valid` convolutions: padding 0, no bias (a zero constant).
        let device = Device::flex().autodiff();
        let options = ConvOptions::new([1, 1], [0, 0], [1, 1], 1);
        let x = random([2, 6, 7, 9], 11, &device).require_grad();
        let w = random([12, 6, 3, 3], 12, &device).require_grad();
        let probe = random([2, 12, 5, 7], 13, &device);
        let fast = conv2d(x.clone(), w.clone(), None, options.clone());
        let reference = burn::tensor::module::conv2d(x.clone(), w.clone(), None, options);
        assert!(max_diff(fast.clone().detach(), reference.clone().detach()) < 1e-4);
        let gf = (fast * probe.clone()).sum().backward();
        let gr = (reference * probe).sum().backward();
        assert!(max_diff(x.grad(&gf).expect("x"), x.grad(&gr).expect("x")) < 1e-3);
        assert!(max_diff(w.grad(&gf).expect("w"), w.grad(&gr).expect("w")) < 1e-3);
    }

    #[test]
    fn without_autodiff_the_ops_are_plain_forwards() {
        let device = Device::flex();
        assert!(!on_flex(&device));
        let conv = layers::conv3d(2, 3, 2, layers::Gain::HE, &device);
        let x = random([1, 2, 4, 6, 8], 9, &device);
        assert!(max_diff(conv3d(&conv, x.clone()), conv.forward(x)) < 1e-5);
    }
}
