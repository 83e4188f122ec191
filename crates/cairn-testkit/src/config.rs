//! What a synthetic scene looks like: [`SceneConfig`] and its layouts.

use cairn_core::CameraModel;
use serde::{Deserialize, Serialize};

use crate::TestkitError;

/// Where the cameras are and where they look.
///
/// The world is right-handed with `+z` up; the scene is centred on the origin. In every layout each camera
/// is upright (its image `y` axis, pointing down, is as close to world `-z` as its viewing direction
/// allows), except where [`CameraLayout::Random`] says otherwise.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraLayout {
    /// Evenly spaced on a horizontal circle of radius `camera_distance` around the scene, raised by
    /// [`RING_ELEVATION_DEG`] above the horizon, every camera looking at the scene's centre. The classic
    /// object-centred capture; wide baselines between neighbours when there are few cameras.
    #[default]
    Ring,
    /// Evenly spaced on a line parallel to the world `x` axis at `y = -camera_distance`, from
    /// `x = -2 · scene_radius` to `x = +2 · scene_radius`, all looking along `+y`: a sideways sweep past a
    /// street facade, the cameras at the ends seeing only part of it. The camera centres are collinear,
    /// which [`crate::compare`] handles.
    Line,
    /// Centres uniformly distributed on the spherical shell between `camera_distance` and
    /// `1.25 · camera_distance` (on the cap within [`RANDOM_PLANE_CAP_DEG`] of `+z` when the points lie on
    /// a plane, so that no camera sees the plane edge-on), each looking at a random target within
    /// `0.2 · scene_radius` of the centre and rolled by a uniformly random angle about its optical axis.
    Random,
    /// On the `y` axis, from `y = -camera_distance` to `y = -scene_radius / 2` (to `y = -scene_radius`,
    /// one radius before the wall, for a planar scene), evenly spaced and all looking along `+y`: a camera
    /// driving straight into the scene, the last ones inside the point ball, seeing only what is ahead of
    /// them. The hard case for two-view geometry (epipoles inside the image) and for alignment (collinear
    /// centres).
    ForwardMotion,
}

/// Where the 3-D points are.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum PointLayout {
    /// Uniformly distributed in the ball of radius `scene_radius` about the origin.
    #[default]
    Volume,
    /// Uniformly distributed on a square of half-side `scene_radius` centred on the origin and facing the
    /// cameras: the ground plane `z = 0` for [`CameraLayout::Ring`] and [`CameraLayout::Random`] (seen from
    /// above), the wall `y = 0` for [`CameraLayout::Line`] and [`CameraLayout::ForwardMotion`]. The scene
    /// that makes homographies exact and the fundamental matrix degenerate.
    Plane,
}

/// How far above the horizon the [`CameraLayout::Ring`] cameras sit, seen from the centre, in degrees.
/// High enough that a ground plane is not seen edge-on, low enough to look like an orbit.
pub const RING_ELEVATION_DEG: f64 = 30.0;

/// For a planar scene, the largest angle between a [`CameraLayout::Random`] camera centre and the plane's
/// normal, seen from the centre, in degrees.
pub const RANDOM_PLANE_CAP_DEG: f64 = 60.0;

/// A synthetic scene: its size, cameras, intrinsics, noise and seed.
///
/// A plain struct: change the fields you care about and leave the rest to [`Default`], e.g.
/// `SceneConfig { layout: CameraLayout::Line, noise_px: 0.0, ..Default::default() }`.
/// [`crate::SyntheticScene::generate`] calls [`SceneConfig::validate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SceneConfig {
    /// Number of 3-D points generated (some may be seen by fewer than two cameras). Default 200.
    pub num_points: usize,
    /// Number of cameras (images), at least 2. Default 10.
    pub num_cameras: usize,
    /// Default [`CameraLayout::Ring`].
    pub layout: CameraLayout,
    /// Default [`PointLayout::Volume`].
    pub points: PointLayout,
    /// Any model of [`CameraModel::ALL`]. Default [`CameraModel::Pinhole`].
    pub camera_model: CameraModel,
    /// Image size in pixels. Default 640 × 480.
    pub width: u64,
    pub height: u64,
    /// Focal length in pixels (both focals for the two-focal models); the principal point is the image
    /// centre. Default 500 (a horizontal field of view of about 65° at 640 px).
    pub focal_px: f64,
    /// The model's distortion parameters in COLMAP order ([`CameraModel::extra_idxs`]), or `None` for zero
    /// distortion. Default `None`.
    pub distortion: Option<Vec<f64>>,
    /// One camera shared by all images (`true`), or one camera per image with the same intrinsics, as
    /// COLMAP makes without `--ImageReader.single_camera` (`false`). Default `true`.
    pub shared_camera: bool,
    /// Standard deviation of the Gaussian noise added to each coordinate of each observation, in pixels.
    /// Default 0.5.
    pub noise_px: f64,
    /// Fraction of the observations, in `[0, 1]`, replaced by uniformly random pixels (exactly
    /// `round(fraction · observations)` of them). Default 0.
    pub outlier_fraction: f64,
    /// An outlier lies at least this far from the true projection, in pixels, so that it is an outlier by
    /// any reasonable threshold (a uniform pixel is redrawn, a bounded number of times, when it falls
    /// closer). Default 10.
    pub outlier_min_error_px: f64,
    /// The size of the point set: the radius of the ball, or the half-side of the square. Default 1.
    pub scene_radius: f64,
    /// Distance from the scene's centre to the cameras (see [`CameraLayout`]); more than `scene_radius`,
    /// so that the cameras start outside the scene. Default 4.
    pub camera_distance: f64,
    /// Seed of every random choice. Default 0.
    pub seed: u64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            num_points: 200,
            num_cameras: 10,
            layout: CameraLayout::Ring,
            points: PointLayout::Volume,
            camera_model: CameraModel::Pinhole,
            width: 640,
            height: 480,
            focal_px: 500.0,
            distortion: None,
            shared_camera: true,
            noise_px: 0.5,
            outlier_fraction: 0.0,
            outlier_min_error_px: 10.0,
            scene_radius: 1.0,
            camera_distance: 4.0,
            seed: 0,
        }
    }
}

impl SceneConfig {
    /// Checks every field's range; [`TestkitError::InvalidConfig`] names the first one out of range.
    /// The distortion's length is checked here too, its values by the camera model.
    pub fn validate(&self) -> Result<(), TestkitError> {
        fn invalid(
            field: &'static str,
            value: impl std::fmt::Debug,
            reason: &'static str,
        ) -> TestkitError {
            TestkitError::InvalidConfig {
                field,
                value: format!("{value:?}"),
                reason,
            }
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if self.num_points == 0 {
            return Err(invalid("num_points", self.num_points, "must be at least 1"));
        }
        if self.num_cameras < 2 {
            return Err(invalid(
                "num_cameras",
                self.num_cameras,
                "must be at least 2",
            ));
        }
        if self.width == 0 {
            return Err(invalid("width", self.width, "must be at least 1"));
        }
        if self.height == 0 {
            return Err(invalid("height", self.height, "must be at least 1"));
        }
        if !positive(self.focal_px) {
            return Err(invalid(
                "focal_px",
                self.focal_px,
                "must be finite and positive",
            ));
        }
        if let Some(distortion) = &self.distortion {
            if distortion.len() != self.camera_model.extra_idxs().len() {
                return Err(invalid(
                    "distortion",
                    distortion,
                    "must hold exactly the model's distortion parameters (CameraModel::extra_idxs)",
                ));
            }
            if !distortion.iter().all(|v| v.is_finite()) {
                return Err(invalid("distortion", distortion, "must be finite"));
            }
        }
        if !non_negative(self.noise_px) {
            return Err(invalid(
                "noise_px",
                self.noise_px,
                "must be finite and non-negative",
            ));
        }
        if !(0.0..=1.0).contains(&self.outlier_fraction) {
            return Err(invalid(
                "outlier_fraction",
                self.outlier_fraction,
                "must be in [0, 1]",
            ));
        }
        if !non_negative(self.outlier_min_error_px) {
            return Err(invalid(
                "outlier_min_error_px",
                self.outlier_min_error_px,
                "must be finite and non-negative",
            ));
        }
        if !positive(self.scene_radius) {
            return Err(invalid(
                "scene_radius",
                self.scene_radius,
                "must be finite and positive",
            ));
        }
        if !(self.camera_distance.is_finite() && self.camera_distance > self.scene_radius) {
            return Err(invalid(
                "camera_distance",
                self.camera_distance,
                "must be finite and larger than scene_radius (cameras start outside the scene)",
            ));
        }
        Ok(())
    }

    /// The camera parameters: [`CameraModel::default_params`] with the distortion, if any, written in.
    pub fn camera_params(&self) -> Vec<f64> {
        let mut params = self
            .camera_model
            .default_params(self.focal_px, self.width, self.height);
        if let Some(distortion) = &self.distortion {
            for (&i, &value) in self.camera_model.extra_idxs().iter().zip(distortion) {
                if let Some(p) = params.get_mut(i) {
                    *p = value;
                }
            }
        }
        params
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid() {
        assert_eq!(SceneConfig::default().validate(), Ok(()));
    }

    #[test]
    fn out_of_range_fields_are_named() {
        let field_of = |config: SceneConfig| match config.validate() {
            Err(TestkitError::InvalidConfig { field, .. }) => field,
            other => panic!("expected InvalidConfig, got {other:?}"),
        };
        let base = SceneConfig::default;
        assert_eq!(
            field_of(SceneConfig {
                num_points: 0,
                ..base()
            }),
            "num_points"
        );
        assert_eq!(
            field_of(SceneConfig {
                num_cameras: 1,
                ..base()
            }),
            "num_cameras"
        );
        assert_eq!(field_of(SceneConfig { width: 0, ..base() }), "width");
        assert_eq!(
            field_of(SceneConfig {
                focal_px: f64::NAN,
                ..base()
            }),
            "focal_px"
        );
        assert_eq!(
            field_of(SceneConfig {
                noise_px: -1.0,
                ..base()
            }),
            "noise_px"
        );
        assert_eq!(
            field_of(SceneConfig {
                outlier_fraction: 1.5,
                ..base()
            }),
            "outlier_fraction"
        );
        assert_eq!(
            field_of(SceneConfig {
                scene_radius: 0.0,
                ..base()
            }),
            "scene_radius"
        );
        assert_eq!(
            field_of(SceneConfig {
                camera_distance: 0.5,
                ..base()
            }),
            "camera_distance"
        );
        let wrong_length = SceneConfig {
            camera_model: CameraModel::OpenCv,
            distortion: Some(vec![0.1]),
            ..base()
        };
        assert_eq!(field_of(wrong_length), "distortion");
    }

    #[test]
    fn distortion_lands_in_the_extra_params() {
        let config = SceneConfig {
            camera_model: CameraModel::OpenCv,
            distortion: Some(vec![0.1, -0.02, 0.001, -0.002]),
            ..SceneConfig::default()
        };
        assert_eq!(
            config.camera_params(),
            vec![500.0, 500.0, 320.0, 240.0, 0.1, -0.02, 0.001, -0.002]
        );
    }
}
