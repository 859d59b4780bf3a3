//! Times ONNX Runtime on the paper's Table 5 rows (random weights) and prints a table.
//!
//! `cargo run --release -p stereodnn-onnx --example bench_ort -- [DIR] [ROW...]`
//! DIR (default `runs/onnx`) keeps the exported models; ROW are indices 0..3 of
//! [`stereodnn_onnx::bench::TABLE5`] (default: all). Uses 2 intra-op threads; one warm-up run,
//! then at least 3 timed runs (2 for the 1025 x 321 rows).

use std::path::PathBuf;

use stereodnn_onnx::bench::{time_row, TABLE5};
use stereodnn_onnx::ort::ensure_python;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().unwrap_or_else(|| "runs/onnx".into()));
    let rows: Vec<usize> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    let rows = if rows.is_empty() { (0..TABLE5.len()).collect() } else { rows };
    let python = ensure_python()?;
    println!("| model | median ms | min ms | median CPU ms | runs | peak RSS MiB | base RSS MiB |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for i in rows {
        let row = TABLE5.get(i).ok_or_else(|| format!("row {i} is not in 0..{}", TABLE5.len()))?;
        // The 1025 x 321 rows take a minute or more per run on 2 cores: 1 warm-up + 2 timed runs.
        let (min_runs, budget_s) = if row.width > 600 { (2, 0.0) } else { (3, 10.0) };
        let t = time_row(&python, row, &dir, 2, min_runs, budget_s)?;
        println!(
            "| {} | {:.1} | {:.1} | {:.0} | {} | {:.0} | {:.0} |",
            row.label(),
            t.median_ms,
            t.min_ms,
            t.median_cpu_ms,
            t.runs,
            t.peak_rss_mib,
            t.base_rss_mib
        );
    }
    Ok(())
}
