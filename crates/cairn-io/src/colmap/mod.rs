//! COLMAP sparse models: `cameras`, `images` and `points3D`, as `.txt` or `.bin`.
//!
//! The formats are COLMAP's (`src/colmap/scene/reconstruction_io.cc`): little-endian binary with `u64`
//! counts, `u32` camera and image ids, `u64` point ids (`u64::MAX` for "no point", written `-1` in text),
//! quaternions (w, x, y, z) of `cam_from_world`, and pixels with the first pixel's centre at (0.5, 0.5),
//! which is Cairn's own convention, so nothing is converted. Only registered images are written, as COLMAP
//! does. Containers keep file order, so an unchanged model converted text ↔ binary comes back byte for byte.
//!
//! The dense workspace's own files: depth and normal maps ([`DenseMap`], [`read_dense_map`]), the fused
//! cloud's visibility ([`read_fusion_visibility`]), and `patch-match.cfg` and `fusion.cfg`
//! ([`read_patch_match_config`], [`read_fusion_config`]), each with its writer.

mod binary;
mod dense;
mod text;

use std::path::{Path, PathBuf};

use std::collections::{HashMap, HashSet};

use cairn_core::{Camera, CameraId, ImageId, Point3DId};
use cairn_scene::{Image, Point3D, Reconstruction};

use crate::IoError;

pub use binary::{read_binary, read_cameras_binary, read_points3d_binary, write_binary};
pub use dense::{
    DenseMap, read_dense_map, read_dense_map_header, read_fusion_config, read_fusion_visibility,
    read_patch_match_config, write_dense_map, write_fusion_config, write_fusion_visibility,
    write_patch_match_config,
};
pub use text::{read_cameras_text, read_points3d_text, read_text, write_text};

/// Text (`.txt`) or binary (`.bin`) model files.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFormat {
    Text,
    Binary,
}

impl ModelFormat {
    fn extension(self) -> &'static str {
        match self {
            ModelFormat::Text => "txt",
            ModelFormat::Binary => "bin",
        }
    }

    /// The paths of the three files in `dir`.
    pub fn paths(self, dir: &Path) -> [PathBuf; 3] {
        let ext = self.extension();
        ["cameras", "images", "points3D"].map(|n| dir.join(format!("{n}.{ext}")))
    }
}

/// Which format the model in `dir` is in: binary when all three `.bin` files exist, else text when all
/// three `.txt` files do.
pub fn detect_format(dir: &Path) -> Result<ModelFormat, IoError> {
    for format in [ModelFormat::Binary, ModelFormat::Text] {
        if format.paths(dir).iter().all(|p| p.is_file()) {
            return Ok(format);
        }
    }
    Err(IoError::Invalid {
        path: dir.to_path_buf(),
        message:
            "no COLMAP model here: expected cameras, images and points3D, all .bin or all .txt"
                .into(),
    })
}

/// Reads the model in `dir`, in the format found there (binary first).
pub fn read_model(dir: &Path) -> Result<Reconstruction, IoError> {
    match detect_format(dir)? {
        ModelFormat::Binary => read_binary(dir),
        ModelFormat::Text => read_text(dir),
    }
}

/// Writes the model into `dir` (created if missing), each file atomically.
pub fn write_model(rec: &Reconstruction, dir: &Path, format: ModelFormat) -> Result<(), IoError> {
    std::fs::create_dir_all(dir).map_err(|e| IoError::io(dir, e))?;
    check_writable(rec, dir)?;
    match format {
        ModelFormat::Binary => write_binary(rec, dir),
        ModelFormat::Text => write_text(rec, dir),
    }
}

/// Refuses models that the formats cannot hold: non-finite numbers, names with line breaks or NUL.
fn check_writable(rec: &Reconstruction, dir: &Path) -> Result<(), IoError> {
    let invalid = |message: String| IoError::Invalid {
        path: dir.to_path_buf(),
        message,
    };
    for cam in rec.cameras() {
        if let Some(v) = cam.params.iter().find(|v| !v.is_finite()) {
            return Err(invalid(format!(
                "camera {}: parameter {v} is not finite",
                cam.id
            )));
        }
    }
    for image in rec.registered_images() {
        if !image.cam_from_world.is_finite() {
            return Err(invalid(format!("image {}: pose is not finite", image.id())));
        }
        if image.name.is_empty() || image.name.contains(['\n', '\r', '\0']) {
            return Err(invalid(format!(
                "image {}: name {:?} is empty or holds a line break or NUL",
                image.id(),
                image.name
            )));
        }
        if let Some(p) = image
            .points2d()
            .iter()
            .find(|p| !p.xy.iter().all(|v| v.is_finite()))
        {
            return Err(invalid(format!(
                "image {}: keypoint {:?} is not finite",
                image.id(),
                p.xy
            )));
        }
    }
    for (id, p) in rec.points3d() {
        if !p.xyz.iter().all(|v| v.is_finite()) || !p.error.is_finite() {
            return Err(invalid(format!(
                "point {id}: position or error is not finite"
            )));
        }
    }
    Ok(())
}

/// The three readers of one format run in order, each checked against what the one before read, then the
/// model's consistency as a whole.
pub(crate) fn read_parts(
    [cam_path, img_path, pts_path]: [PathBuf; 3],
    read_cameras: fn(&Path) -> Result<Vec<Camera>, IoError>,
    read_images: fn(&Path, &HashSet<CameraId>) -> Result<Vec<Image>, IoError>,
    read_points: PointsReader,
) -> Result<Reconstruction, IoError> {
    let cameras = read_cameras(&cam_path)?;
    let camera_ids: HashSet<CameraId> = cameras.iter().map(|c| c.id).collect();
    let images = read_images(&img_path, &camera_ids)?;
    let num_points2d: HashMap<ImageId, usize> = images
        .iter()
        .map(|i| (i.id(), i.points2d().len()))
        .collect();
    let points = read_points(&pts_path, Some(&num_points2d))?;
    Reconstruction::from_parts(cameras, images, points).map_err(|source| IoError::Inconsistent {
        path: pts_path,
        source,
    })
}

type PointsReader =
    fn(&Path, Option<&HashMap<ImageId, usize>>) -> Result<Vec<(Point3DId, Point3D)>, IoError>;

/// Bytes or lines left to read must hold at least `count` records of `min_size` bytes: guards against
/// allocating for a corrupt count.
pub(crate) fn plausible_count(count: u64, min_size: u64, remaining: u64) -> bool {
    count.checked_mul(min_size).is_some_and(|n| n <= remaining)
}
