//! The features and matches database in COLMAP's SQLite schema (COLMAP 4: with rigs and frames), so that
//! COLMAP's mapper runs on what Cairn writes and Cairn reads what COLMAP wrote.
//!
//! Blobs are little-endian, row-major: keypoints `rows x 6` float32 `(x, y, a11, a12, a21, a22)` in COLMAP's
//! pixel convention (first pixel centre at (0.5, 0.5)), descriptors `rows x 128` uint8, matches and inlier
//! matches `rows x 2` uint32 in the order (smaller image id, larger image id), camera parameters and the
//! two-view matrices float64 (3x3 row-major, quaternion w, x, y, z).

use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags, OptionalExtension, params};

use crate::FeaturesError;
use crate::sift::DESCRIPTOR_LEN;

/// COLMAP's bound on image ids, the multiplier of [`pair_id`].
pub const MAX_NUM_IMAGES: i64 = 2_147_483_647;

/// COLMAP's `pair_id` of two image ids: symmetric, `MAX_NUM_IMAGES · min + max`.
pub fn pair_id(image_id1: i64, image_id2: i64) -> i64 {
    let (a, b) = if image_id1 <= image_id2 {
        (image_id1, image_id2)
    } else {
        (image_id2, image_id1)
    };
    MAX_NUM_IMAGES * a + b
}

/// The two image ids of a `pair_id`, smaller first.
pub fn image_ids_from_pair_id(pair_id: i64) -> (i64, i64) {
    (pair_id / MAX_NUM_IMAGES, pair_id % MAX_NUM_IMAGES)
}

/// COLMAP's `TwoViewGeometry::ConfigurationType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum TwoViewConfig {
    Undefined = 0,
    Degenerate = 1,
    Calibrated = 2,
    Uncalibrated = 3,
    Planar = 4,
    Panoramic = 5,
    PlanarOrPanoramic = 6,
    Watermark = 7,
    Multiple = 8,
}

impl TwoViewConfig {
    pub fn from_i64(v: i64) -> Option<Self> {
        use TwoViewConfig::*;
        Some(match v {
            0 => Undefined,
            1 => Degenerate,
            2 => Calibrated,
            3 => Uncalibrated,
            4 => Planar,
            5 => Panoramic,
            6 => PlanarOrPanoramic,
            7 => Watermark,
            8 => Multiple,
            _ => return None,
        })
    }
}

/// A verified pair: inlier matches (indices into the smaller id's and the larger id's keypoints), the
/// configuration, and whichever models were estimated.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometry {
    pub inlier_matches: Vec<[u32; 2]>,
    pub config: TwoViewConfig,
    /// Row-major 3x3 fundamental matrix, `x2ᵀ F x1 = 0`.
    pub f: Option<[f64; 9]>,
    pub e: Option<[f64; 9]>,
    /// Row-major homography, `x2 ~ H x1`.
    pub h: Option<[f64; 9]>,
    /// Relative pose `cam2_from_cam1`: quaternion (w, x, y, z) and translation.
    pub qvec: Option<[f64; 4]>,
    pub tvec: Option<[f64; 3]>,
}

/// A camera row.
#[derive(Debug, Clone, PartialEq)]
pub struct DbCamera {
    pub camera_id: i64,
    /// COLMAP model id (`cairn_core::CameraModel::colmap_id`).
    pub model: i32,
    pub width: u64,
    pub height: u64,
    pub params: Vec<f64>,
    pub prior_focal_length: bool,
}

/// An image row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DbImage {
    pub image_id: i64,
    pub name: String,
    pub camera_id: i64,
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
    pub fn open(path: &Path) -> Result<Self, FeaturesError> {
        let existed = path.exists();
        let sql = |source| FeaturesError::Sqlite {
            path: path.to_path_buf(),
            source,
        };
        let refuse = |reason: String| FeaturesError::NotColmapDatabase {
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
        Ok(Self {
            conn,
            path: path.to_path_buf(),
            has_rigs,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sql(&self, source: rusqlite::Error) -> FeaturesError {
        FeaturesError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    fn bad(&self, what: String, reason: impl Into<String>) -> FeaturesError {
        FeaturesError::BadRecord {
            path: self.path.clone(),
            what,
            reason: reason.into(),
        }
    }

    /// Runs `f` in one transaction (one fsync for many writes); rolled back if `f` fails.
    pub fn transaction<T>(
        &mut self,
        f: impl FnOnce(&Database) -> Result<T, FeaturesError>,
    ) -> Result<T, FeaturesError> {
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

    /// Adds a camera and, as COLMAP does, a one-camera rig; returns the camera id.
    pub fn add_camera(
        &self,
        model: i32,
        width: u64,
        height: u64,
        params: &[f64],
        prior_focal_length: bool,
    ) -> Result<i64, FeaturesError> {
        self.conn
            .execute(
                "INSERT INTO cameras (model, width, height, params, prior_focal_length) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![model, width as i64, height as i64, f64_blob(params), prior_focal_length as i64],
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
        Ok(id)
    }

    /// Adds an image of `camera_id` and, as COLMAP does, a frame of the camera's rig holding it.
    pub fn add_image(&self, name: &str, camera_id: i64) -> Result<i64, FeaturesError> {
        self.conn
            .execute(
                "INSERT INTO images (name, camera_id) VALUES (?1, ?2)",
                params![name, camera_id],
            )
            .map_err(|e| self.sql(e))?;
        let id = self.conn.last_insert_rowid();
        if self.has_rigs {
            let rig: Option<i64> = self
                .conn
                .query_row(
                    "SELECT rig_id FROM rigs WHERE ref_sensor_id = ?1 AND ref_sensor_type = ?2",
                    params![camera_id, SENSOR_CAMERA],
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
                        params![frame, id, camera_id, SENSOR_CAMERA],
                    )
                    .map_err(|e| self.sql(e))?;
            }
        }
        Ok(id)
    }

    pub fn cameras(&self) -> Result<Vec<DbCamera>, FeaturesError> {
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
            let blob = blob.unwrap_or_default();
            if blob.len() % 8 != 0 {
                return Err(self.bad(format!("camera {camera_id}"), "params blob is not float64s"));
            }
            out.push(DbCamera {
                camera_id,
                model: model as i32,
                width: w.max(0) as u64,
                height: h.max(0) as u64,
                params: blob
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
                prior_focal_length: prior != 0,
            });
        }
        Ok(out)
    }

    pub fn images(&self) -> Result<Vec<DbImage>, FeaturesError> {
        let mut st = self
            .conn
            .prepare("SELECT image_id, name, camera_id FROM images ORDER BY image_id")
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| {
                Ok(DbImage {
                    image_id: r.get(0)?,
                    name: r.get(1)?,
                    camera_id: r.get(2)?,
                })
            })
            .map_err(|e| self.sql(e))?;
        rows.collect::<rusqlite::Result<Vec<_>>>()
            .map_err(|e| self.sql(e))
    }

    /// The image named `name`, if present.
    pub fn image_by_name(&self, name: &str) -> Result<Option<DbImage>, FeaturesError> {
        self.conn
            .query_row(
                "SELECT image_id, name, camera_id FROM images WHERE name = ?1",
                params![name],
                |r| {
                    Ok(DbImage {
                        image_id: r.get(0)?,
                        name: r.get(1)?,
                        camera_id: r.get(2)?,
                    })
                },
            )
            .optional()
            .map_err(|e| self.sql(e))
    }

    /// Writes (replaces) the keypoints of an image, 6 columns each.
    pub fn write_keypoints(
        &self,
        image_id: i64,
        keypoints: &[[f32; 6]],
    ) -> Result<(), FeaturesError> {
        let mut blob = Vec::with_capacity(keypoints.len() * 24);
        for k in keypoints {
            for v in k {
                blob.extend_from_slice(&v.to_le_bytes());
            }
        }
        self.conn
            .execute(
                "INSERT OR REPLACE INTO keypoints (image_id, rows, cols, data) VALUES (?1, ?2, 6, ?3)",
                params![image_id, keypoints.len() as i64, blob],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// The keypoints of an image as 6 columns; COLMAP's 2- and 4-column forms (x, y[, scale, orientation])
    /// are expanded. Empty when the image has none.
    pub fn read_keypoints(&self, image_id: i64) -> Result<Vec<[f32; 6]>, FeaturesError> {
        let Some((rows, cols, blob)) = self.read_blob("keypoints", "image_id", image_id)? else {
            return Ok(Vec::new());
        };
        let what = || format!("keypoints of image {image_id}");
        if !matches!(cols, 2 | 4 | 6) || blob.len() != rows * cols * 4 {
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
                6 => [r[0], r[1], r[2], r[3], r[4], r[5]],
                4 => {
                    let (s, c) = r[3].sin_cos();
                    [r[0], r[1], r[2] * c, -r[2] * s, r[2] * s, r[2] * c]
                }
                _ => [r[0], r[1], 1.0, 0.0, 0.0, 1.0],
            })
            .collect())
    }

    /// Writes (replaces) the uint8 SIFT descriptors of an image (`DESCRIPTOR_LEN` bytes each).
    pub fn write_descriptors(
        &self,
        image_id: i64,
        descriptors: &[u8],
    ) -> Result<(), FeaturesError> {
        if !descriptors.len().is_multiple_of(DESCRIPTOR_LEN) {
            return Err(FeaturesError::BadDescriptorLength {
                len: descriptors.len(),
            });
        }
        // type 0 is COLMAP's FeatureExtractorType::SIFT.
        self.conn
            .execute(
                "INSERT OR REPLACE INTO descriptors (image_id, type, rows, cols, data) VALUES (?1, 0, ?2, ?3, ?4)",
                params![image_id, (descriptors.len() / DESCRIPTOR_LEN) as i64, DESCRIPTOR_LEN as i64, descriptors],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    pub fn read_descriptors(&self, image_id: i64) -> Result<Vec<u8>, FeaturesError> {
        let Some((rows, cols, blob)) = self.read_blob("descriptors", "image_id", image_id)? else {
            return Ok(Vec::new());
        };
        if cols != DESCRIPTOR_LEN || blob.len() != rows * cols {
            return Err(self.bad(
                format!("descriptors of image {image_id}"),
                format!("{rows}x{cols} uint8 with a {}-byte blob", blob.len()),
            ));
        }
        Ok(blob)
    }

    /// Writes (replaces) the matches of a pair; `matches[k] = [index in image_id1, index in image_id2]`,
    /// swapped into COLMAP's (smaller id, larger id) order when needed.
    pub fn write_matches(
        &self,
        image_id1: i64,
        image_id2: i64,
        matches: &[[u32; 2]],
    ) -> Result<(), FeaturesError> {
        let blob = pairs_blob(matches, image_id1 > image_id2);
        self.conn
            .execute(
                "INSERT OR REPLACE INTO matches (pair_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
                params![pair_id(image_id1, image_id2), matches.len() as i64, blob],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// The matches of a pair, oriented as asked (`[index in image_id1, index in image_id2]`).
    pub fn read_matches(
        &self,
        image_id1: i64,
        image_id2: i64,
    ) -> Result<Vec<[u32; 2]>, FeaturesError> {
        let id = pair_id(image_id1, image_id2);
        let Some((rows, cols, blob)) = self.read_blob("matches", "pair_id", id)? else {
            return Ok(Vec::new());
        };
        self.decode_pairs(
            rows,
            cols,
            &blob,
            image_id1 > image_id2,
            format!("matches of pair {id}"),
        )
    }

    /// Every pair with matches, as (image_id1 < image_id2, number of matches).
    pub fn match_pairs(&self) -> Result<Vec<(i64, i64, usize)>, FeaturesError> {
        self.pair_rows("matches")
    }

    /// Every verified pair, as (image_id1 < image_id2, number of inlier matches).
    pub fn two_view_geometry_pairs(&self) -> Result<Vec<(i64, i64, usize)>, FeaturesError> {
        self.pair_rows("two_view_geometries")
    }

    fn pair_rows(&self, table: &str) -> Result<Vec<(i64, i64, usize)>, FeaturesError> {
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
            let (a, b) = image_ids_from_pair_id(pid);
            out.push((a, b, n.max(0) as usize));
        }
        Ok(out)
    }

    /// Writes (replaces) a verified pair; matches as `[index in image_id1, index in image_id2]`. The models
    /// are taken to map image_id1 to image_id2; when image_id1 > image_id2 they are inverted/transposed
    /// into COLMAP's order.
    pub fn write_two_view_geometry(
        &self,
        image_id1: i64,
        image_id2: i64,
        g: &TwoViewGeometry,
    ) -> Result<(), FeaturesError> {
        let swap = image_id1 > image_id2;
        let blob = pairs_blob(&g.inlier_matches, swap);
        let f = g.f.map(|m| if swap { transpose(&m) } else { m });
        let e = g.e.map(|m| if swap { transpose(&m) } else { m });
        let h = match g.h {
            Some(m) if swap => invert3(&m),
            other => other,
        };
        // The relative pose is only stored in COLMAP's order; a swapped pair drops it rather than risk a
        // wrong inversion convention (COLMAP re-estimates it from E).
        let (q, t) = if swap { (None, None) } else { (g.qvec, g.tvec) };
        self.conn
            .execute(
                "INSERT OR REPLACE INTO two_view_geometries (pair_id, rows, cols, data, config, F, E, H, qvec, tvec) \
                 VALUES (?1, ?2, 2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                params![
                    pair_id(image_id1, image_id2),
                    g.inlier_matches.len() as i64,
                    blob,
                    g.config as i32,
                    f.map(|m| f64_blob(&m)),
                    e.map(|m| f64_blob(&m)),
                    h.map(|m| f64_blob(&m)),
                    q.map(|m| f64_blob(&m)),
                    t.map(|m| f64_blob(&m)),
                ],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// A verified pair in COLMAP's order (`image_id1 < image_id2` is required for the models to map 1 to 2;
    /// the matches are oriented as asked either way).
    pub fn read_two_view_geometry(
        &self,
        image_id1: i64,
        image_id2: i64,
    ) -> Result<Option<TwoViewGeometry>, FeaturesError> {
        let id = pair_id(image_id1, image_id2);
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
        let what = || format!("two-view geometry of pair {id}");
        let inlier_matches = self.decode_pairs(
            rows.max(0) as usize,
            cols.max(0) as usize,
            &data.unwrap_or_default(),
            image_id1 > image_id2,
            what(),
        )?;
        let config = TwoViewConfig::from_i64(config)
            .ok_or_else(|| self.bad(what(), format!("unknown config {config}")))?;
        let fixed = |b: Option<Vec<u8>>, name: &str| -> Result<Option<Vec<f64>>, FeaturesError> {
            match b {
                None => Ok(None),
                Some(b) if b.is_empty() => Ok(None),
                Some(b) if b.len() % 8 == 0 => Ok(Some(
                    b.chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                        .collect(),
                )),
                Some(_) => Err(self.bad(what(), format!("{name} blob is not float64s"))),
            }
        };
        let m9 = |v: Option<Vec<f64>>| v.and_then(|v| <[f64; 9]>::try_from(v).ok());
        Ok(Some(TwoViewGeometry {
            inlier_matches,
            config,
            f: m9(fixed(f, "F")?),
            e: m9(fixed(e, "E")?),
            h: m9(fixed(h, "H")?),
            qvec: fixed(q, "qvec")?.and_then(|v| <[f64; 4]>::try_from(v).ok()),
            tvec: fixed(t, "tvec")?.and_then(|v| <[f64; 3]>::try_from(v).ok()),
        }))
    }

    fn read_blob(
        &self,
        table: &str,
        key: &str,
        id: i64,
    ) -> Result<Option<(usize, usize, Vec<u8>)>, FeaturesError> {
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
    ) -> Result<Vec<[u32; 2]>, FeaturesError> {
        if rows == 0 {
            return Ok(Vec::new());
        }
        if cols != 2 || blob.len() != rows * 8 {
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
                if swap { [b, a] } else { [a, b] }
            })
            .collect())
    }
}

fn f64_blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn pairs_blob(m: &[[u32; 2]], swap: bool) -> Vec<u8> {
    let mut blob = Vec::with_capacity(m.len() * 8);
    for &[a, b] in m {
        let (a, b) = if swap { (b, a) } else { (a, b) };
        blob.extend_from_slice(&a.to_le_bytes());
        blob.extend_from_slice(&b.to_le_bytes());
    }
    blob
}

fn transpose(m: &[f64; 9]) -> [f64; 9] {
    [m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]]
}

fn invert3(m: &[f64; 9]) -> Option<[f64; 9]> {
    let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
        + m[2] * (m[3] * m[7] - m[4] * m[6]);
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let i = 1.0 / det;
    Some([
        (m[4] * m[8] - m[5] * m[7]) * i,
        (m[2] * m[7] - m[1] * m[8]) * i,
        (m[1] * m[5] - m[2] * m[4]) * i,
        (m[5] * m[6] - m[3] * m[8]) * i,
        (m[0] * m[8] - m[2] * m[6]) * i,
        (m[2] * m[3] - m[0] * m[5]) * i,
        (m[3] * m[7] - m[4] * m[6]) * i,
        (m[1] * m[6] - m[0] * m[7]) * i,
        (m[0] * m[4] - m[1] * m[3]) * i,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_id_is_colmaps() {
        assert_eq!(pair_id(1, 2), 2147483649);
        assert_eq!(pair_id(2, 1), 2147483649);
        assert_eq!(image_ids_from_pair_id(pair_id(7, 3)), (3, 7));
    }

    #[test]
    fn invert_is_inverse() {
        let m = [2.0, 0.5, 1.0, 0.1, 1.5, -3.0, 1e-3, 2e-4, 1.0];
        let i = invert3(&m).unwrap();
        for r in 0..3 {
            for c in 0..3 {
                let v: f64 = (0..3).map(|k| m[r * 3 + k] * i[k * 3 + c]).sum();
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }
}
