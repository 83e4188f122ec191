//! The crate's one error type.

use thiserror::Error;

/// What can go wrong in `cairn-geometry`. A RANSAC run that finds no model is *not* an error: its
/// [`crate::RansacReport`] says so.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    /// An option is out of range; `field` names it, `value` shows it, `reason` says what is allowed.
    #[error("invalid option {field} = {value}: {reason}")]
    InvalidOption {
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    /// Two inputs that must have the same length do not.
    #[error("length mismatch: {what} has {got} entries, expected {expected}")]
    LengthMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    /// A camera whose pixels cannot be mapped to normalised image coordinates.
    #[error("camera cannot unproject pixel {index} ({x}, {y})")]
    Unprojectable { index: usize, x: f64, y: f64 },
}
