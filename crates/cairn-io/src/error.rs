use std::path::PathBuf;

use cairn_scene::SceneError;
use thiserror::Error;

/// What went wrong reading or writing a file, and where.
#[derive(Debug, Error)]
pub enum IoError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A text file: `line` is 1-based.
    #[error("{}:{line}: {message}", path.display())]
    Text {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A binary file: `offset` is the byte where the bad value starts.
    #[error("{}: at byte {offset}: {message}", path.display())]
    Binary {
        path: PathBuf,
        offset: u64,
        message: String,
    },
    /// The files parse but do not describe a consistent model.
    #[error("{}: {source}", path.display())]
    Inconsistent {
        path: PathBuf,
        #[source]
        source: SceneError,
    },
    /// A value cannot be written (for example, it is not finite).
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

impl IoError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        IoError::Io {
            path: path.into(),
            source,
        }
    }
}
