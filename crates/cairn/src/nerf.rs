//! `cairn nerf train|render|orbit|curve|mesh`: the arguments of `cairn-nerf`'s runs ([`cairn_nerf::train`],
//! [`cairn_nerf::views`]) on the datasets `cairn_pipeline::nerf` reads, and what is printed.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use cairn_io::nerf_data::{Format, LoadOptions};
use cairn_nerf::{
    MlpPreset, ModelKind, OrbitOptions, SamplerKind, TrainOptions, Trainer, render_views,
};
use cairn_pipeline::nerf::{
    PngWriter, RenderViews, engine_for_rendering, orbit_circle, psnr_curve, render_views_of,
    training_set, write_orbit_gif,
};
use cairn_pipeline::nerf_mesh::{NerfMeshOptions, write_nerf_mesh};
use cairn_pipeline::with_threads;
use clap::{Args, Subcommand, ValueEnum};

use crate::progress::Bars;

#[derive(Subcommand)]
pub enum NerfCommand {
    /// Train a radiance field on posed images into OUT/config.json, OUT/checkpoint.bin,
    /// OUT/val/step_N.png, OUT/progress.csv and OUT/snapshots/. The result depends on the seed and the
    /// worker count, which is the thread count unless `--workers` fixes it.
    Train(TrainArgs),
    /// Render the cameras of a transforms file; with their images, also PSNR/SSIM in metrics.json.
    Render(RenderArgs),
    /// Write a GIF of a circle of novel views around the scene.
    Orbit(OrbitArgs),
    /// Plot mean PSNR against training time from the metrics.json files of `nerf render` runs.
    Curve(CurveArgs),
    /// Extract a coloured mesh (PLY) from a field: marching cubes on its density over the scene's box.
    Mesh(MeshArgs),
}

#[derive(Args)]
pub struct MeshArgs {
    #[arg(long)]
    checkpoint: PathBuf,
    /// The PLY mesh to write.
    #[arg(long)]
    out: PathBuf,
    /// Grid points per axis.
    #[arg(long, default_value_t = NerfMeshOptions::default().resolution)]
    resolution: usize,
    /// The density that is the surface.
    #[arg(long, default_value_t = NerfMeshOptions::default().density_threshold)]
    density_threshold: f32,
    /// Half-size of the box sampled (default: the field's scene bound).
    #[arg(long)]
    bound: Option<f32>,
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
pub struct CurveArgs {
    /// metrics.json files (one per rendered checkpoint).
    #[arg(required = true)]
    metrics: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "PSNR against training time")]
    title: String,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SamplerArg {
    Occupancy,
    Hierarchical,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PresetArg {
    Course,
    Paper,
}

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset folder.
    #[arg(long)]
    data: PathBuf,
    /// Dataset format (blender, llff, colmap); found from the folder's files when omitted.
    #[arg(long)]
    format: Option<Format>,
    /// The field: `hash` (Instant-NGP's hash grid and tiny MLPs) or `vanilla` (NeRF's positional
    /// encoding and MLP).
    #[arg(long, default_value_t = ModelKind::default())]
    model: ModelKind,
    /// Where rays are sampled: `occupancy` (marching through an occupancy grid, early termination, a
    /// fixed number of samples per step; the default for `hash`) or `hierarchical` (NeRF's coarse and
    /// fine passes; the default for `vanilla`).
    #[arg(long, value_enum)]
    sampler: Option<SamplerArg>,
    /// Occupancy sampler: samples per training step (the rays per step adapt to reach it).
    #[arg(long, default_value_t = TrainOptions::default().samples_per_step)]
    samples_per_step: usize,
    /// Occupancy sampler: the step grows as distance × this (default: 0 for scenes with a known box,
    /// 1/256 for others).
    #[arg(long)]
    cone_angle: Option<f32>,
    /// Occupancy sampler: nested grids, each twice the last (default: 1 for scenes with a known box).
    #[arg(long)]
    cascades: Option<usize>,
    /// Occupancy sampler: train on the data's background instead of a random colour per ray (the
    /// default for images with an alpha channel).
    #[arg(long)]
    fixed_background: bool,
    #[arg(long, value_enum, default_value_t = PresetArg::Course)]
    preset: PresetArg,
    /// Integer downscale of the images.
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Steps to train (the last step count, when resuming).
    #[arg(long, default_value_t = TrainOptions::default().steps)]
    steps: u64,
    /// Stop cleanly after this many minutes of training (the final checkpoint is written).
    #[arg(long)]
    time_budget_min: Option<f64>,
    #[arg(long)]
    out: PathBuf,
    /// Continue from OUT/checkpoint.bin.
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = TrainOptions::default().batch_rays)]
    batch_rays: usize,
    #[arg(long, default_value_t = TrainOptions::default().n_coarse)]
    n_coarse: usize,
    #[arg(long, default_value_t = TrainOptions::default().n_fine)]
    n_fine: usize,
    /// One field for the coarse and the fine pass (mip-NeRF's choice) instead of two: the fine pass
    /// evaluates only the N_FINE importance samples and reuses the coarse ones.
    #[arg(long)]
    shared_field: bool,
    /// Learning rate (default: 5e-4 for vanilla, 1e-2 for hash, as their papers).
    #[arg(long)]
    lr: Option<f32>,
    /// Steps over which the learning rate falls tenfold.
    #[arg(long, default_value_t = TrainOptions::default().lr_decay_steps)]
    lr_decay_steps: u64,
    /// Near and far distances (default: from the data).
    #[arg(long)]
    near: Option<f64>,
    #[arg(long)]
    far: Option<f64>,
    /// Render a validation view every N steps (0: never).
    #[arg(long, default_value_t = TrainOptions::default().val_every)]
    val_every: u64,
    /// Write the checkpoint every N steps.
    #[arg(long, default_value_t = TrainOptions::default().ckpt_every)]
    ckpt_every: u64,
    /// For the first N steps draw rays only from the central half of each image (the NeRF code's
    /// `precrop` for Blender scenes: it keeps the early steps on the object, not on the white border).
    #[arg(long, default_value_t = 0)]
    precrop_steps: u64,
    /// Keep a copy of the checkpoint every M minutes in OUT/snapshots (0: never).
    #[arg(long, default_value_t = 0.0)]
    snapshot_every_min: f64,
    /// LLFF/COLMAP: hold out every N-th image for validation (Blender uses its val split).
    #[arg(long, default_value_t = 8)]
    holdout_every: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Logical workers a batch is split among, each with its own random generator: with the seed they
    /// fix the result. By default one per thread, so runs on different `--threads` differ; a fixed count
    /// gives the same checkpoint on any thread count, slower where it exceeds the threads (Adam sums one
    /// gradient per worker: 8 workers on 2 threads train about 15 % slower).
    #[arg(long)]
    workers: Option<usize>,
    /// Threads that run the workers (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
pub struct RenderArgs {
    #[arg(long)]
    checkpoint: PathBuf,
    /// A Blender-style transforms file.
    #[arg(long, required_unless_present = "data", conflicts_with = "data")]
    cameras: Option<PathBuf>,
    /// Instead of `--cameras`: the held-out images of an LLFF or COLMAP dataset, every
    /// `--holdout-every`-th as `nerf train` holds them out (a Blender scene's are in its transforms files).
    #[arg(long)]
    data: Option<PathBuf>,
    #[arg(long)]
    format: Option<Format>,
    #[arg(long, default_value_t = 8)]
    holdout_every: usize,
    #[arg(long)]
    out: PathBuf,
    /// Downscale of the cameras (default: the training one).
    #[arg(long)]
    downscale: Option<u32>,
    /// Only the frames whose image exists.
    #[arg(long)]
    with_images_only: bool,
    /// Stratified and importance samples per ray (default: the training ones). More samples integrate
    /// the trained field more finely.
    #[arg(long)]
    n_coarse: Option<usize>,
    #[arg(long)]
    n_fine: Option<usize>,
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
pub struct OrbitArgs {
    #[arg(long)]
    checkpoint: PathBuf,
    /// The GIF to write.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = OrbitOptions::default().frames)]
    frames: usize,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = OrbitOptions::default().size_px)]
    size: u32,
    /// Horizontal field of view (default: the data's first camera's with `--data`, else 39.6°).
    #[arg(long)]
    fov_deg: Option<f64>,
    /// Distance of the cameras from the centre (default: the training cameras' mean with `--data`,
    /// else 4).
    #[arg(long)]
    radius: Option<f64>,
    /// Height of the circle above the horizon (default: the training cameras' mean with `--data`,
    /// else 30°).
    #[arg(long)]
    elevation_deg: Option<f64>,
    /// Circle where the training cameras are: around the point their optical axes pass nearest, about
    /// their mean up direction, from the first camera's side (without it: around the origin, +z up).
    #[arg(long)]
    data: Option<PathBuf>,
    #[arg(long)]
    format: Option<Format>,
    #[arg(long)]
    threads: Option<usize>,
}

/// Runs `cmd` on `--threads` threads (default: all cores); `quiet` draws no progress.
pub fn run(cmd: NerfCommand, quiet: bool) -> Result<()> {
    let threads = match &cmd {
        NerfCommand::Train(a) => a.threads,
        NerfCommand::Render(a) => a.threads,
        NerfCommand::Orbit(a) => a.threads,
        NerfCommand::Curve(_) => None,
        NerfCommand::Mesh(a) => a.threads,
    };
    let bars = Bars::new(quiet);
    let go = move || match cmd {
        NerfCommand::Train(a) => train(a, &bars),
        NerfCommand::Render(a) => render(a, &bars),
        NerfCommand::Orbit(a) => orbit(a, &bars),
        NerfCommand::Curve(a) => curve(a),
        NerfCommand::Mesh(a) => mesh(a, &bars),
    };
    // `--threads 0` means one, as it always has.
    with_threads(threads.map(|n| n.max(1)), go)?
}

fn train(a: TrainArgs, bars: &Bars) -> Result<()> {
    let t_load = Instant::now();
    let opts = LoadOptions {
        downscale: a.downscale,
        near: a.near,
        far: a.far,
        ..LoadOptions::default()
    };
    let (data, held_out) = training_set(&a.data, a.format, &opts, a.holdout_every)?;
    let options = TrainOptions {
        model: a.model,
        sampler: a.sampler.map(|s| match s {
            SamplerArg::Occupancy => SamplerKind::Occupancy,
            SamplerArg::Hierarchical => SamplerKind::Hierarchical,
        }),
        samples_per_step: a.samples_per_step,
        cone_angle: a.cone_angle,
        cascades: a.cascades,
        fixed_background: a.fixed_background,
        preset: match a.preset {
            PresetArg::Course => MlpPreset::Course,
            PresetArg::Paper => MlpPreset::Paper,
        },
        steps: a.steps,
        time_budget_s: a.time_budget_min.map(|m| m * 60.0),
        resume: a.resume,
        batch_rays: a.batch_rays,
        n_coarse: a.n_coarse,
        n_fine: a.n_fine,
        shared_field: a.shared_field,
        lr: a.lr,
        lr_decay_steps: a.lr_decay_steps,
        val_every: a.val_every,
        ckpt_every: a.ckpt_every,
        precrop_steps: a.precrop_steps,
        snapshot_every_min: a.snapshot_every_min,
        seed: a.seed,
        workers: a.workers,
        downscale: a.downscale,
    };
    let trainer = Trainer::new(data, held_out, options, &a.out)?;
    if let Some((step, seconds)) = trainer.resumed_from() {
        let ckpt = a.out.join("checkpoint.bin");
        eprintln!(
            "resumed from {} at step {step} ({seconds:.0} s trained)",
            ckpt.display()
        );
    }
    let engine = trainer.engine();
    eprintln!(
        "{} training images, {} rays, {} parameters, {}, {} workers on {} threads; loaded in {:.1} s",
        trainer.views(),
        trainer.rays(),
        engine.num_params(),
        engine.sampling(),
        engine.config().workers,
        rayon::current_num_threads(),
        t_load.elapsed().as_secs_f64()
    );
    let report = trainer.run(&PngWriter, bars)?;
    if report.budget_reached {
        eprintln!(
            "time budget reached after {:.1} min",
            report.trained_s / 60.0
        );
    }
    let validation = report
        .validation_psnr
        .map(|p| format!(", validation PSNR {p:.2} dB"))
        .unwrap_or_default();
    eprintln!(
        "step {}, {:.1} min trained, batch PSNR {:.2} dB{validation}; checkpoint {}",
        report.step,
        report.trained_s / 60.0,
        report.psnr,
        report.checkpoint.display()
    );
    if cairn_pipeline::refresh_report(&a.out).is_some() {
        crate::report::print_path(&a.out);
    }
    if report.interrupted {
        anyhow::bail!(
            "interrupted at step {}: the checkpoint is written; run again with --resume to go on",
            report.step
        );
    }
    Ok(())
}

fn render(a: RenderArgs, bars: &Bars) -> Result<()> {
    let (mut engine, trained_s) = engine_for_rendering(&a.checkpoint, a.n_coarse, a.n_fine)?;
    let cfg = engine.config();
    let opts = LoadOptions {
        downscale: a.downscale.unwrap_or(cfg.downscale),
        background: cfg.background,
        ..LoadOptions::default()
    };
    let which = match (a.cameras, a.data) {
        (Some(file), _) => RenderViews::Transforms(file),
        (None, Some(dir)) => RenderViews::HeldOut {
            dir,
            format: a.format,
            holdout_every: a.holdout_every,
        },
        (None, None) => bail!("pass --cameras FILE or --data DIR"),
    };
    let views = render_views_of(&which, &opts, a.with_images_only)?;
    let m = render_views(&mut engine, trained_s, &views, &a.out, &PngWriter, bars)?;
    if m.frames.is_empty() {
        let s = m.render_seconds;
        println!(
            "{} frames rendered in {s:.1} s (no images to compare)",
            m.rendered
        );
    } else {
        println!(
            "{} frames: mean PSNR {:.2} dB, mean SSIM {:.4} ({:.1} s)",
            m.frames.len(),
            m.mean_psnr,
            m.mean_ssim,
            m.render_seconds
        );
    }
    Ok(())
}

fn mesh(a: MeshArgs, bars: &Bars) -> Result<()> {
    let options = NerfMeshOptions {
        resolution: a.resolution,
        density_threshold: a.density_threshold,
        bound: a.bound,
    };
    let report = write_nerf_mesh(&a.checkpoint, &a.out, &options, bars)?;
    println!("{report}");
    println!("mesh: {}", a.out.display());
    Ok(())
}

fn orbit(a: OrbitArgs, bars: &Bars) -> Result<()> {
    let (mut engine, _) = engine_for_rendering(&a.checkpoint, None, None)?;
    let circle = orbit_circle(a.data.as_deref(), a.format)?;
    let options = OrbitOptions {
        frames: a.frames,
        size_px: a.size.max(1),
        fov_deg: a.fov_deg,
        radius: a.radius,
        elevation_deg: a.elevation_deg,
    };
    write_orbit_gif(&mut engine, &circle, &options, bars, &a.out)?;
    println!("wrote {} ({} frames)", a.out.display(), a.frames);
    Ok(())
}

fn curve(args: CurveArgs) -> Result<()> {
    psnr_curve(&args.metrics, &args.title, &args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}
