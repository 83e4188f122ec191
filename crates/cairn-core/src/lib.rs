//! # cairn-core: the conventions every Cairn crate shares
//!
//! ## Poses
//! Every transform is named `b_from_a`: it maps coordinates in frame `a` to frame `b`. The pose stored with an
//! image is `cam_from_world`: `x_cam = R · x_world + t`, and the camera centre in the world is `-Rᵀ t`
//! ([`Rigid3::center`]). Points carry their frame in their name (`point_in_world`, `point_in_cam`).
//!
//! ## Camera axes
//! x right, y down, z forward (the OpenCV / COLMAP convention). A point is in front of the camera when its
//! `z` in the camera frame is positive. Formats with other axes (Blender/NeRF: y up, z backward) are
//! converted by their reader, nowhere else.
//!
//! ## Pixels
//! The corner of the image is (0, 0) and the centre of the first pixel is (0.5, 0.5), as in COLMAP.
//! Coordinates are (x, y) = (column, row). A principal point at `(width / 2, height / 2)` is the image centre.
//!
//! ## Quaternions
//! Unit quaternions are written (w, x, y, z) in the API and in every file ([`rotation::quat_to_wxyz`]);
//! nalgebra's internal storage order (x, y, z, w) never leaves this crate.
//!
//! ## Units
//! Thresholds are in pixels, angles in degrees in options and radians inside. A field's name carries its unit
//! (`max_reproj_error_px`, `min_tri_angle_deg`).
//!
//! ## Precision and randomness
//! Geometry and bundle adjustment use `f64`; images, descriptors and NeRF use `f32`. Every random choice draws
//! from a generator seeded by the caller, so a run with the same inputs and seed gives the same output.
//!
//! ## Camera models
//! [`CameraModel`] carries COLMAP's model ids, names and parameter order, so a camera read from a COLMAP
//! model means the same thing here.

pub mod camera;
pub mod error;
pub mod ids;
pub mod progress;
pub mod rigid;
pub mod rotation;
pub mod sim3;

pub use camera::{Camera, CameraModel};
pub use error::{CoreError, error_message};
pub use ids::{CameraId, ImageId, Point3DId};
pub use progress::{NoProgress, Progress, Stage};
pub use rigid::Rigid3;
pub use sim3::Sim3;

pub use nalgebra::{Matrix3, Point3, UnitQuaternion, Vector2, Vector3};
