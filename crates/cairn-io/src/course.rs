//! The course's calibrated-images-with-matches format (WPI RBE549 "Buildings built in minutes").
//!
//! `matchingI.txt` (I = 1 … N-1) lists the features of image I that match features of later images:
//!
//! ```text
//! nFeatures: 3930                              <- features detected in image I (not the number of lines)
//! n R G B u_I v_I  j u_j v_j  j u_j v_j ...    <- n images see the feature, image I included: n-1 triples
//! ```
//!
//! Image ids are 1-based; `(u, v)` are (column, row). Lines may end in CRLF and some repeat exactly, and one
//! feature of image I may stand on several lines with different partners: keypoints are the distinct
//! coordinates of each image, and a match listed twice counts once. The coordinates are kept as they are:
//! `calibration.txt`'s K is in the same pixel convention, and shifting both by the same constant leaves the
//! geometry unchanged.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::path::{Path, PathBuf};

use cairn_core::ImageId;
use nalgebra::{Matrix3, Vector2};

use crate::IoError;

/// The keypoints of one image: distinct coordinates, each with the colour of its first line.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CourseKeypoints {
    pub xy: Vec<Vector2<f64>>,
    pub colors: Vec<[u8; 3]>,
}

/// Matches of one image pair `(a, b)`, `a < b`: indices into each image's keypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct PairMatches {
    pub image_a: ImageId,
    pub image_b: ImageId,
    pub matches: Vec<(u32, u32)>,
}

/// Everything the match files of a folder hold.
#[derive(Clone, Debug, PartialEq)]
pub struct CourseMatches {
    /// Per image, ids 1..=N in order.
    pub keypoints: Vec<(ImageId, CourseKeypoints)>,
    /// Per image pair with at least one match, sorted by `(a, b)`.
    pub pairs: Vec<PairMatches>,
    /// The `nFeatures` header of each file, by image.
    pub num_features: Vec<(ImageId, usize)>,
}

impl CourseMatches {
    pub fn num_images(&self) -> usize {
        self.keypoints.len()
    }

    pub fn keypoints_of(&self, id: ImageId) -> Option<&CourseKeypoints> {
        self.keypoints
            .iter()
            .find(|(i, _)| *i == id)
            .map(|(_, k)| k)
    }
}

/// Builds keypoint indices as the files are read: one per distinct coordinate of an image.
#[derive(Default)]
struct KeypointTable {
    kps: CourseKeypoints,
    /// Exact bit patterns: the files repeat coordinates verbatim.
    index: HashMap<(u64, u64), u32>,
}

impl KeypointTable {
    fn insert(&mut self, xy: Vector2<f64>, color: [u8; 3]) -> u32 {
        match self.index.entry((xy.x.to_bits(), xy.y.to_bits())) {
            Entry::Occupied(e) => *e.get(),
            Entry::Vacant(e) => {
                let idx = self.kps.xy.len() as u32;
                self.kps.xy.push(xy);
                self.kps.colors.push(color);
                *e.insert(idx)
            }
        }
    }
}

/// Reads `matching1.txt` … `matching{N-1}.txt` from `dir` for images 1..=`num_images`.
pub fn read_course_matches(dir: &Path, num_images: usize) -> Result<CourseMatches, IoError> {
    if num_images < 2 {
        return Err(IoError::Invalid {
            path: dir.to_path_buf(),
            message: format!("a reconstruction needs at least 2 images, got {num_images}"),
        });
    }
    let mut tables: Vec<KeypointTable> =
        (0..num_images).map(|_| KeypointTable::default()).collect();
    let mut pairs: HashMap<(u32, u32), Vec<(u32, u32)>> = HashMap::new();
    let mut seen: HashMap<(u32, u32), std::collections::HashSet<(u32, u32)>> = HashMap::new();
    let mut num_features = Vec::new();
    for i in 1..num_images as u32 {
        let path = match_file(dir, i);
        let n = read_file(&path, i, num_images as u32, &mut tables, &mut |pair, m| {
            if seen.entry(pair).or_default().insert(m) {
                pairs.entry(pair).or_default().push(m);
            }
        })?;
        num_features.push((ImageId(i), n));
    }
    let mut pairs: Vec<PairMatches> = pairs
        .into_iter()
        .map(|((a, b), matches)| PairMatches {
            image_a: ImageId(a),
            image_b: ImageId(b),
            matches,
        })
        .collect();
    pairs.sort_by_key(|p| (p.image_a, p.image_b));
    Ok(CourseMatches {
        keypoints: tables
            .into_iter()
            .enumerate()
            .map(|(k, t)| (ImageId(k as u32 + 1), t.kps))
            .collect(),
        pairs,
        num_features,
    })
}

/// Parses one match file; returns its `nFeatures`.
fn read_file(
    path: &Path,
    image: u32,
    num_images: u32,
    tables: &mut [KeypointTable],
    on_match: &mut dyn FnMut((u32, u32), (u32, u32)),
) -> Result<usize, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let err = |line: usize, message: String| IoError::Text {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l.trim_end_matches('\r')));
    let num_features: usize = match lines.next() {
        Some((_, l)) => l
            .trim()
            .strip_prefix("nFeatures:")
            .and_then(|n| n.trim().parse().ok())
            .ok_or_else(|| {
                err(
                    1,
                    format!("expected the header \"nFeatures: N\", found {l:?}"),
                )
            })?,
        None => {
            return Err(err(
                1,
                "the file is empty; expected the header \"nFeatures: N\"".into(),
            ));
        }
    };
    let own = (image - 1) as usize;
    let mut listed = std::collections::HashSet::new();
    for (no, line) in lines {
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens.is_empty() {
            continue;
        }
        let num = |k: usize, what: &str| -> Result<f64, IoError> {
            let t = tokens
                .get(k)
                .ok_or_else(|| err(no, format!("the line ends where {what} was expected")))?;
            let v: f64 = t
                .parse()
                .map_err(|_| err(no, format!("{what}: expected a number, found {t:?}")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(err(no, format!("{what}: {v} is not finite")))
            }
        };
        let n = num(0, "the number of images n")?;
        if n.fract() != 0.0 || n < 2.0 || n > num_images as f64 {
            return Err(err(
                no,
                format!(
                    "n = {n}: expected a whole number from 2 to {num_images} (images seeing the feature, this one included)"
                ),
            ));
        }
        let n = n as usize;
        let expected = 6 + 3 * (n - 1);
        if tokens.len() != expected {
            return Err(err(
                no,
                format!(
                    "n = {n} needs {expected} numbers (6 + 3·(n-1)), the line has {}",
                    tokens.len()
                ),
            ));
        }
        let mut color = [0u8; 3];
        for (c, (k, what)) in color.iter_mut().zip([(1, "R"), (2, "G"), (3, "B")]) {
            let v = num(k, what)?;
            if !(0.0..=255.0).contains(&v) || v.fract() != 0.0 {
                return Err(err(
                    no,
                    format!("{what} = {v}: expected a whole number from 0 to 255"),
                ));
            }
            *c = v as u8;
        }
        let xy = Vector2::new(num(4, "u")?, num(5, "v")?);
        let idx_a = tables[own].insert(xy, color);
        listed.insert(idx_a);
        for t in 0..n - 1 {
            let base = 6 + 3 * t;
            let j = num(base, "an image id j")?;
            if j.fract() != 0.0 || j <= image as f64 || j > num_images as f64 {
                return Err(err(
                    no,
                    format!(
                        "image id {j}: expected a later image, from {} to {num_images} (matchingI.txt pairs image I with later images)",
                        image + 1
                    ),
                ));
            }
            let j = j as u32;
            let xy_j = Vector2::new(num(base + 1, "u_j")?, num(base + 2, "v_j")?);
            let idx_b = tables[(j - 1) as usize].insert(xy_j, color);
            on_match((image, j), (idx_a, idx_b));
        }
    }
    if listed.len() > num_features {
        return Err(err(
            1,
            format!(
                "the header announces {num_features} features but the file lists {} distinct ones",
                listed.len()
            ),
        ));
    }
    Ok(num_features)
}

/// Reads `calibration.txt`: the 3×3 intrinsic matrix K, one row per line, with zero skew and last row
/// `0 0 1`. Returns `(fx, fy, cx, cy)`.
pub fn read_calibration(path: &Path) -> Result<[f64; 4], IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let err = |line: usize, message: String| IoError::Text {
        path: path.to_path_buf(),
        line,
        message,
    };
    let rows: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
        .collect();
    if rows.len() != 3 {
        return Err(err(
            rows.get(3).map_or(rows.len().max(1), |r| r.0),
            format!("expected 3 rows of K, found {}", rows.len()),
        ));
    }
    let mut k = Matrix3::zeros();
    for (r, (no, line)) in rows.iter().enumerate() {
        let vals: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        if vals.len() != 3 {
            return Err(err(
                *no,
                format!(
                    "expected 3 numbers in row {} of K, found {}",
                    r + 1,
                    vals.len()
                ),
            ));
        }
        for (c, t) in vals.iter().enumerate() {
            let v: f64 = t
                .parse()
                .map_err(|_| err(*no, format!("K[{r}][{c}]: expected a number, found {t:?}")))?;
            if !v.is_finite() {
                return Err(err(*no, format!("K[{r}][{c}] = {v} is not finite")));
            }
            k[(r, c)] = v;
        }
    }
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    if k[(0, 1)] != 0.0
        || k[(1, 0)] != 0.0
        || k[(2, 0)] != 0.0
        || k[(2, 1)] != 0.0
        || k[(2, 2)] != 1.0
    {
        return Err(err(
            rows[2].0,
            format!("K must have zero skew and last row 0 0 1, got {k}"),
        ));
    }
    if fx <= 0.0 || fy <= 0.0 {
        return Err(err(
            rows[0].0,
            format!("focal lengths must be positive, got fx = {fx}, fy = {fy}"),
        ));
    }
    Ok([fx, fy, cx, cy])
}

/// The path of `matchingI.txt` in `dir`.
pub fn match_file(dir: &Path, image: u32) -> PathBuf {
    dir.join(format!("matching{image}.txt"))
}
