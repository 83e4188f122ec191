//! A small seeded ray-caster: photos of a textured synthetic scene with known cameras, and the true depth
//! and normal maps that go with them.
//!
//! The SfM tests with [`crate::SyntheticScene`] start from keypoints; this module starts one step earlier,
//! from pixels, so that a test (and `cairn demo`) can run the real detector, matcher, verification and
//! mapper and compare the result with the truth, and so that dense stereo has exact depth and normals to
//! be judged against.
//!
//! # The scene
//! A [`RenderScene`] is a list of [`Primitive`]s — bounded or unbounded textured planes, rotated boxes and
//! spheres — under one directional [`Light`], in front of a sky that depends only on the direction of the
//! ray (it is at infinity, so it looks the same from every camera centre and carries no parallax, and it is
//! a smooth gradient, so that it offers the detector nothing to match). [`RenderScene::demo`] builds the
//! scene of `cairn demo`: a textured ground plane with boxes and spheres of several sizes on it, and
//! [`demo_views`] the cameras on a ring around it.
//!
//! # Textures
//! SIFT needs blobs and corners at several scales and, above all, no repetition: a checkerboard or any
//! periodic pattern gives every keypoint many look-alikes and defeats the ratio test. Each surface's albedo
//! is therefore a procedural function of the hit point **in the primitive's own frame** (so it is the same
//! from every view and moves with a rotated box): multi-octave value noise (each octave rotated so that the
//! lattice never lines up) for the brightness, and two layers of randomly placed, sized and coloured discs
//! (balls on a sphere), one a few times smaller than the other, for sharp edges. Everything is drawn from an
//! integer hash of the lattice cell and the material's seed: no tables, no allocation, and the same seed
//! gives the same texture on every machine. Flat surfaces (planes and box faces) use the 2-D form, twice as
//! cheap as the 3-D one that spheres need.
//!
//! # Shading
//! Lambertian: `albedo · (ambient + (1 - ambient) · max(0, n·l) · visible)`, with a shadow ray towards the
//! light when [`Light::shadows`] is set. Shading that does not depend on the viewer keeps every surface point
//! the same colour in every photo, which is what both feature matching and multi-view stereo assume.
//!
//! # Cameras and pixels
//! Any [`Camera`] model renders correctly: each sample's pixel is turned into a ray by the model's own
//! inverse [`Camera::cam_from_img`] (lens distortion included), the ray in the camera frame is
//! `(x, y, 1)` and goes to the world through the pose `cam_from_world`. Pixel `(col, row)` covers
//! `[col, col + 1) × [row, row + 1)`, its centre at `(col + 0.5, row + 0.5)` (COLMAP's convention).
//!
//! # What a view holds
//! [`RenderedView`] holds the RGB8 photo, and per pixel the z-depth (along the camera's optical axis, as in
//! COLMAP's depth maps, **0 where the ray hits nothing**), the unit normal in the camera frame facing the
//! camera (0 where nothing is hit) and the primitive hit ([`NO_PRIMITIVE`] where none). The colour is the
//! mean of `n × n` stratified, jittered sub-samples (seeded), so that edges and fine texture are not
//! aliased and the detector can localise to sub-pixel accuracy; depth, normal and primitive come from the
//! one ray through the pixel centre, so that they are exact for that ray and a test can re-project them.
//! Optional Gaussian pixel noise (seeded) imitates a sensor.
//!
//! Rows are rendered in parallel with rayon (on the pool the caller runs in: wrap the call in
//! `ThreadPool::install` to limit the threads); the work per ray allocates nothing. Each row draws its
//! jitter and noise from its own ChaCha stream, so the result does not depend on the thread count.
//!
//! ```
//! use cairn_testkit::{RenderOptions, RenderScene, demo_views};
//!
//! let scene = RenderScene::demo(1)?;
//! let views = demo_views(12, 160, 120, 144.0, 1, None)?;
//! let photo = scene.render(&views[0].camera, &views[0].cam_from_world, &RenderOptions::default())?;
//! assert_eq!(photo.rgb.len(), 160 * 120 * 3);
//! // The ring looks at the scene: the centre pixel sees something, at a positive depth.
//! assert!(photo.depth_at(80, 60) > 0.0);
//! # Ok::<(), cairn_testkit::TestkitError>(())
//! ```

use std::f64::consts::TAU;

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Rigid3};
use cairn_scene::{Image, Reconstruction};
use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::{TestkitError, gaussian_pair};

/// The primitive id of a pixel whose centre ray hits nothing.
pub const NO_PRIMITIVE: u32 = u32::MAX;

/// Rays start this far along their direction (in scene units per unit of direction length), and shadow
/// rays this far off the surface, so that a surface does not shadow or hit itself through rounding.
const RAY_EPSILON: f64 = 1e-7;
const SHADOW_OFFSET: f64 = 1e-6;

/// The most sub-samples per pixel axis [`RenderOptions::samples_per_axis`] accepts.
pub const MAX_SAMPLES_PER_AXIS: u32 = 8;

fn invalid(field: &'static str, value: impl std::fmt::Debug, reason: &'static str) -> TestkitError {
    TestkitError::InvalidConfig {
        field,
        value: format!("{value:?}"),
        reason,
    }
}

/// The geometry of a [`Primitive`], in world coordinates.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// The plane through `origin` spanned by the orthonormal `u_axis` and `v_axis` (normal `u × v`), bounded
    /// to `|u| ≤ half_extent[0]`, `|v| ≤ half_extent[1]` about the origin (infinite half-extents make it
    /// unbounded). Two-sided: it is lit on the side of its normal only. Texture coordinates are `(u, v)`.
    Plane {
        origin: Vector3<f64>,
        u_axis: Vector3<f64>,
        v_axis: Vector3<f64>,
        half_extent: [f64; 2],
    },
    /// The box of half-sizes `half_size` along its own axes, centred on `center`, rotated by
    /// `world_from_box`. Textured in its own frame, so that the texture turns with it.
    Box {
        center: Vector3<f64>,
        world_from_box: UnitQuaternion<f64>,
        half_size: Vector3<f64>,
    },
    /// Textured in its own frame (`x - center`), axis-aligned with the world.
    Sphere { center: Vector3<f64>, radius: f64 },
}

/// The procedural texture of a [`Primitive`] (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// The base colour, linear RGB in `[0, 1]`; the texture modulates it and paints discs over it.
    pub color: [f32; 3],
    /// The size of the larger discs' cells in scene units: the noise's coarsest wavelength is four times
    /// this, its finest half of it, and the smaller discs' cells a third of it. Pick it so that a
    /// third of it spans a few pixels in the photos.
    pub feature_size: f64,
    /// Seed of the texture's hash: two materials with different seeds share no pattern.
    pub seed: u32,
}

/// One object of a [`RenderScene`].
#[derive(Clone, Debug, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub material: Material,
}

/// The one directional light.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    /// The direction from the scene towards the light, in the world (normalised by [`RenderScene::new`]).
    pub direction_to_light: Vector3<f64>,
    /// The fraction of the albedo seen where the light does not reach, in `[0, 1]`.
    pub ambient: f32,
    /// Whether to cast shadow rays (shadows are fixed on the surfaces, so the same in every view).
    pub shadows: bool,
}

impl Default for Light {
    /// From high up, in front and to the side of the default ring's first camera; ambient 0.35; shadows.
    fn default() -> Self {
        Self {
            direction_to_light: Vector3::new(0.45, -0.35, 0.82),
            ambient: 0.35,
            shadows: true,
        }
    }
}

/// How to render a view.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Stratified jittered colour sub-samples per pixel axis (`n × n` per pixel), 1 to
    /// [`MAX_SAMPLES_PER_AXIS`]. Default 2.
    pub samples_per_axis: u32,
    /// Standard deviation of the Gaussian noise added to each colour channel, in 8-bit levels (of 255).
    /// Default 0.
    pub noise_std_8bit: f32,
    /// Seed of the jitter and the noise. Give each view of a set its own (as [`RenderScene::render_views`]
    /// does), or their noise is the same pattern. Default 0.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            samples_per_axis: 2,
            noise_std_8bit: 0.0,
            seed: 0,
        }
    }
}

impl RenderOptions {
    /// [`TestkitError::InvalidConfig`] names the first field out of range.
    pub fn validate(&self) -> Result<(), TestkitError> {
        if !(1..=MAX_SAMPLES_PER_AXIS).contains(&self.samples_per_axis) {
            return Err(invalid(
                "samples_per_axis",
                self.samples_per_axis,
                "must be in 1..=MAX_SAMPLES_PER_AXIS",
            ));
        }
        if !(self.noise_std_8bit.is_finite() && self.noise_std_8bit >= 0.0) {
            return Err(invalid(
                "noise_std_8bit",
                self.noise_std_8bit,
                "must be finite and non-negative",
            ));
        }
        Ok(())
    }
}

/// The first surface a ray meets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// The ray parameter: the hit is `origin + t · direction` (a distance for a unit direction; the
    /// z-depth for a camera ray `(x, y, 1)`).
    pub t: f64,
    pub point_in_world: Vector3<f64>,
    /// The unit surface normal in the world, turned to face the ray's origin.
    pub normal_in_world: Vector3<f64>,
    /// The index of the primitive in [`RenderScene::primitives`].
    pub primitive: u32,
}

/// One rendered view: the photo and the true depth, normal and primitive of each pixel, all row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderedView {
    pub width: usize,
    pub height: usize,
    /// `width × height × 3` bytes, RGB.
    pub rgb: Vec<u8>,
    /// `width × height` z-depths of the pixel-centre rays (along the camera's `z` axis), 0 where the ray
    /// hits nothing (COLMAP's convention for a missing depth).
    pub depth: Vec<f32>,
    /// `width × height × 3`: the unit normal of each pixel-centre hit in the camera frame, facing the camera
    /// (`n · ray < 0`), as COLMAP's normal maps store it; zero where nothing is hit.
    pub normals: Vec<f32>,
    /// `width × height` primitive indices, [`NO_PRIMITIVE`] where nothing is hit.
    pub primitive: Vec<u32>,
}

impl RenderedView {
    /// The z-depth at pixel `(col, row)`, 0 for no hit or outside the image.
    pub fn depth_at(&self, col: usize, row: usize) -> f32 {
        self.index(col, row)
            .and_then(|i| self.depth.get(i).copied())
            .unwrap_or(0.0)
    }

    /// The camera-frame normal at pixel `(col, row)`, zero for no hit or outside the image.
    pub fn normal_at(&self, col: usize, row: usize) -> Vector3<f32> {
        self.index(col, row)
            .and_then(|i| self.normals.get(3 * i..3 * i + 3))
            .map_or_else(Vector3::zeros, |n| Vector3::new(n[0], n[1], n[2]))
    }

    /// The primitive at pixel `(col, row)`, [`NO_PRIMITIVE`] for no hit or outside the image.
    pub fn primitive_at(&self, col: usize, row: usize) -> u32 {
        self.index(col, row)
            .and_then(|i| self.primitive.get(i).copied())
            .unwrap_or(NO_PRIMITIVE)
    }

    /// The colour at pixel `(col, row)`, black outside the image.
    pub fn rgb_at(&self, col: usize, row: usize) -> [u8; 3] {
        self.index(col, row)
            .and_then(|i| self.rgb.get(3 * i..3 * i + 3))
            .map_or([0; 3], |c| [c[0], c[1], c[2]])
    }

    /// The photo as 8-bit grey (Rec. 601 luma), `width × height` bytes: what a detector reads.
    pub fn gray(&self) -> Vec<u8> {
        self.rgb
            .chunks_exact(3)
            .map(|c| {
                let y = 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32;
                y.round().clamp(0.0, 255.0) as u8
            })
            .collect()
    }

    fn index(&self, col: usize, row: usize) -> Option<usize> {
        (col < self.width && row < self.height).then_some(row * self.width + col)
    }
}

/// A camera and where it is: one photo to render.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// The image's file name, `image0001.png`, … (as [`crate::SyntheticScene`] names them).
    pub name: String,
    pub camera: Camera,
    pub cam_from_world: Rigid3,
}

/// A primitive prepared for tracing (rotations as matrices, normals precomputed).
#[derive(Clone, Debug)]
enum Compiled {
    Plane {
        origin: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        normal: Vector3<f64>,
        half: [f64; 2],
    },
    Box {
        center: Vector3<f64>,
        box_from_world: Matrix3<f64>,
        world_from_box: Matrix3<f64>,
        half: Vector3<f64>,
        /// The squared radius of the bounding sphere, for a cheap first rejection.
        bound_sq: f64,
    },
    Sphere {
        center: Vector3<f64>,
        radius: f64,
    },
}

/// Where on its surface a hit lies, for the texture.
#[derive(Clone, Copy, Debug)]
enum Chart {
    /// A point of a flat face: 2-D coordinates and the face's index (which varies the pattern).
    Flat { u: f64, v: f64, face: u32 },
    /// A point in the primitive's frame.
    Solid(Vector3<f64>),
}

/// A scene to photograph: textured primitives, a light and a sky. Validated on construction.
#[derive(Clone, Debug)]
pub struct RenderScene {
    primitives: Vec<Primitive>,
    compiled: Vec<Compiled>,
    /// Indices of the planes, tested by every ray.
    planes: Vec<u32>,
    /// Indices of the boxes and spheres, tested only by rays that enter `solid_bounds`.
    solids: Vec<u32>,
    solid_bounds: Aabb,
    light: Light,
    sky: [[f32; 3]; 2],
}

impl RenderScene {
    /// A scene of `primitives` under `light`, with a sky that blends from `sky[0]` at and below the horizon
    /// to `sky[1]` straight up (linear RGB in `[0, 1]`).
    ///
    /// [`TestkitError::InvalidConfig`] when a primitive is degenerate (plane axes not orthonormal,
    /// non-positive sizes, non-finite values), a texture's feature size is not positive, the light's
    /// direction is zero or its ambient term is outside `[0, 1]`.
    pub fn new(
        primitives: Vec<Primitive>,
        light: Light,
        sky: [[f32; 3]; 2],
    ) -> Result<Self, TestkitError> {
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        let mut compiled = Vec::with_capacity(primitives.len());
        for p in &primitives {
            if !(p.material.feature_size.is_finite() && p.material.feature_size > 0.0) {
                return Err(invalid(
                    "material.feature_size",
                    p.material.feature_size,
                    "must be finite and positive",
                ));
            }
            compiled.push(match &p.shape {
                Shape::Plane {
                    origin,
                    u_axis,
                    v_axis,
                    half_extent,
                } => {
                    let orthonormal = (u_axis.norm() - 1.0).abs() < 1e-9
                        && (v_axis.norm() - 1.0).abs() < 1e-9
                        && u_axis.dot(v_axis).abs() < 1e-9;
                    if !(finite(origin) && orthonormal) {
                        return Err(invalid(
                            "Shape::Plane",
                            &p.shape,
                            "origin must be finite and u_axis, v_axis orthonormal",
                        ));
                    }
                    if !half_extent.iter().all(|h| *h > 0.0) {
                        return Err(invalid(
                            "Shape::Plane.half_extent",
                            half_extent,
                            "must be positive (infinite for an unbounded plane)",
                        ));
                    }
                    Compiled::Plane {
                        origin: *origin,
                        u: *u_axis,
                        v: *v_axis,
                        normal: u_axis.cross(v_axis),
                        half: *half_extent,
                    }
                }
                Shape::Box {
                    center,
                    world_from_box,
                    half_size,
                } => {
                    if !(finite(center) && world_from_box.coords.iter().all(|x| x.is_finite())) {
                        return Err(invalid(
                            "Shape::Box",
                            &p.shape,
                            "center and rotation must be finite",
                        ));
                    }
                    if !half_size.iter().all(|h| h.is_finite() && *h > 0.0) {
                        return Err(invalid(
                            "Shape::Box.half_size",
                            half_size,
                            "must be finite and positive",
                        ));
                    }
                    let world_from_box = *world_from_box.to_rotation_matrix().matrix();
                    Compiled::Box {
                        center: *center,
                        box_from_world: world_from_box.transpose(),
                        world_from_box,
                        half: *half_size,
                        bound_sq: half_size.norm_squared(),
                    }
                }
                Shape::Sphere { center, radius } => {
                    if !(finite(center) && radius.is_finite() && *radius > 0.0) {
                        return Err(invalid(
                            "Shape::Sphere",
                            &p.shape,
                            "center must be finite and radius finite and positive",
                        ));
                    }
                    Compiled::Sphere {
                        center: *center,
                        radius: *radius,
                    }
                }
            });
        }
        let norm = light.direction_to_light.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(invalid(
                "light.direction_to_light",
                light.direction_to_light,
                "must be finite and non-zero",
            ));
        }
        if !(0.0..=1.0).contains(&light.ambient) {
            return Err(invalid("light.ambient", light.ambient, "must be in [0, 1]"));
        }
        if !sky.iter().flatten().all(|c| c.is_finite()) {
            return Err(invalid("sky", sky, "must be finite"));
        }
        let light = Light {
            direction_to_light: light.direction_to_light / norm,
            ..light
        };
        let (mut planes, mut solids) = (Vec::new(), Vec::new());
        let mut solid_bounds = Aabb::EMPTY;
        for (i, c) in compiled.iter().enumerate() {
            match c {
                Compiled::Plane { .. } => planes.push(i as u32),
                Compiled::Box {
                    center, bound_sq, ..
                } => {
                    solids.push(i as u32);
                    solid_bounds.add_ball(center, bound_sq.sqrt());
                }
                Compiled::Sphere { center, radius } => {
                    solids.push(i as u32);
                    solid_bounds.add_ball(center, *radius);
                }
            }
        }
        Ok(Self {
            primitives,
            compiled,
            planes,
            solids,
            solid_bounds,
            light,
            sky,
        })
    }

    /// The scene of `cairn demo` for `seed`: a 24 × 24 textured ground plane (`z = 0`, `+z` up) with four
    /// boxes (turned about the vertical, one of them tall) and four spheres, of sizes from 0.35 to 1.9, all
    /// resting on the ground within 3.6 of the origin and not touching each other, each with its own colour
    /// and texture. Made to be seen by [`demo_views`]: its texture's finest detail spans a few pixels at the
    /// ring's distance with a focal length of about 0.9 × the image width.
    pub fn demo(seed: u64) -> Result<Self, TestkitError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut primitives = vec![Primitive {
            shape: Shape::Plane {
                origin: Vector3::zeros(),
                u_axis: Vector3::x(),
                v_axis: Vector3::y(),
                half_extent: [12.0, 12.0],
            },
            material: Material {
                color: [0.72, 0.66, 0.55],
                feature_size: 0.3,
                seed: rng.random(),
            },
        }];
        // Footprints (centre, radius) of what stands on the ground, to keep the objects apart.
        let mut placed: Vec<(Vector2<f64>, f64)> = Vec::new();
        let mut place = |rng: &mut ChaCha8Rng, radius: f64| -> Vector2<f64> {
            let mut best = Vector2::zeros();
            for _ in 0..200 {
                let r = rng.random_range(0.0..(3.6 - radius).max(0.1));
                let a = rng.random_range(0.0..TAU);
                let c = Vector2::new(r * a.cos(), r * a.sin());
                best = c;
                if placed
                    .iter()
                    .all(|(o, ro)| (o - c).norm() > ro + radius + 0.15)
                {
                    break;
                }
            }
            placed.push((best, radius));
            best
        };
        // Boxes: (half width, half depth, half height); the first one tall.
        let boxes = [
            (0.45, 0.45, 0.95),
            (0.8, 0.55, 0.45),
            (0.5, 0.35, 0.3),
            (0.65, 0.65, 0.6),
        ];
        for (i, &(hx, hy, hz)) in boxes.iter().enumerate() {
            let jitter = rng.random_range(0.85..1.15);
            let half = Vector3::new(hx, hy, hz) * jitter;
            let c = place(&mut rng, half.xy().norm());
            let yaw = rng.random_range(0.0..TAU);
            primitives.push(Primitive {
                shape: Shape::Box {
                    center: Vector3::new(c.x, c.y, half.z),
                    world_from_box: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                    half_size: half,
                },
                material: Material {
                    color: random_color(&mut rng, i as f32 / 4.0),
                    feature_size: 0.16 + 0.06 * (i % 2) as f64,
                    seed: rng.random(),
                },
            });
        }
        let radii = [0.95, 0.6, 0.45, 0.35];
        for (i, &r) in radii.iter().enumerate() {
            let radius = r * rng.random_range(0.9..1.1);
            let c = place(&mut rng, radius);
            primitives.push(Primitive {
                shape: Shape::Sphere {
                    center: Vector3::new(c.x, c.y, radius),
                    radius,
                },
                material: Material {
                    color: random_color(&mut rng, 0.125 + i as f32 / 4.0),
                    feature_size: 0.12 + 0.04 * (i % 2) as f64,
                    seed: rng.random(),
                },
            });
        }
        Self::new(
            primitives,
            Light::default(),
            [[0.80, 0.84, 0.88], [0.42, 0.58, 0.82]],
        )
    }

    /// The primitives, in the order their indices ([`Hit::primitive`], [`RenderedView::primitive`]) count.
    pub fn primitives(&self) -> &[Primitive] {
        &self.primitives
    }

    /// The light, its direction normalised.
    pub fn light(&self) -> &Light {
        &self.light
    }

    /// The first surface along the ray `origin + t · direction`, `t > 0` (`direction` need not be unit).
    pub fn trace(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
        let (t, primitive) = self.nearest(origin, direction, f64::INFINITY)?;
        let point_in_world = origin + t * direction;
        let (mut normal, _) = self.surface(primitive, &point_in_world);
        if normal.dot(direction) > 0.0 {
            normal = -normal;
        }
        Some(Hit {
            t,
            point_in_world,
            normal_in_world: normal,
            primitive,
        })
    }

    /// The view from `camera` at `cam_from_world` (see the module docs for what it holds).
    ///
    /// [`TestkitError::InvalidConfig`] for invalid options or a pose that is not finite.
    pub fn render(
        &self,
        camera: &Camera,
        cam_from_world: &Rigid3,
        options: &RenderOptions,
    ) -> Result<RenderedView, TestkitError> {
        options.validate()?;
        if !cam_from_world.is_finite() {
            return Err(invalid("cam_from_world", cam_from_world, "must be finite"));
        }
        let (width, height) = (camera.width as usize, camera.height as usize);
        let n = width * height;
        let mut rgb = vec![0u8; 3 * n];
        let mut depth = vec![0f32; n];
        let mut normals = vec![0f32; 3 * n];
        let mut primitive = vec![NO_PRIMITIVE; n];
        let cam_from_world_r = *cam_from_world.rotation.to_rotation_matrix().matrix();
        let world_from_cam_r = cam_from_world_r.transpose();
        let center = cam_from_world.center();
        let ctx = ViewContext {
            scene: self,
            camera,
            world_from_cam: world_from_cam_r,
            cam_from_world: cam_from_world_r,
            center,
            options,
        };
        rgb.par_chunks_mut(3 * width)
            .zip(depth.par_chunks_mut(width))
            .zip(normals.par_chunks_mut(3 * width))
            .zip(primitive.par_chunks_mut(width))
            .enumerate()
            .for_each(|(row, (((rgb, depth), normals), primitive))| {
                ctx.render_row(row, rgb, depth, normals, primitive);
            });
        Ok(RenderedView {
            width,
            height,
            rgb,
            depth,
            normals,
            primitive,
        })
    }

    /// [`Self::render`] of each view in turn, view `i` with the seed `options.seed` mixed with `i` (so that
    /// every photo has its own jitter and noise, and the set is reproducible).
    pub fn render_views(
        &self,
        views: &[View],
        options: &RenderOptions,
    ) -> Result<Vec<RenderedView>, TestkitError> {
        views
            .iter()
            .enumerate()
            .map(|(i, view)| self.render_view(view, i, options))
            .collect()
    }

    /// View `index` of a set, as [`RenderScene::render_views`] renders it (its own seed derived from the
    /// options' and the index), for callers that want the photos one at a time.
    pub fn render_view(
        &self,
        view: &View,
        index: usize,
        options: &RenderOptions,
    ) -> Result<RenderedView, TestkitError> {
        let options = RenderOptions {
            seed: splitmix64(options.seed ^ splitmix64(index as u64 + 1)),
            ..options.clone()
        };
        self.render(&view.camera, &view.cam_from_world, &options)
    }

    /// The nearest hit with `t` in `(RAY_EPSILON, t_max)`: its `t` and primitive index.
    #[inline]
    fn nearest(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        t_max: f64,
    ) -> Option<(f64, u32)> {
        let mut best: Option<(f64, u32)> = None;
        let mut t_max = t_max;
        let mut test = |i: u32, t_max: &mut f64| {
            if let Some(p) = self.compiled.get(i as usize)
                && let Some(t) = intersect(p, origin, direction, RAY_EPSILON, *t_max)
            {
                *t_max = t;
                best = Some((t, i));
            }
        };
        for &i in &self.planes {
            test(i, &mut t_max);
        }
        // After the planes, so that a ray that meets the ground first skips the objects.
        if self.solid_bounds.hit(origin, direction, t_max) {
            for &i in &self.solids {
                test(i, &mut t_max);
            }
        }
        best
    }

    /// Whether anything lies on the ray within `(RAY_EPSILON, ∞)`.
    #[inline]
    fn occluded(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> bool {
        let hits = |i: &u32| {
            self.compiled.get(*i as usize).is_some_and(|p| {
                intersect(p, origin, direction, RAY_EPSILON, f64::INFINITY).is_some()
            })
        };
        self.planes.iter().any(hits)
            || (self.solid_bounds.hit(origin, direction, f64::INFINITY)
                && self.solids.iter().any(hits))
    }

    /// The outward (for planes: `u × v`) unit normal and the texture chart at a point of primitive `i`.
    #[inline]
    fn surface(&self, i: u32, point: &Vector3<f64>) -> (Vector3<f64>, Chart) {
        match self.compiled.get(i as usize) {
            Some(Compiled::Plane {
                origin,
                u,
                v,
                normal,
                ..
            }) => {
                let d = point - origin;
                (
                    *normal,
                    Chart::Flat {
                        u: d.dot(u),
                        v: d.dot(v),
                        face: 0,
                    },
                )
            }
            Some(Compiled::Box {
                center,
                box_from_world,
                world_from_box,
                half,
                ..
            }) => {
                let q = box_from_world * (point - center);
                // The face is the axis where the point is relatively farthest out.
                let r = q.component_div(half).abs();
                let axis = if r.x >= r.y && r.x >= r.z {
                    0
                } else if r.y >= r.z {
                    1
                } else {
                    2
                };
                let sign = if q[axis] >= 0.0 { 1.0 } else { -1.0 };
                let mut n_box = Vector3::zeros();
                n_box[axis] = sign;
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                (
                    world_from_box * n_box,
                    Chart::Flat {
                        u: q[a],
                        v: q[b],
                        face: 1 + 2 * axis as u32 + u32::from(sign > 0.0),
                    },
                )
            }
            Some(Compiled::Sphere { center, radius }) => {
                let q = point - center;
                (q / *radius, Chart::Solid(q))
            }
            None => (Vector3::z(), Chart::Solid(*point)),
        }
    }

    /// The sky's colour in a world direction.
    #[inline]
    fn sky(&self, direction: &Vector3<f64>) -> [f32; 3] {
        let s = (direction.z / direction.norm()).clamp(0.0, 1.0) as f32;
        let [lo, hi] = self.sky;
        [
            lo[0] + s * (hi[0] - lo[0]),
            lo[1] + s * (hi[1] - lo[1]),
            lo[2] + s * (hi[2] - lo[2]),
        ]
    }

    /// The colour seen along a world ray.
    #[inline]
    fn shade(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> [f32; 3] {
        let Some((t, i)) = self.nearest(origin, direction, f64::INFINITY) else {
            return self.sky(direction);
        };
        let point = origin + t * direction;
        let (mut normal, chart) = self.surface(i, &point);
        if normal.dot(direction) > 0.0 {
            normal = -normal;
        }
        let Some(p) = self.primitives.get(i as usize) else {
            return self.sky(direction);
        };
        let albedo = albedo(&p.material, &chart);
        let light = &self.light;
        let cos = normal.dot(&light.direction_to_light);
        let mut lit = 0.0f32;
        if cos > 0.0 {
            let visible = !light.shadows
                || !self.occluded(&(point + SHADOW_OFFSET * normal), &light.direction_to_light);
            if visible {
                lit = cos as f32;
            }
        }
        let k = light.ambient + (1.0 - light.ambient) * lit;
        [albedo[0] * k, albedo[1] * k, albedo[2] * k]
    }
}

/// What every row of one render shares.
struct ViewContext<'a> {
    scene: &'a RenderScene,
    camera: &'a Camera,
    world_from_cam: Matrix3<f64>,
    cam_from_world: Matrix3<f64>,
    center: Vector3<f64>,
    options: &'a RenderOptions,
}

impl ViewContext<'_> {
    /// The world direction of the ray through `pixel` (its camera-frame form is `(x, y, 1)`), or `None`
    /// where the lens model cannot be inverted.
    #[inline]
    fn ray(&self, pixel: Vector2<f64>) -> Option<Vector3<f64>> {
        let xy = self.camera.cam_from_img(&pixel)?;
        Some(self.world_from_cam * Vector3::new(xy.x, xy.y, 1.0))
    }

    fn render_row(
        &self,
        row: usize,
        rgb: &mut [u8],
        depth: &mut [f32],
        normals: &mut [f32],
        primitive: &mut [u32],
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.options.seed);
        rng.set_stream(row as u64);
        let n = self.options.samples_per_axis;
        let inv_n = 1.0 / n as f64;
        let inv_samples = 1.0 / (n * n) as f32;
        let noise = self.options.noise_std_8bit;
        let y = row as f64;
        let mut spare: Option<f64> = None;
        for (col, ((rgb, depth), (normal, prim))) in rgb
            .chunks_exact_mut(3)
            .zip(depth.iter_mut())
            .zip(normals.chunks_exact_mut(3).zip(primitive.iter_mut()))
            .enumerate()
        {
            let x = col as f64;
            // Geometry from the one ray through the pixel centre.
            if let Some(dir) = self.ray(Vector2::new(x + 0.5, y + 0.5))
                && let Some(hit) = self.scene.trace(&self.center, &dir)
            {
                // The camera-frame ray is (x, y, 1), so its parameter is the z-depth.
                *depth = hit.t as f32;
                let n_cam = self.cam_from_world * hit.normal_in_world;
                normal[0] = n_cam.x as f32;
                normal[1] = n_cam.y as f32;
                normal[2] = n_cam.z as f32;
                *prim = hit.primitive;
            }
            // Colour from n × n stratified jittered samples.
            let mut acc = [0f32; 3];
            for sy in 0..n {
                for sx in 0..n {
                    let jx: f64 = rng.random();
                    let jy: f64 = rng.random();
                    let pixel =
                        Vector2::new(x + (sx as f64 + jx) * inv_n, y + (sy as f64 + jy) * inv_n);
                    if let Some(dir) = self.ray(pixel) {
                        let c = self.scene.shade(&self.center, &dir);
                        acc[0] += c[0];
                        acc[1] += c[1];
                        acc[2] += c[2];
                    }
                }
            }
            let mut draw = [0f32; 3];
            if noise > 0.0 {
                // Three normal draws per pixel: one Box–Muller pair and half of the next.
                let (a, b) = gaussian_pair(&mut rng);
                let c = match spare.take() {
                    Some(c) => c,
                    None => {
                        let (c, d) = gaussian_pair(&mut rng);
                        spare = Some(d);
                        c
                    }
                };
                draw = [a as f32, b as f32, c as f32];
            }
            for ((out, a), z) in rgb.iter_mut().zip(acc).zip(draw) {
                let v = a * inv_samples * 255.0 + noise * z;
                *out = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// An axis-aligned box in the world, bounding the solids.
#[derive(Clone, Copy, Debug)]
struct Aabb {
    min: Vector3<f64>,
    max: Vector3<f64>,
}

impl Aabb {
    const EMPTY: Self = Self {
        min: Vector3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY),
        max: Vector3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
    };

    fn add_ball(&mut self, center: &Vector3<f64>, radius: f64) {
        let r = Vector3::repeat(radius);
        self.min = self.min.inf(&(center - r));
        self.max = self.max.sup(&(center + r));
    }

    /// Whether the ray meets the box for some `t` in `(RAY_EPSILON, t_max)` (never, when empty).
    #[inline]
    fn hit(&self, o: &Vector3<f64>, d: &Vector3<f64>, t_max: f64) -> bool {
        let (mut t_near, mut t_far) = (RAY_EPSILON, t_max);
        for k in 0..3 {
            let inv = 1.0 / d[k];
            let t1 = (self.min[k] - o[k]) * inv;
            let t2 = (self.max[k] - o[k]) * inv;
            // NaN (a zero direction on a slab's face) is skipped by max/min: conservative.
            t_near = t_near.max(t1.min(t2));
            t_far = t_far.min(t1.max(t2));
        }
        t_near <= t_far
    }
}

/// The smallest `t` in `(t_min, t_max)` where the ray meets primitive `p`.
#[inline(always)]
fn intersect(
    p: &Compiled,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    t_min: f64,
    t_max: f64,
) -> Option<f64> {
    match p {
        Compiled::Plane {
            origin,
            u,
            v,
            normal,
            half,
        } => {
            let denom = normal.dot(d);
            if denom == 0.0 {
                return None;
            }
            let t = normal.dot(&(origin - o)) / denom;
            if !(t > t_min && t < t_max) {
                return None;
            }
            let q = o + t * d - origin;
            (q.dot(u).abs() <= half[0] && q.dot(v).abs() <= half[1]).then_some(t)
        }
        Compiled::Box {
            center,
            box_from_world,
            half,
            bound_sq,
            ..
        } => {
            // The bounding sphere first: most rays miss it, and the test needs no rotation.
            let oc = o - center;
            let b = oc.dot(d);
            if b * b - d.norm_squared() * (oc.norm_squared() - bound_sq) < 0.0 {
                return None;
            }
            let ob = box_from_world * oc;
            let db = box_from_world * d;
            let mut t_near = f64::NEG_INFINITY;
            let mut t_far = f64::INFINITY;
            for k in 0..3 {
                let inv = 1.0 / db[k];
                let t1 = (-half[k] - ob[k]) * inv;
                let t2 = (half[k] - ob[k]) * inv;
                // With db[k] = 0 the slabs are ±∞ (or NaN exactly on a face, which max/min skip).
                t_near = t_near.max(t1.min(t2));
                t_far = t_far.min(t1.max(t2));
            }
            if t_near > t_far {
                return None;
            }
            let t = if t_near > t_min { t_near } else { t_far };
            (t > t_min && t < t_max).then_some(t)
        }
        Compiled::Sphere { center, radius } => {
            let oc = o - center;
            let a = d.norm_squared();
            let b = oc.dot(d);
            let c = oc.norm_squared() - radius * radius;
            let disc = b * b - a * c;
            if disc < 0.0 || a == 0.0 {
                return None;
            }
            let s = disc.sqrt();
            let t0 = (-b - s) / a;
            let t = if t0 > t_min { t0 } else { (-b + s) / a };
            (t > t_min && t < t_max).then_some(t)
        }
    }
}

// ---- procedural texture ----

/// Murmur3's finaliser: a full-avalanche 32-bit mix.
#[inline]
fn fmix32(mut h: u32) -> u32 {
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^ (h >> 16)
}

/// A hash of a lattice cell and a seed: one full-avalanche mix of a wrapping linear combination (the
/// multipliers are odd and unrelated, so nearby cells never collide).
#[inline]
fn hash3(seed: u32, x: i32, y: i32, z: i32) -> u32 {
    fmix32(
        seed.wrapping_mul(0x9e37_79b9)
            ^ (x as u32)
                .wrapping_mul(0x8da6_b343)
                .wrapping_add((y as u32).wrapping_mul(0xd816_3841))
                .wrapping_add((z as u32).wrapping_mul(0xcb1a_b31f)),
    )
}

/// `x.floor()` without a libm call (the baseline x86-64 target has no rounding instruction); exact for
/// `|x| < 2^31`, which texture coordinates are.
#[inline]
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// Byte `k` (0 to 3) of a hash as a value in `(0, 1)`: four independent draws from one mixed hash, fine
/// enough (1/256) for the placement, size and colour of a disc.
#[inline]
fn byte(h: u32, k: u32) -> f64 {
    (((h >> (8 * k)) & 0xff) as f64 + 0.5) / 256.0
}

/// A second independent hash from a first one.
#[inline]
fn rehash(h: u32) -> u32 {
    fmix32(h ^ 0x68e3_1da4)
}

/// Quintic fade (C² continuous), so that the noise has no visible lattice creases.
#[inline]
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

#[inline]
fn lattice(h: u32) -> f64 {
    (h >> 8) as f64 / 16_777_216.0
}

/// 2-D value noise in `[0, 1)`.
#[inline]
fn value2(seed: u32, x: f64, y: f64) -> f64 {
    let (fx, fy) = (floor(x), floor(y));
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (fade(x - fx), fade(y - fy));
    let v00 = lattice(hash3(seed, ix, iy, 0));
    let v10 = lattice(hash3(seed, ix + 1, iy, 0));
    let v01 = lattice(hash3(seed, ix, iy + 1, 0));
    let v11 = lattice(hash3(seed, ix + 1, iy + 1, 0));
    lerp(lerp(v00, v10, tx), lerp(v01, v11, tx), ty)
}

/// 3-D value noise in `[0, 1)`.
#[inline]
fn value3(seed: u32, p: &Vector3<f64>) -> f64 {
    let f = p.map(floor);
    let (ix, iy, iz) = (f.x as i32, f.y as i32, f.z as i32);
    let t = (p - f).map(fade);
    let v = |dx: i32, dy: i32, dz: i32| lattice(hash3(seed, ix + dx, iy + dy, iz + dz));
    let z0 = lerp(
        lerp(v(0, 0, 0), v(1, 0, 0), t.x),
        lerp(v(0, 1, 0), v(1, 1, 0), t.x),
        t.y,
    );
    let z1 = lerp(
        lerp(v(0, 0, 1), v(1, 0, 1), t.x),
        lerp(v(0, 1, 1), v(1, 1, 1), t.x),
        t.y,
    );
    lerp(z0, z1, t.z)
}

/// Noise octaves: wavelengths from 4 down to 1/2 of the feature size (the small discs, a third of it
/// across, carry the finer detail).
const OCTAVES: usize = 4;
const GAIN: f64 = 0.6;

/// Multi-octave 2-D value noise, contrast-stretched to about `[0, 1]`. Each octave is rotated by
/// atan(3/4) ≈ 36.9° from the last and shifted, so that no two lattices line up.
#[inline]
fn fbm2(seed: u32, u: f64, v: f64) -> f64 {
    let (mut x, mut y) = (0.25 * u, 0.25 * v);
    let (mut sum, mut amp, mut norm) = (0.0, 1.0, 0.0);
    for o in 0..OCTAVES as u32 {
        sum += amp * value2(seed.wrapping_add(o), x, y);
        norm += amp;
        amp *= GAIN;
        (x, y) = (
            2.0 * (0.8 * x - 0.6 * y) + 17.3,
            2.0 * (0.6 * x + 0.8 * y) - 5.1,
        );
    }
    stretch(sum / norm)
}

/// Multi-octave 3-D value noise (as [`fbm2`], each octave rotated by a fixed orthogonal matrix).
#[inline]
fn fbm3(seed: u32, p: &Vector3<f64>) -> f64 {
    // An orthogonal matrix with no zero entries (rows (2,-1,2)/3, (2,2,-1)/3, (-1,2,2)/3).
    let m = Matrix3::new(2.0, -1.0, 2.0, 2.0, 2.0, -1.0, -1.0, 2.0, 2.0) * (2.0 / 3.0);
    let mut q = 0.25 * p;
    let (mut sum, mut amp, mut norm) = (0.0, 1.0, 0.0);
    for o in 0..OCTAVES as u32 {
        sum += amp * value3(seed.wrapping_add(o), &q);
        norm += amp;
        amp *= GAIN;
        q = m * q + Vector3::new(17.3, -5.1, 9.7);
    }
    stretch(sum / norm)
}

/// Sums of octaves crowd around 0.5; spread them back over `[0, 1]`.
#[inline]
fn stretch(v: f64) -> f64 {
    (0.5 + 2.4 * (v - 0.5)).clamp(0.0, 1.0)
}

/// The disc (if any) of the jittered-grid cell around `(x, y)`: each cell holds one disc of radius 0.12 to
/// 0.45 cell, placed at random wholly inside the cell, shown where `presence` (in `[0, 1]`, which may vary
/// over the cell and so cut the disc into an irregular blob) exceeds the cell's random draw. Returns the
/// disc's hash.
#[inline]
fn disc2(seed: u32, x: f64, y: f64, presence: f64) -> Option<u32> {
    let (fx, fy) = (floor(x), floor(y));
    let h = hash3(seed, fx as i32, fy as i32, 7);
    if byte(h, 0) > presence {
        return None;
    }
    let r = 0.12 + 0.33 * byte(h, 1);
    let cx = r + (1.0 - 2.0 * r) * byte(h, 2);
    let cy = r + (1.0 - 2.0 * r) * byte(h, 3);
    let (dx, dy) = (x - fx - cx, y - fy - cy);
    (dx * dx + dy * dy < r * r).then_some(h)
}

/// [`disc2`] in 3-D: balls in a jittered grid, which cut a sphere's surface in discs of many sizes.
#[inline]
fn ball3(seed: u32, p: &Vector3<f64>, presence: f64) -> Option<u32> {
    let f = p.map(floor);
    let h = hash3(seed, f.x as i32, f.y as i32, f.z as i32);
    if byte(h, 0) > presence {
        return None;
    }
    let r = 0.2 + 0.28 * byte(h, 1);
    let c = Vector3::new(byte(h, 2), byte(h, 3), byte(fmix32(h ^ 0x2c1b_3c6d), 0))
        .map(|u| r + (1.0 - 2.0 * r) * u);
    ((p - f - c).norm_squared() < r * r).then_some(h)
}

/// A saturated colour from a hash: hue uniform, value from 0.25 to 1.
#[inline]
fn hash_color(h: u32) -> [f32; 3] {
    let g = rehash(h);
    hsv(
        byte(g, 0) as f32,
        0.45 + 0.5 * byte(g, 1) as f32,
        0.25 + 0.75 * byte(g, 2) as f32,
    )
}

fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h6 = (h.fract() * 6.0).clamp(0.0, 5.999_999);
    let i = h6.floor();
    let f = h6 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i as u32 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// The albedo of a surface point (see the module docs): noise-modulated base colour under a few very
/// large translucent tints, large coloured discs over it (denser where the noise is bright, and cut by it
/// into irregular blobs), small dark or light spots over all.
#[inline]
fn albedo(material: &Material, chart: &Chart) -> [f32; 3] {
    let s = 1.0 / material.feature_size;
    let (noise, huge, big, small) = match *chart {
        Chart::Flat { u, v, face } => {
            let seed = material.seed ^ fmix32(face.wrapping_add(0x51ed_270b));
            let (u, v) = (u * s, v * s);
            let noise = fbm2(seed, u, v);
            let presence = 0.2 + 0.7 * noise;
            // The disc layers on grids turned by other angles than the noise's.
            let huge = disc2(
                seed ^ 0x3c3c_3c3c,
                (0.28 * u - 0.96 * v) / 2.7 + 0.5,
                (0.96 * u + 0.28 * v) / 2.7 + 0.5,
                0.6,
            );
            let big = disc2(
                seed ^ 0xa5a5_a5a5,
                0.96 * u + 0.28 * v,
                -0.28 * u + 0.96 * v,
                presence,
            );
            let small = disc2(
                seed ^ 0x5a5a_5a5a,
                3.0 * (0.5 * u - 0.866 * v) + 0.37,
                3.0 * (0.866 * u + 0.5 * v) + 0.61,
                0.7,
            );
            (noise, huge, big, small)
        }
        Chart::Solid(p) => {
            let seed = material.seed;
            let q = p * s;
            let noise = fbm3(seed, &q);
            let presence = 0.2 + 0.7 * noise;
            let huge = ball3(
                seed ^ 0x3c3c_3c3c,
                &(q / 2.7 + Vector3::new(0.5, 0.5, 0.5)),
                0.6,
            );
            let big = ball3(seed ^ 0xa5a5_a5a5, &q, presence);
            let small = ball3(
                seed ^ 0x5a5a_5a5a,
                &(3.0 * q + Vector3::new(0.37, 0.61, 0.19)),
                0.7,
            );
            (noise, huge, big, small)
        }
    };
    let n = noise as f32;
    let shade = 0.3 + 0.85 * n;
    let mut c = material.color;
    if let Some(h) = huge {
        let t = hash_color(h);
        c = [
            0.5 * (c[0] + t[0]),
            0.5 * (c[1] + t[1]),
            0.5 * (c[2] + t[2]),
        ];
    }
    c = c.map(|x| x * shade);
    if let Some(h) = big {
        let d = hash_color(h);
        let k = 0.65 + 0.45 * n;
        c = [d[0] * k, d[1] * k, d[2] * k];
    }
    if let Some(h) = small {
        // Dark spots of 10 % to 50 % brightness, or light ones, each its own.
        let a = byte(rehash(h), 3) as f32;
        c = if a < 0.5 {
            c.map(|x| (0.1 + 0.8 * a) * x)
        } else {
            let w = 0.3 + 0.6 * (a - 0.5);
            c.map(|x| w + (1.0 - w) * x)
        };
    }
    c.map(|x| x.clamp(0.0, 1.0))
}

/// A muted random colour near hue `hue` (in turns).
fn random_color(rng: &mut ChaCha8Rng, hue: f32) -> [f32; 3] {
    let h = hue + rng.random_range(-0.06..0.06);
    hsv(h, rng.random_range(0.35..0.6), rng.random_range(0.65..0.9))
}

/// SplitMix64's mix, to derive independent seeds.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

// ---- cameras ----

/// How far from the scene's centre the [`demo_views`] cameras are, before their ±4 % jitter.
pub const DEMO_RING_RADIUS: f64 = 9.0;
/// How far above the ground the [`demo_views`] cameras are, seen from the centre, in degrees, before
/// their ±3° jitter: high enough that the ground is not seen edge-on and the objects hide little of it.
pub const DEMO_RING_ELEVATION_DEG: f64 = 30.0;

/// `num_views` cameras on a ring around [`RenderScene::demo`]: centres [`DEMO_RING_RADIUS`] (±4 %) from the
/// centre at [`DEMO_RING_ELEVATION_DEG`] (±3°) above the ground, evenly spaced in azimuth (±2°), each
/// upright, looking at a point within 0.2 of `(0, 0, 0.5)` and rolled by up to ±2°: regular enough that
/// neighbours overlap (`360° / num_views` apart: 12 to 18 views give 30° to 20°), jittered (seeded) so that
/// no symmetry helps the mapper. One camera, id 1, shared by all views: `PINHOLE` with focal `focal_px` and
/// the principal point at the image centre, or `lens = (model, distortion)` with the model's distortion
/// parameters in COLMAP order ([`CameraModel::extra_idxs`]). A focal of about 0.9 × `width` frames the
/// objects with the ground around them.
///
/// [`TestkitError::InvalidConfig`] for fewer than 2 views, a focal that is not positive, or distortion of
/// the wrong length; [`TestkitError::Camera`] when the model refuses the intrinsics.
pub fn demo_views(
    num_views: usize,
    width: u64,
    height: u64,
    focal_px: f64,
    seed: u64,
    lens: Option<(CameraModel, Vec<f64>)>,
) -> Result<Vec<View>, TestkitError> {
    if num_views < 2 {
        return Err(invalid("num_views", num_views, "must be at least 2"));
    }
    if !(focal_px.is_finite() && focal_px > 0.0) {
        return Err(invalid("focal_px", focal_px, "must be finite and positive"));
    }
    let (model, distortion) = lens.unwrap_or((CameraModel::Pinhole, Vec::new()));
    if distortion.len() != model.extra_idxs().len() {
        return Err(invalid(
            "lens",
            (model, distortion),
            "must hold exactly the model's distortion parameters (CameraModel::extra_idxs)",
        ));
    }
    let mut params = model.default_params(focal_px, width, height);
    for (&i, &value) in model.extra_idxs().iter().zip(&distortion) {
        if let Some(p) = params.get_mut(i) {
            *p = value;
        }
    }
    let camera = Camera::new(CameraId(1), model, width, height, params)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1);
    let deg = |d: f64| d.to_radians();
    Ok((0..num_views)
        .map(|i| {
            let azimuth = TAU * i as f64 / num_views as f64 + deg(rng.random_range(-2.0..2.0));
            let elevation = deg(DEMO_RING_ELEVATION_DEG + rng.random_range(-3.0..3.0));
            let radius = DEMO_RING_RADIUS * rng.random_range(0.96..1.04);
            let center = radius
                * Vector3::new(
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                );
            let target = Vector3::new(
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
                0.5 + rng.random_range(-0.2..0.2),
            );
            let roll = UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                deg(rng.random_range(-2.0..2.0)),
            );
            let upright = crate::scene::look_at(&center, &target);
            View {
                name: format!("image{:04}.png", i + 1),
                camera: camera.clone(),
                cam_from_world: Rigid3::from_center(roll * upright.rotation, &center),
            }
        })
        .collect())
}

/// The true model of a set of views, to judge a reconstruction of their photos with [`crate::compare`]:
/// each distinct camera (by id) once, and every view as a registered image (ids from 1 in order, named as
/// the view) with its true pose and no keypoints or points.
///
/// [`TestkitError::InvalidConfig`] when two views give different cameras the same id.
pub fn views_reconstruction(views: &[View]) -> Result<Reconstruction, TestkitError> {
    let mut rec = Reconstruction::new();
    for (i, view) in views.iter().enumerate() {
        match rec.camera(view.camera.id) {
            Some(c) if *c != view.camera => {
                return Err(invalid(
                    "views",
                    view.camera.id,
                    "views that share a camera id must share the camera",
                ));
            }
            Some(_) => {}
            None => rec.add_camera(view.camera.clone())?,
        }
        rec.add_image(Image::new(
            ImageId(i as u32 + 1),
            view.name.clone(),
            view.camera.id,
            view.cam_from_world,
            std::iter::empty(),
        ))?;
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_stays_in_range_and_varies() {
        let mut lo: f64 = 1.0;
        let mut hi: f64 = 0.0;
        for i in 0..2000 {
            let u = i as f64 * 0.137;
            let v = fbm2(3, u, 0.71 * u);
            let w = fbm3(3, &Vector3::new(u, -u, 0.3 * u));
            assert!((0.0..=1.0).contains(&v) && (0.0..=1.0).contains(&w));
            lo = lo.min(v);
            hi = hi.max(v);
        }
        assert!(lo < 0.15 && hi > 0.85, "{lo} {hi}");
    }

    #[test]
    fn discs_cover_a_fair_share() {
        let mut inside = 0;
        let total = 100_000;
        for i in 0..total {
            let u = (i % 317) as f64 * 0.0731;
            let v = (i / 317) as f64 * 0.0693;
            inside += usize::from(disc2(9, u, v, 0.7).is_some());
        }
        let share = inside as f64 / total as f64;
        assert!((0.1..0.5).contains(&share), "{share}");
    }
}
