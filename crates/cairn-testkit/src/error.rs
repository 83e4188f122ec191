//! The one error type of the testkit.

use cairn_core::CoreError;
use cairn_scene::SceneError;
use thiserror::Error;

/// Why a synthetic scene could not be made.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TestkitError {
    /// A [`crate::SceneConfig`] field is out of range; `reason` says what it must be.
    #[error("scene config: {field} = {value} is invalid: {reason}")]
    InvalidConfig {
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    /// The camera model refused the intrinsics (for example a distortion vector of the wrong length).
    #[error("camera: {0}")]
    Camera(#[from] CoreError),
    /// The reconstruction refused a part; a bug in the generator, reported rather than hidden.
    #[error("reconstruction: {0}")]
    Scene(#[from] SceneError),
}
