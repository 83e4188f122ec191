//! `cairn demo`: the first command a new user runs.
//!
//! Today it builds a seeded synthetic scene, writes it as a COLMAP model, a coloured PLY and a summary,
//! reads the model back and checks it against the truth. As the pipeline grows, the same command will
//! reconstruct the scene from its observations and report the error against the truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cairn_core::CameraModel;
use cairn_io::colmap::{ModelFormat, read_model, write_model};
use cairn_io::ply::{PlyOptions, PointCloud, write_ply};
use cairn_io::write_atomic;
use cairn_scene::ModelStats;
use cairn_testkit::{CameraLayout, SceneConfig, SyntheticScene, compare};
use clap::{Args, ValueEnum};
use serde::Serialize;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder (a COLMAP-style workspace: sparse/0, report/).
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
    stats: ModelStats,
    /// Mean reprojection error of the true model against the noisy keypoints, in pixels.
    mean_reprojection_error_px: f64,
    /// Errors of the model read back from disk against the truth, after Sim(3) alignment.
    read_back_max_rotation_error_deg: f64,
    read_back_max_relative_center_error: f64,
    seconds: f64,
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

    let sparse = args.out.join("sparse/0");
    write_model(&rec, &sparse, ModelFormat::Binary)?;
    if args.text {
        write_model(&rec, &sparse, ModelFormat::Text)?;
    }
    let ply = sparse.join("points.ply");
    write_ply(
        &ply,
        &PointCloud::from_reconstruction(&rec),
        PlyOptions::default(),
    )?;

    // What a user's tools will read: the files, not the in-memory model.
    let back = read_model(&sparse).context("reading the written model back")?;
    let cmp = compare(&back, &scene.truth).context("comparing the written model with the truth")?;
    if cmp.num_missing > 0 {
        bail!("{} images were lost writing the model", cmp.num_missing);
    }

    let stats = ModelStats::of(&back);
    let summary = Summary {
        seed: args.seed,
        config,
        stats,
        mean_reprojection_error_px: mean_reproj,
        read_back_max_rotation_error_deg: cmp.max_rotation_error_deg,
        read_back_max_relative_center_error: cmp.max_relative_center_error,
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
        "Model read back from disk vs truth: rotation error max {:.2e}°, centre error max {:.2e} of the scene",
        cmp.max_rotation_error_deg, cmp.max_relative_center_error
    );
    println!(
        "Wrote {} (COLMAP model), {} and {}",
        sparse.display(),
        ply.display(),
        summary_path.display()
    );
    Ok(())
}
