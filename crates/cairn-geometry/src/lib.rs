//! # cairn-geometry: robust two-view and absolute-pose geometry
//!
//! Minimal and linear solvers, each a plain function that writes its candidates into a vector the caller
//! owns and documents the equation it solves, its preconditions and its paper:
//!
//! | problem | solvers | residual (all in px²) |
//! |---|---|---|
//! | fundamental matrix | [`fundamental_8pt`] (normalised, rank 2), [`fundamental_7pt`] | [`sampson_error_sq`] |
//! | essential matrix | [`essential_5pt`], [`essential_from_fundamental`] | Sampson, scaled by the focal |
//! | homography | [`homography_4pt`] (normalised DLT) | [`symmetric_transfer_error_sq`] |
//! | relative pose | [`poses_from_essential`], [`relative_pose_from_essential`] (cheirality) | |
//! | triangulation | [`triangulate_dlt`], [`triangulate_nonlinear`], [`triangulation_angle_rad`] | |
//! | absolute pose | [`p3p`] (Lambda Twist), [`pnp_dlt`], [`refine_pose`] (LM, robust loss) | [`reprojection_error_sq`] |
//!
//! One RANSAC driver, [`Ransac`], generic over the [`Estimator`], the [`Sampler`] and the [`Scoring`] (MSAC by
//! default), with adaptive termination and a local-optimisation step; "no model found" is a
//! [`RansacReport`] with `model: None`, not an error.
//!
//! [`two_view_geometry`] estimates E (or F) and H for an image pair and classifies it as COLMAP does.
//!
//! Conventions are those of `cairn-core`: `cam_from_world` poses, normalised image coordinates from
//! [`cairn_core::Camera::cam_from_img`], `x2ᵀ F x1 = 0`, `x2 ~ H x1`, thresholds in pixels.

mod absolute;
mod error;
mod essential;
mod fundamental;
mod homography;
mod linalg;
mod lm;
mod poly;
mod ransac;
mod triangulation;
mod two_view;

pub use absolute::*;
pub use error::GeometryError;
pub use essential::*;
pub use fundamental::*;
pub use homography::*;
pub use linalg::hartley_normalization;
pub use lm::RefineOptions;
pub use poly::{solve_cubic, solve_quadratic};
pub use ransac::*;
pub use triangulation::*;
pub use two_view::*;
