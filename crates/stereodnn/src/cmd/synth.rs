//! `stereodnn synth`: writes a synthetic stereo dataset (KITTI 2015 layout plus right-view truth
//! and simulated LIDAR of both views), or with `--random-dots` random-dot pairs in the plain
//! KITTI 2015 layout; deterministic for a seed.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use stereodnn_data::synth::{
    write_dataset, write_random_dots, RandomDotsConfig, SceneKinds, SensorConfig, Shading, SynthConfig,
};

/// A starting point for the camera and sensor effects.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorPreset {
    /// No sensor effects: the pairs of earlier versions, byte for byte.
    Off,
    /// Every effect on at moderate settings (the "alone" value of each flag below).
    Realistic,
}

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
    /// Fraction of surfaces textured with a photograph (grey, tinted) instead of a procedural
    /// pattern, in [0, 1]. Default: the generator's (0.3).
    #[arg(long, value_name = "F")]
    pub photo_fraction: Option<f32>,
    /// Spread of texture scales in octaves, 0–6: each surface's texture is made 2^u times finer,
    /// u uniform in [−O, O], from nearly plain to finer than a pixel; lane markings and façades
    /// keep their sizes. 0 is off.
    #[arg(long, value_name = "O", default_value_t = 0.0)]
    pub texture_scale_octaves: f32,
    /// Render photometrically ideal pairs: no gain/bias mismatch between cameras, no noise.
    #[arg(long)]
    pub clean: bool,
    /// Camera and sensor effects after rendering, drawn per pair: `off` (default) or `realistic`
    /// (every effect below at its "alone" value). The flags below switch single effects on (a
    /// flag without a value takes its "alone" value) or off (0) on top of it.
    #[arg(long, value_enum, default_value_t = SensorPreset::Off, help_heading = "Sensor effects")]
    pub sensor: SensorPreset,
    /// Fraction of grey pairs, 0–1: both views from a mono sensor (Rec. 601 weights, three equal
    /// channels), as the OAK-D's cameras. Alone: 0.3.
    #[arg(long, value_name = "F", num_args = 0..=1, help_heading = "Sensor effects")]
    pub grey_fraction: Option<Option<f32>>,
    /// Tone curve: each camera's exponent log-uniform in [1/(1+G), 1+G] × the display gamma
    /// (G = 0.25: 0.8–1.25), G in 0–1. Alone: 0.25.
    #[arg(long, value_name = "G", num_args = 0..=1, help_heading = "Sensor effects")]
    pub gamma_jitter: Option<Option<f32>>,
    /// White balance: red and blue gains 1 ± J per pair (a colour cast both views share), each
    /// camera's gains a further ±3 % apart, J in 0–0.5. Alone: 0.1.
    #[arg(long, value_name = "J", num_args = 0..=1, help_heading = "Sensor effects")]
    pub white_balance: Option<Option<f32>>,
    /// Vignetting: up to this fraction of the light lost at the corners (cos⁴ law; per pair
    /// 0–A, the cameras ±10 % apart), A in 0–0.95. Alone: 0.3.
    #[arg(long, value_name = "A", num_args = 0..=1, help_heading = "Sensor effects")]
    pub vignetting: Option<Option<f32>>,
    /// Shot noise: photo-electrons at full scale, per pair log-uniform in LO..HI (1–1000000;
    /// fewer is noisier; 0..0 = off); replaces the Gaussian noise. Alone: 1000..10000.
    #[arg(long, value_name = "LO..HI", num_args = 0..=1, value_parser = parse_range::<f32>, help_heading = "Sensor effects")]
    pub full_well_e: Option<Option<[f32; 2]>>,
    /// Read noise added to the shot noise, electrons (σ), 0–1000. Default 3.
    #[arg(long, value_name = "E", help_heading = "Sensor effects")]
    pub read_noise_e: Option<f32>,
    /// Defocus: Gaussian blur σ per pair up to S px (the cameras ±10 % apart), S in 0–8. Alone: 1.
    #[arg(long, value_name = "S", num_args = 0..=1, help_heading = "Sensor effects")]
    pub defocus_sigma_px: Option<Option<f32>>,
    /// Motion blur: a linear kernel per pair up to L px long at a random angle, the same for
    /// both views (the rig moved), L in 0–32. Alone: 3.
    #[arg(long, value_name = "L", num_args = 0..=1, help_heading = "Sensor effects")]
    pub motion_blur_px: Option<Option<f32>>,
    /// Fraction of pairs re-encoded as JPEG (both views alike), 0–1. Alone: 0.5.
    #[arg(long, value_name = "F", num_args = 0..=1, help_heading = "Sensor effects")]
    pub jpeg_fraction: Option<Option<f32>>,
    /// JPEG quality per pair, uniform in LO..HI (or one value Q), 1–100. Default 70..95.
    #[arg(long, value_name = "LO..HI", value_parser = parse_range::<u8>, help_heading = "Sensor effects")]
    pub jpeg_quality: Option<[u8; 2]>,
    /// Vertical misrectification: the right view shifted down by a uniform ±P px (bilinear; the
    /// truth stays horizontal disparity), P in 0–4. Alone: 0.3.
    #[arg(long, value_name = "P", num_args = 0..=1, help_heading = "Sensor effects")]
    pub vertical_misalign_px: Option<Option<f32>>,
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

/// `LO..HI`, or one value `V` for `V..V`; the order is checked with the other settings.
fn parse_range<T: std::str::FromStr + Copy>(s: &str) -> Result<[T; 2], String> {
    let value = |v: &str| v.trim().parse::<T>().map_err(|_| format!("{v:?} is not a number (want LO..HI)"));
    match s.split_once("..") {
        Some((lo, hi)) => Ok([value(lo)?, value(hi)?]),
        None => value(s).map(|v| [v, v]),
    }
}

/// The sensor settings of the preset with the single-effect flags applied.
fn sensor_config(args: &Args) -> SensorConfig {
    let alone = SensorConfig::realistic();
    let mut s = match args.sensor {
        SensorPreset::Off => SensorConfig::off(),
        SensorPreset::Realistic => alone.clone(),
    };
    let set = |field: &mut f32, flag: Option<Option<f32>>, alone: f32| {
        if let Some(v) = flag {
            *field = v.unwrap_or(alone);
        }
    };
    set(&mut s.grey_probability, args.grey_fraction, alone.grey_probability);
    set(&mut s.gamma_jitter, args.gamma_jitter, alone.gamma_jitter);
    set(&mut s.white_balance_jitter, args.white_balance, alone.white_balance_jitter);
    set(&mut s.vignetting_max, args.vignetting, alone.vignetting_max);
    set(&mut s.defocus_sigma_max_px, args.defocus_sigma_px, alone.defocus_sigma_max_px);
    set(&mut s.motion_blur_max_px, args.motion_blur_px, alone.motion_blur_max_px);
    set(&mut s.jpeg_probability, args.jpeg_fraction, alone.jpeg_probability);
    set(&mut s.vertical_misalign_max_px, args.vertical_misalign_px, alone.vertical_misalign_max_px);
    if let Some(range) = args.full_well_e {
        s.full_well_e = range.unwrap_or(alone.full_well_e);
    }
    if let Some(e) = args.read_noise_e {
        s.read_noise_e = e;
    }
    if let Some(q) = args.jpeg_quality {
        s.jpeg_quality = q;
    }
    s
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
        texture_scale_octaves: args.texture_scale_octaves,
        sensor: sensor_config(&args),
        ..SynthConfig::default()
    };
    config.lidar.density = args.lidar_density;
    if let Some(p) = args.photo_fraction {
        config.photo_probability = p;
    }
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
