//! The tensors a network needs (names and shapes of docs/WEIGHTS.md) and a checked reader of
//! safetensors weights files.

use std::collections::BTreeMap;
use std::path::Path;

use stereodnn_model::{StereoNet, StereoNetConfig};

use stereodnn_core::weights_format::{WeightsError as FormatError, WeightsFile as Format, KEY_PRESET};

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

/// Every tensor name of `config` with its shape.
/// (the layer table's; empty for a configuration that describes no network, which
/// [`check_weights`] refuses first).
pub fn expected_tensors(config: &StereoNetConfig) -> BTreeMap<String, Vec<usize>> {
    config.layer_table().map(|t| t.tensors().into_iter().collect()).unwrap_or_default()
}

/// Checks that `weights` holds exactly the tensors of `config`, with the right shapes, lengths
/// and finite values. `source_name` names the weights in errors.
pub fn check_weights(
    config: &StereoNetConfig,
    weights: &Weights,
    source_name: &str,
) -> Result<(), OnnxError> {
    config.validate().map_err(OnnxError::Config)?;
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
    let source_name = path.display().to_string();
    let error = |e: FormatError| match e {
        FormatError::Format { reason } => OnnxError::Safetensors { path: path.to_path_buf(), reason },
        FormatError::Metadata { key, reason } => {
            OnnxError::Metadata { path: path.to_path_buf(), key, reason }
        }
        FormatError::UnknownPreset(e) => {
            OnnxError::Metadata { path: path.to_path_buf(), key: KEY_PRESET, reason: e.to_string() }
        }
        FormatError::InvalidMaxDisparity(e) => OnnxError::Config(e.into()),
        FormatError::MissingTensor { name } => {
            OnnxError::MissingTensor { source_name: source_name.clone(), name, expected: Vec::new() }
        }
        FormatError::TensorDtype { name, dtype } => {
            OnnxError::TensorDtype { source_name: source_name.clone(), name, found: dtype }
        }
        FormatError::TensorShape { name, expected, found } => {
            OnnxError::TensorShape { source_name: source_name.clone(), name, expected, found }
        }
        FormatError::NonFinite { name, index, .. } => {
            OnnxError::NonFinite { source_name: source_name.clone(), name, index }
        }
    };
    let file = Format::parse(&bytes).map_err(error)?;
    let header = file.header();
    header.require_paper_network("the ONNX export").map_err(error)?;
    let config = StereoNetConfig::preset(header.preset, header.max_disp.px());
    // Every tensor the file holds, as stored (its dtype checked), then checked against the layers.
    let mut weights = Weights::default();
    for (name, shape, values) in file.all().map_err(error)? {
        weights.tensors.insert(name, WeightTensor { shape, values });
    }
    check_weights(&config, &weights, &source_name)?;
    Ok(WeightsFile { config, weights })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_model::Preset;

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
        let p = write(&[ok[0], ("stereodnn.preset", "ml-argmax"), ok[2], ok[3]], "ml.safetensors");
        assert!(matches!(read_weights_file(&p), Err(OnnxError::MissingTensor { .. })));
        let p = write(&[ok[0], ok[1], ("stereodnn.max_disp", "15"), ok[3]], "odd.safetensors");
        assert!(matches!(read_weights_file(&p), Err(OnnxError::Config(_))));
        let p = write(&[ok[1], ok[2], ok[3]], "nover.safetensors");
        let err = read_weights_file(&p).unwrap_err();
        assert!(err.to_string().contains("stereodnn.format_version"), "{err}");
        let p = write(
            &[ok[0], ok[1], ok[2], ok[3], ("stereodnn.cost_volume", "correlation")],
            "variant.safetensors",
        );
        let err = read_weights_file(&p).unwrap_err();
        assert!(matches!(err, OnnxError::Metadata { key: "stereodnn.cost_volume", .. }), "{err}");
        let p = dir.path().join("junk.safetensors");
        std::fs::write(&p, b"not a file").unwrap();
        assert!(matches!(read_weights_file(&p), Err(OnnxError::Safetensors { .. })));
    }
}
