//! Times the primitive ops of one 3D conv layer (forward, input gradient, weight gradient, ELU).
//!
//! `cargo run -p stereodnn-model --example op_time -- [B] [C_IN] [C_OUT] [D] [H] [W]`

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::module::{conv3d, conv_transpose3d};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};
use burn::tensor::Distribution;

fn sync<const D: usize>(t: &Tensor<D>) {
    let _ = t.device().sync();
}

fn time<const D: usize>(name: &str, reps: usize, f: impl Fn() -> Tensor<D>) {
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        let y = f();
        sync(&y);
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!("{name:<40} {best:.4} s");
}

fn first_layer(reps: usize) {
    use stereodnn_model::fused::fused_concat_conv3d_with;
    use stereodnn_model::{FeaturePair, Preset, StereoNetConfig, View};
    let a: Vec<usize> = std::env::args().skip(2).map(|s| s.parse().expect("number")).collect();
    let (h, w, p) =
        (a.first().copied().unwrap_or(64), a.get(1).copied().unwrap_or(128), a.get(2).copied().unwrap_or(32));
    for ad in [false, true] {
        let dev = if ad { Device::flex().autodiff() } else { Device::flex() };
        let net = StereoNetConfig::preset(Preset::Tiny, 2 * p).init(&dev);
        let conv = net.matching.first_conv();
        let grad = |t: Tensor<4>| if ad { t.require_grad() } else { t };
        let l = grad(Tensor::<4>::random([1, 32, h, w], Distribution::Normal(0.0, 1.0), &dev));
        let r = grad(Tensor::<4>::random([1, 32, h, w], Distribution::Normal(0.0, 1.0), &dev));
        let pair = FeaturePair { left: l.clone(), right: r.clone() };
        let run = |new: bool| {
            let y = fused_concat_conv3d_with(&pair, View::Left, conv, p, new);
            if ad {
                let g = y.sum().backward();
                l.grad(&g).unwrap().unsqueeze::<5>()
            } else {
                y
            }
        };
        let tag = if ad { "fwd+bwd" } else { "fwd" };
        time(&format!("first layer, assembly as Burn ops {tag}"), reps, || run(false));
        time(&format!("first layer, assembly kernel {tag}"), reps, || run(true));
    }
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("first") {
        first_layer(3);
        return;
    }
    let a: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().expect("number")).collect();
    let g = |i: usize, d: usize| a.get(i).copied().unwrap_or(d);
    let (b, ci, co, d, h, w) = (g(0, 2), g(1, 16), g(2, 16), g(3, 32), g(4, 64), g(5, 128));
    let reps = g(6, 3);
    let dev = Device::flex();
    let x = Tensor::<5>::random([b, ci, d, h, w], Distribution::Normal(0.0, 1.0), &dev);
    let wt = Tensor::<5>::random([co, ci, 3, 3, 3], Distribution::Normal(0.0, 0.1), &dev);
    let gr = Tensor::<5>::random([b, co, d, h, w], Distribution::Normal(0.0, 1.0), &dev);
    let macs = (b * ci * co * 27 * d * h * w) as f64;
    println!("x [{b},{ci},{d},{h},{w}] -> {co} channels: {:.2} GMAC", macs / 1e9);
    let opt = ConvOptions::new([1; 3], [1; 3], [1; 3], 1);
    time("conv3d forward", reps, || conv3d(x.clone(), wt.clone(), None, opt.clone()));
    let topt = ConvTransposeOptions::new([1; 3], [1; 3], [0; 3], [1; 3], 1);
    {
        let conv = burn::nn::conv::Conv3dConfig::new([ci, co], [3, 3, 3])
            .with_padding(burn::nn::PaddingConfig3d::Explicit(1, 1, 1))
            .init(&dev);
        time("conv3d forward (train_ops, runtime kernel)", reps, || {
            stereodnn_model::train_ops::conv3d(&conv, x.clone())
        });
        let xs = x.clone().into_data().try_into_vec_as::<f32>().expect("f32");
        let ws = conv.weight.val().into_data().try_into_vec_as::<f32>().expect("f32");
        let isa = stereodnn_kernels::Isa::detect();
        let layer = stereodnn_kernels::ncdhw::BatchConv {
            weight: &ws,
            weight_dims: [co, ci, 3, 3, 3],
            bias: None,
            stride_d: 1,
            stride_hw: 1,
            pad_d: 1,
            pad_hw: 1,
            elu: false,
        };
        time("conv3d forward (kernels' ncdhw alone)", reps, || {
            let (o, od) = stereodnn_kernels::ncdhw::conv(isa, &xs, [b, ci, d, h, w], &layer).expect("conv");
            Tensor::<1>::from_data(burn::tensor::TensorData::new(o, [od.iter().product::<usize>()]), &dev)
        });
    }
    time("x grad: conv_transpose3d", reps, || conv_transpose3d(gr.clone(), wt.clone(), None, topt.clone()));
    time("w grad: conv3d(x^T, g^T) (Burn default)", reps, || {
        conv3d(x.clone().swap_dims(0, 1), gr.clone().swap_dims(0, 1), None, opt.clone()).swap_dims(0, 1)
    });
    time("w grad: 27 matmuls", reps, || {
        let xp = x.clone().pad([(1, 1), (1, 1), (1, 1)], burn::tensor::ops::PadMode::Constant(0.0));
        let gm = gr.clone().reshape([b, co, d * h * w]);
        let mut out = Vec::new();
        for kd in 0..3 {
            for kh in 0..3 {
                for kw in 0..3 {
                    let xs = xp.clone().slice([0..b, 0..ci, kd..kd + d, kh..kh + h, kw..kw + w]);
                    let xs = xs.reshape([b, ci, d * h * w]);
                    out.push(gm.clone().matmul(xs.swap_dims(1, 2)).sum_dim(0)); // [1, co, ci]
                }
            }
        }
        Tensor::stack::<4>(out, 3).reshape([co, ci, 3, 3, 3])
    });
    let xs = x.clone().into_data().try_into_vec_as::<f32>().expect("f32");
    let gs = gr.clone().into_data().try_into_vec_as::<f32>().expect("f32");
    let geo = stereodnn_kernels::wgrad::ConvGeometry { kernel: [3; 3], stride: [1; 3], pad: [1; 3] };
    time("w grad: stereodnn_model::wgrad (ours)", reps, || {
        let g = stereodnn_kernels::wgrad::weight_grad(&gs, [b, co, d, h, w], &xs, [b, ci, d, h, w], geo);
        Tensor::<1>::from_data(burn::tensor::TensorData::new(g, [co * ci * 27]), &dev)
    });
    {
        let ad = Device::flex().autodiff();
        let conv = burn::nn::conv::Conv3dConfig::new([ci, co], [3, 3, 3])
            .with_padding(burn::nn::PaddingConfig3d::Explicit(1, 1, 1))
            .init(&ad);
        let xa = Tensor::<5>::from_data(x.clone().into_data(), &ad);
        let ga = Tensor::<5>::from_data(gr.clone().into_data(), &ad);
        for track_x in [false, true] {
            let name = format!("autodiff conv3d fwd+bwd (ours), x grad {track_x}");
            time(&name, reps, || {
                let xin = if track_x { xa.clone().require_grad() } else { xa.clone() };
                let grads = (stereodnn_model::train_ops::conv3d(&conv, xin) * ga.clone()).sum().backward();
                conv.weight.grad(&grads).expect("w grad")
            });
        }
    }
    time("elu (relu + exp(min) - 1)", reps, || stereodnn_model::elu(x.clone()));
    time("burn activation::elu", reps, || burn::tensor::activation::elu(x.clone(), 1.0));
    time("x + x", reps, || x.clone() + x.clone());
    time("x.exp()", reps, || x.clone().exp());
    let ad = Device::flex().autodiff();
    let xa = Tensor::<5>::random([b, ci, d, h, w], Distribution::Normal(0.0, 1.0), &ad).require_grad();
    let ga = Tensor::<5>::random([b, ci, d, h, w], Distribution::Normal(0.0, 1.0), &ad);
    time("elu autodiff fwd+bwd", reps, || {
        let y = stereodnn_model::elu(xa.clone());
        let grads = (y * ga.clone()).sum().backward();
        xa.grad(&grads).unwrap().unsqueeze::<5>()
    });
    type Elu = fn(Tensor<5>) -> Tensor<5>;
    let variants: [(&str, Elu); 3] = [
        ("max_pair(x, expm1(min(x,0)))", |x| x.clone().max_pair(x.clamp_max(0.0).exp().sub_scalar(1.0))),
        ("mask_where(x<0, expm1(min(x,0)))", |x| {
            let e = x.clone().clamp_max(0.0).exp().sub_scalar(1.0);
            x.clone().mask_where(x.lower_elem(0.0), e)
        }),
        ("clamp_min + exp(clamp_max) - 1", |x| {
            x.clone().clamp_min(0.0) + x.clamp_max(0.0).exp().sub_scalar(1.0)
        }),
    ];
    for (name, f) in variants {
        time(&format!("elu {name} fwd+bwd"), reps, || {
            let y = f(xa.clone());
            let grads = (y * ga.clone()).sum().backward();
            xa.grad(&grads).unwrap().unsqueeze::<5>()
        });
    }
    time("mul+sum autodiff fwd+bwd (probe only)", reps, || {
        let grads = (xa.clone() * ga.clone()).sum().backward();
        xa.grad(&grads).unwrap().unsqueeze::<5>()
    });
}
