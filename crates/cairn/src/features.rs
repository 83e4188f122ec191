//! `cairn features` and `cairn match`: the first stages of the pipeline as separate commands, both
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

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use cairn_core::CameraModel;
use cairn_features::pairs::{PairSelection, read_pair_list};
use cairn_features::{MatchOptions, SiftOptions};
use cairn_pipeline::figures::{draw_keypoints, draw_verified_pairs};
use cairn_pipeline::{
    CameraOptions, Database, extract_folder, match_database, verify_database, with_threads,
};
use clap::Args;

use crate::progress::Bars;

#[derive(Args)]
pub struct FeaturesArgs {
    /// The folder of images (PNG, JPEG, PGM, PPM); other files are named and skipped.
    #[arg(long)]
    pub images: PathBuf,
    /// The features database (COLMAP's schema), created when missing. A file that is not a COLMAP
    /// database is refused and left untouched.
    #[arg(long)]
    pub database: PathBuf,
    /// The camera model (COLMAP's names; default SIMPLE_RADIAL). Needed with --camera-params.
    #[arg(long)]
    pub camera_model: Option<CameraModel>,
    /// Known intrinsics in the model's parameter order (e.g. fx,fy,cx,cy for PINHOLE). Without them the
    /// focal length comes from EXIF when the file has it, else from a prior of 1.2 · max(width, height).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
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
    /// Seed of the verification's RANSAC.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// `--threads 0` means one, as it always has.
pub fn run_features(args: FeaturesArgs, quiet: bool) -> Result<()> {
    with_threads(args.threads.map(|n| n.max(1)), || features(args, quiet))?
}

pub fn run_match(args: MatchArgs, quiet: bool) -> Result<()> {
    with_threads(args.threads.map(|n| n.max(1)), || matching(args, quiet))?
}

fn features(args: FeaturesArgs, quiet: bool) -> Result<()> {
    if !args.images.is_dir() {
        bail!("{}: not a folder of images", args.images.display());
    }
    // Options first: a bad one must not leave a new, empty database behind.
    let cams = CameraOptions::given(
        args.camera_model,
        args.camera_params.clone(),
        args.single_camera,
    )?;
    let sift = SiftOptions {
        max_image_size: args.max_image_size,
        max_num_features: args.max_num_features,
        ..SiftOptions::default()
    };
    sift.validate()?;
    let mut db = Database::open(&args.database)?;
    let r = extract_folder(&args.images, &mut db, &sift, &cams, &Bars::new(quiet))?;
    for p in &r.skipped_non_images {
        eprintln!("skipped {}: not an image file", p.display());
    }
    for e in &r.failed {
        eprintln!("skipped {e}");
    }
    if let Some(dir) = &args.debug_dir {
        draw_keypoints(&db, &args.images, dir)?;
    }
    println!("{r}");
    if r.images == 0 && r.skipped_existing == 0 {
        bail!("no image of {} could be read", args.images.display());
    }
    Ok(())
}

fn matching(args: MatchArgs, quiet: bool) -> Result<()> {
    if !args.database.is_file() {
        bail!(
            "{}: no such database (run `cairn features` first)",
            args.database.display()
        );
    }
    let t0 = Instant::now();
    let mut db = Database::open(&args.database)?;
    let images = db.images()?;
    let selection = if let Some(n) = args.sequential {
        PairSelection::Sequential { overlap: n }
    } else if let Some(file) = &args.pairs {
        let names: Vec<String> = images.iter().map(|i| i.name.clone()).collect();
        read_pair_list(file, &names)?
    } else {
        PairSelection::Exhaustive
    };
    let bars = Bars::new(quiet);
    let m = match_database(&mut db, &selection, &MatchOptions::default(), &bars)?;
    let v = verify_database(&mut db, &Default::default(), args.seed, &bars)?;
    if let (Some(dir), Some(images_dir)) = (&args.debug_dir, &args.images) {
        draw_verified_pairs(&db, images_dir, dir, args.debug_pairs)?;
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
