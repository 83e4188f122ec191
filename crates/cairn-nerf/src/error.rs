use std::path::PathBuf;

use thiserror::Error;

/// What went wrong in the radiance-field crate.
#[derive(Debug, Error)]
pub enum NerfError {
    /// A configuration value is out of range.
    #[error("invalid config: field `{field}`: {message}")]
    Config {
        field: &'static str,
        message: String,
    },
    /// A checkpoint that cannot be used; `what` names the part.
    #[error("checkpoint: {what}: {message}")]
    Checkpoint { what: &'static str, message: String },
    /// Training data that cannot be used (no rays, mismatched sizes).
    #[error("training data: {0}")]
    Data(String),
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    File {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A value could not be written as JSON.
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    /// Another error, about the contents of a file.
    #[error("{}: {source}", path.display())]
    InFile {
        path: PathBuf,
        source: Box<NerfError>,
    },
}

impl NerfError {
    pub(crate) fn config(field: &'static str, message: impl Into<String>) -> Self {
        NerfError::Config {
            field,
            message: message.into(),
        }
    }

    pub(crate) fn file(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        NerfError::File {
            path: path.into(),
            source,
        }
    }

    /// This error, as about the file `path`.
    pub(crate) fn in_file(self, path: impl Into<PathBuf>) -> Self {
        NerfError::InFile {
            path: path.into(),
            source: Box::new(self),
        }
    }
}
