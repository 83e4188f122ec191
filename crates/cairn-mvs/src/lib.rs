//! Multi-view stereo on the CPU: undistortion ([`undistort`]), view selection ([`views`]), PatchMatch depth
//! and normal maps ([`patchmatch`]) and their fusion into a dense cloud ([`fusion`]).
//!
//! This crate works on images and maps in memory; `cairn-pipeline` reads the workspace, writes COLMAP's
//! dense layout through `cairn-io` and runs the stages in order.

mod error;
pub mod fusion;
pub mod image;
pub mod patchmatch;
pub mod undistort;
pub mod views;

pub use error::MvsError;
pub use fusion::{FusedCloud, FusionImage, FusionMethod, FusionOptions, fuse};
pub use image::{Gray, Pyramid};
pub use patchmatch::{DepthNormalMap, Intrinsics, PatchMatchOptions, StereoImage, StereoProblem};
pub use undistort::{undistort_rgb, undistorted_camera};
pub use views::{ViewSelection, ViewSelectionOptions, select_views};

/// The most source images per reference image (one bit each in a pixel's view mask).
pub const MAX_SOURCES: usize = 32;
