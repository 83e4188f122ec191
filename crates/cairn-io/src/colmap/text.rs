//! COLMAP's text model: one record per line (two per image), `#` comments, numbers as `%.17g`.

use std::collections::{HashMap, HashSet};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use cairn_core::rotation::{quat_from_wxyz, quat_to_wxyz};
use cairn_core::{Camera, CameraId, CameraModel, ImageId, Point3DId, Rigid3, Vector2, Vector3};
use cairn_scene::{Image, Point2D, Point3D, Reconstruction, TrackElement};

use super::ModelFormat;
use crate::numfmt::push_g17;
use crate::{IoError, fmt_g17, write_atomic};

/// Reads `cameras.txt`, `images.txt` and `points3D.txt` from `dir`.
pub fn read_text(dir: &Path) -> Result<Reconstruction, IoError> {
    super::read_parts(
        ModelFormat::Text.paths(dir),
        read_cameras_text,
        read_images,
        read_points3d_text,
    )
}

/// One data line being parsed: names the file and line in every error.
struct Fields<'a> {
    path: &'a Path,
    line_no: usize,
    line: &'a str,
    pos: usize,
}

impl<'a> Fields<'a> {
    fn new(path: &'a Path, line_no: usize, line: &'a str) -> Self {
        Self {
            path,
            line_no,
            line,
            pos: 0,
        }
    }

    fn err(&self, message: String) -> IoError {
        IoError::Text {
            path: self.path.to_path_buf(),
            line: self.line_no,
            message,
        }
    }

    /// The unread part of the line, without leading white space.
    fn rest(&self) -> &'a str {
        self.line[self.pos..].trim_start()
    }

    fn next_str(&mut self, what: impl std::fmt::Display + Copy) -> Result<&'a str, IoError> {
        let rest = self.rest();
        let start = self.line.len() - rest.len();
        let len = rest.find(char::is_whitespace).unwrap_or(rest.len());
        if len == 0 {
            return Err(self.err(format!("the line ends where {what} was expected")));
        }
        self.pos = start + len;
        Ok(&rest[..len])
    }

    fn next<T: FromStr>(
        &mut self,
        what: impl std::fmt::Display + Copy,
        kind: &str,
    ) -> Result<T, IoError> {
        let tok = self.next_str(what)?;
        tok.parse()
            .map_err(|_| self.err(format!("{what}: expected {kind}, found {tok:?}")))
    }

    fn next_f64(&mut self, what: impl std::fmt::Display + Copy) -> Result<f64, IoError> {
        let v: f64 = self.next(what, "a number")?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(format!("{what}: {v} is not a finite number")))
        }
    }

    fn has_more(&self) -> bool {
        !self.rest().is_empty()
    }
}

/// The file's text, checked to be UTF-8.
fn read_text_file(path: &Path) -> Result<String, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    String::from_utf8(bytes).map_err(|e| IoError::Binary {
        path: path.to_path_buf(),
        offset: e.utf8_error().valid_up_to() as u64,
        message: "the text is not valid UTF-8".into(),
    })
}

/// The lines, numbered from 1, with `\r` removed.
fn numbered_lines(text: &str) -> Vec<(usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .collect()
}

/// The count a COLMAP header announces (`# Number of cameras: 3`), with its line.
fn header_count(lines: &[(usize, &str)], key: &str) -> Option<(usize, Result<usize, String>)> {
    lines.iter().find_map(|(no, l)| {
        let rest = l.strip_prefix('#')?.trim_start().strip_prefix(key)?;
        let num = rest.split(',').next().unwrap_or("").trim();
        Some((*no, num.parse().map_err(|_| num.to_string())))
    })
}

fn check_header(
    path: &Path,
    lines: &[(usize, &str)],
    key: &str,
    found: usize,
) -> Result<(), IoError> {
    let Some((line, count)) = header_count(lines, key) else {
        return Ok(());
    };
    let err = |message| IoError::Text {
        path: path.to_path_buf(),
        line,
        message,
    };
    match count {
        Ok(n) if n == found => Ok(()),
        Ok(n) => Err(err(format!(
            "the header announces {n} records but the file holds {found}"
        ))),
        Err(s) => Err(err(format!("the header's count {s:?} is not a number"))),
    }
}

fn is_data(line: &str) -> bool {
    let t = line.trim();
    !t.is_empty() && !t.starts_with('#')
}

/// Reads a `cameras.txt` file alone.
pub fn read_cameras_text(path: &Path) -> Result<Vec<Camera>, IoError> {
    let text = read_text_file(path)?;
    let lines = numbered_lines(&text);
    let mut cameras = Vec::new();
    let mut seen = HashMap::new();
    for (no, line) in lines.iter().filter(|(_, l)| is_data(l)) {
        let mut f = Fields::new(path, *no, line);
        let id = CameraId(f.next("CAMERA_ID", "an unsigned 32-bit integer")?);
        let model_name = f.next_str("MODEL")?;
        let model = CameraModel::from_name(model_name).map_err(|e| f.err(e.to_string()))?;
        let width: u64 = f.next("WIDTH", "an unsigned integer")?;
        let height: u64 = f.next("HEIGHT", "an unsigned integer")?;
        let mut params = Vec::with_capacity(model.num_params());
        while f.has_more() {
            let i = params.len();
            let what = format!("PARAMS[{i}]");
            params.push(f.next_f64(&what)?);
        }
        let camera =
            Camera::new(id, model, width, height, params).map_err(|e| f.err(e.to_string()))?;
        if seen.insert(id, *no).is_some() {
            return Err(f.err(format!("camera {id} is listed twice")));
        }
        cameras.push(camera);
    }
    check_header(path, &lines, "Number of cameras:", cameras.len())?;
    Ok(cameras)
}

fn read_images(path: &Path, camera_ids: &HashSet<CameraId>) -> Result<Vec<Image>, IoError> {
    let text = read_text_file(path)?;
    let lines = numbered_lines(&text);
    let mut images = Vec::new();
    let mut seen = HashMap::new();
    let mut it = lines.iter();
    while let Some((no, line)) = it.next() {
        if !is_data(line) {
            continue;
        }
        let mut f = Fields::new(path, *no, line);
        let id = ImageId(f.next("IMAGE_ID", "an unsigned 32-bit integer")?);
        let mut q = [0.0; 4];
        for (v, what) in q.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *v = f.next_f64(what)?;
        }
        let mut t = [0.0; 3];
        for (v, what) in t.iter_mut().zip(["TX", "TY", "TZ"]) {
            *v = f.next_f64(what)?;
        }
        let camera_id = CameraId(f.next("CAMERA_ID", "an unsigned 32-bit integer")?);
        let name = f.rest().trim_end();
        if name.is_empty() {
            return Err(f.err("the line ends where NAME was expected".into()));
        }
        let rotation = quat_from_wxyz(q).map_err(|e| f.err(e.to_string()))?;
        if !camera_ids.contains(&camera_id) {
            return Err(f.err(format!(
                "image {id} names camera {camera_id}, which cameras.txt does not have"
            )));
        }
        if seen.insert(id, *no).is_some() {
            return Err(f.err(format!("image {id} is listed twice")));
        }
        // The keypoints line follows, even when empty.
        let Some((no2, line2)) = it.next() else {
            return Err(f.err(format!("image {id} lacks its POINTS2D line")));
        };
        let mut g = Fields::new(path, *no2, line2);
        let mut points2d = Vec::new();
        while g.has_more() {
            let k = points2d.len();
            let x = g.next_f64(format_args!("X of keypoint {k}"))?;
            let y = g.next_f64(format_args!("Y of keypoint {k}"))?;
            let pid: i64 = g.next(
                format_args!("POINT3D_ID of keypoint {k}"),
                "an integer (-1 for none)",
            )?;
            let point3d_id = match pid {
                -1 => None,
                p if p >= 0 => Some(Point3DId(p as u64)),
                p => {
                    return Err(g.err(format!(
                        "POINT3D_ID of keypoint {k}: {p} is negative but not -1"
                    )));
                }
            };
            points2d.push(Point2D {
                xy: Vector2::new(x, y),
                point3d_id,
            });
        }
        let pose = Rigid3::new(rotation, Vector3::new(t[0], t[1], t[2]));
        images.push(Image::with_points2d(id, name, camera_id, pose, points2d));
    }
    check_header(path, &lines, "Number of images:", images.len())?;
    Ok(images)
}

/// Reads a `points3D.txt` file alone. Tracks are checked against the images' keypoint counts when
/// `num_points2d` is given; without it (a model whose images file is missing) they are taken as they are.
pub fn read_points3d_text(
    path: &Path,
    num_points2d: Option<&HashMap<ImageId, usize>>,
) -> Result<Vec<(Point3DId, Point3D)>, IoError> {
    let text = read_text_file(path)?;
    let lines = numbered_lines(&text);
    let mut points = Vec::new();
    let mut seen = HashMap::new();
    for (no, line) in lines.iter().filter(|(_, l)| is_data(l)) {
        let mut f = Fields::new(path, *no, line);
        let id = Point3DId(f.next("POINT3D_ID", "an unsigned 64-bit integer")?);
        let mut xyz = Vector3::zeros();
        for (i, what) in ["X", "Y", "Z"].iter().enumerate() {
            xyz[i] = f.next_f64(what)?;
        }
        let mut color = [0u8; 3];
        for (c, what) in color.iter_mut().zip(["R", "G", "B"]) {
            *c = f.next(what, "an integer in 0..=255")?;
        }
        let error = f.next_f64("ERROR")?;
        let mut track = Vec::new();
        while f.has_more() {
            let k = track.len();
            let image_id = ImageId(f.next(
                format_args!("IMAGE_ID of track element {k}"),
                "an unsigned 32-bit integer",
            )?);
            let idx: u32 = f.next(
                format_args!("POINT2D_IDX of track element {k}"),
                "an unsigned 32-bit integer",
            )?;
            match num_points2d.map(|m| m.get(&image_id)) {
                Some(None) => {
                    return Err(f.err(format!(
                        "point {id}: track element {k} names image {image_id}, which images.txt does not have"
                    )));
                }
                Some(Some(&n)) if idx as usize >= n => {
                    return Err(f.err(format!(
                        "point {id}: track element {k} names keypoint {idx} of image {image_id}, which has {n}"
                    )));
                }
                _ => {}
            }
            track.push(TrackElement::new(image_id, idx));
        }
        if track.is_empty() {
            return Err(f.err(format!("point {id} has an empty track")));
        }
        if seen.insert(id, *no).is_some() {
            return Err(f.err(format!("point {id} is listed twice")));
        }
        points.push((id, Point3D::new(xyz, color, error, track)));
    }
    check_header(path, &lines, "Number of points:", points.len())?;
    Ok(points)
}

/// Writes the model as COLMAP writes it: same headers, `%.17g` numbers, no trailing spaces.
pub fn write_text(rec: &Reconstruction, dir: &Path) -> Result<(), IoError> {
    let [cam_path, img_path, pts_path] = ModelFormat::Text.paths(dir);
    write_string(&cam_path, &cameras_text(rec))?;
    write_string(&img_path, &images_text(rec))?;
    write_string(&pts_path, &points_text(rec))
}

fn write_string(path: &PathBuf, s: &str) -> Result<(), IoError> {
    write_atomic(path, |w| {
        w.write_all(s.as_bytes()).map_err(|e| IoError::io(path, e))
    })
}

// `write!` into a String cannot fail; the results are ignored on purpose below.

fn cameras_text(rec: &Reconstruction) -> String {
    let mut s = String::new();
    s.push_str("# Camera list with one line of data per camera:\n");
    s.push_str("#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(s, "# Number of cameras: {}", rec.num_cameras());
    for c in rec.cameras() {
        let _ = write!(s, "{} {} {} {}", c.id, c.model.name(), c.width, c.height);
        for p in &c.params {
            s.push(' ');
            push_g17(&mut s, *p);
        }
        s.push('\n');
    }
    s
}

fn images_text(rec: &Reconstruction) -> String {
    let num_reg = rec.num_reg_images();
    let num_obs: usize = rec.registered_images().map(Image::num_points3d).sum();
    let mean = if num_reg > 0 {
        num_obs as f64 / num_reg as f64
    } else {
        0.0
    };
    let mut s = String::new();
    s.push_str("# Image list with two lines of data per image:\n");
    s.push_str("#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    s.push_str("#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let _ = writeln!(
        s,
        "# Number of images: {num_reg}, mean observations per image: {}",
        fmt_g17(mean)
    );
    for image in rec.registered_images() {
        let _ = write!(s, "{} ", image.id());
        let pose = &image.cam_from_world;
        for v in quat_to_wxyz(&pose.rotation)
            .iter()
            .chain(pose.translation.iter())
        {
            push_g17(&mut s, *v);
            s.push(' ');
        }
        let _ = writeln!(s, "{} {}", image.camera_id(), image.name);
        let mut first = true;
        for p in image.points2d() {
            if !first {
                s.push(' ');
            }
            first = false;
            push_g17(&mut s, p.xy.x);
            s.push(' ');
            push_g17(&mut s, p.xy.y);
            match p.point3d_id {
                Some(id) => {
                    let _ = write!(s, " {id}");
                }
                None => s.push_str(" -1"),
            }
        }
        s.push('\n');
    }
    s
}

fn points_text(rec: &Reconstruction) -> String {
    let n = rec.num_points3d();
    let mean_track = if n > 0 {
        rec.num_observations() as f64 / n as f64
    } else {
        0.0
    };
    let mut s = String::new();
    s.push_str("# 3D point list with one line of data per point:\n");
    s.push_str("#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let _ = writeln!(
        s,
        "# Number of points: {n}, mean track length: {}",
        fmt_g17(mean_track)
    );
    for (id, p) in rec.points3d() {
        let _ = write!(s, "{id}");
        for v in p.xyz.iter() {
            s.push(' ');
            push_g17(&mut s, *v);
        }
        let _ = write!(
            s,
            " {} {} {} {}",
            p.color[0],
            p.color[1],
            p.color[2],
            fmt_g17(p.error)
        );
        for el in p.track() {
            let _ = write!(s, " {} {}", el.image_id, el.point2d_idx);
        }
        s.push('\n');
    }
    s
}
