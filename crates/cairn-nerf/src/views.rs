//! Views of a trained field: posed images to train on or to score against ([`View`]), rendering and
//! scoring a set of them ([`render_views`], with `metrics.json`), and a circle of novel views around the
//! scene ([`Circle`], [`render_orbit`]).
//!
//! Image files are encoded by the caller through [`ImageWriter`] (the command line writes PNG), so that
//! this crate needs no image codecs; the crate decides the files' names and writes the JSON itself.

use std::path::Path;
use std::time::Instant;

use cairn_core::{Camera, CameraId, CameraModel, Matrix3, Progress, Rigid3, Stage, Vector3};
use serde::Serialize;

use crate::engine::AnyEngine;
use crate::files::write_json_atomic;
use crate::rays::look_at;
use crate::{NerfError, metrics};

/// One posed image in Cairn's conventions (`cam_from_world`, x right, y down, z forward).
#[derive(Clone, Debug)]
pub struct View {
    /// The frame's name (`r_4`); rendered views are written as `NAME.png`.
    pub name: String,
    pub camera: Camera,
    pub cam_from_world: Rigid3,
    /// Row-major `height × width × 3` RGB in `[0, 1]`, composited on the data's background; `None` for
    /// a camera without an image (rendered, not scored).
    pub rgb: Option<Vec<f32>>,
    /// Row-major `height × width` opacity, for images with an alpha channel.
    pub alpha: Option<Vec<f32>>,
}

/// Encodes an RGB image (row-major `height × width × 3` in `[0, 1]`) into the file `path`.
pub trait ImageWriter: Sync {
    fn write_rgb(&self, path: &Path, rgb: &[f32], width: u32, height: u32) -> std::io::Result<()>;
}

/// Writes no image files (for tests and callers that want only the numbers).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoImages;

impl ImageWriter for NoImages {
    fn write_rgb(&self, _: &Path, _: &[f32], _: u32, _: u32) -> std::io::Result<()> {
        Ok(())
    }
}

/// Writes `rgb`, the render of `camera`, to `path` through `images`; errors name the file.
pub(crate) fn write_image(
    images: &dyn ImageWriter,
    path: &Path,
    rgb: &[f32],
    camera: &Camera,
) -> Result<(), NerfError> {
    images
        .write_rgb(path, rgb, camera.width as u32, camera.height as u32)
        .map_err(|e| NerfError::file(path, e))
}

/// The scores of one rendered view against its image.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewScore {
    pub name: String,
    pub psnr: f64,
    pub ssim: f64,
}

/// What [`render_views`] rendered; serialised as `metrics.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RenderReport {
    /// The views that had images, scored.
    pub frames: Vec<ViewScore>,
    /// Means over `frames` (NaN when no view had an image).
    pub mean_psnr: f64,
    pub mean_ssim: f64,
    pub checkpoint_step: u64,
    /// Training seconds of the checkpoint (for PSNR-against-time curves).
    pub checkpoint_seconds: f64,
    pub render_seconds: f64,
    /// Views rendered, with or without an image.
    #[serde(skip)]
    pub rendered: usize,
}

/// Renders every view into `out_dir/NAME.png` and scores those with an image (PSNR, SSIM), writing the
/// scores to `out_dir/metrics.json` when there are any. `trained_s` is the checkpoint's training time,
/// recorded in the report.
pub fn render_views(
    engine: &mut AnyEngine,
    trained_s: f64,
    views: &[View],
    out_dir: &Path,
    images: &dyn ImageWriter,
    progress: &dyn Progress,
) -> Result<RenderReport, NerfError> {
    crate::files::create_dir(out_dir)?;
    let t0 = Instant::now();
    progress.begin(Stage::RenderingViews, views.len() as u64);
    let mut frames = Vec::new();
    for (done, view) in views.iter().enumerate() {
        let rgb = engine.render_image(&view.camera, &view.cam_from_world);
        let path = out_dir.join(format!("{}.png", view.name));
        write_image(images, &path, &rgb, &view.camera)?;
        if let Some(truth) = &view.rgb {
            let (w, h) = (view.camera.width as usize, view.camera.height as usize);
            frames.push(ViewScore {
                name: view.name.clone(),
                psnr: metrics::psnr(&rgb, truth),
                ssim: metrics::ssim(&rgb, truth, w, h),
            });
        }
        progress.advance_to(done as u64 + 1);
    }
    progress.end();
    let n = frames.len() as f64;
    let report = RenderReport {
        mean_psnr: frames.iter().map(|f| f.psnr).sum::<f64>() / n,
        mean_ssim: frames.iter().map(|f| f.ssim).sum::<f64>() / n,
        frames,
        checkpoint_step: engine.step(),
        checkpoint_seconds: trained_s,
        render_seconds: t0.elapsed().as_secs_f64(),
        rendered: views.len(),
    };
    if !report.frames.is_empty() {
        write_json_atomic(&out_dir.join("metrics.json"), &report)?;
    }
    Ok(report)
}

/// Where an orbit circles: its centre, up axis, the direction of its first view (horizontal, from the
/// centre), and the radius, elevation and horizontal field of view its views default to.
#[derive(Clone, Debug, PartialEq)]
pub struct Circle {
    pub center: Vector3<f64>,
    pub up: Vector3<f64>,
    pub start: Vector3<f64>,
    pub radius: f64,
    pub elevation_deg: f64,
    pub fov_deg: f64,
}

impl Default for Circle {
    /// The Blender scenes' (lego's): around the origin, +z up, 4 away, 30° up, a 39.6° field of view.
    fn default() -> Self {
        Self {
            center: Vector3::zeros(),
            up: Vector3::z(),
            start: Vector3::x(),
            radius: 4.0,
            elevation_deg: 30.0,
            fov_deg: 39.6,
        }
    }
}

impl Circle {
    /// The circle of a dataset's cameras: around the point their optical axes pass nearest, about their
    /// mean up direction, at their mean distance and elevation, from the first camera's side, with the
    /// first camera's field of view.
    pub fn of_cameras(views: &[View]) -> Result<Self, NerfError> {
        let first = views
            .first()
            .ok_or_else(|| NerfError::Data("the dataset has no cameras".into()))?;
        let world_from_cam: Vec<_> = views
            .iter()
            .map(|v| v.cam_from_world.rotation.inverse())
            .collect();
        let centers: Vec<Vector3<f64>> = views.iter().map(|v| v.cam_from_world.center()).collect();
        // Camera y points down.
        let up = world_from_cam
            .iter()
            .map(|r| -(r * Vector3::y()))
            .sum::<Vector3<f64>>()
            .try_normalize(1e-9)
            .ok_or_else(|| NerfError::Data("the cameras' up directions cancel out".into()))?;
        // The point nearest every optical axis (least squares); the cameras' mean for parallel axes.
        let mut a = Matrix3::zeros();
        let mut b = Vector3::zeros();
        for (r, c) in world_from_cam.iter().zip(&centers) {
            let d = r * Vector3::z();
            let p = Matrix3::identity() - d * d.transpose();
            a += p;
            b += p * c;
        }
        let n = centers.len() as f64;
        let mean = centers.iter().sum::<Vector3<f64>>() / n;
        let center = match a.try_inverse() {
            Some(inv) if a.determinant() > 1e-3 * n.powi(3) => inv * b,
            _ => mean,
        };
        let radius = centers.iter().map(|c| (c - center).norm()).sum::<f64>() / n;
        let elevation_deg = centers
            .iter()
            .map(|c| {
                let v = (c - center).normalize();
                v.dot(&up).clamp(-1.0, 1.0).asin().to_degrees()
            })
            .sum::<f64>()
            / n;
        let first_dir = centers[0] - center;
        let start = (first_dir - up * up.dot(&first_dir))
            .try_normalize(1e-9)
            .unwrap_or_else(|| up.cross(&Vector3::x()).normalize());
        let fx = first.camera.params.first().copied().unwrap_or(1.0);
        let fov_deg = 2.0 * (0.5 * first.camera.width as f64 / fx).atan().to_degrees();
        Ok(Self {
            center,
            up,
            start,
            radius,
            elevation_deg,
            fov_deg,
        })
    }
}

/// The frames of an orbit; `None` takes the circle's value.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbitOptions {
    pub frames: usize,
    /// Width and height of each frame in pixels.
    pub size_px: u32,
    pub fov_deg: Option<f64>,
    pub radius: Option<f64>,
    pub elevation_deg: Option<f64>,
}

impl Default for OrbitOptions {
    fn default() -> Self {
        Self {
            frames: 40,
            size_px: 100,
            fov_deg: None,
            radius: None,
            elevation_deg: None,
        }
    }
}

/// The camera and the poses of an orbit's frames: evenly spaced around `circle`, looking at its centre.
pub fn orbit_cameras(
    circle: &Circle,
    options: &OrbitOptions,
) -> Result<(Camera, Vec<Rigid3>), NerfError> {
    if options.frames == 0 {
        return Err(NerfError::config("frames", "must be at least 1"));
    }
    if options.size_px == 0 {
        return Err(NerfError::config("size_px", "must be at least 1"));
    }
    let s = options.size_px as f64;
    let fov = options.fov_deg.unwrap_or(circle.fov_deg);
    let f = 0.5 * s / (0.5 * fov.to_radians()).tan();
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        s as u64,
        s as u64,
        vec![f, f, 0.5 * s, 0.5 * s],
    )
    .map_err(|e| NerfError::config("fov_deg", e.to_string()))?;
    let el = options
        .elevation_deg
        .unwrap_or(circle.elevation_deg)
        .to_radians();
    let radius = options.radius.unwrap_or(circle.radius);
    let (e1, up) = (circle.start, circle.up);
    let e2 = up.cross(&e1);
    let poses = (0..options.frames)
        .map(|k| {
            let az = 2.0 * std::f64::consts::PI * k as f64 / options.frames as f64;
            let c = circle.center
                + radius * (el.cos() * (az.cos() * e1 + az.sin() * e2) + el.sin() * up);
            look_at(&c, &circle.center, &up).ok_or_else(|| {
                NerfError::config("elevation_deg", "the orbit camera looks along the up axis")
            })
        })
        .collect::<Result<_, _>>()?;
    Ok((camera, poses))
}

/// Renders the frames of an orbit in order, handing each (row-major RGB) to `frame`.
pub fn render_orbit<E: From<NerfError>>(
    engine: &mut AnyEngine,
    circle: &Circle,
    options: &OrbitOptions,
    progress: &dyn Progress,
    mut frame: impl FnMut(&[f32]) -> Result<(), E>,
) -> Result<(), E> {
    let (camera, poses) = orbit_cameras(circle, options)?;
    progress.begin(Stage::RenderingViews, poses.len() as u64);
    for (done, pose) in poses.iter().enumerate() {
        frame(&engine.render_image(&camera, pose))?;
        progress.advance_to(done as u64 + 1);
    }
    progress.end();
    Ok(())
}
