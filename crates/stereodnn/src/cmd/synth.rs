//! `stereodnn synth`: writes a synthetic stereo dataset (KITTI 2015 layout plus right-view truth
//! and simulated LIDAR of both views), or with `--random-dots` random-dot pairs in the plain
//! KITTI 2015 layout; deterministic for a seed.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use stereodnn_data::synth::{
    write_dataset, write_random_dots, RandomDotsConfig, SceneKinds, Shading, SynthConfig,
};

/// Arguments of `stereodnn synth`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder (created; files of an earlier run with the same names are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of pairs.
    #[arg(long)]
    pub count: usize,
    /// Generator seed: the same seed and settings give the same files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width, px.
    #[arg(long, default_value_t = 512)]
    pub width: usize,
    /// Image height, px.
    #[arg(long, default_value_t = 256)]
    pub height: usize,
    /// Disparities of both views stay below this, px.
    #[arg(long, default_value_t = 96.0)]
    pub max_disp: f32,
    /// Rays per pixel along each axis at edges (2 → 4 rays).
    #[arg(long, default_value_t = 2)]
    pub supersample: usize,
    /// Fraction of pixels with a simulated LIDAR point.
    #[arg(long, default_value_t = 0.06)]
    pub lidar_density: f32,
    /// Fraction of near, indoor-like scenes (background at 12–45 % of --max-disp, objects in front
    /// up to 90 %) instead of road and far-background scenes.
    #[arg(long, default_value_t = 0.0)]
    pub near_fraction: f32,
    /// Fraction of objects that are blades: long, thin leaves and strips (4–18 px wide) at any
    /// angle, as Middlebury Aloe's leaves.
    #[arg(long, default_value_t = 0.0)]
    pub blade_fraction: f32,
    // Scene kinds and shading (tracker issue 37).
    /// Fraction of indoor rooms in [0, 1]: plain walls, floor and ceiling, furniture with thin
    /// legs (black and white surfaces), a lamp under the ceiling. The kinds' fractions sum to at
    /// most 1; the rest are the default scenes.
    #[arg(long, default_value_t = 0.0)]
    pub indoor_fraction: f32,
    /// Fraction of KITTI-like streets in [0, 1]: road with lane markings, curbs, façades, cars
    /// with glossy windows, poles and signs, camera 1.55–1.75 m above the road.
    #[arg(long, default_value_t = 0.0)]
    pub street_fraction: f32,
    /// Fraction of close-ups in [0, 1]: a background at 45–85 % of --max-disp, objects and
    /// slanted planes at 55–95 %, often cut by the image border.
    #[arg(long, default_value_t = 0.0)]
    pub closeup_fraction: f32,
    /// Cast soft shadows (a shadowed surface keeps the ambient light; diffuse becomes one-sided).
    #[arg(long)]
    pub shadows: bool,
    /// Specular highlights on glossy surfaces (car windows and paint, furniture, some objects);
    /// they differ between the two views.
    #[arg(long)]
    pub specular: bool,
    /// Render photometrically ideal pairs: no gain/bias mismatch between cameras, no noise.
    #[arg(long)]
    pub clean: bool,
    /// Worker threads (0 = four per core: writing is bound by the fsync of every file).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Random-dot pairs instead (sharp dots, whole-pixel disparities; the curriculum's first
    /// stages): background 1–6 px and 1–3 rectangles at 4–15 px, in image_2, image_3,
    /// disp_occ_0 and disp_noc_0. Uses --out, --count, --seed, --width, --height, --threads and
    /// --quiet; the other flags do not apply.
    #[arg(long)]
    pub random_dots: bool,
    /// Random-dot pairs with blurred dots (σ 0.8 px), a slanted background and sub-pixel
    /// disparities (implies --random-dots).
    #[arg(long)]
    pub soft_dots: bool,
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    let mut config = SynthConfig {
        width: args.width,
        height: args.height,
        max_disp: args.max_disp,
        supersample: args.supersample,
        near_probability: args.near_fraction,
        blade_probability: args.blade_fraction,
        kinds: SceneKinds {
            indoor_probability: args.indoor_fraction,
            street_probability: args.street_fraction,
            closeup_probability: args.closeup_fraction,
        },
        shading: Shading { shadows: args.shadows, specular: args.specular },
        ..SynthConfig::default()
    };
    config.lidar.density = args.lidar_density;
    if args.clean {
        config = config.clean();
    }
    let dots = (args.random_dots || args.soft_dots).then(|| RandomDotsConfig {
        width: args.width,
        height: args.height,
        soft: args.soft_dots,
        ..RandomDotsConfig::default()
    });
    match &dots {
        Some(dots) => dots.validate().context("invalid random-dot settings")?,
        None => config.validate().context("invalid synth settings")?,
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;

    let bar = stereodnn_io::progress::bar(args.count as u64, "synth", !args.quiet);
    let start = std::time::Instant::now();
    let threads = match args.threads {
        0 => 4 * std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    let pool =
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().context("starting worker threads")?;
    if let Some(dots) = dots {
        let manifest = pool
            .install(|| write_random_dots(&args.out, &dots, args.seed, args.count, || bar.inc(1)))
            .with_context(|| format!("writing random-dot pairs to {}", args.out.display()))?;
        bar.finish_and_clear();
        if !args.quiet {
            eprintln!(
                "stereodnn synth: {} random-dot pairs of {}×{} in {:.1} s → {} (disparity {:.2}–{:.2} px)",
                manifest.count,
                dots.width,
                dots.height,
                start.elapsed().as_secs_f64(),
                args.out.display(),
                manifest.min_disparity_px,
                manifest.max_disparity_px,
            );
        }
        return Ok(());
    }
    let manifest = pool
        .install(|| write_dataset(&args.out, &config, args.seed, args.count, &|| bar.inc(1)))
        .with_context(|| format!("writing the synthetic dataset to {}", args.out.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    if !args.quiet {
        eprintln!(
            "stereodnn synth: {} pairs of {}×{} in {:.1} s ({:.1} pairs/s) → {} (disparity {:.2}–{:.2} px, \
             LIDAR density {:.2} %)",
            manifest.count,
            config.width,
            config.height,
            secs,
            manifest.count as f64 / secs.max(1e-9),
            args.out.display(),
            manifest.stats.min_disparity_px,
            manifest.stats.max_disparity_px,
            100.0 * manifest.stats.lidar_density_left,
        );
    }
    Ok(())
}
