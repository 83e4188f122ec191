//! # cairn-testkit: seeded synthetic scenes and ground-truth comparisons
//!
//! Tests of the pipeline need scenes whose answer is known. [`SyntheticScene::generate`] makes one from a
//! [`SceneConfig`]: points in a ball or on a plane, cameras on a ring, a line, a random shell or moving
//! forward, any [`cairn_core::CameraModel`], projections with Gaussian pixel noise and a fraction of
//! outliers, keeping what each camera sees (in front of it and inside its image). The scene hands a test
//! the ground truth, the noisy keypoints (each with the true point it observes and an outlier flag), a
//! [`cairn_scene::Reconstruction`] with the true poses and points and tracks of the noisy keypoints, and the
//! correspondences a perfect matcher would find.
//!
//! [`compare`] measures an estimate against the truth after the Sim(3) alignment that SfM leaves free:
//! rotation errors in degrees and centre errors relative to the size of the camera set.
//! [`transform_reconstruction`] and [`perturb`] make the moved and disturbed models those tests start from.
//!
//! [`data`] locates the real datasets for golden tests (and skips or fails them when absent).
//!
//! Everything random draws from `ChaCha8Rng::seed_from_u64(seed)`: the same config gives the same scene on
//! every machine.
//!
//! ```
//! use cairn_testkit::{compare, CameraLayout, SceneConfig, SyntheticScene};
//!
//! let scene = SyntheticScene::generate(&SceneConfig {
//!     layout: CameraLayout::Random,
//!     num_cameras: 8,
//!     outlier_fraction: 0.1,
//!     seed: 7,
//!     ..SceneConfig::default()
//! })?;
//! assert_eq!(scene.truth.num_reg_images(), 8);
//! let matches = scene.correspondences();
//! assert!(matches.iter().any(|m| m.is_outlier));
//!
//! // An estimate is judged up to a similarity; the truth itself is perfect.
//! let report = compare(&scene.truth, &scene.truth).expect("enough common images");
//! assert!(report.max_rotation_error_deg < 1e-9);
//! # Ok::<(), cairn_testkit::TestkitError>(())
//! ```

mod compare;
mod config;
pub mod data;
mod error;
mod render;
mod scene;
mod transform;

pub use compare::{
    Alignment, COLLINEAR_RATIO, Comparison, ImageError, compare, rotation_angle_deg,
};
pub use config::{
    CameraLayout, PointLayout, RANDOM_PLANE_CAP_DEG, RING_ELEVATION_DEG, SceneConfig,
};
pub use error::TestkitError;
pub use render::{
    DEMO_RING_ELEVATION_DEG, DEMO_RING_RADIUS, Hit, Light, MAX_SAMPLES_PER_AXIS, Material,
    NO_PRIMITIVE, Primitive, RenderOptions, RenderScene, RenderedView, Shape, View, demo_views,
    views_reconstruction,
};
pub use scene::{Correspondence, Keypoint, SyntheticImage, SyntheticScene, gaussian_pair};
pub use transform::{
    Perturbation, perturb, random_sim3, random_unit_vector, transform_reconstruction,
};
