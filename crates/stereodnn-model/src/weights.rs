//! Weights files: safetensors with the tensor names and metadata of docs/WEIGHTS.md.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::TensorData;
use safetensors::tensor::{Dtype, TensorView};

use crate::config::{CostVolumeKind, Preset, StereoNetConfig};
use crate::error::ModelError;
use crate::net::StereoNet;

use stereodnn_core::weights_format::{WeightsError, WeightsFile, WeightsHeader};
pub use stereodnn_core::weights_format::{
    FORMAT_VERSION, INPUT_RGB01, KEY_COST_VOLUME, KEY_FORMAT_VERSION, KEY_INPUT, KEY_MAX_DISP, KEY_PRESET,
};

/// A weights-format error of the file at `path`, as this crate's error (`preset`: the network the
/// tensors were read for).
fn weights_error(e: WeightsError, path: &Path, preset: &str) -> ModelError {
    let path = path.to_path_buf();
    match e {
        WeightsError::Format { reason } => ModelError::Format { path, reason },
        WeightsError::Metadata { key, reason } => ModelError::Metadata { path, key: key.to_string(), reason },
        WeightsError::UnknownPreset(e) => {
            ModelError::Metadata { path, key: KEY_PRESET.to_string(), reason: format!("is invalid: {e}") }
        }
        WeightsError::InvalidMaxDisparity(e) => {
            ModelError::Metadata { path, key: KEY_MAX_DISP.to_string(), reason: format!("is invalid: {e}") }
        }
        WeightsError::MissingTensor { name } => {
            ModelError::MissingTensor { path, preset: preset.to_string(), name }
        }
        WeightsError::TensorDtype { name, dtype } => {
            ModelError::TensorMismatch { path, name, found: dtype, expected: "F32".to_string() }
        }
        WeightsError::TensorShape { name, expected, found } => ModelError::TensorMismatch {
            path,
            name,
            found: format!("F32 {found:?}"),
            expected: format!("F32 {expected:?}"),
        },
        WeightsError::NonFinite { name, count, .. } => ModelError::NonFinite { path, name, count },
    }
}

/// What a weights file says about its network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WeightsMeta {
    /// The network structure.
    pub preset: Preset,
    /// Maximum disparity D.
    pub max_disp: usize,
    /// Input normalization (always [`INPUT_RGB01`] in format 1).
    pub input: String,
    /// The cost volume where it differs from the preset's (a training variant), else `None`.
    pub cost_volume: Option<CostVolumeKind>,
    /// Every other metadata key, e.g. training information ([`KEY_TRAIN_STEP`]); kept as is, so
    /// a file read and written again says what it said.
    pub extra: BTreeMap<String, String>,
}

impl WeightsMeta {
    /// Metadata for a network of `config`, no extra keys.
    pub fn for_config(config: &StereoNetConfig) -> Self {
        Self {
            preset: config.preset,
            max_disp: config.max_disp,
            input: INPUT_RGB01.to_string(),
            cost_volume: (config.cost_volume
                != StereoNetConfig::preset(config.preset, config.max_disp).cost_volume)
                .then_some(config.cost_volume),
            extra: BTreeMap::new(),
        }
    }

    /// The same metadata with one extra key.
    pub fn with_extra(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.extra.insert(key.into(), value.into());
        self
    }

    /// The configuration of the network the file holds (fused first layer on).
    pub fn config(&self) -> StereoNetConfig {
        let mut config = StereoNetConfig::preset(self.preset, self.max_disp);
        if let Some(kind) = self.cost_volume {
            config.cost_volume = kind;
        }
        config
    }

    fn to_map(&self) -> HashMap<String, String> {
        let mut map: HashMap<String, String> = self.extra.clone().into_iter().collect();
        map.insert(KEY_FORMAT_VERSION.into(), FORMAT_VERSION.into());
        map.insert(KEY_PRESET.into(), self.preset.to_string());
        map.insert(KEY_MAX_DISP.into(), self.max_disp.to_string());
        map.insert(KEY_INPUT.into(), self.input.clone());
        if let Some(kind) = self.cost_volume {
            map.insert(KEY_COST_VOLUME.into(), kind.name().into());
        }
        map
    }

    fn from_header(header: WeightsHeader) -> Self {
        let WeightsHeader { preset, max_disp, cost_volume, extra } = header;
        Self { preset, max_disp: max_disp.px(), input: INPUT_RGB01.to_string(), cost_volume, extra }
    }
}

/// A named float tensor of a network: `(name, shape, values)` in C order.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

struct Collector {
    path: Vec<String>,
    tensors: Vec<NamedTensor>,
}

impl ModuleVisitor for Collector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let tensor = param.val();
        let shape = tensor.dims().to_vec();
        // Parameters are f32 on every backend we build; convert in case a backend stores another dtype.
        let values = tensor.into_data().try_into_vec_as::<f32>().unwrap_or_default();
        self.tensors.push((self.path.join("."), shape, values));
    }
}

/// All float parameters of `net` with their weight names (docs/WEIGHTS.md), in module order.
pub fn named_tensors(net: &StereoNet) -> Vec<NamedTensor> {
    let mut collector = Collector { path: Vec::new(), tensors: Vec::new() };
    net.visit(&mut collector);
    collector.tensors
}

/// The safetensors bytes of `net` with `meta`.
pub fn to_bytes(net: &StereoNet, meta: &WeightsMeta) -> Result<Vec<u8>, ModelError> {
    let config = net.config();
    let write_err = |reason: String| ModelError::Write { path: PathBuf::from("<memory>"), reason };
    if meta.preset != config.preset || meta.max_disp != config.max_disp {
        return Err(write_err(format!(
            "metadata says {} D={}, the network is {} D={}",
            meta.preset, meta.max_disp, config.preset, config.max_disp
        )));
    }
    if meta.config().with_fused_first_layer(config.fused_first_layer) != *config {
        return Err(write_err(format!(
            "the network's structure differs from preset {}; format {FORMAT_VERSION} stores presets only",
            config.preset
        )));
    }
    serialize(named_tensors(net), meta).map_err(write_err)
}

/// The safetensors bytes of `tensors` with `meta`; the error says which tensor failed.
fn serialize(tensors: Vec<NamedTensor>, meta: &WeightsMeta) -> Result<Vec<u8>, String> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(name, shape, values)| (name, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect()))
        .collect();
    let mut views = Vec::with_capacity(bytes.len());
    for (name, shape, data) in &bytes {
        let view =
            TensorView::new(Dtype::F32, shape.clone(), data).map_err(|e| format!("tensor {name}: {e}"))?;
        views.push((name.clone(), view));
    }
    let map = meta.to_map();
    let mut bytes = safetensors::serialize(views, Some(map.clone())).map_err(|e| e.to_string())?;
    sort_metadata(&mut bytes, &map)?;
    Ok(bytes)
}

/// Rewrites the header's `__metadata__` object of `bytes` (safetensors, as just written from
/// `map`) with its keys in sorted order, so that one network and one metadata always give the
/// same bytes: safetensors writes the map in the `HashMap`'s random order, which made two
/// `average` runs of the same files differ. Any order of one map's entries has the same length, so
/// the header's size and every tensor offset stay as they are.
fn sort_metadata(bytes: &mut [u8], map: &HashMap<String, String>) -> Result<(), String> {
    const PREFIX: &[u8] = b"{\"__metadata__\":";
    let sorted: BTreeMap<&String, &String> = map.iter().collect();
    let sorted = serde_json::to_vec(&sorted).map_err(|e| e.to_string())?;
    let (start, end) = (8 + PREFIX.len(), 8 + PREFIX.len() + sorted.len());
    let written = bytes.get(8..end).filter(|h| h.starts_with(PREFIX)).map(|h| &h[PREFIX.len()..]);
    // The bytes being replaced must hold exactly this map, whatever its order.
    let same = written
        .and_then(|w| serde_json::from_slice::<HashMap<String, String>>(w).ok())
        .is_some_and(|w| w == *map);
    if !same {
        return Err("safetensors wrote its header in an unexpected layout (metadata not first)".into());
    }
    bytes[start..end].copy_from_slice(&sorted);
    Ok(())
}

/// Metadata key of an averaged file: how many files it is the mean of.
pub const KEY_AVERAGE_COUNT: &str = "stereodnn.average.count";
/// Metadata key of an averaged file: the training steps of its sources, comma-separated, where
/// every source is a training checkpoint (`stereodnn.train.step`).
pub const KEY_AVERAGE_STEPS: &str = "stereodnn.average.steps";
/// Metadata key of a training checkpoint's weights: its step.
pub const KEY_TRAIN_STEP: &str = "stereodnn.train.step";
/// Metadata key of a training checkpoint's weights: the run's seed.
pub const KEY_TRAIN_SEED: &str = "stereodnn.train.seed";

/// The mean of several weights files of one network: every tensor is the element-wise mean of
/// that tensor over `paths` (accumulated in f64, so the order of the files does not matter).
///
/// Averaging the last checkpoints of a run (Polyak averaging) smooths out the noise of its last
/// steps; averaging a fine-tuned model with its base (a "model soup") keeps part of each. Each
/// file is checked as [`load`] checks it, and all must hold the same network (preset and cost
/// volume); the error names the first file that differs. The weights do not depend on D, so files
/// trained at different D average too: the mean records the largest. Returns the bytes of the mean
/// (a valid weights file, checked by reading it back) and its metadata, with
/// [`KEY_AVERAGE_COUNT`] and, where known, [`KEY_AVERAGE_STEPS`].
pub fn average(paths: &[PathBuf], device: &Device) -> Result<(Vec<u8>, WeightsMeta), ModelError> {
    let Some((first_path, rest)) = paths.split_first() else {
        return Err(ModelError::Average { reason: "no weights files given".to_string() });
    };
    // One file's metadata, tensors and training step (if it is a checkpoint).
    let read = |path: &PathBuf| -> Result<(WeightsMeta, Vec<NamedTensor>, Option<String>), ModelError> {
        let (net, meta) = from_bytes(&read_file(path)?, device, path)?;
        let step = meta.extra.get(KEY_TRAIN_STEP).cloned();
        Ok((meta, named_tensors(&net), step))
    };
    let describe = |m: &WeightsMeta| {
        let volume = m.cost_volume.map(|k| format!(" ({} volume)", k.name())).unwrap_or_default();
        format!("{}{volume}", m.preset)
    };
    let (mut meta, tensors, step) = read(first_path)?;
    let mut steps: Vec<String> = step.into_iter().collect();
    let mut sums: Vec<(String, Vec<usize>, Vec<f64>)> =
        tensors.into_iter().map(|(n, s, v)| (n, s, v.into_iter().map(f64::from).collect())).collect();
    for path in rest {
        let (other, tensors, step) = read(path)?;
        if (other.preset, other.cost_volume) != (meta.preset, meta.cost_volume) {
            return Err(ModelError::Average {
                reason: format!(
                    "{} holds {}, {} holds {}: only files of one network can be averaged",
                    path.display(),
                    describe(&other),
                    first_path.display(),
                    describe(&meta)
                ),
            });
        }
        steps.extend(step);
        meta.max_disp = meta.max_disp.max(other.max_disp);
        // Same network, so the same names in the same module order.
        for ((_, _, sum), (_, _, values)) in sums.iter_mut().zip(tensors) {
            for (acc, v) in sum.iter_mut().zip(values) {
                *acc += f64::from(v);
            }
        }
    }
    let count = paths.len() as f64;
    let mean: Vec<NamedTensor> = sums
        .into_iter()
        .map(|(name, shape, sum)| (name, shape, sum.into_iter().map(|v| (v / count) as f32).collect()))
        .collect();
    meta.extra.clear();
    meta = meta.with_extra(KEY_AVERAGE_COUNT, paths.len().to_string());
    if steps.len() == paths.len() {
        meta = meta.with_extra(KEY_AVERAGE_STEPS, steps.join(","));
    }
    let out = Path::new("<average>");
    let bytes =
        serialize(mean, &meta).map_err(|reason| ModelError::Write { path: out.to_path_buf(), reason })?;
    from_bytes(&bytes, device, out)?;
    Ok((bytes, meta))
}

/// Writes `net` with `meta` to `path` (atomically: a failed write leaves `path` untouched).
pub fn save(net: &StereoNet, path: impl AsRef<Path>, meta: &WeightsMeta) -> Result<(), ModelError> {
    let path = path.as_ref();
    let bytes = to_bytes(net, meta).map_err(|e| match e {
        ModelError::Write { reason, .. } => ModelError::Write { path: path.to_path_buf(), reason },
        other => other,
    })?;
    stereodnn_io::atomic::write_atomic(path, &bytes)
        .map_err(|e| ModelError::Write { path: path.to_path_buf(), reason: e.to_string() })
}

fn read_file(path: &Path) -> Result<Vec<u8>, ModelError> {
    std::fs::read(path).map_err(|source| ModelError::Io { action: "read", path: path.to_path_buf(), source })
}

fn parse_meta(bytes: &[u8], path: &Path) -> Result<WeightsMeta, ModelError> {
    let header =
        stereodnn_core::weights_format::read_header(bytes).map_err(|e| weights_error(e, path, ""))?;
    Ok(WeightsMeta::from_header(header))
}

/// Reads only the metadata of a weights file.
pub fn read_meta(path: impl AsRef<Path>) -> Result<WeightsMeta, ModelError> {
    let path = path.as_ref();
    parse_meta(&read_file(path)?, path)
}

struct Loader<'a> {
    path: Vec<String>,
    file: &'a WeightsFile<'a>,
    file_path: &'a Path,
    preset: String,
    device: Device,
    used: Vec<String>,
    error: Option<ModelError>,
}

impl Loader<'_> {
    fn load<const D: usize>(&mut self, name: &str, expected: [usize; D]) -> Result<Tensor<D>, ModelError> {
        let values = self.file.tensor(name, &expected);
        if !matches!(values, Err(WeightsError::MissingTensor { .. })) {
            self.used.push(name.to_string());
        }
        let values = values.map_err(|e| weights_error(e, self.file_path, &self.preset))?;
        Ok(Tensor::from_data(TensorData::new(values, expected), &self.device))
    }
}

impl ModuleMapper for Loader<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if self.error.is_some() {
            return param;
        }
        let name = self.path.join(".");
        let expected: [usize; D] = param.val().dims();
        match self.load(&name, expected) {
            Ok(tensor) => {
                let id = param.id;
                param.transform_for_load(tensor, id)
            }
            Err(err) => {
                self.error = Some(err);
                param
            }
        }
    }
}

/// A network from safetensors bytes (`path` is only used in error messages).
pub fn from_bytes(
    bytes: &[u8],
    device: &Device,
    path: &Path,
) -> Result<(StereoNet, WeightsMeta), ModelError> {
    let file = WeightsFile::parse(bytes).map_err(|e| weights_error(e, path, ""))?;
    let meta = WeightsMeta::from_header(file.header().clone());
    let net = meta.config().try_init(device)?;
    let mut loader = Loader {
        path: Vec::new(),
        file: &file,
        file_path: path,
        preset: meta.preset.to_string(),
        device: device.clone(),
        used: Vec::new(),
        error: None,
    };
    let net = net.map(&mut loader);
    if let Some(err) = loader.error {
        return Err(err);
    }
    if let Some(name) = file.unexpected(|n| loader.used.iter().any(|u| u == n)) {
        return Err(ModelError::UnexpectedTensor {
            path: path.to_path_buf(),
            preset: meta.preset.to_string(),
            name,
        });
    }
    Ok((net, meta))
}

/// Reads a network and its metadata from `path`.
pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<(StereoNet, WeightsMeta), ModelError> {
    let path = path.as_ref();
    from_bytes(&read_file(path)?, device, path)
}

/// [`load`], failing with [`ModelError::WrongPreset`] unless the file holds `expected`.
pub fn load_preset(
    path: impl AsRef<Path>,
    device: &Device,
    expected: Preset,
) -> Result<(StereoNet, WeightsMeta), ModelError> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    let meta = parse_meta(&bytes, path)?;
    if meta.preset != expected {
        return Err(ModelError::WrongPreset {
            path: path.to_path_buf(),
            expected: expected.to_string(),
            found: meta.preset.to_string(),
        });
    }
    from_bytes(&bytes, device, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;
    use safetensors::tensor::SafeTensors;

    fn tmp() -> tempfile::TempDir {
        tempfile::tempdir().unwrap()
    }

    /// A training variant (tiny with a correlation volume) keeps its cost volume through a file;
    /// preset files carry no such key.
    #[test]
    fn cost_volume_variant_round_trips() {
        let device = Device::flex();
        let mut config = StereoNetConfig::preset(Preset::Tiny, 8);
        let plain = WeightsMeta::for_config(&config);
        assert_eq!(plain.cost_volume, None);
        assert!(!plain.to_map().contains_key(KEY_COST_VOLUME));
        config.cost_volume = CostVolumeKind::Correlation;
        let net = config.init(&device);
        let meta = WeightsMeta::for_config(&config);
        assert_eq!(meta.cost_volume, Some(CostVolumeKind::Correlation));
        let bytes = to_bytes(&net, &meta).unwrap();
        let (back, back_meta) = from_bytes(&bytes, &device, Path::new("variant.safetensors")).unwrap();
        assert_eq!(back_meta, meta);
        assert_eq!(back.config().cost_volume, CostVolumeKind::Correlation);
        // A file that says concat for a correlation network's tensors is refused.
        let wrong = to_bytes(&net, &WeightsMeta::for_config(&StereoNetConfig::preset(Preset::Tiny, 8)));
        assert!(wrong.is_err());
    }

    #[test]
    fn names_follow_the_contract() {
        let device = Device::flex();
        let names = |p: Preset| -> Vec<String> {
            named_tensors(&StereoNetConfig::preset(p, 8).init(&device)).into_iter().map(|t| t.0).collect()
        };
        let baseline = names(Preset::Baseline);
        for n in [
            "features.conv1.weight",
            "features.blocks.7.conv_b.bias",
            "features.conv_out.weight",
            "matching.down.0.conv_a.weight",
            "matching.down.3.conv_c.weight",
            "matching.mid.conv_b.bias",
            "matching.up.3.deconv.weight",
            "upsampler.deconv.weight",
        ] {
            assert!(baseline.iter().any(|x| x == n), "baseline lacks {n}: {baseline:?}");
        }
        let tiny = names(Preset::Tiny);
        assert!(tiny.iter().any(|x| x == "features.convs.3.weight"));
        assert!(!tiny.iter().any(|x| x.starts_with("features.blocks") || x.starts_with("features.conv_out")));
        let ml = names(Preset::MlArgmax);
        assert!(ml.iter().any(|x| x == "aggregator.convs.4.weight"));
        assert_eq!(names(Preset::NoBottleneck).iter().filter(|x| x.starts_with("matching.")).count(), 4);
        // Shapes: conv [out, in, k..], deconv [in, out, k..].
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let t = named_tensors(&net);
        let shape = |n: &str| t.iter().find(|x| x.0 == n).unwrap().1.clone();
        assert_eq!(shape("matching.down.0.conv_a.weight"), vec![16, 64, 3, 3, 3]);
        assert_eq!(shape("matching.up.1.deconv.weight"), vec![64, 32, 3, 3, 3]);
        assert_eq!(shape("upsampler.deconv.weight"), vec![16, 1, 3, 3, 3]);
    }

    #[test]
    fn the_layer_table_names_every_tensor_the_modules_record() {
        let device = Device::flex();
        for preset in Preset::ALL {
            // D = 10 is not a multiple of the ML-argmax's D = 8 nor of any stage's plane multiple.
            let config = StereoNetConfig::preset(preset, 10);
            let mut recorded: Vec<(String, Vec<usize>)> =
                named_tensors(&config.init(&device)).into_iter().map(|(n, s, _)| (n, s)).collect();
            let mut table = config.layer_table().unwrap().tensors();
            recorded.sort();
            table.sort();
            assert_eq!(recorded, table, "{preset}");
        }
    }

    #[test]
    fn save_load_round_trip_is_exact() {
        let device = Device::flex();
        let dir = tmp();
        let path = dir.path().join("tiny.safetensors");
        let net = StereoNetConfig::preset(Preset::Tiny, 12).init(&device);
        // Our own keys beside the held ones survive the round trip as well as others' keys.
        let meta = WeightsMeta::for_config(net.config())
            .with_extra("train.step", "42")
            .with_extra(KEY_TRAIN_STEP, "7");
        save(&net, &path, &meta).unwrap();
        let (loaded, meta2) = load(&path, &device).unwrap();
        assert_eq!(meta2, meta);
        assert_eq!(read_meta(&path).unwrap(), meta);
        let (a, b) = (named_tensors(&net), named_tensors(&loaded));
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.0, y.0);
            assert_eq!(x.1, y.1);
            assert!(x.2.iter().zip(&y.2).all(|(p, q)| p.to_bits() == q.to_bits()), "{}", x.0);
        }
        let img = Tensor::<4>::random([1, 3, 8, 16], Distribution::Default, &device);
        let d1 = net.infer_left(img.clone(), img.clone());
        let d2 = loaded.infer_left(img.clone(), img);
        assert_eq!((d1 - d2).abs().max().into_scalar::<f32>(), 0.0);
        assert!(load_preset(&path, &device, Preset::Tiny).is_ok());
        assert!(matches!(load_preset(&path, &device, Preset::Small), Err(ModelError::WrongPreset { .. })));
    }

    /// Rewrites a saved file with changed metadata and / or tensors.
    fn rewrite(
        bytes: &[u8],
        meta: impl Fn(&mut HashMap<String, String>),
        tensors: impl Fn(&mut Vec<NamedTensor>),
    ) -> Vec<u8> {
        let file = SafeTensors::deserialize(bytes).unwrap();
        let (_, m) = SafeTensors::read_metadata(bytes).unwrap();
        let mut map = m.metadata().clone().unwrap();
        meta(&mut map);
        let mut list: Vec<NamedTensor> = file
            .tensors()
            .into_iter()
            .map(|(n, v)| {
                let vals =
                    v.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
                (n, v.shape().to_vec(), vals)
            })
            .collect();
        tensors(&mut list);
        let data: Vec<(String, Vec<usize>, Vec<u8>)> = list
            .into_iter()
            .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
            .collect();
        let views: Vec<(String, TensorView)> = data
            .iter()
            .map(|(n, s, d)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), d).unwrap()))
            .collect();
        safetensors::serialize(views, Some(map)).unwrap()
    }

    #[test]
    fn one_network_and_metadata_always_give_the_same_bytes() {
        let device = Device::flex();
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let mut meta = WeightsMeta::for_config(net.config());
        for k in 0..12 {
            meta = meta.with_extra(format!("stereodnn.test.key{k:02}"), format!("value {k}"));
        }
        let first = to_bytes(&net, &meta).unwrap();
        for _ in 0..4 {
            assert!(to_bytes(&net, &meta).unwrap() == first, "two writes of one network differ");
        }
        // The metadata's keys are written in sorted order, and the file still reads.
        let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&first[8..8 + n]).unwrap();
        let keys: Vec<usize> = (0..12).map(|k| header.find(&format!("key{k:02}")).unwrap()).collect();
        assert!(keys.windows(2).all(|w| w[0] < w[1]), "metadata keys out of order: {header}");
        let (_, read) = from_bytes(&first, &device, Path::new("x.safetensors")).unwrap();
        assert_eq!(read.extra.get("stereodnn.test.key07").map(String::as_str), Some("value 7"));
    }

    #[test]
    fn bad_files_give_typed_errors() {
        let device = Device::flex();
        let p = Path::new("x.safetensors");
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let good = to_bytes(&net, &WeightsMeta::for_config(net.config())).unwrap();
        assert!(from_bytes(&good, &device, p).is_ok());

        // Truncated.
        let cut = &good[..good.len() - 10];
        assert!(matches!(from_bytes(cut, &device, p), Err(ModelError::Format { .. })));
        assert!(matches!(from_bytes(&good[..5], &device, p), Err(ModelError::Format { .. })));
        assert!(matches!(from_bytes(b"", &device, p), Err(ModelError::Format { .. })));

        // Wrong variant: tiny tensors with metadata claiming small.
        let claim_small = rewrite(&good, |m| drop(m.insert(KEY_PRESET.into(), "small".into())), |_| {});
        let err = from_bytes(&claim_small, &device, p).unwrap_err();
        assert!(matches!(err, ModelError::TensorMismatch { .. } | ModelError::MissingTensor { .. }), "{err}");
        // Residual preset reading a plain tower: missing tensors.
        let claim_base = rewrite(&good, |m| drop(m.insert(KEY_PRESET.into(), "baseline".into())), |_| {});
        assert!(matches!(from_bytes(&claim_base, &device, p), Err(ModelError::MissingTensor { .. })));
        // Unknown preset, bad max disparity, missing key, other version.
        let bad = rewrite(&good, |m| drop(m.insert(KEY_PRESET.into(), "huge".into())), |_| {});
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::Metadata { .. })));
        let bad = rewrite(&good, |m| drop(m.insert(KEY_MAX_DISP.into(), "7".into())), |_| {});
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::Metadata { .. })));
        let bad = rewrite(&good, |m| drop(m.remove(KEY_INPUT)), |_| {});
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::Metadata { .. })));
        let bad = rewrite(&good, |m| drop(m.insert(KEY_FORMAT_VERSION.into(), "2".into())), |_| {});
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::Metadata { .. })));

        // Wrong shape.
        let bad = rewrite(
            &good,
            |_| {},
            |l| {
                let t = l.iter_mut().find(|t| t.0 == "features.conv1.bias").unwrap();
                t.1 = vec![16];
                t.2.truncate(16);
            },
        );
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::TensorMismatch { .. })));
        // Missing and extra tensors.
        let bad = rewrite(&good, |_| {}, |l| l.retain(|t| t.0 != "upsampler.deconv.bias"));
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::MissingTensor { .. })));
        let bad =
            rewrite(&good, |_| {}, |l| l.push(("aggregator.convs.0.weight".into(), vec![1], vec![0.0])));
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::UnexpectedTensor { .. })));
        // NaN.
        let bad = rewrite(&good, |_| {}, |l| l[3].2[0] = f32::NAN);
        assert!(matches!(from_bytes(&bad, &device, p), Err(ModelError::NonFinite { count: 1, .. })));
        // Missing file.
        assert!(matches!(load(Path::new("/nonexistent/x.safetensors"), &device), Err(ModelError::Io { .. })));
    }

    #[test]
    fn average_is_the_element_wise_mean_of_one_network() {
        let device = Device::flex();
        let dir = tmp();
        let config = StereoNetConfig::preset(Preset::Tiny, 8);
        let mut paths = Vec::new();
        let mut nets = Vec::new();
        for step in [100, 200, 300] {
            let net = config.init(&device);
            let path = dir.path().join(format!("step-{step}.safetensors"));
            let meta = WeightsMeta::for_config(net.config()).with_extra(KEY_TRAIN_STEP, step.to_string());
            save(&net, &path, &meta).unwrap();
            nets.push(named_tensors(&net));
            paths.push(path);
        }
        let (bytes, meta) = average(&paths, &device).unwrap();
        assert_eq!((meta.preset, meta.max_disp), (Preset::Tiny, 8));
        assert_eq!(meta.extra.get(KEY_AVERAGE_COUNT).map(String::as_str), Some("3"));
        assert_eq!(meta.extra.get(KEY_AVERAGE_STEPS).map(String::as_str), Some("100,200,300"));
        let (mean, _) = from_bytes(&bytes, &device, Path::new("mean")).unwrap();
        let mean = named_tensors(&mean);
        assert_eq!(mean.len(), nets[0].len());
        let mut checked = 0;
        for (i, (name, shape, values)) in mean.iter().enumerate() {
            assert_eq!((name, shape), (&nets[0][i].0, &nets[0][i].1));
            for (j, v) in values.iter().enumerate() {
                let naive = (nets[0][i].2[j] as f64 + nets[1][i].2[j] as f64 + nets[2][i].2[j] as f64) / 3.0;
                assert!(
                    (*v as f64 - naive).abs() <= 1e-7 * naive.abs().max(1.0),
                    "{name}[{j}]: {v} vs {naive}"
                );
                checked += 1;
            }
        }
        assert!(checked > 1000);
        // The order of the files does not change a bit of the tensors (only the listed steps).
        let reversed: Vec<PathBuf> = paths.iter().rev().cloned().collect();
        let (back, back_meta) = average(&reversed, &device).unwrap();
        assert_eq!(back_meta.extra.get(KEY_AVERAGE_STEPS).map(String::as_str), Some("300,200,100"));
        let (back, _) = from_bytes(&back, &device, Path::new("reversed")).unwrap();
        let same_bits = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(named_tensors(&back).iter().zip(&mean).all(|(a, b)| a.0 == b.0 && same_bits(&a.2, &b.2)));
        // One file is its own mean.
        let (one, _) = average(&paths[..1], &device).unwrap();
        let (one, _) = from_bytes(&one, &device, Path::new("one")).unwrap();
        let one = named_tensors(&one);
        assert!(one.iter().zip(&nets[0]).all(|(a, b)| a.2 == b.2));
    }

    #[test]
    fn average_refuses_other_networks_and_bad_files() {
        let device = Device::flex();
        let dir = tmp();
        let save_preset = |name: &str, preset: Preset, max_disp: usize| {
            let net = StereoNetConfig::preset(preset, max_disp).init(&device);
            let path = dir.path().join(name);
            save(&net, &path, &WeightsMeta::for_config(net.config())).unwrap();
            path
        };
        let a = save_preset("a.safetensors", Preset::Tiny, 8);
        // Another D is the same network: the mean records the larger D.
        let other_d = save_preset("b.safetensors", Preset::Tiny, 12);
        let (_, meta) = average(&[a.clone(), other_d.clone()], &device).unwrap();
        assert_eq!((meta.preset, meta.max_disp), (Preset::Tiny, 12));
        let other_net = save_preset("c.safetensors", Preset::Small, 8);
        let err = average(&[a.clone(), other_net], &device).unwrap_err();
        assert!(matches!(err, ModelError::Average { .. }), "{err}");
        let text = err.to_string();
        assert!(
            text.contains("c.safetensors holds small") && text.contains("a.safetensors holds tiny"),
            "{text}"
        );
        assert!(matches!(average(&[], &device), Err(ModelError::Average { .. })));
        let missing = dir.path().join("missing.safetensors");
        assert!(matches!(average(&[a.clone(), missing], &device), Err(ModelError::Io { .. })));
        let nan = dir.path().join("nan.safetensors");
        let good = std::fs::read(&a).unwrap();
        std::fs::write(&nan, rewrite(&good, |_| {}, |l| l[0].2[0] = f32::NAN)).unwrap();
        assert!(matches!(average(&[a, nan], &device), Err(ModelError::NonFinite { .. })));
    }

    #[test]
    fn save_refuses_mismatched_metadata() {
        let device = Device::flex();
        let net = StereoNetConfig::preset(Preset::Tiny, 8).init(&device);
        let meta = WeightsMeta::for_config(&StereoNetConfig::preset(Preset::Small, 8));
        assert!(matches!(to_bytes(&net, &meta), Err(ModelError::Write { .. })));
    }
}
