//! Radiance fields from Python: training, rendering and evaluation over `cairn-nerf` and the datasets
//! `cairn_pipeline::nerf` reads, as `cairn nerf train` and `cairn nerf render` run them (the same
//! defaults: [`TrainOptions::default`], every 8th image held out of LLFF and COLMAP data).
//!
//! Training and rendering go through [`progress::run`]: without the GIL, with progress reported to an
//! optional callback, and Ctrl-C (or an exception raised by the callback) stopping the trainer between two
//! steps, after it wrote its checkpoint; the exception is raised once the work has returned.

use std::path::{Path, PathBuf};

use cairn_core::{Camera, Progress, Rigid3, Stage};
use cairn_io::nerf_data::{Format, LoadOptions};
use cairn_nerf::{MlpPreset, ModelKind, SamplerKind, TrainOptions, TrainReport, Trainer, View};
use cairn_pipeline::nerf::{
    PngWriter, RenderViews, engine_for_rendering, render_views_of, training_set,
};
use cairn_pipeline::{PipelineError, with_threads};
use numpy::PyArray1;
use numpy::prelude::*;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use crate::errors::{ResultExt, value_error};
use crate::geometry::{camera_arg, pose_arg};
use crate::progress;

fn format_arg(format: Option<&str>) -> PyResult<Option<Format>> {
    format
        .map(|f| f.parse::<Format>().map_err(|e| value_error("format", e)))
        .transpose()
}

fn report_dict<'py>(
    py: Python<'py>,
    r: &TrainReport,
    out: &Path,
    resumed_from: Option<(u64, f64)>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("steps", r.step)?;
    d.set_item("trained_seconds", r.trained_s)?;
    d.set_item("budget_reached", r.budget_reached)?;
    d.set_item("interrupted", r.interrupted)?;
    d.set_item("loss", r.loss)?;
    d.set_item("psnr", r.psnr)?;
    d.set_item("validation_psnr", r.validation_psnr)?;
    d.set_item("checkpoint", r.checkpoint.clone())?;
    d.set_item("out", out.to_path_buf())?;
    d.set_item("resumed_from_step", resumed_from.map(|(s, _)| s))?;
    Ok(d)
}

/// Trains a radiance field on the posed images in `data` into `out` (`config.json`, `checkpoint.bin`,
/// `val/step_N.png`, `progress.csv`), as `cairn nerf train --data DATA --out OUT` with the same options
/// and defaults; returns the training report. See `cairn.nerf.train` for the options.
#[pyfunction]
#[pyo3(signature = (data, out, *, model="hash", format=None, sampler=None, preset="course",
    steps=None, time_budget_min=None, resume=false, seed=0, downscale=1, holdout_every=8,
    batch_rays=None, samples_per_step=None, n_coarse=None, n_fine=None, shared_field=false, lr=None,
    lr_decay_steps=None, near=None, far=None, cone_angle=None, cascades=None, fixed_background=false,
    val_every=None, ckpt_every=None, precrop_steps=0, snapshot_every_min=0.0, workers=None,
    threads=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn nerf_train<'py>(
    py: Python<'py>,
    data: PathBuf,
    out: PathBuf,
    model: &str,
    format: Option<&str>,
    sampler: Option<&str>,
    preset: &str,
    steps: Option<u64>,
    time_budget_min: Option<f64>,
    resume: bool,
    seed: u64,
    downscale: u32,
    holdout_every: usize,
    batch_rays: Option<usize>,
    samples_per_step: Option<usize>,
    n_coarse: Option<usize>,
    n_fine: Option<usize>,
    shared_field: bool,
    lr: Option<f32>,
    lr_decay_steps: Option<u64>,
    near: Option<f64>,
    far: Option<f64>,
    cone_angle: Option<f32>,
    cascades: Option<usize>,
    fixed_background: bool,
    val_every: Option<u64>,
    ckpt_every: Option<u64>,
    precrop_steps: u64,
    snapshot_every_min: f64,
    workers: Option<usize>,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = TrainOptions::default();
    let model = model.parse::<ModelKind>().py()?;
    let sampler = match sampler {
        None => None,
        Some("occupancy") => Some(SamplerKind::Occupancy),
        Some("hierarchical") => Some(SamplerKind::Hierarchical),
        Some(other) => {
            return Err(value_error(
                "sampler",
                format!("{other:?}: expected \"occupancy\" or \"hierarchical\""),
            ));
        }
    };
    let preset = match preset {
        "course" => MlpPreset::Course,
        "paper" => MlpPreset::Paper,
        other => {
            return Err(value_error(
                "preset",
                format!("{other:?}: expected \"course\" or \"paper\""),
            ));
        }
    };
    if let Some(m) = time_budget_min
        && !(m.is_finite() && m > 0.0)
    {
        return Err(value_error(
            "time_budget_min",
            format!("{m}: must be finite and positive"),
        ));
    }
    let format = format_arg(format)?;
    let options = TrainOptions {
        model,
        sampler,
        samples_per_step: samples_per_step.unwrap_or(d.samples_per_step),
        cone_angle,
        cascades,
        fixed_background,
        preset,
        steps: steps.unwrap_or(d.steps),
        time_budget_s: time_budget_min.map(|m| m * 60.0),
        resume,
        batch_rays: batch_rays.unwrap_or(d.batch_rays),
        n_coarse: n_coarse.unwrap_or(d.n_coarse),
        n_fine: n_fine.unwrap_or(d.n_fine),
        shared_field,
        lr,
        lr_decay_steps: lr_decay_steps.unwrap_or(d.lr_decay_steps),
        val_every: val_every.unwrap_or(d.val_every),
        ckpt_every: ckpt_every.unwrap_or(d.ckpt_every),
        precrop_steps,
        snapshot_every_min,
        seed,
        workers,
        downscale,
    };
    let load = LoadOptions {
        downscale,
        near,
        far,
        ..LoadOptions::default()
    };
    let (report, resumed_from) = progress::run(py, progress, |p| {
        let work = || -> Result<_, PipelineError> {
            let (set, held_out) = training_set(&data, format, &load, holdout_every)?;
            let trainer = Trainer::new(set, held_out, options, &out)?;
            let resumed_from = trainer.resumed_from();
            let report = trainer.run(&PngWriter, p)?;
            // As `cairn nerf train`: OUT/report/index.html, written or refreshed with this run.
            cairn_pipeline::refresh_report(&out);
            Ok((report, resumed_from))
        };
        with_threads(threads, work).and_then(|r| r).py()
    })?;
    report_dict(py, &report, &out, resumed_from)
}

/// The views given from Python: a sequence of `(camera, cam_from_world)` pairs or one pair.
fn views_arg(obj: &Bound<'_, PyAny>) -> PyResult<(Vec<View>, bool)> {
    let pair = |item: &Bound<'_, PyAny>, i: usize| -> PyResult<View> {
        let t = item.cast::<PyTuple>().map_err(|_| {
            value_error(
                &format!("cameras[{i}]"),
                "expected a (camera, cam_from_world) pair",
            )
        })?;
        if t.len() != 2 {
            return Err(value_error(
                &format!("cameras[{i}]"),
                format!(
                    "expected a (camera, cam_from_world) pair, got {} items",
                    t.len()
                ),
            ));
        }
        let camera: Camera = camera_arg(&t.get_item(0)?, &format!("cameras[{i}][0]"))?;
        let cam_from_world: Rigid3 = pose_arg(&t.get_item(1)?, &format!("cameras[{i}][1]"))?;
        Ok(View {
            name: format!("view_{i}"),
            camera,
            cam_from_world,
            rgb: None,
            alpha: None,
        })
    };
    // One pair: (camera, pose) where the camera is not itself a pair.
    if let Ok(t) = obj.cast::<PyTuple>()
        && t.len() == 2
        && let Ok(v) = pair(obj, 0)
    {
        return Ok((vec![v], true));
    }
    let views = obj
        .try_iter()
        .map_err(|_| value_error("cameras", "expected (camera, cam_from_world) pairs"))?
        .enumerate()
        .map(|(i, item)| pair(&item?, i))
        .collect::<PyResult<Vec<_>>>()?;
    Ok((views, false))
}

/// Which views to render: `cameras` (pairs, or the path of a transforms file) or the held-out views of the
/// dataset `data` (every `holdout_every`-th image of LLFF/COLMAP data; a Blender scene's
/// `transforms_test.json`). Returns the views and whether one pair was given.
fn which_views(
    py: Python<'_>,
    cameras: Option<&Bound<'_, PyAny>>,
    data: Option<PathBuf>,
    format: Option<Format>,
    holdout_every: usize,
    options: &LoadOptions,
) -> PyResult<(Vec<View>, bool)> {
    let which = match (cameras, data) {
        (Some(_), Some(_)) => {
            return Err(value_error(
                "cameras",
                "pass either cameras or data, not both",
            ));
        }
        (None, None) => return Err(value_error("cameras", "pass cameras or data")),
        (Some(c), None) => match c.extract::<PathBuf>() {
            Ok(file) => RenderViews::Transforms(file),
            Err(_) => return views_arg(c),
        },
        (None, Some(dir)) => {
            let detected = match format {
                Some(f) => f,
                None => Format::detect(&dir).py()?,
            };
            if detected == Format::Blender {
                RenderViews::Transforms(dir.join("transforms_test.json"))
            } else {
                RenderViews::HeldOut {
                    dir,
                    format: Some(detected),
                    holdout_every,
                }
            }
        }
    };
    let views = py.detach(|| render_views_of(&which, options, false)).py()?;
    Ok((views, false))
}

/// Renders `views` with the checkpoint, one image per view, stopping between views when asked.
fn render_all(
    py: Python<'_>,
    checkpoint: &Path,
    views: &[View],
    n_coarse: Option<usize>,
    n_fine: Option<usize>,
    threads: Option<usize>,
    progress_cb: Option<Py<PyAny>>,
) -> PyResult<Vec<Vec<f32>>> {
    progress::run(py, progress_cb, |p| {
        let work = || -> Result<Vec<Vec<f32>>, PipelineError> {
            let (mut engine, _) = engine_for_rendering(checkpoint, n_coarse, n_fine)?;
            p.begin(Stage::RenderingViews, views.len() as u64);
            let mut images = Vec::with_capacity(views.len());
            for (done, v) in views.iter().enumerate() {
                if p.stop_requested() {
                    return Err(PipelineError::Interrupted {
                        stage: Stage::RenderingViews,
                    });
                }
                images.push(engine.render_image(&v.camera, &v.cam_from_world));
                p.advance_to(done as u64 + 1);
            }
            p.end();
            Ok(images)
        };
        with_threads(threads, work).and_then(|r| r).py()
    })
}

fn image_array<'py>(
    py: Python<'py>,
    rgb: Vec<f32>,
    camera: &Camera,
) -> PyResult<Bound<'py, PyAny>> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    Ok(PyArray1::from_vec(py, rgb).reshape([h, w, 3])?.into_any())
}

fn load_options(checkpoint: &Path, downscale: Option<u32>) -> PyResult<LoadOptions> {
    let ck = cairn_nerf::Checkpoint::read_file(checkpoint).py()?;
    Ok(LoadOptions {
        downscale: downscale.unwrap_or(ck.config.downscale),
        background: ck.config.background,
        ..LoadOptions::default()
    })
}

/// Renders views of a trained field (`checkpoint`: a `checkpoint.bin`) as (H, W, 3) float32 RGB arrays in
/// [0, 1]. See `cairn.nerf.render`.
#[pyfunction]
#[pyo3(signature = (checkpoint, cameras=None, *, data=None, format=None, holdout_every=8,
    downscale=None, n_coarse=None, n_fine=None, threads=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn nerf_render<'py>(
    py: Python<'py>,
    checkpoint: PathBuf,
    cameras: Option<&Bound<'py, PyAny>>,
    data: Option<PathBuf>,
    format: Option<&str>,
    holdout_every: usize,
    downscale: Option<u32>,
    n_coarse: Option<usize>,
    n_fine: Option<usize>,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let format = format_arg(format)?;
    let options = load_options(&checkpoint, downscale)?;
    let (views, single) = which_views(py, cameras, data, format, holdout_every, &options)?;
    let images = render_all(py, &checkpoint, &views, n_coarse, n_fine, threads, progress)?;
    let mut arrays = Vec::with_capacity(images.len());
    for (rgb, v) in images.into_iter().zip(&views) {
        arrays.push(image_array(py, rgb, &v.camera)?);
    }
    if single && let Some(a) = arrays.pop() {
        return Ok(a);
    }
    Ok(PyList::new(py, arrays)?.into_any())
}

/// Renders the held-out views of `data` (or the views of the transforms file `cameras`) that have an
/// image and scores them (PSNR in dB, SSIM), as `cairn nerf render` does. See `cairn.nerf.evaluate`.
#[pyfunction]
#[pyo3(signature = (checkpoint, data=None, *, cameras=None, format=None, holdout_every=8,
    downscale=None, n_coarse=None, n_fine=None, threads=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn nerf_evaluate<'py>(
    py: Python<'py>,
    checkpoint: PathBuf,
    data: Option<PathBuf>,
    cameras: Option<PathBuf>,
    format: Option<&str>,
    holdout_every: usize,
    downscale: Option<u32>,
    n_coarse: Option<usize>,
    n_fine: Option<usize>,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let format = format_arg(format)?;
    let options = load_options(&checkpoint, downscale)?;
    let cameras_obj = cameras.map(|c| c.into_pyobject(py)).transpose()?;
    let (views, _) = which_views(
        py,
        cameras_obj.as_ref().map(|c| c.as_any()),
        data,
        format,
        holdout_every,
        &options,
    )?;
    let views: Vec<View> = views.into_iter().filter(|v| v.rgb.is_some()).collect();
    if views.is_empty() {
        return Err(value_error(
            "data",
            "no held-out view has an image to compare with",
        ));
    }
    let t0 = std::time::Instant::now();
    let images = render_all(py, &checkpoint, &views, n_coarse, n_fine, threads, progress)?;
    let render_seconds = t0.elapsed().as_secs_f64();
    let scores: Vec<(String, f64, f64)> = py.detach(|| {
        images
            .iter()
            .zip(&views)
            .filter_map(|(rgb, v)| {
                let truth = v.rgb.as_ref()?;
                let (w, h) = (v.camera.width as usize, v.camera.height as usize);
                Some((
                    v.name.clone(),
                    cairn_nerf::metrics::psnr(rgb, truth),
                    cairn_nerf::metrics::ssim(rgb, truth, w, h),
                ))
            })
            .collect()
    });
    let n = scores.len() as f64;
    let frames = PyList::empty(py);
    for (name, psnr, ssim) in &scores {
        let f = PyDict::new(py);
        f.set_item("name", name)?;
        f.set_item("psnr", psnr)?;
        f.set_item("ssim", ssim)?;
        frames.append(f)?;
    }
    let d = PyDict::new(py);
    d.set_item("mean_psnr", scores.iter().map(|s| s.1).sum::<f64>() / n)?;
    d.set_item("mean_ssim", scores.iter().map(|s| s.2).sum::<f64>() / n)?;
    d.set_item("frames", frames)?;
    d.set_item("render_seconds", render_seconds)?;
    Ok(d)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(nerf_train, m)?)?;
    m.add_function(wrap_pyfunction!(nerf_render, m)?)?;
    m.add_function(wrap_pyfunction!(nerf_evaluate, m)?)?;
    Ok(())
}
