//! The model classes: `Reconstruction`, `Camera`, `Image`, `Point3D`, `Rigid3`, `Rotation3`.
//!
//! `Reconstruction` owns a `cairn_scene::Reconstruction`. `Image`, `Point3D` and a model's `Camera` are
//! handles (the model and an id): reading one reads the model, setting a pose, a position or camera
//! parameters changes the model, as in pycolmap. `Rigid3`, `Rotation3` and a free `Camera` are values.
//!
//! The bulk arrays `points_xyz()`, `points_color()` and `points_error()` are NumPy views over the model's
//! own memory (no copy; writing to them changes the model) exported through the buffer protocol. While a
//! view lives, the model refuses to add or delete points (which could move that memory) with a
//! `BufferError`, as `bytearray` does.

use std::os::raw::{c_int, c_void};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Point3DId, Rigid3};
use cairn_io::colmap::{ModelFormat, read_binary, read_model, read_text, write_model};
use cairn_scene::{Image, ModelStats, Point2D, Reconstruction, TrackElement};
use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyBufferError, PyKeyError, PyValueError};
use pyo3::ffi;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::errors::{ResultExt, value_error};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRotation3>()?;
    m.add_class::<PyRigid3>()?;
    m.add_class::<PyCamera>()?;
    m.add_class::<PyImage>()?;
    m.add_class::<PyPoint3D>()?;
    m.add_class::<PyReconstruction>()?;
    m.add_class::<ModelArray>()?;
    m.add_class::<ModelMap>()?;
    m.add_function(wrap_pyfunction!(bundle_adjust, m)?)?;
    Ok(())
}

// ---- arrays in and out ----

/// `obj` as a C-contiguous float64 NumPy array (lists, tuples and other dtypes are converted).
pub fn f64_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", "float64")?;
    let array = np
        .call_method("ascontiguousarray", (obj,), Some(&kwargs))
        .map_err(|e| value_error(name, format!("not an array of numbers ({e})")))?;
    array
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|e| value_error(name, e.to_string()))
}

/// `obj` as rows of `D` numbers: shape (N, D), or (D,) for one row (then `single` is true).
pub fn rows<const D: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<[f64; D]>, bool)> {
    let array = f64_array(obj, name)?;
    let shape = array.shape().to_vec();
    let single = shape == [D];
    if !(single || (shape.len() == 2 && shape[1] == D)) {
        return Err(value_error(
            name,
            format!("expected shape (N, {D}) or ({D},), got {shape:?}"),
        ));
    }
    let readonly = array.readonly();
    let flat = readonly.as_slice()?;
    let out = flat
        .chunks_exact(D)
        .map(|c| {
            let mut row = [0.0; D];
            row.copy_from_slice(c);
            row
        })
        .collect();
    Ok((out, single))
}

/// Rows of `D` numbers as an (N, D) array, or as a (D,) array when the input was one row.
pub fn rows_out<'py, const D: usize>(
    py: Python<'py>,
    rows: Vec<[f64; D]>,
    single: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let n = rows.len();
    let flat: Vec<f64> = rows.into_iter().flatten().collect();
    let array = flat.into_pyarray(py);
    if single {
        Ok(array.into_any())
    } else {
        Ok(array.reshape([n, D])?.into_any())
    }
}

fn matrix3_out<'py>(py: Python<'py>, m: &Matrix3<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let flat: Vec<f64> = (0..3)
        .flat_map(|r| (0..3).map(move |c| m[(r, c)]))
        .collect();
    flat.into_pyarray(py).reshape([3, 3])
}

fn vector3_out<'py>(py: Python<'py>, v: &Vector3<f64>) -> Bound<'py, PyArray1<f64>> {
    vec![v.x, v.y, v.z].into_pyarray(py)
}

fn matrix3_in(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix3<f64>> {
    let (rows, single) = rows::<3>(obj, name)?;
    if single || rows.len() != 3 {
        return Err(value_error(name, "expected a 3x3 matrix"));
    }
    Ok(Matrix3::from_fn(|r, c| rows[r][c]))
}

fn vector3_in(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vector3<f64>> {
    let (rows, single) = rows::<3>(obj, name)?;
    if !single {
        return Err(value_error(name, "expected 3 numbers"));
    }
    let v = Vector3::from(rows[0]);
    if !v.iter().all(|x| x.is_finite()) {
        return Err(value_error(name, format!("not finite: {:?}", rows[0])));
    }
    Ok(v)
}

// ---- Rotation3 and Rigid3 ----

/// A 3-D rotation, a unit quaternion stored (w, x, y, z).
///
/// `Rotation3([w, x, y, z])`, `Rotation3(matrix=R)` or `Rotation3()` (identity); `R * points` rotates
/// (N, 3) or (3,) points, `R1 * R2` composes.
#[pyclass(name = "Rotation3", module = "cairn", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyRotation3 {
    pub q: UnitQuaternion<f64>,
}

#[pymethods]
impl PyRotation3 {
    #[new]
    #[pyo3(signature = (quat_wxyz=None, *, matrix=None))]
    fn new(quat_wxyz: Option<[f64; 4]>, matrix: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        match (quat_wxyz, matrix) {
            (Some(_), Some(_)) => Err(PyValueError::new_err(
                "give either quat_wxyz or matrix, not both",
            )),
            (Some(q), None) => Ok(Self {
                q: cairn_core::rotation::quat_from_wxyz(q).py()?,
            }),
            (None, Some(m)) => {
                let m = matrix3_in(m, "matrix")?;
                let det = m.determinant();
                let orthogonality = (m.transpose() * m - Matrix3::identity()).norm();
                if !(orthogonality < 1e-6 && det > 0.0) {
                    return Err(value_error(
                        "matrix",
                        format!("not a rotation (|RᵀR − I| = {orthogonality:.2e}, det = {det:.6})"),
                    ));
                }
                Ok(Self {
                    q: cairn_core::rotation::quat_from_matrix(&m),
                })
            }
            (None, None) => Ok(Self {
                q: UnitQuaternion::identity(),
            }),
        }
    }

    /// The rotation of `angle_axis` (radians times the unit axis).
    #[staticmethod]
    fn from_angle_axis(angle_axis: &Bound<'_, PyAny>) -> PyResult<Self> {
        Ok(Self {
            q: cairn_core::rotation::quat_from_angle_axis(&vector3_in(angle_axis, "angle_axis")?),
        })
    }

    /// The quaternion (w, x, y, z), w ≥ 0 not enforced.
    #[getter]
    fn quat_wxyz<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        cairn_core::rotation::quat_to_wxyz(&self.q)
            .to_vec()
            .into_pyarray(py)
    }

    /// The 3x3 rotation matrix.
    fn matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix3_out(py, &cairn_core::rotation::matrix_from_quat(&self.q))
    }

    /// The angle-axis vector (radians times the unit axis).
    fn angle_axis<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector3_out(py, &cairn_core::rotation::angle_axis_from_quat(&self.q))
    }

    /// The angle between this rotation and `other`, in degrees.
    fn angle_to_deg(&self, other: &PyRotation3) -> f64 {
        cairn_core::rotation::angle_between_deg(&self.q, &other.q)
    }

    fn inverse(&self) -> Self {
        Self {
            q: self.q.inverse(),
        }
    }

    fn __mul__<'py>(&self, other: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let py = other.py();
        if let Ok(r) = other.cast::<PyRotation3>() {
            let q = self.q * r.get().q;
            return Ok(Bound::new(py, Self { q })?.into_any());
        }
        let (points, single) = rows::<3>(other, "points")?;
        let out = points
            .iter()
            .map(|p| (self.q * Vector3::from(*p)).into())
            .collect();
        rows_out(py, out, single)
    }

    fn __repr__(&self) -> String {
        let [w, x, y, z] = cairn_core::rotation::quat_to_wxyz(&self.q);
        format!("Rotation3(quat_wxyz=[{w:.6}, {x:.6}, {y:.6}, {z:.6}])")
    }
}

/// A rigid transform `b_from_a`: `x_b = rotation * x_a + translation`.
///
/// `Rigid3(rotation, translation)` with a `Rotation3`, a (w, x, y, z) quaternion or a 3x3 matrix;
/// `T * points` maps (N, 3) or (3,) points, `T1 * T2` composes, `T.inverse()` inverts.
#[pyclass(name = "Rigid3", module = "cairn", from_py_object)]
#[derive(Clone)]
pub struct PyRigid3 {
    pub inner: Rigid3,
}

/// A rotation from a `Rotation3`, a (w, x, y, z) quaternion or a 3x3 rotation matrix.
pub fn rotation_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<UnitQuaternion<f64>> {
    if let Ok(r) = obj.cast::<PyRotation3>() {
        return Ok(r.get().q);
    }
    let array = f64_array(obj, name)?;
    match array.shape() {
        [4] => {
            let v = array.readonly();
            let s = v.as_slice()?;
            cairn_core::rotation::quat_from_wxyz([s[0], s[1], s[2], s[3]]).py()
        }
        [3, 3] => Ok(PyRotation3::new(None, Some(obj))?.q),
        shape => Err(value_error(
            name,
            format!(
                "expected a Rotation3, a (w, x, y, z) quaternion or a 3x3 matrix, got shape {shape:?}"
            ),
        )),
    }
}

#[pymethods]
impl PyRigid3 {
    #[new]
    #[pyo3(signature = (rotation=None, translation=None))]
    fn new(
        rotation: Option<&Bound<'_, PyAny>>,
        translation: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let rotation = rotation
            .map(|r| rotation_arg(r, "rotation"))
            .transpose()?
            .unwrap_or_else(UnitQuaternion::identity);
        let translation = translation
            .map(|t| vector3_in(t, "translation"))
            .transpose()?
            .unwrap_or_else(Vector3::zeros);
        Ok(Self {
            inner: Rigid3::new(rotation, translation),
        })
    }

    /// The transform from a 3x4 matrix `[R | t]`.
    #[staticmethod]
    fn from_matrix(matrix: &Bound<'_, PyAny>) -> PyResult<Self> {
        let (rows, single) = rows::<4>(matrix, "matrix")?;
        if single || rows.len() != 3 {
            return Err(value_error("matrix", "expected a 3x4 matrix [R | t]"));
        }
        let r = Matrix3::from_fn(|i, j| rows[i][j]);
        let rotation = PyRotation3::new(None, Some(&matrix3_out(matrix.py(), &r)?.into_any()))?;
        Ok(Self {
            inner: Rigid3::new(rotation.q, Vector3::new(rows[0][3], rows[1][3], rows[2][3])),
        })
    }

    #[getter]
    fn rotation(&self) -> PyRotation3 {
        PyRotation3 {
            q: self.inner.rotation,
        }
    }
    #[setter]
    fn set_rotation(&mut self, rotation: &Bound<'_, PyAny>) -> PyResult<()> {
        self.inner.rotation = rotation_arg(rotation, "rotation")?;
        Ok(())
    }
    #[getter]
    fn translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector3_out(py, &self.inner.translation)
    }
    #[setter]
    fn set_translation(&mut self, translation: &Bound<'_, PyAny>) -> PyResult<()> {
        self.inner.translation = vector3_in(translation, "translation")?;
        Ok(())
    }

    /// The 3x4 matrix `[R | t]`.
    fn matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = self.inner.matrix();
        let flat: Vec<f64> = (0..3)
            .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
            .collect();
        flat.into_pyarray(py).reshape([3, 4])
    }

    fn inverse(&self) -> Self {
        Self {
            inner: self.inner.inverse(),
        }
    }

    fn __mul__<'py>(&self, other: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let py = other.py();
        if let Ok(t) = other.cast::<PyRigid3>() {
            let b = t.borrow().inner;
            let a = &self.inner;
            let inner = Rigid3::new(
                a.rotation * b.rotation,
                a.rotation * b.translation + a.translation,
            );
            return Ok(Bound::new(py, Self { inner })?.into_any());
        }
        let (points, single) = rows::<3>(other, "points")?;
        let out = points
            .iter()
            .map(|p| self.inner.apply(&Vector3::from(*p)).into())
            .collect();
        rows_out(py, out, single)
    }

    fn __repr__(&self) -> String {
        let [w, x, y, z] = cairn_core::rotation::quat_to_wxyz(&self.inner.rotation);
        let t = &self.inner.translation;
        format!(
            "Rigid3(rotation=[{w:.6}, {x:.6}, {y:.6}, {z:.6}], translation=[{:.6}, {:.6}, {:.6}])",
            t.x, t.y, t.z
        )
    }
}

// ---- Camera ----

/// Where a camera's data lives: its own, or in a model (a handle, whose changes are the model's).
enum CameraSource {
    Own(Camera),
    In(Py<PyReconstruction>, CameraId),
}

/// A camera in COLMAP's models and parameter order.
///
/// `Camera(model, width, height, params, camera_id=1)`, e.g. `Camera("PINHOLE", 640, 480, [fx, fy, cx,
/// cy])`. A camera taken from `Reconstruction.cameras` is the model's: setting `params` changes it.
#[pyclass(name = "Camera", module = "cairn")]
pub struct PyCamera {
    source: CameraSource,
}

impl PyCamera {
    /// The camera's data (a copy for a handle).
    pub fn camera(&self, py: Python<'_>) -> PyResult<Camera> {
        match &self.source {
            CameraSource::Own(c) => Ok(c.clone()),
            CameraSource::In(owner, id) => {
                owner.borrow(py).inner.camera(*id).cloned().ok_or_else(|| {
                    PyKeyError::new_err(format!("camera {id} is no longer in the model"))
                })
            }
        }
    }
    pub fn from_camera(camera: Camera) -> Self {
        Self {
            source: CameraSource::Own(camera),
        }
    }
}

#[pymethods]
impl PyCamera {
    #[new]
    #[pyo3(signature = (model, width, height, params, camera_id=1))]
    fn new(
        model: &str,
        width: u64,
        height: u64,
        params: Vec<f64>,
        camera_id: u32,
    ) -> PyResult<Self> {
        let model = CameraModel::from_name(model).map_err(|e| value_error("model", e))?;
        let camera = Camera::new(CameraId(camera_id), model, width, height, params).py()?;
        Ok(Self::from_camera(camera))
    }

    /// A camera with COLMAP's default parameters for `model`: the focal length given, the principal
    /// point at the centre, no distortion.
    #[staticmethod]
    #[pyo3(signature = (model, focal_length, width, height, camera_id=1))]
    fn create(
        model: &str,
        focal_length: f64,
        width: u64,
        height: u64,
        camera_id: u32,
    ) -> PyResult<Self> {
        let m = CameraModel::from_name(model).map_err(|e| value_error("model", e))?;
        if !(focal_length.is_finite() && focal_length > 0.0) {
            return Err(value_error(
                "focal_length",
                format!("must be positive, got {focal_length}"),
            ));
        }
        let params = m.default_params(focal_length, width, height);
        Self::new(model, width, height, params, camera_id)
    }

    #[getter]
    fn camera_id(&self, py: Python<'_>) -> PyResult<u32> {
        Ok(self.camera(py)?.id.0)
    }
    /// The model's COLMAP name ("PINHOLE", "SIMPLE_RADIAL", ...).
    #[getter]
    fn model(&self, py: Python<'_>) -> PyResult<&'static str> {
        Ok(self.camera(py)?.model.name())
    }
    /// The model's COLMAP id.
    #[getter]
    fn model_id(&self, py: Python<'_>) -> PyResult<i32> {
        Ok(self.camera(py)?.model.colmap_id())
    }
    #[getter]
    fn width(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.camera(py)?.width)
    }
    #[getter]
    fn height(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.camera(py)?.height)
    }
    /// The parameters in COLMAP's order (a copy; assign to change them).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.camera(py)?.params.into_pyarray(py))
    }
    #[setter]
    fn set_params(&mut self, py: Python<'_>, params: Vec<f64>) -> PyResult<()> {
        let camera = self.camera(py)?;
        camera
            .model
            .validate_params(&params)
            .map_err(|e| value_error("params", e))?;
        match &mut self.source {
            CameraSource::Own(c) => c.params = params,
            CameraSource::In(owner, id) => {
                let mut rec = owner.borrow_mut(py);
                if let Some(p) = rec.inner.camera_params_mut(*id) {
                    *p = params;
                }
            }
        }
        Ok(())
    }
    /// The parameters' names, comma-separated ("f, cx, cy, k").
    #[getter]
    fn params_info(&self, py: Python<'_>) -> PyResult<&'static str> {
        Ok(self.camera(py)?.model.param_names())
    }
    /// The focal length in pixels (the mean of fx and fy for two-focal models).
    #[getter]
    fn focal_length(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.camera(py)?.mean_focal_px())
    }
    /// The principal point (cx, cy) in pixels.
    #[getter]
    fn principal_point<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let pp = self.camera(py)?.principal_point();
        Ok(vec![pp.x, pp.y].into_pyarray(py))
    }
    /// The 3x3 matrix K of the focal lengths and the principal point (distortion left out).
    fn calibration_matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let c = self.camera(py)?;
        let f = c.model.focal_idxs();
        let (fx, fy) = (c.params[f[0]], c.params[*f.last().unwrap_or(&f[0])]);
        let pp = c.principal_point();
        matrix3_out(
            py,
            &Matrix3::new(fx, 0.0, pp.x, 0.0, fy, pp.y, 0.0, 0.0, 1.0),
        )
    }
    /// Pixels of points in the camera frame: (N, 3) points or (N, 2) normalised coordinates (z = 1).
    /// Rows the model cannot project (behind the camera) are NaN.
    fn img_from_cam<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let c = self.camera(py)?;
        let array = f64_array(points, "points")?;
        let cols = array.shape().last().copied().unwrap_or(0);
        let (points, single) = if cols == 2 {
            let (p, s) = rows::<2>(points, "points")?;
            (p.into_iter().map(|[x, y]| [x, y, 1.0]).collect(), s)
        } else {
            rows::<3>(points, "points")?
        };
        let out = points
            .iter()
            .map(|p| {
                c.img_from_cam(&Vector3::from(*p))
                    .map_or([f64::NAN; 2], |v| [v.x, v.y])
            })
            .collect();
        rows_out(py, out, single)
    }
    /// Normalised camera coordinates (x/z, y/z) of (N, 2) pixels; rows the model cannot undistort are NaN.
    fn cam_from_img<'py>(
        &self,
        py: Python<'py>,
        pixels: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let c = self.camera(py)?;
        let (pixels, single) = rows::<2>(pixels, "pixels")?;
        let out = pixels
            .iter()
            .map(|p| {
                c.cam_from_img(&Vector2::from(*p))
                    .map_or([f64::NAN; 2], |v| [v.x, v.y])
            })
            .collect();
        rows_out(py, out, single)
    }
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let c = self.camera(py)?;
        Ok(format!(
            "Camera(camera_id={}, model={}, width={}, height={}, params={:?})",
            c.id.0,
            c.model.name(),
            c.width,
            c.height,
            c.params
        ))
    }
}

// ---- Image and Point3D handles ----

/// An image of a model: its name, camera, pose and keypoints. A handle: it reads the model, and setting
/// `cam_from_world` changes the model.
#[pyclass(name = "Image", module = "cairn")]
pub struct PyImage {
    owner: Py<PyReconstruction>,
    id: ImageId,
}

impl PyImage {
    fn with<T>(&self, py: Python<'_>, f: impl FnOnce(&Image, &Reconstruction) -> T) -> PyResult<T> {
        let rec = self.owner.borrow(py);
        let image = rec.inner.image(self.id).ok_or_else(|| {
            PyKeyError::new_err(format!("image {} is no longer in the model", self.id))
        })?;
        Ok(f(image, &rec.inner))
    }
}

#[pymethods]
impl PyImage {
    #[getter]
    fn image_id(&self) -> u32 {
        self.id.0
    }
    #[getter]
    fn name(&self, py: Python<'_>) -> PyResult<String> {
        self.with(py, |im, _| im.name.clone())
    }
    #[getter]
    fn camera_id(&self, py: Python<'_>) -> PyResult<u32> {
        self.with(py, |im, _| im.camera_id().0)
    }
    /// The model's camera of this image (a handle).
    #[getter]
    fn camera(&self, py: Python<'_>) -> PyResult<PyCamera> {
        let id = self.with(py, |im, _| im.camera_id())?;
        Ok(PyCamera {
            source: CameraSource::In(self.owner.clone_ref(py), id),
        })
    }
    /// The pose, `x_cam = cam_from_world * x_world` (a copy; assign to change the model).
    #[getter]
    fn cam_from_world(&self, py: Python<'_>) -> PyResult<PyRigid3> {
        self.with(py, |im, _| PyRigid3 {
            inner: im.cam_from_world,
        })
    }
    #[setter]
    fn set_cam_from_world(&self, py: Python<'_>, pose: PyRigid3) -> PyResult<()> {
        if !pose.inner.is_finite() {
            return Err(value_error("cam_from_world", "not finite"));
        }
        self.owner
            .borrow_mut(py)
            .inner
            .set_pose(self.id, pose.inner)
            .ok_or_else(|| {
                PyKeyError::new_err(format!("image {} is no longer in the model", self.id))
            })
    }
    /// Whether the image is registered (has a pose in the model). Same as `has_pose`.
    #[getter]
    fn registered(&self, py: Python<'_>) -> PyResult<bool> {
        self.with(py, |im, _| im.is_registered())
    }
    #[getter]
    fn has_pose(&self, py: Python<'_>) -> PyResult<bool> {
        self.registered(py)
    }
    /// The keypoints' pixel coordinates, (N, 2) (a copy).
    #[getter]
    #[allow(non_snake_case)]
    fn points2D<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let xy = self.with(py, |im, _| {
            im.points2d()
                .iter()
                .map(|p| [p.xy.x, p.xy.y])
                .collect::<Vec<_>>()
        })?;
        rows_out(py, xy, false)
    }
    /// For each keypoint the id of the 3-D point it observes, -1 for none, (N,) int64.
    #[getter]
    #[allow(non_snake_case)]
    fn point3D_ids<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let ids = self.with(py, |im, _| {
            im.points2d()
                .iter()
                .map(|p| p.point3d_id.map_or(-1, |id| id.0 as i64))
                .collect::<Vec<_>>()
        })?;
        Ok(ids.into_pyarray(py))
    }
    #[getter]
    #[allow(non_snake_case)]
    fn num_points2D(&self, py: Python<'_>) -> PyResult<usize> {
        self.with(py, |im, _| im.points2d().len())
    }
    /// How many keypoints observe a 3-D point.
    #[getter]
    #[allow(non_snake_case)]
    fn num_points3D(&self, py: Python<'_>) -> PyResult<usize> {
        self.with(py, |im, _| im.num_points3d())
    }
    /// The camera centre in the world, `-Rᵀ t`.
    fn projection_center<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let c = self.with(py, |im, _| im.cam_from_world.center())?;
        Ok(vector3_out(py, &c))
    }
    /// The direction the camera looks in, in the world (its z axis).
    fn viewing_direction<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let d = self.with(py, |im, _| im.cam_from_world.viewing_direction())?;
        Ok(vector3_out(py, &d))
    }
    /// Pixels of (N, 3) or (3,) world points in this image; NaN rows for points behind the camera.
    fn project<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (points, single) = rows::<3>(points, "points")?;
        let out = self.with(py, |im, rec| {
            let camera = rec.camera(im.camera_id());
            points
                .iter()
                .map(|p| {
                    let in_cam = im.cam_from_world.apply(&Vector3::from(*p));
                    camera
                        .filter(|_| in_cam.z > f64::EPSILON)
                        .and_then(|c| c.img_from_cam(&in_cam))
                        .map_or([f64::NAN; 2], |v| [v.x, v.y])
                })
                .collect::<Vec<_>>()
        })?;
        rows_out(py, out, single)
    }
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        self.with(py, |im, _| {
            format!(
                "Image(image_id={}, name={:?}, camera_id={}, registered={}, num_points2D={}, num_points3D={})",
                self.id.0,
                im.name,
                im.camera_id().0,
                if im.is_registered() { "True" } else { "False" },
                im.points2d().len(),
                im.num_points3d()
            )
        })
    }
}

/// A 3-D point of a model: position, colour, mean reprojection error and track. A handle: setting `xyz`
/// or `color` changes the model.
#[pyclass(name = "Point3D", module = "cairn")]
pub struct PyPoint3D {
    owner: Py<PyReconstruction>,
    id: Point3DId,
}

impl PyPoint3D {
    fn with<T>(&self, py: Python<'_>, f: impl FnOnce(&cairn_scene::Point3D) -> T) -> PyResult<T> {
        let rec = self.owner.borrow(py);
        let point = rec.inner.point3d(self.id).ok_or_else(|| {
            PyKeyError::new_err(format!("point {} is no longer in the model", self.id))
        })?;
        Ok(f(point))
    }
    fn edit(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut Vector3<f64>, &mut [u8; 3], &mut f64),
    ) -> PyResult<()> {
        let mut rec = self.owner.borrow_mut(py);
        let (xyz, color, error) = rec.inner.point3d_attrs_mut(self.id).ok_or_else(|| {
            PyKeyError::new_err(format!("point {} is no longer in the model", self.id))
        })?;
        f(xyz, color, error);
        Ok(())
    }
}

#[pymethods]
impl PyPoint3D {
    #[getter]
    #[allow(non_snake_case)]
    fn point3D_id(&self) -> u64 {
        self.id.0
    }
    #[getter]
    fn xyz<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = self.with(py, |p| p.xyz)?;
        Ok(vector3_out(py, &v))
    }
    #[setter]
    fn set_xyz(&self, py: Python<'_>, xyz: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = vector3_in(xyz, "xyz")?;
        self.edit(py, |p, _, _| *p = v)
    }
    /// RGB, (3,) uint8.
    #[getter]
    fn color<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<u8>>> {
        Ok(self.with(py, |p| p.color.to_vec())?.into_pyarray(py))
    }
    #[setter]
    fn set_color(&self, py: Python<'_>, color: [u8; 3]) -> PyResult<()> {
        self.edit(py, |_, c, _| *c = color)
    }
    /// The mean reprojection error over the track, px (-1 when unknown).
    #[getter]
    fn error(&self, py: Python<'_>) -> PyResult<f64> {
        self.with(py, |p| p.error)
    }
    /// The observations: a list of (image_id, point2D_idx).
    #[getter]
    fn track(&self, py: Python<'_>) -> PyResult<Vec<(u32, u32)>> {
        self.with(py, |p| {
            p.track()
                .iter()
                .map(|el| (el.image_id.0, el.point2d_idx))
                .collect()
        })
    }
    #[getter]
    fn track_length(&self, py: Python<'_>) -> PyResult<usize> {
        self.with(py, |p| p.track().len())
    }
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        self.with(py, |p| {
            format!(
                "Point3D(point3D_id={}, xyz=[{:.6}, {:.6}, {:.6}], color={:?}, error={:.4}, track_length={})",
                self.id.0,
                p.xyz.x,
                p.xyz.y,
                p.xyz.z,
                p.color,
                p.error,
                p.track().len()
            )
        })
    }
}

// ---- Reconstruction ----

/// A model: cameras, images and 3-D points with consistent tracks, read and written in COLMAP's text and
/// binary formats.
///
/// `Reconstruction()` is empty; `Reconstruction(path)` reads the model in the folder `path` (binary
/// first, then text).
#[pyclass(name = "Reconstruction", module = "cairn")]
pub struct PyReconstruction {
    pub inner: Reconstruction,
    /// NumPy views of the points' memory that are alive (see the module's docs); shared with their
    /// exporters, which release them without borrowing the model.
    exports: Arc<AtomicUsize>,
}

impl PyReconstruction {
    pub fn from_model(inner: Reconstruction) -> Self {
        Self {
            inner,
            exports: Arc::new(AtomicUsize::new(0)),
        }
    }

    /// Refuses a change that may move the points' memory while NumPy views of it are alive.
    fn check_no_views(&self, what: &str) -> PyResult<()> {
        let exports = self.exports.load(Ordering::SeqCst);
        if exports > 0 {
            return Err(PyBufferError::new_err(format!(
                "cannot {what}: {exports} NumPy view(s) of this model's points are alive (delete them first)"
            )));
        }
        Ok(())
    }

    /// Replaces the model with `other`. When only the points' positions, colours and errors differ (a
    /// bundle adjustment), they are copied in place, so that live views see the new values.
    pub fn replace(&mut self, other: Reconstruction, what: &str) -> PyResult<()> {
        if self.exports.load(Ordering::SeqCst) == 0 {
            self.inner = other;
            return Ok(());
        }
        let same_points = self.inner.num_points3d() == other.num_points3d()
            && self
                .inner
                .points3d()
                .zip(other.points3d())
                .all(|((a, _), (b, _))| a == b);
        if !same_points {
            return self.check_no_views(what);
        }
        for (id, p) in other.points3d() {
            if let Some((xyz, color, error)) = self.inner.point3d_attrs_mut(id) {
                *xyz = p.xyz;
                *color = p.color;
                *error = p.error;
            }
        }
        for image in other.images() {
            self.inner.set_pose(image.id(), image.cam_from_world);
        }
        for camera in other.cameras() {
            if let Some(params) = self.inner.camera_params_mut(camera.id) {
                params.clone_from(&camera.params);
            }
        }
        Ok(())
    }
}

#[pymethods]
impl PyReconstruction {
    #[new]
    #[pyo3(signature = (path=None))]
    fn new(py: Python<'_>, path: Option<PathBuf>) -> PyResult<Self> {
        let inner = match path {
            Some(p) => py.detach(|| read_model(&p)).py()?,
            None => Reconstruction::new(),
        };
        Ok(Self::from_model(inner))
    }

    /// Reads the model in the folder `path` (binary first, then text), replacing this one.
    fn read(&mut self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.check_no_views("read a model")?;
        self.inner = py.detach(|| read_model(&path)).py()?;
        Ok(())
    }
    fn read_text(&mut self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.check_no_views("read a model")?;
        self.inner = py.detach(|| read_text(&path)).py()?;
        Ok(())
    }
    fn read_binary(&mut self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.check_no_views("read a model")?;
        self.inner = py.detach(|| read_binary(&path)).py()?;
        Ok(())
    }
    /// Writes the model into the folder `path` (created if missing), binary unless `text`; each file is
    /// written to a temporary file renamed into place.
    #[pyo3(signature = (path, text=false))]
    fn write(&self, py: Python<'_>, path: PathBuf, text: bool) -> PyResult<()> {
        let format = if text {
            ModelFormat::Text
        } else {
            ModelFormat::Binary
        };
        let rec = &self.inner;
        py.detach(|| write_model(rec, &path, format)).py()
    }
    fn write_text(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.write(py, path, true)
    }
    fn write_binary(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.write(py, path, false)
    }
    /// Writes the points as a coloured PLY cloud.
    fn export_ply(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let cloud = cairn_io::ply::PointCloud::from_reconstruction(&self.inner);
        py.detach(|| cairn_io::ply::write_ply(&path, &cloud, Default::default()))
            .py()
    }

    /// The cameras by id: a live, read-only mapping of handles into this model.
    #[getter]
    fn cameras(slf: &Bound<'_, Self>) -> ModelMap {
        ModelMap::new(slf, Part::Cameras)
    }
    /// The images by id: a live, read-only mapping of handles into this model.
    #[getter]
    fn images(slf: &Bound<'_, Self>) -> ModelMap {
        ModelMap::new(slf, Part::Images)
    }
    /// The 3-D points by id: a live, read-only mapping of handles into this model. For many points the
    /// arrays (`points_xyz()`, ...) are much faster.
    #[getter]
    #[allow(non_snake_case)]
    fn points3D(slf: &Bound<'_, Self>) -> ModelMap {
        ModelMap::new(slf, Part::Points)
    }
    /// The image called `name`, or None.
    fn find_image_with_name(slf: &Bound<'_, Self>, name: &str) -> Option<PyImage> {
        let id = slf
            .borrow()
            .inner
            .images()
            .find(|im| im.name == name)
            .map(|im| im.id())?;
        Some(PyImage {
            owner: slf.clone().unbind(),
            id,
        })
    }
    /// The ids of the registered images.
    fn reg_image_ids(&self) -> Vec<u32> {
        self.inner.registered_images().map(|im| im.id().0).collect()
    }

    fn num_cameras(&self) -> usize {
        self.inner.num_cameras()
    }
    fn num_images(&self) -> usize {
        self.inner.num_images()
    }
    fn num_reg_images(&self) -> usize {
        self.inner.num_reg_images()
    }
    #[allow(non_snake_case)]
    fn num_points3D(&self) -> usize {
        self.inner.num_points3d()
    }
    fn num_observations(&self) -> usize {
        self.inner.num_observations()
    }
    fn compute_mean_track_length(&self) -> f64 {
        ModelStats::of(&self.inner).mean_track_length
    }
    fn compute_mean_observations_per_reg_image(&self) -> f64 {
        ModelStats::of(&self.inner).mean_observations_per_image
    }
    /// The mean of the points' stored errors, px, as COLMAP computes it (`update_reprojection_errors()`
    /// recomputes them first).
    fn compute_mean_reprojection_error(&self) -> f64 {
        ModelStats::of(&self.inner).mean_reprojection_error_px
    }
    /// Recomputes every point's mean reprojection error from the poses and cameras; returns the mean
    /// over all observations, px.
    fn update_reprojection_errors(&mut self) -> f64 {
        self.inner.update_reprojection_errors()
    }
    /// COLMAP's `model_analyzer` figures as a dict.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = ModelStats::of(&self.inner);
        let d = PyDict::new(py);
        d.set_item("cameras", s.cameras)?;
        d.set_item("images", s.images)?;
        d.set_item("registered_images", s.registered_images)?;
        d.set_item("points", s.points)?;
        d.set_item("observations", s.observations)?;
        d.set_item("mean_track_length", s.mean_track_length)?;
        d.set_item("mean_observations_per_image", s.mean_observations_per_image)?;
        d.set_item("mean_reprojection_error_px", s.mean_reprojection_error_px)?;
        Ok(d)
    }
    /// COLMAP's `model_analyzer` figures as text.
    fn summary(&self) -> String {
        ModelStats::of(&self.inner).to_string()
    }

    // ---- building a model ----

    /// Adds a camera (its `camera_id` must be new).
    fn add_camera(&mut self, camera: &Bound<'_, PyAny>) -> PyResult<()> {
        let id = camera
            .getattr("camera_id")
            .and_then(|v| v.extract::<u32>())
            .unwrap_or(1);
        let camera = Camera {
            id: CameraId(id),
            ..crate::geometry::camera_arg(camera, "camera")?
        };
        self.inner.add_camera(camera).py()
    }
    /// Adds an image with keypoints `points2D` ((N, 2) pixels) that observe no point yet, registered with
    /// the pose `cam_from_world` (identity if not given); returns its id (the next free one if not given).
    #[pyo3(signature = (name, camera_id, cam_from_world=None, points2D=None, image_id=None))]
    #[allow(non_snake_case)]
    fn add_image(
        &mut self,
        name: String,
        camera_id: u32,
        cam_from_world: Option<PyRigid3>,
        points2D: Option<&Bound<'_, PyAny>>,
        image_id: Option<u32>,
    ) -> PyResult<u32> {
        let id = image_id
            .unwrap_or_else(|| self.inner.images().map(|i| i.id().0).max().unwrap_or(0) + 1);
        let keypoints = match points2D {
            Some(p) => rows::<2>(p, "points2D")?.0,
            None => Vec::new(),
        };
        if keypoints.iter().flatten().any(|v| !v.is_finite()) {
            return Err(value_error("points2D", "not finite"));
        }
        let image = Image::with_points2d(
            ImageId(id),
            name,
            CameraId(camera_id),
            cam_from_world.map_or_else(Rigid3::identity, |p| p.inner),
            keypoints
                .into_iter()
                .map(|xy| Point2D::new(Vector2::from(xy)))
                .collect(),
        );
        if self.inner.camera(CameraId(camera_id)).is_none() {
            return Err(value_error(
                "camera_id",
                format!("no camera {camera_id} in the model"),
            ));
        }
        self.inner.add_image(image).py()?;
        Ok(id)
    }
    /// Adds a point at `xyz` observed by `track`, a list of (image_id, point2D_idx) of free keypoints;
    /// returns its id.
    #[pyo3(signature = (xyz, track, color=[0, 0, 0]))]
    #[allow(non_snake_case)]
    fn add_point3D(
        &mut self,
        xyz: &Bound<'_, PyAny>,
        track: Vec<(u32, u32)>,
        color: [u8; 3],
    ) -> PyResult<u64> {
        self.check_no_views("add a point")?;
        let xyz = vector3_in(xyz, "xyz")?;
        let track = track
            .into_iter()
            .map(|(i, k)| TrackElement::new(ImageId(i), k))
            .collect();
        Ok(self.inner.add_point3d(xyz, color, track).py()?.0)
    }
    /// Deletes a point and frees its keypoints.
    #[allow(non_snake_case)]
    fn delete_point3D(&mut self, point3D_id: u64) -> PyResult<()> {
        self.check_no_views("delete a point")?;
        self.inner.delete_point3d(Point3DId(point3D_id)).py()?;
        Ok(())
    }
    fn register_image(&mut self, image_id: u32) -> PyResult<()> {
        self.inner.register_image(ImageId(image_id)).py()
    }
    /// Deregisters an image, deleting its observations (and the points left with none).
    fn deregister_image(&mut self, image_id: u32) -> PyResult<()> {
        self.check_no_views("deregister an image")?;
        self.inner.deregister_image(ImageId(image_id)).py()
    }

    // ---- the points as arrays ----

    /// The points' positions, an (N, 3) float64 NumPy view of the model's memory in `point_ids()` order:
    /// no copy, and writing to it moves the points.
    fn points_xyz<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        ModelArray::view(slf, Field::Xyz)
    }
    /// The points' colours, an (N, 3) uint8 view of the model's memory.
    fn points_color<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        ModelArray::view(slf, Field::Color)
    }
    /// The points' mean reprojection errors in pixels, an (N,) float64 view of the model's memory.
    fn points_error<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        ModelArray::view(slf, Field::Error)
    }
    /// The points' ids, (N,) uint64, in the arrays' order (a copy).
    fn point_ids<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        self.inner
            .points3d()
            .map(|(id, _)| id.0)
            .collect::<Vec<_>>()
            .into_pyarray(py)
    }
    /// The points' track lengths, (N,) int64 (a copy).
    fn points_track_length<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        self.inner
            .points3d()
            .map(|(_, p)| p.track().len() as i64)
            .collect::<Vec<_>>()
            .into_pyarray(py)
    }
    /// The registered images' camera centres, (M, 3), in `reg_image_ids()` order (a copy).
    fn projection_centers<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let centers = self
            .inner
            .registered_images()
            .map(|im| im.cam_from_world.center().into())
            .collect();
        rows_out(py, centers, false)
    }

    fn __copy__(&self) -> Self {
        Self::from_model(self.inner.clone())
    }
    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.__copy__()
    }
    fn __repr__(&self) -> String {
        format!(
            "Reconstruction(num_cameras={}, num_images={}, num_reg_images={}, num_points3D={})",
            self.inner.num_cameras(),
            self.inner.num_images(),
            self.inner.num_reg_images(),
            self.inner.num_points3d()
        )
    }
}

// ---- NumPy views through the buffer protocol ----

#[derive(Clone, Copy, PartialEq, Eq)]
enum Field {
    Xyz,
    Color,
    Error,
}

/// The exporter behind a points array: NumPy holds it while the array lives and releases it when the
/// array goes, which is how the model counts its live views.
#[pyclass(module = "cairn._cairn")]
pub struct ModelArray {
    owner: Py<PyReconstruction>,
    exports: Arc<AtomicUsize>,
    field: Field,
}

/// The shape and strides a buffer hands out, kept alive until the buffer is released.
struct Layout {
    shape: [isize; 2],
    strides: [isize; 2],
}

impl ModelArray {
    fn view<'py>(
        owner: &Bound<'py, PyReconstruction>,
        field: Field,
    ) -> PyResult<Bound<'py, PyAny>> {
        let py = owner.py();
        let exporter = Bound::new(
            py,
            ModelArray {
                owner: owner.clone().unbind(),
                exports: owner.borrow().exports.clone(),
                field,
            },
        )?;
        py.import("numpy")?.call_method1("asarray", (exporter,))
    }
}

#[pymethods]
impl ModelArray {
    /// # Safety
    /// Called by Python with a valid `view` to fill.
    unsafe fn __getbuffer__(
        slf: PyRef<'_, Self>,
        view: *mut ffi::Py_buffer,
        flags: c_int,
    ) -> PyResult<()> {
        let _ = flags;
        let py = slf.py();
        let mut owner = slf.owner.borrow_mut(py);
        let n = owner.inner.num_points3d();
        let (item, format, cols): (usize, &'static std::ffi::CStr, usize) = match slf.field {
            Field::Xyz => (8, c"d", 3),
            Field::Color => (1, c"B", 3),
            Field::Error => (8, c"d", 1),
        };
        // Each point's fields sit at one stride from the last (the model stores points in one vector);
        // checked here, so that a change of that storage fails loudly instead of reading wrong memory.
        let address = |p: &cairn_scene::Point3D| -> usize {
            match slf.field {
                Field::Xyz => p.xyz.as_ptr() as usize,
                Field::Color => p.color.as_ptr() as usize,
                Field::Error => &p.error as *const f64 as usize,
            }
        };
        let addresses: Vec<usize> = owner.inner.points3d().map(|(_, p)| address(p)).collect();
        let stride = if n > 1 {
            addresses[1] as isize - addresses[0] as isize
        } else {
            (item * cols) as isize
        };
        let uniform = addresses.iter().enumerate().all(|(i, &a)| {
            a as isize == addresses.first().copied().unwrap_or(0) as isize + i as isize * stride
        });
        if !uniform {
            return Err(PyBufferError::new_err(
                "the model's points are not evenly spaced in memory; use a copy",
            ));
        }
        // The pointer comes from a mutable borrow of the first point, so that writes through the view
        // are writes the model allows (`point3d_attrs_mut`).
        let first = owner.inner.points3d().next().map(|(id, _)| id);
        let buf: *mut c_void = match first {
            Some(id) => match owner.inner.point3d_attrs_mut(id) {
                Some((xyz, color, error)) => match slf.field {
                    Field::Xyz => xyz.as_mut_ptr() as *mut c_void,
                    Field::Color => color.as_mut_ptr() as *mut c_void,
                    Field::Error => error as *mut f64 as *mut c_void,
                },
                None => std::ptr::NonNull::<f64>::dangling().as_ptr() as *mut c_void,
            },
            None => std::ptr::NonNull::<f64>::dangling().as_ptr() as *mut c_void,
        };
        let layout = Box::new(if cols == 1 {
            Layout {
                shape: [n as isize, 0],
                strides: [stride, 0],
            }
        } else {
            Layout {
                shape: [n as isize, cols as isize],
                strides: [stride, item as isize],
            }
        });
        slf.exports.fetch_add(1, Ordering::SeqCst);
        drop(owner);
        let layout = Box::into_raw(layout);
        // SAFETY: `view` is Python's to fill; the exporter (`obj`) is kept alive by the buffer, and the
        // model refuses to move its points while `exports` > 0.
        unsafe {
            (*view).obj = slf.as_ptr();
            ffi::Py_INCREF((*view).obj);
            (*view).buf = buf;
            (*view).len = (n * cols * item) as isize;
            (*view).readonly = 0;
            (*view).itemsize = item as isize;
            (*view).format = format.as_ptr() as *mut _;
            (*view).ndim = if cols == 1 { 1 } else { 2 };
            (*view).shape = (*layout).shape.as_mut_ptr();
            (*view).strides = (*layout).strides.as_mut_ptr();
            (*view).suboffsets = std::ptr::null_mut();
            (*view).internal = layout as *mut c_void;
        }
        Ok(())
    }

    /// # Safety
    /// Called by Python with a view this exporter filled.
    unsafe fn __releasebuffer__(slf: PyRef<'_, Self>, view: *mut ffi::Py_buffer) {
        slf.exports.fetch_sub(1, Ordering::SeqCst);
        // SAFETY: `internal` is the layout `__getbuffer__` leaked for this view.
        unsafe {
            let layout = (*view).internal as *mut Layout;
            if !layout.is_null() {
                drop(Box::from_raw(layout));
            }
        }
    }
}

/// A `Reconstruction` Python object from a model.
pub fn reconstruction_object(
    py: Python<'_>,
    rec: Reconstruction,
) -> PyResult<Py<PyReconstruction>> {
    Py::new(py, PyReconstruction::from_model(rec))
}

/// The list of `Reconstruction` objects of models.
pub fn reconstruction_list<'py>(
    py: Python<'py>,
    models: Vec<Reconstruction>,
) -> PyResult<Bound<'py, PyList>> {
    let objects = models
        .into_iter()
        .map(|m| reconstruction_object(py, m))
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, objects)
}

/// Bundle adjustment of a whole model, as COLMAP's `bundle_adjuster`: every registered pose, every point
/// and the chosen intrinsics refined (the first two registered images fix the gauge). `loss` is
/// "trivial", "huber", "cauchy" or "soft_l1" with `loss_scale_px`. The model changes in place (live
/// NumPy views see the new positions) only when the result is usable. Returns a dict: num_iterations,
/// initial_cost, final_cost (half the sum of squared errors, px²), termination, usable.
#[pyfunction]
#[pyo3(signature = (reconstruction, *, max_iterations=100, function_tolerance=1e-6, loss="trivial",
    loss_scale_px=1.0, refine_focal_length=true, refine_principal_point=false,
    refine_extra_params=true, fix_poses=false, threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn bundle_adjust<'py>(
    py: Python<'py>,
    reconstruction: &Bound<'py, PyReconstruction>,
    max_iterations: usize,
    function_tolerance: f64,
    loss: &str,
    loss_scale_px: f64,
    refine_focal_length: bool,
    refine_principal_point: bool,
    refine_extra_params: bool,
    fix_poses: bool,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    use cairn_optim::Loss;
    if !(loss_scale_px.is_finite() && loss_scale_px > 0.0) {
        return Err(value_error(
            "loss_scale_px",
            format!("must be positive, got {loss_scale_px}"),
        ));
    }
    let loss = match loss {
        "trivial" => Loss::Trivial,
        "huber" => Loss::Huber {
            scale_px: loss_scale_px,
        },
        "cauchy" => Loss::Cauchy {
            scale_px: loss_scale_px,
        },
        "soft_l1" => Loss::SoftL1 {
            scale_px: loss_scale_px,
        },
        other => {
            return Err(value_error(
                "loss",
                format!("unknown loss {other:?} (trivial, huber, cauchy or soft_l1)"),
            ));
        }
    };
    if threads == Some(0) {
        return Err(value_error(
            "threads",
            "must be at least 1 (or None for all cores)",
        ));
    }
    let options = cairn_sfm::ModelBaOptions {
        max_iterations,
        function_tolerance,
        loss,
        refine: cairn_optim::IntrinsicsGroups {
            focal: refine_focal_length,
            principal_point: refine_principal_point,
            extra: refine_extra_params,
        },
        fix_poses,
        num_threads: threads.unwrap_or(0),
    };
    // The solve runs on a copy without the GIL; the result is written back in place.
    let mut model = reconstruction.borrow().inner.clone();
    let report = py
        .detach(|| cairn_sfm::bundle_adjust_model(&mut model, &options))
        .py()?;
    let d = PyDict::new(py);
    match report {
        Some(r) => {
            if r.usable {
                reconstruction
                    .borrow_mut()
                    .replace(model, "adjust the model")?;
            }
            d.set_item("num_iterations", r.num_iterations)?;
            d.set_item("initial_cost", r.initial_cost)?;
            d.set_item("final_cost", r.final_cost)?;
            d.set_item("termination", r.termination)?;
            d.set_item("usable", r.usable)?;
        }
        None => {
            d.set_item("num_iterations", 0)?;
            d.set_item("termination", "the model has no observations")?;
            d.set_item("usable", false)?;
        }
    }
    Ok(d)
}

// ---- the cameras, images and points as mappings ----

#[derive(Clone, Copy, PartialEq, Eq)]
enum Part {
    Cameras,
    Images,
    Points,
}

/// `Reconstruction.cameras`, `.images` and `.points3D`: a mapping from id to handle that reads the model
/// on each access (`m[id]`, `len(m)`, `id in m`, iteration over ids, `keys()`, `values()`, `items()`),
/// so that one lookup costs one lookup, however many points the model has.
#[pyclass(name = "ModelMap", module = "cairn")]
pub struct ModelMap {
    owner: Py<PyReconstruction>,
    part: Part,
}

impl ModelMap {
    fn new(owner: &Bound<'_, PyReconstruction>, part: Part) -> Self {
        Self {
            owner: owner.clone().unbind(),
            part,
        }
    }

    fn ids(&self, py: Python<'_>) -> Vec<u64> {
        let rec = self.owner.borrow(py);
        match self.part {
            Part::Cameras => rec.inner.cameras().map(|c| u64::from(c.id.0)).collect(),
            Part::Images => rec.inner.images().map(|i| u64::from(i.id().0)).collect(),
            Part::Points => rec.inner.points3d().map(|(id, _)| id.0).collect(),
        }
    }

    fn contains_id(&self, py: Python<'_>, id: u64) -> bool {
        let rec = self.owner.borrow(py);
        let small = u32::try_from(id).ok();
        match self.part {
            Part::Cameras => small.is_some_and(|i| rec.inner.camera(CameraId(i)).is_some()),
            Part::Images => small.is_some_and(|i| rec.inner.image(ImageId(i)).is_some()),
            Part::Points => rec.inner.point3d(Point3DId(id)).is_some(),
        }
    }

    /// The handle of `id` (which must exist).
    fn handle<'py>(&self, py: Python<'py>, id: u64) -> PyResult<Bound<'py, PyAny>> {
        let owner = self.owner.clone_ref(py);
        Ok(match self.part {
            Part::Cameras => Bound::new(
                py,
                PyCamera {
                    source: CameraSource::In(owner, CameraId(id as u32)),
                },
            )?
            .into_any(),
            Part::Images => Bound::new(
                py,
                PyImage {
                    owner,
                    id: ImageId(id as u32),
                },
            )?
            .into_any(),
            Part::Points => Bound::new(
                py,
                PyPoint3D {
                    owner,
                    id: Point3DId(id),
                },
            )?
            .into_any(),
        })
    }

    fn what(&self) -> &'static str {
        match self.part {
            Part::Cameras => "camera",
            Part::Images => "image",
            Part::Points => "point",
        }
    }
}

#[pymethods]
impl ModelMap {
    fn __len__(&self, py: Python<'_>) -> usize {
        let rec = self.owner.borrow(py);
        match self.part {
            Part::Cameras => rec.inner.num_cameras(),
            Part::Images => rec.inner.num_images(),
            Part::Points => rec.inner.num_points3d(),
        }
    }
    fn __contains__(&self, py: Python<'_>, id: &Bound<'_, PyAny>) -> bool {
        id.extract::<u64>().is_ok_and(|id| self.contains_id(py, id))
    }
    fn __getitem__<'py>(
        &self,
        py: Python<'py>,
        id: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let key = id
            .extract::<u64>()
            .ok()
            .filter(|&k| self.contains_id(py, k))
            .ok_or_else(|| {
                PyKeyError::new_err(format!("no {} {} in the model", self.what(), id))
            })?;
        self.handle(py, key)
    }
    /// The handle of `id`, or `default`.
    #[pyo3(signature = (id, default=None))]
    fn get<'py>(
        &self,
        py: Python<'py>,
        id: &Bound<'py, PyAny>,
        default: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        match id.extract::<u64>() {
            Ok(k) if self.contains_id(py, k) => Ok(Some(self.handle(py, k)?)),
            _ => Ok(default),
        }
    }
    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        PyList::new(py, self.ids(py))?
            .try_iter()
            .map(|i| i.into_any())
    }
    fn keys(&self, py: Python<'_>) -> Vec<u64> {
        self.ids(py)
    }
    fn values<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyAny>>> {
        self.ids(py)
            .into_iter()
            .map(|k| self.handle(py, k))
            .collect()
    }
    fn items<'py>(&self, py: Python<'py>) -> PyResult<Vec<(u64, Bound<'py, PyAny>)>> {
        self.ids(py)
            .into_iter()
            .map(|k| Ok((k, self.handle(py, k)?)))
            .collect()
    }
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "<{} {}s of a Reconstruction>",
            self.__len__(py),
            self.what()
        )
    }
}
