//! `stereodnn train`: trains a network with the paper's semi-supervised loss from one TOML run
//! config (see `configs/` and `stereodnn_train::config`), with exact resumption from checkpoints.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use stereodnn_train::trainer::resume_config;
use stereodnn_train::{train, RunConfig, TrainOptions};

/// Arguments of `stereodnn train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Run config (TOML). Optional with --resume: the checkpoint's config is used.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override a config value, e.g. `--set run.steps=2000 --set loss.preset=photo` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Continue from a checkpoint, a `checkpoints` folder or a run directory (exactly as if never stopped).
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Total steps (= --set run.steps=N).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Initial learning rate (= --set optim.lr=X).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Output directory (= --set run.out=DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// `cpu`, `wgpu` (cargo feature `wgpu`), `cuda`, `cuda:N` (feature `cuda`) or `auto` (= --set
    /// run.device=...).
    #[arg(long)]
    pub device: Option<String>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    let mut overrides = args.overrides.clone();
    if let Some(n) = args.steps {
        overrides.push(format!("run.steps={n}"));
    }
    if let Some(lr) = args.lr {
        overrides.push(format!("optim.lr={lr:e}"));
    }
    if let Some(out) = &args.out {
        overrides.push(format!("run.out={}", stereodnn_train::config::toml_string(&out.to_string_lossy())));
    }
    if let Some(d) = &args.device {
        overrides.push(format!("run.device={}", stereodnn_train::config::toml_string(d)));
    }
    let config = match (&args.config, &args.resume) {
        (Some(path), _) => RunConfig::load(path, &overrides)?,
        (None, Some(dir)) => {
            let mut cfg = resume_config(dir, &overrides)?;
            // A resumed run writes where its checkpoint lives unless told otherwise.
            if args.out.is_none() && !overrides.iter().any(|o| o.trim_start().starts_with("run.out")) {
                if let Some(run_dir) = run_dir_of(dir) {
                    cfg.run.out = run_dir;
                }
            }
            cfg
        }
        (None, None) => bail!("give --config FILE (or --resume DIR to continue a run)"),
    };

    // Ctrl-C / SIGTERM: finish the current step, write a checkpoint, exit. A second Ctrl-C exits at once.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())
            .context("installing the Ctrl-C handler")?;
        signal_hook::flag::register(sig, stop.clone()).context("installing the Ctrl-C handler")?;
    }
    let opts = TrainOptions {
        resume: args.resume.clone(),
        stop,
        progress: if args.quiet { Some(false) } else { None },
    };
    let device = stereodnn_model::device_from_name(&config.run.device)?;
    let summary = if stereodnn_model::device::is_cpu(&device) {
        train(&config, &opts)?
    } else {
        check_gpu_step(&config, &device)?;
        match crate::burn_engine::catch_backend_panic(|| train(&config, &opts)) {
            Ok(summary) => summary?,
            Err(cause) => bail!("{}", gpu_training_failed(&config, &cause)),
        }
    };
    let out = summary.out_dir.display();
    if summary.interrupted {
        eprintln!("stopped at step {}; continue with: stereodnn train --resume {out}", summary.end_step);
    }
    if let Some(v) = summary.last_val {
        eprintln!("step {}: validation EPE {:.3} px, D1 {:.2} %", summary.last_val_step, v.epe_px, v.d1_pct);
    }
    if let Some(b) = summary.best {
        eprintln!(
            "best: step {} (D1 {:.2} %, EPE {:.3} px) in {out}/best.safetensors",
            b.step, b.d1_pct, b.epe_px
        );
    }
    let t = summary.mean_time;
    eprintln!(
        "mean step {:.3} s (data {:.3}, forward {:.3}, loss {:.3}, backward {:.3}, optimizer {:.3})",
        t.step_s, t.data_s, t.forward_s, t.loss_s, t.backward_s, t.optim_s
    );
    Ok(())
}

/// Refuses a run on the GPU `device` whose step's largest tensor is over its largest buffer.
fn check_gpu_step(config: &RunConfig, device: &burn::prelude::Device) -> Result<()> {
    let Ok(preset) = config.model.preset.parse::<stereodnn_model::Preset>() else { return Ok(()) };
    let b = &config.batch;
    crate::burn_engine::check_largest_tensor(
        device,
        &stereodnn_model::StereoNetConfig::preset(preset, config.model.max_disp),
        b.crop_height,
        b.crop_width,
        b.size,
    )
    .with_context(|| {
        format!(
            "training at {}×{}, batch {}, D = {} on run.device = {} (lower batch.crop_width / crop_height, batch.size or model.max_disp)",
            b.crop_width, b.crop_height, b.size, config.model.max_disp, config.run.device
        )
    })
}

/// The error of a training run that the GPU backend aborted (`cause`: its panic), with the
/// step's memory estimate and what to change.
fn gpu_training_failed(config: &RunConfig, cause: &str) -> String {
    let b = &config.batch;
    let need = config
        .model
        .preset
        .parse::<stereodnn_model::Preset>()
        .ok()
        .and_then(|p| stereodnn_model::StereoNetConfig::preset(p, config.model.max_disp).layer_table().ok())
        // Autodiff keeps every activation of both views, and the backward pass adds gradients of
        // about the same size: four times one view's activations per sample.
        .map(|t| {
            format!(
                "about {:.2} GB",
                4.0 * b.size as f64 * t.activation_bytes(b.crop_height, b.crop_width) as f64 / 1e9
            )
        })
        .unwrap_or_else(|| "an unknown amount".into());
    format!(
        "training on run.device = {} failed ({cause}): a step at {}×{}, batch {}, D = {} needs {need} of device \
         memory; lower batch.crop_width / batch.crop_height, batch.size or model.max_disp, or train on the CPU \
         (--device cpu)",
        config.run.device, b.crop_width, b.crop_height, b.size, config.model.max_disp
    )
}

/// The run directory a `--resume` path belongs to (the path itself, or above `checkpoints/step-…`).
fn run_dir_of(path: &std::path::Path) -> Option<PathBuf> {
    if path.join(stereodnn_train::checkpoint::CHECKPOINTS_DIR).is_dir() {
        return Some(path.to_path_buf());
    }
    let name = path.file_name()?.to_string_lossy().into_owned();
    if name == stereodnn_train::checkpoint::CHECKPOINTS_DIR {
        return path.parent().map(|p| p.to_path_buf());
    }
    if path.join("state.json").is_file() {
        return path.parent()?.parent().map(|p| p.to_path_buf());
    }
    None
}
