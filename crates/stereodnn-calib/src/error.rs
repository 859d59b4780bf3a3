use std::path::PathBuf;
use thiserror::Error;

/// Errors of reading a calibration, rectifying and remapping; each names the calibration file
/// (or `<in memory>` for a rig built in code) and, where there is one, the key at fault.
#[derive(Debug, Error)]
pub enum CalibError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid YAML or JSON.
    #[error("{path}: not a calibration file: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A required key is absent.
    #[error("{path}: missing key `{key}`")]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The key (the first of the accepted spellings).
        key: String,
    },
    /// A key holds a value of the wrong kind (a string where a number is needed, …).
    #[error("{path}: key `{key}`: {message}")]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A matrix has the wrong number of rows, columns or values.
    #[error("{path}: key `{key}`: expected {expected}, got {got}")]
    MatrixShape {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// The shape wanted (`3×3`, …).
        expected: String,
        /// The shape found.
        got: String,
    },
    /// A camera matrix cannot be a pinhole camera (fx or fy not positive, a value not finite).
    #[error("{path}: key `{key}`: not a camera matrix: {message}")]
    InvalidIntrinsics {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The cameras are at the same place: no depth from disparity.
    #[error("{path}: key `{key}`: baseline is 0 (the cameras are at the same place)")]
    ZeroBaseline {
        /// The file.
        path: PathBuf,
        /// The key (`T`, or `projection_matrix` of the right camera for ROS files).
        key: String,
    },
    /// A rotation matrix is not a rotation.
    #[error("{path}: key `{key}`: not a rotation matrix: {message}")]
    NotRotation {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The distortion model or the number of coefficients is not supported.
    #[error("{path}: key `{key}`: unsupported distortion: {message}")]
    UnsupportedDistortion {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// An image does not have the calibration's size.
    #[error(
        "{image}: {width_px}×{height_px} px, but the calibration {path} is for \
         {expected_width_px}×{expected_height_px} px (key `{key}`)"
    )]
    ImageSize {
        /// The calibration file.
        path: PathBuf,
        /// The key of the size in the calibration.
        key: String,
        /// Width the calibration is for, px.
        expected_width_px: usize,
        /// Height the calibration is for, px.
        expected_height_px: usize,
        /// The image (its file or its role).
        image: String,
        /// The image's width, px.
        width_px: usize,
        /// The image's height, px.
        height_px: usize,
    },
    /// The rectification cannot be computed from these values (a degenerate geometry).
    #[error("{path}: cannot rectify: {message}")]
    Degenerate {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}
