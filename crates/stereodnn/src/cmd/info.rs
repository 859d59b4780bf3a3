//! `stereodnn info`: weights, multiply-accumulates and activation memory of the network presets.

use std::path::Path;

use anyhow::Context;
use stereodnn_model::{weights, LayerTable, MaxDisparity, Preset, StereoNetConfig};

/// Arguments of `stereodnn info`.
#[derive(clap::Args)]
pub struct Args {
    /// A preset name (baseline, ml-argmax, correlation, no-bottleneck, single-tower, small, tiny)
    /// or a weights file (.safetensors); all presets when omitted.
    #[arg(long, value_name = "NAME|FILE")]
    pub model: Option<String>,
    /// Input height in pixels.
    #[arg(long, default_value_t = 256)]
    pub height: usize,
    /// Input width in pixels.
    #[arg(long, default_value_t = 512)]
    pub width: usize,
    /// Maximum disparity D in pixels (default 96; a weights file's own value otherwise).
    #[arg(long)]
    pub max_disp: Option<usize>,
    /// Print one JSON object per preset, one per line, instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// What `info` reports for one network.
#[derive(serde::Serialize)]
struct Row {
    name: String,
    source: String,
    params: usize,
    max_disp: usize,
    height: usize,
    width: usize,
    padded_height: usize,
    padded_width: usize,
    volume_planes: usize,
    right_view: bool,
    /// One left-disparity inference, the paper's architecture.
    macs: u64,
    /// The same inference as `StereoNet` runs it (fused first 3D conv).
    macs_as_run: u64,
    /// Sum of all activations of one inference (what autodiff keeps per view and sample).
    activation_bytes: u64,
    /// Estimated peak activations of one inference without autodiff.
    peak_inference_bytes: u64,
}

fn row(config: &StereoNetConfig, table: &LayerTable, source: String, height: usize, width: usize) -> Row {
    let (padded_height, padded_width) = config.padded_size(height, width);
    Row {
        name: config.preset.to_string(),
        source,
        params: table.param_count(),
        max_disp: config.max_disp,
        height,
        width,
        padded_height,
        padded_width,
        volume_planes: config.volume_planes(),
        right_view: config.twin,
        macs: table.macs(height, width),
        macs_as_run: table.macs_as_run(height, width, config.fused_first_layer),
        activation_bytes: table.activation_bytes(height, width),
        peak_inference_bytes: table.peak_inference_bytes(height, width),
    }
}

fn configs(args: &Args) -> anyhow::Result<Vec<(StereoNetConfig, String)>> {
    let default_disp = args.max_disp.unwrap_or(96);
    let Some(model) = &args.model else {
        return Ok(Preset::ALL
            .iter()
            .map(|&p| (StereoNetConfig::preset(p, default_disp), "preset".into()))
            .collect());
    };
    if let Ok(preset) = model.parse::<Preset>() {
        return Ok(vec![(StereoNetConfig::preset(preset, default_disp), "preset".into())]);
    }
    let path = Path::new(model);
    if !path.exists() {
        anyhow::bail!(
            "--model {model:?} is neither a preset ({}) nor an existing weights file",
            Preset::ALL.map(|p| p.name()).join(", ")
        );
    }
    let meta = weights::read_meta(path).with_context(|| format!("reading --model {model:?}"))?;
    let max_disp = args.max_disp.unwrap_or(meta.max_disp);
    Ok(vec![(StereoNetConfig::preset(meta.preset, max_disp), path.display().to_string())])
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.height == 0 || args.width == 0 {
        anyhow::bail!("--height and --width must be at least 1 (got {}x{})", args.height, args.width);
    }
    let mut rows = Vec::new();
    for (config, source) in configs(&args)? {
        let max_disp = MaxDisparity::new(config.max_disp, "--max-disp")?;
        let table = config.architecture().layers(max_disp).with_context(|| format!("{}", config.preset))?;
        rows.push(row(&config, &table, source, args.height, args.width));
    }
    if args.json {
        for r in &rows {
            println!("{}", serde_json::to_string(r)?);
        }
        return Ok(());
    }
    let first = &rows[0];
    println!(
        "input {}x{} (padded per preset), max disparity {}; one left-disparity inference (both feature towers, one matching tower)",
        first.width, first.height, first.max_disp
    );
    println!(
        "{:<14} {:>11} {:>9} {:>9} {:>10} {:>10} {:>7}",
        "preset", "params", "GMAC", "GMAC run", "act. MB", "peak MB", "padded"
    );
    for r in &rows {
        println!(
            "{:<14} {:>11} {:>9.2} {:>9.2} {:>10.1} {:>10.1} {:>7}",
            r.name,
            r.params,
            r.macs as f64 / 1e9,
            r.macs_as_run as f64 / 1e9,
            r.activation_bytes as f64 / 1e6,
            r.peak_inference_bytes as f64 / 1e6,
            format!("{}x{}", r.padded_width, r.padded_height),
        );
    }
    println!("GMAC: the paper's layers; GMAC run: with the first 3D conv fused (concat volumes).");
    println!(
        "act. MB: all activations of one inference (kept by autodiff per view); peak MB: inference estimate."
    );
    Ok(())
}
