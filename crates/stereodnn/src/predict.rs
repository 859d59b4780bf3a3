//! The command-line side of prediction: the engine, readout and refinement options, and loading
//! a [`Predictor`] on the engine asked for (the model choice and the refinement themselves are in
//! `stereodnn-predict`).

use anyhow::{bail, Result};
use stereodnn_core::Readout;
pub use stereodnn_predict::{max_disp_for_width, ModelSource, Predictor, Refinement};
use stereodnn_refine::WeightedMedian;

/// Which implementation runs the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EngineKind {
    /// The pure-Rust runtime (fast; no training framework; CPU only).
    Runtime,
    /// The Burn model (the one training uses), on the CPU or the device of --device.
    Burn,
}

/// The engine options that `infer`, `demo` and `eval` share.
#[derive(clap::Args, Debug, Clone)]
pub struct EngineArgs {
    /// Which implementation runs the network (default: the runtime; the Burn model where --device
    /// names a GPU).
    #[arg(long, value_enum)]
    pub engine: Option<EngineKind>,
    /// Where the Burn model runs: cpu, wgpu (cargo feature `wgpu`), cuda or cuda:N (feature
    /// `cuda`), or auto (a GPU where the build and the machine have one, else the CPU runtime).
    #[arg(long)]
    pub device: Option<String>,
}

/// The engine a command runs the network on, with the Burn model's device name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EngineChoice {
    /// The pure-Rust runtime, on the CPU.
    Runtime,
    /// The Burn model on the named device (`cpu`, `wgpu`, `cuda:N`).
    Burn(String),
}

impl EngineChoice {
    /// `runtime`, or `burn on <device>`.
    pub fn label(&self) -> String {
        match self {
            EngineChoice::Runtime => "runtime".into(),
            EngineChoice::Burn(device) => format!("burn on {device}"),
        }
    }
}

impl EngineArgs {
    /// The engine and device these options ask for. A GPU with `--engine runtime` is refused (the
    /// runtime runs on the CPU only); `auto` without a GPU is the runtime (or Burn on the CPU
    /// under `--engine burn`).
    pub fn choice(&self) -> Result<EngineChoice> {
        let device = self.device.as_deref().map(|d| d.trim().to_ascii_lowercase());
        let device = match device.as_deref() {
            None => None,
            Some("auto") => auto_device(),
            Some(d) if is_cpu_name(d) => Some("cpu".to_string()),
            Some(d) => Some(d.to_string()),
        };
        Ok(match (self.engine, device) {
            (None | Some(EngineKind::Runtime), None) => EngineChoice::Runtime,
            (None | Some(EngineKind::Runtime), Some(d)) if d == "cpu" => EngineChoice::Runtime,
            (None, Some(d)) => EngineChoice::Burn(d),
            (Some(EngineKind::Runtime), Some(d)) => bail!(
                "--device {d} runs the Burn model (--engine burn); the runtime (--engine runtime) runs on the CPU only"
            ),
            (Some(EngineKind::Burn), d) => EngineChoice::Burn(d.unwrap_or_else(|| "cpu".into())),
        })
    }
}

fn is_cpu_name(d: &str) -> bool {
    matches!(d, "cpu" | "flex")
}

/// The GPU `auto` stands for (`None`: there is none, or this build has no Burn).
#[cfg(feature = "burn")]
fn auto_device() -> Option<String> {
    let device = stereodnn_model::device_from_name("auto").ok()?;
    (!stereodnn_model::device::is_cpu(&device)).then(|| "auto".to_string())
}

#[cfg(not(feature = "burn"))]
fn auto_device() -> Option<String> {
    None
}

/// How soft-argmax networks read disparity out of their cost, on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ReadoutKind {
    /// Soft argmax within --peak-radius-px of the most probable disparity: one surface per pixel at
    /// object edges (no disparities between foreground and background).
    Peak,
    /// Soft argmax over every disparity, as the paper does (and training, unless its config says otherwise).
    Full,
}

/// The readout options that `infer`, `demo`, `eval` and `export-onnx` share.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct ReadoutArgs {
    /// How a soft-argmax network turns its cost into disparity (ML-argmax networks regress it and
    /// ignore this).
    #[arg(long, value_enum, default_value_t = ReadoutKind::Peak)]
    pub readout: ReadoutKind,
    /// Half-width of the peak readout's window, in disparities (px at network resolution);
    /// default 6.
    #[arg(long)]
    pub peak_radius_px: Option<usize>,
}

impl ReadoutArgs {
    /// The readout these options ask for; a radius given with `--readout full` is refused rather
    /// than ignored.
    pub fn readout(&self) -> Result<Readout> {
        match (self.readout, self.peak_radius_px) {
            (ReadoutKind::Peak, r) => {
                Ok(Readout::Peak { radius_px: r.unwrap_or(Readout::DEFAULT_RADIUS_PX) })
            }
            (ReadoutKind::Full, None) => Ok(Readout::Full),
            (ReadoutKind::Full, Some(r)) => {
                bail!("--peak-radius-px {r} applies to --readout peak only (given with --readout full)")
            }
        }
    }
}

/// The post-filter of the network's disparity, on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RefineKind {
    /// The weighted median of `median`, its votes pooled from two estimates: the network's, and
    /// a second from the mirrored pair (both images mirrored left-right and swapped; the network's
    /// right view of it mirrored back), each vote also weighted by the network's confidence there
    /// (the probability mass of the readout's window, to the 4th power). The network runs twice,
    /// for 0.18 points of mean D1 on the six real validation pairs. Needs a network trained with a
    /// right view (all presets but single-tower).
    MirrorMedian,
    /// The default: a weighted median over the window of --refine-radius-px, each neighbour
    /// weighted by its colour's likeness to the centre pixel's (--refine-sigma-color): depth edges
    /// move onto colour edges, and no value between two surfaces is made up.
    Median,
    /// The network's disparity as it comes (as the paper reports it, and the ONNX graph gives it).
    None,
}

/// The refinement options that `infer`, `demo` and `eval` share.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct RefineArgs {
    /// Post-filter of the network's disparity, guided by the left image.
    #[arg(long, value_enum, default_value_t = RefineKind::Median)]
    pub refine: RefineKind,
    /// Half-width of the median's window in pixels at network resolution; default 3.
    #[arg(long)]
    pub refine_radius_px: Option<usize>,
    /// Colour difference (RGB distance in 8-bit levels) at which a neighbour's weight falls to
    /// e^(-1/2); default 15.
    #[arg(long)]
    pub refine_sigma_color: Option<f32>,
    /// Leave out the plane fits that follow the median: by default, each plain colour region of
    /// the left image (neighbours within 2 levels, at least 500 px) whose estimate lies mostly
    /// (half or more within 1 px) on one plane is set to that plane, since the network has no cue
    /// to match inside a surface without texture.
    #[arg(long)]
    pub no_planes: bool,
    /// Leave the left border's out-of-view strip as the network guessed it: by default, a left
    /// pixel whose match would lie left of the right image (disparity > its column) takes, row by
    /// row, the disparity of the first run of 16 matched pixels to its right (in view, and mostly
    /// not hidden in the right view by a nearer surface of the row), as classical pipelines fill
    /// their invalid border.
    #[arg(long)]
    pub no_border_fill: bool,
    /// Columns of each image's last column repeated beyond its right border for the network (0:
    /// none), so that its convolutions' zero padding lies outside the map; default 0.
    #[arg(long)]
    pub right_context_px: Option<usize>,
}

impl RefineArgs {
    /// The right-border context these options ask for, px.
    pub fn right_context_px(&self) -> usize {
        self.right_context_px.unwrap_or(Predictor::DEFAULT_RIGHT_CONTEXT_PX)
    }

    /// The refinement these options ask for (`None`: none); settings given with `--refine none`
    /// are refused rather than ignored.
    pub fn refine(&self) -> Result<Option<Refinement>> {
        let mirrored_pair = match self.refine {
            RefineKind::MirrorMedian => true,
            RefineKind::Median => false,
            RefineKind::None => {
                if self.refine_radius_px.is_some()
                    || self.refine_sigma_color.is_some()
                    || self.no_planes
                    || self.no_border_fill
                {
                    bail!("--refine-radius-px, --refine-sigma-color, --no-planes and --no-border-fill apply to --refine median and mirror-median only (given with --refine none)")
                }
                return Ok(None);
            }
        };
        // Start from the library's default and change only what the options say, so the CLI's
        // default is `Refinement::DEFAULT` by construction.
        let default = Refinement::DEFAULT;
        let filter = WeightedMedian::new(
            self.refine_radius_px.unwrap_or(default.filter.radius_px()),
            self.refine_sigma_color.unwrap_or(default.filter.sigma_color_levels()),
        )?;
        // The confidences decide between the two estimates; over the single map they were measured
        // to change little, so `median` stays the filter it was.
        let filter = if mirrored_pair {
            filter.with_confidence_exponent(WeightedMedian::DEFAULT_CONFIDENCE_EXPONENT)?
        } else {
            filter.with_confidence_exponent(default.filter.confidence_exponent())?
        };
        let planes = if self.no_planes { None } else { default.planes };
        let border = if self.no_border_fill { None } else { default.border };
        Ok(Some(Refinement { filter, mirrored_pair, planes, border }))
    }
}

/// Loads `source` on `engine`; `max_disp` overrides the file's maximum disparity (soft-argmax
/// presets only: their weights do not depend on it); soft-argmax networks read disparity out by
/// `readout`.
pub fn load(
    source: &ModelSource,
    engine: &EngineChoice,
    max_disp: Option<usize>,
    readout: Readout,
) -> Result<Predictor> {
    match engine {
        // The default budget, less where less memory is available (`infer --mem-limit-gib` sets it).
        EngineChoice::Runtime => Ok(Predictor::runtime(source, max_disp, readout)?
            .with_memory_budget(crate::pair::memory_budget(None))),
        #[cfg(feature = "burn")]
        EngineChoice::Burn(device) => crate::burn_engine::load(source, max_disp, readout, device),
        #[cfg(not(feature = "burn"))]
        EngineChoice::Burn(_) => {
            bail!("--engine burn and --device: this stereodnn was built without the Burn engine (cargo feature `burn`)")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn choice(engine: Option<EngineKind>, device: Option<&str>) -> Result<EngineChoice> {
        EngineArgs { engine, device: device.map(str::to_string) }.choice()
    }

    #[test]
    fn engine_and_device_combine() {
        assert_eq!(choice(None, None).unwrap(), EngineChoice::Runtime);
        assert_eq!(choice(None, Some("CPU")).unwrap(), EngineChoice::Runtime);
        assert_eq!(choice(None, Some("wgpu")).unwrap(), EngineChoice::Burn("wgpu".into()));
        assert_eq!(choice(Some(EngineKind::Burn), None).unwrap(), EngineChoice::Burn("cpu".into()));
        assert_eq!(
            choice(Some(EngineKind::Burn), Some("cuda:1")).unwrap(),
            EngineChoice::Burn("cuda:1".into())
        );
        let err = choice(Some(EngineKind::Runtime), Some("wgpu")).unwrap_err().to_string();
        assert!(err.contains("CPU only"), "{err}");
        // Without a GPU (or without the features), auto is the CPU.
        if auto_device().is_none() {
            assert_eq!(choice(None, Some("auto")).unwrap(), EngineChoice::Runtime);
            assert_eq!(
                choice(Some(EngineKind::Burn), Some("auto")).unwrap(),
                EngineChoice::Burn("cpu".into())
            );
        }
    }
}
