use stereodnn_runtime::bench::{time_random_inference, TABLE5_ROWS};
fn main() {
    let only: Option<String> = std::env::args().nth(1);
    for (i, &(p, h, w, d)) in TABLE5_ROWS.iter().enumerate() {
        if let Some(o) = &only {
            if *o != i.to_string() {
                continue;
            }
        }
        let reps = if h > 200 { 3 } else { 5 };
        let t = time_random_inference(p, d, h, w, 1, reps).unwrap();
        println!("{p} {w}x{h}x{d}: median {:.1} ms (min {:.1}), {:.1} GFLOP/s eff, macs {:.1} G, ws {:.0} MB, est {:.0} MB, rss {:.0} MB",
            t.median_ms, t.min_ms, t.effective_gflops, t.macs as f64 / 1e9, t.workspace_bytes as f64 / 1e6, t.estimated_peak_bytes as f64 / 1e6,
            t.peak_rss_bytes.unwrap_or(0) as f64 / 1e6);
    }
}
