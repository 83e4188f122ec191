//! The one error type of `cairn-features`.

use std::path::PathBuf;
use thiserror::Error;

/// What went wrong while reading an image, extracting features or matching.
#[derive(Debug, Error)]
pub enum FeaturesError {
    #[error("{}: cannot read the file: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a readable image ({reason})", path.display())]
    Decode { path: PathBuf, reason: String },
    #[error("{}: image is {width}x{height}, SIFT needs at least {min}x{min} pixels", path.display())]
    ImageTooSmall {
        path: PathBuf,
        width: u32,
        height: u32,
        min: u32,
    },
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    #[error("descriptor buffer of {len} bytes is not a whole number of 128-byte descriptors")]
    BadDescriptorLength { len: usize },
    #[error("{}: line {line}: {reason}", path.display())]
    PairList {
        path: PathBuf,
        line: usize,
        reason: String,
    },
}
