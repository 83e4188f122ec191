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
}

impl NerfError {
    pub(crate) fn config(field: &'static str, message: impl Into<String>) -> Self {
        NerfError::Config {
            field,
            message: message.into(),
        }
    }
}
