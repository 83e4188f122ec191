//! `cairn demo`: the first command a new user runs.
//!
//! It builds a seeded synthetic scene (cameras, points, noisy keypoints), writes the truth as a COLMAP
//! model, reconstructs the scene from its keypoint correspondences with the incremental mapper (the
//! intrinsics given, as with `cairn reconstruct --camera-params`), writes that model, a coloured PLY and a
//! summary, reads both back and reports the reconstruction's error against the truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cairn_core::CameraModel;
use cairn_io::colmap::{ModelFormat, read_model, write_model};
use cairn_io::ply::{PlyOptions, PointCloud, write_ply};
use cairn_io::write_atomic;
use cairn_scene::ModelStats;
use cairn_sfm::{InputImage, Mapper, MapperOptions, MatchGraph, PairInput};
use cairn_testkit::{CameraLayout, Comparison, SceneConfig, SyntheticScene, compare};
use clap::{Args, ValueEnum};
use serde::Serialize;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder: `truth/` (the synthetic scene), `sparse/0` (its reconstruction), `report/`.
    #[arg(long, default_value = "cairn-demo")]
    out: PathBuf,
    /// Seed of every random choice: the same seed gives the same scene.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value_t = 24)]
    cameras: usize,
    #[arg(long, default_value_t = 2000)]
    points: usize,
    /// Where the cameras stand.
    #[arg(long, value_enum, default_value_t = Layout::Ring)]
    layout: Layout,
    /// A COLMAP camera model name.
    #[arg(long, default_value = "SIMPLE_RADIAL")]
    camera_model: CameraModel,
    /// Standard deviation of the Gaussian noise on the keypoints, in pixels.
    #[arg(long, default_value_t = 0.5)]
    noise_px: f64,
    /// Each image is matched with the images up to this many places away in camera order (around the
    /// ring for `--layout ring`), as a sequential matcher would pair photos taken one after another.
    #[arg(long, default_value_t = 4)]
    overlap: usize,
    /// Also write the model as text (.txt beside the .bin).
    #[arg(long)]
    text: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum Layout {
    Ring,
    Line,
    Random,
    Forward,
}

#[derive(Serialize)]
struct Summary {
    seed: u64,
    config: SceneConfig,
    /// The reconstructed model, as read back from `sparse/0`.
    stats: ModelStats,
    /// Mean reprojection error of the true model against the noisy keypoints, in pixels.
    mean_reprojection_error_px: f64,
    /// Errors of the true model read back from disk against the truth in memory, after Sim(3) alignment.
    read_back_max_rotation_error_deg: f64,
    read_back_max_relative_center_error: f64,
    /// The reconstruction against the truth, after Sim(3) alignment.
    reconstruction: Comparison,
    reconstruction_seconds: f64,
    seconds: f64,
}

/// The mapper's input from the scene's observations: the pairs of images at most `overlap` apart in
/// camera order (`ring`: around the ring) that share points, with their keypoint correspondences (noisy, as
/// a matcher would give them).
fn match_graph(scene: &SyntheticScene, overlap: usize, ring: bool) -> MatchGraph {
    let n = scene.images.len();
    let order: std::collections::HashMap<cairn_core::ImageId, usize> = scene
        .images
        .iter()
        .enumerate()
        .map(|(k, i)| (i.id, k))
        .collect();
    let near = |a: &cairn_core::ImageId, b: &cairn_core::ImageId| {
        let d = order[a].abs_diff(order[b]);
        (if ring { d.min(n - d) } else { d }) <= overlap
    };
    MatchGraph {
        cameras: scene.cameras.clone(),
        images: scene
            .images
            .iter()
            .map(|i| InputImage {
                id: i.id,
                name: i.name.clone(),
                camera_id: i.camera_id,
                keypoints: i.keypoints.iter().map(|k| k.xy).collect(),
                colors: Vec::new(),
            })
            .collect(),
        pairs: scene
            .correspondences_by_pair()
            .into_iter()
            .filter(|((a, b), _)| near(a, b))
            .map(|((a, b), cs)| PairInput {
                image_a: a,
                image_b: b,
                matches: cs
                    .iter()
                    .map(|c| (c.point2d_idx_a, c.point2d_idx_b))
                    .collect(),
                geometry: None,
            })
            .collect(),
    }
}

/// Mild, realistic distortion for each model, every extra parameter non-zero, so the demo (and the
/// pycolmap check that projects its points) exercises all of them.
fn demo_distortion(model: CameraModel) -> Option<Vec<f64>> {
    let d: &[f64] = match model {
        CameraModel::SimplePinhole | CameraModel::Pinhole => return None,
        CameraModel::SimpleRadial => &[-0.02],
        CameraModel::Radial => &[-0.02, 0.004],
        CameraModel::OpenCv => &[-0.02, 0.004, 0.0008, -0.0005],
        CameraModel::OpenCvFisheye => &[0.01, -0.003, 0.0008, -0.0001],
        CameraModel::FullOpenCv => &[-0.02, 0.004, 0.0008, -0.0005, 0.0003, 0.01, -0.002, 0.0004],
    };
    Some(d.to_vec())
}

pub fn run(args: DemoArgs) -> Result<()> {
    let start = Instant::now();
    let mut config = SceneConfig {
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
        ..SceneConfig::default()
    };
    config.distortion = demo_distortion(config.camera_model);
    println!(
        "cairn demo: {} cameras ({:?}), {} points, {} camera, noise {} px, seed {}",
        config.num_cameras,
        config.layout,
        config.num_points,
        config.camera_model,
        config.noise_px,
        config.seed
    );
    let scene = SyntheticScene::generate(&config).context("building the synthetic scene")?;
    let mut rec = scene.truth.clone();
    let mean_reproj = rec.update_reprojection_errors();

    let truth_dir = args.out.join("truth");
    write_model(&rec, &truth_dir, ModelFormat::Binary)?;
    // What a user's tools will read: the files, not the in-memory model.
    let back = read_model(&truth_dir).context("reading the written model back")?;
    let cmp = compare(&back, &scene.truth).context("comparing the written model with the truth")?;
    if cmp.num_missing > 0 {
        bail!("{} images were lost writing the model", cmp.num_missing);
    }

    let t = Instant::now();
    let mapper = Mapper::new(MapperOptions {
        seed: args.seed,
        ..MapperOptions::default()
    })?;
    let out = mapper
        .run(&match_graph(
            &scene,
            args.overlap.max(1),
            matches!(args.layout, Layout::Ring),
        ))
        .context("reconstructing the scene")?;
    let reconstruction_seconds = t.elapsed().as_secs_f64();
    if out.reconstruction.num_reg_images() < 2 {
        bail!(
            "the mapper registered {} of {} images: {:?}",
            out.reconstruction.num_reg_images(),
            scene.images.len(),
            out.summary.unregistered_images
        );
    }
    let sparse = args.out.join("sparse/0");
    write_model(&out.reconstruction, &sparse, ModelFormat::Binary)?;
    if args.text {
        write_model(&out.reconstruction, &sparse, ModelFormat::Text)?;
    }
    let ply = sparse.join("points.ply");
    write_ply(
        &ply,
        &PointCloud::from_reconstruction(&out.reconstruction),
        PlyOptions::default(),
    )?;
    let rec_back = read_model(&sparse).context("reading the reconstruction back")?;
    let rec_cmp =
        compare(&rec_back, &scene.truth).context("comparing the reconstruction with the truth")?;

    let stats = ModelStats::of(&rec_back);
    let summary = Summary {
        seed: args.seed,
        config,
        stats,
        mean_reprojection_error_px: mean_reproj,
        read_back_max_rotation_error_deg: cmp.max_rotation_error_deg,
        read_back_max_relative_center_error: cmp.max_relative_center_error,
        reconstruction: rec_cmp.clone(),
        reconstruction_seconds,
        seconds: start.elapsed().as_secs_f64(),
    };
    let report = args.out.join("report");
    std::fs::create_dir_all(&report).with_context(|| format!("creating {}", report.display()))?;
    let json = serde_json::to_string_pretty(&summary)?;
    let summary_path = report.join("summary.json");
    write_atomic(&summary_path, |w| {
        use std::io::Write;
        w.write_all(json.as_bytes())
            .map_err(|e| cairn_io::IoError::Io {
                path: summary_path.clone(),
                source: e,
            })
    })?;

    println!("{stats}");
    println!(
        "Reprojection error of the true model against the noisy keypoints: {:.3} px \
         (Gaussian noise σ = {} px gives σ·√(π/2) = {:.3} px)",
        mean_reproj,
        args.noise_px,
        args.noise_px * std::f64::consts::FRAC_PI_2.sqrt()
    );
    println!(
        "Reconstructed from the keypoints in {:.2} s: {}/{} images registered; after Sim(3) alignment \
         rotation error median {:.3}°, max {:.3}°, centre error median {:.2e}, max {:.2e} of the scene",
        reconstruction_seconds,
        rec_cmp.num_common,
        rec_cmp.num_common + rec_cmp.num_missing,
        rec_cmp.median_rotation_error_deg,
        rec_cmp.max_rotation_error_deg,
        rec_cmp.median_relative_center_error,
        rec_cmp.max_relative_center_error
    );
    println!(
        "Wrote {} (the truth), {} (the reconstruction), {} and {}",
        truth_dir.display(),
        sparse.display(),
        ply.display(),
        summary_path.display()
    );
    Ok(())
}
