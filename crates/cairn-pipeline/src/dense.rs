//! The dense stage: a sparse model and its photos in, COLMAP's dense workspace out.
//!
//! ```text
//! dense/0/images/NAME                          undistorted photos (PINHOLE)
//! dense/0/sparse/{cameras,images,points3D}.bin the model with PINHOLE cameras and undistorted keypoints
//! dense/0/stereo/depth_maps/NAME.{photometric,geometric}.bin
//! dense/0/stereo/normal_maps/NAME.{photometric,geometric}.bin
//! dense/0/stereo/{patch-match,fusion}.cfg
//! dense/0/fused.ply, fused.ply.vis               the cloud and, per point, the images that see it
//! report/dense.json, report/depth/NAME.png, report/normal/NAME.png
//! ```
//!
//! Every file is written to a temporary name and renamed into place, so a map on disk is whole; a run
//! started again keeps the maps already there (when their size is right) and computes the others.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cairn_core::{Camera, CameraId, ImageId, Progress, Stage};
use cairn_io::colmap::{
    DenseMap, ModelFormat, read_dense_map, read_dense_map_header, read_model, write_dense_map,
    write_fusion_config, write_fusion_visibility, write_model, write_patch_match_config,
};
use cairn_io::ply::{PlyOptions, PointCloud, write_ply};
use cairn_io::{IoError, write_atomic};
use cairn_mvs::{
    DepthNormalMap, FusedCloud, FusionImage, FusionOptions, Gray, Intrinsics, PatchMatchOptions,
    Pyramid, StereoImage, StereoProblem, ViewSelectionOptions, fuse, select_views, undistort_rgb,
    undistorted_camera,
};
use cairn_scene::{Image, Point2D, Reconstruction};
use nalgebra::{Vector2, Vector3};
use serde::Serialize;
use tracing::warn;

use crate::{PipelineError, Workspace, stop_if_asked, with_threads, write_json};

/// Options of [`dense`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DenseOptions {
    /// Which sparse model (`sparse/K`) to densify; the output goes to `dense/K`. Default 0.
    pub model: usize,
    /// The undistorted images (and so the depth maps) are scaled down to at most this many pixels on the
    /// longer side; 0 keeps them whole. Default 1600.
    pub max_image_size: usize,
    pub views: ViewSelectionOptions,
    pub patch_match: PatchMatchOptions,
    pub fusion: FusionOptions,
    /// Write colour-mapped depth and normal PNGs of the geometric maps into `report/`. Default true.
    pub figures: bool,
    /// Worker threads; `None`: the caller's rayon pool. The result does not depend on it.
    pub threads: Option<usize>,
    /// The seed of PatchMatch's random hypotheses. Default 0.
    pub seed: u64,
}

impl Default for DenseOptions {
    fn default() -> Self {
        Self {
            model: 0,
            max_image_size: 1600,
            views: ViewSelectionOptions::default(),
            patch_match: PatchMatchOptions::default(),
            fusion: FusionOptions::default(),
            figures: true,
            threads: None,
            seed: 0,
        }
    }
}

impl DenseOptions {
    pub fn validate(&self) -> Result<(), PipelineError> {
        let invalid = |e: cairn_mvs::MvsError| match e {
            cairn_mvs::MvsError::InvalidOption { field, message } => PipelineError::InvalidOption {
                name: field,
                reason: message,
            },
            other => PipelineError::InvalidOption {
                name: "dense",
                reason: other.to_string(),
            },
        };
        self.views.validate().map_err(invalid)?;
        self.patch_match.validate().map_err(invalid)?;
        self.fusion.validate().map_err(invalid)?;
        if self.max_image_size != 0 && self.max_image_size < 16 {
            return Err(PipelineError::InvalidOption {
                name: "max_image_size",
                reason: "must be 0 (no limit) or at least 16 pixels".into(),
            });
        }
        Ok(())
    }
}

/// What happened to one image.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DenseImageReport {
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub sources: Vec<String>,
    /// Share of pixels with a depth after the geometric pass and its filter.
    pub coverage: f64,
    /// The maps were on disk from an earlier run and kept.
    pub reused: bool,
    /// Why the image has no maps, when it has none.
    pub skipped: Option<String>,
}

/// Time spent in one stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DenseStageTime {
    pub stage: &'static str,
    pub seconds: f64,
}

/// The dense stage's report: `report/dense.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DenseReport {
    pub workspace: String,
    pub images: Vec<DenseImageReport>,
    pub num_points: usize,
    pub stages: Vec<DenseStageTime>,
    pub total_seconds: f64,
    pub options: DenseOptions,
}

impl std::fmt::Display for DenseReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let with_maps = self.images.iter().filter(|i| i.skipped.is_none()).count();
        let (w, h) = self.images.first().map_or((0, 0), |i| (i.width, i.height));
        writeln!(
            f,
            "dense: {} of {} images with depth maps ({w}x{h}), {} fused points in {:.1} s",
            with_maps,
            self.images.len(),
            self.num_points,
            self.total_seconds
        )?;
        for s in &self.stages {
            writeln!(f, "  {:<17} {:>8.1} s", s.stage, s.seconds)?;
        }
        for i in self.images.iter().filter(|i| i.skipped.is_some()) {
            writeln!(
                f,
                "  {}: no maps: {}",
                i.name,
                i.skipped.as_deref().unwrap_or_default()
            )?;
        }
        Ok(())
    }
}

/// The dense cloud and the report of [`dense`].
#[derive(Clone, Debug)]
pub struct DenseOutput {
    pub cloud: FusedCloud,
    /// The dense model (PINHOLE cameras), as written to `dense/K/sparse`.
    pub model: Reconstruction,
    pub report: DenseReport,
}

/// The paths of one dense workspace (`dense/K`).
#[derive(Clone, Debug)]
pub struct DenseWorkspace {
    pub root: PathBuf,
}

/// Which pass a map comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapKind {
    Photometric,
    Geometric,
}

impl MapKind {
    fn suffix(self) -> &'static str {
        match self {
            MapKind::Photometric => "photometric",
            MapKind::Geometric => "geometric",
        }
    }
}

impl DenseWorkspace {
    pub fn images(&self) -> PathBuf {
        self.root.join("images")
    }
    pub fn sparse(&self) -> PathBuf {
        self.root.join("sparse")
    }
    pub fn stereo(&self) -> PathBuf {
        self.root.join("stereo")
    }
    pub fn depth_map(&self, name: &str, kind: MapKind) -> PathBuf {
        self.stereo()
            .join("depth_maps")
            .join(format!("{name}.{}.bin", kind.suffix()))
    }
    pub fn normal_map(&self, name: &str, kind: MapKind) -> PathBuf {
        self.stereo()
            .join("normal_maps")
            .join(format!("{name}.{}.bin", kind.suffix()))
    }
    pub fn fused(&self) -> PathBuf {
        self.root.join("fused.ply")
    }
    pub fn fused_visibility(&self) -> PathBuf {
        self.root.join("fused.ply.vis")
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> PipelineError + '_ {
    move |source| PipelineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn create_dir(path: &Path) -> Result<(), PipelineError> {
    std::fs::create_dir_all(path).map_err(io_err(path))
}

/// One registered image, undistorted.
struct DenseImage {
    id: ImageId,
    name: String,
    camera: Camera,
    intrinsics: Intrinsics,
    cam_from_world: cairn_core::Rigid3,
    rgb: Vec<u8>,
}

impl DenseImage {
    fn width(&self) -> usize {
        self.camera.width as usize
    }
    fn height(&self) -> usize {
        self.camera.height as usize
    }
}

/// Multi-view stereo on model `options.model` of `workspace`, with the photos in `images_dir` (the
/// folder `reconstruct` read): undistortion, view selection, PatchMatch (photometric, then geometric),
/// fusion. See the module docs for what is written.
///
/// Errors name the file: no model in the workspace, a photo missing or of another size than its camera,
/// fewer than two registered images.
pub fn dense(
    images_dir: &Path,
    workspace: &Workspace,
    options: &DenseOptions,
    progress: &dyn Progress,
) -> Result<DenseOutput, PipelineError> {
    options.validate()?;
    with_threads(options.threads, || {
        dense_in_pool(images_dir, workspace, options, progress)
    })?
}

fn dense_in_pool(
    images_dir: &Path,
    workspace: &Workspace,
    options: &DenseOptions,
    progress: &dyn Progress,
) -> Result<DenseOutput, PipelineError> {
    let start = Instant::now();
    let mut stages = Vec::new();
    let sparse_dir = workspace.sparse(options.model);
    if !sparse_dir.is_dir() {
        return Err(PipelineError::NoModel { path: sparse_dir });
    }
    let model = read_model(&sparse_dir)?;
    let registered = model.num_reg_images();
    if registered < 2 {
        return Err(PipelineError::Mvs {
            path: sparse_dir,
            source: cairn_mvs::MvsError::TooFewImages(registered),
        });
    }
    let out = DenseWorkspace {
        root: workspace.dense(options.model),
    };

    // Undistortion.
    let t = Instant::now();
    let (dense_model, images) = undistort(images_dir, &model, &out, options, progress)?;
    stages.push(DenseStageTime {
        stage: "undistortion",
        seconds: t.elapsed().as_secs_f64(),
    });

    let selection =
        select_views(&dense_model, &options.views).map_err(|source| PipelineError::Mvs {
            path: out.sparse(),
            source,
        })?;
    let index_of: HashMap<ImageId, usize> = images
        .iter()
        .enumerate()
        .map(|(i, im)| (im.id, i))
        .collect();
    let sources: Vec<Vec<usize>> = selection
        .iter()
        .map(|s| s.sources.iter().map(|id| index_of[id]).collect())
        .collect();
    let stereo = out.stereo();
    create_dir(&stereo.join("depth_maps"))?;
    create_dir(&stereo.join("normal_maps"))?;
    let names: Vec<String> = images.iter().map(|i| i.name.clone()).collect();
    let with_sources: Vec<(String, Vec<String>)> = sources
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.is_empty())
        .map(|(i, s)| {
            (
                names[i].clone(),
                s.iter().map(|&j| names[j].clone()).collect(),
            )
        })
        .collect();
    write_patch_match_config(&stereo.join("patch-match.cfg"), &with_sources)?;
    write_fusion_config(&stereo.join("fusion.cfg"), &names)?;

    let num_levels = images
        .iter()
        .map(|im| options.patch_match.num_levels(im.width(), im.height()))
        .max()
        .unwrap_or(1);
    let pyramids: Vec<Pyramid> = images
        .iter()
        .map(|im| Pyramid::new(Gray::from_rgb(im.width(), im.height(), &im.rgb), num_levels))
        .collect();
    let sparse_depths = sparse_depths(&dense_model, &images);
    let stereo_image = |i: usize| StereoImage {
        pyramid: &pyramids[i],
        intrinsics: images[i].intrinsics,
        cam_from_world: images[i].cam_from_world,
    };
    let mut reports: Vec<DenseImageReport> = images
        .iter()
        .enumerate()
        .map(|(i, im)| DenseImageReport {
            name: im.name.clone(),
            width: im.width(),
            height: im.height(),
            sources: sources[i].iter().map(|&j| names[j].clone()).collect(),
            coverage: 0.0,
            reused: false,
            skipped: if sources[i].is_empty() {
                Some("no source image shares enough points at a useful angle".into())
            } else if selection[i].depth_range.is_none() {
                Some("it sees fewer than 3 sparse points".into())
            } else {
                None
            },
        })
        .collect();
    let problem = |i: usize| StereoProblem {
        reference: stereo_image(i),
        sources: sources[i].iter().map(|&j| stereo_image(j)).collect(),
        depth_range: selection[i].depth_range.unwrap_or([1.0, 2.0]),
        sparse_depths: sparse_depths[i].clone(),
    };
    let seed_of = |i: usize| options.seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);

    // Photometric maps.
    let t = Instant::now();
    progress.begin(Stage::Stereo, images.len() as u64);
    let mut photometric: Vec<Option<DepthNormalMap>> = Vec::with_capacity(images.len());
    for (i, im) in images.iter().enumerate() {
        stop_if_asked(progress, Stage::Stereo)?;
        let map = if reports[i].skipped.is_some() {
            None
        } else if let Some(map) = read_maps(&out, im, MapKind::Photometric)? {
            Some(map)
        } else {
            let map = problem(i)
                .photometric(&options.patch_match, seed_of(i))
                .map_err(|source| PipelineError::Mvs {
                    path: out.depth_map(&im.name, MapKind::Photometric),
                    source,
                })?;
            write_maps(&out, im, MapKind::Photometric, &map)?;
            Some(map)
        };
        photometric.push(map);
        progress.advance_to(i as u64 + 1);
    }
    progress.end();
    stages.push(DenseStageTime {
        stage: "stereo",
        seconds: t.elapsed().as_secs_f64(),
    });

    // Geometric maps.
    let t = Instant::now();
    progress.begin(Stage::GeometricStereo, images.len() as u64);
    let mut geometric: Vec<Option<DepthNormalMap>> = Vec::with_capacity(images.len());
    for (i, im) in images.iter().enumerate() {
        stop_if_asked(progress, Stage::GeometricStereo)?;
        let Some(own) = &photometric[i] else {
            geometric.push(None);
            progress.advance_to(i as u64 + 1);
            continue;
        };
        let map = if let Some(map) = read_maps(&out, im, MapKind::Geometric)? {
            reports[i].reused = true;
            map
        } else {
            // A source without maps of its own (skipped) takes part with an empty map.
            let empty: Vec<DepthNormalMap> = sources[i]
                .iter()
                .map(|&j| empty_map(images[j].width(), images[j].height()))
                .collect();
            let source_maps: Vec<&DepthNormalMap> = sources[i]
                .iter()
                .zip(&empty)
                .map(|(&j, e)| photometric[j].as_ref().unwrap_or(e))
                .collect();
            let map = problem(i)
                .geometric(own, &source_maps, &options.patch_match, seed_of(i))
                .map_err(|source| PipelineError::Mvs {
                    path: out.depth_map(&im.name, MapKind::Geometric),
                    source,
                })?;
            write_maps(&out, im, MapKind::Geometric, &map)?;
            map
        };
        reports[i].coverage = map.coverage();
        geometric.push(Some(map));
        progress.advance_to(i as u64 + 1);
    }
    progress.end();
    drop(photometric);
    stages.push(DenseStageTime {
        stage: "geometric stereo",
        seconds: t.elapsed().as_secs_f64(),
    });

    // Fusion.
    let t = Instant::now();
    progress.begin(Stage::Fusion, 1);
    let empty: Vec<DepthNormalMap> = images
        .iter()
        .map(|im| empty_map(im.width(), im.height()))
        .collect();
    let fusion_images: Vec<FusionImage> = images
        .iter()
        .enumerate()
        .map(|(i, im)| {
            let map = geometric[i].as_ref().unwrap_or(&empty[i]);
            FusionImage {
                width: im.width(),
                height: im.height(),
                intrinsics: im.intrinsics,
                cam_from_world: im.cam_from_world,
                depth: &map.depth,
                normals: &map.normals,
                rgb: &im.rgb,
                neighbors: &sources[i],
            }
        })
        .collect();
    let cloud = fuse(&fusion_images, &options.fusion).map_err(|source| PipelineError::Mvs {
        path: out.fused(),
        source,
    })?;
    write_ply(
        &out.fused(),
        &PointCloud {
            positions: cloud.positions.clone(),
            normals: Some(cloud.normals.clone()),
            colors: Some(cloud.colors.clone()),
        },
        PlyOptions::default(),
    )?;
    write_fusion_visibility(&out.fused_visibility(), &cloud.visibility)?;
    progress.advance_to(1);
    progress.end();
    stages.push(DenseStageTime {
        stage: "fusion",
        seconds: t.elapsed().as_secs_f64(),
    });

    if options.figures {
        let t = Instant::now();
        let report_dir = workspace.report();
        create_dir(&report_dir.join("depth"))?;
        create_dir(&report_dir.join("normal"))?;
        for (im, map) in images.iter().zip(&geometric) {
            if let Some(map) = map {
                let png = |dir: &str| report_dir.join(dir).join(format!("{}.png", im.name));
                if let Some(parent) = png("depth").parent() {
                    create_dir(parent)?;
                }
                if let Some(parent) = png("normal").parent() {
                    create_dir(parent)?;
                }
                cairn_plot::save_png(
                    &cairn_plot::depth_image(map.width, map.height, &map.depth),
                    &png("depth"),
                )?;
                cairn_plot::save_png(
                    &cairn_plot::normal_image(map.width, map.height, &map.normals),
                    &png("normal"),
                )?;
            }
        }
        stages.push(DenseStageTime {
            stage: "figures",
            seconds: t.elapsed().as_secs_f64(),
        });
    }
    let report = DenseReport {
        workspace: workspace.root().display().to_string(),
        images: reports,
        num_points: cloud.positions.len(),
        stages,
        total_seconds: start.elapsed().as_secs_f64(),
        options: options.clone(),
    };
    write_json(&workspace.report().join("dense.json"), &report)?;
    crate::refresh_report(workspace.root());
    Ok(DenseOutput {
        cloud,
        model: dense_model,
        report,
    })
}

fn empty_map(width: usize, height: usize) -> DepthNormalMap {
    DepthNormalMap {
        width,
        height,
        depth: vec![0.0; width * height],
        normals: vec![0.0; 3 * width * height],
        cost: vec![2.0; width * height],
    }
}

/// The maps of `kind` of an image when both are on disk at the image's size; `None` otherwise (a map of
/// another size, from a run with another `max_image_size`, is computed again).
fn read_maps(
    out: &DenseWorkspace,
    im: &DenseImage,
    kind: MapKind,
) -> Result<Option<DepthNormalMap>, PipelineError> {
    let (depth_path, normal_path) = (
        out.depth_map(&im.name, kind),
        out.normal_map(&im.name, kind),
    );
    if !depth_path.is_file() || !normal_path.is_file() {
        return Ok(None);
    }
    let (w, h) = (im.width(), im.height());
    let right_size = |path: &Path, channels: usize| {
        read_dense_map_header(path).is_ok_and(|size| size == (w, h, channels))
    };
    if !right_size(&depth_path, 1) || !right_size(&normal_path, 3) {
        warn!(image = %im.name, "maps on disk have another size; computing them again");
        return Ok(None);
    }
    let depth = read_dense_map(&depth_path)?;
    let normals = read_dense_map(&normal_path)?;
    Ok(Some(DepthNormalMap {
        width: w,
        height: h,
        depth: depth.data,
        normals: normals.data,
        // The cost is not stored (COLMAP's maps hold none); a kept map counts as matched.
        cost: vec![0.0; w * h],
    }))
}

fn write_maps(
    out: &DenseWorkspace,
    im: &DenseImage,
    kind: MapKind,
    map: &DepthNormalMap,
) -> Result<(), PipelineError> {
    let (w, h) = (map.width, map.height);
    // The normal map first: a depth map on disk then always has its normals beside it.
    let normal_path = out.normal_map(&im.name, kind);
    let depth_path = out.depth_map(&im.name, kind);
    for p in [&normal_path, &depth_path] {
        if let Some(parent) = p.parent() {
            create_dir(parent)?;
        }
    }
    write_dense_map(
        &normal_path,
        &DenseMap {
            width: w,
            height: h,
            channels: 3,
            data: map.normals.clone(),
        },
    )?;
    write_dense_map(
        &depth_path,
        &DenseMap {
            width: w,
            height: h,
            channels: 1,
            data: map.depth.clone(),
        },
    )?;
    Ok(())
}

/// Undistorts every registered image into `dense/K/images` and writes the PINHOLE model to
/// `dense/K/sparse`.
fn undistort(
    images_dir: &Path,
    model: &Reconstruction,
    out: &DenseWorkspace,
    options: &DenseOptions,
    progress: &dyn Progress,
) -> Result<(Reconstruction, Vec<DenseImage>), PipelineError> {
    let mut cameras: HashMap<CameraId, (Camera, f64)> = HashMap::new();
    for camera in model.cameras() {
        let undistorted = undistorted_camera(camera, options.max_image_size).map_err(|source| {
            PipelineError::Mvs {
                path: images_dir.to_path_buf(),
                source,
            }
        })?;
        cameras.insert(camera.id, undistorted);
    }
    let registered: Vec<&Image> = model.registered_images().collect();
    create_dir(&out.images())?;
    progress.begin(Stage::Undistortion, registered.len() as u64);
    let mut images = Vec::with_capacity(registered.len());
    for (done, image) in registered.iter().enumerate() {
        let source = model
            .camera(image.camera_id())
            .expect("a model's images have cameras");
        let (target, _) = &cameras[&image.camera_id()];
        let path = images_dir.join(&image.name);
        if !path.is_file() {
            return Err(PipelineError::Io {
                path,
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "a registered image of the model is missing (pass the folder reconstruct read)",
                ),
            });
        }
        let rgb = cairn_features::image::load_image(&path)?.to_rgb8();
        if (rgb.width() as u64, rgb.height() as u64) != (source.width, source.height) {
            return Err(PipelineError::Mvs {
                path,
                source: cairn_mvs::MvsError::ImageSize {
                    name: image.name.clone(),
                    width: rgb.width() as usize,
                    height: rgb.height() as usize,
                    camera_width: source.width,
                    camera_height: source.height,
                },
            });
        }
        let undistorted =
            undistort_rgb(rgb.as_raw(), source, target).map_err(|e| PipelineError::Mvs {
                path: path.clone(),
                source: e,
            })?;
        let out_path = out.images().join(&image.name);
        if let Some(parent) = out_path.parent() {
            create_dir(parent)?;
        }
        save_photo(
            &out_path,
            target.width as u32,
            target.height as u32,
            &undistorted,
        )?;
        let p = &target.params;
        images.push(DenseImage {
            id: image.id(),
            name: image.name.clone(),
            camera: target.clone(),
            intrinsics: Intrinsics {
                fx: p[0],
                fy: p[1],
                cx: p[2],
                cy: p[3],
            },
            cam_from_world: image.cam_from_world,
            rgb: undistorted,
        });
        progress.advance_to(done as u64 + 1);
    }
    progress.end();

    // The model with PINHOLE cameras and the keypoints where the undistorted images show them.
    let new_cameras: Vec<Camera> = cameras.values().map(|(c, _)| c.clone()).collect();
    let mut new_cameras = new_cameras;
    new_cameras.sort_by_key(|c| c.id);
    let new_images: Vec<Image> = registered
        .iter()
        .map(|image| {
            let source = model.camera(image.camera_id()).expect("checked above");
            let (target, _) = &cameras[&image.camera_id()];
            let points2d = image
                .points2d()
                .iter()
                .map(|p| {
                    let xy = source
                        .cam_from_img(&p.xy)
                        .and_then(|n| target.img_from_cam(&Vector3::new(n.x, n.y, 1.0)))
                        .unwrap_or(Vector2::new(-1.0, -1.0));
                    Point2D {
                        xy,
                        point3d_id: p.point3d_id,
                    }
                })
                .collect();
            Image::with_points2d(
                image.id(),
                image.name.clone(),
                image.camera_id(),
                image.cam_from_world,
                points2d,
            )
        })
        .collect();
    let points = model.points3d().map(|(id, p)| (id, p.clone())).collect();
    let dense_model = Reconstruction::from_parts(new_cameras, new_images, points)?;
    let sparse = out.sparse();
    create_dir(&sparse)?;
    write_model(&dense_model, &sparse, ModelFormat::Binary)?;
    Ok((dense_model, images))
}

/// Writes an undistorted photo in the format of its name (JPEG at quality 95, PNG otherwise), atomically.
fn save_photo(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), PipelineError> {
    use image::ImageEncoder;
    let is_jpeg = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"));
    let encode_err = |e: image::ImageError| IoError::Invalid {
        path: path.to_path_buf(),
        message: format!("encoding the image: {e}"),
    };
    write_atomic(path, |w| {
        if is_jpeg {
            image::codecs::jpeg::JpegEncoder::new_with_quality(w, 95)
                .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
                .map_err(encode_err)
        } else {
            image::codecs::png::PngEncoder::new(w)
                .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
                .map_err(encode_err)
        }
    })?;
    Ok(())
}

/// `(x, y, depth)` of each image's observed 3-D points in its undistorted image.
fn sparse_depths(model: &Reconstruction, images: &[DenseImage]) -> Vec<Vec<[f32; 3]>> {
    images
        .iter()
        .map(|im| {
            let Some(image) = model.image(im.id) else {
                return Vec::new();
            };
            image
                .points2d()
                .iter()
                .filter_map(|p| {
                    let point = model.point3d(p.point3d_id?)?;
                    let z = image.cam_from_world.apply(&point.xyz).z;
                    (z > 0.0 && p.xy.x >= 0.0).then_some([p.xy.x as f32, p.xy.y as f32, z as f32])
                })
                .collect()
        })
        .collect()
}
