//! Timing whole inferences (what `stereodnn bench` reports for the runtime).

use std::time::Instant;

use stereodnn_core::ImageRgb;

use crate::engine::{estimate_peak_bytes, Engine};
use crate::error::RuntimeError;
use crate::net::{Network, Preset};
use stereodnn_kernels::reference::splitmix_values as splitmix;
use stereodnn_kernels::Isa;

/// Result of [`time_inference`].
#[derive(Clone, Debug)]
pub struct InferenceTiming {
    /// Network preset.
    pub preset: Preset,
    /// Input height (px).
    pub height: usize,
    /// Input width (px).
    pub width: usize,
    /// Maximum disparity D (px).
    pub max_disp: usize,
    /// Timed runs (after warm-up).
    pub repeats: usize,
    /// Median wall time per frame (ms).
    pub median_ms: f64,
    /// Fastest frame (ms).
    pub min_ms: f64,
    /// Multiply-accumulates of the unfused network ([`stereodnn_core::LayerTable::macs`]).
    pub macs: u64,
    /// Effective GFLOP/s: `2 · macs / median time`.
    pub effective_gflops: f64,
    /// Bytes of the engine's workspace.
    pub workspace_bytes: u64,
    /// [`estimate_peak_bytes`] for this request, in the plan the engine ran.
    pub estimated_peak_bytes: u64,
    /// The plan the engine ran ([`crate::MemoryPlan`]).
    pub memory_plan: Option<crate::MemoryPlan>,
    /// Peak resident memory of the process during the timed runs (Linux `VmHWM` after resetting it;
    /// `None` where unavailable). Includes everything else the process holds.
    pub peak_rss_bytes: Option<u64>,
    /// Instruction set of the kernels.
    pub isa: Isa,
    /// Worker threads (rayon pool size).
    pub threads: usize,
}

use stereodnn_core::process::{peak_rss_bytes, reset_peak_rss};

/// Most timed runs a time budget adds up to ([`time_inference_within`]).
pub const MAX_BUDGET_RUNS: usize = 1000;

/// Time `repeats` inferences of `engine` on one pair after `warmup` untimed ones (at least one, which
/// allocates the workspace). Returns the median and the effective GFLOP/s.
pub fn time_inference(
    engine: &mut Engine,
    left: &ImageRgb,
    right: &ImageRgb,
    warmup: usize,
    repeats: usize,
) -> Result<InferenceTiming, RuntimeError> {
    time_inference_within(engine, left, right, warmup, repeats, 0.0)
}

/// [`time_inference`] with at least `repeats` timed runs, and more until `budget_s` seconds have
/// gone by since the first (at most [`MAX_BUDGET_RUNS`] in all, as `scripts/bench_ort.py` counts
/// ONNX Runtime's): the median then covers a window of the machine's time as long as the budget
/// (a few runs of a fast row span a fraction of a second, and on a shared machine such a window
/// can fall in a slow moment).
pub fn time_inference_within(
    engine: &mut Engine,
    left: &ImageRgb,
    right: &ImageRgb,
    warmup: usize,
    repeats: usize,
    budget_s: f64,
) -> Result<InferenceTiming, RuntimeError> {
    if repeats == 0 {
        return Err(RuntimeError::BadSize("repeats must be ≥ 1".into()));
    }
    let mut timer = InferenceTimer::new(engine, left, right, warmup)?;
    timer.time(repeats, budget_s, MAX_BUDGET_RUNS)?;
    timer.finish()
}

/// Timed inferences of one engine on one pair, made in as many calls as the caller likes (to
/// interleave them with another engine's, so that both sample the machine over the same
/// minutes), summarized as one [`InferenceTiming`].
pub struct InferenceTimer<'a> {
    engine: &'a mut Engine,
    left: &'a ImageRgb,
    right: &'a ImageRgb,
    times_ms: Vec<f64>,
}

impl std::fmt::Debug for InferenceTimer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (h, w) = (self.left.height(), self.left.width());
        write!(
            f,
            "InferenceTimer({} at {w}x{h}, {} runs)",
            self.engine.network().preset(),
            self.times_ms.len()
        )
    }
}

impl<'a> InferenceTimer<'a> {
    /// Runs `warmup` untimed inferences (at least one, which allocates the workspace) and starts
    /// the peak-memory reading.
    pub fn new(
        engine: &'a mut Engine,
        left: &'a ImageRgb,
        right: &'a ImageRgb,
        warmup: usize,
    ) -> Result<InferenceTimer<'a>, RuntimeError> {
        reset_peak_rss();
        for _ in 0..warmup.max(1) {
            engine.infer_slice(left, right)?;
        }
        Ok(InferenceTimer { engine, left, right, times_ms: Vec::new() })
    }

    /// At least `min_runs` timed runs, more until `budget_s` seconds have gone by since this
    /// call's first, at most `max_runs` in this call unless `min_runs` asks for more (a caller
    /// alternating with another engine gives each call its share of [`MAX_BUDGET_RUNS`], so a
    /// fast row's first call does not take every run).
    pub fn time(&mut self, min_runs: usize, budget_s: f64, max_runs: usize) -> Result<(), RuntimeError> {
        if !(budget_s >= 0.0 && budget_s.is_finite()) {
            return Err(RuntimeError::BadSize(format!("time budget {budget_s} s: want a finite number ≥ 0")));
        }
        let start = Instant::now();
        let mut runs = 0;
        while runs < max_runs.max(min_runs) && (runs < min_runs || start.elapsed().as_secs_f64() < budget_s) {
            let t = Instant::now();
            self.engine.infer_slice(self.left, self.right)?;
            self.times_ms.push(t.elapsed().as_secs_f64() * 1e3);
            runs += 1;
        }
        Ok(())
    }

    /// The median and fastest run of every call so far, the effective GFLOP/s and the memory.
    pub fn finish(self) -> Result<InferenceTiming, RuntimeError> {
        let InferenceTimer { engine, left, mut times_ms, .. } = self;
        let repeats = times_ms.len();
        if repeats == 0 {
            return Err(RuntimeError::BadSetting("no timed runs to summarize".into()));
        }
        let (height, width) = (left.height(), left.width());
        let peak = peak_rss_bytes();
        times_ms.sort_by(f64::total_cmp);
        let median_ms = if repeats % 2 == 1 {
            times_ms[repeats / 2]
        } else {
            0.5 * (times_ms[repeats / 2 - 1] + times_ms[repeats / 2])
        };
        let net = engine.network();
        let macs = net.macs(height, width);
        Ok(InferenceTiming {
            preset: net.preset(),
            height,
            width,
            max_disp: net.max_disp(),
            repeats,
            median_ms,
            min_ms: times_ms[0],
            macs,
            effective_gflops: 2.0 * macs as f64 / (median_ms * 1e-3) / 1e9,
            workspace_bytes: engine.workspace_bytes() as u64,
            memory_plan: engine.memory_plan(),
            estimated_peak_bytes: match engine.memory_plan() {
                Some(plan) => plan.peak_bytes,
                None => estimate_peak_bytes(net.preset(), net.max_disp(), height, width)?,
            },
            peak_rss_bytes: peak,
            isa: net.isa(),
            threads: rayon::current_num_threads(),
        })
    }
}

/// A network of `preset` with random weights (scaled by fan-in, deterministic in `seed`).
pub fn random_network(preset: Preset, max_disp: usize, seed: u64) -> Result<Network, RuntimeError> {
    let mut n = 0u64;
    Network::from_fn(preset, max_disp, Isa::detect(), |name, shape| {
        n += 1;
        let count: usize = shape.iter().product();
        let fan_in: usize = if shape.len() > 1 { shape[1..].iter().product() } else { 1 };
        let scale = if name.ends_with(".bias") { 0.1 } else { 1.7 / (fan_in as f32).sqrt() };
        splitmix(count, seed.wrapping_mul(1000).wrapping_add(n)).into_iter().map(|x| x * scale).collect()
    })
}

/// A random RGB image in `[0, 1]`.
pub fn random_image(width: usize, height: usize, seed: u64) -> Result<ImageRgb, RuntimeError> {
    let v = splitmix(3 * width * height, seed).into_iter().map(|x| 0.5 + 0.5 * x).collect();
    ImageRgb::from_planar(width, height, v).map_err(|e| RuntimeError::BadSize(e.to_string()))
}

/// [`time_inference`] of a random-weights network on random images (no weights file needed).
pub fn time_random_inference(
    preset: Preset,
    max_disp: usize,
    height: usize,
    width: usize,
    warmup: usize,
    repeats: usize,
) -> Result<InferenceTiming, RuntimeError> {
    let mut engine = Engine::new(random_network(preset, max_disp, 1)?);
    let left = random_image(width, height, 2)?;
    let right = random_image(width, height, 3)?;
    time_inference(&mut engine, &left, &right, warmup, repeats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_reports_sane_numbers() {
        let t = time_random_inference(Preset::Tiny, 8, 16, 24, 1, 3).unwrap();
        assert_eq!(t.repeats, 3);
        assert!(t.median_ms > 0.0 && t.min_ms <= t.median_ms);
        assert!(t.effective_gflops > 0.0);
        assert_eq!(
            t.macs,
            Preset::Tiny.layers(crate::net::MaxDisparity::new(8, "test").unwrap()).macs(16, 24)
        );
        assert!(t.workspace_bytes > 0 && t.workspace_bytes <= t.estimated_peak_bytes);
        assert!(time_random_inference(Preset::Tiny, 8, 16, 24, 0, 0).is_err());
    }

    #[test]
    fn a_time_budget_adds_runs_until_it_is_spent() {
        let mut engine = Engine::new(random_network(Preset::Tiny, 8, 1).unwrap());
        let (left, right) = (random_image(24, 16, 2).unwrap(), random_image(24, 16, 3).unwrap());
        let exact = time_inference_within(&mut engine, &left, &right, 1, 2, 0.0).unwrap();
        assert_eq!(exact.repeats, 2, "no budget: exactly the runs asked for");
        let start = Instant::now();
        let t = time_inference_within(&mut engine, &left, &right, 1, 2, 0.3).unwrap();
        // Each run is well under the budget, so it takes more than the two asked for, and the
        // loop ends only once the budget is spent.
        assert!(t.repeats > 2, "{} runs", t.repeats);
        assert!(start.elapsed().as_secs_f64() >= 0.3);
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            assert!(time_inference_within(&mut engine, &left, &right, 1, 2, bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_timer_sums_its_calls() {
        let mut engine = Engine::new(random_network(Preset::Tiny, 8, 1).unwrap());
        let (left, right) = (random_image(24, 16, 2).unwrap(), random_image(24, 16, 3).unwrap());
        let mut timer = InferenceTimer::new(&mut engine, &left, &right, 1).unwrap();
        timer.time(2, 0.0, MAX_BUDGET_RUNS).unwrap();
        timer.time(3, 0.0, MAX_BUDGET_RUNS).unwrap();
        // A call's cap: the budget would allow many more runs than these two.
        timer.time(1, 0.3, 2).unwrap();
        let t = timer.finish().unwrap();
        assert_eq!(t.repeats, 7);
        assert!(t.min_ms <= t.median_ms);
        let timer = InferenceTimer::new(&mut engine, &left, &right, 1).unwrap();
        assert!(timer.finish().is_err(), "no runs, no timing");
    }
}
