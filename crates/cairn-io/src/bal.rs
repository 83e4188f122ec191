//! "Bundle Adjustment in the Large" (BAL) problem files (Agarwal, Snavely, Seitz, Szeliski, ECCV 2010),
//! read into and written from Cairn's conventions.
//!
//! The text format is a header `num_cameras num_points num_observations`, then one line
//! `camera_index point_index x y` per observation (0-based indices), then 9 numbers per camera
//! (Rodrigues rotation vector, translation, focal length f, radial k1, k2) and 3 per point, any
//! whitespace between them (the published files put one number on a line).
//!
//! BAL's camera looks down **−z** with **+y up**, and its pixels are relative to the image **centre**:
//! `P = R X + t`, `p = −P.xy / P.z`, `pixel = f (1 + k1 |p|² + k2 |p|⁴) p`. Cairn's camera looks down +z
//! with y down (x right in both). The reader converts:
//!
//! - the pose: `cam_from_world = (F R, F t)` with `F = diag(1, −1, −1)` (a half turn about x), so that a
//!   point in front of the BAL camera has positive z in Cairn's camera frame;
//! - the camera: [`CameraModel::Radial`] with parameters `f, cx, cy, k1, k2` = `f, 0, 0, k1, k2`. BAL
//!   gives no image size, so the principal point stays at the origin of BAL's centred pixels;
//! - the pixel: `(x, −y)`, BAL's centred pixel with the y axis flipped to point down.
//!
//! With these, `CameraModel::Radial.img_from_cam(params, cam_from_world · X)` equals BAL's projection with
//! y negated, exactly up to rounding (tests check it). The writer applies the inverse conversion.

use std::path::{Path, PathBuf};

use cairn_core::rotation::{angle_axis_from_quat, quat_from_angle_axis};
use cairn_core::{CameraModel, Rigid3};
use nalgebra::{Quaternion, UnitQuaternion, Vector2, Vector3};

use crate::{IoError, fmt_g17, write_atomic};

/// One BAL camera in Cairn's conventions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BalCamera {
    /// The pose, Cairn's axes (x right, y down, z forward).
    pub cam_from_world: Rigid3,
    pub focal_px: f64,
    /// Radial distortion on the normalised radius squared and its square.
    pub k1: f64,
    pub k2: f64,
}

impl BalCamera {
    /// The camera model of every BAL camera.
    pub const MODEL: CameraModel = CameraModel::Radial;

    /// Parameters of [`Self::MODEL`]: `f, cx, cy, k1, k2` with the principal point at 0.
    pub fn params(&self) -> [f64; 5] {
        [self.focal_px, 0.0, 0.0, self.k1, self.k2]
    }
}

/// One observation: camera `camera` sees point `point` at `pixel` (Cairn's y-down pixel, relative to the
/// principal point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BalObservation {
    pub camera: usize,
    pub point: usize,
    pub pixel: Vector2<f64>,
}

/// A BAL problem in Cairn's conventions.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct BalProblem {
    pub cameras: Vec<BalCamera>,
    pub points_in_world: Vec<Vector3<f64>>,
    pub observations: Vec<BalObservation>,
}

/// The half turn about x that maps BAL's camera axes to Cairn's, `F = diag(1, −1, −1)`, as the unit
/// quaternion `(0, 1, 0, 0)` (exact: composing with it only permutes and negates components).
fn flip() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

impl BalProblem {
    /// `½ Σ |r|²` over all observations in pixels² (the cost Ceres prints), and the number of
    /// observations whose point is not in front of its camera (left out of the sum).
    pub fn cost(&self) -> (f64, usize) {
        let mut cost = 0.0;
        let mut behind = 0;
        for obs in &self.observations {
            let cam = &self.cameras[obs.camera];
            let p = cam.cam_from_world.apply(&self.points_in_world[obs.point]);
            match BalCamera::MODEL.img_from_cam(&cam.params(), &p) {
                Some(px) => cost += 0.5 * (px - obs.pixel).norm_squared(),
                None => behind += 1,
            }
        }
        (cost, behind)
    }
}

/// Reads a BAL problem file (see the module docs for the conversion).
///
/// Errors ([`IoError::Text`], with the 1-based line) on a malformed header, wrong or inconsistent
/// counts, an observation naming a camera or point that does not exist, a number that does not parse or
/// is not finite, a file that ends early, or data after the last point.
pub fn read_bal(path: &Path) -> Result<BalProblem, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::Io {
        path: path.to_owned(),
        source: e,
    })?;
    parse_bal(&text, path)
}

/// [`read_bal`] on text already in memory; `path` only names it in errors.
pub fn parse_bal(text: &str, path: &Path) -> Result<BalProblem, IoError> {
    let mut tokens = Tokens::new(text, path);
    let num_cameras = tokens.count(|| "the number of cameras".into())?;
    let num_points = tokens.count(|| "the number of points".into())?;
    let num_observations = tokens.count(|| "the number of observations".into())?;
    // Each observation needs a line of 4 numbers: a header promising more than the file can hold is
    // caught before the counts size any allocation.
    let max_items = text.len() / 2 + 1;
    if num_cameras > max_items || num_points > max_items || num_observations > max_items {
        return Err(tokens.error_here(format!(
            "header promises {num_cameras} cameras, {num_points} points, {num_observations} observations: more than the file holds"
        )));
    }
    let mut observations = Vec::with_capacity(num_observations);
    for i in 0..num_observations {
        let (camera, line) = tokens.index(|| format!("the camera index of observation {i}"))?;
        if camera >= num_cameras {
            return Err(tokens.error_at(
                line,
                format!(
                    "observation {i} names camera {camera}, but the file has {num_cameras} cameras"
                ),
            ));
        }
        let (point, line) = tokens.index(|| format!("the point index of observation {i}"))?;
        if point >= num_points {
            return Err(tokens.error_at(
                line,
                format!(
                    "observation {i} names point {point}, but the file has {num_points} points"
                ),
            ));
        }
        let x = tokens.number(|| format!("x of observation {i}"))?;
        let y = tokens.number(|| format!("y of observation {i}"))?;
        observations.push(BalObservation {
            camera,
            point,
            pixel: Vector2::new(x, -y),
        });
    }
    let mut cameras = Vec::with_capacity(num_cameras);
    for i in 0..num_cameras {
        let mut v = [0.0; 9];
        for (j, slot) in v.iter_mut().enumerate() {
            *slot = tokens.number(|| format!("parameter {j} of camera {i}"))?;
        }
        let rotation_bal = quat_from_angle_axis(&Vector3::new(v[0], v[1], v[2]));
        let translation_bal = Vector3::new(v[3], v[4], v[5]);
        cameras.push(BalCamera {
            cam_from_world: Rigid3::new(
                flip() * rotation_bal,
                Vector3::new(translation_bal.x, -translation_bal.y, -translation_bal.z),
            ),
            focal_px: v[6],
            k1: v[7],
            k2: v[8],
        });
    }
    let mut points_in_world = Vec::with_capacity(num_points);
    for i in 0..num_points {
        let x = tokens.number(|| format!("x of point {i}"))?;
        let y = tokens.number(|| format!("y of point {i}"))?;
        let z = tokens.number(|| format!("z of point {i}"))?;
        points_in_world.push(Vector3::new(x, y, z));
    }
    if let Some((tok, line)) = tokens.next() {
        return Err(tokens.error_at(
            line,
            format!("unexpected {tok:?} after the last point (the header counts are wrong?)"),
        ));
    }
    Ok(BalProblem {
        cameras,
        points_in_world,
        observations,
    })
}

/// Writes `problem` as a BAL file (numbers as `%.17g`, which read back to the same `f64`), converting
/// back to BAL's conventions. The principal point is not written: BAL has none. Errors on a non-finite
/// value or an observation naming a missing camera or point.
pub fn write_bal(path: &Path, problem: &BalProblem) -> Result<(), IoError> {
    let invalid = |message: String| IoError::Invalid {
        path: path.to_owned(),
        message,
    };
    for (i, obs) in problem.observations.iter().enumerate() {
        if obs.camera >= problem.cameras.len() || obs.point >= problem.points_in_world.len() {
            return Err(invalid(format!(
                "observation {i} names camera {} / point {}, but there are {} cameras and {} points",
                obs.camera,
                obs.point,
                problem.cameras.len(),
                problem.points_in_world.len()
            )));
        }
    }
    let mut out = String::with_capacity(
        64 * problem.observations.len()
            + 26 * (9 * problem.cameras.len() + 3 * problem.points_in_world.len()),
    );
    let push = |out: &mut String, x: f64, what: &dyn Fn() -> String| {
        if !x.is_finite() {
            return Err(invalid(format!("{} is not finite ({x})", what())));
        }
        out.push_str(&fmt_g17(x));
        Ok(())
    };
    out.push_str(&format!(
        "{} {} {}\n",
        problem.cameras.len(),
        problem.points_in_world.len(),
        problem.observations.len()
    ));
    for (i, obs) in problem.observations.iter().enumerate() {
        out.push_str(&format!("{} {} ", obs.camera, obs.point));
        push(&mut out, obs.pixel.x, &|| format!("x of observation {i}"))?;
        out.push(' ');
        push(&mut out, -obs.pixel.y, &|| format!("y of observation {i}"))?;
        out.push('\n');
    }
    for (i, cam) in problem.cameras.iter().enumerate() {
        let rotation_bal = flip().inverse() * cam.cam_from_world.rotation;
        let aa = angle_axis_from_quat(&rotation_bal);
        let t = cam.cam_from_world.translation;
        let values = [
            aa.x,
            aa.y,
            aa.z,
            t.x,
            -t.y,
            -t.z,
            cam.focal_px,
            cam.k1,
            cam.k2,
        ];
        for (j, v) in values.into_iter().enumerate() {
            push(&mut out, v, &|| format!("parameter {j} of camera {i}"))?;
            out.push('\n');
        }
    }
    for (i, p) in problem.points_in_world.iter().enumerate() {
        for (j, v) in p.iter().enumerate() {
            push(&mut out, *v, &|| format!("coordinate {j} of point {i}"))?;
            out.push('\n');
        }
    }
    write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(out.as_bytes()).map_err(|e| IoError::Io {
            path: path.to_owned(),
            source: e,
        })
    })
}

/// Whitespace-separated tokens with their 1-based line numbers.
struct Tokens<'a> {
    lines: std::str::Lines<'a>,
    current: std::str::SplitAsciiWhitespace<'a>,
    line: usize,
    path: PathBuf,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str, path: &Path) -> Self {
        Self {
            lines: text.lines(),
            current: "".split_ascii_whitespace(),
            line: 0,
            path: path.to_owned(),
        }
    }

    fn next(&mut self) -> Option<(&'a str, usize)> {
        loop {
            if let Some(tok) = self.current.next() {
                return Some((tok, self.line));
            }
            self.current = self.lines.next()?.split_ascii_whitespace();
            self.line += 1;
        }
    }

    fn error_at(&self, line: usize, message: String) -> IoError {
        IoError::Text {
            path: self.path.clone(),
            line,
            message,
        }
    }

    fn error_here(&self, message: String) -> IoError {
        self.error_at(self.line.max(1), message)
    }

    fn expect(&mut self, what: impl Fn() -> String) -> Result<(&'a str, usize), IoError> {
        match self.next() {
            Some(t) => Ok(t),
            None => Err(self.error_at(
                self.line.max(1),
                format!("the file ends before {} (truncated?)", what()),
            )),
        }
    }

    fn count(&mut self, what: impl Fn() -> String) -> Result<usize, IoError> {
        let (tok, line) = self.expect(&what)?;
        tok.parse::<usize>().map_err(|_| {
            self.error_at(
                line,
                format!("{}: expected a non-negative integer, found {tok:?}", what()),
            )
        })
    }

    fn index(&mut self, what: impl Fn() -> String) -> Result<(usize, usize), IoError> {
        let (tok, line) = self.expect(&what)?;
        match tok.parse::<usize>() {
            Ok(i) => Ok((i, line)),
            Err(_) => Err(self.error_at(
                line,
                format!(
                    "{}: expected a non-negative integer, found {tok:?} (does the header count too many observations?)",
                    what()
                ),
            )),
        }
    }

    fn number(&mut self, what: impl Fn() -> String) -> Result<f64, IoError> {
        let (tok, line) = self.expect(&what)?;
        match tok.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(v) => Err(self.error_at(line, format!("{} is not finite ({v})", what()))),
            Err(_) => Err(self.error_at(
                line,
                format!("{}: expected a number, found {tok:?}", what()),
            )),
        }
    }
}
