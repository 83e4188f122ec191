//! The generator: points, poses, projections, noise and outliers, and what a test reads from them.

use std::collections::BTreeMap;
use std::f64::consts::TAU;

use cairn_core::{Camera, CameraId, ImageId, Point3DId, Rigid3};
use cairn_scene::{Image, Point2D, Point3D, Reconstruction, TrackElement};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::TestkitError;
use crate::config::{
    CameraLayout, PointLayout, RANDOM_PLANE_CAP_DEG, RING_ELEVATION_DEG, SceneConfig,
};

/// How many times an outlier pixel is redrawn when it falls within `outlier_min_error_px` of the true
/// projection. Bounded so that a tiny image cannot loop forever; the last draw is kept.
const OUTLIER_REDRAWS: usize = 32;

/// A projection counts as visible only where the lens model can be inverted back to the same ray (to this
/// relative tolerance). Strong distortion folds the image over itself far off-axis, so a point well outside
/// the field of view can land inside the image; no real camera sees it there.
const ROUND_TRIP_TOLERANCE: f64 = 1e-6;

/// The generator draws each kind of random choice from its own ChaCha stream of the one seed, so that
/// changing one part of the config (the noise, the outlier fraction, the number of cameras) leaves the
/// others' draws alone: the same seed with more noise gives the same points and poses.
#[derive(Clone, Copy)]
enum Stream {
    Points = 0,
    Poses = 1,
    Noise = 2,
    Outliers = 3,
    Order = 4,
}

fn rng(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

/// One keypoint of a synthetic image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// The observed pixel: the true projection plus Gaussian noise, or a uniformly random pixel for an
    /// outlier. Always inside the image.
    pub xy: Vector2<f64>,
    /// The noise-free projection of the ground-truth point.
    pub xy_true: Vector2<f64>,
    /// The ground-truth point whose projection this keypoint is (an outlier claims it wrongly: its pixel
    /// is unrelated to the point, as with a wrong match). Indexes [`SyntheticScene::points`].
    pub point3d_id: Point3DId,
    /// Whether `xy` was replaced by a random pixel.
    pub is_outlier: bool,
}

/// A synthetic image: its true pose and its keypoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SyntheticImage {
    pub id: ImageId,
    pub name: String,
    pub camera_id: CameraId,
    /// The true pose.
    pub cam_from_world: Rigid3,
    /// In random order (so that no test can rely on keypoint `i` of two images being the same point);
    /// the index in this list is the keypoint's index in every [`Reconstruction`] made from the scene.
    pub keypoints: Vec<Keypoint>,
}

/// Two keypoints of two images that observe the same ground-truth point: a correct match, unless one of
/// the keypoints is an outlier.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Correspondence {
    /// `image_a < image_b`.
    pub image_a: ImageId,
    pub point2d_idx_a: u32,
    pub image_b: ImageId,
    pub point2d_idx_b: u32,
    pub point3d_id: Point3DId,
    /// Either keypoint is an outlier: the match links a pixel to a point it does not show.
    pub is_outlier: bool,
}

/// A seeded synthetic scene with everything a test of SfM needs to know about it.
///
/// Ids: images are numbered from 1 in layout order (named `image0001.png`, …); cameras are number 1, or
/// numbered like the images when `shared_camera` is false; point `Point3DId(i)` is `points[i]`, in every
/// reconstruction made from the scene too.
///
/// Not serialisable, as [`Reconstruction`] is not (its consistency is checked on construction); the
/// config is, and regenerates the scene exactly.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticScene {
    pub config: SceneConfig,
    /// Every ground-truth point in the world, including those that fewer than two images see.
    pub points: Vec<Vector3<f64>>,
    pub cameras: Vec<Camera>,
    pub images: Vec<SyntheticImage>,
    /// The true cameras, poses and points, with every keypoint of every image, and tracks of the inlier
    /// keypoints of each point seen by at least two of them ([`Self::reconstruction`] with
    /// `include_outliers = false`). Outlier keypoints are present but observe nothing. Each point's
    /// `error` is its mean reprojection error over its track.
    pub truth: Reconstruction,
}

impl SyntheticScene {
    /// The scene of `config`; the same config (seed included) gives the same scene, bit for bit.
    pub fn generate(config: &SceneConfig) -> Result<Self, TestkitError> {
        config.validate()?;
        let points = generate_points(config);
        let poses = generate_poses(config);
        let params = config.camera_params();
        let cameras = if config.shared_camera {
            vec![Camera::new(
                CameraId(1),
                config.camera_model,
                config.width,
                config.height,
                params,
            )?]
        } else {
            (1..=poses.len())
                .map(|i| {
                    Camera::new(
                        CameraId(i as u32),
                        config.camera_model,
                        config.width,
                        config.height,
                        params.clone(),
                    )
                })
                .collect::<Result<_, _>>()?
        };

        let mut noise_rng = rng(config.seed, Stream::Noise);
        let mut images = Vec::with_capacity(poses.len());
        for (i, cam_from_world) in poses.into_iter().enumerate() {
            let camera = &cameras[if config.shared_camera { 0 } else { i }];
            let mut keypoints = Vec::new();
            for (p, point_in_world) in points.iter().enumerate() {
                let Some(xy_true) =
                    visible_projection(camera, &cam_from_world.apply(point_in_world))
                else {
                    continue;
                };
                // Drawn for every visible projection, kept or not, so that the noise of one
                // observation does not depend on whether another one left the image.
                let (nx, ny) = gaussian_pair(&mut noise_rng);
                let xy = xy_true + config.noise_px * Vector2::new(nx, ny);
                // A detector finds nothing outside the image; dropping the rare observation pushed out by
                // the noise keeps every observation inside.
                if camera.contains(&xy) {
                    keypoints.push(Keypoint {
                        xy,
                        xy_true,
                        point3d_id: Point3DId(p as u64),
                        is_outlier: false,
                    });
                }
            }
            images.push(SyntheticImage {
                id: ImageId(i as u32 + 1),
                name: format!("image{:04}.png", i + 1),
                camera_id: camera.id,
                cam_from_world,
                keypoints,
            });
        }

        add_outliers(config, &mut images);
        let mut order_rng = rng(config.seed, Stream::Order);
        for image in &mut images {
            image.keypoints.shuffle(&mut order_rng);
        }

        let mut scene = Self {
            config: config.clone(),
            points,
            cameras,
            images,
            truth: Reconstruction::new(),
        };
        scene.truth = scene.reconstruction(false)?;
        Ok(scene)
    }

    /// The true cameras, poses and points with every keypoint, and a track for each point seen by at least
    /// two of the included keypoints: the inliers, and the outliers too when `include_outliers` (a model
    /// whose tracks hold wrong observations, for testing filters and robust losses). Points with shorter
    /// tracks are left out; their keypoints observe nothing.
    pub fn reconstruction(&self, include_outliers: bool) -> Result<Reconstruction, TestkitError> {
        let mut tracks: Vec<Vec<TrackElement>> = vec![Vec::new(); self.points.len()];
        for image in &self.images {
            for (idx, kp) in image.keypoints.iter().enumerate() {
                if (include_outliers || !kp.is_outlier)
                    && let Some(track) = tracks.get_mut(kp.point3d_id.0 as usize)
                {
                    track.push(TrackElement::new(image.id, idx as u32));
                }
            }
        }
        let kept = |id: Point3DId| tracks.get(id.0 as usize).is_some_and(|t| t.len() >= 2);
        let images = self
            .images
            .iter()
            .map(|image| {
                let points2d = image
                    .keypoints
                    .iter()
                    .map(|kp| Point2D {
                        xy: kp.xy,
                        point3d_id: ((include_outliers || !kp.is_outlier) && kept(kp.point3d_id))
                            .then_some(kp.point3d_id),
                    })
                    .collect();
                Image::with_points2d(
                    image.id,
                    image.name.clone(),
                    image.camera_id,
                    image.cam_from_world,
                    points2d,
                )
            })
            .collect();
        let radius = self.config.scene_radius;
        let points3d = self
            .points
            .iter()
            .zip(tracks)
            .enumerate()
            .filter(|(_, (_, track))| track.len() >= 2)
            .map(|(i, (xyz, track))| {
                (
                    Point3DId(i as u64),
                    Point3D::new(*xyz, color_of(xyz, radius), -1.0, track),
                )
            })
            .collect();
        let mut rec = Reconstruction::from_parts(self.cameras.clone(), images, points3d)?;
        rec.update_reprojection_errors();
        Ok(rec)
    }

    /// What a mapper starts from: the cameras (true intrinsics) and the images with their keypoints, all
    /// unregistered (identity poses), and no points.
    pub fn unposed(&self) -> Result<Reconstruction, TestkitError> {
        let mut rec = Reconstruction::new();
        for camera in &self.cameras {
            rec.add_camera(camera.clone())?;
        }
        for image in &self.images {
            rec.add_image(Image::new(
                image.id,
                image.name.clone(),
                image.camera_id,
                Rigid3::identity(),
                image.keypoints.iter().map(|kp| kp.xy),
            ))?;
            rec.deregister_image(image.id)?;
        }
        Ok(rec)
    }

    /// Every pair of keypoints in two different images that observe the same ground-truth point, outliers
    /// included (flagged), ordered by `(image_a, image_b, point2d_idx_a)`: the matches a perfect matcher
    /// would give, to feed a mapper without running feature matching.
    pub fn correspondences(&self) -> Vec<Correspondence> {
        let mut observations: Vec<Vec<(ImageId, u32, bool)>> = vec![Vec::new(); self.points.len()];
        for image in &self.images {
            for (idx, kp) in image.keypoints.iter().enumerate() {
                if let Some(obs) = observations.get_mut(kp.point3d_id.0 as usize) {
                    obs.push((image.id, idx as u32, kp.is_outlier));
                }
            }
        }
        let mut out = Vec::new();
        for (p, obs) in observations.iter().enumerate() {
            for (i, &(image_a, idx_a, outlier_a)) in obs.iter().enumerate() {
                for &(image_b, idx_b, outlier_b) in &obs[i + 1..] {
                    // Images are visited in id order, so `image_a < image_b` already.
                    out.push(Correspondence {
                        image_a,
                        point2d_idx_a: idx_a,
                        image_b,
                        point2d_idx_b: idx_b,
                        point3d_id: Point3DId(p as u64),
                        is_outlier: outlier_a || outlier_b,
                    });
                }
            }
        }
        out.sort_unstable();
        out
    }

    /// [`Self::correspondences`] grouped by image pair `(image_a, image_b)`, `image_a < image_b`.
    pub fn correspondences_by_pair(&self) -> BTreeMap<(ImageId, ImageId), Vec<Correspondence>> {
        let mut pairs: BTreeMap<_, Vec<_>> = BTreeMap::new();
        for c in self.correspondences() {
            pairs.entry((c.image_a, c.image_b)).or_default().push(c);
        }
        pairs
    }

    /// The image with id `id`.
    pub fn image(&self, id: ImageId) -> Option<&SyntheticImage> {
        self.images.iter().find(|i| i.id == id)
    }

    /// The camera that took `image`.
    pub fn camera_of(&self, image: &SyntheticImage) -> Option<&Camera> {
        self.cameras.iter().find(|c| c.id == image.camera_id)
    }

    /// The number of keypoints over all images.
    pub fn num_observations(&self) -> usize {
        self.images.iter().map(|i| i.keypoints.len()).sum()
    }

    /// The number of outlier keypoints over all images.
    pub fn num_outliers(&self) -> usize {
        self.images
            .iter()
            .flat_map(|i| &i.keypoints)
            .filter(|kp| kp.is_outlier)
            .count()
    }
}

/// The pixel of a point in the camera frame when the camera sees it: in front (`z > 0`), inside the image,
/// and where the lens model maps the pixel back to the same ray.
fn visible_projection(camera: &Camera, point_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
    if !point_in_cam.z.is_finite() || point_in_cam.z <= 0.0 {
        return None;
    }
    let xy = camera.img_from_cam(point_in_cam)?;
    if !camera.contains(&xy) {
        return None;
    }
    let normalized = point_in_cam.xy() / point_in_cam.z;
    let back = camera.cam_from_img(&xy)?;
    ((back - normalized).norm() <= ROUND_TRIP_TOLERANCE * (1.0 + normalized.norm())).then_some(xy)
}

/// Two independent standard normal samples (Box–Muller), for noise without a distributions crate.
pub fn gaussian_pair(rng: &mut impl Rng) -> (f64, f64) {
    // 1 - [0, 1) is (0, 1]: the logarithm stays finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (TAU * u2).sin_cos();
    (r * c, r * s)
}

fn generate_points(config: &SceneConfig) -> Vec<Vector3<f64>> {
    let mut rng = rng(config.seed, Stream::Points);
    let r = config.scene_radius;
    let ground = matches!(config.layout, CameraLayout::Ring | CameraLayout::Random);
    (0..config.num_points)
        .map(|_| match config.points {
            PointLayout::Volume => loop {
                // Rejection from the cube: uniform in the ball, about two draws per point.
                let p = Vector3::new(
                    rng.random_range(-1.0..=1.0),
                    rng.random_range(-1.0..=1.0),
                    rng.random_range(-1.0..=1.0),
                );
                if p.norm_squared() <= 1.0 {
                    break r * p;
                }
            },
            PointLayout::Plane => {
                let a = r * rng.random_range(-1.0..=1.0);
                let b = r * rng.random_range(-1.0..=1.0);
                if ground {
                    Vector3::new(a, b, 0.0)
                } else {
                    Vector3::new(a, 0.0, b)
                }
            }
        })
        .collect()
}

fn generate_poses(config: &SceneConfig) -> Vec<Rigid3> {
    let mut rng = rng(config.seed, Stream::Poses);
    let n = config.num_cameras;
    let (r, d) = (config.scene_radius, config.camera_distance);
    // Position along a line of evenly spaced cameras, from 0 to 1.
    let along = |i: usize| {
        if n > 1 {
            i as f64 / (n - 1) as f64
        } else {
            0.0
        }
    };
    (0..n)
        .map(|i| match config.layout {
            CameraLayout::Ring => {
                let azimuth = TAU * i as f64 / n as f64;
                let elevation = RING_ELEVATION_DEG.to_radians();
                let center = d * Vector3::new(
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                );
                look_at(&center, &Vector3::zeros())
            }
            CameraLayout::Line => {
                let center = Vector3::new(-2.0 * r + 4.0 * r * along(i), -d, 0.0);
                look_at(&center, &(center + Vector3::y()))
            }
            CameraLayout::ForwardMotion => {
                let end = match config.points {
                    PointLayout::Volume => -r / 2.0,
                    PointLayout::Plane => -r,
                };
                let center = Vector3::new(0.0, -d + (end + d) * along(i), 0.0);
                look_at(&center, &(center + Vector3::y()))
            }
            CameraLayout::Random => {
                // Uniform on the sphere (or on the cap above a ground plane): z uniform, azimuth uniform.
                let min_z = match config.points {
                    PointLayout::Volume => -1.0,
                    PointLayout::Plane => RANDOM_PLANE_CAP_DEG.to_radians().cos(),
                };
                let z: f64 = rng.random_range(min_z..=1.0);
                let azimuth = rng.random_range(0.0..TAU);
                let rho = (1.0 - z * z).max(0.0).sqrt();
                let direction = Vector3::new(rho * azimuth.cos(), rho * azimuth.sin(), z);
                let center = rng.random_range(d..=1.25 * d) * direction;
                let target = loop {
                    let t = Vector3::new(
                        rng.random_range(-1.0..=1.0),
                        rng.random_range(-1.0..=1.0),
                        rng.random_range(-1.0..=1.0),
                    );
                    if t.norm_squared() <= 1.0 {
                        break 0.2 * r * t;
                    }
                };
                let roll =
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..TAU));
                let upright = look_at(&center, &target);
                Rigid3::from_center(roll * upright.rotation, &center)
            }
        })
        .collect()
}

/// The pose of an upright camera at `center` looking at `target` (`target != center`).
pub(crate) fn look_at(center: &Vector3<f64>, target: &Vector3<f64>) -> Rigid3 {
    let z = (target - center).normalize();
    // x right = forward × up, with up = +z; looking straight up or down, any horizontal x will do.
    let mut x = z.cross(&Vector3::z());
    if x.norm() < 1e-6 {
        x = z.cross(&Vector3::y());
    }
    let x = x.normalize();
    let y = z.cross(&x);
    // The rows of cam_from_world are the camera axes in the world.
    let m = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Rigid3::from_center(rotation, center)
}

/// Replaces exactly `round(outlier_fraction · observations)` observations, chosen uniformly over the whole
/// scene, by uniformly random pixels at least `outlier_min_error_px` from the true projection.
fn add_outliers(config: &SceneConfig, images: &mut [SyntheticImage]) {
    let total: usize = images.iter().map(|i| i.keypoints.len()).sum();
    let count = ((config.outlier_fraction * total as f64).round() as usize).min(total);
    if count == 0 {
        return;
    }
    let mut rng = rng(config.seed, Stream::Outliers);
    let mut chosen = rand::seq::index::sample(&mut rng, total, count).into_vec();
    // In observation order, so that the pixels drawn do not depend on how `sample` orders its output.
    chosen.sort_unstable();
    let (w, h) = (config.width as f64, config.height as f64);
    let mut chosen = chosen.into_iter().peekable();
    let mut flat = 0usize;
    for image in images.iter_mut() {
        for kp in &mut image.keypoints {
            if chosen.next_if_eq(&flat).is_some() {
                let mut xy = kp.xy;
                for _ in 0..OUTLIER_REDRAWS {
                    xy = Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
                    if (xy - kp.xy_true).norm() >= config.outlier_min_error_px {
                        break;
                    }
                }
                kp.xy = xy;
                kp.is_outlier = true;
            }
            flat += 1;
        }
    }
}

/// A colour that varies smoothly over the scene, so that a rendered cloud shows its shape.
fn color_of(xyz: &Vector3<f64>, radius: f64) -> [u8; 3] {
    let channel = |v: f64| ((0.5 + 0.5 * v / radius).clamp(0.0, 1.0) * 255.0).round() as u8;
    [channel(xyz.x), channel(xyz.y), channel(xyz.z)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_core::CameraModel;

    fn camera(model: CameraModel, extra: &[f64]) -> Camera {
        let mut params = model.default_params(500.0, 640, 480);
        for (&i, &v) in model.extra_idxs().iter().zip(extra) {
            params[i] = v;
        }
        Camera::new(CameraId(1), model, 640, 480, params).expect("camera")
    }

    #[test]
    fn behind_and_outside_are_not_visible() {
        let cam = camera(CameraModel::Pinhole, &[]);
        assert!(visible_projection(&cam, &Vector3::new(0.0, 0.0, 1.0)).is_some());
        assert!(visible_projection(&cam, &Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(visible_projection(&cam, &Vector3::new(0.0, 0.0, 0.0)).is_none());
        // 0.7 · 500 px from the centre is past the right edge at 320 px.
        assert!(visible_projection(&cam, &Vector3::new(0.7, 0.0, 1.0)).is_none());
        assert!(visible_projection(&cam, &Vector3::new(0.6, 0.0, 1.0)).is_some());
    }

    #[test]
    fn folded_lens_regions_are_not_visible() {
        // With k = -0.1 the radial map u (1 + k u²) peaks at u = 1.83 and folds back: u = 3.1 lands at
        // u_d = 0.12, well inside the image, though the point is 72° off-axis.
        let cam = camera(CameraModel::SimpleRadial, &[-0.1]);
        let folded = Vector3::new(3.1, 0.0, 1.0);
        let xy = cam.img_from_cam(&folded).expect("projects");
        assert!(cam.contains(&xy));
        assert!(visible_projection(&cam, &folded).is_none());
        assert!(visible_projection(&cam, &Vector3::new(0.3, 0.2, 1.0)).is_some());
    }

    #[test]
    fn box_muller_is_standard_normal() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let samples: Vec<f64> = (0..50_000)
            .flat_map(|_| {
                let (a, b) = gaussian_pair(&mut rng);
                [a, b]
            })
            .collect();
        let n = samples.len() as f64;
        let mean = samples.iter().sum::<f64>() / n;
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let within_one = samples.iter().filter(|x| x.abs() < 1.0).count() as f64 / n;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.02, "{var}");
        assert!((within_one - 0.6827).abs() < 0.01, "{within_one}");
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let center = Vector3::new(3.0, -1.0, 2.0);
        let target = Vector3::new(0.5, 0.2, -0.1);
        let pose = look_at(&center, &target);
        let in_cam = pose.apply(&target);
        assert!(in_cam.xy().norm() < 1e-12 && in_cam.z > 0.0);
        // Upright: the image's down axis points down in the world.
        let down = pose.rotation.inverse() * Vector3::y();
        assert!(down.z < 0.0);
        // Straight down works too.
        let pose = look_at(&Vector3::new(0.0, 0.0, 5.0), &Vector3::zeros());
        assert!(pose.apply(&Vector3::zeros()).xy().norm() < 1e-12);
    }
}
