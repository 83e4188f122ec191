use thiserror::Error;

/// What multi-view stereo cannot work with.
#[derive(Debug, Error)]
pub enum MvsError {
    /// The options are out of range: the field and why.
    #[error("invalid option {field}: {message}")]
    InvalidOption {
        field: &'static str,
        message: String,
    },
    /// An image's pixels do not match the size its camera states.
    #[error(
        "image {name}: {width}x{height} pixels, but its camera says {camera_width}x{camera_height}"
    )]
    ImageSize {
        name: String,
        width: usize,
        height: usize,
        camera_width: u64,
        camera_height: u64,
    },
    /// Stereo needs at least two registered images.
    #[error("the model has {0} registered image(s); multi-view stereo needs at least 2")]
    TooFewImages(usize),
    /// A camera model cannot be undistorted (its inverse fails inside the image).
    #[error("camera {camera}: {message}")]
    Camera { camera: u32, message: String },
    /// A depth or normal map given as input has the wrong size.
    #[error("{what} of image {name}: {message}")]
    Map {
        what: &'static str,
        name: String,
        message: String,
    },
}
