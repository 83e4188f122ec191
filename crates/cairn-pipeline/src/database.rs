//! The features and matches database in COLMAP's SQLite schema (COLMAP 4: with rigs and frames), so that
//! COLMAP's mapper runs on what Cairn writes and Cairn reads what COLMAP wrote.
//!
//! Blobs are little-endian, row-major: keypoints `rows x 6` float32 `(x, y, a11, a12, a21, a22)` in COLMAP's
//! pixel convention (first pixel centre at (0.5, 0.5)), descriptors `rows x 128` uint8, matches and inlier
//! matches `rows x 2` uint32 in the order (smaller image id, larger image id), camera parameters and the
//! two-view matrices float64 (3x3 row-major, quaternion w, x, y, z).
//!
//! Beside COLMAP's tables Cairn keeps `cairn_two_view_stats` (each verified pair's E/F/H inlier counts and
//! median triangulation angle), which COLMAP ignores: with it the mapper takes a stored geometry as it is,
//! without estimating it again. A database written by COLMAP has no such rows, and needs none.

use std::cell::Cell;
use std::path::{Path, PathBuf};

use cairn_core::rotation::{quat_from_wxyz, quat_to_wxyz};
use cairn_core::{Camera, CameraId, CameraModel, ImageId, Rigid3};
use cairn_features::{DESCRIPTOR_LEN, FeatureKeypoint};
use cairn_geometry::TwoViewConfiguration;
use cairn_sfm::{InlierCounts, PairGeometry};
use nalgebra::{Matrix3, Vector3};
use rusqlite::{Connection, OpenFlags, OptionalExtension, params};

use crate::PipelineError;

/// COLMAP's bound on image ids, the multiplier of [`pair_id`].
pub const MAX_NUM_IMAGES: i64 = 2_147_483_647;

/// COLMAP's `pair_id` of two image ids: symmetric, `MAX_NUM_IMAGES · min + max`.
pub fn pair_id(a: ImageId, b: ImageId) -> i64 {
    let (lo, hi) = (a.0.min(b.0) as i64, a.0.max(b.0) as i64);
    MAX_NUM_IMAGES * lo + hi
}

/// The two image ids of a `pair_id`, smaller first; `None` when they are not valid image ids.
pub fn image_ids_from_pair_id(pair_id: i64) -> Option<(ImageId, ImageId)> {
    let (a, b) = (pair_id / MAX_NUM_IMAGES, pair_id % MAX_NUM_IMAGES);
    Some((
        ImageId(u32::try_from(a).ok()?),
        ImageId(u32::try_from(b).ok()?),
    ))
}

/// COLMAP's `TwoViewGeometry::ConfigurationType` number of a configuration.
pub fn colmap_config_id(c: TwoViewConfiguration) -> i64 {
    match c {
        TwoViewConfiguration::Degenerate => 1,
        TwoViewConfiguration::Calibrated => 2,
        TwoViewConfiguration::Uncalibrated => 3,
        TwoViewConfiguration::Planar => 4,
        TwoViewConfiguration::Panoramic => 5,
        TwoViewConfiguration::PlanarOrPanoramic => 6,
    }
}

/// The configuration of COLMAP's number. COLMAP's `UNDEFINED` (0) and `WATERMARK` (7: matches on a
/// logo or date stamp, not on the scene) are pairs not to use; `MULTIPLE` (8: several motions) keeps
/// inliers of a general motion, like an uncalibrated pair.
pub fn config_from_colmap_id(v: i64) -> Option<TwoViewConfiguration> {
    use TwoViewConfiguration::*;
    Some(match v {
        0 | 1 | 7 => Degenerate,
        2 => Calibrated,
        3 | 8 => Uncalibrated,
        4 => Planar,
        5 => Panoramic,
        6 => PlanarOrPanoramic,
        _ => return None,
    })
}

/// A camera of the database and whether its focal length is trusted (COLMAP's `prior_focal_length`: given
/// by the user or read from EXIF; only then is E estimated in verification).
#[derive(Debug, Clone, PartialEq)]
pub struct DatabaseCamera {
    pub camera: Camera,
    pub prior_focal_length: bool,
}

/// An image of the database.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatabaseImage {
    pub id: ImageId,
    pub name: String,
    pub camera_id: CameraId,
}

/// One row of the `matches` or `two_view_geometries` table: the pair (smaller id first) and its number of
/// (inlier) matches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct PairRow {
    pub image_a: ImageId,
    pub image_b: ImageId,
    pub num_matches: usize,
}

/// COLMAP 4.2's schema, written as COLMAP writes it so COLMAP finds every table and index it expects.
const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS rigs (rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, ref_sensor_id INTEGER NOT NULL, ref_sensor_type INTEGER NOT NULL);
CREATE UNIQUE INDEX IF NOT EXISTS rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type);
CREATE TABLE IF NOT EXISTS rig_sensors (rig_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL, sensor_from_rig BLOB, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX IF NOT EXISTS rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type);
CREATE TABLE IF NOT EXISTS cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS frames (frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, rig_id INTEGER NOT NULL, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS frame_data (frame_id INTEGER NOT NULL, data_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL, FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX IF NOT EXISTS frame_sensor_assignment ON frame_data(data_id, sensor_type);
CREATE TABLE IF NOT EXISTS images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647), FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX IF NOT EXISTS index_name ON images(name);
CREATE TABLE IF NOT EXISTS pose_priors (pose_prior_id INTEGER PRIMARY KEY NOT NULL, corr_data_id INTEGER NOT NULL, corr_sensor_id INTEGER NOT NULL, corr_sensor_type INTEGER NOT NULL, position BLOB, position_covariance BLOB, gravity BLOB, coordinate_system INTEGER NOT NULL);
CREATE UNIQUE INDEX IF NOT EXISTS pose_prior_data_assignment ON pose_priors(corr_data_id, corr_sensor_id, corr_sensor_type);
CREATE TABLE IF NOT EXISTS keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS descriptors (image_id INTEGER PRIMARY KEY NOT NULL, type INTEGER NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE IF NOT EXISTS two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB, camera1 BLOB, camera2 BLOB);
";

/// Cairn's own table (see the module docs); created in any database Cairn writes pairs to.
const CAIRN_SCHEMA: &str = "CREATE TABLE IF NOT EXISTS cairn_two_view_stats (pair_id INTEGER PRIMARY KEY NOT NULL, num_inliers_e INTEGER NOT NULL, num_inliers_f INTEGER NOT NULL, num_inliers_h INTEGER NOT NULL, median_tri_angle_deg REAL);";

/// Tables and the columns Cairn reads or writes: an existing database must have them all.
const REQUIRED: &[(&str, &[&str])] = &[
    (
        "cameras",
        &[
            "camera_id",
            "model",
            "width",
            "height",
            "params",
            "prior_focal_length",
        ],
    ),
    ("images", &["image_id", "name", "camera_id"]),
    ("keypoints", &["image_id", "rows", "cols", "data"]),
    ("descriptors", &["image_id", "rows", "cols", "data"]),
    ("matches", &["pair_id", "rows", "cols", "data"]),
    (
        "two_view_geometries",
        &[
            "pair_id", "rows", "cols", "data", "config", "F", "E", "H", "qvec", "tvec",
        ],
    ),
];

/// COLMAP's `SensorType::CAMERA`.
const SENSOR_CAMERA: i64 = 0;

/// An open COLMAP database.
pub struct Database {
    conn: Connection,
    path: PathBuf,
    has_rigs: bool,
    /// Whether `cairn_two_view_stats` exists: made by the first geometry written, so that a database
    /// only read is left as it was.
    has_stats: Cell<bool>,
}

impl std::fmt::Debug for Database {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Database")
            .field("path", &self.path)
            .finish()
    }
}

impl Database {
    /// Opens `path`, creating it (with COLMAP's schema) when missing. An existing file must be an SQLite
    /// database that is empty or has COLMAP's tables; anything else is refused and left untouched.
    pub fn open(path: &Path) -> Result<Self, PipelineError> {
        let existed = path.exists();
        let sql = |source| PipelineError::Sqlite {
            path: path.to_path_buf(),
            source,
        };
        let refuse = |reason: String| PipelineError::NotColmapDatabase {
            path: path.to_path_buf(),
            reason,
        };
        if existed && std::fs::metadata(path).map(|m| m.is_dir()).unwrap_or(false) {
            return Err(refuse("it is a directory".into()));
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE
                | OpenFlags::SQLITE_OPEN_CREATE
                | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(sql)?;
        // Reading the table list is the first access that parses the file: a non-SQLite file fails here,
        // before anything is written.
        let tables: Vec<String> = (|| -> rusqlite::Result<Vec<String>> {
            let mut st = conn.prepare("SELECT name FROM sqlite_master WHERE type = 'table'")?;
            let rows = st.query_map([], |r| r.get::<_, String>(0))?;
            rows.collect()
        })()
        .map_err(|e| refuse(format!("not an SQLite database ({e})")))?;
        let user_tables: Vec<&String> = tables
            .iter()
            .filter(|t| !t.starts_with("sqlite_"))
            .collect();
        if !user_tables.is_empty() {
            for (table, cols) in REQUIRED {
                if !tables.iter().any(|t| t == table) {
                    return Err(refuse(format!("table {table} is missing")));
                }
                let have: Vec<String> = (|| -> rusqlite::Result<Vec<String>> {
                    let mut st = conn.prepare(&format!("PRAGMA table_info({table})"))?;
                    let rows = st.query_map([], |r| r.get::<_, String>(1))?;
                    rows.collect()
                })()
                .map_err(sql)?;
                for c in *cols {
                    if !have.iter().any(|h| h.eq_ignore_ascii_case(c)) {
                        return Err(refuse(format!("table {table} has no column {c}")));
                    }
                }
            }
        }
        let fresh = user_tables.is_empty();
        if fresh {
            conn.execute_batch(SCHEMA).map_err(sql)?;
        }
        let has_rigs = fresh
            || (tables.iter().any(|t| t == "rigs") && tables.iter().any(|t| t == "frame_data"));
        conn.execute_batch("PRAGMA foreign_keys = ON;")
            .map_err(sql)?;
        let has_stats = tables.iter().any(|t| t == "cairn_two_view_stats");
        Ok(Self {
            conn,
            path: path.to_path_buf(),
            has_rigs,
            has_stats: Cell::new(has_stats),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sql(&self, source: rusqlite::Error) -> PipelineError {
        PipelineError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    fn bad(&self, what: String, reason: impl Into<String>) -> PipelineError {
        PipelineError::BadRecord {
            path: self.path.clone(),
            what,
            reason: reason.into(),
        }
    }

    /// Runs `f` in one transaction (one fsync for many writes); rolled back if `f` fails.
    pub fn transaction<T>(
        &mut self,
        f: impl FnOnce(&Database) -> Result<T, PipelineError>,
    ) -> Result<T, PipelineError> {
        self.conn.execute_batch("BEGIN").map_err(|e| self.sql(e))?;
        match f(self) {
            Ok(v) => {
                self.conn.execute_batch("COMMIT").map_err(|e| self.sql(e))?;
                Ok(v)
            }
            Err(e) => {
                let _ = self.conn.execute_batch("ROLLBACK");
                Err(e)
            }
        }
    }

    /// Adds a camera (its id is the database's to choose) and, as COLMAP does, a one-camera rig; returns
    /// the camera's id.
    pub fn add_camera(
        &self,
        camera: &Camera,
        prior_focal_length: bool,
    ) -> Result<CameraId, PipelineError> {
        self.conn
            .execute(
                "INSERT INTO cameras (model, width, height, params, prior_focal_length) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![
                    camera.model.colmap_id(),
                    camera.width as i64,
                    camera.height as i64,
                    f64_blob(&camera.params),
                    prior_focal_length as i64
                ],
            )
            .map_err(|e| self.sql(e))?;
        let id = self.conn.last_insert_rowid();
        if self.has_rigs {
            self.conn
                .execute(
                    "INSERT INTO rigs (ref_sensor_id, ref_sensor_type) VALUES (?1, ?2)",
                    params![id, SENSOR_CAMERA],
                )
                .map_err(|e| self.sql(e))?;
        }
        u32::try_from(id)
            .map(CameraId)
            .map_err(|_| self.bad(format!("camera {id}"), "id beyond 32 bits"))
    }

    /// Adds an image of `camera_id` and, as COLMAP does, a frame of the camera's rig holding it.
    pub fn add_image(&self, name: &str, camera_id: CameraId) -> Result<ImageId, PipelineError> {
        self.conn
            .execute(
                "INSERT INTO images (name, camera_id) VALUES (?1, ?2)",
                params![name, camera_id.0],
            )
            .map_err(|e| self.sql(e))?;
        let id = self.conn.last_insert_rowid();
        if self.has_rigs {
            let rig: Option<i64> = self
                .conn
                .query_row(
                    "SELECT rig_id FROM rigs WHERE ref_sensor_id = ?1 AND ref_sensor_type = ?2",
                    params![camera_id.0, SENSOR_CAMERA],
                    |r| r.get(0),
                )
                .optional()
                .map_err(|e| self.sql(e))?;
            if let Some(rig) = rig {
                self.conn
                    .execute("INSERT INTO frames (rig_id) VALUES (?1)", params![rig])
                    .map_err(|e| self.sql(e))?;
                let frame = self.conn.last_insert_rowid();
                self.conn
                    .execute(
                        "INSERT INTO frame_data (frame_id, data_id, sensor_id, sensor_type) VALUES (?1, ?2, ?3, ?4)",
                        params![frame, id, camera_id.0, SENSOR_CAMERA],
                    )
                    .map_err(|e| self.sql(e))?;
            }
        }
        Ok(ImageId(id as u32))
    }

    /// Every camera, in id order; a row whose model, size or parameters do not make a camera is refused
    /// with its id.
    pub fn cameras(&self) -> Result<Vec<DatabaseCamera>, PipelineError> {
        let mut st = self
            .conn
            .prepare("SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras ORDER BY camera_id")
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, i64>(2)?,
                    r.get::<_, i64>(3)?,
                    r.get::<_, Option<Vec<u8>>>(4)?,
                    r.get::<_, i64>(5)?,
                ))
            })
            .map_err(|e| self.sql(e))?;
        let mut out = Vec::new();
        for row in rows {
            let (camera_id, model, w, h, blob, prior) = row.map_err(|e| self.sql(e))?;
            let what = || format!("camera {camera_id}");
            let blob = blob.unwrap_or_default();
            let params =
                f64s(&blob).ok_or_else(|| self.bad(what(), "params blob is not float64s"))?;
            let id =
                u32::try_from(camera_id).map_err(|_| self.bad(what(), "id is not a 32-bit id"))?;
            let (Ok(w), Ok(h)) = (u64::try_from(w), u64::try_from(h)) else {
                return Err(self.bad(what(), format!("size {w}x{h}")));
            };
            let camera = CameraModel::from_colmap_id(model)
                .and_then(|m| Camera::new(CameraId(id), m, w, h, params))
                .map_err(|e| self.bad(what(), e.to_string()))?;
            out.push(DatabaseCamera {
                camera,
                prior_focal_length: prior != 0,
            });
        }
        Ok(out)
    }

    fn image_row(r: &rusqlite::Row) -> rusqlite::Result<(i64, String, i64)> {
        Ok((r.get(0)?, r.get(1)?, r.get(2)?))
    }

    fn image_of(
        &self,
        (id, name, camera_id): (i64, String, i64),
    ) -> Result<DatabaseImage, PipelineError> {
        let (Ok(id), Ok(camera_id)) = (u32::try_from(id), u32::try_from(camera_id)) else {
            return Err(self.bad(
                format!("image {id} ({name})"),
                format!("camera id {camera_id} or image id not 32-bit"),
            ));
        };
        Ok(DatabaseImage {
            id: ImageId(id),
            name,
            camera_id: CameraId(camera_id),
        })
    }

    /// Every image, in id order.
    pub fn images(&self) -> Result<Vec<DatabaseImage>, PipelineError> {
        let mut st = self
            .conn
            .prepare("SELECT image_id, name, camera_id FROM images ORDER BY image_id")
            .map_err(|e| self.sql(e))?;
        let rows = st.query_map([], Self::image_row).map_err(|e| self.sql(e))?;
        let mut out = Vec::new();
        for row in rows {
            out.push(self.image_of(row.map_err(|e| self.sql(e))?)?);
        }
        Ok(out)
    }

    /// The image named `name`, if present.
    pub fn image_by_name(&self, name: &str) -> Result<Option<DatabaseImage>, PipelineError> {
        self.conn
            .query_row(
                "SELECT image_id, name, camera_id FROM images WHERE name = ?1",
                params![name],
                Self::image_row,
            )
            .optional()
            .map_err(|e| self.sql(e))?
            .map(|row| self.image_of(row))
            .transpose()
    }

    /// Writes (replaces) the keypoints of an image, 6 columns each.
    pub fn write_keypoints(
        &self,
        image_id: ImageId,
        keypoints: &[FeatureKeypoint],
    ) -> Result<(), PipelineError> {
        let mut blob = Vec::with_capacity(keypoints.len() * 24);
        for k in keypoints {
            for v in [k.x, k.y, k.a11, k.a12, k.a21, k.a22] {
                blob.extend_from_slice(&v.to_le_bytes());
            }
        }
        self.conn
            .execute(
                "INSERT OR REPLACE INTO keypoints (image_id, rows, cols, data) VALUES (?1, ?2, 6, ?3)",
                params![image_id.0, keypoints.len() as i64, blob],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// The keypoints of an image; COLMAP's 2- and 4-column forms (x, y[, scale, orientation]) are
    /// expanded. Empty when the image has none.
    pub fn read_keypoints(&self, image_id: ImageId) -> Result<Vec<FeatureKeypoint>, PipelineError> {
        let Some((rows, cols, blob)) =
            self.read_blob("keypoints", "image_id", image_id.0 as i64)?
        else {
            return Ok(Vec::new());
        };
        let what = || format!("keypoints of image {image_id}");
        if !matches!(cols, 2 | 4 | 6) || Some(blob.len()) != rows.checked_mul(cols * 4) {
            return Err(self.bad(
                what(),
                format!("{rows}x{cols} with a {}-byte blob", blob.len()),
            ));
        }
        let f: Vec<f32> = blob
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(f.chunks_exact(cols)
            .map(|r| match cols {
                6 => FeatureKeypoint {
                    x: r[0],
                    y: r[1],
                    a11: r[2],
                    a12: r[3],
                    a21: r[4],
                    a22: r[5],
                },
                4 => {
                    let (s, c) = r[3].sin_cos();
                    FeatureKeypoint {
                        x: r[0],
                        y: r[1],
                        a11: r[2] * c,
                        a12: -r[2] * s,
                        a21: r[2] * s,
                        a22: r[2] * c,
                    }
                }
                _ => FeatureKeypoint::at(r[0], r[1]),
            })
            .collect())
    }

    /// Writes (replaces) the uint8 SIFT descriptors of an image (`DESCRIPTOR_LEN` bytes each).
    pub fn write_descriptors(
        &self,
        image_id: ImageId,
        descriptors: &[u8],
    ) -> Result<(), PipelineError> {
        if !descriptors.len().is_multiple_of(DESCRIPTOR_LEN) {
            return Err(self.bad(
                format!("descriptors of image {image_id}"),
                format!(
                    "{} bytes is not a whole number of {DESCRIPTOR_LEN}-byte descriptors",
                    descriptors.len()
                ),
            ));
        }
        // type 0 is COLMAP's FeatureExtractorType::SIFT.
        self.conn
            .execute(
                "INSERT OR REPLACE INTO descriptors (image_id, type, rows, cols, data) VALUES (?1, 0, ?2, ?3, ?4)",
                params![image_id.0, (descriptors.len() / DESCRIPTOR_LEN) as i64, DESCRIPTOR_LEN as i64, descriptors],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    pub fn read_descriptors(&self, image_id: ImageId) -> Result<Vec<u8>, PipelineError> {
        let Some((rows, cols, blob)) =
            self.read_blob("descriptors", "image_id", image_id.0 as i64)?
        else {
            return Ok(Vec::new());
        };
        if cols != DESCRIPTOR_LEN || Some(blob.len()) != rows.checked_mul(cols) {
            return Err(self.bad(
                format!("descriptors of image {image_id}"),
                format!("{rows}x{cols} uint8 with a {}-byte blob", blob.len()),
            ));
        }
        Ok(blob)
    }

    /// Writes (replaces) the matches of a pair; `matches[k] = (index in a, index in b)`, swapped into
    /// COLMAP's (smaller id, larger id) order when needed.
    pub fn write_matches(
        &self,
        a: ImageId,
        b: ImageId,
        matches: &[(u32, u32)],
    ) -> Result<(), PipelineError> {
        let blob = pairs_blob(matches, a > b);
        self.conn
            .execute(
                "INSERT OR REPLACE INTO matches (pair_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
                params![pair_id(a, b), matches.len() as i64, blob],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// The matches of a pair, oriented as asked (`(index in a, index in b)`).
    pub fn read_matches(&self, a: ImageId, b: ImageId) -> Result<Vec<(u32, u32)>, PipelineError> {
        let id = pair_id(a, b);
        let Some((rows, cols, blob)) = self.read_blob("matches", "pair_id", id)? else {
            return Ok(Vec::new());
        };
        self.decode_pairs(
            rows,
            cols,
            &blob,
            a > b,
            format!("matches of pair ({a}, {b})"),
        )
    }

    /// Every pair with matches, smaller id first, in pair order.
    pub fn match_pairs(&self) -> Result<Vec<PairRow>, PipelineError> {
        self.pair_rows("matches")
    }

    /// Every verified pair (degenerate ones too, with 0 inliers), smaller id first, in pair order.
    pub fn two_view_geometry_pairs(&self) -> Result<Vec<PairRow>, PipelineError> {
        self.pair_rows("two_view_geometries")
    }

    fn pair_rows(&self, table: &str) -> Result<Vec<PairRow>, PipelineError> {
        let mut st = self
            .conn
            .prepare(&format!(
                "SELECT pair_id, rows FROM {table} ORDER BY pair_id"
            ))
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))
            .map_err(|e| self.sql(e))?;
        let mut out = Vec::new();
        for row in rows {
            let (pid, n) = row.map_err(|e| self.sql(e))?;
            let (image_a, image_b) = image_ids_from_pair_id(pid)
                .ok_or_else(|| self.bad(format!("{table} row {pid}"), "not a pair of image ids"))?;
            out.push(PairRow {
                image_a,
                image_b,
                num_matches: n.max(0) as usize,
            });
        }
        Ok(out)
    }

    /// Writes (replaces) a verified pair: the geometry's matches are `(index in a, index in b)` and its
    /// models map a to b; when `a > b` they are swapped, transposed (F, E), inverted (H, the pose) into
    /// COLMAP's order. The inlier counts and angle go to `cairn_two_view_stats`.
    pub fn write_two_view_geometry(
        &self,
        a: ImageId,
        b: ImageId,
        g: &PairGeometry,
    ) -> Result<(), PipelineError> {
        let swap = a > b;
        let blob = pairs_blob(&g.inlier_matches, swap);
        let f = g.f.map(|m| if swap { m.transpose() } else { m });
        let e = g.e.map(|m| if swap { m.transpose() } else { m });
        let h = match g.h {
            Some(m) if swap => m.try_inverse(),
            other => other,
        };
        let pose = g.cam2_from_cam1.map(|p| if swap { p.inverse() } else { p });
        let id = pair_id(a, b);
        self.conn
            .execute(
                "INSERT OR REPLACE INTO two_view_geometries (pair_id, rows, cols, data, config, F, E, H, qvec, tvec) \
                 VALUES (?1, ?2, 2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                params![
                    id,
                    g.inlier_matches.len() as i64,
                    blob,
                    colmap_config_id(g.configuration),
                    f.map(|m| f64_blob(&row_major(&m))),
                    e.map(|m| f64_blob(&row_major(&m))),
                    h.map(|m| f64_blob(&row_major(&m))),
                    pose.map(|p| f64_blob(&quat_to_wxyz(&p.rotation))),
                    pose.map(|p| f64_blob(p.translation.as_slice())),
                ],
            )
            .map_err(|e| self.sql(e))?;
        if !self.has_stats.get() {
            self.conn
                .execute_batch(CAIRN_SCHEMA)
                .map_err(|e| self.sql(e))?;
            self.has_stats.set(true);
        }
        match g.inlier_counts {
            Some(c) => self.conn.execute(
                "INSERT OR REPLACE INTO cairn_two_view_stats (pair_id, num_inliers_e, num_inliers_f, num_inliers_h, median_tri_angle_deg) \
                 VALUES (?1, ?2, ?3, ?4, ?5)",
                params![id, c.e as i64, c.f as i64, c.h as i64, g.median_tri_angle_deg],
            ),
            None => self.conn.execute(
                "DELETE FROM cairn_two_view_stats WHERE pair_id = ?1",
                params![id],
            ),
        }
        .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// A verified pair, its matches and models oriented from a to b (either order).
    pub fn read_two_view_geometry(
        &self,
        a: ImageId,
        b: ImageId,
    ) -> Result<Option<PairGeometry>, PipelineError> {
        let id = pair_id(a, b);
        type Row = (i64, i64, Option<Vec<u8>>, i64, [Option<Vec<u8>>; 5]);
        let row: Option<Row> = self
            .conn
            .query_row(
                "SELECT rows, cols, data, config, F, E, H, qvec, tvec FROM two_view_geometries WHERE pair_id = ?1",
                params![id],
                |r| {
                    Ok((
                        r.get(0)?,
                        r.get(1)?,
                        r.get(2)?,
                        r.get(3)?,
                        [r.get(4)?, r.get(5)?, r.get(6)?, r.get(7)?, r.get(8)?],
                    ))
                },
            )
            .optional()
            .map_err(|e| self.sql(e))?;
        let Some((rows, cols, data, config, [f, e, h, q, t])) = row else {
            return Ok(None);
        };
        let what = || format!("two-view geometry of pair ({a}, {b})");
        let swap = a > b;
        let inlier_matches = self.decode_pairs(
            rows.max(0) as usize,
            cols.max(0) as usize,
            &data.unwrap_or_default(),
            swap,
            what(),
        )?;
        let configuration = config_from_colmap_id(config)
            .ok_or_else(|| self.bad(what(), format!("unknown config {config}")))?;
        let fixed = |b: Option<Vec<u8>>,
                     name: &str,
                     len: usize|
         -> Result<Option<Vec<f64>>, PipelineError> {
            match b {
                None => Ok(None),
                Some(b) if b.is_empty() => Ok(None),
                Some(b) => match f64s(&b) {
                    Some(v) if v.len() == len => Ok(Some(v)),
                    _ => Err(self.bad(what(), format!("{name} blob is not {len} float64s"))),
                },
            }
        };
        let m3 = |v: Option<Vec<f64>>| v.map(|v| Matrix3::from_row_slice(&v));
        let (f, e, h) = (
            m3(fixed(f, "F", 9)?),
            m3(fixed(e, "E", 9)?),
            m3(fixed(h, "H", 9)?),
        );
        let pose = match (fixed(q, "qvec", 4)?, fixed(t, "tvec", 3)?) {
            (Some(q), Some(t)) => {
                let rotation = quat_from_wxyz([q[0], q[1], q[2], q[3]])
                    .map_err(|e| self.bad(what(), format!("qvec: {e}")))?;
                Some(Rigid3::new(rotation, Vector3::new(t[0], t[1], t[2])))
            }
            _ => None,
        };
        let stats: Option<(i64, i64, i64, Option<f64>)> = if !self.has_stats.get() {
            None
        } else {
            self.conn
                .query_row(
                    "SELECT num_inliers_e, num_inliers_f, num_inliers_h, median_tri_angle_deg FROM cairn_two_view_stats WHERE pair_id = ?1",
                    params![id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )
                .optional()
                .map_err(|e| self.sql(e))?
        };
        let count = |v: i64| v.max(0) as usize;
        Ok(Some(PairGeometry {
            configuration,
            inlier_matches,
            f: f.map(|m| if swap { m.transpose() } else { m }),
            e: e.map(|m| if swap { m.transpose() } else { m }),
            h: if swap {
                h.and_then(|m| m.try_inverse())
            } else {
                h
            },
            cam2_from_cam1: pose.map(|p| if swap { p.inverse() } else { p }),
            median_tri_angle_deg: stats.and_then(|s| s.3),
            inlier_counts: stats.map(|(e, f, h, _)| InlierCounts {
                e: count(e),
                f: count(f),
                h: count(h),
            }),
        }))
    }

    fn read_blob(
        &self,
        table: &str,
        key: &str,
        id: i64,
    ) -> Result<Option<(usize, usize, Vec<u8>)>, PipelineError> {
        let row: Option<(i64, i64, Option<Vec<u8>>)> = self
            .conn
            .query_row(
                &format!("SELECT rows, cols, data FROM {table} WHERE {key} = ?1"),
                params![id],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()
            .map_err(|e| self.sql(e))?;
        Ok(row.map(|(r, c, d)| (r.max(0) as usize, c.max(0) as usize, d.unwrap_or_default())))
    }

    fn decode_pairs(
        &self,
        rows: usize,
        cols: usize,
        blob: &[u8],
        swap: bool,
        what: String,
    ) -> Result<Vec<(u32, u32)>, PipelineError> {
        if rows == 0 {
            return Ok(Vec::new());
        }
        if cols != 2 || Some(blob.len()) != rows.checked_mul(8) {
            return Err(self.bad(
                what,
                format!("{rows}x{cols} uint32 with a {}-byte blob", blob.len()),
            ));
        }
        Ok(blob
            .chunks_exact(8)
            .map(|c| {
                let a = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                let b = u32::from_le_bytes([c[4], c[5], c[6], c[7]]);
                if swap { (b, a) } else { (a, b) }
            })
            .collect())
    }
}

fn f64_blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The float64s of a blob, `None` when its length is not a multiple of 8.
fn f64s(blob: &[u8]) -> Option<Vec<f64>> {
    if !blob.len().is_multiple_of(8) {
        return None;
    }
    Some(
        blob.chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect(),
    )
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

fn pairs_blob(m: &[(u32, u32)], swap: bool) -> Vec<u8> {
    let mut blob = Vec::with_capacity(m.len() * 8);
    for &(a, b) in m {
        let (a, b) = if swap { (b, a) } else { (a, b) };
        blob.extend_from_slice(&a.to_le_bytes());
        blob.extend_from_slice(&b.to_le_bytes());
    }
    blob
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_id_is_colmaps() {
        assert_eq!(pair_id(ImageId(1), ImageId(2)), 2147483649);
        assert_eq!(pair_id(ImageId(2), ImageId(1)), 2147483649);
        assert_eq!(
            image_ids_from_pair_id(pair_id(ImageId(7), ImageId(3))),
            Some((ImageId(3), ImageId(7)))
        );
    }

    #[test]
    fn configurations_round_trip_through_colmaps_numbers() {
        use TwoViewConfiguration::*;
        for c in [
            Degenerate,
            Calibrated,
            Uncalibrated,
            Planar,
            Panoramic,
            PlanarOrPanoramic,
        ] {
            assert_eq!(config_from_colmap_id(colmap_config_id(c)), Some(c));
        }
        assert_eq!(config_from_colmap_id(9), None);
    }
}
