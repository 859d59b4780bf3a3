//! Which weights: the models bundled in this build, or a file.

use crate::PredictError;
use std::path::{Path, PathBuf};

/// A trained model compiled into the build.
pub struct EmbeddedModel {
    /// Name accepted by `--model`.
    pub name: &'static str,
    /// Its model card in the repository (preset, max disparity, recipe, data, scores, sha256).
    pub card: &'static str,
    /// The safetensors bytes.
    pub bytes: &'static [u8],
}

/// The trained models bundled in this build, default first (`models/README.md` lists them).
pub const EMBEDDED: &[EmbeddedModel] = &[
    EmbeddedModel {
        name: "small-cameras-v23",
        card: "models/small-cameras-v23/README.md",
        bytes: include_bytes!("../../../models/small-cameras-v23/weights.safetensors"),
    },
    EmbeddedModel {
        name: "small-synth-v22",
        card: "models/small-synth-v22/README.md",
        bytes: include_bytes!("../../../models/small-synth-v22/weights.safetensors"),
    },
    EmbeddedModel {
        name: "tiny-synth-v6",
        card: "models/tiny-synth-v6/README.md",
        bytes: include_bytes!("../../../models/tiny-synth-v6/weights.safetensors"),
    },
];

/// Where a model's weights come from.
pub enum ModelSource {
    /// Bundled in the build.
    Embedded(&'static EmbeddedModel),
    /// A weights file on disk, and its bytes.
    File(PathBuf, Vec<u8>),
}

impl ModelSource {
    /// Resolves a model name: none = the embedded default; a bundled name; otherwise a file path.
    pub fn resolve(spec: Option<&str>) -> Result<Self, PredictError> {
        let Some(spec) = spec else {
            return EMBEDDED.first().map(Self::Embedded).ok_or(PredictError::NoDefaultModel);
        };
        if let Some(m) = EMBEDDED.iter().find(|m| m.name == spec) {
            return Ok(Self::Embedded(m));
        }
        let path = Path::new(spec);
        if !path.exists() {
            let bundled = if EMBEDDED.is_empty() {
                "none in this build".to_string()
            } else {
                EMBEDDED.iter().map(|m| m.name).collect::<Vec<_>>().join(", ")
            };
            return Err(PredictError::UnknownModel { spec: spec.to_string(), bundled });
        }
        let bytes =
            std::fs::read(path).map_err(|source| PredictError::Read { path: path.to_path_buf(), source })?;
        Ok(Self::File(path.to_path_buf(), bytes))
    }

    /// Whether `name` is a model bundled in this build.
    pub fn is_embedded_name(name: &str) -> bool {
        EMBEDDED.iter().any(|m| m.name == name)
    }

    /// Bytes of the safetensors file.
    pub fn bytes(&self) -> &[u8] {
        match self {
            Self::Embedded(m) => m.bytes,
            Self::File(_, b) => b,
        }
    }

    /// Name for messages and reports: the bundled name, or the file's path.
    pub fn name(&self) -> String {
        match self {
            Self::Embedded(m) => m.name.to_string(),
            Self::File(p, _) => p.display().to_string(),
        }
    }

    /// One line for messages: the name, and for a bundled model that it is embedded and where
    /// its card is.
    pub fn label(&self) -> String {
        match self {
            Self::Embedded(m) => format!("{} (embedded; card {})", m.name, m.card),
            Self::File(p, _) => p.display().to_string(),
        }
    }

    /// A path for error messages of readers that want one.
    pub fn path_for_errors(&self) -> PathBuf {
        match self {
            Self::Embedded(m) => PathBuf::from(format!("<embedded:{}>", m.name)),
            Self::File(p, _) => p.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_name_is_the_first_embedded_model() {
        let source = ModelSource::resolve(None).unwrap();
        assert_eq!(source.name(), EMBEDDED[0].name);
        assert!(source.label().contains(EMBEDDED[0].card));
    }

    #[test]
    fn every_card_is_in_the_repository() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        for m in EMBEDDED {
            assert!(root.join(m.card).is_file(), "{}: card {} missing", m.name, m.card);
            assert!(ModelSource::is_embedded_name(m.name));
        }
    }

    #[test]
    fn an_unknown_name_lists_the_bundled_models() {
        let err = ModelSource::resolve(Some("no-such-model-or-file")).err().unwrap().to_string();
        assert!(err.contains("no-such-model-or-file") && err.contains(EMBEDDED[0].name), "{err}");
    }
}
