//! The one error type of `cairn-sfm`.

use cairn_core::ImageId;
use thiserror::Error;

/// What can go wrong in the mapper. Data that cannot be reconstructed (a pair without enough matches, an
/// image that does not register) is not an error: it is reported in [`crate::SfmSummary`].
#[derive(Debug, Error)]
pub enum SfmError {
    /// The caller asked the mapper to stop ([`cairn_core::Progress::stop_requested`]).
    #[error("interrupted during mapping: the database is kept; run again to map from it")]
    Interrupted,
    #[error("option {field} = {value}: {reason}")]
    InvalidOption {
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("input: {0}")]
    BadInput(String),
    #[error(
        "image {image}: keypoint {index} out of range ({num_keypoints} keypoints) in the matches of pair ({image_a}, {image_b})"
    )]
    KeypointOutOfRange {
        image: ImageId,
        index: u32,
        num_keypoints: usize,
        image_a: ImageId,
        image_b: ImageId,
    },
    #[error("pair ({0}, {1}) names an unknown image")]
    UnknownImage(ImageId, ImageId),
    #[error(transparent)]
    Geometry(#[from] cairn_geometry::GeometryError),
    #[error(transparent)]
    Optim(#[from] cairn_optim::OptimError),
    #[error(transparent)]
    Scene(#[from] cairn_scene::SceneError),
}
