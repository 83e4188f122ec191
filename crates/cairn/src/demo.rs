//! `cairn demo`: the first command a new user runs (`cairn_pipeline::demo`). Photos of a seeded, textured
//! synthetic scene are rendered with known cameras, reconstructed by the real pipeline (SIFT, matching,
//! verification, mapping) and compared with the truth. `--keypoints` runs the mapper alone on a synthetic
//! scene's noisy keypoint correspondences instead.

use std::path::PathBuf;

use anyhow::{Result, bail};
use cairn_core::CameraModel;
use cairn_pipeline::demo::{
    DEMO_MAX_ROTATION_ERROR_DEG, PhotoDemoOptions, demo_distortion, keypoint_demo, photo_demo,
};
use cairn_pipeline::{DenseOptions, Workspace};
use cairn_testkit::{CameraLayout, SceneConfig};
use clap::{Args, ValueEnum};

use crate::progress::Bars;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder, a workspace: `images/` (the rendered photos), `truth/` (their cameras), `database.db`,
    /// `sparse/0` (the reconstruction), `report/`.
    #[arg(long, default_value = "cairn-demo")]
    out: PathBuf,
    /// Seed of every random choice: the same seed gives the same scene, photos and model.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of photos (on a ring around the scene).
    #[arg(long, default_value_t = 12)]
    images: usize,
    #[arg(long, default_value_t = 1024)]
    width: u64,
    #[arg(long, default_value_t = 768)]
    height: u64,
    /// The lens (COLMAP's model names), rendered with mild distortion and given to the reconstruction.
    #[arg(long, default_value = "SIMPLE_RADIAL")]
    camera_model: CameraModel,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Stop at the sparse model (no multi-view stereo, no dense cloud).
    #[arg(long)]
    no_dense: bool,
    /// Stop at the dense cloud (no meshes, no texture).
    #[arg(long)]
    no_surfaces: bool,
    /// The dense stage's depth maps are at most this wide (the photos are undistorted and shrunk).
    #[arg(long, default_value_t = PhotoDemoOptions::DENSE_MAX_IMAGE_SIZE)]
    dense_max_image_size: usize,
    /// The keypoint-level demo: no photos, the mapper on a synthetic scene's noisy correspondences.
    #[arg(long)]
    keypoints: bool,
    /// `--keypoints`: cameras and points of the scene, and where the cameras stand.
    #[arg(long, default_value_t = 24)]
    cameras: usize,
    #[arg(long, default_value_t = 2000)]
    points: usize,
    #[arg(long, value_enum, default_value_t = Layout::Ring)]
    layout: Layout,
    /// `--keypoints`: Gaussian noise on the keypoints, in pixels.
    #[arg(long, default_value_t = 0.5)]
    noise_px: f64,
    /// `--keypoints`: each image is matched with the images up to this many places away in camera order.
    #[arg(long, default_value_t = 4)]
    overlap: usize,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Layout {
    Ring,
    Line,
    Random,
    Forward,
}

pub fn run(args: DemoArgs, quiet: bool) -> Result<()> {
    let workspace = Workspace::create(&args.out)?;
    if args.keypoints {
        return run_keypoints(&args, &workspace);
    }
    let options = PhotoDemoOptions {
        num_images: args.images,
        width: args.width,
        height: args.height,
        camera_model: args.camera_model,
        seed: args.seed,
        threads: args.threads,
        dense: (!args.no_dense).then(|| DenseOptions {
            max_image_size: args.dense_max_image_size,
            ..DenseOptions::default()
        }),
        surfaces: !args.no_surfaces,
        ..PhotoDemoOptions::default()
    };
    println!(
        "cairn demo: {} photos of {}x{} rendered with a {} lens (seed {}), reconstructed from the photos",
        options.num_images, options.width, options.height, options.camera_model, options.seed
    );
    let r = photo_demo(&workspace, &options, &Bars::new(quiet))?;
    print!("{r}");
    println!(
        "Wrote {} (photos), {} (their cameras), {} (the model) and {}",
        workspace.images().display(),
        workspace.root().join("truth").display(),
        workspace.sparse(0).display(),
        workspace.report().join("demo.json").display()
    );
    if r.dense.is_some() {
        println!(
            "Dense: {} (the cloud), {} (depth and normal maps), {} (their pictures)",
            workspace.dense(0).join("fused.ply").display(),
            workspace.dense(0).join("stereo").display(),
            workspace.report().join("depth").display()
        );
    }
    if r.dense.as_ref().is_some_and(|d| d.surfaces.is_some()) {
        let dense = workspace.dense(0);
        println!(
            "Surfaces: {}, {} (meshes), {} and {} (textured), {} (renders)",
            dense.join("meshed-poisson.ply").display(),
            dense.join("meshed-delaunay.ply").display(),
            dense.join("textured.obj").display(),
            dense.join("textured.glb").display(),
            workspace.report().display()
        );
    }
    crate::report::print_path(workspace.root());
    if !r.kept_its_promise() {
        bail!(
            "the demo expects every photo registered with rotation errors below {DEMO_MAX_ROTATION_ERROR_DEG}°"
        );
    }
    Ok(())
}

fn run_keypoints(args: &DemoArgs, workspace: &Workspace) -> Result<()> {
    let config = SceneConfig {
        num_points: args.points,
        num_cameras: args.cameras,
        layout: match args.layout {
            Layout::Ring => CameraLayout::Ring,
            Layout::Line => CameraLayout::Line,
            Layout::Random => CameraLayout::Random,
            Layout::Forward => CameraLayout::ForwardMotion,
        },
        camera_model: args.camera_model,
        noise_px: args.noise_px,
        seed: args.seed,
        width: 1024,
        height: 768,
        focal_px: 900.0,
        distortion: Some(demo_distortion(args.camera_model)).filter(|d| !d.is_empty()),
        ..SceneConfig::default()
    };
    println!(
        "cairn demo --keypoints: {} cameras ({:?}), {} points, {} camera, noise {} px, seed {}",
        config.num_cameras,
        config.layout,
        config.num_points,
        config.camera_model,
        config.noise_px,
        config.seed
    );
    let r = keypoint_demo(
        workspace,
        &config,
        args.overlap,
        args.layout == Layout::Ring,
    )?;
    if r.read_back.as_ref().is_none_or(|c| c.num_missing > 0) {
        bail!("images were lost writing the true model");
    }
    print!("{r}");
    crate::report::print_path(workspace.root());
    if r.reconstruction.is_none() {
        bail!("the mapper registered fewer than two images");
    }
    Ok(())
}
