//! Id newtypes, with COLMAP's widths: camera and image ids are `u32`, point ids `u64`.

use std::fmt;

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $inner:ty) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
        pub struct $name(pub $inner);

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }
    };
}

id_type!(
    /// A camera (one set of intrinsics), COLMAP's `camera_t`.
    CameraId,
    u32
);
id_type!(
    /// An image, COLMAP's `image_t`.
    ImageId,
    u32
);
id_type!(
    /// A 3-D point, COLMAP's `point3D_t`.
    Point3DId,
    u64
);
