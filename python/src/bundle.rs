//! Bundle adjustment from Python: BAL problem files ("Bundle Adjustment in the Large") read, written and
//! solved by `cairn-optim`'s Levenberg-Marquardt, as `cairn ba` does.
//!
//! A [`PyBalProblem`] holds the problem in Cairn's conventions (`cairn_io::bal`): `cam_from_world` poses
//! with x right, y down, z forward, and pixels relative to the principal point with y down. The arrays
//! it hands out are copies.

use std::path::PathBuf;

use cairn_core::rotation::{angle_axis_from_quat, quat_from_angle_axis};
use cairn_io::bal::{BalCamera, BalObservation, BalProblem};
use cairn_optim::{IterationSummary, LinearSolverType, Loss, SolverOptions, Summary};
use nalgebra::Vector3;
use numpy::PyArray1;
use numpy::prelude::*;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::errors::{ResultExt, value_error};
use crate::geometry::f64_array;

/// A BAL bundle-adjustment problem: cameras (pose, focal length, two radial distortion coefficients),
/// points and observations, in Cairn's conventions (`cam_from_world`, x right, y down, z forward; pixels
/// relative to the principal point, y down).
#[pyclass(name = "BalProblem", module = "cairn._cairn")]
#[derive(Clone)]
pub struct PyBalProblem {
    pub inner: BalProblem,
}

fn camera_row(c: &BalCamera) -> [f64; 9] {
    let aa = angle_axis_from_quat(&c.cam_from_world.rotation);
    let t = c.cam_from_world.translation;
    [aa.x, aa.y, aa.z, t.x, t.y, t.z, c.focal_px, c.k1, c.k2]
}

#[pymethods]
impl PyBalProblem {
    /// The number of cameras.
    #[getter]
    fn num_cameras(&self) -> usize {
        self.inner.cameras.len()
    }

    /// The number of 3-D points.
    #[getter]
    fn num_points(&self) -> usize {
        self.inner.points_in_world.len()
    }

    /// The number of observations (2-D measurements of a point in a camera).
    #[getter]
    fn num_observations(&self) -> usize {
        self.inner.observations.len()
    }

    /// The cost `½ Σ |r|²` over the observations, in px² (the cost Ceres prints); observations whose point
    /// is not in front of its camera are left out of the sum (`num_points_behind()` counts them).
    fn cost(&self, py: Python<'_>) -> f64 {
        py.detach(|| self.inner.cost().0)
    }

    /// The number of observations whose point is at or behind its camera (left out of `cost()`).
    fn num_points_behind(&self, py: Python<'_>) -> usize {
        py.detach(|| self.inner.cost().1)
    }

    /// The cameras as a (num_cameras, 9) float64 array, one row per camera: the angle-axis rotation of
    /// `cam_from_world` (3, radians), its translation (3), the focal length in pixels, k1, k2. Cairn's
    /// axes (z forward, y down), not the file's. Setting it replaces every camera.
    #[getter]
    fn get_cameras<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let rows: Vec<f64> = self.inner.cameras.iter().flat_map(camera_row).collect();
        Ok(PyArray1::from_vec(py, rows)
            .reshape([self.inner.cameras.len(), 9])?
            .into_any())
    }

    #[setter]
    fn set_cameras(&mut self, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let n = self.inner.cameras.len();
        let (_, d) = f64_array(value, "cameras", &[Some(n), Some(9)])?;
        for (cam, r) in self.inner.cameras.iter_mut().zip(d.chunks_exact(9)) {
            cam.cam_from_world.rotation = quat_from_angle_axis(&Vector3::new(r[0], r[1], r[2]));
            cam.cam_from_world.translation = Vector3::new(r[3], r[4], r[5]);
            cam.focal_px = r[6];
            cam.k1 = r[7];
            cam.k2 = r[8];
        }
        Ok(())
    }

    /// The points as a (num_points, 3) float64 array of world coordinates. Setting it replaces them.
    #[getter]
    fn get_points<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = self
            .inner
            .points_in_world
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        Ok(PyArray1::from_vec(py, flat)
            .reshape([self.inner.points_in_world.len(), 3])?
            .into_any())
    }

    #[setter]
    fn set_points(&mut self, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let n = self.inner.points_in_world.len();
        let (_, d) = f64_array(value, "points", &[Some(n), Some(3)])?;
        for (p, r) in self.inner.points_in_world.iter_mut().zip(d.chunks_exact(3)) {
            *p = Vector3::new(r[0], r[1], r[2]);
        }
        Ok(())
    }

    /// The observations as a (num_observations, 4) float64 array of rows `camera index, point index, x, y`
    /// (the pixel relative to the principal point, y down: the file's y negated).
    #[getter]
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = self
            .inner
            .observations
            .iter()
            .flat_map(|o| [o.camera as f64, o.point as f64, o.pixel.x, o.pixel.y])
            .collect();
        Ok(PyArray1::from_vec(py, flat)
            .reshape([self.inner.observations.len(), 4])?
            .into_any())
    }

    /// The camera index of each observation, (num_observations,) int64.
    #[getter]
    fn camera_indices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        let v: Vec<i64> = self
            .inner
            .observations
            .iter()
            .map(|o| o.camera as i64)
            .collect();
        PyArray1::from_vec(py, v)
    }

    /// The point index of each observation, (num_observations,) int64.
    #[getter]
    fn point_indices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        let v: Vec<i64> = self
            .inner
            .observations
            .iter()
            .map(|o| o.point as i64)
            .collect();
        PyArray1::from_vec(py, v)
    }

    /// A deep copy.
    fn copy(&self) -> Self {
        self.clone()
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "BalProblem(num_cameras={}, num_points={}, num_observations={})",
            self.inner.cameras.len(),
            self.inner.points_in_world.len(),
            self.inner.observations.len()
        )
    }
}

impl PyBalProblem {
    /// Keeps `observations` consistent with the counts (they are only read from files, but a problem
    /// built by hand later must not index out of range).
    fn check(&self) -> PyResult<()> {
        let (nc, np) = (self.inner.cameras.len(), self.inner.points_in_world.len());
        if let Some((i, o)) = self
            .inner
            .observations
            .iter()
            .enumerate()
            .find(|(_, o): &(usize, &BalObservation)| o.camera >= nc || o.point >= np)
        {
            return Err(value_error(
                "problem",
                format!(
                    "observation {i} names camera {} / point {}, but there are {nc} cameras and {np} points",
                    o.camera, o.point
                ),
            ));
        }
        Ok(())
    }
}

/// Reads a BAL problem file (`problem-49-7776-pre.txt`, ...) into Cairn's conventions.
///
/// Raises FileNotFoundError for a missing file and cairn.CairnError, naming the line, for a malformed one.
#[pyfunction]
fn read_bal(py: Python<'_>, path: PathBuf) -> PyResult<PyBalProblem> {
    let inner = py.detach(|| cairn_io::bal::read_bal(&path)).py()?;
    Ok(PyBalProblem { inner })
}

/// Writes `problem` as a BAL file (BAL's conventions: the inverse of `read_bal`'s conversion), through a
/// temporary file renamed into place.
#[pyfunction]
fn write_bal(py: Python<'_>, path: PathBuf, problem: &PyBalProblem) -> PyResult<()> {
    py.detach(|| cairn_io::bal::write_bal(&path, &problem.inner))
        .py()
}

fn iteration_dict<'py>(py: Python<'py>, it: &IterationSummary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iteration", it.iteration)?;
    d.set_item("cost", it.cost)?;
    d.set_item("cost_change", it.cost_change)?;
    d.set_item("gradient_max_norm", it.gradient_max_norm)?;
    d.set_item("step_norm", it.step_norm)?;
    d.set_item("lambda", it.lambda)?;
    d.set_item("relative_decrease", it.relative_decrease)?;
    d.set_item("step_accepted", it.step_accepted)?;
    d.set_item("linear_iterations", it.linear_iterations)?;
    d.set_item("cumulative_time_s", it.cumulative_time_s)?;
    Ok(d)
}

/// The solver's summary as a dict (what `cairn ba` prints).
pub(crate) fn summary_dict<'py>(py: Python<'py>, s: &Summary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("initial_cost", s.initial_cost)?;
    d.set_item("final_cost", s.final_cost)?;
    d.set_item("num_iterations", s.num_iterations())?;
    d.set_item("num_successful_steps", s.num_successful_steps)?;
    d.set_item("num_unsuccessful_steps", s.num_unsuccessful_steps)?;
    d.set_item("termination", s.termination.to_string())?;
    d.set_item("message", s.message.as_str())?;
    d.set_item("usable", s.usable)?;
    d.set_item("linear_solver", s.linear_solver.to_string())?;
    d.set_item("num_residual_blocks", s.num_residual_blocks)?;
    d.set_item("num_invalid_observations", s.num_invalid_observations)?;
    d.set_item("num_camera_parameters", s.num_camera_parameters)?;
    d.set_item("num_point_parameters", s.num_point_parameters)?;
    d.set_item("num_threads", s.num_threads)?;
    d.set_item("total_time_s", s.times.total_s)?;
    let iterations = PyList::empty(py);
    for it in &s.iterations {
        iterations.append(iteration_dict(py, it)?)?;
    }
    d.set_item("iterations", iterations)?;
    d.set_item("report", s.to_string())?;
    Ok(d)
}

/// The solver options from the keyword arguments shared by the bundle adjusters; `None` keeps the
/// default of [`SolverOptions`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn solver_options(
    linear_solver: &str,
    loss: &str,
    max_iterations: usize,
    num_threads: usize,
    function_tolerance: Option<f64>,
    gradient_tolerance: Option<f64>,
    parameter_tolerance: Option<f64>,
) -> PyResult<SolverOptions> {
    let d = SolverOptions::default();
    let options = SolverOptions {
        linear_solver: linear_solver
            .parse::<LinearSolverType>()
            .map_err(|e| value_error("linear_solver", e))?,
        loss: loss.parse::<Loss>().map_err(|e| value_error("loss", e))?,
        max_iterations,
        num_threads,
        function_tolerance: function_tolerance.unwrap_or(d.function_tolerance),
        gradient_tolerance: gradient_tolerance.unwrap_or(d.gradient_tolerance),
        parameter_tolerance: parameter_tolerance.unwrap_or(d.parameter_tolerance),
        ..d
    };
    options.validate().map_err(|e| value_error("options", e))?;
    Ok(options)
}

/// Refines `problem` in place by Levenberg-Marquardt with the Schur complement, as `cairn ba` does:
/// every pose, focal length, k1 and k2 and every point refined (BAL's principal point is fixed).
///
/// `linear_solver`: "auto" (by size), "dense", "sparse" or "iterative"; `loss`: "none", "huber:S",
/// "cauchy:S" or "soft_l1:S" (scale S in pixels); `max_iterations` (default 100); `num_threads` (0: all
/// cores); the tolerances default to Ceres's (1e-6, 1e-10, 1e-8). The solve runs without the GIL; it
/// cannot be interrupted before it returns.
///
/// Returns the summary: `initial_cost`, `final_cost` (½ Σ |r|² in px², under the loss), `num_iterations`,
/// `termination` (why it stopped), `usable` (whether the result is a solution), `message`,
/// `linear_solver` (the one that ran), `iterations` (one dict per iteration), `total_time_s`, `report`
/// (the text `cairn ba` prints) and counts. Raises ValueError for a bad option.
#[pyfunction]
#[pyo3(signature = (problem, *, linear_solver="auto", loss="none", max_iterations=100, num_threads=0, function_tolerance=None, gradient_tolerance=None, parameter_tolerance=None))]
#[allow(clippy::too_many_arguments)]
fn bundle_adjust_bal<'py>(
    py: Python<'py>,
    mut problem: PyRefMut<'py, PyBalProblem>,
    linear_solver: &str,
    loss: &str,
    max_iterations: usize,
    num_threads: usize,
    function_tolerance: Option<f64>,
    gradient_tolerance: Option<f64>,
    parameter_tolerance: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let options = solver_options(
        linear_solver,
        loss,
        max_iterations,
        num_threads,
        function_tolerance,
        gradient_tolerance,
        parameter_tolerance,
    )?;
    problem.check()?;
    let bal: &mut BalProblem = &mut problem.inner;
    let summary = py
        .detach(|| cairn_pipeline::bal::adjust_bal(bal, &options, |_| {}))
        .py()?;
    summary_dict(py, &summary)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyBalProblem>()?;
    m.add_function(wrap_pyfunction!(read_bal, m)?)?;
    m.add_function(wrap_pyfunction!(write_bal, m)?)?;
    m.add_function(wrap_pyfunction!(bundle_adjust_bal, m)?)?;
    Ok(())
}
