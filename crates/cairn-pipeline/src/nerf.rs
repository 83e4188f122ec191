//! Where radiance fields meet the datasets: `cairn-io`'s posed images as `cairn-nerf`'s training sets and
//! views (`cairn-nerf` reads cameras and poses only, never a file format), the held-out views to render and
//! score, the circle of an orbit, PNG frames and GIF orbits, and the PSNR-against-time curve.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use cairn_core::Progress;
use cairn_io::nerf_data::{self, Format, ImagePolicy, LoadOptions, PosedImage};
use cairn_nerf::{
    AnyEngine, Checkpoint, Circle, ImageWriter, OrbitOptions, TrainingSet, View, render_orbit,
};

use crate::PipelineError;

/// A posed image as a view to train on or render.
pub fn view_of(im: PosedImage) -> View {
    View {
        name: im.name,
        camera: im.camera,
        cam_from_world: im.cam_from_world,
        rgb: im.rgb,
        alpha: im.alpha,
    }
}

/// The training set of the dataset in `dir` (its format found from the files when `None`) and the first
/// held-out view (every `holdout_every`-th image of LLFF and COLMAP data, Blender's own split), which
/// training renders for validation.
pub fn training_set(
    dir: &Path,
    format: Option<Format>,
    options: &LoadOptions,
    holdout_every: usize,
) -> Result<(TrainingSet, Option<View>), PipelineError> {
    let split = nerf_data::read_split(dir, format, options, holdout_every)?;
    let d = split.train;
    let set = TrainingSet {
        views: d.images.into_iter().map(view_of).collect(),
        near: d.near as f32,
        far: d.far as f32,
        scene_bound: d.scene_bound.map(|b| b as f32),
        background: d.background,
    };
    Ok((set, split.held_out.into_iter().next().map(view_of)))
}

/// The checkpoint at `path` as an engine to render with, and its training seconds. Renders run one logical
/// worker per thread (they do not depend on the count); `n_coarse`/`n_fine` replace the training's
/// samples per ray (more integrate the trained field more finely; the parameters stay as they are).
pub fn engine_for_rendering(
    path: &Path,
    n_coarse: Option<usize>,
    n_fine: Option<usize>,
) -> Result<(AnyEngine, f64), PipelineError> {
    let mut ck = Checkpoint::read_file(path)?;
    ck.config.workers = 0;
    ck.config.n_coarse = n_coarse.unwrap_or(ck.config.n_coarse);
    ck.config.n_fine = n_fine.unwrap_or(ck.config.n_fine);
    let trained_s = ck.elapsed_s;
    Ok((AnyEngine::from_checkpoint(ck)?, trained_s))
}

/// Which views `nerf render` draws.
#[derive(Clone, Debug)]
pub enum RenderViews {
    /// The cameras of a Blender-style transforms file.
    Transforms(PathBuf),
    /// The held-out images of an LLFF or COLMAP dataset, every `holdout_every`-th as training holds them
    /// out.
    HeldOut {
        dir: PathBuf,
        format: Option<Format>,
        holdout_every: usize,
    },
}

/// The views to render, with their images where the files have them (`with_images_only`: only those).
pub fn render_views_of(
    which: &RenderViews,
    options: &LoadOptions,
    with_images_only: bool,
) -> Result<Vec<View>, PipelineError> {
    let options = LoadOptions {
        images: ImagePolicy::IfPresent,
        ..options.clone()
    };
    let images = match which {
        RenderViews::Transforms(file) => nerf_data::read_blender_transforms(file, &options)?.images,
        RenderViews::HeldOut {
            dir,
            format,
            holdout_every,
        } => {
            let format = format.map_or_else(|| Format::detect(dir), Ok)?;
            if format == Format::Blender {
                return Err(PipelineError::InvalidOption {
                    name: "data",
                    reason: format!(
                        "{}: a Blender scene's held-out views are its transforms_test.json: pass --cameras FILE (`nerf render`) instead of the folder",
                        dir.display()
                    ),
                });
            }
            let held_out =
                nerf_data::read_split(dir, Some(format), &options, *holdout_every)?.held_out;
            if held_out.is_empty() {
                return Err(PipelineError::InvalidOption {
                    name: "holdout_every",
                    reason: format!(
                        "{}: every {holdout_every} holds out no image",
                        dir.display()
                    ),
                });
            }
            held_out
        }
    };
    Ok(images
        .into_iter()
        .filter(|im| !with_images_only || im.rgb.is_some())
        .map(view_of)
        .collect())
}

/// The orbit's circle: where the training cameras of the dataset in `dir` stand (around the point their
/// optical axes pass nearest, about their mean up direction), or around the origin with +z up.
pub fn orbit_circle(dir: Option<&Path>, format: Option<Format>) -> Result<Circle, PipelineError> {
    let Some(dir) = dir else {
        return Ok(Circle::default());
    };
    let options = LoadOptions {
        images: ImagePolicy::Skip,
        default_size: Some((800, 800)),
        ..LoadOptions::default()
    };
    let cameras = nerf_data::read_split(dir, format, &options, 1)?
        .train
        .images;
    Ok(Circle::of_cameras(
        &cameras.into_iter().map(view_of).collect::<Vec<_>>(),
    )?)
}

/// Renders the orbit into a looping GIF at `out` (written through a temporary file).
pub fn write_orbit_gif(
    engine: &mut AnyEngine,
    circle: &Circle,
    options: &OrbitOptions,
    progress: &dyn Progress,
    out: &Path,
) -> Result<(), PipelineError> {
    let s = u16::try_from(options.size_px).map_err(|_| PipelineError::InvalidOption {
        name: "size",
        reason: format!("{} px is more than a GIF holds", options.size_px),
    })?;
    let gif_error = |e: gif::EncodingError| PipelineError::Io {
        path: out.to_path_buf(),
        source: std::io::Error::other(e),
    };
    let mut gif = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut gif, s, s, &[]).map_err(gif_error)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(gif_error)?;
        render_orbit(engine, circle, options, progress, |rgb| {
            let mut frame = gif::Frame::from_rgb_speed(s, s, &to_bytes(rgb), 10);
            frame.delay = 8;
            enc.write_frame(&frame).map_err(gif_error)
        })?;
    }
    write_bytes(out, &gif)
}

/// One point per `metrics.json` of `nerf render` runs: (training minutes, mean PSNR), sorted by time,
/// drawn as a PNG chart at `out`.
pub fn psnr_curve(metrics: &[PathBuf], title: &str, out: &Path) -> Result<(), PipelineError> {
    let mut points = Vec::with_capacity(metrics.len());
    for path in metrics {
        let bad = |reason: String| PipelineError::BadRecord {
            path: path.clone(),
            what: "metrics".into(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|source| PipelineError::Io {
            path: path.clone(),
            source,
        })?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
        let field = |k: &str| {
            v.get(k)
                .and_then(|x| x.as_f64())
                .ok_or_else(|| bad(format!("no number `{k}`")))
        };
        points.push((field("checkpoint_seconds")? / 60.0, field("mean_psnr")?));
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    let chart = cairn_plot::Chart::new(720, 440)
        .title(title.to_string())
        .x_label("training time (min)")
        .y_label("mean PSNR (dB)")
        .line("PSNR", points.clone(), cairn_plot::PALETTE[0])
        .scatter("", points, cairn_plot::PALETTE[0]);
    Ok(cairn_plot::save_png(&chart.render(), out)?)
}

/// Writes PNG files, each through a temporary file renamed into place.
pub struct PngWriter;

impl ImageWriter for PngWriter {
    fn write_rgb(&self, path: &Path, rgb: &[f32], w: u32, h: u32) -> std::io::Result<()> {
        let img = image::RgbImage::from_raw(w, h, to_bytes(rgb))
            .ok_or_else(|| std::io::Error::other("image buffer size"))?;
        let mut png = Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png)
            .map_err(std::io::Error::other)?;
        write_bytes(path, png.get_ref()).map_err(std::io::Error::other)
    }
}

/// Linear [0, 1] RGB to 8 bits, rounded.
fn to_bytes(rgb: &[f32]) -> Vec<u8> {
    rgb.iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
        .collect()
}

/// Writes `bytes` to a temporary file beside `path` and renames it into place (never half a file).
fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), PipelineError> {
    cairn_io::write_atomic(path, |w| {
        std::io::Write::write_all(w, bytes).map_err(|source| cairn_io::IoError::Io {
            path: path.to_path_buf(),
            source,
        })
    })?;
    Ok(())
}
