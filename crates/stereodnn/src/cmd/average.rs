//! `stereodnn average`: one weights file that is the mean of several of one network, usually the
//! last checkpoints of a training run (Polyak averaging).
//!
//! Which checkpoints to average is a choice to make before scoring them: averaging a run
//! directory takes the checkpoints it kept (`run.keep_checkpoints`, the last three by default).

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use stereodnn_model::weights;
use stereodnn_train::checkpoint::{checkpoints_root, list_checkpoints, WEIGHTS_FILE};

/// Arguments of `stereodnn average`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Weights files, checkpoint folders, or run directories (each stands for all the
    /// checkpoints it kept, oldest first); at least two files in all.
    #[arg(required = true, value_name = "WEIGHTS|CHECKPOINT|RUN")]
    pub inputs: Vec<PathBuf>,
    /// Weights file to write (safetensors; written atomically).
    #[arg(long)]
    pub out: PathBuf,
}

/// The weights files `input` stands for.
fn weights_files(input: &Path) -> Result<Vec<PathBuf>> {
    if input.is_file() {
        return Ok(vec![input.to_path_buf()]);
    }
    if !input.is_dir() {
        bail!("{} does not exist", input.display());
    }
    if input.join(WEIGHTS_FILE).is_file() {
        return Ok(vec![input.join(WEIGHTS_FILE)]);
    }
    let files: Vec<PathBuf> = list_checkpoints(&checkpoints_root(input))?
        .into_iter()
        .map(|(_, dir)| dir.join(WEIGHTS_FILE))
        .filter(|f| f.is_file())
        .collect();
    if files.is_empty() {
        bail!(
            "{} is a folder without weights: give weights files, checkpoint folders or run directories",
            input.display()
        );
    }
    Ok(files)
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    let mut files = Vec::new();
    for input in &args.inputs {
        files.extend(weights_files(input)?);
    }
    if files.len() < 2 {
        bail!("averaging needs at least two weights files; the inputs hold {}", files.len());
    }
    if let Some(dup) = files.iter().enumerate().find_map(|(i, f)| files[..i].contains(f).then_some(f)) {
        bail!("{} is given twice: each file would count double", dup.display());
    }
    let device = burn::prelude::Device::flex();
    let (bytes, meta) = weights::average(&files, &device)?;
    stereodnn_io::atomic::write_atomic(&args.out, &bytes)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let steps = meta
        .extra
        .get(weights::KEY_AVERAGE_STEPS)
        .map(|s| format!(" (training steps {})", s.replace(',', ", ")))
        .unwrap_or_default();
    println!("averaged {} weights files of {} D={}{steps}", files.len(), meta.preset, meta.max_disp);
    for f in &files {
        println!("  {}", f.display());
    }
    println!("wrote {}", args.out.display());
    Ok(())
}
