//! Ground-truth cameras of the benchmark datasets, for evaluating a reconstruction:
//!
//! - Middlebury multi-view stereo `*_par.txt`: a count, then `name k11 … k33 r11 … r33 t1 t2 t3` per
//!   image, with `x ~ K [R | t] X` (R, t: world to camera);
//! - Strecha (EPFL) `NAME.camera` files in one folder: K (3 rows), a distortion row, R (3 rows, camera to
//!   world), the centre C, and `width height`;
//! - a COLMAP model (text or binary), whose registered images are taken as the truth.

use std::path::{Path, PathBuf};

use cairn_core::rotation::quat_from_matrix;
use cairn_core::{Matrix3, Rigid3, Vector3};

use crate::IoError;
use crate::colmap::read_model;

/// One ground-truth camera: the image's file name, its pose and, when the format gives it, its K.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruthCamera {
    pub name: String,
    pub cam_from_world: Rigid3,
    pub k: Option<Matrix3<f64>>,
}

/// The ground-truth formats [`read_ground_truth`] knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GroundTruthFormat {
    Middlebury,
    Strecha,
    Colmap,
}

impl std::str::FromStr for GroundTruthFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "middlebury" => Ok(Self::Middlebury),
            "strecha" => Ok(Self::Strecha),
            "colmap" => Ok(Self::Colmap),
            _ => Err(format!(
                "unknown ground-truth format {s:?} (middlebury, strecha or colmap)"
            )),
        }
    }
}

/// Reads the ground truth at `path` (a file for Middlebury, a folder for Strecha and COLMAP).
pub fn read_ground_truth(
    path: &Path,
    format: GroundTruthFormat,
) -> Result<Vec<GroundTruthCamera>, IoError> {
    match format {
        GroundTruthFormat::Middlebury => read_middlebury(path),
        GroundTruthFormat::Strecha => read_strecha_dir(path),
        GroundTruthFormat::Colmap => {
            let rec = read_model(path)?;
            Ok(rec
                .registered_images()
                .map(|im| GroundTruthCamera {
                    name: im.name.clone(),
                    cam_from_world: im.cam_from_world,
                    k: None,
                })
                .collect())
        }
    }
}

fn text_error(path: &Path, line: usize, message: impl Into<String>) -> IoError {
    IoError::Text {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

fn parse_numbers(path: &Path, line: usize, fields: &[&str]) -> Result<Vec<f64>, IoError> {
    fields
        .iter()
        .map(|f| {
            f.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| text_error(path, line, format!("{f:?} is not a finite number")))
        })
        .collect()
}

/// A rotation from a matrix that must be orthonormal with determinant 1 (to 1e-4).
fn rotation_checked(
    path: &Path,
    line: usize,
    r: &Matrix3<f64>,
) -> Result<cairn_core::UnitQuaternion<f64>, IoError> {
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if off > 1e-4 || (r.determinant() - 1.0).abs() > 1e-4 {
        return Err(text_error(
            path,
            line,
            format!(
                "R is not a rotation (|RᵀR - I| = {off:.2e}, det = {:.6})",
                r.determinant()
            ),
        ));
    }
    Ok(quat_from_matrix(r))
}

/// Reads a Middlebury `*_par.txt`.
pub fn read_middlebury(path: &Path) -> Result<Vec<GroundTruthCamera>, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let (first, count) = lines
        .next()
        .ok_or_else(|| text_error(path, 1, "empty file (expected the number of images)"))?;
    let count: usize = count.parse().map_err(|_| {
        text_error(
            path,
            first,
            format!("expected the number of images, found {count:?}"),
        )
    })?;
    let mut out = Vec::with_capacity(count);
    for (line, l) in lines {
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.len() != 22 {
            return Err(text_error(
                path,
                line,
                format!(
                    "expected `name` and 21 numbers (K, R, t), found {} fields",
                    fields.len()
                ),
            ));
        }
        let v = parse_numbers(path, line, &fields[1..])?;
        let k = Matrix3::from_row_slice(&v[0..9]);
        let r = Matrix3::from_row_slice(&v[9..18]);
        let t = Vector3::new(v[18], v[19], v[20]);
        out.push(GroundTruthCamera {
            name: fields[0].to_string(),
            cam_from_world: Rigid3::new(rotation_checked(path, line, &r)?, t),
            k: Some(k),
        });
    }
    if out.len() != count {
        return Err(text_error(
            path,
            first,
            format!("announces {count} images but holds {}", out.len()),
        ));
    }
    Ok(out)
}

/// Reads one Strecha `.camera` file; `name` is the image it belongs to.
pub fn read_strecha_camera(path: &Path, name: &str) -> Result<GroundTruthCamera, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let rows: Vec<(usize, Vec<f64>)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let fields: Vec<&str> = l.split_whitespace().collect();
            parse_numbers(path, i + 1, &fields).map(|v| (i + 1, v))
        })
        .collect::<Result<_, _>>()?;
    // K (3 rows of 3), distortion (3), R (3 rows of 3), C (3), size (2).
    let expected = [3, 3, 3, 3, 3, 3, 3, 3, 2];
    if rows.len() < expected.len() {
        return Err(text_error(
            path,
            rows.last().map_or(1, |r| r.0),
            format!(
                "expected 9 rows (K, distortion, R, C, size), found {}",
                rows.len()
            ),
        ));
    }
    for ((line, row), &n) in rows.iter().zip(&expected) {
        if row.len() != n {
            return Err(text_error(
                path,
                *line,
                format!("expected {n} numbers, found {}", row.len()),
            ));
        }
    }
    let m = |a: usize| {
        let v: Vec<f64> = rows[a..a + 3]
            .iter()
            .flat_map(|r| r.1.iter().copied())
            .collect();
        Matrix3::from_row_slice(&v)
    };
    let k = m(0);
    let world_from_cam = m(4);
    let center = Vector3::new(rows[7].1[0], rows[7].1[1], rows[7].1[2]);
    let rotation = rotation_checked(path, rows[4].0, &world_from_cam.transpose())?;
    Ok(GroundTruthCamera {
        name: name.to_string(),
        cam_from_world: Rigid3::from_center(rotation, &center),
        k: Some(k),
    })
}

/// Reads every `NAME.camera` in `dir` (the image is `NAME`), in name order.
pub fn read_strecha_dir(dir: &Path) -> Result<Vec<GroundTruthCamera>, IoError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| IoError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "camera"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(IoError::Invalid {
            path: dir.to_path_buf(),
            message: "no .camera files".into(),
        });
    }
    files
        .iter()
        .map(|p| {
            let name = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            read_strecha_camera(p, &name)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn middlebury_pose_and_errors_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let ok = write(
            dir.path(),
            "par.txt",
            "1\na.png 1500 0 300 0 1500 240 0 0 1  0 1 0 -1 0 0 0 0 1  0.1 0.2 0.3\n",
        );
        let cams = read_middlebury(&ok).unwrap();
        assert_eq!(cams.len(), 1);
        assert_eq!(cams[0].name, "a.png");
        let x = Vector3::new(1.0, 0.0, 0.0);
        // R maps world x to camera -y.
        let y = cams[0].cam_from_world.apply(&x);
        assert!((y - Vector3::new(0.1, -0.8, 0.3)).norm() < 1e-12, "{y}");
        let bad = write(
            dir.path(),
            "bad.txt",
            "2\na.png 1500 0 300 0 1500 240 0 0 1  1 0 0 0 1 0 0 0 1  0 0 0\nb.png 1 2\n",
        );
        let e = read_middlebury(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.txt:3"), "{e}");
        let not_rot = write(
            dir.path(),
            "nr.txt",
            "1\na.png 1500 0 300 0 1500 240 0 0 1  2 0 0 0 1 0 0 0 1  0 0 0\n",
        );
        let e = read_middlebury(&not_rot).unwrap_err().to_string();
        assert!(
            e.contains("nr.txt:2") && e.contains("not a rotation"),
            "{e}"
        );
    }

    #[test]
    fn strecha_centre_and_rotation() {
        let dir = tempfile::tempdir().unwrap();
        // Camera to world: camera x = world y, camera y = world -x, camera z = world z.
        write(
            dir.path(),
            "0000.jpg.camera",
            "2000 0 1000\n0 2000 700\n0 0 1\n0 0 0\n0 -1 0\n1 0 0\n0 0 1\n1 2 3\n2000 1400\n",
        );
        let cams = read_strecha_dir(dir.path()).unwrap();
        assert_eq!(cams[0].name, "0000.jpg");
        let c = cams[0].cam_from_world.center();
        assert!((c - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        // A point one unit along world y sits on the camera's x axis.
        let p = cams[0].cam_from_world.apply(&Vector3::new(1.0, 3.0, 3.0));
        assert!((p - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12, "{p}");
        write(dir.path(), "0001.jpg.camera", "1 0 0\n0 1 0\n");
        let e = read_strecha_dir(dir.path()).unwrap_err().to_string();
        assert!(e.contains("0001.jpg.camera"), "{e}");
    }
}
