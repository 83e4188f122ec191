use cairn_core::{CameraId, ImageId, Point3DId};
use thiserror::Error;

/// Why an operation on a [`crate::Reconstruction`] was refused. The model is unchanged when one is returned.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SceneError {
    #[error("camera {0} already exists")]
    DuplicateCamera(CameraId),
    #[error("image {0} already exists")]
    DuplicateImage(ImageId),
    #[error("point {0} already exists")]
    DuplicatePoint(Point3DId),
    #[error("camera {0} does not exist")]
    MissingCamera(CameraId),
    #[error("image {0} does not exist")]
    MissingImage(ImageId),
    #[error("point {0} does not exist")]
    MissingPoint(Point3DId),
    #[error("image {image} has {num_points2d} keypoints; index {point2d_idx} is out of range")]
    MissingPoint2D {
        image: ImageId,
        point2d_idx: u32,
        num_points2d: usize,
    },
    #[error("keypoint {point2d_idx} of image {image} already observes point {existing}")]
    Point2DTaken {
        image: ImageId,
        point2d_idx: u32,
        existing: Point3DId,
    },
    #[error("keypoint {point2d_idx} of image {image} observes no point")]
    Point2DFree { image: ImageId, point2d_idx: u32 },
    #[error(
        "keypoint {point2d_idx} of image {image} names point {point} but that point's track does not hold it"
    )]
    InconsistentObservation {
        image: ImageId,
        point2d_idx: u32,
        point: Point3DId,
    },
    #[error("keypoint {point2d_idx} of image {image} appears twice in the track of point {point}")]
    DuplicateTrackElement {
        image: ImageId,
        point2d_idx: u32,
        point: Point3DId,
    },
    #[error("a point needs at least one observation")]
    EmptyTrack,
    #[error("{what} of {whose} is not finite")]
    NonFinite { what: &'static str, whose: String },
}
