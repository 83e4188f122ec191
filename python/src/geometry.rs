//! The estimators of `cairn-geometry` on NumPy arrays: F, E, H and the absolute pose by RANSAC, and the
//! triangulation of points seen in two or more views.
//!
//! Every estimator returns a dict: the model as NumPy arrays (`None` when no model was found, with
//! `success` False: not an exception), `inlier_mask` (bool, (N,)), `num_inliers`, and the RANSAC report
//! (`num_trials`, `score`, `num_lo_improvements`, `inlier_ratio`). Options left out take the crate's
//! defaults ([`RansacOptions::default`]: 4 px, confidence 0.9999, at most 10 000 trials, seed 0).
//!
//! Arguments are converted here, nothing more: points are any array-like of float64 convertible values,
//! cameras any of the forms [`camera_arg`] accepts, poses those of [`pose_arg`]. The helpers are
//! `pub(crate)` so that the other modules read cameras and poses the same way.

use cairn_core::rotation::{matrix_from_quat, quat_from_matrix, quat_to_wxyz};
use cairn_core::{Camera, CameraId, CameraModel, Rigid3};
use cairn_geometry::{
    AbsolutePoseEstimator, EssentialEstimator, Estimator, FundamentalEstimator, FundamentalMethod,
    GeometryError, HomographyEstimator, PoseRefineOptions, Ransac, RansacOptions, RansacReport,
    refine_pose, relative_pose_from_essential, reprojection_error_sq, triangulate_dlt,
    triangulate_nonlinear,
};
use nalgebra::{Matrix3, Matrix3x4, Vector2, Vector3};
use numpy::prelude::*;
use numpy::{AllowTypeChange, PyArray1, PyArrayLikeDyn};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::errors::{ResultExt, value_error};

// ----------------------------------------------------------------------------------------------------
// Arguments: arrays, cameras, poses.

/// `obj` as a float64 array with the given shape (`None`: any length on that axis), or a `ValueError`
/// naming `name` and the shape it has.
pub(crate) fn f64_array(
    obj: &Bound<'_, PyAny>,
    name: &str,
    shape: &[Option<usize>],
) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let arr: PyArrayLikeDyn<'_, f64, AllowTypeChange> = obj
        .extract()
        .map_err(|e| value_error(name, format!("not convertible to a float64 array ({e})")))?;
    let got = arr.shape().to_vec();
    let fits = got.len() == shape.len()
        && got
            .iter()
            .zip(shape)
            .all(|(g, s)| s.is_none_or(|s| s == *g));
    if !fits {
        let want: Vec<String> = shape
            .iter()
            .map(|s| s.map_or("N".to_string(), |s| s.to_string()))
            .collect();
        return Err(value_error(
            name,
            format!("expected shape ({}), got {got:?}", want.join(", ")),
        ));
    }
    let data: Vec<f64> = arr.as_array().iter().copied().collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(value_error(
            name,
            format!("entry {i} (flattened) is not finite"),
        ));
    }
    Ok((got, data))
}

/// An (N, 2) array as points.
pub(crate) fn xy_rows(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vector2<f64>>> {
    let (_, d) = f64_array(obj, name, &[None, Some(2)])?;
    Ok(d.chunks_exact(2)
        .map(|c| Vector2::new(c[0], c[1]))
        .collect())
}

/// An (N, 3) array as points.
pub(crate) fn xyz_rows(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vector3<f64>>> {
    let (_, d) = f64_array(obj, name, &[None, Some(3)])?;
    Ok(d.chunks_exact(3)
        .map(|c| Vector3::new(c[0], c[1], c[2]))
        .collect())
}

fn matrix3(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix3<f64>> {
    let (_, d) = f64_array(obj, name, &[Some(3), Some(3)])?;
    Ok(Matrix3::from_row_slice(&d))
}

/// A camera model given by name (`"PINHOLE"`) or by an object whose `.name` is one (pycolmap's
/// `CameraModelId`).
fn model_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<CameraModel> {
    let text: String = match obj.extract::<String>() {
        Ok(s) => s,
        Err(_) => obj
            .getattr("name")
            .and_then(|n| n.extract::<String>())
            .map_err(|_| value_error(name, "the model must be a COLMAP model name (str)"))?,
    };
    CameraModel::from_name(&text).py()
}

fn camera_from_parts(
    name: &str,
    model: &Bound<'_, PyAny>,
    width: &Bound<'_, PyAny>,
    height: &Bound<'_, PyAny>,
    params: &Bound<'_, PyAny>,
) -> PyResult<Camera> {
    let model = model_arg(model, name)?;
    let size = |v: &Bound<'_, PyAny>, what: &str| {
        v.extract::<u64>()
            .map_err(|_| value_error(name, format!("{what} must be a positive integer")))
    };
    let (width, height) = (size(width, "width")?, size(height, "height")?);
    let (_, params) = f64_array(params, &format!("{name}.params"), &[None])?;
    Camera::new(CameraId(0), model, width, height, params).py()
}

/// A camera from any of the forms the estimators accept:
///
/// - a 3×3 intrinsic matrix `K` (a `PINHOLE` camera `fx, fy, cx, cy`; the skew must be 0; the image size,
///   which no estimator uses, is taken as `2 cx × 2 cy`);
/// - a tuple `(model, width, height, params)` with a COLMAP model name (`"SIMPLE_RADIAL"`);
/// - a dict with the keys `model`, `width`, `height`, `params`;
/// - any object with the attributes `.model`, `.width`, `.height`, `.params` (`cairn.Camera`,
///   `pycolmap.Camera`).
pub(crate) fn camera_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Camera> {
    if let Ok(d) = obj.cast::<PyDict>() {
        let get = |k: &str| {
            d.get_item(k)?
                .ok_or_else(|| value_error(name, format!("the camera dict has no key `{k}`")))
        };
        return camera_from_parts(
            name,
            &get("model")?,
            &get("width")?,
            &get("height")?,
            &get("params")?,
        );
    }
    if let Ok(t) = obj.cast::<PyTuple>()
        && t.len() == 4
    {
        return camera_from_parts(
            name,
            &t.get_item(0)?,
            &t.get_item(1)?,
            &t.get_item(2)?,
            &t.get_item(3)?,
        );
    }
    if obj.hasattr("model")? && obj.hasattr("params")? {
        return camera_from_parts(
            name,
            &obj.getattr("model")?,
            &obj.getattr("width")?,
            &obj.getattr("height")?,
            &obj.getattr("params")?,
        );
    }
    let k = matrix3(obj, name).map_err(|_| {
        value_error(
            name,
            "expected a 3x3 K, a (model, width, height, params) tuple or dict, or an object with .model, .width, .height and .params",
        )
    })?;
    if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
        return Err(value_error(
            name,
            "K must be upper triangular with K[2, 2] = 1",
        ));
    }
    if k[(0, 1)] != 0.0 {
        return Err(value_error(name, "K with a skew is not supported"));
    }
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let side = |c: f64| ((2.0 * c).round() as u64).max(1);
    Camera::new(
        CameraId(0),
        CameraModel::Pinhole,
        side(cx),
        side(cy),
        vec![fx, fy, cx, cy],
    )
    .py()
}

use crate::model::rotation_arg;

/// A pose `b_from_a` from any of these forms:
///
/// - a (3, 4) matrix `[R | t]` or a (4, 4) matrix whose last row is `0 0 0 1`;
/// - a tuple `(rotation, translation)`, the rotation a (4,) quaternion (w, x, y, z) or a (3, 3) matrix;
/// - a dict with `rotation` (wxyz) or `rotation_matrix`, and `translation` (what the estimators return);
/// - an object with a `.matrix()` method giving `[R | t]` (`pycolmap.Rigid3d`, `cairn.Rigid3`), or with
///   `.rotation` and `.translation` attributes.
pub(crate) fn pose_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Rigid3> {
    let from_rt = |r: &Bound<'_, PyAny>, t: &Bound<'_, PyAny>| -> PyResult<Rigid3> {
        let rotation = rotation_arg(r, &format!("{name}.rotation"))?;
        let (_, t) = f64_array(t, &format!("{name}.translation"), &[Some(3)])?;
        Ok(Rigid3::new(rotation, Vector3::new(t[0], t[1], t[2])))
    };
    if let Ok(d) = obj.cast::<PyDict>() {
        let t = d
            .get_item("translation")?
            .ok_or_else(|| value_error(name, "the pose dict has no key `translation`"))?;
        let r = match d.get_item("rotation_matrix")? {
            Some(r) => r,
            None => d.get_item("rotation")?.ok_or_else(|| {
                value_error(
                    name,
                    "the pose dict has no key `rotation` or `rotation_matrix`",
                )
            })?,
        };
        return from_rt(&r, &t);
    }
    if let Ok(t) = obj.cast::<PyTuple>()
        && t.len() == 2
    {
        return from_rt(&t.get_item(0)?, &t.get_item(1)?);
    }
    let matrix_obj = if obj.hasattr("matrix")? && obj.getattr("matrix")?.is_callable() {
        obj.call_method0("matrix")?
    } else if obj.hasattr("rotation")? && obj.hasattr("translation")? {
        return from_rt(&obj.getattr("rotation")?, &obj.getattr("translation")?);
    } else {
        obj.clone()
    };
    let (shape, d) = f64_array(&matrix_obj, name, &[None, Some(4)])?;
    if !(shape[0] == 3 || (shape[0] == 4 && d[12..16] == [0.0, 0.0, 0.0, 1.0])) {
        return Err(value_error(
            name,
            format!(
                "a pose matrix is (3, 4) [R | t] or (4, 4) with last row 0 0 0 1, got {shape:?}"
            ),
        ));
    }
    let r = Matrix3::new(d[0], d[1], d[2], d[4], d[5], d[6], d[8], d[9], d[10]);
    let rotation = quat_from_matrix(&r);
    // A matrix far from a rotation is a mistake, not something to project silently.
    if (matrix_from_quat(&rotation) - r).norm() > 1e-6 * 3.0 {
        return Err(value_error(
            name,
            "the 3x3 block of the pose is not a rotation",
        ));
    }
    Ok(Rigid3::new(rotation, Vector3::new(d[3], d[7], d[11])))
}

// ----------------------------------------------------------------------------------------------------
// Results.

pub(crate) fn matrix3_array<'py>(py: Python<'py>, m: &Matrix3<f64>) -> PyResult<Bound<'py, PyAny>> {
    let rows: Vec<f64> = (0..3)
        .flat_map(|r| (0..3).map(move |c| m[(r, c)]))
        .collect();
    Ok(PyArray1::from_vec(py, rows).reshape([3, 3])?.into_any())
}

pub(crate) fn vector3_array<'py>(py: Python<'py>, v: &Vector3<f64>) -> Bound<'py, PyAny> {
    PyArray1::from_slice(py, v.as_slice()).into_any()
}

/// A pose as `{"rotation": (4,) wxyz, "rotation_matrix": (3, 3), "translation": (3,)}`.
pub(crate) fn pose_dict<'py>(py: Python<'py>, pose: &Rigid3) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item(
        "rotation",
        PyArray1::from_slice(py, &quat_to_wxyz(&pose.rotation)),
    )?;
    d.set_item(
        "rotation_matrix",
        matrix3_array(py, &matrix_from_quat(&pose.rotation))?,
    )?;
    d.set_item("translation", vector3_array(py, &pose.translation))?;
    Ok(d)
}

fn report_dict<'py, M>(
    py: Python<'py>,
    report: &RansacReport<M>,
    model_key: &str,
    model: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("success", model.is_some())?;
    d.set_item(model_key, model)?;
    d.set_item("inlier_mask", PyArray1::from_slice(py, &report.inlier_mask))?;
    d.set_item("num_inliers", report.num_inliers)?;
    d.set_item("inlier_ratio", report.inlier_ratio())?;
    d.set_item("num_trials", report.num_trials)?;
    d.set_item("num_lo_improvements", report.num_lo_improvements)?;
    d.set_item("score", report.score)?;
    Ok(d)
}

fn ransac_options(
    max_error_px: f64,
    confidence: f64,
    min_trials: usize,
    max_trials: usize,
    seed: u64,
) -> RansacOptions {
    RansacOptions {
        max_error_px,
        confidence,
        min_trials,
        max_trials,
        seed,
        ..RansacOptions::default()
    }
}

fn run_ransac<E: Estimator + Sync>(
    py: Python<'_>,
    options: RansacOptions,
    estimator: &E,
) -> PyResult<RansacReport<E::Model>>
where
    E::Model: Send,
{
    let mut ransac = Ransac::msac(options).py()?;
    Ok(py.detach(|| ransac.estimate(estimator)))
}

fn same_length(a: usize, b: usize, name: &str, first: &str) -> PyResult<()> {
    if a == b {
        Ok(())
    } else {
        Err(value_error(name, format!("has {b} rows, {first} has {a}")))
    }
}

fn unproject(camera: &Camera, pixels: &[Vector2<f64>]) -> PyResult<Vec<Vector2<f64>>> {
    pixels
        .iter()
        .enumerate()
        .map(|(index, p)| {
            camera.cam_from_img(p).ok_or(GeometryError::Unprojectable {
                index,
                x: p.x,
                y: p.y,
            })
        })
        .collect::<Result<Vec<_>, _>>()
        .py()
}

// ----------------------------------------------------------------------------------------------------
// The estimators.

/// The fundamental matrix of pixel matches `points1[i] <-> points2[i]` ((N, 2) each, pixels) by MSAC
/// with local optimisation, with `x2ᵀ F x1 = 0`. An inlier has a Sampson error of at most
/// `max_error_px`. `method`: "8pt" (8 matches per sample, the default) or "7pt".
///
/// Returns a dict: `F` ((3, 3), unit Frobenius norm; None when no model was found), `success`,
/// `inlier_mask` ((N,) bool), `num_inliers`, `inlier_ratio`, `num_trials`, `num_lo_improvements`, `score`
/// (the MSAC score in px², lower is better). The same inputs and seed give the same result.
#[pyfunction]
#[pyo3(signature = (points1, points2, *, max_error_px=4.0, confidence=0.9999, min_trials=0, max_trials=10_000, seed=0, method="8pt"))]
#[allow(clippy::too_many_arguments)]
fn estimate_fundamental<'py>(
    py: Python<'py>,
    points1: &Bound<'py, PyAny>,
    points2: &Bound<'py, PyAny>,
    max_error_px: f64,
    confidence: f64,
    min_trials: usize,
    max_trials: usize,
    seed: u64,
    method: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let x1 = xy_rows(points1, "points1")?;
    let x2 = xy_rows(points2, "points2")?;
    same_length(x1.len(), x2.len(), "points2", "points1")?;
    let method = match method {
        "8pt" | "8" | "eight_point" => FundamentalMethod::EightPoint,
        "7pt" | "7" | "seven_point" => FundamentalMethod::SevenPoint,
        other => {
            return Err(value_error(
                "method",
                format!("{other:?}: expected \"8pt\" or \"7pt\""),
            ));
        }
    };
    let options = ransac_options(max_error_px, confidence, min_trials, max_trials, seed);
    let estimator = FundamentalEstimator::new(&x1, &x2, method);
    let report = run_ransac(py, options, &estimator)?;
    let model = report
        .model
        .as_ref()
        .map(|f| matrix3_array(py, f))
        .transpose()?;
    report_dict(py, &report, "F", model)
}

/// The homography `x2 ~ H x1` of pixel matches ((N, 2) each) by MSAC with local optimisation and a final
/// refinement. An inlier has a symmetric transfer error (the mean of the two directions) of at most
/// `max_error_px`.
///
/// Returns a dict: `H` ((3, 3), unit Frobenius norm; None when no model was found), `success`,
/// `inlier_mask`, `num_inliers`, `inlier_ratio`, `num_trials`, `num_lo_improvements`, `score`.
#[pyfunction]
#[pyo3(signature = (points1, points2, *, max_error_px=4.0, confidence=0.9999, min_trials=0, max_trials=10_000, seed=0))]
#[allow(clippy::too_many_arguments)]
fn estimate_homography<'py>(
    py: Python<'py>,
    points1: &Bound<'py, PyAny>,
    points2: &Bound<'py, PyAny>,
    max_error_px: f64,
    confidence: f64,
    min_trials: usize,
    max_trials: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let x1 = xy_rows(points1, "points1")?;
    let x2 = xy_rows(points2, "points2")?;
    same_length(x1.len(), x2.len(), "points2", "points1")?;
    let options = ransac_options(max_error_px, confidence, min_trials, max_trials, seed);
    let estimator = HomographyEstimator::new(&x1, &x2);
    let report = run_ransac(py, options, &estimator)?;
    let model = report
        .model
        .as_ref()
        .map(|h| matrix3_array(py, &h.h))
        .transpose()?;
    report_dict(py, &report, "H", model)
}

/// The essential matrix of pixel matches ((N, 2) each) seen by calibrated cameras, by MSAC over the
/// 5-point solver, and the relative pose it implies (the cheirality test on the inliers).
///
/// `camera1`, `camera2` (the second defaults to the first): a 3x3 intrinsic matrix K, a tuple
/// `(model, width, height, params)` with a COLMAP model name, a dict with those keys, or any object with
/// `.model`, `.width`, `.height` and `.params` (`cairn.Camera`, `pycolmap.Camera`); distortion is removed
/// through the camera model. The threshold is the Sampson error in normalised coordinates times the mean
/// focal length of the two cameras, in pixels.
///
/// Returns a dict: `E` ((3, 3), in normalised coordinates, `x2ᵀ E x1 = 0`; None when no model was found),
/// `cam2_from_cam1` (a dict with `rotation` (4,) wxyz, `rotation_matrix` (3, 3), `translation` (3,) of unit
/// length; None when no pose puts a point in front of both cameras), `num_in_front`, `success`,
/// `inlier_mask`, `num_inliers`, `inlier_ratio`, `num_trials`, `num_lo_improvements`, `score`.
#[pyfunction]
#[pyo3(signature = (points1, points2, camera1, camera2=None, *, max_error_px=4.0, confidence=0.9999, min_trials=0, max_trials=10_000, seed=0))]
#[allow(clippy::too_many_arguments)]
fn estimate_essential<'py>(
    py: Python<'py>,
    points1: &Bound<'py, PyAny>,
    points2: &Bound<'py, PyAny>,
    camera1: &Bound<'py, PyAny>,
    camera2: Option<&Bound<'py, PyAny>>,
    max_error_px: f64,
    confidence: f64,
    min_trials: usize,
    max_trials: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let x1 = xy_rows(points1, "points1")?;
    let x2 = xy_rows(points2, "points2")?;
    same_length(x1.len(), x2.len(), "points2", "points1")?;
    let cam1 = camera_arg(camera1, "camera1")?;
    let cam2 = match camera2 {
        Some(c) => camera_arg(c, "camera2")?,
        None => cam1.clone(),
    };
    let x1n = unproject(&cam1, &x1)?;
    let x2n = unproject(&cam2, &x2)?;
    let px_per_unit = 0.5 * (cam1.mean_focal_px() + cam2.mean_focal_px());
    let options = ransac_options(max_error_px, confidence, min_trials, max_trials, seed);
    let estimator = EssentialEstimator::new(&x1n, &x2n, px_per_unit);
    let report = run_ransac(py, options, &estimator)?;
    let pose = report.model.as_ref().and_then(|e| {
        let (in1, in2): (Vec<_>, Vec<_>) = report
            .inlier_indices()
            .into_iter()
            .map(|i| (x1n[i], x2n[i]))
            .unzip();
        relative_pose_from_essential(e, &in1, &in2)
    });
    let model = report
        .model
        .as_ref()
        .map(|e| matrix3_array(py, e))
        .transpose()?;
    let d = report_dict(py, &report, "E", model)?;
    match pose {
        Some(p) => {
            d.set_item("cam2_from_cam1", pose_dict(py, &p.cam2_from_cam1)?)?;
            d.set_item("num_in_front", p.num_in_front)?;
        }
        None => {
            d.set_item("cam2_from_cam1", py.None())?;
            d.set_item("num_in_front", 0)?;
        }
    }
    Ok(d)
}

/// The pose `cam_from_world` of a camera from 2D-3D correspondences (`points2D` (N, 2) pixels observing
/// `points3D` (N, 3) world points) by MSAC over P3P (Lambda Twist) with local optimisation (DLT re-fits,
/// Levenberg-Marquardt), as the mapper registers an image. `camera` takes the forms of
/// `estimate_essential`. An inlier has a reprojection error of at most `max_error_px` (measured in
/// normalised coordinates times the mean focal length). With `refine`, the pose is refined once more on
/// the inliers (least squares on the reprojection error) and the inliers are recomputed under it.
///
/// Returns a dict: `cam_from_world` (a dict with `rotation` (4,) wxyz, `rotation_matrix` (3, 3) and
/// `translation` (3,); None when no pose was found), `success`, `inlier_mask`, `num_inliers`,
/// `inlier_ratio`, `num_trials`, `num_lo_improvements`, `score` (of the RANSAC model).
#[pyfunction]
#[pyo3(signature = (points2D, points3D, camera, *, max_error_px=4.0, confidence=0.9999, min_trials=0, max_trials=10_000, seed=0, refine=true))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn estimate_absolute_pose<'py>(
    py: Python<'py>,
    points2D: &Bound<'py, PyAny>,
    points3D: &Bound<'py, PyAny>,
    camera: &Bound<'py, PyAny>,
    max_error_px: f64,
    confidence: f64,
    min_trials: usize,
    max_trials: usize,
    seed: u64,
    refine: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let pixels = xy_rows(points2D, "points2D")?;
    let xyz = xyz_rows(points3D, "points3D")?;
    same_length(pixels.len(), xyz.len(), "points3D", "points2D")?;
    let cam = camera_arg(camera, "camera")?;
    let xn = unproject(&cam, &pixels)?;
    let focal_px = cam.mean_focal_px();
    let options = ransac_options(max_error_px, confidence, min_trials, max_trials, seed);
    let estimator = AbsolutePoseEstimator::new(&xn, &xyz, focal_px);
    let mut report = run_ransac(py, options, &estimator)?;
    if refine && let Some(pose) = report.model {
        let inliers = report.inlier_indices();
        let refined = py.detach(|| {
            refine_pose(
                &xn,
                &xyz,
                Some(&inliers),
                &pose,
                focal_px,
                &PoseRefineOptions::default(),
            )
        });
        if let Some(r) = refined {
            let max_sq = max_error_px * max_error_px;
            report.inlier_mask = (0..xn.len())
                .map(|i| {
                    reprojection_error_sq(&r.cam_from_world, &xyz[i], &xn[i], focal_px) <= max_sq
                })
                .collect();
            report.num_inliers = report.inlier_mask.iter().filter(|b| **b).count();
            report.model = Some(r.cam_from_world);
        }
    }
    let model = report
        .model
        .as_ref()
        .map(|p| pose_dict(py, p).map(Bound::into_any))
        .transpose()?;
    report_dict(py, &report, "cam_from_world", model)
}

/// Triangulates N points, each seen in the same V >= 2 views, by the linear DLT (least squares over all
/// views), then (with `refine`) by Gauss-Newton on the reprojection error.
///
/// `cams_from_world`: a sequence of V poses (a (3, 4) `[R | t]` matrix, a `(rotation, translation)` tuple,
/// a dict with `rotation`/`rotation_matrix` and `translation`, or an object with `.matrix()`), or a
/// (V, 3, 4) array. `points2D`: a (V, N, 2) array, or a sequence of V (N, 2) arrays: pixels when `cameras`
/// is given (one camera for all views, or a sequence of V; any form `estimate_essential` accepts),
/// normalised image coordinates when it is None.
///
/// Returns a dict: `points3D` ((N, 3) world points, NaN where none could be triangulated) and `valid`
/// ((N,) bool: triangulated, finite and in front of every view).
#[pyfunction]
#[pyo3(signature = (cams_from_world, points2D, cameras=None, *, refine=true))]
#[allow(non_snake_case)]
fn triangulate<'py>(
    py: Python<'py>,
    cams_from_world: &Bound<'py, PyAny>,
    points2D: &Bound<'py, PyAny>,
    cameras: Option<&Bound<'py, PyAny>>,
    refine: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let poses: Vec<Matrix3x4<f64>> = if let Ok((shape, d)) = f64_array(
        cams_from_world,
        "cams_from_world",
        &[None, Some(3), Some(4)],
    ) {
        (0..shape[0])
            .map(|v| {
                let m = PyArray1::from_slice(py, &d[v * 12..(v + 1) * 12]).reshape([3, 4])?;
                Ok(pose_arg(&m.into_any(), &format!("cams_from_world[{v}]"))?.matrix())
            })
            .collect::<PyResult<_>>()?
    } else {
        cams_from_world
            .try_iter()
            .map_err(|_| value_error("cams_from_world", "expected a sequence of poses"))?
            .enumerate()
            .map(|(v, p)| Ok(pose_arg(&p?, &format!("cams_from_world[{v}]"))?.matrix()))
            .collect::<PyResult<_>>()?
    };
    let num_views = poses.len();
    if num_views < 2 {
        return Err(value_error(
            "cams_from_world",
            format!("at least 2 views are needed, got {num_views}"),
        ));
    }
    let (shape, d) = f64_array(points2D, "points2D", &[Some(num_views), None, Some(2)])?;
    let n = shape[1];
    let mut obs: Vec<Vec<Vector2<f64>>> = (0..num_views)
        .map(|v| {
            d[v * n * 2..(v + 1) * n * 2]
                .chunks_exact(2)
                .map(|c| Vector2::new(c[0], c[1]))
                .collect()
        })
        .collect();
    if let Some(cams) = cameras {
        let one = camera_arg(cams, "cameras");
        let per_view: Vec<Camera> = match one {
            Ok(c) => vec![c; num_views],
            Err(_) => {
                let list: Vec<Camera> = cams
                    .try_iter()
                    .map_err(|_| {
                        value_error("cameras", "expected a camera or a sequence of cameras")
                    })?
                    .enumerate()
                    .map(|(v, c)| camera_arg(&c?, &format!("cameras[{v}]")))
                    .collect::<PyResult<_>>()?;
                if list.len() != num_views {
                    return Err(value_error(
                        "cameras",
                        format!("{} cameras for {num_views} views", list.len()),
                    ));
                }
                list
            }
        };
        for (v, (cam, pts)) in per_view.iter().zip(obs.iter_mut()).enumerate() {
            *pts = unproject(cam, pts).map_err(|e| value_error(&format!("points2D[{v}]"), e))?;
        }
    }
    let (points, valid) = py.detach(|| {
        let mut points = Vec::with_capacity(n * 3);
        let mut valid = Vec::with_capacity(n);
        let mut rays = Vec::with_capacity(num_views);
        for i in 0..n {
            rays.clear();
            rays.extend(obs.iter().map(|o| o[i]));
            let x = triangulate_dlt(&poses, &rays).map(|x0| {
                if refine {
                    triangulate_nonlinear(&poses, &rays, &x0, 10).unwrap_or(x0)
                } else {
                    x0
                }
            });
            match x {
                Some(x) => {
                    let in_front = poses.iter().all(|p| cairn_geometry::depth(p, &x) > 0.0);
                    points.extend_from_slice(x.as_slice());
                    valid.push(in_front);
                }
                None => {
                    points.extend_from_slice(&[f64::NAN; 3]);
                    valid.push(false);
                }
            }
        }
        (points, valid)
    });
    let out = PyDict::new(py);
    out.set_item("points3D", PyArray1::from_vec(py, points).reshape([n, 3])?)?;
    out.set_item("valid", PyArray1::from_vec(py, valid))?;
    Ok(out)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(estimate_fundamental, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_essential, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_homography, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_absolute_pose, m)?)?;
    m.add_function(wrap_pyfunction!(triangulate, m)?)?;
    Ok(())
}
