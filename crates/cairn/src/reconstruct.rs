//! `cairn reconstruct`: a folder of photos to cameras and a sparse cloud. SIFT → matching → geometric
//! verification (all kept in a COLMAP database, so a run started again re-uses what is done) → the
//! incremental mapper, one model per connected group of images → COLMAP models, PLY clouds and a report.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cairn_core::{Camera, CameraId, CameraModel, ImageId};
use cairn_features::pairs::PairSelection;
use cairn_features::{
    CameraOptions, Database, MatchOptions, SiftOptions, TwoViewConfig, extract_folder,
    image::{colors_at, load_image},
    match_database, verify_database,
};
use cairn_io::colmap::{ModelFormat, write_model};
use cairn_io::ply::{PlyOptions, PointCloud, write_ply};
use cairn_scene::ModelStats;
use cairn_sfm::{InputImage, IntrinsicsGroups, Mapper, MapperOptions, MatchGraph, PairInput};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Vector2;
use rayon::prelude::*;
use serde::Serialize;
use tracing::{info, warn};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Matcher {
    /// Every pair of images.
    Exhaustive,
    /// Each image with the next `--overlap` images in name order (video, walks around an object).
    Sequential,
}

#[derive(Args)]
pub struct ReconstructArgs {
    /// The folder of photos (PNG, JPEG, PGM, PPM); other files are skipped.
    #[arg(long)]
    pub images: PathBuf,
    /// The output folder, a COLMAP workspace: `database.db`, `sparse/K` (COLMAP bin + text, `points.ply`),
    /// `images` (a link to the photos), `report/summary.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// The camera model (COLMAP's names).
    #[arg(long, default_value = "SIMPLE_RADIAL")]
    pub camera_model: CameraModel,
    /// Known intrinsics in the model's parameter order (e.g. fx,fy,cx,cy for PINHOLE), held fixed. Without
    /// them, focal length and distortion start from a prior and are refined.
    #[arg(long, value_delimiter = ',')]
    pub camera_params: Option<Vec<f64>>,
    /// One camera for every image (all images the same size).
    #[arg(long)]
    pub single_camera: bool,
    #[arg(long, value_enum, default_value = "exhaustive")]
    pub matcher: Matcher,
    /// For `--matcher sequential`: how many following images each image is matched with.
    #[arg(long, default_value_t = 10)]
    pub overlap: usize,
    /// Images are shrunk so that their larger side is at most this, in pixels.
    #[arg(long, default_value_t = 3200)]
    pub max_image_size: usize,
    /// SIFT features kept per image.
    #[arg(long, default_value_t = 8192)]
    pub max_num_features: usize,
    /// SIFT edge threshold. COLMAP's 10 here, not `cairn features`' 16: more keypoints find more
    /// correct matches, but exhaustive matching costs grow with their square, and with 10 the models
    /// already beat COLMAP's (BENCHMARKS.md); 16 makes Herz-Jesu about 25 % slower for AUC@1 +0.1.
    #[arg(long, default_value_t = 10.0)]
    pub edge_threshold: f32,
    /// SIFT octaves (COLMAP's 4 here; `cairn features` takes as many as the image allows, up to 8).
    #[arg(long, default_value_t = 4)]
    pub num_octaves: usize,
    /// The most models built from images that fall apart in disconnected groups.
    #[arg(long, default_value_t = 10)]
    pub max_models: usize,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// One stage's entry in `report/summary.json`.
#[derive(Debug, Serialize)]
struct StageReport {
    name: &'static str,
    seconds: f64,
    /// Done by an earlier run and read back from the database.
    reused: bool,
    detail: String,
}

#[derive(Debug, Serialize)]
struct ModelReport {
    path: String,
    registered_images: usize,
    points: usize,
    observations: usize,
    mean_track_length: f64,
    mean_reprojection_error_px: f64,
    cameras: Vec<CameraReport>,
}

#[derive(Debug, Serialize)]
struct CameraReport {
    camera_id: u32,
    model: &'static str,
    params: Vec<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    images_dir: String,
    num_images: usize,
    failed_images: Vec<String>,
    matcher: Matcher,
    seed: u64,
    total_seconds: f64,
    stages: Vec<StageReport>,
    models: Vec<ModelReport>,
    unregistered_images: Vec<String>,
    mapper: Vec<cairn_sfm::SfmSummary>,
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template("{prefix:>12} {bar:30} {pos}/{len} {elapsed_precise}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b.set_prefix(what.to_string());
    b
}

pub fn run(args: ReconstructArgs) -> Result<()> {
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .context("setting up the worker threads")?;
    }
    let t_total = Instant::now();
    if !args.images.is_dir() {
        bail!("{}: not a folder of images", args.images.display());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let db_path = args.out.join("database.db");
    let mut db = Database::open(&db_path)?;
    let mut stages = Vec::new();

    // ---- features ----
    let t = Instant::now();
    let sift = SiftOptions {
        max_image_size: args.max_image_size,
        max_num_features: args.max_num_features,
        edge_threshold: args.edge_threshold,
        num_octaves: args.num_octaves,
        ..SiftOptions::default()
    };
    let cams = CameraOptions {
        model: args.camera_model,
        params: args.camera_params.clone(),
        single_camera: args.single_camera,
    };
    let pb = bar(0, "features");
    let progress = |done: usize, total: usize| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    };
    let ex = extract_folder(&args.images, &mut db, &sift, &cams, &progress)?;
    pb.finish_and_clear();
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
        bail!(
            "{}: no readable images (PNG, JPEG, PGM, PPM){}",
            args.images.display(),
            if failed_images.is_empty() {
                String::new()
            } else {
                format!(
                    "; {} failed: {}",
                    failed_images.len(),
                    failed_images.join("; ")
                )
            }
        );
    }
    if images.len() < 2 {
        warn!("only one image: nothing to match");
    }

    // ---- matching ----
    let t = Instant::now();
    let selection = match args.matcher {
        Matcher::Exhaustive => PairSelection::Exhaustive,
        Matcher::Sequential => PairSelection::Sequential {
            overlap: args.overlap,
        },
    };
    let wanted: BTreeSet<(i64, i64)> = selection
        .pairs(images.len())
        .into_iter()
        .map(|(i, j)| {
            let (a, b) = (images[i].image_id, images[j].image_id);
            (a.min(b), a.max(b))
        })
        .collect();
    let matched: BTreeSet<(i64, i64)> = db
        .match_pairs()?
        .into_iter()
        .map(|(a, b, _)| (a, b))
        .collect();
    let reuse_matches = !wanted.is_empty() && wanted.is_subset(&matched);
    let detail = if reuse_matches {
        format!("{} pairs already matched", wanted.len())
    } else {
        let pb = bar(wanted.len(), "matching");
        let progress = |done: usize, _total: usize| pb.set_position(done as u64);
        let r = match_database(&mut db, &selection, &MatchOptions::default(), &progress)?;
        pb.finish_and_clear();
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
        seed: args.seed,
        // Given intrinsics are the truth; a prior is only a start (COLMAP refines focal and distortion).
        refine_intrinsics: if args.camera_params.is_some() {
            IntrinsicsGroups::NONE
        } else {
            IntrinsicsGroups::DEFAULT
        },
        ..MapperOptions::default()
    };
    let matched: BTreeSet<(i64, i64)> = db
        .match_pairs()?
        .into_iter()
        .map(|(a, b, _)| (a, b))
        .collect();
    let verified: BTreeSet<(i64, i64)> = db
        .two_view_geometry_pairs()?
        .into_iter()
        .map(|(a, b, _)| (a, b))
        .collect();
    let reuse_verification = reuse_matches && matched.is_subset(&verified);
    let detail = if reuse_verification {
        format!("{} pairs already verified", verified.len())
    } else {
        let pb = bar(matched.len(), "verification");
        let progress = |done: usize, _total: usize| pb.set_position(done as u64);
        let r = verify_database(&mut db, &mapper_options.two_view, &progress)?;
        pb.finish_and_clear();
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
    let graph = match_graph(&db, &args.images, &ex.colors, &wanted)?;
    let mapper = Mapper::new(mapper_options)?;
    let spinner = ProgressBar::new_spinner();
    spinner.set_message("mapping");
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let models = mapper.run_models(&graph, args.max_models.max(1))?;
    spinner.finish_and_clear();
    let models: Vec<_> = models
        .into_iter()
        .filter(|m| m.reconstruction.num_reg_images() >= 2)
        .collect();
    stages.push(StageReport {
        name: "mapping",
        seconds: t.elapsed().as_secs_f64(),
        reused: false,
        detail: format!(
            "{} model(s), {} of {} images registered",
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
    let sparse = args.out.join("sparse");
    let mut model_reports = Vec::new();
    for (k, m) in models.iter().enumerate() {
        let dir = sparse.join(k.to_string());
        write_model(&m.reconstruction, &dir, ModelFormat::Binary)?;
        write_model(&m.reconstruction, &dir, ModelFormat::Text)?;
        write_ply(
            &dir.join("points.ply"),
            &PointCloud::from_reconstruction(&m.reconstruction),
            PlyOptions::default(),
        )?;
        let stats = ModelStats::of(&m.reconstruction);
        let used: BTreeSet<CameraId> = m
            .reconstruction
            .registered_images()
            .map(|i| i.camera_id())
            .collect();
        model_reports.push(ModelReport {
            path: dir.display().to_string(),
            registered_images: stats.registered_images,
            points: stats.points,
            observations: stats.observations,
            mean_track_length: stats.mean_track_length,
            mean_reprojection_error_px: stats.mean_reprojection_error_px,
            cameras: m
                .reconstruction
                .cameras()
                .filter(|c| used.contains(&c.id))
                .map(|c| CameraReport {
                    camera_id: c.id.0,
                    model: c.model.name(),
                    params: c.params.clone(),
                })
                .collect(),
        });
    }
    // Models of an earlier run beyond this run's count would be mistaken for this run's.
    for k in models.len().. {
        let dir = sparse.join(k.to_string());
        if !dir.is_dir() {
            break;
        }
        std::fs::remove_dir_all(&dir)
            .with_context(|| format!("removing the stale model {}", dir.display()))?;
    }
    link_images(&args.images, &args.out);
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
        detail: format!("{} model(s) under {}", models.len(), sparse.display()),
    });
    let report = Report {
        images_dir: args.images.display().to_string(),
        num_images: graph.images.len(),
        failed_images,
        matcher: args.matcher,
        seed: args.seed,
        total_seconds: t_total.elapsed().as_secs_f64(),
        stages,
        models: model_reports,
        unregistered_images: unregistered,
        mapper: models.iter().map(|m| m.summary.clone()).collect(),
    };
    let report_dir = args.out.join("report");
    std::fs::create_dir_all(&report_dir)
        .with_context(|| format!("creating {}", report_dir.display()))?;
    let json = serde_json::to_string_pretty(&report)?;
    let path = report_dir.join("summary.json");
    cairn_io::write_atomic(&path, |w| {
        use std::io::Write;
        w.write_all(json.as_bytes())
            .map_err(|e| cairn_io::IoError::Io {
                path: path.clone(),
                source: e,
            })
    })?;
    print!("{}", summary_text(&report));
    if report.models.is_empty() {
        bail!(
            "nothing could be reconstructed from {} image(s): no image pair gave a usable initial pair \
             (see {})",
            report.num_images,
            path.display()
        );
    }
    Ok(())
}

/// Makes `out` a COLMAP-style workspace (`images/`, `sparse/`, `database.db`) that other tools read
/// (`cairn nerf train --format colmap --data OUT`, MVS): `out/images` links to the photos. Left alone when
/// it exists; where links are not possible, the workspace simply has no `images/`.
fn link_images(images: &Path, out: &Path) {
    let link = out.join("images");
    if link.symlink_metadata().is_ok() {
        return;
    }
    let Ok(target) = images.canonicalize() else {
        return;
    };
    #[cfg(unix)]
    if let Err(e) = std::os::unix::fs::symlink(&target, &link) {
        warn!(link = %link.display(), error = %e, "could not link the images into the workspace");
    }
    #[cfg(not(unix))]
    let _ = (target, link);
}

/// The mapper's input from the database: cameras, keypoints (with colours: `known_colors` by image name
/// when the features stage of this run read them, else from the photos), and the inlier matches of the
/// verified pairs among `wanted`.
fn match_graph(
    db: &Database,
    images_dir: &Path,
    known_colors: &HashMap<String, Vec<[u8; 3]>>,
    wanted: &BTreeSet<(i64, i64)>,
) -> Result<MatchGraph> {
    let cameras = db
        .cameras()?
        .into_iter()
        .map(|c| {
            let model = CameraModel::from_colmap_id(c.model as i64)?;
            Camera::new(
                CameraId(c.camera_id as u32),
                model,
                c.width,
                c.height,
                c.params,
            )
        })
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("a camera of {}", db.path().display()))?;
    let rows = db.images()?;
    let keypoints: Vec<Vec<[f32; 6]>> = rows
        .iter()
        .map(|im| db.read_keypoints(im.image_id))
        .collect::<Result<_, _>>()?;
    let images: Vec<InputImage> = rows
        .par_iter()
        .zip(keypoints.par_iter())
        .map(|(im, kps)| {
            let xy: Vec<Vector2<f64>> = kps
                .iter()
                .map(|k| Vector2::new(k[0] as f64, k[1] as f64))
                .collect();
            InputImage {
                id: ImageId(im.image_id as u32),
                name: im.name.clone(),
                camera_id: CameraId(im.camera_id as u32),
                colors: match known_colors.get(&im.name) {
                    Some(c) if c.len() == kps.len() => c.clone(),
                    _ => keypoint_colors(&images_dir.join(&im.name), kps),
                },
                keypoints: xy,
            }
        })
        .collect();
    let ids: HashMap<i64, ()> = rows.iter().map(|r| (r.image_id, ())).collect();
    let mut pairs = Vec::new();
    for (a, b, n) in db.two_view_geometry_pairs()? {
        if n == 0 || !wanted.contains(&(a, b)) || !ids.contains_key(&a) || !ids.contains_key(&b) {
            continue;
        }
        let Some(g) = db.read_two_view_geometry(a, b)? else {
            continue;
        };
        if g.config == TwoViewConfig::Degenerate {
            continue;
        }
        pairs.push(PairInput {
            image_a: ImageId(a as u32),
            image_b: ImageId(b as u32),
            matches: g.inlier_matches.iter().map(|m| (m[0], m[1])).collect(),
            verified: true,
        });
    }
    Ok(MatchGraph {
        cameras,
        images,
        pairs,
    })
}

/// The colour under each keypoint; empty (grey points) when the photo cannot be read again.
fn keypoint_colors(path: &Path, keypoints: &[[f32; 6]]) -> Vec<[u8; 3]> {
    match load_image(path) {
        Ok(img) => colors_at(&img, keypoints.iter().map(|k| (k[0], k[1]))),
        Err(e) => {
            warn!(error = %e, "image not readable for colours; grey points");
            Vec::new()
        }
    }
}

fn summary_text(r: &Report) -> String {
    let mut s = String::new();
    s += &format!("reconstruct  {} ({} images)\n", r.images_dir, r.num_images);
    for st in &r.stages {
        s += &format!(
            "  {:<13}{:>8.2} s  {}{}\n",
            st.name,
            st.seconds,
            st.detail,
            if st.reused { " (reused)" } else { "" }
        );
    }
    for m in &r.models {
        s += &format!(
            "  model {}: {} images, {} points, {} observations, track {:.2}, error {:.3} px\n",
            m.path,
            m.registered_images,
            m.points,
            m.observations,
            m.mean_track_length,
            m.mean_reprojection_error_px
        );
    }
    if !r.unregistered_images.is_empty() {
        s += &format!(
            "  not registered ({}): {}\n",
            r.unregistered_images.len(),
            r.unregistered_images.join(", ")
        );
    }
    for f in &r.failed_images {
        s += &format!("  failed: {f}\n");
    }
    s += &format!("  total {:.2} s\n", r.total_seconds);
    s
}
