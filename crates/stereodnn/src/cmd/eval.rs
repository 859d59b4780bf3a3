//! `stereodnn eval`: models on a dataset with the benchmark's own metrics, per-image reports,
//! error maps, and KITTI submissions. The work is done by `stereodnn-eval`; this file picks the
//! dataset reader, loads the models and prints.

use crate::predict::{EngineArgs, ModelSource, Predictor, ReadoutArgs, RefineArgs, Refinement};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use stereodnn_data::loaders::{
    KittiSplit, KittiStereo, KittiVersion, Middlebury, PairFolder, SceneFlow, SceneFlowPass, SynthFolder,
};
use stereodnn_data::StereoDataset;
use stereodnn_eval::{
    evaluate, model_slugs, split, write_report, EvalOptions, EvalReport, ImageSink, ImageWriter,
    KittiSubmission, Protocol,
};

/// Datasets `eval` knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DatasetArg {
    /// KITTI 2015 stereo (`training/image_2`, `disp_occ_0`, `disp_noc_0`, `obj_map`).
    Kitti2015,
    /// KITTI 2012 stereo (`training/colored_0`, `disp_occ`, `disp_noc`).
    Kitti2012,
    /// Middlebury 2014 scenes or MiddEval3 (`trainingQ/…`): one scene folder or a folder of them.
    Middlebury,
    /// SceneFlow FlyingThings3D (`frames_cleanpass/`, `disparity/`).
    Sceneflow,
    /// A set written by `stereodnn synth`.
    Synthetic,
    /// Rectified pairs without truth (`NAME_left.png` + `NAME_right.png`, or `left/` + `right/`):
    /// scored by the photometric error alone.
    Folder,
}

/// Arguments of `stereodnn eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which benchmark (its layout, metrics and table).
    #[arg(long, value_enum)]
    pub dataset: DatasetArg,
    /// The dataset's folder (KITTI: the one holding `training/` and `testing/`).
    #[arg(long)]
    pub root: PathBuf,
    /// Evaluate only the images this file names (one per line: `000012`, `000012_10` or a path;
    /// `#` comments).
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// KITTI: `training` or `testing` (default: testing with --submit when present, else
    /// training); SceneFlow: `TRAIN` or `TEST` (default: TEST when present).
    #[arg(long)]
    pub subset: Option<String>,
    /// Bundled model name or weights file; repeat for several models (one table row each).
    /// Default: the embedded default model.
    #[arg(long = "model")]
    pub models: Vec<String>,
    /// Maximum disparity of the network, px at network resolution (default: the model's).
    #[arg(long)]
    pub max_disp: Option<usize>,
    #[command(flatten)]
    pub engine: EngineArgs,
    #[command(flatten)]
    pub readout: ReadoutArgs,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Run the network at 1/N of the image size; predictions are scored at full size (nearest
    /// pixel, values times N, as Middlebury's evaldisp does). The same as --scale 1/N.
    #[arg(long, conflicts_with = "scale")]
    pub downscale: Option<usize>,
    /// Resize the pair by S before the network (0.5 = half size, 1.5 = larger; in (0, 4]);
    /// predictions are scored at full size as with --downscale. --max-disp stays in network pixels.
    #[arg(long)]
    pub scale: Option<f64>,
    /// Write metrics.json, a per-image CSV (worst first), error maps and colour disparities per
    /// image, and index.html / index.md showing the worst ten.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// With --out: also write every scored prediction as PFM (`<model>/pred/<name>.pfm`).
    #[arg(long, requires = "out")]
    pub save_pred: bool,
    /// KITTI: write the benchmark's submission, DIR/disp_0/NNNNNN_10.png (16-bit, original size).
    #[arg(long)]
    pub submit: Option<PathBuf>,
    /// KITTI: score the raw predictions instead of their 1/256 px PNG quantisation.
    #[arg(long)]
    pub no_quantize: bool,
    /// Evaluate at most N images.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Print the report as JSON (totals and one entry per image) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// A dataset opened for evaluation.
struct Opened {
    dataset: Box<dyn StereoDataset>,
    protocol: Protocol,
    /// KITTI frame names in index order (to turn a split into indices without loading images).
    frames: Option<Vec<String>>,
    /// Middlebury: each scene's `ndisp` from its calib.txt.
    ndisp: HashMap<String, f32>,
}

fn kitti_split(args: &Args, version: KittiVersion) -> Result<KittiSplit> {
    let left = if version == KittiVersion::Kitti2015 { "image_2" } else { "colored_0" };
    match args.subset.as_deref() {
        Some("training") => Ok(KittiSplit::Training),
        Some("testing") => Ok(KittiSplit::Testing),
        Some(other) => bail!("--subset {other}: KITTI has training and testing"),
        None if args.submit.is_some() && args.root.join("testing").join(left).is_dir() => {
            eprintln!("stereodnn: --submit: using the testing images of {}", args.root.display());
            Ok(KittiSplit::Testing)
        }
        None => Ok(KittiSplit::Training),
    }
}

/// `ndisp` of each Middlebury scene under `root` (as the loader lists them), by scene name.
fn middlebury_ndisp(root: &Path) -> HashMap<String, f32> {
    let scenes: Vec<PathBuf> = if root.join("im0.png").is_file() {
        vec![root.to_path_buf()]
    } else {
        std::fs::read_dir(root)
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect())
            .unwrap_or_default()
    };
    let mut out = HashMap::new();
    for dir in scenes {
        let calib = dir.join("calib.txt");
        let Some(name) = dir.file_name().map(|n| n.to_string_lossy().into_owned()) else { continue };
        if let Ok(c) = stereodnn_io::calib::read_middlebury_calib(&calib) {
            if let Some(n) = c.ndisp {
                out.insert(name, n as f32);
            }
        }
    }
    out
}

fn open(args: &Args) -> Result<Opened> {
    let root = &args.root;
    let kitti = |version: KittiVersion| -> Result<Opened> {
        let ds = KittiStereo::open(root, version, kitti_split(args, version)?)?;
        let frames = ds.frames().iter().map(|f| format!("{f}_10")).collect();
        Ok(Opened {
            frames: Some(frames),
            dataset: Box::new(ds),
            protocol: Protocol::Kitti,
            ndisp: HashMap::new(),
        })
    };
    let opened = match args.dataset {
        DatasetArg::Kitti2015 => kitti(KittiVersion::Kitti2015)?,
        DatasetArg::Kitti2012 => kitti(KittiVersion::Kitti2012)?,
        DatasetArg::Middlebury => Opened {
            dataset: Box::new(Middlebury::open(root)?),
            protocol: Protocol::Middlebury,
            frames: None,
            ndisp: middlebury_ndisp(root),
        },
        DatasetArg::Sceneflow => {
            let split = match args.subset.as_deref() {
                Some(s) => s.to_string(),
                None if root.join("frames_cleanpass/TEST").is_dir() => "TEST".to_string(),
                None => "TRAIN".to_string(),
            };
            Opened {
                dataset: Box::new(SceneFlow::open(root, &split, SceneFlowPass::Clean)?),
                protocol: Protocol::Dense,
                frames: None,
                ndisp: HashMap::new(),
            }
        }
        DatasetArg::Synthetic => Opened {
            dataset: Box::new(SynthFolder::open(root)?),
            protocol: Protocol::Dense,
            frames: None,
            ndisp: HashMap::new(),
        },
        DatasetArg::Folder => Opened {
            dataset: Box::new(PairFolder::open(root)?),
            protocol: Protocol::Dense,
            frames: None,
            ndisp: HashMap::new(),
        },
    };
    if args.subset.is_some()
        && matches!(args.dataset, DatasetArg::Middlebury | DatasetArg::Synthetic | DatasetArg::Folder)
    {
        bail!("--subset applies to KITTI and SceneFlow only");
    }
    Ok(opened)
}

/// The name of a model in tables and folder names: a bundled name, or the weights file's stem.
fn model_name(spec: Option<&str>) -> String {
    match spec {
        None => "default".to_string(),
        Some(s) if ModelSource::is_embedded_name(s) => s.to_string(),
        Some(s) => {
            Path::new(s).file_stem().map_or_else(|| s.to_string(), |f| f.to_string_lossy().into_owned())
        }
    }
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    let scale = match (args.downscale, args.scale) {
        (Some(n), _) if !(1..=8).contains(&n) => bail!("--downscale {n}: must be between 1 and 8"),
        (Some(n), _) => 1.0 / n as f64,
        (None, Some(s)) => {
            crate::pair::check_scale(s)?;
            s
        }
        (None, None) => 1.0,
    };
    // A network pixel is 1/scale image pixels: how far a prediction reaches at full size.
    let full_size_px = |network_px: usize| network_px as f32 / scale as f32;
    if args.limit == Some(0) {
        bail!("--limit must be at least 1");
    }
    let is_kitti = matches!(args.dataset, DatasetArg::Kitti2015 | DatasetArg::Kitti2012);
    if args.submit.is_some() && !is_kitti {
        bail!("--submit writes the KITTI benchmark's format: use it with --dataset kitti2015 or kitti2012");
    }
    if args.submit.is_some() && args.models.len() > 1 {
        bail!("--submit takes one --model (a submission is one method's results)");
    }
    let opened = open(&args).with_context(|| format!("opening {}", args.root.display()))?;
    let dataset = opened.dataset.as_ref();

    let mut options = EvalOptions::new(opened.protocol);
    options.scale = scale;
    options.quantize_kitti = opened.protocol == Protocol::Kitti && !args.no_quantize;
    options.limit = args.limit;
    options.progress = !args.quiet;
    options.max_disp_by_image = opened.ndisp;
    if let Some(path) = &args.split {
        let names = split::read_split(path)?;
        match &opened.frames {
            Some(frames) => {
                options.indices =
                    Some(split::indices_of(frames, &names).with_context(|| path.display().to_string())?)
            }
            None => options.names = Some(names),
        }
    }

    // Load every model first: a typo in the last --model should not cost a whole run.
    let specs: Vec<Option<&str>> = if args.models.is_empty() {
        vec![None]
    } else {
        args.models.iter().map(|m| Some(m.as_str())).collect()
    };
    let (readout, refine) = (args.readout.readout()?, args.refine.refine()?);
    let engine = args.engine.choice()?;
    let mut predictors = Vec::with_capacity(specs.len());
    for spec in &specs {
        let source = ModelSource::resolve(*spec)?;
        predictors.push(
            crate::predict::load(&source, &engine, args.max_disp, readout)?
                .with_refine(refine)?
                .with_right_context(args.refine.right_context_px()),
        );
    }
    let names: Vec<String> = specs.iter().map(|s| model_name(*s)).collect();
    // The readout that applies: none when every model is an ML-argmax one.
    let soft_argmax_readout = predictors.iter().find_map(Predictor::readout);
    if !args.quiet {
        if let Some(readout) = soft_argmax_readout {
            eprintln!("stereodnn: readout of soft-argmax networks: {readout}");
        }
        eprintln!("stereodnn: refinement: {}", Refinement::label(refine));
    }
    if let Some((scene, ndisp)) = options.max_disp_by_image.iter().max_by(|a, b| a.1.total_cmp(b.1)) {
        let reach = full_size_px(predictors.iter().map(|p| p.max_disp()).min().unwrap_or(0));
        if *ndisp > reach {
            eprintln!(
                "stereodnn: note: scene {scene} has ndisp {ndisp} but the network reaches {reach} px at \
                 scale {scale}; a smaller --scale (larger --downscale) or a larger --max-disp covers it"
            );
        }
    }
    let slugs = model_slugs(&names);
    // One colour scale for every model and image: the largest disparity any model can output.
    let colour_max_px = full_size_px(predictors.iter().map(|p| p.max_disp()).max().unwrap_or(1));
    if !dataset.is_empty() {
        // The first image's size stands for the set (KITTI's widths differ by a few pixels).
        let first = options.indices.as_ref().and_then(|i| i.first().copied()).unwrap_or(0);
        let s = dataset.get(first)?;
        let (w, h) = stereodnn_data::augment::scaled_size(s.width(), s.height(), scale);
        for p in &predictors {
            crate::pair::check_memory(p, h, w, None)?;
        }
    }

    let mut submission = args.submit.as_deref().map(KittiSubmission::new).transpose()?;
    let mut reports = Vec::with_capacity(predictors.len());
    for ((predictor, name), slug) in predictors.iter_mut().zip(&names).zip(&slugs) {
        let mut opts = options.clone();
        // Middlebury without ndisp: clip at the largest disparity the network can output.
        opts.max_disp_px = Some(full_size_px(predictor.max_disp()));
        let mut writer = args
            .out
            .as_ref()
            .map(|o| ImageWriter::new(&o.join(slug), colour_max_px, args.save_pred))
            .transpose()?;
        let mut sinks: Vec<&mut dyn ImageSink> = Vec::new();
        if let Some(w) = writer.as_mut() {
            sinks.push(w);
        }
        if let Some(s) = submission.as_mut() {
            sinks.push(s);
        }
        let report = evaluate(dataset, name, |l, r| predictor.predict(l, r), &opts, &mut sinks)
            .with_context(|| format!("evaluating {} on {}", predictor.label(), dataset.name()))?;
        reports.push(report);
    }
    let mut report = EvalReport::new(reports)?;
    report.inference = stereodnn_eval::Inference {
        readout: soft_argmax_readout.map(|r| r.to_string()),
        refinement: Some(Refinement::label(refine)),
    };
    if let Some(out) = &args.out {
        write_report(out, &report, dataset, &slugs)
            .with_context(|| format!("writing the report to {}", out.display()))?;
    }
    if args.json {
        println!("{}", report.to_json()?);
    } else {
        print!("{}", report.table());
        // The filter costs about a tenth of the small network and the mirrored pair a second
        // network run, so a reader comparing ms/img with `bench` needs to know they are in.
        if let Some(m) = refine {
            println!("ms/img includes the {m}");
        }
        if let Some(out) = &args.out {
            println!("report: {}", out.join("index.html").display());
        }
    }
    if let (Some(s), Some(dir)) = (&submission, &args.submit) {
        eprintln!("stereodnn: wrote {} submission files to {}", s.written(), dir.join("disp_0").display());
    }
    Ok(())
}
