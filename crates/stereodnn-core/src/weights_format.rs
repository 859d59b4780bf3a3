//! The weights file format (docs/WEIGHTS.md), read the same way by every engine: safetensors with
//! float32 tensors named by the [`crate::LayerTable`] and the metadata keys below.
//!
//! [`WeightsFile::parse`] checks the header and metadata once; [`WeightsFile::tensor`] checks a
//! tensor's dtype, shape and values; [`WeightsFile::unexpected`] finds a tensor no layer names.
//! Errors are [`WeightsError`]s, without the file's path (the engines add it).

use std::collections::{BTreeMap, HashMap};

use safetensors::{Dtype, SafeTensors};
use thiserror::Error;

use crate::network::CostVolumeKind;
use crate::{MaxDisparity, Preset};

/// Metadata key: format version.
pub const KEY_FORMAT_VERSION: &str = "stereodnn.format_version";
/// Metadata key: preset name.
pub const KEY_PRESET: &str = "stereodnn.preset";
/// Metadata key: maximum disparity.
pub const KEY_MAX_DISP: &str = "stereodnn.max_disp";
/// Metadata key: input normalization.
pub const KEY_INPUT: &str = "stereodnn.input";
/// Metadata key, only in files of a training variant: the cost volume, where it is not the
/// preset's (`correlation` for the warm-up stage of a concat preset; docs/WEIGHTS.md).
pub const KEY_COST_VOLUME: &str = "stereodnn.cost_volume";
/// The format version written and read.
pub const FORMAT_VERSION: &str = "1";
/// Input normalization: RGB planes in [0, 1].
pub const INPUT_RGB01: &str = "rgb01";

/// What is wrong with a weights file.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WeightsError {
    /// Not a safetensors file.
    #[error("not a safetensors file: {reason}")]
    Format {
        /// What the parser said.
        reason: String,
    },
    /// A metadata key is missing or has a value this build does not read.
    #[error("metadata {key} {reason}")]
    Metadata {
        /// The key.
        key: &'static str,
        /// What is wrong, as a predicate ("is missing").
        reason: String,
    },
    /// The preset named in the metadata is not one of [`Preset::ALL`].
    #[error("metadata {KEY_PRESET} is invalid: {0}")]
    UnknownPreset(crate::CoreError),
    /// The maximum disparity in the metadata breaks [`MaxDisparity`]'s rule.
    #[error("metadata {KEY_MAX_DISP} is invalid: {0}")]
    InvalidMaxDisparity(crate::CoreError),
    /// A tensor the network needs is absent.
    #[error("missing tensor {name}")]
    MissingTensor {
        /// Tensor name.
        name: String,
    },
    /// A tensor is not float32.
    #[error("tensor {name} has dtype {dtype}, expected F32")]
    TensorDtype {
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// A tensor has another shape than its layer's.
    #[error("tensor {name} has shape {found:?}, expected {expected:?}")]
    TensorShape {
        /// Tensor name.
        name: String,
        /// The layer's shape.
        expected: Vec<usize>,
        /// The file's.
        found: Vec<usize>,
    },
    /// A tensor holds NaN or infinity.
    #[error("tensor {name} has {count} non-finite values, the first at index {index}")]
    NonFinite {
        /// Tensor name.
        name: String,
        /// First bad element.
        index: usize,
        /// Number of bad elements.
        count: usize,
    },
}

/// What a weights file's metadata says about its network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WeightsHeader {
    /// The preset.
    pub preset: Preset,
    /// Maximum disparity D.
    pub max_disp: MaxDisparity,
    /// The cost volume where it differs from the preset's (a training variant), else `None`.
    pub cost_volume: Option<CostVolumeKind>,
    /// Every other metadata key (training information), kept as is.
    pub extra: BTreeMap<String, String>,
}

impl WeightsHeader {
    /// The metadata of a file: every key of the format checked.
    pub fn from_map(map: &HashMap<String, String>) -> Result<Self, WeightsError> {
        let bad = |key: &'static str, reason: String| WeightsError::Metadata { key, reason };
        let get = |key: &'static str| map.get(key).ok_or_else(|| bad(key, "is missing".to_string()));
        let version = get(KEY_FORMAT_VERSION)?;
        if version != FORMAT_VERSION {
            return Err(bad(
                KEY_FORMAT_VERSION,
                format!("is {version:?}, this build reads {FORMAT_VERSION:?}"),
            ));
        }
        let preset_name = get(KEY_PRESET)?;
        let preset = preset_name.parse::<Preset>().map_err(WeightsError::UnknownPreset)?;
        let max_disp_text = get(KEY_MAX_DISP)?;
        let max_disp = max_disp_text
            .parse::<usize>()
            .map_err(|_| bad(KEY_MAX_DISP, format!("is {max_disp_text:?}, not an integer")))?;
        let max_disp =
            MaxDisparity::new(max_disp, KEY_MAX_DISP).map_err(WeightsError::InvalidMaxDisparity)?;
        let input = get(KEY_INPUT)?;
        if input != INPUT_RGB01 {
            return Err(bad(KEY_INPUT, format!("is {input:?}, this build reads {INPUT_RGB01:?}")));
        }
        let cost_volume = match map.get(KEY_COST_VOLUME) {
            None => None,
            Some(name) => {
                Some(CostVolumeKind::ALL.into_iter().find(|k| k.name() == name).ok_or_else(|| {
                    let names = CostVolumeKind::ALL.map(|k| format!("{:?}", k.name())).join(" or ");
                    bad(KEY_COST_VOLUME, format!("is {name:?}, not {names}"))
                })?)
            }
        };
        let held = [KEY_FORMAT_VERSION, KEY_PRESET, KEY_MAX_DISP, KEY_INPUT, KEY_COST_VOLUME];
        let extra = map
            .iter()
            .filter(|(k, _)| !held.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        Ok(Self { preset, max_disp, cost_volume, extra })
    }

    /// The metadata map of this header (what [`WeightsHeader::from_map`] reads back).
    pub fn to_map(&self) -> HashMap<String, String> {
        let mut map: HashMap<String, String> = self.extra.clone().into_iter().collect();
        map.insert(KEY_FORMAT_VERSION.into(), FORMAT_VERSION.into());
        map.insert(KEY_PRESET.into(), self.preset.to_string());
        map.insert(KEY_MAX_DISP.into(), self.max_disp.to_string());
        map.insert(KEY_INPUT.into(), INPUT_RGB01.into());
        if let Some(kind) = self.cost_volume {
            map.insert(KEY_COST_VOLUME.into(), kind.name().into());
        }
        map
    }

    /// Refuses a training variant (a file with [`KEY_COST_VOLUME`]): the engines that build the
    /// paper's networks only (`engine` names them in the message) cannot run it.
    pub fn require_paper_network(&self, engine: &str) -> Result<(), WeightsError> {
        match self.cost_volume {
            None => Ok(()),
            Some(kind) => Err(WeightsError::Metadata {
                key: KEY_COST_VOLUME,
                reason: format!(
                    "is {:?}: a training variant of {} (a curriculum stage, docs/WEIGHTS.md), not one of the \
                     paper's networks, which are all {engine} builds; run it with `--engine burn`",
                    kind.name(),
                    self.preset
                ),
            }),
        }
    }
}

/// Reads only the metadata of a weights file's bytes.
pub fn read_header(bytes: &[u8]) -> Result<WeightsHeader, WeightsError> {
    let (_, metadata) =
        SafeTensors::read_metadata(bytes).map_err(|e| WeightsError::Format { reason: e.to_string() })?;
    let empty = HashMap::new();
    WeightsHeader::from_map(metadata.metadata().as_ref().unwrap_or(&empty))
}

/// One tensor as a file stores it: `(name, shape, values)` in C order.
pub type StoredTensor = (String, Vec<usize>, Vec<f32>);

/// A parsed weights file, borrowing its bytes.
pub struct WeightsFile<'a> {
    header: WeightsHeader,
    tensors: SafeTensors<'a>,
}

impl<'a> WeightsFile<'a> {
    /// The header and metadata checked, the tensor table parsed.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, WeightsError> {
        let header = read_header(bytes)?;
        let tensors =
            SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Format { reason: e.to_string() })?;
        Ok(Self { header, tensors })
    }

    /// What the metadata says.
    pub fn header(&self) -> &WeightsHeader {
        &self.header
    }

    /// The values of tensor `name`, checked: float32, of shape `shape`, all finite.
    pub fn tensor(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, WeightsError> {
        let view =
            self.tensors.tensor(name).map_err(|_| WeightsError::MissingTensor { name: name.to_string() })?;
        if view.dtype() != Dtype::F32 {
            return Err(WeightsError::TensorDtype {
                name: name.to_string(),
                dtype: format!("{:?}", view.dtype()),
            });
        }
        if view.shape() != shape {
            return Err(WeightsError::TensorShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                found: view.shape().to_vec(),
            });
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        let mut bad = values.iter().enumerate().filter(|(_, v)| !v.is_finite());
        if let Some((index, _)) = bad.next() {
            return Err(WeightsError::NonFinite { name: name.to_string(), index, count: 1 + bad.count() });
        }
        Ok(values)
    }

    /// Every tensor as stored, `(name, shape, values)` sorted by name, each checked to be float32
    /// (for readers that check names and shapes against the layers themselves).
    pub fn all(&self) -> Result<Vec<StoredTensor>, WeightsError> {
        let mut out = Vec::new();
        for name in self.names() {
            let view = self
                .tensors
                .tensor(name)
                .map_err(|_| WeightsError::MissingTensor { name: name.to_string() })?;
            if view.dtype() != Dtype::F32 {
                let dtype = format!("{:?}", view.dtype());
                return Err(WeightsError::TensorDtype { name: name.to_string(), dtype });
            }
            let values =
                view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            out.push((name.to_string(), view.shape().to_vec(), values));
        }
        Ok(out)
    }

    /// Every tensor name, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut names: Vec<&str> = self.tensors.names();
        names.sort_unstable();
        names
    }

    /// The first tensor (by name) that `used` does not hold: a tensor no layer of the network names.
    pub fn unexpected(&self, used: impl Fn(&str) -> bool) -> Option<String> {
        self.names().into_iter().find(|n| !used(n)).map(str::to_string)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(meta: &[(&str, &str)], tensors: &[(&str, Vec<usize>, Vec<f32>)]) -> Vec<u8> {
        let data: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
            .iter()
            .map(|(n, s, v)| (n.to_string(), s.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> = data
            .iter()
            .map(|(n, s, b)| {
                (n.clone(), safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), b).unwrap())
            })
            .collect();
        let meta = meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        safetensors::serialize(views, Some(meta)).unwrap()
    }

    const OK: [(&str, &str); 4] = [
        (KEY_FORMAT_VERSION, FORMAT_VERSION),
        (KEY_PRESET, "tiny"),
        (KEY_MAX_DISP, "16"),
        (KEY_INPUT, INPUT_RGB01),
    ];

    #[test]
    fn reads_checked_tensors_and_metadata() {
        let bytes = file(
            &OK,
            &[("a.weight", vec![2, 2], vec![1.0, 2.0, 3.0, 4.0]), ("a.bias", vec![2], vec![0.0; 2])],
        );
        let f = WeightsFile::parse(&bytes).unwrap();
        assert_eq!((f.header().preset, f.header().max_disp.px()), (Preset::Tiny, 16));
        assert_eq!(f.tensor("a.weight", &[2, 2]).unwrap(), [1.0, 2.0, 3.0, 4.0]);
        assert!(matches!(f.tensor("a.weight", &[4]), Err(WeightsError::TensorShape { .. })));
        assert!(matches!(f.tensor("b.weight", &[4]), Err(WeightsError::MissingTensor { .. })));
        assert_eq!(f.unexpected(|n| n == "a.weight"), Some("a.bias".to_string()));
        assert_eq!(WeightsHeader::from_map(&f.header().to_map()).unwrap(), *f.header());
        let nan = file(&OK, &[("a", vec![3], vec![0.0, f32::NAN, f32::INFINITY])]);
        let err = WeightsFile::parse(&nan).unwrap().tensor("a", &[3]).unwrap_err();
        assert!(matches!(err, WeightsError::NonFinite { index: 1, count: 2, .. }), "{err}");
    }

    #[test]
    fn bad_metadata_names_its_key() {
        for (key, value) in [
            (KEY_FORMAT_VERSION, "2"),
            (KEY_PRESET, "huge"),
            (KEY_MAX_DISP, "7"),
            (KEY_MAX_DISP, "4096"),
            (KEY_MAX_DISP, "x"),
            (KEY_INPUT, "bgr"),
            (KEY_COST_VOLUME, "sum"),
        ] {
            let mut meta: HashMap<String, String> =
                OK.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
            meta.insert(key.into(), value.into());
            let err = WeightsHeader::from_map(&meta).unwrap_err();
            let named = match &err {
                WeightsError::Metadata { key: k, .. } => *k == key,
                WeightsError::UnknownPreset(_) => key == KEY_PRESET,
                WeightsError::InvalidMaxDisparity(_) => key == KEY_MAX_DISP,
                _ => false,
            };
            assert!(named, "{err}");
            meta.remove(key);
            if key != KEY_COST_VOLUME {
                assert!(
                    matches!(WeightsHeader::from_map(&meta), Err(WeightsError::Metadata { .. })),
                    "{key}"
                );
            }
        }
        assert!(matches!(WeightsFile::parse(b"junk"), Err(WeightsError::Format { .. })));
        let mut variant: HashMap<String, String> =
            OK.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        variant.insert(KEY_COST_VOLUME.into(), "correlation".into());
        let header = WeightsHeader::from_map(&variant).unwrap();
        assert!(header.require_paper_network("the runtime").is_err());
    }
}
