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
    #[error(
        "camera parameter {index} ({name}) is a focal length and must be positive, got {value}"
    )]
    NonPositiveFocal {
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

/// The message a user reads for `err`: the error and its causes, `: `-separated, leaving out a cause that
/// the message already ends with (library errors print their source themselves: "FILE: no such file").
/// The binary and the Python package both print errors through this, so the text is the same in both.
pub fn error_message(err: &(dyn std::error::Error + 'static)) -> String {
    let mut message = err.to_string();
    let mut cause = err.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !message.ends_with(&text) {
            message.push_str(": ");
            message.push_str(&text);
        }
        cause = c.source();
    }
    message
}
