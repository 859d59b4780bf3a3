//! Training-step throughput of `tiny` and `small` at 256×128 and 512×256, D = 64 (batch 1, both
//! views, the lidar+photo loss, Adam), on Burn flex.
//!
//! `cargo bench -p stereodnn-train --bench bench_train_step` first prints the per-stage table from
//! `stereodnn_train::bench::train_step_timing` (steps: `STEREODNN_BENCH_STEPS`, default 3), then lets
//! criterion time whole steps. `STEREODNN_BENCH_QUICK=1` runs the table only.

use criterion::{criterion_group, Criterion};
use std::time::{Duration, Instant};
use stereodnn_model::Preset;
use stereodnn_train::bench::train_step_timing;

const CASES: [(Preset, usize, usize); 4] = [
    (Preset::Tiny, 256, 128),
    (Preset::Small, 256, 128),
    (Preset::Tiny, 512, 256),
    (Preset::Small, 512, 256),
];
const MAX_DISP: usize = 64;

fn table() {
    let steps = std::env::var("STEREODNN_BENCH_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
    println!("preset  size      D   steps/s  step_s  forward  loss    backward  optim   peak_RSS_MB");
    for (preset, w, h) in CASES {
        match train_step_timing(preset, MAX_DISP, w, h, steps, "cpu") {
            Ok(t) => println!(
                "{:<7} {:>4}x{:<4} {:>3} {:>8.3} {:>7.3} {:>8.3} {:>7.3} {:>9.3} {:>7.3} {:>11}",
                t.preset,
                w,
                h,
                MAX_DISP,
                t.steps_per_s,
                t.mean.step_s,
                t.mean.forward_s,
                t.mean.loss_s,
                t.mean.backward_s,
                t.mean.optim_s,
                t.peak_rss_bytes
                    .map(|b| format!("{:.0}", b as f64 / 1048576.0))
                    .unwrap_or_else(|| "-".into()),
            ),
            Err(e) => println!("{preset} {w}x{h}: {e}"),
        }
    }
}

fn bench_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10).warm_up_time(Duration::from_millis(1)).measurement_time(Duration::from_secs(1));
    for (preset, w, h) in CASES {
        group.bench_function(format!("{preset}_{w}x{h}_d{MAX_DISP}"), |b| {
            b.iter_custom(|iters| {
                let start = Instant::now();
                let t = train_step_timing(preset, MAX_DISP, w, h, iters as usize, "cpu").expect("bench step");
                let _ = start;
                Duration::from_secs_f64(t.mean.step_s * iters as f64)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_steps);

fn main() {
    table();
    if std::env::var("STEREODNN_BENCH_QUICK").is_err() {
        benches();
        Criterion::default().configure_from_args().final_summary();
    }
}
