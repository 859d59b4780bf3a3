//! Throughput of the synthetic generator at 512×256 (the issue asks for ≥ 10 pairs/s on the
//! 2-core build machine). One iteration renders a batch of pairs in parallel with rayon, as
//! `stereodnn synth` does, so the reported time per iteration ÷ pairs gives pairs per second.
//!
//! Run: `cargo bench -p stereodnn-data --bench bench_synth`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rayon::prelude::*;
use stereodnn_data::synth::{generate, SynthConfig};

fn bench_generate(c: &mut Criterion) {
    let cfg = SynthConfig::default(); // 512×256, 2×2 supersampling
    let pairs = 8u64;
    let mut group = c.benchmark_group("synth_512x256");
    group.sample_size(10);
    group.throughput(Throughput::Elements(pairs));
    let mut batch = 0u64;
    group.bench_function("generate_parallel_8_pairs", |b| {
        b.iter(|| {
            batch += 1;
            (0..pairs).into_par_iter().for_each(|i| {
                let s = generate(&cfg, 1, batch * pairs + i).expect("valid config");
                std::hint::black_box(s);
            });
        })
    });
    group.throughput(Throughput::Elements(1));
    group.bench_function("generate_one_pair_one_thread", |b| {
        let mut i = 0u64;
        b.iter(|| {
            i += 1;
            std::hint::black_box(generate(&cfg, 2, i).expect("valid config"))
        })
    });
    group.finish();
}

criterion_group!(benches, bench_generate);
criterion_main!(benches);
