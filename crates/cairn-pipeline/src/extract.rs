//! Feature extraction: every image of a folder into the database (cameras, images, SIFT keypoints and
//! descriptors), re-using what an earlier run stored.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cairn_core::{Camera, CameraId, CameraModel, Progress, Stage};
use cairn_features::exif::{ExifFocal, read_exif_focal};
use cairn_features::image::{colors_at, gray_of, load_image};
use cairn_features::{FeatureKeypoint, Features, FeaturesError, SiftOptions, extract_sift};
use rayon::prelude::*;

use crate::PipelineError;
use crate::database::Database;

/// File extensions read as images (compared case-insensitively).
pub const IMAGE_EXTENSIONS: &[&str] = &["png", "jpg", "jpeg", "pgm", "ppm", "pnm"];

/// How cameras are assigned to images.
#[derive(Debug, Clone)]
pub struct CameraOptions {
    pub model: CameraModel,
    /// Parameters in COLMAP's order for `model`; `None` uses a prior: the EXIF focal length when the file
    /// has one (then marked `prior_focal_length`, as COLMAP does; see [`crate::exif`]), else 1.2 ·
    /// max(width, height) (COLMAP's default), principal point at the centre, no distortion.
    pub params: Option<Vec<f64>>,
    /// One camera shared by every image (needs equal image sizes).
    pub single_camera: bool,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            model: CameraModel::SimpleRadial,
            params: None,
            single_camera: false,
        }
    }
}

impl CameraOptions {
    /// The options a user asked for: `model` (default SIMPLE_RADIAL) and known `params`, which need their
    /// model named, since their order depends on it (four numbers read as PINHOLE's fx, fy, cx, cy would
    /// be SIMPLE_RADIAL's f, cx, cy, k).
    pub fn given(
        model: Option<CameraModel>,
        params: Option<Vec<f64>>,
        single_camera: bool,
    ) -> Result<Self, PipelineError> {
        if params.is_some() && model.is_none() {
            return Err(PipelineError::InvalidOption {
                name: "camera_params",
                reason: "needs the camera model named (camera_model): the parameters' order depends on it"
                    .into(),
            });
        }
        let options = Self {
            model: model.unwrap_or(Self::default().model),
            params,
            single_camera,
        };
        options.validate()?;
        Ok(options)
    }

    /// Given parameters must fit the model (count and values).
    pub fn validate(&self) -> Result<(), PipelineError> {
        if let Some(p) = &self.params {
            self.model
                .validate_params(p)
                .map_err(|e| PipelineError::InvalidOption {
                    name: "camera_params",
                    reason: e.to_string(),
                })?;
        }
        Ok(())
    }
}

/// What [`extract_folder`] did.
#[derive(Debug, Default)]
pub struct ExtractReport {
    pub images: usize,
    pub keypoints: usize,
    /// Images whose camera focal length came from EXIF.
    pub exif_focal: usize,
    /// Images already in the database, left as they were.
    pub skipped_existing: usize,
    /// Files without an image extension.
    pub skipped_non_images: Vec<PathBuf>,
    /// Images that could not be read, with why; the others were processed.
    pub failed: Vec<FeaturesError>,
    /// The colour under each keypoint of the images extracted by this run, by image name (read while
    /// the image was decoded for SIFT, so the mapper's coloured points need no second decoding).
    pub colors: HashMap<String, Vec<[u8; 3]>>,
    pub seconds: f64,
}

/// The image files of `dir` in name order, and the other files.
pub fn list_images(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), PipelineError> {
    let io = |source| PipelineError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut images = Vec::new();
    let mut others = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if !path.is_file() {
            continue;
        }
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)));
        if is_image {
            images.push(path);
        } else {
            others.push(path);
        }
    }
    images.sort();
    others.sort();
    Ok((images, others))
}

/// Extracts SIFT from every image of `dir` and stores cameras, images, keypoints and descriptors in `db`.
/// Images are named by their file name; those already in the database are left as they are. Reports
/// [`Stage::Features`], one unit per image.
pub fn extract_folder(
    dir: &Path,
    db: &mut Database,
    sift: &SiftOptions,
    cams: &CameraOptions,
    progress: &dyn Progress,
) -> Result<ExtractReport, PipelineError> {
    sift.validate()?;
    cams.validate()?;
    let t0 = Instant::now();
    let (paths, others) = list_images(dir)?;
    let mut report = ExtractReport {
        skipped_non_images: others,
        ..Default::default()
    };
    let mut todo = Vec::new();
    for p in paths {
        let name = file_name(&p);
        if db.image_by_name(&name)?.is_some() {
            report.skipped_existing += 1;
        } else {
            todo.push((name, p));
        }
    }
    let total = todo.len();
    progress.begin(Stage::Features, total as u64);
    // A shared camera of an earlier run is this run's too (a run killed half-way must not leave two).
    let mut shared_camera: Option<(CameraId, usize, usize)> = None;
    if cams.single_camera
        && let Some(first) = db.images()?.first()
        && let Some(c) = db
            .cameras()?
            .iter()
            .find(|c| c.camera.id == first.camera_id)
    {
        shared_camera = Some((
            c.camera.id,
            c.camera.width as usize,
            c.camera.height as usize,
        ));
    }
    // Chunks bound memory (one scale space per thread) while keeping every core busy; results are written
    // in name order, so ids do not depend on thread timing.
    let chunk = 2 * rayon::current_num_threads().max(1);
    let mut done = 0;
    for batch in todo.chunks(chunk) {
        crate::stop_if_asked(progress, Stage::Features)?;
        type Extracted = (Features, Vec<[u8; 3]>);
        let results: Vec<(Result<Extracted, FeaturesError>, Option<ExifFocal>)> = batch
            .par_iter()
            .map(|(_, p)| {
                let exif = cams.params.is_none().then(|| read_exif_focal(p)).flatten();
                let extracted = load_image(p).and_then(|img| {
                    let f = extract_sift(&gray_of(&img), sift)?;
                    let colors = colors_at(&img, f.keypoints.iter().map(|k| (k.x, k.y)));
                    Ok((f, colors))
                });
                (extracted, exif)
            })
            .collect();
        for ((name, _), (res, exif)) in batch.iter().zip(results) {
            done += 1;
            progress.advance_to(done as u64);
            let (f, colors) = match res {
                Ok(r) => r,
                Err(e) => {
                    report.failed.push(e);
                    continue;
                }
            };
            // One transaction per image: a killed run keeps every image it finished, a camera is never
            // stored without its image, and the file does not depend on how many images a batch held
            // (the number of threads).
            db.transaction(|db| {
                let camera_id = match shared_camera {
                    Some((id, w, h)) if cams.single_camera => {
                        if (w, h) != (f.width, f.height) {
                            return Err(PipelineError::InvalidOption {
                                name: "single_camera",
                                reason: format!(
                                    "image {name} is {}x{}, the shared camera {w}x{h}",
                                    f.width, f.height
                                ),
                            });
                        }
                        id
                    }
                    _ => {
                        let exif_focal = exif.and_then(|e| e.focal_px(f.width, f.height, None));
                        let params = match &cams.params {
                            Some(p) => p.clone(),
                            None => cams.model.default_params(
                                exif_focal.unwrap_or(1.2 * f.width.max(f.height) as f64),
                                f.width as u64,
                                f.height as u64,
                            ),
                        };
                        if cams.params.is_none() && exif_focal.is_some() {
                            report.exif_focal += 1;
                        }
                        let camera = Camera::new(
                            CameraId(0),
                            cams.model,
                            f.width as u64,
                            f.height as u64,
                            params,
                        )?;
                        let id =
                            db.add_camera(&camera, cams.params.is_some() || exif_focal.is_some())?;
                        shared_camera = Some((id, f.width, f.height));
                        id
                    }
                };
                let image_id = db.add_image(name, camera_id)?;
                let kps: Vec<FeatureKeypoint> = f.keypoints.iter().map(|k| k.to_affine()).collect();
                db.write_keypoints(image_id, &kps)?;
                db.write_descriptors(image_id, &f.descriptors)?;
                report.images += 1;
                report.keypoints += f.len();
                report.colors.insert(name.clone(), colors);
                Ok(())
            })?;
        }
    }
    progress.end();
    report.seconds = t0.elapsed().as_secs_f64();
    Ok(report)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

impl std::fmt::Display for ExtractReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "features: {} images, {} keypoints, {} already in the database, {} not images, {} unreadable, {:.2} s",
            self.images,
            self.keypoints,
            self.skipped_existing,
            self.skipped_non_images.len(),
            self.failed.len(),
            self.seconds
        )
    }
}
