//! Criterion benches of the kernels against their naive references.
//!
//! Throughput is reported in elements = floating-point operations (2 × multiply-accumulates), so
//! criterion's "Gelem/s" reads as GFLOP/s. The naive references run on small shapes only.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use stereodnn_kernels::conv::{Conv, ConvSpec, Deconv3d, Epilogue};
use stereodnn_kernels::first_layer::FusedConcatConv;
use stereodnn_kernels::winograd::Winograd3d;
use stereodnn_kernels::{reference, Isa, Volume, VolumeShape};

fn values(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            (((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8) as f32 / 16_777_216.0) - 0.5
        })
        .collect()
}

fn bench_first_layer(c: &mut Criterion) {
    let isa = Isa::detect();
    let mut g = c.benchmark_group("first_layer");
    g.sample_size(10);
    // (f, co, planes, h, w): small (naive runs too), then tiny's row of Table 5 (fused only).
    for &(f, co, planes, h, w, naive) in
        &[(32usize, 16usize, 8usize, 12usize, 40usize, true), (32, 16, 24, 84, 260, false)]
    {
        let macs = (planes * h * w * 2 * f * co * 27) as u64;
        g.throughput(Throughput::Elements(2 * macs));
        let fl = values(f * h * w, 1);
        let fr = values(f * h * w, 2);
        let wt = values(co * 2 * f * 27, 3);
        let b = values(co, 4);
        let layer = FusedConcatConv::new(isa, "first", f, co, &wt, &b);
        let vl = Volume::from_planar(&fl, (1, h, w, f), f, 0, 2);
        let vr = Volume::from_planar(&fr, (1, h, w, f), f, 0, 2);
        let mut scratch = layer.alloc_scratch(h, w);
        let mut out =
            Volume::zeros(VolumeShape { d: planes, h, w, c: co, cs: layer.out_cs(), pad_d: 1, pad_hw: 1 });
        let id = format!("{planes}x{h}x{w} {}->{co}", 2 * f);
        g.bench_function(BenchmarkId::new("fused", &id), |bch| {
            bch.iter(|| layer.forward(&vl, &vr, &mut scratch, &mut out).unwrap())
        });
        // The unfused fast path: build the volume, then the fast conv3d.
        let vol = reference::concat_volume(&fl, &fr, (f, h, w), planes, stereodnn_core::View::Left);
        let vv = Volume::from_planar(&vol, (planes, h, w, 2 * f), 2 * f, 1, 1);
        let conv = Conv::new(
            isa,
            ConvSpec {
                name: "first",
                weight: &wt,
                bias: &b,
                co,
                ci: 2 * f,
                kernel: [3, 3, 3],
                stride_d: 1,
                stride_hw: 1,
                pad_d: 1,
                pad_hw: 1,
            },
        );
        let mut out2 = conv.alloc_out(&vv, 1, 1);
        g.bench_function(BenchmarkId::new("volume+conv3d", &id), |bch| {
            bch.iter(|| conv.forward(&vv, &mut out2, Epilogue::ELU).unwrap())
        });
        if naive {
            g.bench_function(BenchmarkId::new("naive", &id), |bch| {
                bch.iter(|| {
                    let vol =
                        reference::concat_volume(&fl, &fr, (f, h, w), planes, stereodnn_core::View::Left);
                    reference::conv3d(&vol, (2 * f, planes, h, w), &wt, co, &b, 1, 1)
                })
            });
        }
    }
    g.finish();
}

fn bench_conv3d(c: &mut Criterion) {
    let isa = Isa::detect();
    let mut g = c.benchmark_group("conv3d");
    g.sample_size(10);
    // (ci, co, d, h, w, stride, naive)
    for &(ci, co, d, h, w, s, naive) in &[
        (32usize, 32usize, 6usize, 10usize, 32usize, 1usize, true),
        (32, 64, 6, 10, 32, 2, true),
        (16, 16, 24, 84, 260, 1, false),
        (32, 32, 24, 84, 260, 1, false),
        (64, 64, 12, 42, 130, 1, false),
        (32, 64, 24, 84, 260, 2, false),
    ] {
        let conv_w = values(co * ci * 27, 5);
        let b = values(co, 6);
        let spec = ConvSpec {
            name: "c",
            weight: &conv_w,
            bias: &b,
            co,
            ci,
            kernel: [3, 3, 3],
            stride_d: s,
            stride_hw: s,
            pad_d: 1,
            pad_hw: 1,
        };
        let conv = Conv::new_direct(isa, spec);
        let x = values(ci * d * h * w, 7);
        let input = Volume::from_planar(&x, (d, h, w, ci), ci, 1, 1);
        let mut out = conv.alloc_out(&input, 1, 1);
        g.throughput(Throughput::Elements(2 * conv.macs(d, h, w)));
        let id = format!("{d}x{h}x{w} {ci}->{co} s{s}");
        g.bench_function(BenchmarkId::new("direct", &id), |bch| {
            bch.iter(|| conv.forward(&input, &mut out, Epilogue::ELU).unwrap())
        });
        if let Some(wino) = Winograd3d::new(isa, spec) {
            g.bench_function(BenchmarkId::new("winograd", &id), |bch| {
                bch.iter(|| wino.forward(&input, &mut out, Epilogue::ELU).unwrap())
            });
        }
        if naive {
            g.bench_function(BenchmarkId::new("naive", &id), |bch| {
                bch.iter(|| reference::conv3d(&x, (ci, d, h, w), &conv_w, co, &b, s, 1))
            });
        }
    }
    g.finish();
}

fn bench_deconv3d(c: &mut Criterion) {
    let isa = Isa::detect();
    let mut g = c.benchmark_group("deconv3d");
    g.sample_size(10);
    for &(ci, co, d, h, w, naive) in &[
        (64usize, 32usize, 3usize, 5usize, 16usize, true),
        (32, 16, 12, 42, 130, false),
        (64, 32, 12, 42, 130, false),
    ] {
        let wt = values(ci * co * 27, 8);
        let b = values(co, 9);
        let dc = Deconv3d::new(isa, "d", (ci, co), &wt, &b);
        let x = values(ci * d * h * w, 10);
        let input = Volume::from_planar(&x, (d, h, w, ci), ci, 1, 1);
        let mut out = dc.alloc_out(&input);
        let skip = dc.alloc_out(&input);
        g.throughput(Throughput::Elements(2 * dc.macs(d, h, w)));
        let id = format!("{d}x{h}x{w} {ci}->{co}");
        g.bench_function(BenchmarkId::new("fast", &id), |bch| {
            bch.iter(|| {
                dc.forward(&input, &mut out, Epilogue { pre_elu: true, residual: Some(&skip) }).unwrap()
            })
        });
        if naive {
            g.bench_function(BenchmarkId::new("naive", &id), |bch| {
                bch.iter(|| reference::deconv3d(&x, (ci, d, h, w), &wt, co, &b))
            });
        }
    }
    // The runtime's level-0 decoder step: one slab of 8 output planes of small at 1025×321×96
    // (input 24×81×257, 64 → 32 channels), the skip added in place.
    let (ci, co, (d, h, w)) = (64, 32, (24, 81, 257));
    let dc = Deconv3d::new(isa, "d", (ci, co), &values(ci * co * 27, 11), &values(co, 12));
    let input = Volume::from_planar(&values(ci * d * h * w, 13), (d, h, w, ci), ci, 1, 1);
    let mut slab =
        Volume::from_planar(&values(co * 8 * 4 * h * w, 14), (8, 2 * h, 2 * w, co), dc.out_cs(), 1, 1);
    g.throughput(Throughput::Elements(2 * dc.macs(4, h, w)));
    g.bench_function(BenchmarkId::new("slab", "8 of 48x162x514 64->32"), |bch| {
        bch.iter(|| dc.forward_planes_skip(&input, &mut slab, 8).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_first_layer, bench_conv3d, bench_deconv3d);
criterion_main!(benches);
