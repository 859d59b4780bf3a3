//! `stereodnn export-onnx`: a network as a static-shape ONNX graph (opset 17, standard operators)
//! with inputs `left`, `right` (float32 `[1, 3, H, W]`, RGB in [0, 1]) and output `disparity`
//! (float32 `[1, 1, H, W]`, left disparity in pixels). Padding, cropping and the readout (by
//! default the peak readout `infer` uses) are in the graph.

use std::path::{Path, PathBuf};

use anyhow::Context;
use stereodnn_model::{Preset, StereoNetConfig};
use stereodnn_onnx::{ExportSize, ExportSummary};

/// Arguments of `stereodnn export-onnx`.
#[derive(clap::Args)]
pub struct Args {
    /// A weights file (.safetensors; preset and max disparity from its metadata), or a preset name
    /// (baseline, ml-argmax, correlation, no-bottleneck, single-tower, small, tiny) for a randomly
    /// initialized network (for timing and tests).
    #[arg(long, value_name = "NAME|FILE")]
    pub model: String,
    /// Input height H in pixels (static in the graph).
    #[arg(long)]
    pub height: usize,
    /// Input width W in pixels (static in the graph).
    #[arg(long)]
    pub width: usize,
    /// Maximum disparity D in pixels: for a preset, default 96; for a weights file, must equal
    /// the file's value if given.
    #[arg(long)]
    pub max_disp: Option<usize>,
    /// Output file (.onnx), written atomically.
    #[arg(long)]
    pub out: PathBuf,
    /// Build the concat cost volume literally and run the first 3D conv on it, as in the paper's
    /// table. By default the first conv is fused (the copied half of the volume becomes 2D convs):
    /// same result, about half the first layer's work and memory.
    #[arg(long)]
    pub no_fused_first_layer: bool,
    /// The graph's soft-argmax readout: by default the one `infer` uses.
    #[command(flatten)]
    pub readout: crate::predict::ReadoutArgs,
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.height == 0 || args.width == 0 {
        anyhow::bail!("--height and --width must be at least 1 (got {}x{})", args.height, args.width);
    }
    let size = ExportSize { height: args.height, width: args.width };
    let readout = args.readout.readout()?;
    let path = Path::new(&args.model);
    let summary = if let Ok(preset) = args.model.parse::<Preset>() {
        let config = StereoNetConfig::preset(preset, args.max_disp.unwrap_or(96))
            .with_fused_first_layer(!args.no_fused_first_layer);
        config.validate().with_context(|| format!("--max-disp for preset {preset}"))?;
        let device = burn::prelude::Device::flex();
        let net = config.try_init(&device).with_context(|| format!("initializing preset {preset}"))?;
        stereodnn_onnx::export_net(&net, size, readout, &args.out)
    } else if path.is_file() {
        let file =
            stereodnn_onnx::read_weights_file(path).with_context(|| format!("reading --model {path:?}"))?;
        if let Some(d) = args.max_disp {
            if d != file.config.max_disp {
                anyhow::bail!(
                    "--max-disp {d} differs from the weights file's max disparity {} ({path:?}); \
                     a network is trained for one D: omit --max-disp",
                    file.config.max_disp
                );
            }
        }
        let config = file.config.with_fused_first_layer(!args.no_fused_first_layer);
        stereodnn_onnx::export(&config, &file.weights, size, readout, &args.out)
    } else {
        anyhow::bail!(
            "--model {:?} is neither a preset ({}) nor an existing weights file",
            args.model,
            Preset::ALL.map(|p| p.name()).join(", ")
        );
    }
    .with_context(|| format!("exporting {:?} to {:?}", args.model, args.out))?;
    print_summary(&summary, &args.out);
    Ok(())
}

fn print_summary(s: &ExportSummary, out: &Path) {
    println!(
        "wrote {}: {} D={} input {}x{} (WxH, padded {}x{}, {} volume planes), opset {}, {} nodes, {} parameters, {:.1} MB",
        out.display(),
        s.config.preset,
        s.config.max_disp,
        s.size.width,
        s.size.height,
        s.padded.1,
        s.padded.0,
        s.volume_planes,
        stereodnn_onnx::OPSET,
        s.nodes,
        s.parameters,
        s.bytes as f64 / 1e6
    );
    println!("ops: {}", s.op_types.join(", "));
}
