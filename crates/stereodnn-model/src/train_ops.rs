//! Convolutions whose backward pass uses our weight-gradient kernel ([`crate::wgrad`]) on the
//! flex backend.
//!
//! Burn's autodiff computes a convolution's weight gradient with the backend's
//! `conv*_weight_backward`, which flex leaves to a generic fallback that dominated the training
//! step. The ops here are a Burn backend extension: the forward pass and the input gradient are
//! Burn's own (flex `conv3d` / `conv_transpose3d`), only the weight gradient is ours. The values
//! are those of the ordinary modules (tests below compare outputs and all three gradients).
//!
//! On other devices (CUDA) and for configurations the kernel does not cover (groups, dilation,
//! non-explicit padding, no bias on a module) the functions fall back to the module's `forward`.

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

use crate::wgrad::{self, ConvGeometry};

/// Convolutions with a fast weight gradient (flex, and autodiff over flex).
#[backend_extension(Flex, Autodiff)]
pub trait TrainConvOps: Backend {
    /// `conv3d(x, weight, bias, options)`.
    fn train_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<3>,
    ) -> FloatTensor<Self>;
    /// `conv_transpose3d(x, weight, bias, options)`.
    fn train_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
    ) -> FloatTensor<Self>;
    /// `conv2d(x, weight, bias, options)`.
    fn train_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self>;
    /// [`wgrad::weight_grad`] of two 5-D tensors: `[a, b, kd, kh, kw]`.
    fn conv_weight_grad(
        coarse: FloatTensor<Self>,
        fine: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self>;
}

fn dims5(t: &impl TensorMetadata) -> [usize; 5] {
    let s = t.shape();
    [s[0], s[1], s[2], s[3], s[4]]
}

impl TrainConvOps for Flex {
    fn train_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<3>,
    ) -> FloatTensor<Self> {
        Self::conv3d(x, weight, Some(bias), options)
    }

    fn train_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
    ) -> FloatTensor<Self> {
        Self::conv_transpose3d(x, weight, Some(bias), options)
    }

    fn train_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        Self::conv2d(x, weight, Some(bias), options)
    }

    fn conv_weight_grad(
        coarse: FloatTensor<Self>,
        fine: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self> {
        let (cd, fd) = (dims5(&coarse), dims5(&fine));
        let device = coarse.device();
        let coarse = Self::float_into_contiguous_f32(coarse);
        let fine = Self::float_into_contiguous_f32(fine);
        let grad = wgrad::weight_grad(coarse.storage::<f32>(), cd, fine.storage::<f32>(), fd, geometry);
        let [k0, k1, k2] = geometry.kernel;
        Self::float_from_data(TensorData::new(grad, [cd[1], fd[1], k0, k1, k2]), &device)
    }
}

/// Flex helpers.
trait FlexContiguous {
    /// The tensor as contiguous f32 storage starting at offset 0.
    fn float_into_contiguous_f32(t: FloatTensor<Flex>) -> FloatTensor<Flex>;
}

impl FlexContiguous for Flex {
    fn float_into_contiguous_f32(t: FloatTensor<Flex>) -> FloatTensor<Flex> {
        let t = if t.dtype() == DType::F32 { t } else { Flex::float_cast(t, burn::tensor::FloatDType::F32) };
        if t.is_contiguous() && t.layout().start_offset() == 0 {
            t
        } else {
            t.to_contiguous()
        }
    }
}

fn reshape<B: Backend>(t: FloatTensor<B>, dims: &[usize]) -> FloatTensor<B> {
    B::float_reshape(t, Shape::from(dims.to_vec()))
}

impl<B: TrainConvOps, C: CheckpointStrategy> TrainConvOps for Autodiff<B, C> {
    fn train_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<3>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Conv3dBackward;

        impl<B: TrainConvOps> Backward<B, 3> for Conv3dBackward {
            type State = (NodeId, NodeId, NodeId, ConvOptions<3>);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_w, node_b] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (x_id, w_id, b_id, options) = ops.state;
                let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_id);
                let w = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(w_id);
                let b = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(b_id);
                if let Some(node) = node_x {
                    let g = B::conv3d_x_backward(x.clone(), w.clone(), grad.clone(), options.clone());
                    grads.register::<B>(node.id, g);
                }
                if let Some(node) = node_w {
                    let ws = w.shape();
                    let geometry = ConvGeometry {
                        kernel: [ws[2], ws[3], ws[4]],
                        stride: options.stride,
                        pad: options.padding.map(|(begin, _)| begin),
                    };
                    grads.register::<B>(node.id, B::conv_weight_grad(grad.clone(), x.clone(), geometry));
                }
                if let Some(node) = node_b {
                    grads.register::<B>(node.id, B::conv3d_bias_backward(x, b, grad));
                }
            }
        }

        match Conv3dBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state =
                    (prep.checkpoint(&x), prep.checkpoint(&weight), prep.checkpoint(&bias), options.clone());
                let out = B::train_conv3d(
                    x.primitive().clone(),
                    weight.primitive().clone(),
                    bias.primitive().clone(),
                    options,
                );
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::train_conv3d(
                x.primitive().clone(),
                weight.primitive().clone(),
                bias.primitive().clone(),
                options,
            )),
        }
    }

    fn train_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvTransposeOptions<3>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Deconv3dBackward;

        impl<B: TrainConvOps> Backward<B, 3> for Deconv3dBackward {
            type State = (NodeId, NodeId, NodeId, ConvTransposeOptions<3>);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_w, node_b] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (x_id, w_id, b_id, options) = ops.state;
                let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_id);
                let w = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(w_id);
                let b = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(b_id);
                if let Some(node) = node_x {
                    let g = B::conv_transpose3d_x_backward(w.clone(), grad.clone(), options.clone());
                    grads.register::<B>(node.id, g);
                }
                if let Some(node) = node_w {
                    let ws = w.shape();
                    let geometry = ConvGeometry {
                        kernel: [ws[2], ws[3], ws[4]],
                        stride: options.stride,
                        pad: options.padding,
                    };
                    // The transposed convolution's input is the coarse side.
                    grads.register::<B>(node.id, B::conv_weight_grad(x.clone(), grad.clone(), geometry));
                }
                if let Some(node) = node_b {
                    grads.register::<B>(node.id, B::conv_transpose3d_bias_backward(x, b, grad));
                }
            }
        }

        match Deconv3dBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let state =
                    (prep.checkpoint(&x), prep.checkpoint(&weight), prep.checkpoint(&bias), options.clone());
                let out = B::train_conv_transpose3d(
                    x.primitive().clone(),
                    weight.primitive().clone(),
                    bias.primitive().clone(),
                    options,
                );
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::train_conv_transpose3d(
                x.primitive().clone(),
                weight.primitive().clone(),
                bias.primitive().clone(),
                options,
            )),
        }
    }

    fn train_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Conv2dBackward;

        impl<B: TrainConvOps> Backward<B, 3> for Conv2dBackward {
            type State = (NodeId, NodeId, NodeId, ConvOptions<2>);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_w, node_b] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (x_id, w_id, b_id, options) = ops.state;
                let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_id);
                let w = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(w_id);
                let b = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(b_id);
                if let Some(node) = node_x {
                    let g = B::conv2d_x_backward(x.clone(), w.clone(), grad.clone(), options.clone());
                    grads.register::<B>(node.id, g);
                }
                if let Some(node) = node_w {
                    let (ws, xs, gs) = (w.shape(), x.shape(), grad.shape());
                    let geometry = ConvGeometry {
                        kernel: [1, ws[2], ws[3]],
                        stride: [1, options.stride[0], options.stride[1]],
                        pad: [0, options.padding[0].0, options.padding[1].0],
                    };
                    // A 2D convolution is a 3D one over a depth of 1.
                    let coarse = reshape::<B>(grad.clone(), &[gs[0], gs[1], 1, gs[2], gs[3]]);
                    let fine = reshape::<B>(x.clone(), &[xs[0], xs[1], 1, xs[2], xs[3]]);
                    let g = B::conv_weight_grad(coarse, fine, geometry);
                    grads.register::<B>(node.id, reshape::<B>(g, &[ws[0], ws[1], ws[2], ws[3]]));
                }
                if let Some(node) = node_b {
                    grads.register::<B>(node.id, B::conv2d_bias_backward(x, b, grad));
                }
            }
        }

        match Conv2dBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state =
                    (prep.checkpoint(&x), prep.checkpoint(&weight), prep.checkpoint(&bias), options.clone());
                let out = B::train_conv2d(
                    x.primitive().clone(),
                    weight.primitive().clone(),
                    bias.primitive().clone(),
                    options,
                );
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::train_conv2d(
                x.primitive().clone(),
                weight.primitive().clone(),
                bias.primitive().clone(),
                options,
            )),
        }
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
}

/// Whether `device` is flex (with or without autodiff): the backend the extension is built for.
fn on_flex(device: &Device) -> bool {
    device.clone().inner() == Device::flex()
}

fn is_f32<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32
}

/// `conv.forward(x)`, with the fast weight gradient where it applies.
pub fn conv3d(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    let (Some(bias), PaddingConfig3d::Explicit(pd, ph, pw)) = (&conv.bias, &conv.padding) else {
        return conv.forward(x);
    };
    if !on_flex(&x.device()) || !is_f32(&x) || conv.groups != 1 || conv.dilation != [1; 3] {
        return conv.forward(x);
    }
    let options = ConvOptions::new(conv.stride, [*pd, *ph, *pw], [1; 3], 1);
    let out = <burn::backend::Dispatch as TrainConvOps>::train_conv3d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
        options,
    );
    Tensor::from_dispatch(out)
}

/// `deconv.forward(x)`, with the fast weight gradient where it applies.
pub fn deconv3d(deconv: &ConvTranspose3d, x: Tensor<5>) -> Tensor<5> {
    let Some(bias) = &deconv.bias else { return deconv.forward(x) };
    if !on_flex(&x.device()) || !is_f32(&x) || deconv.groups != 1 || deconv.dilation != [1; 3] {
        return deconv.forward(x);
    }
    let options = ConvTransposeOptions::new(deconv.stride, deconv.padding, deconv.padding_out, [1; 3], 1);
    let out = <burn::backend::Dispatch as TrainConvOps>::train_conv_transpose3d(
        x.into_dispatch(),
        deconv.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
        options,
    );
    Tensor::from_dispatch(out)
}

/// `conv.forward(x)` of a 2D module, with the fast weight gradient where it applies.
pub fn conv2d_module(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let (Some(bias), PaddingConfig2d::Explicit(top, left, bottom, right)) = (&conv.bias, &conv.padding)
    else {
        return conv.forward(x);
    };
    if top != bottom || left != right || conv.groups != 1 || conv.dilation != [1; 2] {
        return conv.forward(x);
    }
    let options = ConvOptions::new(conv.stride, [*top, *left], [1; 2], 1);
    conv2d(x, conv.weight.val(), Some(bias.val()), options)
}

/// `burn::tensor::module::conv2d`, with the fast weight gradient where it applies (a missing bias
/// is a zero constant).
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    if !on_flex(&x.device()) || !is_f32(&x) || options.groups != 1 || options.dilation != [1; 2] {
        return burn::tensor::module::conv2d(x, weight, bias, options);
    }
    let bias = bias.unwrap_or_else(|| Tensor::zeros([weight.dims()[0]], &x.device()));
    let out = <burn::backend::Dispatch as TrainConvOps>::train_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        options,
    );
    Tensor::from_dispatch(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers;
    use burn::module::Param;

    fn random<const D: usize>(dims: [usize; D], seed: u64, device: &Device) -> Tensor<D> {
        let n: usize = dims.iter().product();
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let v: Vec<f32> = (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s % 2001) as f32 / 1000.0 - 1.0
            })
            .collect();
        Tensor::from_data(TensorData::new(v, dims), device)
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
        for stride in [1, 2] {
            let conv = layers::conv3d(3, 4, stride, &device);
            let x = random([2, 3, 5, 6, 9], 3, &device);
            let b = conv.bias.clone().expect("bias");
            compare(x, &conv.weight, &b, 4, |x| conv3d(&conv, x), |x| conv.forward(x));
        }
    }

    #[test]
    fn deconv3d_equals_the_module_forward_and_backward() {
        let device = Device::flex().autodiff();
        let deconv = layers::deconv3d(4, 3, &device);
        let x = random([1, 4, 3, 4, 5], 5, &device);
        let b = deconv.bias.clone().expect("bias");
        compare(x, &deconv.weight, &b, 6, |x| deconv3d(&deconv, x), |x| deconv.forward(x));
    }

    #[test]
    fn conv2d_equals_the_module_forward_and_backward() {
        let device = Device::flex().autodiff();
        for (k, stride) in [(3, 1), (5, 2)] {
            let conv = layers::conv2d(3, 5, k, stride, &device);
            let x = random([2, 3, 11, 14], 7, &device);
            let b = conv.bias.clone().expect("bias");
            compare(x, &conv.weight, &b, 8, |x| conv2d_module(&conv, x), |x| conv.forward(x));
        }
    }

    #[test]
    fn without_autodiff_the_ops_are_plain_forwards() {
        let device = Device::flex();
        let conv = layers::conv3d(2, 3, 2, &device);
        let x = random([1, 2, 4, 6, 8], 9, &device);
        assert!(max_diff(conv3d(&conv, x.clone()), conv.forward(x)) < 1e-5);
    }
}
