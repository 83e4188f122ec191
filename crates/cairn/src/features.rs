//! `cairn features` and `cairn match`: the first two stages of the pipeline as separate commands, both
//! working on a features database in COLMAP's schema (so COLMAP's own `mapper` can take over, and a run
//! started again re-uses what is already there).
//!
//! - `cairn features --images DIR --database DB`: SIFT keypoints and descriptors of every image of `DIR`,
//!   one camera per image (or one for all with `--single-camera`). Images already in the database are left
//!   as they are; files that are not images, or images that cannot be read, are named and skipped.
//! - `cairn match --database DB [--exhaustive | --sequential N | --pairs FILE]`: descriptor matching of
//!   the chosen pairs, then geometric verification of every matched pair (as COLMAP's matchers do).
//!
//! `--debug-dir` draws the keypoints of each image (`features`) and the verified matches of the pairs with
//! the most inliers (`match`, which then needs `--images` to find the pictures).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cairn_core::CameraModel;
use cairn_features::pairs::{PairSelection, read_pair_list};
use cairn_features::pipeline::ExtractReport;
use cairn_features::{
    CameraOptions, Database, MatchOptions, SiftOptions, TwoViewConfig, extract_folder,
    match_database, verify_database,
};
use cairn_plot::{Rgb, Segment, draw_disc, draw_line, draw_matches, save_png};
use clap::Args;
use image::RgbImage;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args)]
pub struct FeaturesArgs {
    /// The folder of images (PNG, JPEG, PGM, PPM); other files are named and skipped.
    #[arg(long)]
    pub images: PathBuf,
    /// The features database (COLMAP's schema), created when missing. A file that is not a COLMAP
    /// database is refused and left untouched.
    #[arg(long)]
    pub database: PathBuf,
    /// The camera model (COLMAP's names).
    #[arg(long, default_value = "SIMPLE_RADIAL")]
    pub camera_model: CameraModel,
    /// Known intrinsics in the model's parameter order (e.g. fx,fy,cx,cy for PINHOLE). Without them the
    /// focal length comes from EXIF when the file has it, else from a prior of 1.2 · max(width, height).
    #[arg(long, value_delimiter = ',')]
    pub camera_params: Option<Vec<f64>>,
    /// One camera for every image (all images the same size).
    #[arg(long)]
    pub single_camera: bool,
    /// Images are shrunk so that their larger side is at most this, in pixels.
    #[arg(long, default_value_t = 3200)]
    pub max_image_size: usize,
    /// SIFT features kept per image.
    #[arg(long, default_value_t = 8192)]
    pub max_num_features: usize,
    /// Draw each image's keypoints into this folder (`<image>.keypoints.png`).
    #[arg(long)]
    pub debug_dir: Option<PathBuf>,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Args)]
pub struct MatchArgs {
    /// The features database that `cairn features` (or COLMAP) wrote.
    #[arg(long)]
    pub database: PathBuf,
    /// Every pair of images (the default).
    #[arg(long, conflicts_with_all = ["sequential", "pairs"])]
    pub exhaustive: bool,
    /// Each image with the next N images in name order (video, walks around an object).
    #[arg(long, value_name = "N", conflicts_with = "pairs")]
    pub sequential: Option<usize>,
    /// The pairs listed in FILE, one `name1 name2` per line (COLMAP's format).
    #[arg(long, value_name = "FILE")]
    pub pairs: Option<PathBuf>,
    /// Draw the verified matches of the pairs with the most inliers into this folder (needs `--images`).
    #[arg(long, requires = "images")]
    pub debug_dir: Option<PathBuf>,
    /// The image folder, for `--debug-dir`.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// How many pairs `--debug-dir` draws.
    #[arg(long, default_value_t = 20)]
    pub debug_pairs: usize,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

fn set_threads(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .context("setting up the worker threads")?;
    }
    Ok(())
}

/// A bar with counts that draws only on a terminal (indicatif hides it otherwise).
fn bar(what: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} {bar:30} {pos}/{len} {elapsed_precise}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(what.to_string());
    bar
}

fn progress(bar: &ProgressBar) -> impl Fn(usize, usize) + Sync + '_ {
    move |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    }
}

fn open_database(path: &Path) -> Result<Database> {
    Database::open(path).map_err(|e| anyhow::anyhow!("{e}"))
}

pub fn run_features(args: FeaturesArgs) -> Result<()> {
    set_threads(args.threads)?;
    if !args.images.is_dir() {
        bail!("{}: not a folder of images", args.images.display());
    }
    let mut db = open_database(&args.database)?;
    let sift = SiftOptions {
        max_image_size: args.max_image_size,
        max_num_features: args.max_num_features,
        ..SiftOptions::default()
    };
    let cams = CameraOptions {
        model: args.camera_model,
        params: args.camera_params.clone(),
        single_camera: args.single_camera,
    };
    let pb = bar("features");
    let report = extract_folder(&args.images, &mut db, &sift, &cams, &progress(&pb))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    pb.finish_and_clear();
    for p in &report.skipped_non_images {
        eprintln!("skipped {}: not an image file", p.display());
    }
    for e in &report.failed {
        eprintln!("skipped {e}");
    }
    if let Some(dir) = &args.debug_dir {
        draw_keypoints(&db, &args.images, dir)?;
    }
    print_features_summary(&report);
    if report.images == 0 && report.skipped_existing == 0 {
        bail!("no image of {} could be read", args.images.display());
    }
    Ok(())
}

fn print_features_summary(r: &ExtractReport) {
    println!(
        "features: {} images, {} keypoints, {} already in the database, {} not images, {} unreadable, {:.2} s",
        r.images,
        r.keypoints,
        r.skipped_existing,
        r.skipped_non_images.len(),
        r.failed.len(),
        r.seconds
    );
}

pub fn run_match(args: MatchArgs) -> Result<()> {
    set_threads(args.threads)?;
    if !args.database.is_file() {
        bail!(
            "{}: no such database (run `cairn features` first)",
            args.database.display()
        );
    }
    let t0 = Instant::now();
    let mut db = open_database(&args.database)?;
    let images = db.images().map_err(|e| anyhow::anyhow!("{e}"))?;
    let selection = if let Some(n) = args.sequential {
        PairSelection::Sequential { overlap: n }
    } else if let Some(file) = &args.pairs {
        let names: Vec<String> = images.iter().map(|i| i.name.clone()).collect();
        read_pair_list(file, &names).map_err(|e| anyhow::anyhow!("{e}"))?
    } else {
        PairSelection::Exhaustive
    };
    let pb = bar("matching");
    let m = match_database(
        &mut db,
        &selection,
        &MatchOptions::default(),
        &progress(&pb),
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    pb.finish_and_clear();
    let pb = bar("verification");
    let v = verify_database(&mut db, &Default::default(), &progress(&pb))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    pb.finish_and_clear();
    if let (Some(dir), Some(images_dir)) = (&args.debug_dir, &args.images) {
        draw_verified(&db, images_dir, dir, args.debug_pairs)?;
    }
    println!(
        "match: {} images, {} pairs, {} matches, {} verified pairs, {} inlier matches, {:.2} s \
         (matching {:.2} s, verification {:.2} s)",
        m.images,
        m.pairs,
        m.matches,
        v.verified_pairs,
        v.inlier_matches,
        t0.elapsed().as_secs_f64(),
        m.seconds,
        v.seconds
    );
    Ok(())
}

const KEYPOINT: Rgb = [0, 200, 0];
const INLIER: Rgb = [0, 170, 255];

fn load_rgb(path: &Path) -> Result<RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("{}: reading the image to draw on", path.display()))?
        .to_rgb8())
}

/// Each database image's keypoints: a disc at the position and a line along the first affine axis
/// (its length the keypoint's scale).
fn draw_keypoints(db: &Database, images_dir: &Path, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for im in db.images().map_err(|e| anyhow::anyhow!("{e}"))? {
        let path = images_dir.join(&im.name);
        let Ok(mut img) = load_rgb(&path) else {
            continue;
        };
        let kps = db
            .read_keypoints(im.image_id)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        for k in &kps {
            let (x, y) = (k[0] as f64, k[1] as f64);
            let (ax, ay) = (k[2] as f64, k[4] as f64);
            draw_line(
                &mut img,
                (x, y),
                (x + 3.0 * ax, y + 3.0 * ay),
                1.0,
                KEYPOINT,
            );
            draw_disc(&mut img, x, y, 1.5, KEYPOINT);
        }
        let out = dir.join(format!("{}.keypoints.png", im.name));
        save_png(&img, &out).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

/// The `max_pairs` verified pairs with the most inliers, each as the two images side by side with a line
/// per inlier match.
fn draw_verified(db: &Database, images_dir: &Path, dir: &Path, max_pairs: usize) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let err = |e: cairn_features::FeaturesError| anyhow::anyhow!("{e}");
    let names: std::collections::HashMap<i64, String> = db
        .images()
        .map_err(err)?
        .into_iter()
        .map(|i| (i.image_id, i.name))
        .collect();
    let mut pairs = db.two_view_geometry_pairs().map_err(err)?;
    pairs.sort_by_key(|&(a, b, n)| (std::cmp::Reverse(n), a, b));
    let mut drawn = 0;
    for (a, b, _) in pairs {
        if drawn >= max_pairs {
            break;
        }
        let Some(g) = db.read_two_view_geometry(a, b).map_err(err)? else {
            continue;
        };
        if g.config == TwoViewConfig::Degenerate || g.inlier_matches.is_empty() {
            continue;
        }
        let (Some(na), Some(nb)) = (names.get(&a), names.get(&b)) else {
            continue;
        };
        let (Ok(ia), Ok(ib)) = (
            load_rgb(&images_dir.join(na)),
            load_rgb(&images_dir.join(nb)),
        ) else {
            continue;
        };
        let (ka, kb) = (
            db.read_keypoints(a).map_err(err)?,
            db.read_keypoints(b).map_err(err)?,
        );
        let segs: Vec<Segment> = g
            .inlier_matches
            .iter()
            .filter_map(|&[i, j]| {
                let (p, q) = (ka.get(i as usize)?, kb.get(j as usize)?);
                Some(((p[0] as f64, p[1] as f64), (q[0] as f64, q[1] as f64)))
            })
            .collect();
        let colors = vec![INLIER; segs.len()];
        let title = format!("{na} - {nb}: {} inliers ({:?})", segs.len(), g.config);
        let img = draw_matches(&ia, &ib, &segs, &colors, &title);
        save_png(&img, &dir.join(format!("{na}--{nb}.matches.png")))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        drawn += 1;
    }
    Ok(())
}
