//! `cairn nerf train|render|orbit`: radiance fields from posed images.
//!
//! `train` writes into `OUT`: `config.json`, `checkpoint.bin` (atomically, every `--ckpt-every` steps and at
//! the end), `val/step_N.png` (one held-out view every `--val-every` steps), `progress.csv` (step, seconds,
//! loss, batch PSNR, validation PSNR) and `snapshots/` (a copy of the checkpoint every `--snapshot-every-min`
//! minutes, for PSNR-versus-time curves).

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cairn_core::{Camera, CameraId, CameraModel, Rigid3, Vector3};
use cairn_io::nerf_data::{self, ImagePolicy, LoadOptions, PosedImage, PosedImages};
use cairn_io::write_atomic;
use cairn_nerf::{
    Checkpoint, Engine, Field, MlpPreset, NerfConfig, NerfError, NerfModel, PixelRays, RaySource,
    Rays, SamplerKind, camera_rays, look_at, metrics,
};
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

#[derive(Subcommand)]
pub enum NerfCommand {
    /// Train a radiance field on posed images.
    Train(TrainArgs),
    /// Render the cameras of a transforms file; with their images, also PSNR/SSIM in metrics.json.
    Render(RenderArgs),
    /// Write a GIF of a circle of novel views around the scene.
    Orbit(OrbitArgs),
    /// Plot mean PSNR against training time from the metrics.json files of `nerf render` runs.
    Curve(CurveArgs),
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
pub enum Format {
    Blender,
    Colmap,
    Llff,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SamplerArg {
    Occupancy,
    Hierarchical,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    Course,
    Paper,
}

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset folder.
    #[arg(long)]
    data: PathBuf,
    /// Dataset format; found from the folder's files when omitted.
    #[arg(long, value_enum)]
    format: Option<Format>,
    /// The field: `hash` (Instant-NGP's hash grid and tiny MLPs) or `vanilla` (NeRF's positional
    /// encoding and MLP).
    #[arg(long, default_value = "hash")]
    model: String,
    /// Where rays are sampled: `occupancy` (marching through an occupancy grid, early termination, a
    /// fixed number of samples per step; the default for `hash`) or `hierarchical` (NeRF's coarse and
    /// fine passes; the default for `vanilla`).
    #[arg(long, value_enum)]
    sampler: Option<SamplerArg>,
    /// Occupancy sampler: samples per training step (the rays per step adapt to reach it).
    #[arg(long, default_value_t = 1 << 16)]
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
    #[arg(long, value_enum, default_value_t = Preset::Course)]
    preset: Preset,
    /// Integer downscale of the images.
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Steps to train (the last step count, when resuming).
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// Stop cleanly after this many minutes of training (the final checkpoint is written).
    #[arg(long)]
    time_budget_min: Option<f64>,
    #[arg(long)]
    out: PathBuf,
    /// Continue from OUT/checkpoint.bin.
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 1024)]
    batch_rays: usize,
    #[arg(long, default_value_t = 64)]
    n_coarse: usize,
    #[arg(long, default_value_t = 128)]
    n_fine: usize,
    /// One field for the coarse and the fine pass (mip-NeRF's choice) instead of two: the fine pass
    /// evaluates only the N_FINE importance samples and reuses the coarse ones.
    #[arg(long)]
    shared_field: bool,
    /// Learning rate (default: 5e-4 for vanilla, 1e-2 for hash, as their papers).
    #[arg(long)]
    lr: Option<f32>,
    /// Steps over which the learning rate falls tenfold.
    #[arg(long, default_value_t = 250_000)]
    lr_decay_steps: u64,
    /// Near and far distances (default: from the data).
    #[arg(long)]
    near: Option<f64>,
    #[arg(long)]
    far: Option<f64>,
    /// Render a validation view every N steps (0: never).
    #[arg(long, default_value_t = 1000)]
    val_every: u64,
    /// Write the checkpoint every N steps.
    #[arg(long, default_value_t = 500)]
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
    /// Worker threads (default: all cores).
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
    #[arg(long, value_enum)]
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
    #[arg(long, default_value_t = 40)]
    frames: usize,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = 100)]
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
    #[arg(long, value_enum)]
    format: Option<Format>,
    #[arg(long)]
    threads: Option<usize>,
}

/// Where an orbit circles: its centre, up axis, the direction of its first view (horizontal, from the
/// centre), and the data's radius, elevation and horizontal field of view when known.
struct Circle {
    center: Vector3<f64>,
    up: Vector3<f64>,
    start: Vector3<f64>,
    radius: f64,
    elevation_deg: f64,
    fov_deg: f64,
}

impl Circle {
    /// Lego's defaults: around the origin, +z up.
    fn default_circle() -> Self {
        Self {
            center: Vector3::zeros(),
            up: Vector3::z(),
            start: Vector3::x(),
            radius: 4.0,
            elevation_deg: 30.0,
            fov_deg: 39.6,
        }
    }

    /// The circle of a dataset's cameras.
    fn of_cameras(images: &[PosedImage]) -> Result<Self> {
        let first = images.first().context("the dataset has no cameras")?;
        let world_from_cam: Vec<_> = images
            .iter()
            .map(|im| im.cam_from_world.rotation.inverse())
            .collect();
        let centers: Vec<Vector3<f64>> =
            images.iter().map(|im| im.cam_from_world.center()).collect();
        // Camera y points down.
        let up = world_from_cam
            .iter()
            .map(|r| -(r * Vector3::y()))
            .sum::<Vector3<f64>>()
            .try_normalize(1e-9)
            .context("the cameras' up directions cancel out")?;
        // The point nearest every optical axis (least squares); the cameras' mean for parallel axes.
        let mut a = cairn_core::Matrix3::zeros();
        let mut b = Vector3::zeros();
        for (r, c) in world_from_cam.iter().zip(&centers) {
            let d = r * Vector3::z();
            let p = cairn_core::Matrix3::identity() - d * d.transpose();
            a += p;
            b += p * c;
        }
        let mean = centers.iter().sum::<Vector3<f64>>() / centers.len() as f64;
        let center = match a.try_inverse() {
            Some(inv) if a.determinant() > 1e-3 * centers.len().pow(3) as f64 => inv * b,
            _ => mean,
        };
        let n = centers.len() as f64;
        let radius = centers.iter().map(|c| (c - center).norm()).sum::<f64>() / n;
        let elevation_deg = centers
            .iter()
            .map(|c| {
                let v = (c - center).normalize();
                v.dot(&up).clamp(-1.0, 1.0).asin().to_degrees()
            })
            .sum::<f64>()
            / n;
        let first_dir = centers[0] - center;
        let start = (first_dir - up * up.dot(&first_dir))
            .try_normalize(1e-9)
            .unwrap_or_else(|| up.cross(&Vector3::x()).normalize());
        let fx = first.camera.params.first().copied().unwrap_or(1.0);
        let fov_deg = 2.0 * (0.5 * first.camera.width as f64 / fx).atan().to_degrees();
        Ok(Self {
            center,
            up,
            start,
            radius,
            elevation_deg,
            fov_deg,
        })
    }
}

pub fn run(cmd: NerfCommand) -> Result<()> {
    match cmd {
        NerfCommand::Train(a) => train(a),
        NerfCommand::Render(a) => render(a),
        NerfCommand::Orbit(a) => orbit(a),
        NerfCommand::Curve(a) => curve(a),
    }
}

fn threads(t: Option<usize>) -> usize {
    t.unwrap_or_else(rayon::current_num_threads).max(1)
}

fn detect_format(dir: &Path) -> Result<Format> {
    if dir.join("transforms_train.json").is_file() {
        Ok(Format::Blender)
    } else if dir.join("poses_bounds.npy").is_file() {
        Ok(Format::Llff)
    } else if dir.join("sparse").is_dir()
        || dir.join("cameras.bin").is_file()
        || dir.join("cameras.txt").is_file()
    {
        Ok(Format::Colmap)
    } else {
        bail!(
            "{}: cannot tell the dataset format (no transforms_train.json, poses_bounds.npy or sparse/); pass --format",
            dir.display()
        )
    }
}

/// Train and validation images.
fn load(args: &TrainArgs) -> Result<(PosedImages, Vec<PosedImage>)> {
    let opts = LoadOptions {
        downscale: args.downscale,
        near: args.near,
        far: args.far,
        ..LoadOptions::default()
    };
    load_split(&args.data, args.format, opts, args.holdout_every)
}

/// The training images of a dataset and its held-out ones: Blender's val split (its first image with
/// pixels, else test's), every `holdout_every`-th image of LLFF and COLMAP data.
fn load_split(
    data: &Path,
    format: Option<Format>,
    opts: LoadOptions,
    holdout_every: usize,
) -> Result<(PosedImages, Vec<PosedImage>)> {
    let format = match format {
        Some(f) => f,
        None => detect_format(data)?,
    };
    Ok(match format {
        Format::Blender => {
            let train = nerf_data::read_blender(data, "train", &opts)?;
            let val_opts = LoadOptions {
                images: ImagePolicy::IfPresent,
                default_size: None,
                ..opts.clone()
            };
            // The val split's images may be absent (the shared lego keeps none): fall back to test.
            let mut val: Vec<PosedImage> = ["val", "test"]
                .iter()
                .filter_map(|s| nerf_data::read_blender(data, s, &val_opts).ok())
                .flat_map(|d| d.images)
                .filter(|im| im.rgb.is_some())
                .collect();
            val.truncate(1);
            (train, val)
        }
        Format::Llff | Format::Colmap => {
            let mut all = if format == Format::Llff {
                nerf_data::read_llff(data, &opts)?
            } else {
                nerf_data::read_colmap(data, &opts)?
            };
            let every = holdout_every.max(1);
            let mut val = Vec::new();
            let mut train = Vec::new();
            for (i, im) in all.images.drain(..).enumerate() {
                if every > 1 && i % every == 0 {
                    val.push(im);
                } else {
                    train.push(im);
                }
            }
            all.images = train;
            (all, val)
        }
    })
}

fn config_from(args: &TrainArgs, data: &PosedImages) -> NerfConfig {
    let mut c = NerfConfig {
        model: args.model.clone(),
        n_coarse: args.n_coarse,
        n_fine: args.n_fine,
        shared_field: args.shared_field,
        near: data.near as f32,
        far: data.far as f32,
        scene_bound: data.scene_bound.map(|b| b as f32),
        background: data.background,
        batch_rays: args.batch_rays,
        seed: args.seed,
        downscale: args.downscale,
        ..NerfConfig::default()
    };
    c.field.preset = match args.preset {
        Preset::Course => MlpPreset::Course,
        Preset::Paper => MlpPreset::Paper,
    };
    let occupancy = match args.sampler {
        Some(s) => s == SamplerArg::Occupancy,
        None => c.model == "hash",
    };
    if occupancy {
        let bounded = data.scene_bound.is_some();
        c.sampler = SamplerKind::Occupancy;
        c.shared_field = true;
        c.march.samples_per_step = args.samples_per_step;
        c.march.cone_angle = args
            .cone_angle
            .unwrap_or(if bounded { 0.0 } else { 1.0 / 256.0 });
        c.occupancy.cascades = args.cascades.unwrap_or(if bounded { 1 } else { 4 });
        c.random_background =
            !args.fixed_background && data.images.iter().any(|im| im.alpha.is_some());
    }
    if c.model == "hash" {
        // Instant-NGP's Adam: a large step for the table, β2 = 0.99 and a tiny ε so that rarely touched
        // entries still move.
        c.adam.lr = 1e-2;
        c.adam.beta2 = 0.99;
        c.adam.eps = 1e-15;
    }
    if let Some(lr) = args.lr {
        c.adam.lr = lr;
    }
    c.adam.decay_steps = args.lr_decay_steps;
    c
}

/// Builds a freshly initialised model of the kind `cfg.model` names.
type Build<F> = fn(NerfConfig) -> Result<NerfModel<F>, NerfError>;

fn read_checkpoint(path: &Path) -> Result<Checkpoint> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Checkpoint::from_bytes(&bytes).with_context(|| format!("{}", path.display()))
}

fn write_checkpoint<F: Field>(path: &Path, engine: &Engine<F>, elapsed_s: f64) -> Result<()> {
    let ck = Checkpoint {
        config: engine.model.config.clone(),
        params: engine.model.params.clone(),
        adam: engine.adam.clone(),
        elapsed_s,
        occupancy: engine.occupancy.as_ref().map(|g| g.values().to_vec()),
    };
    write_bytes(path, &ck.to_bytes()?)
}

/// Writes `bytes` to a temporary file beside `path` and renames it into place (never half a file).
fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| {
        w.write_all(bytes).map_err(|source| cairn_io::IoError::Io {
            path: path.to_path_buf(),
            source,
        })
    })
    .with_context(|| format!("writing {}", path.display()))
}

fn to_png(path: &Path, rgb: &[f32], w: u32, h: u32) -> Result<()> {
    let bytes: Vec<u8> = rgb
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
        .collect();
    let img = image::RgbImage::from_raw(w, h, bytes).context("image buffer size")?;
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

fn render_camera<F: Field>(engine: &mut Engine<F>, camera: &Camera, pose: &Rigid3) -> Vec<f32> {
    let cfg = engine.model.config.clone();
    let mut rays = Rays::default();
    camera_rays(camera, pose, cfg.near, cfg.far, cfg.scene_bound, &mut rays);
    engine.render(&rays).iter().flat_map(|o| o.rgb).collect()
}

fn train(args: TrainArgs) -> Result<()> {
    let t_load = Instant::now();
    let (data, val) = load(&args)?;
    let cfg = config_from(&args, &data);
    match cfg.model.as_str() {
        "hash" => train_model(args, data, val, cfg, t_load, NerfModel::hash),
        _ => train_model(args, data, val, cfg, t_load, NerfModel::vanilla),
    }
}

fn train_model<F: Field>(
    args: TrainArgs,
    data: PosedImages,
    val: Vec<PosedImage>,
    mut cfg: NerfConfig,
    t_load: Instant,
    build: Build<F>,
) -> Result<()> {
    std::fs::create_dir_all(args.out.join("val"))
        .with_context(|| format!("creating {}", args.out.display()))?;
    let ckpt_path = args.out.join("checkpoint.bin");
    let mut elapsed0 = 0.0;
    let mut resumed: Option<Checkpoint> = None;
    if args.resume && ckpt_path.is_file() {
        let ck = read_checkpoint(&ckpt_path)?;
        let probe = build(cfg.clone())?;
        ck.check_compatible(&cfg, probe.num_params())
            .with_context(|| format!("{}", ckpt_path.display()))?;
        // The stored settings (seed, near/far, learning rate) win, so the run continues as it started.
        cfg = ck.config.clone();
        elapsed0 = ck.elapsed_s;
        resumed = Some(ck);
    }
    let model = build(cfg.clone())?;
    let mut engine = Engine::new(model, threads(args.threads));
    if let Some(ck) = resumed {
        restore(&mut engine, ck, &ckpt_path)?;
        eprintln!(
            "resumed from {} at step {} ({:.0} s trained)",
            ckpt_path.display(),
            engine.step(),
            elapsed0
        );
    }
    let cfg_json = serde_json::to_string_pretty(&cfg)?;
    write_bytes(&args.out.join("config.json"), cfg_json.as_bytes())?;
    // The training pixels whose rays cross the scene; each ray is made when a batch draws it.
    let n_images = data.images.len();
    let mut views = Vec::with_capacity(n_images);
    let mut alpha = Vec::with_capacity(n_images);
    for im in data.images {
        let rgb = im.rgb.context("training image without pixels")?;
        views.push((im.camera, im.cam_from_world, rgb));
        alpha.push(im.alpha);
    }
    let rays = PixelRays::new(views, cfg.near, cfg.far, cfg.scene_bound).with_alpha(alpha);
    let central = rays.central();
    if rays.is_empty() {
        bail!("no training ray crosses the scene");
    }
    let sampling = match &engine.occupancy {
        Some(g) => format!(
            "{} samples per step marched through a {}³ × {} occupancy grid",
            cfg.march.samples_per_step, g.config.resolution, g.config.cascades
        ),
        None => format!("{} samples per ray", engine.model.samples_per_ray()),
    };
    eprintln!(
        "{} training images, {} rays, {} parameters, {sampling}, {} threads; loaded in {:.1} s",
        n_images,
        rays.len(),
        engine.model.num_params(),
        threads(args.threads),
        t_load.elapsed().as_secs_f64()
    );
    let progress_path = args.out.join("progress.csv");
    let new_file = !progress_path.is_file() || !args.resume;
    let mut progress = std::fs::OpenOptions::new()
        .create(true)
        .append(!new_file)
        .write(true)
        .truncate(new_file)
        .open(&progress_path)?;
    if new_file {
        writeln!(progress, "step,seconds,loss,batch_psnr,val_psnr")?;
    }
    if args.snapshot_every_min > 0.0 {
        std::fs::create_dir_all(args.out.join("snapshots"))?;
    }
    let bar = ProgressBar::new(args.steps);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed_precise} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(engine.step());
    let start = Instant::now();
    let budget_s = args.time_budget_min.map(|m| m * 60.0);
    let mut next_snapshot = if args.snapshot_every_min > 0.0 {
        ((elapsed0 / (args.snapshot_every_min * 60.0)).floor() + 1.0)
            * args.snapshot_every_min
            * 60.0
    } else {
        f64::INFINITY
    };
    let (mut ema_loss, mut ema_psnr) = (f64::NAN, f64::NAN);
    let mut window_samples = 0u64;
    let mut window_start = Instant::now();
    let mut samples_per_s = 0.0;
    let mut occupancy_msg = String::new();
    while engine.step() < args.steps {
        let elapsed = elapsed0 + start.elapsed().as_secs_f64();
        if budget_s.is_some_and(|b| elapsed >= b) {
            bar.println(format!(
                "time budget reached after {:.1} min",
                elapsed / 60.0
            ));
            break;
        }
        let pool =
            (engine.step() < args.precrop_steps && !central.is_empty()).then_some(&central[..]);
        let st = engine.train_step_from(&rays, pool);
        let step = engine.step();
        ema_loss = if ema_loss.is_nan() {
            st.loss
        } else {
            0.95 * ema_loss + 0.05 * st.loss
        };
        ema_psnr = if ema_psnr.is_nan() {
            st.psnr
        } else {
            0.95 * ema_psnr + 0.05 * st.psnr
        };
        window_samples += st.samples;
        let ws = window_start.elapsed().as_secs_f64();
        if ws > 2.0 {
            samples_per_s = window_samples as f64 / ws;
            window_samples = 0;
            window_start = Instant::now();
        }
        bar.set_position(step);
        let occupied = engine
            .occupancy
            .as_ref()
            .filter(|_| step.is_multiple_of(16))
            .map(|g| {
                format!(
                    " {} rays, occupied {:.1} %",
                    st.rays,
                    100.0 * g.occupied_fraction()
                )
            });
        if let Some(o) = occupied {
            occupancy_msg = o;
        }
        bar.set_message(format!(
            "loss {ema_loss:.5} psnr {ema_psnr:.2} dB {:.0} samples/s{occupancy_msg}",
            samples_per_s
        ));
        let mut val_psnr = String::new();
        if args.val_every > 0
            && step % args.val_every == 0
            && let Some(v) = val.first()
        {
            let img = render_camera(&mut engine, &v.camera, &v.cam_from_world);
            if let Some(gt) = &v.rgb {
                let p = metrics::psnr(&img, gt);
                val_psnr = format!("{p:.3}");
                bar.println(format!("step {step}: validation {} PSNR {p:.2} dB", v.name));
            }
            to_png(
                &args.out.join("val").join(format!("step_{step:06}.png")),
                &img,
                v.camera.width as u32,
                v.camera.height as u32,
            )?;
        }
        let elapsed = elapsed0 + start.elapsed().as_secs_f64();
        if step % 50 == 0 || !val_psnr.is_empty() {
            writeln!(
                progress,
                "{step},{elapsed:.2},{:.6},{:.3},{val_psnr}",
                st.loss, st.psnr
            )?;
        }
        if step % args.ckpt_every.max(1) == 0 {
            write_checkpoint(&ckpt_path, &engine, elapsed)?;
        }
        if elapsed >= next_snapshot {
            let snap = args
                .out
                .join("snapshots")
                .join(format!("step_{step:06}_{:04.0}s.bin", elapsed));
            write_checkpoint(&snap, &engine, elapsed)?;
            next_snapshot += args.snapshot_every_min * 60.0;
        }
    }
    let elapsed = elapsed0 + start.elapsed().as_secs_f64();
    write_checkpoint(&ckpt_path, &engine, elapsed)?;
    bar.finish();
    eprintln!(
        "step {}, {:.1} min trained; checkpoint {}",
        engine.step(),
        elapsed / 60.0,
        ckpt_path.display()
    );
    Ok(())
}

/// One point per metrics file: (training minutes, mean PSNR), sorted by time.
fn curve(args: CurveArgs) -> Result<()> {
    let mut points = Vec::with_capacity(args.metrics.len());
    for path in &args.metrics {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
        let field = |k: &str| {
            v.get(k)
                .and_then(|x| x.as_f64())
                .with_context(|| format!("{}: no number `{k}`", path.display()))
        };
        points.push((field("checkpoint_seconds")? / 60.0, field("mean_psnr")?));
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    let chart = cairn_plot::Chart::new(720, 440)
        .title(args.title)
        .x_label("training time (min)")
        .y_label("mean PSNR (dB)")
        .line("PSNR", points.clone(), cairn_plot::PALETTE[0])
        .scatter("", points, cairn_plot::PALETTE[0]);
    cairn_plot::save_png(&chart.render(), &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

#[derive(Serialize)]
struct FrameMetrics {
    name: String,
    psnr: f64,
    ssim: f64,
}

#[derive(Serialize)]
struct Metrics {
    frames: Vec<FrameMetrics>,
    mean_psnr: f64,
    mean_ssim: f64,
    checkpoint_step: u64,
    checkpoint_seconds: f64,
    render_seconds: f64,
}

fn engine_from<F: Field>(
    ck: Checkpoint,
    path: &Path,
    threads_opt: Option<usize>,
    build: Build<F>,
) -> Result<(Engine<F>, f64)> {
    let model = build(ck.config.clone()).with_context(|| format!("{}", path.display()))?;
    ck.check_compatible(&model.config, model.num_params())
        .with_context(|| format!("{}", path.display()))?;
    let mut engine = Engine::new(model, threads(threads_opt));
    let elapsed_s = ck.elapsed_s;
    restore(&mut engine, ck, path)?;
    Ok((engine, elapsed_s))
}

/// Puts a checkpoint's parameters, optimiser state and occupancy grid into `engine`.
fn restore<F: Field>(engine: &mut Engine<F>, ck: Checkpoint, path: &Path) -> Result<()> {
    engine.model.params = ck.params;
    engine.adam = ck.adam;
    match (engine.occupancy.as_mut(), ck.occupancy) {
        (Some(grid), Some(values)) => grid
            .set_values(&values)
            .with_context(|| format!("{}", path.display()))?,
        (Some(_), None) => bail!(
            "{}: the checkpoint has no occupancy grid, but its model marches through one",
            path.display()
        ),
        _ => {}
    }
    Ok(())
}

fn render(args: RenderArgs) -> Result<()> {
    let mut ck = read_checkpoint(&args.checkpoint)?;
    ck.config.n_coarse = args.n_coarse.unwrap_or(ck.config.n_coarse);
    ck.config.n_fine = args.n_fine.unwrap_or(ck.config.n_fine);
    match ck.config.model.as_str() {
        "hash" => render_model(args, ck, NerfModel::hash),
        _ => render_model(args, ck, NerfModel::vanilla),
    }
}

fn orbit(args: OrbitArgs) -> Result<()> {
    let ck = read_checkpoint(&args.checkpoint)?;
    match ck.config.model.as_str() {
        "hash" => orbit_model(args, ck, NerfModel::hash),
        _ => orbit_model(args, ck, NerfModel::vanilla),
    }
}

fn render_model<F: Field>(args: RenderArgs, ck: Checkpoint, build: Build<F>) -> Result<()> {
    let (mut engine, trained_s) = engine_from(ck, &args.checkpoint, args.threads, build)?;
    let cfg = engine.model.config.clone();
    let opts = LoadOptions {
        downscale: args.downscale.unwrap_or(cfg.downscale),
        images: ImagePolicy::IfPresent,
        background: cfg.background,
        default_size: None,
        ..LoadOptions::default()
    };
    let mut cams = match (&args.cameras, &args.data) {
        (Some(file), _) => nerf_data::read_blender_transforms(file, &opts)?,
        (None, Some(dir)) => {
            let format = match args.format {
                Some(f) => f,
                None => detect_format(dir)?,
            };
            if format == Format::Blender {
                bail!(
                    "{}: a Blender scene's held-out views are its transforms_test.json; pass --cameras",
                    dir.display()
                );
            }
            let (mut all, held_out) = load_split(dir, Some(format), opts, args.holdout_every)?;
            if held_out.is_empty() {
                bail!(
                    "{}: --holdout-every {} holds out no image",
                    dir.display(),
                    args.holdout_every
                );
            }
            all.images = held_out;
            all
        }
        (None, None) => bail!("pass --cameras FILE or --data DIR"),
    };
    if args.with_images_only {
        cams.images.retain(|im| im.rgb.is_some());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let t0 = Instant::now();
    let bar = ProgressBar::new(cams.images.len() as u64);
    let mut frames = Vec::new();
    for im in &cams.images {
        let img = render_camera(&mut engine, &im.camera, &im.cam_from_world);
        let (w, h) = (im.camera.width as u32, im.camera.height as u32);
        to_png(&args.out.join(format!("{}.png", im.name)), &img, w, h)?;
        if let Some(gt) = &im.rgb {
            frames.push(FrameMetrics {
                name: im.name.clone(),
                psnr: metrics::psnr(&img, gt),
                ssim: metrics::ssim(&img, gt, w as usize, h as usize),
            });
        }
        bar.inc(1);
    }
    bar.finish();
    let render_seconds = t0.elapsed().as_secs_f64();
    if !frames.is_empty() {
        let n = frames.len() as f64;
        let m = Metrics {
            mean_psnr: frames.iter().map(|f| f.psnr).sum::<f64>() / n,
            mean_ssim: frames.iter().map(|f| f.ssim).sum::<f64>() / n,
            frames,
            checkpoint_step: engine.step(),
            checkpoint_seconds: trained_s,
            render_seconds,
        };
        let path = args.out.join("metrics.json");
        write_bytes(&path, serde_json::to_string_pretty(&m)?.as_bytes())?;
        println!(
            "{} frames: mean PSNR {:.2} dB, mean SSIM {:.4} ({:.1} s)",
            m.frames.len(),
            m.mean_psnr,
            m.mean_ssim,
            render_seconds
        );
    } else {
        println!(
            "{} frames rendered in {:.1} s (no images to compare)",
            cams.images.len(),
            render_seconds
        );
    }
    Ok(())
}

fn orbit_model<F: Field>(args: OrbitArgs, ck: Checkpoint, build: Build<F>) -> Result<()> {
    let (mut engine, _) = engine_from(ck, &args.checkpoint, args.threads, build)?;
    let circle = match &args.data {
        Some(dir) => {
            let opts = LoadOptions {
                images: ImagePolicy::Skip,
                default_size: Some((800, 800)),
                ..LoadOptions::default()
            };
            let (mut all, held_out) = load_split(dir, args.format, opts, 1)?;
            all.images.extend(held_out);
            Circle::of_cameras(&all.images)?
        }
        None => Circle::default_circle(),
    };
    let s = args.size.max(1);
    let fov = args.fov_deg.unwrap_or(circle.fov_deg);
    let f = 0.5 * s as f64 / (0.5 * fov.to_radians()).tan();
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        s as u64,
        s as u64,
        vec![f, f, 0.5 * s as f64, 0.5 * s as f64],
    )?;
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut enc = gif::Encoder::new(std::io::BufWriter::new(file), s as u16, s as u16, &[])
        .context("GIF encoder")?;
    enc.set_repeat(gif::Repeat::Infinite)?;
    let el = args
        .elevation_deg
        .unwrap_or(circle.elevation_deg)
        .to_radians();
    let radius = args.radius.unwrap_or(circle.radius);
    let (e1, up) = (circle.start, circle.up);
    let e2 = up.cross(&e1);
    let bar = ProgressBar::new(args.frames as u64);
    for k in 0..args.frames {
        let az = 2.0 * std::f64::consts::PI * k as f64 / args.frames as f64;
        let c =
            circle.center + radius * (el.cos() * (az.cos() * e1 + az.sin() * e2) + el.sin() * up);
        let pose =
            look_at(&c, &circle.center, &up).context("orbit camera looks along the up axis")?;
        let img = render_camera(&mut engine, &camera, &pose);
        let bytes: Vec<u8> = img
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
            .collect();
        let mut frame = gif::Frame::from_rgb_speed(s as u16, s as u16, &bytes, 10);
        frame.delay = 8;
        enc.write_frame(&frame)?;
        bar.inc(1);
    }
    bar.finish();
    println!("wrote {} ({} frames)", args.out.display(), args.frames);
    Ok(())
}
