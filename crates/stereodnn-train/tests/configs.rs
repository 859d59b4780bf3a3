//! Every config in the repository runs from a clean checkout.
//!
//! Each `*.toml` under `configs/` and `models/` is loaded with the trainer's own loader (so
//! `extends` chains are resolved and every value validated), and every path it names is checked:
//!
//! - `model.init_weights` is a file in the tree, or a file that an earlier stage of the same recipe
//!   writes (its `best.safetensors` or one of its checkpoints' `weights.safetensors`);
//! - a data path under `data/` is made by a `stereodnn synth --out PATH` line in the header of this
//!   stage or an earlier one of its recipe (`scripts/curriculum.sh` runs those lines); one under
//!   `../shared/` exists (where that folder is present); any other exists in the tree.
//!
//! A recipe is the stages `configs/curriculum/<preset>-<N>[letter]-<name>.toml` of one preset, run in
//! the order of N (then the letter) by `scripts/curriculum.sh`. A config in a model folder
//! (`models/<name>/<stage>.toml`) is the config of the run that made those weights: it must be a
//! stage of a recipe, equal to it once resolved, and is checked at that stage's place. Any other
//! config is a recipe of its own.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use stereodnn_train::RunConfig;

/// A stage's place in its recipe: (preset, number, letter), from a file stem such as `tiny-4c-anneal`.
fn stage_key(stem: &str) -> Option<(String, u32, String)> {
    let mut parts = stem.splitn(3, '-');
    let preset = parts.next()?.to_string();
    let stage = parts.next()?;
    let digits: String = stage.chars().take_while(|c| c.is_ascii_digit()).collect();
    let number = digits.parse().ok()?;
    let letter = stage[digits.len()..].to_string();
    letter.chars().all(|c| c.is_ascii_lowercase()).then_some((preset, number, letter))
}

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries {
        let path = entry.unwrap().path();
        if path.is_dir() {
            toml_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "toml") {
            out.push(path);
        }
    }
}

/// The folders made by the `#   stereodnn synth ... --out DIR ...` lines of a file's header.
fn synth_outputs(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .take_while(|l| l.starts_with('#') || l.trim().is_empty())
        .filter_map(|l| l.trim_start_matches('#').trim().strip_prefix("stereodnn synth "))
        .filter_map(|args| {
            let mut words = args.split_whitespace();
            words.by_ref().find(|w| *w == "--out")?;
            words.next().map(str::to_string)
        })
        .collect()
}

/// The weights files a finished run of `cfg` leaves: its best weights and every checkpoint's.
fn run_outputs(cfg: &RunConfig) -> Vec<PathBuf> {
    let out = &cfg.run.out;
    let mut files = vec![out.join("best.safetensors")];
    let every = cfg.run.checkpoint_every;
    let checkpoints = cfg.run.steps.checked_div(every).unwrap_or(0);
    let mut steps: Vec<u64> = (1..=checkpoints).map(|k| k * every).collect();
    steps.push(cfg.run.steps);
    for s in steps {
        files.push(out.join("checkpoints").join(format!("step-{s:08}")).join("weights.safetensors"));
    }
    files
}

/// What stages before this one (and this one's header, for data) provide.
#[derive(Default, Clone)]
struct Provided {
    weights: BTreeSet<PathBuf>,
    data: BTreeSet<String>,
}

fn check_paths(root: &Path, name: &str, cfg: &RunConfig, provided: &Provided, problems: &mut Vec<String>) {
    if let Some(init) = &cfg.model.init_weights {
        if !root.join(init).is_file() && !provided.weights.contains(init) {
            problems.push(format!(
                "{name}: init_weights {} is not in the tree and no earlier stage of its recipe writes it",
                init.display()
            ));
        }
    }
    let shared = root.join("../shared");
    let sources = std::iter::once(("data.train", &cfg.data.train))
        .chain(cfg.data.val.iter().map(|v| ("data.val", v)))
        .chain(cfg.data.mix.iter().map(|m| ("data.mix", m)));
    for (key, source) in sources {
        let Some(path) = &source.path else { continue };
        let text = path.to_string_lossy();
        let ok = if text.starts_with("data/") {
            provided.data.contains(&*text)
        } else if text.starts_with("../shared/") {
            !shared.is_dir() || root.join(path).exists()
        } else {
            root.join(path).exists()
        };
        if !ok {
            problems.push(format!(
                "{name}: {key}.path {text} is neither made by a `stereodnn synth --out` line of its recipe's headers nor present"
            ));
        }
    }
}

/// Every problem with the configs under `root` (a repository checkout), one line each.
fn problems(root: &Path) -> (Vec<String>, usize) {
    let mut files = Vec::new();
    toml_files(&root.join("configs"), &mut files);
    toml_files(&root.join("models"), &mut files);
    files.sort();
    let rel = |p: &Path| p.strip_prefix(root).unwrap_or(p).display().to_string();
    let mut problems = Vec::new();
    let load = |p: &Path, problems: &mut Vec<String>| match RunConfig::load(p, &[]) {
        Ok(c) => Some(c),
        Err(e) => {
            problems.push(format!("{}: {e}", rel(p)));
            None
        }
    };

    // The recipes of configs/curriculum/, each stage with what the stages before it provide.
    let curriculum = root.join("configs/curriculum");
    let mut stages: Vec<((String, u32, String), PathBuf)> = Vec::new();
    for f in files.iter().filter(|f| f.parent() == Some(curriculum.as_path())) {
        let stem = f.file_stem().unwrap().to_string_lossy();
        match stage_key(&stem) {
            Some(key) => stages.push((key, f.clone())),
            None => problems.push(format!("{}: not named <preset>-<N>[letter]-<name>.toml", rel(f))),
        }
    }
    stages.sort();
    let mut at_stage: Vec<(PathBuf, Provided, Option<RunConfig>)> = Vec::new();
    let mut provided = Provided::default();
    let mut preset = String::new();
    for ((p, _, _), f) in &stages {
        if *p != preset {
            preset.clone_from(p);
            provided = Provided::default();
        }
        provided.data.extend(synth_outputs(f));
        let cfg = load(f, &mut problems);
        if let Some(cfg) = &cfg {
            check_paths(root, &rel(f), cfg, &provided, &mut problems);
        }
        at_stage.push((f.clone(), provided.clone(), cfg.clone()));
        if let Some(cfg) = &cfg {
            provided.weights.extend(run_outputs(cfg));
        }
    }

    for f in &files {
        if f.parent() == Some(curriculum.as_path()) {
            continue;
        }
        let name = rel(f);
        let Some(cfg) = load(f, &mut problems) else { continue };
        if f.starts_with(root.join("models")) {
            // The run config of a shipped model: a recipe's stage, checked at its place.
            let stage = curriculum.join(f.file_name().unwrap());
            match at_stage.iter().find(|(s, _, _)| *s == stage) {
                Some((_, before, recipe_cfg)) => {
                    if recipe_cfg.as_ref().is_some_and(|r| *r != cfg) {
                        problems.push(format!("{name}: differs from its recipe's stage {}", rel(&stage)));
                    }
                    check_paths(root, &name, &cfg, before, &mut problems);
                }
                None => problems.push(format!("{name}: no stage {} in configs/curriculum/", rel(&stage))),
            }
        } else {
            let own = Provided { weights: BTreeSet::new(), data: synth_outputs(f).into_iter().collect() };
            check_paths(root, &name, &cfg, &own, &mut problems);
        }
    }
    (problems, files.len())
}

#[test]
fn every_config_in_the_repository_runs_from_a_clean_checkout() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let (problems, n) = problems(&root);
    assert!(n >= 10, "only {n} configs found under configs/ and models/");
    assert!(problems.is_empty(), "{} problem(s):\n{}", problems.len(), problems.join("\n"));
}

/// The check above can fail: a recipe whose stage starts from a file nothing writes, reads data
/// nothing makes, or whose model-folder copy drifted from its stage.
#[test]
fn a_path_that_nothing_makes_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("configs/curriculum")).unwrap();
    std::fs::create_dir_all(root.join("models/m")).unwrap();
    let stage = |init: &str, data: &str, out: &str| {
        format!(
            "#   stereodnn synth --out data/made --count 4\n\n[model]\npreset = \"tiny\"\nmax_disp = 16\n{init}\n\
             [data.train]\nkind = \"synth\"\npath = \"{data}\"\nholdout = 0.1\n\n[run]\nsteps = 200\nout = \"{out}\"\n"
        )
    };
    let write = |p: &str, t: String| std::fs::write(root.join(p), t).unwrap();
    write("configs/curriculum/tiny-1-a.toml", stage("", "data/made", "runs/tiny-1-a"));
    write(
        "configs/curriculum/tiny-2-b.toml",
        stage(
            "init_weights = \"runs/tiny-1-a/checkpoints/step-00000200/weights.safetensors\"",
            "data/made",
            "runs/tiny-2-b",
        ),
    );
    assert_eq!(problems(root).0, Vec::<String>::new());

    write(
        "configs/curriculum/tiny-3-c.toml",
        stage("init_weights = \"runs/tiny-9-later/best.safetensors\"", "data/never-made", "runs/tiny-3-c"),
    );
    write("models/m/tiny-2-b.toml", stage("", "data/made", "runs/elsewhere"));
    let (found, _) = problems(root);
    assert_eq!(found.len(), 3, "{found:#?}");
    assert!(found[0].contains("tiny-3-c.toml: init_weights runs/tiny-9-later"), "{}", found[0]);
    assert!(found[1].contains("tiny-3-c.toml: data.train.path data/never-made"), "{}", found[1]);
    assert!(found[2].contains("models/m/tiny-2-b.toml: differs from its recipe's stage"), "{}", found[2]);
}
