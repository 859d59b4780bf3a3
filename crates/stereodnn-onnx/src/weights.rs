//! The tensors a network needs (names and shapes of docs/WEIGHTS.md) and a checked reader of
//! safetensors weights files.

use std::collections::BTreeMap;
use std::path::Path;

use stereodnn_model::{AggregatorKind, FeatureTowerKind, Preset, StereoNet, StereoNetConfig, FEATURES};

use crate::error::OnnxError;

/// One float32 tensor, C order.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightTensor {
    /// Shape (conv `[out, in, k..]`, conv-transpose `[in, out, k..]`, bias `[out]`).
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub values: Vec<f32>,
}

/// All weights of one network, by tensor name (`features.conv1.weight`, ...).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Weights {
    /// Tensors by name.
    pub tensors: BTreeMap<String, WeightTensor>,
}

impl Weights {
    /// The parameters of a Burn network (`stereodnn_model::weights::named_tensors`).
    pub fn from_net(net: &StereoNet) -> Self {
        let tensors = stereodnn_model::weights::named_tensors(net)
            .into_iter()
            .map(|(name, shape, values)| (name, WeightTensor { shape, values }))
            .collect();
        Self { tensors }
    }
}

/// A weights file: the configuration given by its metadata and its checked tensors.
#[derive(Clone, Debug)]
pub struct WeightsFile {
    /// Network structure from `stereodnn.preset` and `stereodnn.max_disp`.
    pub config: StereoNetConfig,
    /// The tensors, checked against `config` with [`check_weights`].
    pub weights: Weights,
}

/// The layers of a network: name prefix and weight shape; each has `.weight` and `.bias` (bias
/// shape `[out]`, out = dim 0 of a conv, dim 1 of a conv-transpose).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerSpec {
    /// Name prefix, e.g. `matching.down.0.conv_a`.
    pub name: String,
    /// Weight shape.
    pub weight_shape: Vec<usize>,
    /// Whether the layer is a transposed convolution (`[in, out, k..]` weights).
    pub transposed: bool,
}

impl LayerSpec {
    fn conv(name: impl Into<String>, weight_shape: Vec<usize>) -> Self {
        Self { name: name.into(), weight_shape, transposed: false }
    }

    fn deconv(name: impl Into<String>, weight_shape: Vec<usize>) -> Self {
        Self { name: name.into(), weight_shape, transposed: true }
    }

    /// Number of output channels (length of the bias).
    pub fn out_channels(&self) -> usize {
        if self.transposed {
            self.weight_shape[1]
        } else {
            self.weight_shape[0]
        }
    }
}

/// Every layer of `config`, in the order of docs/WEIGHTS.md.
pub fn layer_specs(config: &StereoNetConfig) -> Vec<LayerSpec> {
    let f = FEATURES;
    let mut out = vec![LayerSpec::conv("features.conv1", vec![f, 3, 5, 5])];
    match config.features {
        FeatureTowerKind::Residual { blocks } => {
            for i in 0..blocks {
                out.push(LayerSpec::conv(format!("features.blocks.{i}.conv_a"), vec![f, f, 3, 3]));
                out.push(LayerSpec::conv(format!("features.blocks.{i}.conv_b"), vec![f, f, 3, 3]));
            }
            out.push(LayerSpec::conv("features.conv_out", vec![f, f, 3, 3]));
        }
        FeatureTowerKind::Plain { convs } => {
            for i in 0..convs {
                out.push(LayerSpec::conv(format!("features.convs.{i}"), vec![f, f, 3, 3]));
            }
        }
    }
    let w = &config.widths;
    let stages = config.stages();
    let c_in = config.volume_channels();
    for s in 0..stages {
        let a_in = if s == 0 { c_in } else { w[s] };
        out.push(LayerSpec::conv(format!("matching.down.{s}.conv_a"), vec![w[s], a_in, 3, 3, 3]));
        out.push(LayerSpec::conv(format!("matching.down.{s}.conv_b"), vec![w[s], w[s], 3, 3, 3]));
        out.push(LayerSpec::conv(format!("matching.down.{s}.conv_c"), vec![w[s + 1], w[s], 3, 3, 3]));
    }
    let mid_in = if stages == 0 { c_in } else { w[stages] };
    out.push(LayerSpec::conv("matching.mid.conv_a", vec![w[stages], mid_in, 3, 3, 3]));
    out.push(LayerSpec::conv("matching.mid.conv_b", vec![w[stages], w[stages], 3, 3, 3]));
    for s in (0..stages).rev() {
        out.push(LayerSpec::deconv(format!("matching.up.{s}.deconv"), vec![w[s + 1], w[s], 3, 3, 3]));
    }
    out.push(LayerSpec::deconv("upsampler.deconv", vec![w[0], 1, 3, 3, 3]));
    if config.aggregator == AggregatorKind::MlArgmax {
        let d = config.max_disp;
        for i in 0..4 {
            out.push(LayerSpec::conv(format!("aggregator.convs.{i}"), vec![d, d, 3, 3]));
        }
        out.push(LayerSpec::conv("aggregator.convs.4", vec![1, d, 3, 3]));
    }
    out
}

/// Every tensor name of `config` with its shape.
pub fn expected_tensors(config: &StereoNetConfig) -> BTreeMap<String, Vec<usize>> {
    let mut out = BTreeMap::new();
    for layer in layer_specs(config) {
        out.insert(format!("{}.bias", layer.name), vec![layer.out_channels()]);
        out.insert(format!("{}.weight", layer.name), layer.weight_shape);
    }
    out
}

/// Checks that `weights` holds exactly the tensors of `config`, with the right shapes, lengths
/// and finite values. `source_name` names the weights in errors.
pub fn check_weights(
    config: &StereoNetConfig,
    weights: &Weights,
    source_name: &str,
) -> Result<(), OnnxError> {
    let expected = expected_tensors(config);
    for (name, shape) in &expected {
        let Some(t) = weights.tensors.get(name) else {
            return Err(OnnxError::MissingTensor {
                source_name: source_name.to_string(),
                name: name.clone(),
                expected: shape.clone(),
            });
        };
        if &t.shape != shape || t.values.len() != shape.iter().product::<usize>() {
            return Err(OnnxError::TensorShape {
                source_name: source_name.to_string(),
                name: name.clone(),
                expected: shape.clone(),
                found: t.shape.clone(),
            });
        }
        if let Some(index) = t.values.iter().position(|v| !v.is_finite()) {
            return Err(OnnxError::NonFinite {
                source_name: source_name.to_string(),
                name: name.clone(),
                index,
            });
        }
    }
    if let Some(name) = weights.tensors.keys().find(|n| !expected.contains_key(*n)) {
        return Err(OnnxError::UnexpectedTensor {
            source_name: source_name.to_string(),
            name: name.clone(),
            preset: config.preset.to_string(),
        });
    }
    Ok(())
}

/// Reads a weights file written by `stereodnn_model::weights::save`: the preset and maximum
/// disparity from its metadata, every tensor checked with [`check_weights`].
pub fn read_weights_file(path: &Path) -> Result<WeightsFile, OnnxError> {
    let bytes = std::fs::read(path).map_err(|source| OnnxError::Read { path: path.to_path_buf(), source })?;
    let bad = |reason: String| OnnxError::Safetensors { path: path.to_path_buf(), reason };
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |key: &'static str| {
        meta.get(key).ok_or_else(|| OnnxError::Metadata {
            path: path.to_path_buf(),
            key,
            reason: "missing (not a stereodnn weights file?)".to_string(),
        })
    };
    let meta_err =
        |key: &'static str, reason: String| OnnxError::Metadata { path: path.to_path_buf(), key, reason };
    let version = get("stereodnn.format_version")?;
    if version != "1" {
        return Err(meta_err(
            "stereodnn.format_version",
            format!("unsupported version {version:?}, expected \"1\""),
        ));
    }
    if let Some(input) = meta.get("stereodnn.input") {
        if input != "rgb01" {
            return Err(meta_err(
                "stereodnn.input",
                format!("unsupported input {input:?}, expected \"rgb01\""),
            ));
        }
    }
    let preset: Preset =
        get("stereodnn.preset")?.parse().map_err(|e| meta_err("stereodnn.preset", format!("{e}")))?;
    if let Some(kind) = meta.get("stereodnn.cost_volume") {
        return Err(meta_err(
            "stereodnn.cost_volume",
            format!(
                "{kind:?}: a training variant of {preset} (a curriculum stage, docs/WEIGHTS.md), not one of the \
                 paper's networks, which are all the ONNX export writes"
            ),
        ));
    }
    let max_disp_text = get("stereodnn.max_disp")?;
    let max_disp: usize = max_disp_text
        .parse()
        .map_err(|_| meta_err("stereodnn.max_disp", format!("{max_disp_text:?} is not an integer")))?;
    let config = StereoNetConfig::preset(preset, max_disp);
    config.validate().map_err(OnnxError::Config)?;

    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let source_name = path.display().to_string();
    let mut weights = Weights::default();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(OnnxError::TensorDtype { source_name, name, found: format!("{:?}", view.dtype()) });
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        weights.tensors.insert(name, WeightTensor { shape: view.shape().to_vec(), values });
    }
    check_weights(&config, &weights, &source_name)?;
    Ok(WeightsFile { config, weights })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(config: &StereoNetConfig) -> usize {
        expected_tensors(config).values().map(|s| s.iter().product::<usize>()).sum()
    }

    #[test]
    fn parameter_counts_match_weights_doc() {
        // docs/WEIGHTS.md, D = 96 (the paper's weight counts).
        let want = [
            (Preset::Baseline, 2_788_321),
            (Preset::MlArgmax, 3_121_346),
            (Preset::Correlation, 2_733_889),
            (Preset::NoBottleneck, 243_521),
            (Preset::SingleTower, 2_788_321),
            (Preset::Small, 1_782_849),
            (Preset::Tiny, 489_505),
        ];
        for (preset, n) in want {
            assert_eq!(count(&StereoNetConfig::preset(preset, 96)), n, "{preset}");
        }
    }

    fn full_weights(config: &StereoNetConfig) -> Weights {
        let tensors = expected_tensors(config)
            .into_iter()
            .map(|(name, shape)| {
                let n = shape.iter().product();
                (name, WeightTensor { shape, values: vec![0.5; n] })
            })
            .collect();
        Weights { tensors }
    }

    #[test]
    fn check_rejects_missing_extra_misshaped_and_nan() {
        let config = StereoNetConfig::preset(Preset::Tiny, 16);
        let good = full_weights(&config);
        check_weights(&config, &good, "t").unwrap();

        let mut w = good.clone();
        w.tensors.remove("matching.mid.conv_b.bias");
        assert!(matches!(check_weights(&config, &w, "t"), Err(OnnxError::MissingTensor { .. })));

        let mut w = good.clone();
        w.tensors
            .insert("features.conv_out.weight".into(), WeightTensor { shape: vec![1], values: vec![0.0] });
        assert!(matches!(check_weights(&config, &w, "t"), Err(OnnxError::UnexpectedTensor { .. })));

        let mut w = good.clone();
        w.tensors.get_mut("features.conv1.weight").unwrap().shape = vec![32, 3, 25];
        assert!(matches!(check_weights(&config, &w, "t"), Err(OnnxError::TensorShape { .. })));

        let mut w = good;
        w.tensors.get_mut("upsampler.deconv.weight").unwrap().values[3] = f32::NAN;
        let err = check_weights(&config, &w, "t").unwrap_err();
        assert!(matches!(err, OnnxError::NonFinite { index: 3, .. }), "{err}");
    }

    #[test]
    fn reads_file_and_rejects_bad_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let config = StereoNetConfig::preset(Preset::Tiny, 16);
        let weights = full_weights(&config);
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = weights
            .tensors
            .iter()
            .map(|(n, t)| {
                (n.clone(), t.values.iter().flat_map(|v| v.to_le_bytes()).collect(), t.shape.clone())
            })
            .collect();
        let write = |meta: &[(&str, &str)], name: &str| {
            let views: Vec<(String, safetensors::tensor::TensorView)> = bytes
                .iter()
                .map(|(n, b, s)| {
                    (
                        n.clone(),
                        safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).unwrap(),
                    )
                })
                .collect();
            let meta = meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
            let path = dir.path().join(name);
            safetensors::serialize_to_file(views, Some(meta), &path).unwrap();
            path
        };
        let ok = [
            ("stereodnn.format_version", "1"),
            ("stereodnn.preset", "tiny"),
            ("stereodnn.max_disp", "16"),
            ("stereodnn.input", "rgb01"),
        ];
        let file = read_weights_file(&write(&ok, "ok.safetensors")).unwrap();
        assert_eq!(file.config, config);
        assert_eq!(file.weights, weights);

        // ml-argmax needs aggregator tensors this file lacks.
        let p = write(&[ok[0], ("stereodnn.preset", "ml-argmax"), ok[2]], "ml.safetensors");
        assert!(matches!(read_weights_file(&p), Err(OnnxError::MissingTensor { .. })));
        let p = write(&[ok[0], ok[1], ("stereodnn.max_disp", "15")], "odd.safetensors");
        assert!(matches!(read_weights_file(&p), Err(OnnxError::Config(_))));
        let p = write(&[ok[1], ok[2]], "nover.safetensors");
        let err = read_weights_file(&p).unwrap_err();
        assert!(err.to_string().contains("stereodnn.format_version"), "{err}");
        let p =
            write(&[ok[0], ok[1], ok[2], ("stereodnn.cost_volume", "correlation")], "variant.safetensors");
        let err = read_weights_file(&p).unwrap_err();
        assert!(matches!(err, OnnxError::Metadata { key: "stereodnn.cost_volume", .. }), "{err}");
        let p = dir.path().join("junk.safetensors");
        std::fs::write(&p, b"not a file").unwrap();
        assert!(matches!(read_weights_file(&p), Err(OnnxError::Safetensors { .. })));
    }
}
