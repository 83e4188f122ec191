//! Errors of the core types.

use thiserror::Error;

/// What is wrong with a value handed to a core constructor.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    #[error("unknown camera model id {0} (COLMAP ids 0..=6 are supported)")]
    UnknownCameraModelId(i64),
    #[error("unknown camera model name {0:?}")]
    UnknownCameraModelName(String),
    #[error("camera model {model} takes {expected} parameters ({names}), got {got}")]
    WrongParamCount {
        model: &'static str,
        expected: usize,
        names: &'static str,
        got: usize,
    },
    #[error("camera parameter {index} ({name}) is not finite: {value}")]
    NonFiniteParam {
        index: usize,
        name: &'static str,
        value: f64,
    },
    #[error("camera size {width}x{height} is not positive")]
    BadImageSize { width: u64, height: u64 },
    #[error("quaternion (w, x, y, z) = {0:?} is not finite or has zero norm")]
    BadQuaternion([f64; 4]),
    #[error("{what} is not finite: {value:?}")]
    NonFinite { what: &'static str, value: Vec<f64> },
}
