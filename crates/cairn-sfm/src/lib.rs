//! # cairn-sfm: the incremental mapper
//!
//! From cameras (known intrinsics), keypoints per image and putative matches per image pair
//! ([`MatchGraph`]) to registered images, a sparse cloud and its tracks ([`cairn_scene::Reconstruction`]):
//!
//! 1. every pair is verified geometrically ([`verify_pair`]: E, F and H by RANSAC), unless it comes with
//!    its verified geometry ([`PairGeometry`], e.g. from a database), which is used as it is;
//! 2. the inliers of the verified pairs make the correspondence graph, whose connected components are the
//!    tracks; a match that would join two keypoints of one image into a track is refused (the track is
//!    split at its weakest link, since the best-supported pairs are joined first);
//! 3. the initial pair is the pair with the most inliers among those that are not planar (H explains at
//!    most [`MapperOptions::init_max_h_inlier_ratio`] of the E/F inliers) and have enough median
//!    triangulation angle; several candidates are tried until one keeps enough points after bundle
//!    adjustment;
//! 4. the next image is the one that sees the most triangulated tracks; it is registered by P3P RANSAC,
//!    then Levenberg-Marquardt on the inliers; its tracks without a point are triangulated (DLT, then
//!    non-linear), keeping observations within the error threshold, in front of the camera and with
//!    enough angle; a local bundle adjustment refines it and its neighbours, and observations with high
//!    error are removed;
//! 5. global bundle adjustment when the model grew, and at the end rounds of retriangulation, global
//!    bundle adjustment and filtering.
//!
//! Intrinsics are held constant, or refined by global bundle adjustment ([`MapperOptions::refine_intrinsics`]);
//! [`Mapper::run_models`] builds one model per group of connected images. Pairs or images that cannot be used are reported in the
//! [`SfmSummary`], never an error: the run returns the model it could build. Every RANSAC seed derives
//! from [`MapperOptions::seed`] (a pair's from the seed and its image ids, [`pair_seed`]), and nothing iterates a hash map where order matters: the same input and
//! seed give the same model.

mod ba;
mod builder;
mod error;
mod global;
mod incremental;
mod input;
mod mapper;
mod options;
mod prepare;
mod registration;
mod summary;
mod verification;

pub use ba::{ModelBaOptions, bundle_adjust_model};
pub use cairn_optim::IntrinsicsGroups;
pub use error::SfmError;
pub use input::{InputImage, MatchGraph, Node, PairInput, Tracks};
pub use mapper::{InitialPairReport, Mapper, MapperOutput};
pub use options::{GlobalOptions, MapperKind, MapperOptions};
pub use prepare::VerifiedPair;
pub use summary::{
    BaReport, GlobalReport, ImageFailure, InitialPairAttempt, PairReport, PhaseSeconds, SfmSummary,
};
pub use verification::{
    InlierCounts, PairGeometry, PairKeypoints, pair_pose, pair_seed, verify_pair,
};
