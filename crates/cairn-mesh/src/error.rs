use thiserror::Error;

/// What went wrong building a surface.
#[derive(Debug, Error)]
pub enum MeshError {
    /// An option is out of its range; `field` is the option's name.
    #[error("invalid option {field}: {message}")]
    InvalidOption {
        field: &'static str,
        message: String,
    },
    /// The input cannot give a surface (too few points, no cameras, inconsistent lengths).
    #[error("{0}")]
    InvalidInput(String),
}
