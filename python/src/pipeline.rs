//! The pipeline's stages: `extract_features`, `match_exhaustive`, `match_sequential`, `verify`,
//! `reconstruct`, `dense` and `evaluate`, over `cairn-pipeline`, with their options classes.
//!
//! Options are classes whose defaults are the library's (`cairn_pipeline::ReconstructOptions::default()`
//! and so on), so that Python, the binary and the benchmarks run the same defaults; `validate()` raises
//! `ValueError` naming the field. Reports come back as JSON text that `cairn/pipeline.py` turns into
//! `Report` objects.

use std::path::PathBuf;

use cairn_core::CameraModel;
use cairn_features::PairSelection;
use cairn_io::ground_truth::{GroundTruthFormat, read_ground_truth};
use cairn_pipeline::{
    Align, CameraOptions, Database, DenseOptions, PipelineError, ReconstructOptions, Workspace,
};
use cairn_sfm::{MapperKind, MapperOptions};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::errors::{ResultExt, value_error};
use crate::model::{PyReconstruction, reconstruction_list, rows_out};
use crate::progress;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyReconstructOptions>()?;
    m.add_class::<PyDenseOptions>()?;
    m.add_function(wrap_pyfunction!(extract_features, m)?)?;
    m.add_function(wrap_pyfunction!(match_exhaustive, m)?)?;
    m.add_function(wrap_pyfunction!(match_sequential, m)?)?;
    m.add_function(wrap_pyfunction!(verify, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct_native, m)?)?;
    m.add_function(wrap_pyfunction!(dense_native, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_native, m)?)?;
    m.add_function(wrap_pyfunction!(course_native, m)?)?;
    Ok(())
}

/// Sets the options named in `kwargs` through their setters; an unknown name is a `TypeError` that
/// lists the known ones.
fn apply_kwargs(
    obj: &Bound<'_, PyAny>,
    kwargs: Option<&Bound<'_, PyDict>>,
    fields: &[&str],
) -> PyResult<()> {
    let Some(kwargs) = kwargs else { return Ok(()) };
    for (key, value) in kwargs.iter() {
        let name: String = key.extract()?;
        if !fields.contains(&name.as_str()) {
            return Err(PyTypeError::new_err(format!(
                "unknown option {name:?}; the options are: {}",
                fields.join(", ")
            )));
        }
        obj.setattr(name.as_str(), value)?;
    }
    Ok(())
}

/// An options object's fields as a dict.
fn fields_dict<'py>(obj: &Bound<'py, PyAny>, fields: &[&str]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(obj.py());
    for f in fields {
        d.set_item(f, obj.getattr(*f)?)?;
    }
    Ok(d)
}

/// `Name(field=value, ...)`.
fn fields_repr(obj: &Bound<'_, PyAny>, name: &str, fields: &[&str]) -> PyResult<String> {
    let parts = fields
        .iter()
        .map(|f| Ok(format!("{f}={}", obj.getattr(*f)?.repr()?)))
        .collect::<PyResult<Vec<_>>>()?;
    Ok(format!("{name}({})", parts.join(", ")))
}

fn json_of(value: &impl serde::Serialize) -> PyResult<String> {
    serde_json::to_string(value).map_err(|e| value_error("report", e))
}

// ---- options ----

/// Options of `reconstruct` (and of `extract_features`, which uses the camera and SIFT fields). The
/// defaults are those of `cairn reconstruct`.
#[pyclass(name = "ReconstructOptions", module = "cairn", get_all, set_all)]
#[derive(Clone)]
pub struct PyReconstructOptions {
    /// The camera model, by COLMAP name (None: SIMPLE_RADIAL); needed with `camera_params`.
    camera_model: Option<String>,
    /// Known intrinsics in the model's parameter order, held fixed; None starts from a prior (EXIF or
    /// 1.2 · the larger side) and refines it.
    camera_params: Option<Vec<f64>>,
    /// One camera for every image (all the same size).
    single_camera: bool,
    /// "exhaustive" or "sequential".
    matcher: String,
    /// For the sequential matcher: how many following images each image is matched with.
    overlap: usize,
    /// Images are shrunk so that their larger side is at most this, px.
    max_image_size: usize,
    /// SIFT features kept per image.
    max_num_features: usize,
    /// SIFT edge threshold.
    edge_threshold: f32,
    /// SIFT octaves.
    num_octaves: usize,
    /// The most models built from images that fall apart in disconnected groups.
    max_models: usize,
    /// "incremental" (one image after another) or "global" (all rotations, then all positions at once).
    mapper: String,
    /// Worker threads (None: all cores). The result does not depend on it.
    threads: Option<usize>,
    /// The seed of every random choice.
    seed: u64,
}

const RECONSTRUCT_FIELDS: &[&str] = &[
    "camera_model",
    "camera_params",
    "single_camera",
    "matcher",
    "overlap",
    "max_image_size",
    "max_num_features",
    "edge_threshold",
    "num_octaves",
    "max_models",
    "mapper",
    "threads",
    "seed",
];

impl Default for PyReconstructOptions {
    fn default() -> Self {
        let d = ReconstructOptions::default();
        Self {
            camera_model: None,
            camera_params: d.cameras.params,
            single_camera: d.cameras.single_camera,
            matcher: "exhaustive".into(),
            overlap: 10,
            max_image_size: d.sift.max_image_size,
            max_num_features: d.sift.max_num_features,
            edge_threshold: d.sift.edge_threshold,
            num_octaves: d.sift.num_octaves,
            max_models: d.max_models,
            mapper: d.mapper.kind.name().into(),
            threads: d.threads,
            seed: d.seed,
        }
    }
}

impl PyReconstructOptions {
    /// The library's options, validated.
    pub fn to_rust(&self) -> PyResult<ReconstructOptions> {
        let defaults = ReconstructOptions::default();
        let model = self
            .camera_model
            .as_deref()
            .map(|m| CameraModel::from_name(m).map_err(|e| value_error("camera_model", e)))
            .transpose()?;
        let cameras = CameraOptions::given(model, self.camera_params.clone(), self.single_camera)
            .map_err(option_error)?;
        let pairs = match self.matcher.as_str() {
            "exhaustive" => PairSelection::Exhaustive,
            "sequential" if self.overlap == 0 => {
                return Err(value_error("overlap", "must be at least 1"));
            }
            "sequential" => PairSelection::Sequential {
                overlap: self.overlap,
            },
            other => {
                return Err(value_error(
                    "matcher",
                    format!("unknown matcher {other:?} (exhaustive or sequential)"),
                ));
            }
        };
        let kind: MapperKind = self
            .mapper
            .parse()
            .map_err(|e: String| value_error("mapper", e))?;
        if self.threads == Some(0) {
            return Err(value_error(
                "threads",
                "must be at least 1 (or None for all cores)",
            ));
        }
        let options = ReconstructOptions {
            cameras,
            sift: cairn_features::SiftOptions {
                max_image_size: self.max_image_size,
                max_num_features: self.max_num_features,
                edge_threshold: self.edge_threshold,
                num_octaves: self.num_octaves,
                ..defaults.sift
            },
            pairs,
            max_models: self.max_models,
            mapper: MapperOptions {
                kind,
                ..defaults.mapper.clone()
            },
            threads: self.threads,
            seed: self.seed,
            ..defaults
        };
        options.validate().map_err(option_error)?;
        Ok(options)
    }
}

/// An option's error as a `ValueError` that names the field (the library names it already).
fn option_error(e: PipelineError) -> PyErr {
    use crate::errors::IntoPyErr;
    match e {
        PipelineError::InvalidOption { name, reason } => value_error(name, reason),
        other => other.into_py_err(),
    }
}

#[pymethods]
impl PyReconstructOptions {
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(py: Python<'_>, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Py<Self>> {
        let obj = Py::new(py, Self::default())?;
        apply_kwargs(obj.bind(py).as_any(), kwargs, RECONSTRUCT_FIELDS)?;
        obj.borrow(py).to_rust()?;
        Ok(obj)
    }
    /// Raises `ValueError` naming the first field that is wrong.
    fn validate(&self) -> PyResult<()> {
        self.to_rust().map(|_| ())
    }
    /// The options as a dict.
    fn to_dict<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        fields_dict(slf.as_any(), RECONSTRUCT_FIELDS)
    }
    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        fields_repr(slf.as_any(), "ReconstructOptions", RECONSTRUCT_FIELDS)
    }
}

/// Options of `dense`. The defaults are those of `cairn dense`.
#[pyclass(name = "DenseOptions", module = "cairn", get_all, set_all)]
#[derive(Clone)]
pub struct PyDenseOptions {
    /// Which sparse model (`sparse/K`) to densify.
    model: usize,
    /// The undistorted images' larger side, px.
    max_image_size: usize,
    /// Depth/normal map figures under `dense/K/figures`.
    figures: bool,
    /// Worker threads (None: all cores).
    threads: Option<usize>,
    /// The seed of PatchMatch's random hypotheses.
    seed: u64,
}

const DENSE_FIELDS: &[&str] = &["model", "max_image_size", "figures", "threads", "seed"];

impl PyDenseOptions {
    fn to_rust(&self) -> PyResult<DenseOptions> {
        if self.threads == Some(0) {
            return Err(value_error(
                "threads",
                "must be at least 1 (or None for all cores)",
            ));
        }
        let options = DenseOptions {
            model: self.model,
            max_image_size: self.max_image_size,
            figures: self.figures,
            threads: self.threads,
            seed: self.seed,
            ..DenseOptions::default()
        };
        options.validate().map_err(option_error)?;
        Ok(options)
    }
}

#[pymethods]
impl PyDenseOptions {
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(py: Python<'_>, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Py<Self>> {
        let d = DenseOptions::default();
        let obj = Py::new(
            py,
            Self {
                model: d.model,
                max_image_size: d.max_image_size,
                figures: d.figures,
                threads: d.threads,
                seed: d.seed,
            },
        )?;
        apply_kwargs(obj.bind(py).as_any(), kwargs, DENSE_FIELDS)?;
        obj.borrow(py).to_rust()?;
        Ok(obj)
    }
    fn validate(&self) -> PyResult<()> {
        self.to_rust().map(|_| ())
    }
    fn to_dict<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        fields_dict(slf.as_any(), DENSE_FIELDS)
    }
    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        fields_repr(slf.as_any(), "DenseOptions", DENSE_FIELDS)
    }
}

fn reconstruct_options(options: Option<&Bound<'_, PyAny>>) -> PyResult<ReconstructOptions> {
    match options {
        None => PyReconstructOptions::default().to_rust(),
        Some(o) => o
            .cast::<PyReconstructOptions>()
            .map_err(|_| PyTypeError::new_err("options: expected a cairn.ReconstructOptions"))?
            .borrow()
            .to_rust(),
    }
}

// ---- the database stages ----

/// Extracts SIFT from every image of `images_dir` into the COLMAP database `database` (created if
/// missing; images already in it are kept). Uses the camera and SIFT fields of `options`. Returns a dict:
/// images, keypoints, exif_focal, skipped_existing, failed (messages), seconds.
#[pyfunction]
#[pyo3(signature = (images_dir, database, options=None, progress=None))]
fn extract_features<'py>(
    py: Python<'py>,
    images_dir: PathBuf,
    database: PathBuf,
    options: Option<&Bound<'py, PyAny>>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let options = reconstruct_options(options)?;
    let report = progress::run(py, progress, |p| {
        let mut db = Database::open(&database).py()?;
        cairn_pipeline::extract_folder(&images_dir, &mut db, &options.sift, &options.cameras, p)
            .py()
    })?;
    let d = PyDict::new(py);
    d.set_item("images", report.images)?;
    d.set_item("keypoints", report.keypoints)?;
    d.set_item("exif_focal", report.exif_focal)?;
    d.set_item("skipped_existing", report.skipped_existing)?;
    d.set_item(
        "failed",
        report
            .failed
            .iter()
            .map(|e| cairn_core::error_message(e))
            .collect::<Vec<_>>(),
    )?;
    d.set_item("seconds", report.seconds)?;
    Ok(d)
}

fn run_matching<'py>(
    py: Python<'py>,
    database: PathBuf,
    pairs: PairSelection,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let options = ReconstructOptions::default().matching;
    let report = progress::run(py, progress, |p| {
        let mut db = Database::open(&database).py()?;
        cairn_pipeline::match_database(&mut db, &pairs, &options, p).py()
    })?;
    let d = PyDict::new(py);
    d.set_item("images", report.images)?;
    d.set_item("pairs", report.pairs)?;
    d.set_item("matches", report.matches)?;
    d.set_item("seconds", report.seconds)?;
    Ok(d)
}

/// Matches the descriptors of every pair of images in `database` (ratio test and cross-check); returns a
/// dict: images, pairs, matches, seconds.
#[pyfunction]
#[pyo3(signature = (database, progress=None))]
fn match_exhaustive<'py>(
    py: Python<'py>,
    database: PathBuf,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    run_matching(py, database, PairSelection::Exhaustive, progress)
}

/// Matches each image with the next `overlap` images in name order (video, walks around an object).
#[pyfunction]
#[pyo3(signature = (database, overlap=10, progress=None))]
fn match_sequential<'py>(
    py: Python<'py>,
    database: PathBuf,
    overlap: usize,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    if overlap == 0 {
        return Err(value_error("overlap", "must be at least 1"));
    }
    run_matching(
        py,
        database,
        PairSelection::Sequential { overlap },
        progress,
    )
}

/// Verifies every matched pair of `database` (F, E where the focal length is trusted, H; RANSAC seeded by
/// `seed`) and stores its two-view geometry; returns a dict: pairs, verified_pairs, inlier_matches,
/// seconds.
#[pyfunction]
#[pyo3(signature = (database, seed=0, progress=None))]
fn verify<'py>(
    py: Python<'py>,
    database: PathBuf,
    seed: u64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let options = ReconstructOptions::default().mapper.two_view;
    let report = progress::run(py, progress, |p| {
        let mut db = Database::open(&database).py()?;
        cairn_pipeline::verify_database(&mut db, &options, seed, p).py()
    })?;
    let d = PyDict::new(py);
    d.set_item("pairs", report.pairs)?;
    d.set_item("verified_pairs", report.verified_pairs)?;
    d.set_item("inlier_matches", report.inlier_matches)?;
    d.set_item("seconds", report.seconds)?;
    Ok(d)
}

// ---- whole stages ----

/// Photos to models: `(report_json, [Reconstruction, ...])`, as `cairn reconstruct` (the workspace `out`
/// is written the same way and a rerun reuses what it holds).
#[pyfunction]
#[pyo3(signature = (images_dir, out, options=None, progress=None))]
fn reconstruct_native<'py>(
    py: Python<'py>,
    images_dir: PathBuf,
    out: PathBuf,
    options: Option<&Bound<'py, PyAny>>,
    progress: Option<Py<PyAny>>,
) -> PyResult<(String, Bound<'py, PyList>)> {
    let options = reconstruct_options(options)?;
    let output = progress::run(py, progress, |p| {
        let workspace = Workspace::at(&out);
        cairn_pipeline::reconstruct(&images_dir, &workspace, &options, p).py()
    })?;
    let json = json_of(&output.report)?;
    Ok((json, reconstruction_list(py, output.models)?))
}

/// Multi-view stereo on the workspace `workspace` (from `reconstruct`): `(report_json, points (N, 3),
/// colors (N, 3) uint8, normals (N, 3) float32)`; the cloud is also `dense/K/fused.ply`.
/// The dense stage's report as JSON, and the cloud's points, colours and normals.
type DenseArrays<'py> = (
    String,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
);

#[pyfunction]
#[pyo3(signature = (workspace, images_dir=None, options=None, progress=None))]
fn dense_native<'py>(
    py: Python<'py>,
    workspace: PathBuf,
    images_dir: Option<PathBuf>,
    options: Option<&Bound<'py, PyAny>>,
    progress: Option<Py<PyAny>>,
) -> PyResult<DenseArrays<'py>> {
    let options = match options {
        None => PyDenseOptions::new(py, None)?.borrow(py).to_rust()?,
        Some(o) => o
            .cast::<PyDenseOptions>()
            .map_err(|_| PyTypeError::new_err("options: expected a cairn.DenseOptions"))?
            .borrow()
            .to_rust()?,
    };
    let output = progress::run(py, progress, |p| {
        let workspace = Workspace::open(&workspace).py()?;
        let images = images_dir.unwrap_or_else(|| workspace.images());
        cairn_pipeline::dense(&images, &workspace, &options, p).py()
    })?;
    let json = json_of(&output.report)?;
    let cloud = output.cloud;
    let n = cloud.positions.len();
    let points = rows_out(py, cloud.positions, false)?;
    let colors = cloud
        .colors
        .into_iter()
        .flatten()
        .collect::<Vec<u8>>()
        .into_pyarray(py)
        .reshape([n, 3])?
        .into_any();
    let normals = cloud
        .normals
        .into_iter()
        .flatten()
        .collect::<Vec<f32>>()
        .into_pyarray(py)
        .reshape([n, 3])?
        .into_any();
    Ok((json, points, colors, normals))
}

/// A model against ground-truth cameras: the evaluation as JSON (rotation and centre errors, AUC at 1,
/// 2, 5 and 10 degrees of relative pose error). `model` is a `Reconstruction` or a model folder;
/// `format` is "middlebury", "strecha" or "colmap"; `align` "centers" or "poses".
#[pyfunction]
#[pyo3(signature = (model, ground_truth, format, align="centers"))]
fn evaluate_native(
    py: Python<'_>,
    model: &Bound<'_, PyAny>,
    ground_truth: PathBuf,
    format: &str,
    align: &str,
) -> PyResult<String> {
    let format: GroundTruthFormat = format.parse().map_err(|e| value_error("format", e))?;
    let align = match align {
        "centers" => Align::Centers,
        "poses" => Align::Poses,
        other => {
            return Err(value_error(
                "align",
                format!("unknown alignment {other:?} (centers or poses)"),
            ));
        }
    };
    let truth = py
        .detach(|| read_ground_truth(&ground_truth, format))
        .py()?;
    if truth.is_empty() {
        return Err(crate::errors::IntoPyErr::into_py_err(
            PipelineError::EmptyGroundTruth { path: ground_truth },
        ));
    }
    let evaluation = if let Ok(rec) = model.cast::<PyReconstruction>() {
        let rec = rec.borrow();
        cairn_pipeline::evaluate_reconstruction(&rec.inner, &truth, align)
    } else {
        let dir: PathBuf = model.extract()?;
        let rec = py.detach(|| cairn_io::colmap::read_model(&dir)).py()?;
        cairn_pipeline::evaluate_reconstruction(&rec, &truth, align)
    };
    json_of(&evaluation)
}

/// The course route, calibrated images with precomputed matches (`matching1.txt`, ...) in `matches_dir`
/// and K in `calibration` (default `matches_dir/calibration.txt`), mapped into the workspace `out` as
/// `cairn sfm` does: `(summary_json, Reconstruction)`.
#[pyfunction]
#[pyo3(signature = (matches_dir, out, calibration=None, num_images=None, figures=false, progress=None))]
fn course_native<'py>(
    py: Python<'py>,
    matches_dir: PathBuf,
    out: PathBuf,
    calibration: Option<PathBuf>,
    num_images: Option<usize>,
    figures: bool,
    progress: Option<Py<PyAny>>,
) -> PyResult<(String, Py<PyReconstruction>)> {
    let calibration = calibration.unwrap_or_else(|| matches_dir.join("calibration.txt"));
    let options = cairn_pipeline::course::CourseOptions {
        num_images,
        figures,
        ..Default::default()
    };
    let output = progress::run(py, progress, |p| {
        let workspace = Workspace::at(&out);
        cairn_pipeline::course::run_course(&matches_dir, &calibration, &workspace, &options, p).py()
    })?;
    let json = json_of(&output.summary)?;
    Ok((
        json,
        crate::model::reconstruction_object(py, output.reconstruction)?,
    ))
}
