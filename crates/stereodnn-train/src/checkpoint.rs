//! Checkpoints that survive SIGKILL and resume exactly.
//!
//! Layout of a run directory:
//!
//! ```text
//! <out>/
//!   config.toml               the run's config
//!   train.jsonl               one JSON object per step ("train") and per validation ("val")
//!   curves.png                loss and validation curves
//!   best.safetensors          best weights so far by validation D1 (loadable by `infer`)
//!   best.json                 step, D1 and EPE of best.safetensors
//!   checkpoints/
//!     latest                  name of the newest complete checkpoint (written atomically)
//!     step-00000200/
//!       weights.safetensors   stereodnn_model::weights format (loadable by `infer`)
//!       optimizer.bpk         Burn's Adam record (burnpack), keyed by parameter id
//!       param_ids.json        the parameter ids in module order (the optimizer record's keys)
//!       state.json            step, seed, data order, best-so-far, format version
//!       config.toml           the run's config
//! ```
//!
//! A checkpoint is written into `checkpoints/.tmp-step-…-<pid>`, every file fsynced, the directory
//! fsynced, renamed to `step-…` (atomic on POSIX), the parent fsynced, then `latest` replaced
//! atomically. A kill at any moment leaves either the previous or the new checkpoint complete; a
//! left-over `.tmp-*` directory is ignored and removed by the next save. Only the newest
//! `keep` checkpoints are kept.
//!
//! Resuming: the data batch of a step is a pure function of `(seed, step)` (data contract), and the
//! loop uses no other randomness after the weight initialisation, so the step and the seed are the
//! whole data-order and RNG state. Burn's optimizer record is keyed by the random `ParamId`s of the
//! module that was trained; `param_ids.json` lets [`restore_param_ids`] give the reloaded network the
//! same ids, so the Adam moments attach to the right tensors.

use crate::config::RunConfig;
use crate::TrainError;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use stereodnn_model::{weights, StereoNet, WeightsMeta};

/// Version of the checkpoint layout.
pub const CHECKPOINT_FORMAT: u32 = 1;
/// Name of the checkpoints folder inside a run directory.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// Name of the pointer file to the newest checkpoint.
pub const LATEST: &str = "latest";
/// Name of the network's weights file inside a checkpoint (docs/WEIGHTS.md).
pub const WEIGHTS_FILE: &str = "weights.safetensors";

/// Best-so-far validation result.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestRecord {
    /// Step after which the weights were taken.
    pub step: u64,
    /// Validation D1-all, %.
    pub d1_pct: f64,
    /// Validation EPE, px.
    pub epe_px: f64,
}

/// `state.json`: everything but tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// [`CHECKPOINT_FORMAT`].
    pub format_version: u32,
    /// Optimisation steps done (the next step to run).
    pub step: u64,
    /// Seed of the initialisation and of the data order.
    pub seed: u64,
    /// Data order: the next batch is `BatchLoader::batch(data_next_step)` with `seed`.
    pub data_next_step: u64,
    /// Learning rate of the last step done.
    pub lr: f64,
    /// Best validation so far.
    pub best: Option<BestRecord>,
    /// Wall-clock seconds of training done before this checkpoint (all sessions).
    pub elapsed_s: f64,
    /// Model preset.
    pub preset: String,
    /// Max disparity.
    pub max_disp: usize,
}

/// A checkpoint read back from disk.
pub struct LoadedCheckpoint {
    /// Where it was read from.
    pub dir: PathBuf,
    /// The network, with the parameter ids of the run that saved it.
    pub net: StereoNet,
    /// The optimizer with its state.
    pub optim: ModuleOptimizer,
    /// The state.
    pub state: TrainState,
    /// The config saved with it.
    pub config: RunConfig,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::io(path, e)
}

fn ck_err(path: &Path, reason: impl Into<String>) -> TrainError {
    TrainError::Checkpoint { path: path.to_path_buf(), reason: reason.into() }
}

/// The name of the checkpoint of `step`.
pub fn checkpoint_name(step: u64) -> String {
    format!("step-{step:08}")
}

struct IdCollector(Vec<u64>);

impl ModuleVisitor for IdCollector {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id.val());
    }
}

/// The parameter ids of `net` in module order.
pub fn param_ids(net: &StereoNet) -> Vec<u64> {
    let mut c = IdCollector(Vec::new());
    net.visit(&mut c);
    c.0
}

struct IdSetter<'a> {
    ids: &'a [u64],
    next: usize,
}

impl ModuleMapper for IdSetter<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, value, mapper) = param.consume();
        let id = self.ids.get(self.next).map(|&v| ParamId::from(v)).unwrap_or(id);
        self.next += 1;
        Param::from_mapped_value(id, value, mapper)
    }
}

/// Gives the parameters of `net` the ids `ids` (module order), as saved by [`param_ids`].
pub fn restore_param_ids(net: StereoNet, ids: &[u64], path: &Path) -> Result<StereoNet, TrainError> {
    let n = param_ids(&net).len();
    if n != ids.len() {
        return Err(ck_err(path, format!("{} parameter ids for a network with {n} parameters", ids.len())));
    }
    let mut setter = IdSetter { ids, next: 0 };
    Ok(net.map(&mut setter))
}

fn sync_dir(path: &Path) -> Result<(), TrainError> {
    // Directories can be opened and fsynced on Unix; elsewhere this is a no-op.
    #[cfg(unix)]
    {
        std::fs::File::open(path).and_then(|f| f.sync_all()).map_err(io(path))?;
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    use std::io::Write;
    let mut f = std::fs::File::create(path).map_err(io(path))?;
    f.write_all(bytes).map_err(io(path))?;
    f.sync_all().map_err(io(path))
}

fn fsync_file(path: &Path) -> Result<(), TrainError> {
    std::fs::OpenOptions::new().read(true).open(path).and_then(|f| f.sync_all()).map_err(io(path))
}

/// Writes a checkpoint of `net`, `optim` and `state` under `run_dir/checkpoints`, atomically, then
/// keeps only the newest `keep`. Returns the checkpoint directory.
pub fn save_checkpoint(
    run_dir: &Path,
    net: &StereoNet,
    optim: &ModuleOptimizer,
    state: &TrainState,
    config: &RunConfig,
    keep: usize,
) -> Result<PathBuf, TrainError> {
    let root = run_dir.join(CHECKPOINTS_DIR);
    let (name, tmp) = begin_checkpoint(&root, state.step)?;

    let meta = WeightsMeta::for_config(net.config())
        .with_extra(weights::KEY_TRAIN_STEP, state.step.to_string())
        .with_extra(weights::KEY_TRAIN_SEED, state.seed.to_string());
    let weights_path = tmp.join(WEIGHTS_FILE);
    weights::save(net, &weights_path, &meta).map_err(|e| TrainError::Model(e.to_string()))?;
    let optim_path = tmp.join("optimizer.bpk");
    optim.save(&optim_path).map_err(|e| ck_err(&optim_path, format!("saving the optimizer state: {e}")))?;
    fsync_file(&optim_path)?;
    let ids = serde_json::to_vec(&param_ids(net)).map_err(|e| ck_err(&tmp, e.to_string()))?;
    write_synced(&tmp.join("param_ids.json"), &ids)?;
    write_synced(&tmp.join("config.toml"), config.to_toml_string()?.as_bytes())?;
    let state_json = serde_json::to_vec_pretty(state).map_err(|e| ck_err(&tmp, e.to_string()))?;
    write_synced(&tmp.join("state.json"), &state_json)?;
    let dest = commit_checkpoint(&root, &name, &tmp)?;
    prune(&root, keep)?;
    Ok(dest)
}

/// A checkpoint of step `step` begun under `root` (created if missing): its folder name and a
/// fresh temporary folder to write it in (a leftover of a crashed writer removed). The writer
/// fills the folder, then [`commit_checkpoint`] puts it in place, so that a checkpoint folder
/// under its own name is always complete.
pub fn begin_checkpoint(root: &Path, step: u64) -> Result<(String, PathBuf), TrainError> {
    std::fs::create_dir_all(root).map_err(io(root))?;
    let name = checkpoint_name(step);
    let tmp = root.join(format!(".tmp-{name}-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir(&tmp).map_err(io(&tmp))?;
    Ok((name, tmp))
}

/// The filled temporary folder `tmp` of [`begin_checkpoint`] renamed to `root/name` (replacing a
/// checkpoint of the same step), synced, and named in `root/latest`. Returns the checkpoint's
/// folder.
pub fn commit_checkpoint(root: &Path, name: &str, tmp: &Path) -> Result<PathBuf, TrainError> {
    sync_dir(tmp)?;
    let dest = root.join(name);
    if dest.exists() {
        // Same step saved twice (e.g. Ctrl-C right after a periodic save): replace it.
        std::fs::remove_dir_all(&dest).map_err(io(&dest))?;
    }
    std::fs::rename(tmp, &dest).map_err(io(&dest))?;
    sync_dir(root)?;
    stereodnn_io::atomic::write_atomic(&root.join(LATEST), format!("{name}\n").as_bytes())?;
    sync_dir(root)?;
    Ok(dest)
}

/// Complete checkpoints under `root`, oldest first.
pub fn list_checkpoints(root: &Path) -> Result<Vec<(u64, PathBuf)>, TrainError> {
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(root) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(TrainError::io(root, e)),
    };
    for entry in entries {
        let entry = entry.map_err(io(root))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(step) = name.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok()) {
            if entry.path().join("state.json").is_file() {
                out.push((step, entry.path()));
            }
        }
    }
    out.sort();
    Ok(out)
}

fn prune(root: &Path, keep: usize) -> Result<(), TrainError> {
    let all = list_checkpoints(root)?;
    if all.len() > keep {
        for (_, dir) in &all[..all.len() - keep] {
            std::fs::remove_dir_all(dir).map_err(io(dir))?;
        }
    }
    // Left-overs of saves killed half-way (other processes' temp dirs are theirs until they finish,
    // but a run directory has one writer).
    for entry in std::fs::read_dir(root).map_err(io(root))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(".tmp-step-") && !name.ends_with(&format!("-{}", std::process::id())) {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
    Ok(())
}

/// The folder holding the checkpoints of `path`: its `checkpoints` folder when `path` is a run
/// directory, else `path` itself (a `checkpoints` folder).
pub fn checkpoints_root(path: &Path) -> PathBuf {
    if path.join(CHECKPOINTS_DIR).is_dir() {
        path.join(CHECKPOINTS_DIR)
    } else {
        path.to_path_buf()
    }
}

/// Finds the checkpoint to resume from: `path` may be a checkpoint directory, a `checkpoints`
/// folder or a run directory. Uses `latest` when it names a complete checkpoint, otherwise the
/// newest complete one.
pub fn find_checkpoint(path: &Path) -> Result<PathBuf, TrainError> {
    if path.join("state.json").is_file() {
        return Ok(path.to_path_buf());
    }
    let root = checkpoints_root(path);
    if !root.is_dir() {
        return Err(ck_err(path, "not a run directory, a checkpoints folder or a checkpoint"));
    }
    if let Ok(text) = std::fs::read_to_string(root.join(LATEST)) {
        let dir = root.join(text.trim());
        if !text.trim().is_empty() && dir.join("state.json").is_file() {
            return Ok(dir);
        }
    }
    list_checkpoints(&root)?
        .pop()
        .map(|(_, dir)| dir)
        .ok_or_else(|| ck_err(path, "no complete checkpoint found"))
}

/// Reads the checkpoint in `dir` (see [`find_checkpoint`]) onto `device`.
///
/// `optim` is a fresh optimizer of the run's settings; its state is replaced by the saved one.
pub fn load_checkpoint(
    dir: &Path,
    device: &Device,
    optim: ModuleOptimizer,
) -> Result<LoadedCheckpoint, TrainError> {
    let state_path = dir.join("state.json");
    let state: TrainState = serde_json::from_slice(&std::fs::read(&state_path).map_err(io(&state_path))?)
        .map_err(|e| ck_err(&state_path, e.to_string()))?;
    if state.format_version != CHECKPOINT_FORMAT {
        return Err(ck_err(
            &state_path,
            format!("format version {} (this build reads {CHECKPOINT_FORMAT})", state.format_version),
        ));
    }
    let config_path = dir.join("config.toml");
    let config = RunConfig::load(&config_path, &[])?;
    let weights_path = dir.join(WEIGHTS_FILE);
    let (net, _meta) = weights::load(&weights_path, device).map_err(|e| TrainError::Model(e.to_string()))?;
    let ids_path = dir.join("param_ids.json");
    let ids: Vec<u64> = serde_json::from_slice(&std::fs::read(&ids_path).map_err(io(&ids_path))?)
        .map_err(|e| ck_err(&ids_path, e.to_string()))?;
    let net = restore_param_ids(net, &ids, &ids_path)?;
    let optim_path = dir.join("optimizer.bpk");
    let optim = optim.load(&optim_path).map_err(|e| ck_err(&optim_path, format!("optimizer state: {e}")))?;
    Ok(LoadedCheckpoint { dir: dir.to_path_buf(), net, optim, state, config })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_model::Preset;

    #[test]
    fn find_checkpoint_ignores_temp_dirs_and_falls_back_when_latest_is_stale() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join(CHECKPOINTS_DIR);
        for s in [2u64, 4] {
            let d = root.join(checkpoint_name(s));
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("state.json"), "{}").unwrap();
        }
        // A save killed half-way: no state.json, or a temp name.
        std::fs::create_dir_all(root.join(checkpoint_name(6))).unwrap();
        std::fs::create_dir_all(root.join(".tmp-step-00000008-1")).unwrap();
        assert_eq!(find_checkpoint(dir.path()).unwrap(), root.join(checkpoint_name(4)));
        std::fs::write(root.join(LATEST), "step-00000002\n").unwrap();
        assert_eq!(find_checkpoint(dir.path()).unwrap(), root.join(checkpoint_name(2)));
        std::fs::write(root.join(LATEST), "step-00000006\n").unwrap();
        assert_eq!(find_checkpoint(&root).unwrap(), root.join(checkpoint_name(4)));
        assert_eq!(find_checkpoint(&root.join(checkpoint_name(2))).unwrap(), root.join(checkpoint_name(2)));
        assert!(find_checkpoint(&dir.path().join("nothing")).is_err());
        let steps: Vec<u64> = list_checkpoints(&root).unwrap().into_iter().map(|(s, _)| s).collect();
        assert_eq!(steps, vec![2, 4]);
    }

    #[test]
    fn param_ids_survive_a_weights_round_trip_and_keep_the_optimizer_state() {
        use burn::optim::GradientsParams;
        let device = Device::flex().autodiff();
        let net = stereodnn_model::StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let left = Tensor::<4>::ones([1, 3, 16, 16], &device);
        let out = net.forward(left.clone(), left.clone() * 0.5);
        let grads = GradientsParams::from_grads(out.left_px.mean().backward(), &net);
        let mut optim = crate::trainer::optimizer(&crate::config::RunConfig::from_toml_str(EXAMPLE).unwrap());
        let net = optim.step(1e-3, net, grads);
        let dir = tempfile::tempdir().unwrap();
        let cfg = crate::config::RunConfig::from_toml_str(EXAMPLE).unwrap();
        let state = TrainState {
            format_version: CHECKPOINT_FORMAT,
            step: 1,
            seed: 42,
            data_next_step: 1,
            lr: 1e-3,
            best: None,
            elapsed_s: 0.0,
            preset: "tiny".into(),
            max_disp: 8,
        };
        for keep in [1, 1] {
            save_checkpoint(dir.path(), &net, &optim, &state, &cfg, keep).unwrap();
        }
        let ck = find_checkpoint(dir.path()).unwrap();
        let fresh = crate::trainer::optimizer(&cfg);
        let loaded = load_checkpoint(&ck, &device, fresh).unwrap();
        assert_eq!(param_ids(&loaded.net), param_ids(&net));
        assert_eq!(loaded.state, state);
        assert_eq!(loaded.optim.to_record().len(), optim.to_record().len());
        assert!(!optim.to_record().is_empty());
        // Without the ids, the record would not match any parameter of a reloaded network.
        let (plain, _) = weights::load(ck.join("weights.safetensors"), &device).unwrap();
        assert!(param_ids(&plain).iter().all(|id| !param_ids(&net).contains(id)));
        assert!(restore_param_ids(plain, &[1, 2, 3], &ck).is_err());
        assert_eq!(list_checkpoints(&dir.path().join(CHECKPOINTS_DIR)).unwrap().len(), 1);
    }

    const EXAMPLE: &str =
        "[model]\npreset = \"tiny\"\nmax_disp = 8\n[data.train]\nkind = \"synthetic\"\ncount = 1\n\
        [data.val]\nkind = \"synthetic\"\ncount = 1\n[batch]\ncrop_width = 16\ncrop_height = 16\n";
}
