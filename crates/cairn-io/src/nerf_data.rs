//! Posed-image datasets for radiance fields: Blender/NeRF-synthetic `transforms_*.json`, LLFF
//! `poses_bounds.npy` with `images_N/`, and a COLMAP model with its images.
//!
//! Every reader converts to Cairn's conventions here, nowhere else: poses are `cam_from_world` with camera
//! axes x right, y down, z forward; pixel centres at `i + 0.5`; images are row-major `f32` RGB in `[0, 1]`.
//!
//! - **Blender** stores camera-to-world in OpenGL axes (x right, y up, z backward): `cam_from_world` is the
//!   inverse of `c2w · diag(1, -1, -1)`. The focal length is `0.5 W / tan(0.5 camera_angle_x)`, the principal
//!   point the image centre. RGBA images are composited on the background colour at full resolution, then
//!   box-downsampled (compositing first is what a camera with that background would see).
//! - **LLFF** rows are `[R | t | hwf]` camera-to-world with R's columns `[down, right, backward]`; the OpenCV
//!   axes are `[right, down, forward] = [R₁, R₀, -R₂]`. The scene is recentred on the mean camera centre and
//!   scaled so that `0.75 · min(near) = 1`, which puts it in the range the positional encoding expects.
//! - **COLMAP** models are already in Cairn's conventions. The scene is recentred on the mean camera centre and
//!   scaled so that the farthest camera is at distance 4 (the Blender scenes' radius); near/far come from the
//!   depths of the model's 3-D points.
//!
//! [`Format::detect`] tells the layouts apart by their files, and [`read_split`] reads a dataset as a
//! radiance field trains on it: the training images and the held-out ones.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use cairn_core::{Camera, CameraId, CameraModel, Rigid3};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::Value;

use crate::IoError;

/// What to do with a frame's image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImagePolicy {
    /// Every frame must have its image (training).
    Required,
    /// Load the image where it exists (rendering a transforms file some of whose images exist).
    IfPresent,
    /// Cameras only.
    Skip,
}

/// How to read a dataset.
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// Integer box-downsampling factor (1 = full resolution).
    pub downscale: u32,
    /// The colour RGBA images are composited on.
    pub background: [f32; 3],
    pub images: ImagePolicy,
    /// Full-resolution `(width, height)` for frames whose image is absent and whose file gives no size.
    pub default_size: Option<(u32, u32)>,
    /// Overrides of the near and far distances along the (unit) ray.
    pub near: Option<f64>,
    pub far: Option<f64>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self {
            downscale: 1,
            background: [1.0, 1.0, 1.0],
            images: ImagePolicy::Required,
            default_size: None,
            near: None,
            far: None,
        }
    }
}

/// One image with its camera and pose, in Cairn's conventions.
#[derive(Clone, Debug)]
pub struct PosedImage {
    /// The frame's name: the stem of its file (`r_4`).
    pub name: String,
    /// The image file (it may not exist when the policy allowed it).
    pub path: PathBuf,
    /// Intrinsics at the downscaled resolution.
    pub camera: Camera,
    pub cam_from_world: Rigid3,
    /// Row-major `height × width × 3` RGB in `[0, 1]`, composited on the background.
    pub rgb: Option<Vec<f32>>,
    /// Row-major `height × width` opacity, for images with an alpha channel that is not all opaque.
    pub alpha: Option<Vec<f32>>,
}

/// A set of posed images and the bounds of the scene.
#[derive(Clone, Debug)]
pub struct PosedImages {
    pub images: Vec<PosedImage>,
    /// Near and far distances along unit rays.
    pub near: f64,
    pub far: f64,
    /// Half-size of an axis-aligned box around the origin that holds the scene, when known.
    pub scene_bound: Option<f64>,
    pub background: [f32; 3],
    /// How the reader moved the file's world into the scene: `x_scene = (x_file - center) · scale`.
    pub center: Vector3<f64>,
    pub scale: f64,
}

fn invalid(path: &Path, message: impl Into<String>) -> IoError {
    IoError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn check_options(path: &Path, opts: &LoadOptions) -> Result<(), IoError> {
    if opts.downscale == 0 {
        return Err(invalid(path, "downscale factor must be at least 1"));
    }
    if let (Some(n), Some(f)) = (opts.near, opts.far)
        && !(n >= 0.0 && f > n)
    {
        return Err(invalid(
            path,
            format!("near {n} and far {f}: need 0 <= near < far"),
        ));
    }
    Ok(())
}

fn number(path: &Path, v: Option<&Value>, field: &str) -> Result<f64, IoError> {
    match v {
        None => Err(invalid(path, format!("field `{field}` is missing"))),
        Some(Value::Number(n)) => n
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| invalid(path, format!("field `{field}` is not a finite number"))),
        Some(other) => Err(invalid(
            path,
            format!("field `{field}`: expected a number, found {}", kind(other)),
        )),
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// The dataset layouts the readers know.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    /// `transforms_{train,val,test}.json` ([`read_blender`]).
    Blender,
    /// `poses_bounds.npy` and `images_N/` ([`read_llff`]).
    Llff,
    /// A COLMAP model and `images/` ([`read_colmap`]).
    Colmap,
}

impl Format {
    pub const ALL: [Format; 3] = [Format::Blender, Format::Llff, Format::Colmap];

    /// The name on the command line (`blender`, `llff`, `colmap`).
    pub fn name(self) -> &'static str {
        match self {
            Format::Blender => "blender",
            Format::Llff => "llff",
            Format::Colmap => "colmap",
        }
    }

    /// The format of the dataset in `dir`, from the file each layout is known by.
    pub fn detect(dir: &Path) -> Result<Format, IoError> {
        if dir.join("transforms_train.json").is_file() {
            Ok(Format::Blender)
        } else if dir.join("poses_bounds.npy").is_file() {
            Ok(Format::Llff)
        } else if dir.join("sparse").is_dir()
            || dir.join("cameras.bin").is_file()
            || dir.join("cameras.txt").is_file()
        {
            Ok(Format::Colmap)
        } else if !dir.is_dir() {
            Err(IoError::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such dataset folder"),
            ))
        } else {
            Err(invalid(
                dir,
                "cannot tell the dataset format (no transforms_train.json, poses_bounds.npy or sparse/)",
            ))
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Format {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                let known: Vec<_> = Self::ALL.iter().map(|f| f.name()).collect();
                format!("unknown dataset format `{s}` (known: {})", known.join(", "))
            })
    }
}

/// A dataset as a radiance field trains on it.
#[derive(Clone, Debug)]
pub struct TrainSplit {
    /// The images to train on, with the scene's bounds.
    pub train: PosedImages,
    /// The images held out for validation.
    pub held_out: Vec<PosedImage>,
}

/// Reads the dataset in `dir` (of `format`, or the detected one) and splits it: Blender scenes keep their
/// own split (the training images are `transforms_train.json`'s; the held-out one is the first image of
/// the val split that has pixels, else the test split's, since the shared lego keeps no val images);
/// LLFF and COLMAP datasets hold out every `holdout_every`-th image, from the first (LLFF's convention;
/// 0 or 1: none).
pub fn read_split(
    dir: &Path,
    format: Option<Format>,
    opts: &LoadOptions,
    holdout_every: usize,
) -> Result<TrainSplit, IoError> {
    let format = match format {
        Some(f) => f,
        None => Format::detect(dir)?,
    };
    match format {
        Format::Blender => {
            let train = read_blender(dir, "train", opts)?;
            let held_out_opts = LoadOptions {
                images: match opts.images {
                    ImagePolicy::Skip => ImagePolicy::Skip,
                    _ => ImagePolicy::IfPresent,
                },
                default_size: None,
                ..opts.clone()
            };
            // One view is what validation renders; more would only cost memory (a full-size lego image
            // is 7.7 MB of f32).
            let held_out = ["val", "test"]
                .iter()
                .filter_map(|s| read_blender(dir, s, &held_out_opts).ok())
                .flat_map(|d| d.images)
                .find(|im| im.rgb.is_some());
            Ok(TrainSplit {
                train,
                held_out: held_out.into_iter().collect(),
            })
        }
        Format::Llff | Format::Colmap => {
            let mut train = if format == Format::Llff {
                read_llff(dir, opts)?
            } else {
                read_colmap(dir, opts)?
            };
            let (held_out, kept): (Vec<_>, Vec<_>) = train
                .images
                .drain(..)
                .enumerate()
                .partition(|(i, _)| holdout_every > 1 && i % holdout_every == 0);
            train.images = kept.into_iter().map(|(_, im)| im).collect();
            Ok(TrainSplit {
                train,
                held_out: held_out.into_iter().map(|(_, im)| im).collect(),
            })
        }
    }
}

/// Reads `transforms_{split}.json` in `dir` with its images.
pub fn read_blender(dir: &Path, split: &str, opts: &LoadOptions) -> Result<PosedImages, IoError> {
    read_blender_transforms(&dir.join(format!("transforms_{split}.json")), opts)
}

/// Reads a Blender/NeRF-synthetic transforms file; image paths are relative to its folder.
pub fn read_blender_transforms(path: &Path, opts: &LoadOptions) -> Result<PosedImages, IoError> {
    check_options(path, opts)?;
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let root: Value = serde_json::from_str(&text).map_err(|e| IoError::Text {
        path: path.to_path_buf(),
        line: e.line(),
        message: format!("not valid JSON: {e}"),
    })?;
    let angle_x = number(path, root.get("camera_angle_x"), "camera_angle_x")?;
    if !(angle_x > 0.0 && angle_x < std::f64::consts::PI) {
        return Err(invalid(
            path,
            format!("field `camera_angle_x`: {angle_x} is not an angle in (0, π) radians"),
        ));
    }
    let file_size = match (root.get("w"), root.get("h")) {
        (Some(w), Some(h)) => Some((
            number(path, Some(w), "w")? as u32,
            number(path, Some(h), "h")? as u32,
        )),
        _ => None,
    };
    let frames = match root.get("frames") {
        Some(Value::Array(f)) => f,
        Some(other) => {
            return Err(invalid(
                path,
                format!("field `frames`: expected an array, found {}", kind(other)),
            ));
        }
        None => return Err(invalid(path, "field `frames` is missing")),
    };
    if frames.is_empty() {
        return Err(invalid(path, "field `frames` is empty"));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let n = opts.downscale;
    let mut images = Vec::with_capacity(frames.len());
    // The full-resolution size shared by all frames: the first image sets it.
    let mut size: Option<(u32, u32)> = file_size;
    for (i, frame) in frames.iter().enumerate() {
        let fp = match frame.get("file_path") {
            Some(Value::String(s)) => s,
            Some(other) => {
                return Err(invalid(
                    path,
                    format!(
                        "field `frames[{i}].file_path`: expected a string, found {}",
                        kind(other)
                    ),
                ));
            }
            None => {
                return Err(invalid(
                    path,
                    format!("field `frames[{i}].file_path` is missing"),
                ));
            }
        };
        let c2w = matrix4(path, frame.get("transform_matrix"), i)?;
        let mut img_path = base.join(fp.trim_start_matches("./"));
        if img_path.extension().is_none() {
            img_path.set_extension("png");
        }
        let name = img_path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| format!("frame_{i}"));
        let want = match opts.images {
            ImagePolicy::Required => true,
            ImagePolicy::IfPresent => img_path.is_file(),
            ImagePolicy::Skip => false,
        };
        let rgba = if want {
            let (w, h, rgb, alpha) = load_rgba(&img_path, opts.background)?;
            match size {
                Some(s) if s != (w, h) => {
                    return Err(invalid(
                        &img_path,
                        format!(
                            "image is {w}x{h} but frame {i} of {} expects {}x{} like the others",
                            path.display(),
                            s.0,
                            s.1
                        ),
                    ));
                }
                _ => size = Some((w, h)),
            }
            let (w, h, n) = (w as usize, h as usize, n as usize);
            Some((
                downsample(&rgb, w, h, n),
                alpha.map(|a| downsample_channels(&a, w, h, n, 1)),
            ))
        } else {
            None
        };
        images.push((name, img_path, c2w, rgba));
    }
    let (w_full, h_full) = size.or(opts.default_size).ok_or_else(|| {
        invalid(
            path,
            "no image exists and the file gives no `w`/`h`: the image size is unknown",
        )
    })?;
    let (w, h) = (w_full / n, h_full / n);
    if w == 0 || h == 0 {
        return Err(invalid(
            path,
            format!("downscale {n} leaves no pixels of {w_full}x{h_full}"),
        ));
    }
    let focal = 0.5 * w_full as f64 / (0.5 * angle_x).tan() / n as f64;
    // The principal point is the centre of the full image, scaled like the pixels (corner convention).
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        w as u64,
        h as u64,
        vec![
            focal,
            focal,
            0.5 * w_full as f64 / n as f64,
            0.5 * h_full as f64 / n as f64,
        ],
    )
    .map_err(|e| invalid(path, format!("camera: {e}")))?;
    let images = images
        .into_iter()
        .map(|(name, img_path, c2w, rgba)| {
            let (rgb, alpha) = rgba.unzip();
            PosedImage {
                name,
                path: img_path,
                camera: camera.clone(),
                cam_from_world: cam_from_world_opengl(&c2w),
                rgb,
                alpha: alpha.flatten(),
            }
        })
        .collect();
    Ok(PosedImages {
        images,
        near: opts.near.unwrap_or(2.0),
        far: opts.far.unwrap_or(6.0),
        scene_bound: Some(1.5),
        background: opts.background,
        center: Vector3::zeros(),
        scale: 1.0,
    })
}

fn matrix4(path: &Path, v: Option<&Value>, i: usize) -> Result<[[f64; 4]; 4], IoError> {
    let field = format!("frames[{i}].transform_matrix");
    let rows = match v {
        Some(Value::Array(r)) if r.len() == 4 || r.len() == 3 => r,
        Some(_) => {
            return Err(invalid(
                path,
                format!("field `{field}`: expected a 4x4 array of numbers"),
            ));
        }
        None => return Err(invalid(path, format!("field `{field}` is missing"))),
    };
    let mut m = [
        [0.0, 0.0, 0.0, 0.0],
        [0.0; 4],
        [0.0; 4],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for (r, row) in rows.iter().enumerate() {
        let cols = match row {
            Value::Array(c) if c.len() == 4 => c,
            _ => {
                return Err(invalid(
                    path,
                    format!("field `{field}[{r}]`: expected an array of 4 numbers"),
                ));
            }
        };
        for (c, x) in cols.iter().enumerate() {
            m[r][c] = number(path, Some(x), &format!("{field}[{r}][{c}]"))?;
        }
    }
    Ok(m)
}

/// `cam_from_world` of an OpenGL camera-to-world matrix (camera x right, y up, z backward).
pub fn cam_from_world_opengl(c2w: &[[f64; 4]; 4]) -> Rigid3 {
    // Flipping the y and z camera axes turns OpenGL axes into Cairn's.
    let world_from_cam = Matrix3::new(
        c2w[0][0], -c2w[0][1], -c2w[0][2], //
        c2w[1][0], -c2w[1][1], -c2w[1][2], //
        c2w[2][0], -c2w[2][1], -c2w[2][2],
    );
    let center = Vector3::new(c2w[0][3], c2w[1][3], c2w[2][3]);
    rigid_from_world_from_cam(&world_from_cam, &center)
}

fn rigid_from_world_from_cam(world_from_cam: &Matrix3<f64>, center: &Vector3<f64>) -> Rigid3 {
    // Files carry float noise: re-orthonormalise (Gram–Schmidt, third axis as a cross product so the frame
    // stays right-handed), then convert with Shepperd's method, exact at every angle. nalgebra's iterative
    // `Rotation3::from_matrix` (behind `cairn_core::rotation::quat_from_matrix`) starts from the identity
    // and stays there for rotations of exactly 180°, which Blender test cameras have (`lego` test r_0).
    let x = world_from_cam.column(0).normalize();
    let y0 = world_from_cam.column(1);
    let y = (y0 - x * x.dot(&y0)).normalize();
    let z = x.cross(&y);
    let cam_from_world = Matrix3::from_columns(&[x, y, z]).transpose();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(cam_from_world));
    Rigid3::from_center(q, center)
}

/// Decodes an image into row-major RGB `f32`, compositing any alpha on `background`.
pub fn load_rgb(path: &Path, background: [f32; 3]) -> Result<(u32, u32, Vec<f32>), IoError> {
    let (w, h, rgb, _) = load_rgba(path, background)?;
    Ok((w, h, rgb))
}

/// Width, height, row-major RGB composited on a background, and the opacity when any is below 1.
pub type Rgba = (u32, u32, Vec<f32>, Option<Vec<f32>>);

/// [`load_rgb`], and the opacity of each pixel when any is below 1.
pub fn load_rgba(path: &Path, background: [f32; 3]) -> Result<Rgba, IoError> {
    if !path.is_file() {
        return Err(invalid(path, "image file is missing"));
    }
    let img = image::open(path).map_err(|e| invalid(path, format!("cannot decode image: {e}")))?;
    let rgba = img.to_rgba32f();
    let (w, h) = (rgba.width(), rgba.height());
    let mut out = Vec::with_capacity(w as usize * h as usize * 3);
    let mut alpha = Vec::with_capacity(w as usize * h as usize);
    for p in rgba.pixels() {
        let a = p.0[3];
        for (c, bg) in p.0[..3].iter().zip(background) {
            out.push(c * a + bg * (1.0 - a));
        }
        alpha.push(a);
    }
    let translucent = alpha.iter().any(|&a| a < 1.0);
    Ok((w, h, out, translucent.then_some(alpha)))
}

/// Box-downsamples row-major RGB by `n`, dropping the partial last row/column blocks.
pub fn downsample(rgb: &[f32], w: usize, h: usize, n: usize) -> Vec<f32> {
    downsample_channels(rgb, w, h, n, 3)
}

/// [`downsample`] for row-major pixels of `ch` channels.
pub fn downsample_channels(data: &[f32], w: usize, h: usize, n: usize, ch: usize) -> Vec<f32> {
    if n == 1 {
        return data.to_vec();
    }
    let (wo, ho) = (w / n, h / n);
    let mut out = vec![0.0f32; wo * ho * ch];
    let norm = 1.0 / (n * n) as f32;
    for y in 0..ho {
        for dy in 0..n {
            let row = &data[(y * n + dy) * w * ch..];
            for x in 0..wo {
                let o = &mut out[(y * wo + x) * ch..(y * wo + x) * ch + ch];
                for dx in 0..n {
                    let p = &row[(x * n + dx) * ch..(x * n + dx) * ch + ch];
                    for (a, b) in o.iter_mut().zip(p) {
                        *a += b;
                    }
                }
            }
        }
    }
    out.iter_mut().for_each(|v| *v *= norm);
    out
}

/// Reads a little-endian `float64` `.npy` array of two dimensions: `(rows, cols, values)`.
///
/// Only what `poses_bounds.npy` needs: format 1.0–3.0, dtype `<f8`, C order.
pub fn read_npy_f64(path: &Path) -> Result<(usize, usize, Vec<f64>), IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let bad = |offset: u64, message: &str| IoError::Binary {
        path: path.to_path_buf(),
        offset,
        message: message.to_string(),
    };
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad(0, "not a .npy file (no \\x93NUMPY magic)"));
    }
    let (hlen, hstart) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => return Err(bad(6, "unsupported .npy version")),
    };
    let header = bytes
        .get(hstart..hstart + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad(hstart as u64, "truncated or non-text header"))?;
    if !header.contains("'descr': '<f8'") {
        return Err(bad(
            hstart as u64,
            "dtype must be little-endian float64 ('<f8')",
        ));
    }
    if header.contains("'fortran_order': True") {
        return Err(bad(
            hstart as u64,
            "Fortran-ordered arrays are not supported",
        ));
    }
    let shape = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .map(|s| s.trim().trim_start_matches('('))
        .ok_or_else(|| bad(hstart as u64, "header has no shape"))?;
    let dims: Vec<usize> = shape
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad(hstart as u64, "shape is not a tuple of integers"))?;
    let [rows, cols] = dims[..] else {
        return Err(bad(hstart as u64, "expected a two-dimensional array"));
    };
    let data = &bytes[hstart + hlen..];
    if data.len() != rows * cols * 8 {
        return Err(bad(
            (hstart + hlen) as u64,
            &format!(
                "expected {} bytes of data for shape ({rows}, {cols}), found {}",
                rows * cols * 8,
                data.len()
            ),
        ));
    }
    let values = data
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    Ok((rows, cols, values))
}

/// Reads an LLFF scene: `poses_bounds.npy` and the images in `images_{downscale}/` (or `images/` when
/// `downscale` is 1), in sorted file-name order like the rows.
pub fn read_llff(dir: &Path, opts: &LoadOptions) -> Result<PosedImages, IoError> {
    let npy = dir.join("poses_bounds.npy");
    check_options(&npy, opts)?;
    let (rows, cols, v) = read_npy_f64(&npy)?;
    if cols != 17 {
        return Err(invalid(
            &npy,
            format!("expected 17 columns per row, found {cols}"),
        ));
    }
    let folder = if opts.downscale == 1 {
        dir.join("images")
    } else {
        dir.join(format!("images_{}", opts.downscale))
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
        .map_err(|e| IoError::io(&folder, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.len() != rows {
        return Err(invalid(
            &folder,
            format!(
                "{} images but {} rows in {}",
                files.len(),
                rows,
                npy.display()
            ),
        ));
    }
    let mut centers = Vec::with_capacity(rows);
    let mut rots = Vec::with_capacity(rows);
    let mut min_near = f64::INFINITY;
    let mut max_far = 0.0f64;
    for r in 0..rows {
        let row = &v[r * 17..r * 17 + 17];
        let m = |i: usize, j: usize| row[i * 5 + j];
        // Columns [down, right, backward] → OpenCV [right, down, forward].
        let world_from_cam = Matrix3::new(
            m(0, 1),
            m(0, 0),
            -m(0, 2), //
            m(1, 1),
            m(1, 0),
            -m(1, 2), //
            m(2, 1),
            m(2, 0),
            -m(2, 2),
        );
        if !row.iter().all(|x| x.is_finite()) || (world_from_cam.determinant() - 1.0).abs() > 1e-3 {
            return Err(invalid(&npy, format!("row {r}: not a finite rotation")));
        }
        rots.push(world_from_cam);
        centers.push(Vector3::new(m(0, 3), m(1, 3), m(2, 3)));
        if !(row[15] > 0.0 && row[16] > row[15]) {
            return Err(invalid(
                &npy,
                format!(
                    "row {r}: bounds {} {} are not 0 < near < far",
                    row[15], row[16]
                ),
            ));
        }
        min_near = min_near.min(row[15]);
        max_far = max_far.max(row[16]);
    }
    let mean = centers.iter().sum::<Vector3<f64>>() / rows as f64;
    let scale = 1.0 / (0.75 * min_near);
    let mut images = Vec::with_capacity(rows);
    let mut size: Option<(u32, u32)> = None;
    for r in 0..rows {
        let row = &v[r * 17..r * 17 + 17];
        let (h_full, w_full, f_full) = (row[4], row[9], row[14]);
        let (w, h, rgb) = load_rgb(&files[r], opts.background)?;
        if let Some(s) = size
            && s != (w, h)
        {
            return Err(invalid(
                &files[r],
                format!("image is {w}x{h}, the others {}x{}", s.0, s.1),
            ));
        }
        size = Some((w, h));
        let factor = h_full / h as f64;
        if factor.is_nan() || factor <= 0.0 || ((w_full / factor) - w as f64).abs() > 1.0 {
            return Err(invalid(
                &files[r],
                format!(
                    "image is {w}x{h}, which is not a downscale of {w_full}x{h_full} in {}",
                    npy.display()
                ),
            ));
        }
        let f = f_full / factor;
        let camera = Camera::new(
            CameraId(1),
            CameraModel::Pinhole,
            w as u64,
            h as u64,
            vec![f, f, 0.5 * w as f64, 0.5 * h as f64],
        )
        .map_err(|e| invalid(&npy, format!("row {r}: camera: {e}")))?;
        let center = (centers[r] - mean) * scale;
        let name = files[r]
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        images.push(PosedImage {
            name,
            path: files[r].clone(),
            camera,
            cam_from_world: rigid_from_world_from_cam(&rots[r], &center),
            rgb: Some(rgb),
            alpha: None,
        });
    }
    Ok(PosedImages {
        images,
        near: opts.near.unwrap_or(0.9 * min_near * scale),
        far: opts.far.unwrap_or(1.1 * max_far * scale),
        scene_bound: None,
        background: opts.background,
        center: mean,
        scale,
    })
}

/// Reads a COLMAP model (`dir/sparse/0`, `dir/sparse` or `dir` itself) and its registered images from
/// `dir/images/`, downscaled by box averaging with the intrinsics scaled to match.
pub fn read_colmap(dir: &Path, opts: &LoadOptions) -> Result<PosedImages, IoError> {
    check_options(dir, opts)?;
    let model_dir = [dir.join("sparse/0"), dir.join("sparse"), dir.to_path_buf()]
        .into_iter()
        .find(|d| crate::colmap::detect_format(d).is_ok())
        .ok_or_else(|| invalid(dir, "no COLMAP model in sparse/0, sparse or here"))?;
    let rec = crate::colmap::read_model(&model_dir)?;
    let image_dir = dir.join("images");
    let n = opts.downscale as usize;
    let regs: Vec<_> = rec.registered_images().collect();
    if regs.is_empty() {
        return Err(invalid(&model_dir, "the model has no registered images"));
    }
    let centers: Vec<Vector3<f64>> = regs.iter().map(|im| im.cam_from_world.center()).collect();
    let mean = centers.iter().sum::<Vector3<f64>>() / centers.len() as f64;
    let radius = centers
        .iter()
        .map(|c| (c - mean).norm())
        .fold(0.0, f64::max);
    let scale = if radius > 0.0 { 4.0 / radius } else { 1.0 };
    // Near/far: the 1st and 99th percentiles of the points' depths over all images, with margins.
    let mut depths = Vec::new();
    for im in &regs {
        for (_, p) in rec.points3d() {
            let z = im.cam_from_world.apply(&p.xyz).z;
            if z > 0.0 {
                depths.push(z * scale);
            }
        }
    }
    depths.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        depths
            .get(((depths.len() as f64 - 1.0) * q) as usize)
            .copied()
    };
    let near = opts.near.or(pct(0.01).map(|d| 0.8 * d)).unwrap_or(0.1);
    let far = opts.far.or(pct(0.99).map(|d| 1.2 * d)).unwrap_or(4.0 * 3.0);
    let mut images = Vec::with_capacity(regs.len());
    for (im, c) in regs.iter().zip(&centers) {
        let cam = rec.camera(im.camera_id()).ok_or_else(|| {
            invalid(
                &model_dir,
                format!("image {} names a missing camera", im.name),
            )
        })?;
        let path = image_dir.join(&im.name);
        let rgb = match opts.images {
            ImagePolicy::Skip => None,
            ImagePolicy::IfPresent if !path.is_file() => None,
            _ => {
                let (w, h, rgb) = load_rgb(&path, opts.background)?;
                if (w as u64, h as u64) != (cam.width, cam.height) {
                    return Err(invalid(
                        &path,
                        format!(
                            "image is {w}x{h} but camera {} is {}x{}",
                            cam.id, cam.width, cam.height
                        ),
                    ));
                }
                Some(downsample(&rgb, w as usize, h as usize, n))
            }
        };
        let mut params = cam.params.clone();
        for &i in cam
            .model
            .focal_idxs()
            .iter()
            .chain(cam.model.principal_point_idxs())
        {
            params[i] /= n as f64;
        }
        let camera = Camera::new(
            cam.id,
            cam.model,
            cam.width / n as u64,
            cam.height / n as u64,
            params,
        )
        .map_err(|e| invalid(&model_dir, format!("camera {}: {e}", cam.id)))?;
        let name = Path::new(&im.name)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        images.push(PosedImage {
            name,
            path,
            camera,
            cam_from_world: Rigid3::from_center(im.cam_from_world.rotation, &((c - mean) * scale)),
            rgb,
            alpha: None,
        });
    }
    Ok(PosedImages {
        images,
        near,
        far,
        scene_bound: None,
        background: opts.background,
        center: mean,
        scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point in front of a Blender camera projects to the same pixel through the OpenGL pinhole formula
    /// (u = cx + f x/(-z), v = cy - f y/(-z) in OpenGL camera axes) and through Cairn's converted pose.
    #[test]
    fn blender_point_projects_to_same_pixel_both_ways() {
        let c2w = [
            [-0.9999, 0.0042, -0.0133, -0.0538],
            [-0.0140, -0.2997, 0.9539, 3.8455],
            [0.0, 0.9541, 0.2997, 1.2081],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let cam_from_world = cam_from_world_opengl(&c2w);
        let (f, cx, cy) = (138.9, 50.0, 50.0);
        let p = Vector3::new(0.3, -0.2, 0.4);
        // OpenGL: camera coordinates are c2w⁻¹ p with the exact (non-orthonormalised) matrix.
        let r = Matrix3::new(
            c2w[0][0], c2w[0][1], c2w[0][2], c2w[1][0], c2w[1][1], c2w[1][2], c2w[2][0], c2w[2][1],
            c2w[2][2],
        );
        let t = Vector3::new(c2w[0][3], c2w[1][3], c2w[2][3]);
        let q = r.try_inverse().unwrap() * (p - t);
        let (u_gl, v_gl) = (cx + f * q.x / -q.z, cy - f * q.y / -q.z);
        let cam = Camera::new(
            CameraId(1),
            CameraModel::Pinhole,
            100,
            100,
            vec![f, f, cx, cy],
        )
        .unwrap();
        let pc = cam_from_world.apply(&p);
        assert!(pc.z > 0.0, "point must be in front");
        let uv = cam.img_from_cam(&pc).unwrap();
        assert!(
            (uv.x - u_gl).abs() < 0.05 && (uv.y - v_gl).abs() < 0.05,
            "{uv:?} vs {u_gl} {v_gl}"
        );
    }

    /// lego's test r_0 is a rotation of exactly 180°: its pose must still look at the object.
    #[test]
    fn half_turn_pose_is_exact() {
        let c2w = [
            [-0.9999999403953552, 0.0, 0.0, 0.0],
            [
                0.0,
                -0.7341099977493286,
                0.6790305972099304,
                2.737260103225708,
            ],
            [
                0.0,
                0.6790306568145752,
                0.7341098785400391,
                2.959291696548462,
            ],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let pose = cam_from_world_opengl(&c2w);
        // The optical axis is the OpenGL -z column.
        let axis = pose.viewing_direction();
        assert!(
            (axis - Vector3::new(0.0, -0.6790306, -0.7341099)).norm() < 1e-6,
            "{axis:?}"
        );
        assert!(
            (pose.center() - Vector3::new(0.0, 2.737260103225708, 2.959291696548462)).norm() < 1e-9
        );
    }

    /// The same for an LLFF row ([down, right, backward] columns).
    #[test]
    fn llff_axes() {
        // A camera at the origin looking along world -z with "down" = world -y: LLFF R = [[0,1,0],[-1,0,0],[0,0,1]].
        let down = Vector3::new(0.0, -1.0, 0.0);
        let right = Vector3::new(1.0, 0.0, 0.0);
        let back = Vector3::new(0.0, 0.0, 1.0);
        let world_from_cam = Matrix3::from_columns(&[right, down, -back]);
        let pose = rigid_from_world_from_cam(&world_from_cam, &Vector3::zeros());
        // A point ahead (world -z), slightly right (+x) and up (+y): positive x, negative y in the camera.
        let pc = pose.apply(&Vector3::new(0.5, 0.25, -2.0));
        assert!(pc.z > 0.0 && pc.x > 0.0 && pc.y < 0.0, "{pc:?}");
    }

    #[test]
    fn downsample_averages_blocks() {
        let rgb: Vec<f32> = (0..4 * 2 * 3).map(|i| i as f32).collect();
        let out = downsample(&rgb, 4, 2, 2);
        assert_eq!(out.len(), 2 * 3);
        // Block (0,0): pixels 0,1,4,5 → channel 0 values 0,3,12,15.
        assert!((out[0] - 7.5).abs() < 1e-6);
    }
}
