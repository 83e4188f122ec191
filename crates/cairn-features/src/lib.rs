//! # cairn-features: from photos to verified correspondences
//!
//! - [`image`]: grey f32 images from PNG / JPEG / PGM / PPM (8 or 16 bit, grey or colour).
//! - [`pyramid`]: separable Gaussian blurs and the SIFT scale space.
//! - [`sift`]: the SIFT detector and descriptor ([`extract_sift`]).
//! - [`matching`]: brute-force matching as a matrix product, ratio test, mutual check.
//! - [`pairs`]: exhaustive, sequential and listed pair selection.
//! - [`pipeline`]: a folder of images into a database, and the database's pairs matched.
//! - [`verify`]: geometric verification of matched pairs (E or F, and H, from `cairn-geometry`).
//! - [`exif`]: the EXIF focal-length tags of JPEG files, for the camera prior.
//! - [`database`]: the features and matches database in COLMAP's SQLite schema.
//!
//! Keypoints are in the input image's pixels with COLMAP's convention: the image corner is (0, 0) and the
//! first pixel's centre is (0.5, 0.5). Descriptors are uint8, 128 per keypoint, row-major.

pub mod database;
pub mod error;
pub mod exif;
pub mod image;
pub mod matching;
pub mod pairs;
pub mod pipeline;
pub mod pyramid;
pub mod sift;
pub mod verify;

pub use database::{Database, TwoViewConfig, TwoViewGeometry, pair_id};
pub use error::FeaturesError;
pub use image::{GrayImage, load_gray};
pub use matching::{
    DescriptorMatrix, Kernel, MatchOptions, match_descriptors, match_descriptors_reference,
    match_descriptors_with,
};
pub use pairs::PairSelection;
pub use pipeline::{CameraOptions, extract_folder, match_database};
pub use sift::{
    DESCRIPTOR_LEN, Features, Keypoint, Normalization, SiftOptions, extract_sift, extract_sift_file,
};
pub use verify::{verify_database, verify_pair};
