//! `cairn.Database`: reading a COLMAP database from Python (cameras, images, keypoints, descriptors,
//! matches, verified two-view geometry) as NumPy arrays, over `cairn_pipeline::Database`.

use std::path::PathBuf;
use std::sync::Mutex;

use cairn_core::ImageId;
use cairn_geometry::TwoViewConfiguration;
use cairn_pipeline::Database;
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyFileNotFoundError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::ResultExt;
use crate::geometry::{matrix3_array, pose_dict};
use crate::model::PyCamera;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyDatabase>()?;
    Ok(())
}

/// A COLMAP database (`database.db`), opened for reading what the stages wrote: `Database(path)`.
#[pyclass(name = "Database", module = "cairn")]
pub struct PyDatabase {
    // SQLite connections are not shared between threads; the lock makes the object usable from any.
    db: Mutex<Database>,
    path: PathBuf,
}

impl PyDatabase {
    fn with<T>(
        &self,
        f: impl FnOnce(&Database) -> Result<T, cairn_pipeline::PipelineError>,
    ) -> PyResult<T> {
        let db = self.db.lock().unwrap_or_else(|e| e.into_inner());
        f(&db).py()
    }
}

fn config_name(c: TwoViewConfiguration) -> &'static str {
    match c {
        TwoViewConfiguration::Degenerate => "degenerate",
        TwoViewConfiguration::Calibrated => "calibrated",
        TwoViewConfiguration::Uncalibrated => "uncalibrated",
        TwoViewConfiguration::Planar => "planar",
        TwoViewConfiguration::Panoramic => "panoramic",
        TwoViewConfiguration::PlanarOrPanoramic => "planar_or_panoramic",
    }
}

fn pairs_array<'py>(py: Python<'py>, pairs: &[(u32, u32)]) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<u32> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
    Ok(flat.into_pyarray(py).reshape([pairs.len(), 2])?.into_any())
}

#[pymethods]
impl PyDatabase {
    /// Opens an existing database (a missing file is a `FileNotFoundError`, not a new database).
    #[new]
    fn new(path: PathBuf) -> PyResult<Self> {
        if !path.is_file() {
            return Err(PyFileNotFoundError::new_err(format!(
                "{}: no such database file",
                path.display()
            )));
        }
        let db = Database::open(&path).py()?;
        Ok(Self {
            db: Mutex::new(db),
            path,
        })
    }

    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// `{camera_id: Camera}`.
    fn cameras(&self) -> PyResult<Vec<(u32, PyCamera)>> {
        let cameras = self.with(|db| db.cameras())?;
        Ok(cameras
            .into_iter()
            .map(|c| (c.camera.id.0, PyCamera::from_camera(c.camera)))
            .collect())
    }

    /// The images as `(image_id, name, camera_id)`, in id order.
    fn images(&self) -> PyResult<Vec<(u32, String, u32)>> {
        let images = self.with(|db| db.images())?;
        Ok(images
            .into_iter()
            .map(|im| (im.id.0, im.name, im.camera_id.0))
            .collect())
    }

    /// The keypoints of an image, (N, 6) float32: x, y and the affine shape a11, a12, a21, a22 (COLMAP's
    /// `keypoints` table; pixel centres at +0.5).
    fn read_keypoints<'py>(&self, py: Python<'py>, image_id: u32) -> PyResult<Bound<'py, PyAny>> {
        let kps = self.with(|db| db.read_keypoints(ImageId(image_id)))?;
        let n = kps.len();
        let flat: Vec<f32> = kps
            .iter()
            .flat_map(|k| [k.x, k.y, k.a11, k.a12, k.a21, k.a22])
            .collect();
        Ok(flat.into_pyarray(py).reshape([n, 6])?.into_any())
    }

    /// The descriptors of an image, (N, 128) uint8 (SIFT, as COLMAP stores them).
    fn read_descriptors<'py>(&self, py: Python<'py>, image_id: u32) -> PyResult<Bound<'py, PyAny>> {
        let d = self.with(|db| db.read_descriptors(ImageId(image_id)))?;
        let n = d.len() / 128;
        Ok(d.into_pyarray(py).reshape([n, 128])?.into_any())
    }

    /// The putative matches of a pair, (M, 2) uint32 keypoint indices in the order asked.
    fn read_matches<'py>(
        &self,
        py: Python<'py>,
        image_id1: u32,
        image_id2: u32,
    ) -> PyResult<Bound<'py, PyAny>> {
        let m = self.with(|db| db.read_matches(ImageId(image_id1), ImageId(image_id2)))?;
        pairs_array(py, &m)
    }

    /// The pairs with matches: `(image_id1, image_id2, num_matches)`.
    fn match_pairs(&self) -> PyResult<Vec<(u32, u32, usize)>> {
        let rows = self.with(|db| db.match_pairs())?;
        Ok(rows
            .into_iter()
            .map(|r| (r.image_a.0, r.image_b.0, r.num_matches))
            .collect())
    }

    /// The verified pairs: `(image_id1, image_id2, num_inlier_matches)`.
    fn two_view_geometry_pairs(&self) -> PyResult<Vec<(u32, u32, usize)>> {
        let rows = self.with(|db| db.two_view_geometry_pairs())?;
        Ok(rows
            .into_iter()
            .map(|r| (r.image_a.0, r.image_b.0, r.num_matches))
            .collect())
    }

    /// A pair's verified geometry, oriented from the first image to the second, or None: a dict with
    /// `config` ("calibrated", "uncalibrated", "planar", ...), `inlier_matches` (M, 2), `F`, `E`, `H`
    /// (3x3 or None) and `cam2_from_cam1` (rotation wxyz, rotation_matrix, translation; or None).
    fn read_two_view_geometry<'py>(
        &self,
        py: Python<'py>,
        image_id1: u32,
        image_id2: u32,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(g) =
            self.with(|db| db.read_two_view_geometry(ImageId(image_id1), ImageId(image_id2)))?
        else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("config", config_name(g.configuration))?;
        d.set_item("inlier_matches", pairs_array(py, &g.inlier_matches)?)?;
        for (key, m) in [("F", &g.f), ("E", &g.e), ("H", &g.h)] {
            match m {
                Some(m) => d.set_item(key, matrix3_array(py, m)?)?,
                None => d.set_item(key, py.None())?,
            }
        }
        match &g.cam2_from_cam1 {
            Some(p) => d.set_item("cam2_from_cam1", pose_dict(py, p)?)?,
            None => d.set_item("cam2_from_cam1", py.None())?,
        }
        Ok(Some(d))
    }

    fn __repr__(&self) -> String {
        format!("Database({:?})", self.path.display().to_string())
    }
}
