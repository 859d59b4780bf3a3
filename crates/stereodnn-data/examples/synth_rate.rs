//! Generation rate of the synthetic generator: renders N pairs (default 40) at 512×256 in
//! parallel and prints pairs per second of wall time. Run under `time` to see CPU time too:
//! `time cargo run --release -p stereodnn-data --example synth_rate -- 40`.

use rayon::prelude::*;
use stereodnn_data::synth::{generate, SynthConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: u64 = std::env::args().nth(1).map_or(Ok(40), |s| s.parse())?;
    let cfg = SynthConfig::default();
    let start = std::time::Instant::now();
    (0..n).into_par_iter().try_for_each(|i| generate(&cfg, 1, i).map(|_| ()))?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{n} pairs of {}×{} in {secs:.2} s: {:.1} pairs/s on {} threads",
        cfg.width,
        cfg.height,
        n as f64 / secs,
        rayon::current_num_threads()
    );
    Ok(())
}
