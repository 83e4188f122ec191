//! COLMAP's binary model: little-endian, `u64` counts, records back to back.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::Path;

use cairn_core::rotation::{quat_from_wxyz, quat_to_wxyz};
use cairn_core::{Camera, CameraId, CameraModel, ImageId, Point3DId, Rigid3, Vector2, Vector3};
use cairn_scene::{Image, Point2D, Point3D, Reconstruction, TrackElement};

use super::{ModelFormat, plausible_count};
use crate::{IoError, write_atomic};

/// COLMAP's `kInvalidPoint3DId`: a keypoint that observes no point.
const INVALID_POINT3D_ID: u64 = u64::MAX;

/// Reads `cameras.bin`, `images.bin` and `points3D.bin` from `dir`.
pub fn read_binary(dir: &Path) -> Result<Reconstruction, IoError> {
    super::read_parts(
        ModelFormat::Binary.paths(dir),
        read_cameras_binary,
        read_images,
        read_points3d_binary,
    )
}

/// A read position in a file's bytes; every error names the file and the byte offset.
pub(super) struct Reader<'a> {
    pub(super) path: &'a Path,
    pub(super) data: &'a [u8],
    pub(super) pos: usize,
}

impl<'a> Reader<'a> {
    pub(super) fn err_at(&self, offset: usize, message: String) -> IoError {
        IoError::Binary {
            path: self.path.to_path_buf(),
            offset: offset as u64,
            message,
        }
    }

    fn take<const N: usize>(
        &mut self,
        what: impl std::fmt::Display + Copy,
    ) -> Result<[u8; N], IoError> {
        let bytes = self
            .data
            .get(self.pos..self.pos + N)
            .and_then(|b| <[u8; N]>::try_from(b).ok())
            .ok_or_else(|| {
                self.err_at(
                    self.pos,
                    format!(
                        "the file ends ({} bytes) while reading {what} ({N} bytes)",
                        self.data.len()
                    ),
                )
            })?;
        self.pos += N;
        Ok(bytes)
    }

    fn u8(&mut self, what: impl std::fmt::Display + Copy) -> Result<u8, IoError> {
        Ok(self.take::<1>(what)?[0])
    }
    pub(super) fn u32(&mut self, what: impl std::fmt::Display + Copy) -> Result<u32, IoError> {
        Ok(u32::from_le_bytes(self.take(what)?))
    }
    fn i32(&mut self, what: impl std::fmt::Display + Copy) -> Result<i32, IoError> {
        Ok(i32::from_le_bytes(self.take(what)?))
    }
    pub(super) fn u64(&mut self, what: impl std::fmt::Display + Copy) -> Result<u64, IoError> {
        Ok(u64::from_le_bytes(self.take(what)?))
    }
    fn f64(&mut self, what: impl std::fmt::Display + Copy) -> Result<f64, IoError> {
        let at = self.pos;
        let v = f64::from_le_bytes(self.take(what)?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err_at(at, format!("{what} is {v}, not a finite number")))
        }
    }

    /// A NUL-terminated UTF-8 string.
    fn cstr(&mut self, what: impl std::fmt::Display + Copy) -> Result<String, IoError> {
        let start = self.pos;
        let len = self.data[start..]
            .iter()
            .position(|&b| b == 0)
            .ok_or_else(|| {
                self.err_at(
                    start,
                    format!("{what} has no terminating NUL before the end of the file"),
                )
            })?;
        let s = std::str::from_utf8(&self.data[start..start + len])
            .map_err(|_| self.err_at(start, format!("{what} is not valid UTF-8")))?;
        if s.is_empty() {
            return Err(self.err_at(start, format!("{what} is empty")));
        }
        self.pos = start + len + 1;
        Ok(s.to_string())
    }

    /// A record count, checked against the bytes left (each record takes at least `min_size`).
    pub(super) fn count(
        &mut self,
        what: impl std::fmt::Display + Copy,
        min_size: u64,
    ) -> Result<usize, IoError> {
        let at = self.pos;
        let n = self.u64(what)?;
        let remaining = (self.data.len() - self.pos) as u64;
        if !plausible_count(n, min_size, remaining) {
            return Err(self.err_at(
                at,
                format!("{what} is {n}, but only {remaining} bytes follow (at least {min_size} per record)"),
            ));
        }
        Ok(n as usize)
    }

    pub(super) fn finish(&self) -> Result<(), IoError> {
        if self.pos == self.data.len() {
            Ok(())
        } else {
            Err(self.err_at(
                self.pos,
                format!(
                    "{} bytes follow the last record",
                    self.data.len() - self.pos
                ),
            ))
        }
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|e| IoError::io(path, e))
}

/// Reads a `cameras.bin` file alone.
pub fn read_cameras_binary(path: &Path) -> Result<Vec<Camera>, IoError> {
    let data = read_file(path)?;
    let mut r = Reader {
        path,
        data: &data,
        pos: 0,
    };
    // id, model, width, height and at least three parameters.
    let n = r.count("the number of cameras", 4 + 4 + 8 + 8 + 3 * 8)?;
    let mut cameras = Vec::with_capacity(n);
    let mut seen = HashMap::new();
    for _ in 0..n {
        let start = r.pos;
        let id = CameraId(r.u32("CAMERA_ID")?);
        let model_at = r.pos;
        let model_id = r.i32("MODEL_ID")?;
        let model = CameraModel::from_colmap_id(model_id as i64)
            .map_err(|e| r.err_at(model_at, format!("camera {id}: {e}")))?;
        let width = r.u64("WIDTH")?;
        let height = r.u64("HEIGHT")?;
        let mut params = Vec::with_capacity(model.num_params());
        for i in 0..model.num_params() {
            params.push(r.f64(format_args!(
                "camera {id} parameter {i} ({})",
                model.param_name(i)
            ))?);
        }
        let camera = Camera::new(id, model, width, height, params)
            .map_err(|e| r.err_at(start, format!("camera {id}: {e}")))?;
        if seen.insert(id, ()).is_some() {
            return Err(r.err_at(start, format!("camera {id} is listed twice")));
        }
        cameras.push(camera);
    }
    r.finish()?;
    Ok(cameras)
}

fn read_images(path: &Path, camera_ids: &HashSet<CameraId>) -> Result<Vec<Image>, IoError> {
    let data = read_file(path)?;
    let mut r = Reader {
        path,
        data: &data,
        pos: 0,
    };
    // id, pose, camera id, a name of one byte plus NUL, the keypoint count.
    let n = r.count("the number of images", 4 + 7 * 8 + 4 + 2 + 8)?;
    let mut images = Vec::with_capacity(n);
    let mut seen = HashMap::new();
    for _ in 0..n {
        let start = r.pos;
        let id = ImageId(r.u32("IMAGE_ID")?);
        let mut q = [0.0; 4];
        for (v, what) in q.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *v = r.f64(format_args!("image {id} {what}"))?;
        }
        let mut t = Vector3::zeros();
        for (i, what) in ["TX", "TY", "TZ"].iter().enumerate() {
            t[i] = r.f64(format_args!("image {id} {what}"))?;
        }
        let rotation =
            quat_from_wxyz(q).map_err(|e| r.err_at(start + 4, format!("image {id}: {e}")))?;
        let cam_at = r.pos;
        let camera_id = CameraId(r.u32("CAMERA_ID")?);
        if !camera_ids.contains(&camera_id) {
            return Err(r.err_at(
                cam_at,
                format!("image {id} names camera {camera_id}, which cameras.bin does not have"),
            ));
        }
        let name = r.cstr(format_args!("the name of image {id}"))?;
        let num_points2d = r.count(format_args!("the number of keypoints of image {id}"), 24)?;
        let mut points2d = Vec::with_capacity(num_points2d);
        for k in 0..num_points2d {
            let x = r.f64(format_args!("image {id} keypoint {k} X"))?;
            let y = r.f64(format_args!("image {id} keypoint {k} Y"))?;
            let pid = r.u64(format_args!("image {id} keypoint {k} POINT3D_ID"))?;
            let point3d_id = (pid != INVALID_POINT3D_ID).then_some(Point3DId(pid));
            points2d.push(Point2D {
                xy: Vector2::new(x, y),
                point3d_id,
            });
        }
        if seen.insert(id, ()).is_some() {
            return Err(r.err_at(start, format!("image {id} is listed twice")));
        }
        images.push(Image::with_points2d(
            id,
            name,
            camera_id,
            Rigid3::new(rotation, t),
            points2d,
        ));
    }
    r.finish()?;
    Ok(images)
}

/// Reads a `points3D.bin` file alone. Tracks are checked against the images' keypoint counts when
/// `num_points2d` is given; without it (a model whose images file is missing) they are taken as they are.
pub fn read_points3d_binary(
    path: &Path,
    num_points2d: Option<&HashMap<ImageId, usize>>,
) -> Result<Vec<(Point3DId, Point3D)>, IoError> {
    let data = read_file(path)?;
    let mut r = Reader {
        path,
        data: &data,
        pos: 0,
    };
    // id, xyz, rgb, error, track length, one track element.
    let n = r.count("the number of points", 8 + 24 + 3 + 8 + 8 + 8)?;
    let mut points = Vec::with_capacity(n);
    let mut seen = HashMap::new();
    for _ in 0..n {
        let start = r.pos;
        let id = Point3DId(r.u64("POINT3D_ID")?);
        let mut xyz = Vector3::zeros();
        for (i, what) in ["X", "Y", "Z"].iter().enumerate() {
            xyz[i] = r.f64(format_args!("point {id} {what}"))?;
        }
        let color = [r.u8("R")?, r.u8("G")?, r.u8("B")?];
        let error = r.f64(format_args!("point {id} ERROR"))?;
        let track_at = r.pos;
        let track_len = r.count(format_args!("the track length of point {id}"), 8)?;
        if track_len == 0 {
            return Err(r.err_at(track_at, format!("point {id} has an empty track")));
        }
        let mut track = Vec::with_capacity(track_len);
        for k in 0..track_len {
            let el_at = r.pos;
            let image_id = ImageId(r.u32("IMAGE_ID")?);
            let idx = r.u32("POINT2D_IDX")?;
            match num_points2d.map(|m| m.get(&image_id)) {
                Some(None) => {
                    return Err(r.err_at(
                        el_at,
                        format!("point {id}: track element {k} names image {image_id}, which images.bin does not have"),
                    ));
                }
                Some(Some(&n)) if idx as usize >= n => {
                    return Err(r.err_at(
                        el_at,
                        format!("point {id}: track element {k} names keypoint {idx} of image {image_id}, which has {n}"),
                    ));
                }
                _ => {}
            }
            track.push(TrackElement::new(image_id, idx));
        }
        if seen.insert(id, ()).is_some() {
            return Err(r.err_at(start, format!("point {id} is listed twice")));
        }
        points.push((id, Point3D::new(xyz, color, error, track)));
    }
    r.finish()?;
    Ok(points)
}

/// Writes the model as COLMAP's binary files.
pub fn write_binary(rec: &Reconstruction, dir: &Path) -> Result<(), IoError> {
    let [cam_path, img_path, pts_path] = ModelFormat::Binary.paths(dir);
    write_bytes(&cam_path, &cameras_bytes(rec))?;
    write_bytes(&img_path, &images_bytes(rec))?;
    write_bytes(&pts_path, &points_bytes(rec))
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    write_atomic(path, |w| {
        w.write_all(bytes).map_err(|e| IoError::io(path, e))
    })
}

fn cameras_bytes(rec: &Reconstruction) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend((rec.num_cameras() as u64).to_le_bytes());
    for c in rec.cameras() {
        b.extend(c.id.0.to_le_bytes());
        b.extend(c.model.colmap_id().to_le_bytes());
        b.extend(c.width.to_le_bytes());
        b.extend(c.height.to_le_bytes());
        for p in &c.params {
            b.extend(p.to_le_bytes());
        }
    }
    b
}

fn images_bytes(rec: &Reconstruction) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend((rec.num_reg_images() as u64).to_le_bytes());
    for image in rec.registered_images() {
        b.extend(image.id().0.to_le_bytes());
        let pose = &image.cam_from_world;
        for v in quat_to_wxyz(&pose.rotation)
            .iter()
            .chain(pose.translation.iter())
        {
            b.extend(v.to_le_bytes());
        }
        b.extend(image.camera_id().0.to_le_bytes());
        b.extend(image.name.as_bytes());
        b.push(0);
        b.extend((image.points2d().len() as u64).to_le_bytes());
        for p in image.points2d() {
            b.extend(p.xy.x.to_le_bytes());
            b.extend(p.xy.y.to_le_bytes());
            b.extend(
                p.point3d_id
                    .map_or(INVALID_POINT3D_ID, |id| id.0)
                    .to_le_bytes(),
            );
        }
    }
    b
}

fn points_bytes(rec: &Reconstruction) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend((rec.num_points3d() as u64).to_le_bytes());
    for (id, p) in rec.points3d() {
        b.extend(id.0.to_le_bytes());
        for v in p.xyz.iter() {
            b.extend(v.to_le_bytes());
        }
        b.extend(p.color);
        b.extend(p.error.to_le_bytes());
        b.extend((p.track().len() as u64).to_le_bytes());
        for el in p.track() {
            b.extend(el.image_id.0.to_le_bytes());
            b.extend(el.point2d_idx.to_le_bytes());
        }
    }
    b
}
