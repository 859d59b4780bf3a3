//! Training-step throughput (batch 1, both views, the lidar+photo loss, Adam) on Burn flex.
//!
//! `cargo bench -p stereodnn-train --bench bench_train_step` prints the per-stage table of
//! `stereodnn_train::bench::train_step_timing` for `tiny` and `small` at 256×128 and 512×256, D = 64
//! (issue 12's sizes; one warm-up step and `STEREODNN_BENCH_STEPS` timed steps, default 1; pick cases
//! with `STEREODNN_BENCH_CASES=tiny:256x128,small:512x256`), then lets criterion time whole steps of
//! `tiny` at 64×32, D = 16 (a quick regression number; `STEREODNN_BENCH_QUICK=1` skips it).

use criterion::{criterion_group, Criterion};
use std::time::Duration;
use stereodnn_model::Preset;
use stereodnn_train::bench::train_step_timing;

const DEFAULT_CASES: &str = "tiny:256x128,small:256x128,tiny:512x256,small:512x256";
const MAX_DISP: usize = 64;

fn parse_case(s: &str) -> Option<(Preset, usize, usize)> {
    let (preset, size) = s.trim().split_once(':')?;
    let (w, h) = size.split_once('x')?;
    Some((preset.parse().ok()?, w.parse().ok()?, h.parse().ok()?))
}

fn table() {
    let steps = std::env::var("STEREODNN_BENCH_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let cases = std::env::var("STEREODNN_BENCH_CASES").unwrap_or_else(|_| DEFAULT_CASES.to_string());
    println!(
        "preset  size      D   steps/s  step_s  forward  loss    backward  optim   cpu_s/step  peak_RSS_MB"
    );
    for case in cases.split(',') {
        let Some((preset, w, h)) = parse_case(case) else {
            println!("{case}: expected PRESET:WxH");
            continue;
        };
        match train_step_timing(preset, MAX_DISP, w, h, 1, steps, "cpu") {
            Ok(t) => println!(
                "{:<7} {:>4}x{:<4} {:>3} {:>8.4} {:>7.2} {:>8.2} {:>7.3} {:>9.2} {:>7.3} {:>11} {:>12}",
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
                t.cpu_s_per_step.map(|c| format!("{c:.1}")).unwrap_or_else(|| "-".into()),
                t.peak_rss_bytes
                    .map(|b| format!("{:.0}", b as f64 / 1048576.0))
                    .unwrap_or_else(|| "-".into()),
            ),
            Err(e) => println!("{preset} {w}x{h}: {e}"),
        }
    }
}

fn bench_small_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10).warm_up_time(Duration::from_millis(1)).measurement_time(Duration::from_secs(5));
    group.bench_function("tiny_64x32_d16", |b| {
        b.iter_custom(|iters| {
            let t =
                train_step_timing(Preset::Tiny, 16, 64, 32, 1, iters as usize, "cpu").expect("bench step");
            Duration::from_secs_f64(t.mean.step_s * iters as f64)
        })
    });
    group.finish();
}

criterion_group!(benches, bench_small_step);

fn main() {
    table();
    if std::env::var("STEREODNN_BENCH_QUICK").is_err() {
        benches();
        Criterion::default().configure_from_args().final_summary();
    }
}
