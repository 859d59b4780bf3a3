use std::path::PathBuf;
use thiserror::Error;

/// Errors of the data crate; each names the dataset, file or setting and what was wrong.
#[derive(Debug, Error)]
pub enum DataError {
    /// A reader of `stereodnn-io` failed (the message names the file).
    #[error(transparent)]
    Io(#[from] stereodnn_io::IoError),
    /// A file or folder could not be read, listed or written.
    #[error("{path}: {source}")]
    File {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A file's content breaks its format.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A dataset folder does not have the published layout.
    #[error("{dataset} at {root}: {message}")]
    Layout {
        /// Which dataset reader.
        dataset: String,
        /// The folder it was pointed at.
        root: PathBuf,
        /// What is missing or wrong.
        message: String,
    },
    /// A sample index past the end of a dataset.
    #[error("{dataset}: sample {index} out of range (dataset has {len} samples)")]
    OutOfRange {
        /// Dataset name.
        dataset: String,
        /// Requested index.
        index: usize,
        /// Number of samples.
        len: usize,
    },
    /// Parts of a sample that must agree do not (sizes, lengths).
    #[error("{what}: {source}")]
    Core {
        /// What was being built.
        what: String,
        /// The inconsistency.
        #[source]
        source: stereodnn_core::CoreError,
    },
    /// A sample whose parts have different sizes.
    #[error("sample {name}: {message}")]
    Sample {
        /// Sample name.
        name: String,
        /// What disagrees.
        message: String,
    },
    /// A setting that cannot work (zero sizes, empty ranges, ...).
    #[error("invalid {setting}: {message}")]
    Config {
        /// The setting.
        setting: &'static str,
        /// Why it is refused.
        message: String,
    },
    /// A prefetching worker thread stopped.
    #[error("batch loader: {0}")]
    Worker(String),
}

impl DataError {
    pub(crate) fn file(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::File { path: path.to_path_buf(), source }
    }

    pub(crate) fn format(path: &std::path::Path, message: impl Into<String>) -> Self {
        Self::Format { path: path.to_path_buf(), message: message.into() }
    }

    pub(crate) fn layout(dataset: &str, root: &std::path::Path, message: impl Into<String>) -> Self {
        Self::Layout { dataset: dataset.to_string(), root: root.to_path_buf(), message: message.into() }
    }

    pub(crate) fn core(what: impl Into<String>, source: stereodnn_core::CoreError) -> Self {
        Self::Core { what: what.into(), source }
    }

    pub(crate) fn config(setting: &'static str, message: impl Into<String>) -> Self {
        Self::Config { setting, message: message.into() }
    }
}
