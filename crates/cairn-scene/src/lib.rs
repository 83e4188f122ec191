//! # cairn-scene: the reconstruction
//!
//! A [`Reconstruction`] holds cameras (intrinsics), images (name, camera, pose `cam_from_world`, 2-D keypoints
//! each with an optional 3-D point) and 3-D points (position, colour, error and track of observations).
//! Tracks and keypoints always agree: the keypoint `(image, index)` names point `p` exactly when `p`'s track
//! holds `(image, index)`. Every operation that changes one side changes the other, or fails and changes nothing.
//!
//! Containers keep insertion order (and readers insert in file order), so a model read and written back
//! without changes comes out in the same order, byte for byte.

mod error;
mod reconstruction;
mod stats;

pub use error::SceneError;
pub use reconstruction::{Image, Point2D, Point3D, Reconstruction, TrackElement};
pub use stats::ModelStats;
