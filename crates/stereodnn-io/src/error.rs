use std::path::PathBuf;
use thiserror::Error;

/// Errors of the readers and writers; each names the file and what was wrong with it.
#[derive(Debug, Error)]
pub enum IoError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a readable image (not an image, truncated, unsupported).
    #[error("{path}: not a readable image: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// The file's content breaks its format.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The image is larger than the reader accepts.
    #[error("{path}: image of {width}×{height} pixels exceeds the limit of {limit_pixels} pixels")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Claimed width.
        width: u64,
        /// Claimed height.
        height: u64,
        /// Accepted pixel count.
        limit_pixels: u64,
    },
    /// Values built from the file are inconsistent.
    #[error("{path}: {source}")]
    Core {
        /// The file.
        path: PathBuf,
        /// What was inconsistent.
        #[source]
        source: stereodnn_core::CoreError,
    },
}

impl IoError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }

    pub(crate) fn format(path: &std::path::Path, message: impl Into<String>) -> Self {
        Self::Format { path: path.to_path_buf(), message: message.into() }
    }

    pub(crate) fn core(path: &std::path::Path, source: stereodnn_core::CoreError) -> Self {
        Self::Core { path: path.to_path_buf(), source }
    }
}
