//! # cairn-features: from photos to putative correspondences
//!
//! - [`image`]: grey f32 images from PNG / JPEG / PGM / PPM (8 or 16 bit, grey or colour).
//! - [`pyramid`]: separable Gaussian blurs and the SIFT scale space.
//! - [`sift`]: the SIFT detector and descriptor ([`extract_sift`]).
//! - [`matching`]: brute-force matching as a matrix product, ratio test, mutual check.
//! - [`pairs`]: exhaustive, sequential and listed pair selection.
//! - [`exif`]: the EXIF focal-length tags of JPEG files, for the camera prior.
//!
//! The COLMAP database, the folder-to-database stages and geometric verification are `cairn-pipeline`'s:
//! this crate computes, it does not store, and depends on `cairn-core` only.
//!
//! Keypoints are in the input image's pixels with COLMAP's convention: the image corner is (0, 0) and the
//! first pixel's centre is (0.5, 0.5). Descriptors are uint8, 128 per keypoint, row-major.

pub mod error;
pub mod exif;
pub mod image;
pub mod matching;
pub mod pairs;
pub mod pyramid;
pub mod sift;

pub use error::FeaturesError;
pub use image::{GrayImage, load_gray};
pub use matching::{
    DescriptorMatrix, Kernel, MatchOptions, match_descriptors, match_descriptors_reference,
    match_descriptors_with,
};
pub use pairs::PairSelection;
pub use sift::{
    DESCRIPTOR_LEN, FeatureKeypoint, Features, Keypoint, Normalization, SiftOptions, extract_sift,
    extract_sift_file,
};
