//! Photos to cameras and a sparse cloud: SIFT → matching → geometric verification (all kept in the
//! workspace's database, so a run started again re-uses what is done) → the incremental mapper, one model
//! per connected group of images → COLMAP models, PLY clouds and `report/summary.json`.

use std::collections::{BTreeSet, HashMap};
use std::fmt;
use std::path::Path;
use std::time::Instant;

use cairn_core::{CameraId, ImageId, Progress, Stage};
use cairn_features::image::{colors_at, load_image};
use cairn_features::pairs::PairSelection;
use cairn_features::{MatchOptions, SiftOptions};
use cairn_io::colmap::{ModelFormat, write_model};
use cairn_io::ply::{PlyOptions, PointCloud, write_ply};
use cairn_scene::{ModelStats, Reconstruction};
use cairn_sfm::{InputImage, IntrinsicsGroups, Mapper, MapperOptions, MatchGraph, PairInput};
use nalgebra::Vector2;
use rayon::prelude::*;
use serde::Serialize;
use tracing::{info, warn};

use crate::database::Database;
use crate::extract::{CameraOptions, extract_folder};
use crate::matching::match_database;
use crate::verify::verify_database;
use crate::{PipelineError, Workspace, with_threads, write_json};

/// Options of [`reconstruct`]. Defaults are those of `cairn reconstruct`.
#[derive(Clone, Debug)]
pub struct ReconstructOptions {
    pub cameras: CameraOptions,
    /// SIFT: COLMAP's edge threshold 10 and 4 octaves here, not the `SiftOptions` defaults (16 and as
    /// many as the image allows): more keypoints find more correct matches, but exhaustive matching
    /// costs grow with their square, and with COLMAP's values the models already beat COLMAP's
    /// (BENCHMARKS.md); 16 makes Herz-Jesu about 25 % slower for AUC@1 +0.1.
    pub sift: SiftOptions,
    pub matching: MatchOptions,
    /// Which pairs are matched (in image name order). Default exhaustive.
    pub pairs: PairSelection,
    /// The mapper's options; its `seed` and `two_view` are also verification's. `refine_intrinsics` is
    /// set from the cameras: none when their parameters are given (the truth), COLMAP's focal and
    /// distortion otherwise (a prior is only a start).
    pub mapper: MapperOptions,
    /// The most models built from images that fall apart in disconnected groups. Default 10.
    pub max_models: usize,
    /// Worker threads of every stage (bundle adjustment included); `None`: the caller's rayon pool (all
    /// cores by default). The result does not depend on it.
    pub threads: Option<usize>,
    /// The seed of every random choice (verification's and the mapper's RANSAC). Default 0.
    pub seed: u64,
}

impl Default for ReconstructOptions {
    fn default() -> Self {
        Self {
            cameras: CameraOptions::default(),
            sift: SiftOptions {
                max_image_size: 3200,
                max_num_features: 8192,
                edge_threshold: 10.0,
                num_octaves: 4,
                ..SiftOptions::default()
            },
            matching: MatchOptions::default(),
            pairs: PairSelection::Exhaustive,
            mapper: MapperOptions::default(),
            max_models: 10,
            threads: None,
            seed: 0,
        }
    }
}

impl ReconstructOptions {
    pub fn validate(&self) -> Result<(), PipelineError> {
        self.sift.validate()?;
        self.matching.validate()?;
        self.mapper.two_view.validate()?;
        if self.max_models == 0 {
            return Err(PipelineError::InvalidOption {
                name: "max_models",
                reason: "must be at least 1".into(),
            });
        }
        // `threads` is checked where the pool is built (`with_threads`), before any work.
        self.cameras.validate()
    }
}

/// One stage's entry in the report.
#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub name: &'static str,
    pub seconds: f64,
    /// Done by an earlier run and read back from the database.
    pub reused: bool,
    pub detail: String,
}

/// One model's entry in the report.
#[derive(Clone, Debug, Serialize)]
pub struct ModelReport {
    pub path: String,
    pub registered_images: usize,
    pub points: usize,
    pub observations: usize,
    pub mean_track_length: f64,
    pub mean_reprojection_error_px: f64,
    pub cameras: Vec<CameraReport>,
}

/// A camera of a model, as refined.
#[derive(Clone, Debug, Serialize)]
pub struct CameraReport {
    pub camera_id: u32,
    pub model: &'static str,
    pub params: Vec<f64>,
}

/// What [`reconstruct`] did: `report/summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct ReconstructReport {
    pub images_dir: String,
    pub num_images: usize,
    pub failed_images: Vec<String>,
    pub matcher: String,
    pub seed: u64,
    pub total_seconds: f64,
    pub stages: Vec<StageReport>,
    pub models: Vec<ModelReport>,
    pub unregistered_images: Vec<String>,
    pub mapper: Vec<cairn_sfm::SfmSummary>,
    /// When no model came out: why (the mapper's reason for its first image).
    pub no_model_reason: Option<String>,
}

/// The models and the report of [`reconstruct`].
#[derive(Clone, Debug)]
pub struct ReconstructOutput {
    /// Largest first; each also written to `sparse/K`.
    pub models: Vec<Reconstruction>,
    pub report: ReconstructReport,
}

/// Reconstructs the photos of `images_dir` into `workspace`: `database.db`, one COLMAP model per connected
/// group of images in `sparse/K` (binary and text, with `points.ply`), `images` (a link to the photos) and
/// `report/summary.json`. Features, matches and verified pairs already in the database are re-used. A run
/// that registers nothing is not an error: the output has no models and the report says why.
///
/// ```no_run
/// use cairn_pipeline::{ReconstructOptions, Workspace, reconstruct};
/// use cairn_core::NoProgress;
///
/// let workspace = Workspace::create("out")?;
/// let out = reconstruct("photos".as_ref(), &workspace, &ReconstructOptions::default(), &NoProgress)?;
/// println!("{} of {} images registered", out.models[0].num_reg_images(), out.report.num_images);
/// # Ok::<(), cairn_pipeline::PipelineError>(())
/// ```
pub fn reconstruct(
    images_dir: &Path,
    workspace: &Workspace,
    options: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<ReconstructOutput, PipelineError> {
    options.validate()?;
    // One pool for the whole run: every stage, the mapper's hundreds of bundle adjustments included,
    // runs on it.
    with_threads(options.threads, || {
        run(images_dir, workspace, options, progress)
    })?
}

fn run(
    images_dir: &Path,
    workspace: &Workspace,
    options: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<ReconstructOutput, PipelineError> {
    let t_total = Instant::now();
    if !images_dir.is_dir() {
        return Err(PipelineError::Io {
            path: images_dir.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder of images"),
        });
    }
    std::fs::create_dir_all(workspace.root()).map_err(|source| PipelineError::Io {
        path: workspace.root().to_path_buf(),
        source,
    })?;
    let mut db = Database::open(&workspace.database())?;
    let mut stages = Vec::new();

    // ---- features ----
    let t = Instant::now();
    let ex = extract_folder(
        images_dir,
        &mut db,
        &options.sift,
        &options.cameras,
        progress,
    )?;
    for e in &ex.failed {
        warn!("skipped: {e}");
    }
    for p in &ex.skipped_non_images {
        info!(file = %p.display(), "not an image; skipped");
    }
    let failed_images: Vec<String> = ex.failed.iter().map(|e| e.to_string()).collect();
    let images = db.images()?;
    stages.push(StageReport {
        name: "features",
        seconds: t.elapsed().as_secs_f64(),
        reused: ex.images == 0 && ex.skipped_existing > 0,
        detail: format!(
            "{} images extracted ({} keypoints), {} already in the database, {} failed",
            ex.images,
            ex.keypoints,
            ex.skipped_existing,
            ex.failed.len()
        ),
    });
    if images.is_empty() {
        return Err(PipelineError::NoImages {
            path: images_dir.to_path_buf(),
            details: if failed_images.is_empty() {
                String::new()
            } else {
                format!(
                    "; {} failed: {}",
                    failed_images.len(),
                    failed_images.join("; ")
                )
            },
        });
    }
    if images.len() < 2 {
        warn!("only one image: nothing to match");
    }

    // ---- matching ----
    let t = Instant::now();
    let wanted: BTreeSet<(ImageId, ImageId)> = options
        .pairs
        .pairs(images.len())
        .into_iter()
        .map(|(i, j)| {
            let (a, b) = (images[i].id, images[j].id);
            (a.min(b), a.max(b))
        })
        .collect();
    let pairs_in = |rows: Vec<crate::database::PairRow>| -> BTreeSet<(ImageId, ImageId)> {
        rows.into_iter().map(|p| (p.image_a, p.image_b)).collect()
    };
    let matched = pairs_in(db.match_pairs()?);
    let reuse_matches = !wanted.is_empty() && wanted.is_subset(&matched);
    let detail = if reuse_matches {
        format!("{} pairs already matched", wanted.len())
    } else {
        let r = match_database(&mut db, &options.pairs, &options.matching, progress)?;
        format!("{} pairs, {} putative matches", r.pairs, r.matches)
    };
    stages.push(StageReport {
        name: "matching",
        seconds: t.elapsed().as_secs_f64(),
        reused: reuse_matches,
        detail,
    });

    // ---- geometric verification ----
    let t = Instant::now();
    let mapper_options = MapperOptions {
        seed: options.seed,
        refine_intrinsics: if options.cameras.params.is_some() {
            IntrinsicsGroups::NONE
        } else {
            IntrinsicsGroups::DEFAULT
        },
        ..options.mapper.clone()
    };
    let matched = pairs_in(db.match_pairs()?);
    let verified = pairs_in(db.two_view_geometry_pairs()?);
    let reuse_verification = reuse_matches && matched.is_subset(&verified);
    let detail = if reuse_verification {
        format!("{} pairs already verified", verified.len())
    } else {
        let r = verify_database(&mut db, &mapper_options.two_view, options.seed, progress)?;
        format!(
            "{} pairs, {} verified, {} inlier matches",
            r.pairs, r.verified_pairs, r.inlier_matches
        )
    };
    stages.push(StageReport {
        name: "verification",
        seconds: t.elapsed().as_secs_f64(),
        reused: reuse_verification,
        detail,
    });

    // ---- mapping ----
    let t = Instant::now();
    let graph = match_graph(&db, images_dir, &ex.colors, &wanted)?;
    let mapper = Mapper::new(mapper_options)?;
    let models = mapper.run_models_reporting(&graph, options.max_models, progress)?;
    let no_model_reason = match models.first() {
        Some(m) if m.reconstruction.num_reg_images() >= 2 => None,
        Some(m) => Some(m.summary.unregistered_images.first().map_or_else(
            || "fewer than two images registered".to_string(),
            |f| f.reason.clone(),
        )),
        None => Some("fewer than two images".to_string()),
    };
    let models: Vec<_> = models
        .into_iter()
        .filter(|m| m.reconstruction.num_reg_images() >= 2)
        .collect();
    stages.push(StageReport {
        name: "mapping",
        seconds: t.elapsed().as_secs_f64(),
        reused: false,
        detail: format!(
            "{} mapper, {} model(s), {} of {} images registered",
            mapper.options().kind,
            models.len(),
            models
                .iter()
                .map(|m| m.reconstruction.num_reg_images())
                .sum::<usize>(),
            graph.images.len()
        ),
    });

    // ---- outputs ----
    let t = Instant::now();
    progress.begin(Stage::Outputs, models.len() as u64);
    let mut model_reports = Vec::new();
    for (k, m) in models.iter().enumerate() {
        let dir = workspace.sparse(k);
        model_reports.push(write_sparse_model(&m.reconstruction, &dir)?);
        progress.advance_to(k as u64 + 1);
    }
    // Models of an earlier run beyond this run's count would be mistaken for this run's.
    for dir in workspace.models().into_iter().skip(models.len()) {
        std::fs::remove_dir_all(&dir).map_err(|source| PipelineError::Io {
            path: dir.clone(),
            source,
        })?;
    }
    progress.end();
    workspace.link_images(images_dir);
    let registered: BTreeSet<&str> = models
        .iter()
        .flat_map(|m| {
            m.reconstruction
                .registered_images()
                .map(|i| i.name.as_str())
        })
        .collect();
    let unregistered: Vec<String> = graph
        .images
        .iter()
        .filter(|i| !registered.contains(i.name.as_str()))
        .map(|i| i.name.clone())
        .collect();
    stages.push(StageReport {
        name: "outputs",
        seconds: t.elapsed().as_secs_f64(),
        reused: false,
        detail: format!(
            "{} model(s) under {}",
            models.len(),
            workspace.sparse_root().display()
        ),
    });
    let report = ReconstructReport {
        images_dir: images_dir.display().to_string(),
        num_images: graph.images.len(),
        failed_images,
        matcher: match &options.pairs {
            PairSelection::Exhaustive => "exhaustive".into(),
            PairSelection::Sequential { overlap } => format!("sequential (overlap {overlap})"),
            PairSelection::List(l) => format!("listed ({} pairs)", l.len()),
        },
        seed: options.seed,
        total_seconds: t_total.elapsed().as_secs_f64(),
        stages,
        models: model_reports,
        unregistered_images: unregistered,
        mapper: models.iter().map(|m| m.summary.clone()).collect(),
        no_model_reason,
    };
    write_json(&workspace.report().join("summary.json"), &report)?;
    crate::refresh_report(workspace.root());
    Ok(ReconstructOutput {
        models: models.into_iter().map(|m| m.reconstruction).collect(),
        report,
    })
}

/// Writes a model to `dir` (COLMAP binary and text, `points.ply`) and says what it holds.
pub fn write_sparse_model(rec: &Reconstruction, dir: &Path) -> Result<ModelReport, PipelineError> {
    write_model(rec, dir, ModelFormat::Binary)?;
    write_model(rec, dir, ModelFormat::Text)?;
    write_ply(
        &dir.join("points.ply"),
        &PointCloud::from_reconstruction(rec),
        PlyOptions::default(),
    )?;
    let stats = ModelStats::of(rec);
    let used: BTreeSet<CameraId> = rec.registered_images().map(|i| i.camera_id()).collect();
    Ok(ModelReport {
        path: dir.display().to_string(),
        registered_images: stats.registered_images,
        points: stats.points,
        observations: stats.observations,
        mean_track_length: stats.mean_track_length,
        mean_reprojection_error_px: stats.mean_reprojection_error_px,
        cameras: rec
            .cameras()
            .filter(|c| used.contains(&c.id))
            .map(|c| CameraReport {
                camera_id: c.id.0,
                model: c.model.name(),
                params: c.params.clone(),
            })
            .collect(),
    })
}

/// The mapper's input from the database: cameras, keypoints (with colours: `known_colors` by image name
/// when the features stage of this run read them, else from the photos), and the verified pairs among
/// `wanted` with their stored geometry.
pub fn match_graph(
    db: &Database,
    images_dir: &Path,
    known_colors: &HashMap<String, Vec<[u8; 3]>>,
    wanted: &BTreeSet<(ImageId, ImageId)>,
) -> Result<MatchGraph, PipelineError> {
    let cameras = db.cameras()?.into_iter().map(|c| c.camera).collect();
    let rows = db.images()?;
    let keypoints: Vec<_> = rows
        .iter()
        .map(|im| db.read_keypoints(im.id))
        .collect::<Result<_, _>>()?;
    let images: Vec<InputImage> = rows
        .par_iter()
        .zip(keypoints.par_iter())
        .map(|(im, kps)| {
            let xy: Vec<Vector2<f64>> = kps
                .iter()
                .map(|k| Vector2::new(k.x as f64, k.y as f64))
                .collect();
            InputImage {
                id: im.id,
                name: im.name.clone(),
                camera_id: im.camera_id,
                colors: match known_colors.get(&im.name) {
                    Some(c) if c.len() == kps.len() => c.clone(),
                    _ => keypoint_colors(&images_dir.join(&im.name), &xy),
                },
                keypoints: xy,
            }
        })
        .collect();
    let ids: BTreeSet<ImageId> = rows.iter().map(|r| r.id).collect();
    let mut pairs = Vec::new();
    for p in db.two_view_geometry_pairs()? {
        let (a, b) = (p.image_a, p.image_b);
        if p.num_matches == 0 || !wanted.contains(&(a, b)) || !ids.contains(&a) || !ids.contains(&b)
        {
            continue;
        }
        let Some(g) = db.read_two_view_geometry(a, b)? else {
            continue;
        };
        if g.is_degenerate() {
            continue;
        }
        pairs.push(PairInput {
            image_a: a,
            image_b: b,
            matches: g.inlier_matches.clone(),
            geometry: Some(g),
        });
    }
    Ok(MatchGraph {
        cameras,
        images,
        pairs,
    })
}

/// The colour under each keypoint; empty (grey points) when the photo cannot be read again.
fn keypoint_colors(path: &Path, keypoints: &[Vector2<f64>]) -> Vec<[u8; 3]> {
    match load_image(path) {
        Ok(img) => colors_at(&img, keypoints.iter().map(|k| (k.x as f32, k.y as f32))),
        Err(e) => {
            warn!(error = %e, "image not readable for colours; grey points");
            Vec::new()
        }
    }
}

impl fmt::Display for ReconstructReport {
    /// What `cairn reconstruct` prints: one line per stage and model, what failed, the total time.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "reconstruct  {} ({} images)",
            self.images_dir, self.num_images
        )?;
        for st in &self.stages {
            writeln!(
                f,
                "  {:<13}{:>8.2} s  {}{}",
                st.name,
                st.seconds,
                st.detail,
                if st.reused { " (reused)" } else { "" }
            )?;
        }
        for m in &self.models {
            writeln!(
                f,
                "  model {}: {} images, {} points, {} observations, track {:.2}, error {:.3} px",
                m.path,
                m.registered_images,
                m.points,
                m.observations,
                m.mean_track_length,
                m.mean_reprojection_error_px
            )?;
        }
        if !self.unregistered_images.is_empty() {
            writeln!(
                f,
                "  not registered ({}): {}",
                self.unregistered_images.len(),
                self.unregistered_images.join(", ")
            )?;
        }
        for failed in &self.failed_images {
            writeln!(f, "  failed: {failed}")?;
        }
        writeln!(f, "  total {:.2} s", self.total_seconds)
    }
}
