//! Training a radiance field as a run: options, resuming, checkpoints, validation renders and the run's
//! files, as `cairn nerf train` does it.
//!
//! [`Trainer::new`] builds the model that [`TrainOptions`] and the data describe (or, resuming, restores
//! `OUT/checkpoint.bin`, whose stored settings then win so that the run continues as it started) and
//! writes `OUT/config.json`. [`Trainer::run`] trains and writes into `OUT`:
//! - `checkpoint.bin` every [`TrainOptions::ckpt_every`] steps and at the end;
//! - `val/step_N.png`, the held-out view, every [`TrainOptions::val_every`] steps, beside
//!   `val/held_out.png`, its photo;
//! - `progress.csv`: step, seconds, loss, batch PSNR, validation PSNR, every 50 steps and at validations;
//! - `snapshots/step_N_Ss.bin`, a copy of the checkpoint every [`TrainOptions::snapshot_every_min`]
//!   minutes, for PSNR-against-time curves.
//!
//! Checkpoints and JSON go to a temporary file that is renamed into place, so a crash leaves the last
//! whole file. `progress.csv` is appended a whole line at a time and, on resume, cut back to the rows up
//! to the checkpoint's step, so that the rows of steps a crash lost are not repeated.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cairn_core::{Progress, Stage};

use crate::NerfError;
use crate::checkpoint::Checkpoint;
use crate::engine::AnyEngine;
use crate::field::MlpPreset;
use crate::files::{create_dir, write_atomic, write_json_atomic};
use crate::metrics;
use crate::model::{ModelKind, NerfConfig, SamplerKind, StepStats};
use crate::occupancy::OccupancyGrid;
use crate::rays::{PixelRays, RaySource};
use crate::views::{ImageWriter, View, write_image};

/// The images to train on and the extent of their scene.
#[derive(Clone, Debug)]
pub struct TrainingSet {
    /// Every view must have its pixels.
    pub views: Vec<View>,
    /// Near and far distances along unit rays.
    pub near: f32,
    pub far: f32,
    /// Half-size of an axis-aligned box around the origin that holds the scene, when known.
    pub scene_bound: Option<f32>,
    /// The colour the images were composited on.
    pub background: [f32; 3],
}

/// How to train. The defaults are `cairn nerf train`'s.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOptions {
    pub model: ModelKind,
    /// `None`: the occupancy sampler for the hash field, NeRF's hierarchical one for the vanilla field.
    pub sampler: Option<SamplerKind>,
    /// Occupancy sampler: samples per training step (the rays per step adapt to reach it).
    pub samples_per_step: usize,
    /// Occupancy sampler: the step grows as distance × this (`None`: 0 for scenes with a known box,
    /// 1/256 for others).
    pub cone_angle: Option<f32>,
    /// Occupancy sampler: nested grids, each twice the last (`None`: 1 for scenes with a known box, else 4).
    pub cascades: Option<usize>,
    /// Occupancy sampler: train on the data's background instead of a random colour per ray (which is
    /// the default for images with an alpha channel).
    pub fixed_background: bool,
    /// The vanilla field's network.
    pub preset: MlpPreset,
    /// Train up to this step (the total, when resuming).
    pub steps: u64,
    /// Stop cleanly after this many seconds of training, counting a resumed run's earlier ones.
    pub time_budget_s: Option<f64>,
    /// Continue from `OUT/checkpoint.bin` when it exists.
    pub resume: bool,
    pub batch_rays: usize,
    pub n_coarse: usize,
    pub n_fine: usize,
    /// One field for the coarse and the fine pass (mip-NeRF's choice) instead of two.
    pub shared_field: bool,
    /// `None`: 5e-4 for vanilla, 1e-2 for hash, as their papers.
    pub lr: Option<f32>,
    /// Steps over which the learning rate falls tenfold.
    pub lr_decay_steps: u64,
    /// Render the held-out view every N steps (0: never).
    pub val_every: u64,
    /// Write the checkpoint every N steps.
    pub ckpt_every: u64,
    /// For the first N steps draw rays only from the central half of each image (NeRF's `precrop`).
    pub precrop_steps: u64,
    /// Keep a copy of the checkpoint every M minutes in `OUT/snapshots` (0: never).
    pub snapshot_every_min: f64,
    pub seed: u64,
    /// Logical workers ([`NerfConfig::workers`]): with the seed they fix the result, whatever the thread
    /// count. `None`: one per thread of the current rayon pool (the fastest; results then depend on the
    /// thread count). The count is recorded in the config, so a resumed run keeps it.
    pub workers: Option<usize>,
    /// The downscale of the training images, recorded so that rendering defaults to it.
    pub downscale: u32,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            model: ModelKind::default(),
            sampler: None,
            samples_per_step: 1 << 16,
            cone_angle: None,
            cascades: None,
            fixed_background: false,
            preset: MlpPreset::Course,
            steps: 200_000,
            time_budget_s: None,
            resume: false,
            batch_rays: 1024,
            n_coarse: 64,
            n_fine: 128,
            shared_field: false,
            lr: None,
            lr_decay_steps: 250_000,
            val_every: 1000,
            ckpt_every: 500,
            precrop_steps: 0,
            snapshot_every_min: 0.0,
            seed: 0,
            workers: None,
            downscale: 1,
        }
    }
}

impl TrainOptions {
    /// The model config these options give for `data`.
    pub fn config(&self, data: &TrainingSet) -> Result<NerfConfig, NerfError> {
        let mut c = NerfConfig {
            model: self.model,
            n_coarse: self.n_coarse,
            n_fine: self.n_fine,
            shared_field: self.shared_field,
            near: data.near,
            far: data.far,
            scene_bound: data.scene_bound,
            background: data.background,
            batch_rays: self.batch_rays,
            seed: self.seed,
            downscale: self.downscale,
            workers: self.workers.unwrap_or_else(rayon::current_num_threads),
            ..NerfConfig::default()
        };
        c.field.preset = self.preset;
        let sampler = self.sampler.unwrap_or(match self.model {
            ModelKind::Hash => SamplerKind::Occupancy,
            ModelKind::Vanilla => SamplerKind::Hierarchical,
        });
        if sampler == SamplerKind::Occupancy {
            let bounded = data.scene_bound.is_some();
            c.sampler = SamplerKind::Occupancy;
            // Marching evaluates one field.
            c.shared_field = true;
            c.march.samples_per_step = self.samples_per_step;
            c.march.cone_angle = self
                .cone_angle
                .unwrap_or(if bounded { 0.0 } else { 1.0 / 256.0 });
            c.occupancy.cascades = self.cascades.unwrap_or(if bounded { 1 } else { 4 });
            c.random_background =
                !self.fixed_background && data.views.iter().any(|v| v.alpha.is_some());
        }
        if self.model == ModelKind::Hash {
            // Instant-NGP's Adam: a large step for the table, β2 = 0.99 and a tiny ε so that rarely touched
            // entries still move.
            c.adam.lr = 1e-2;
            c.adam.beta2 = 0.99;
            c.adam.eps = 1e-15;
        }
        if let Some(lr) = self.lr {
            c.adam.lr = lr;
        }
        c.adam.decay_steps = self.lr_decay_steps;
        if c.workers == 0 {
            return Err(NerfError::config("workers", "need at least one worker"));
        }
        c.validate()?;
        Ok(c)
    }
}

/// What a training run did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    /// The last step trained.
    pub step: u64,
    /// Seconds of training, a resumed run's earlier ones included.
    pub trained_s: f64,
    /// The run stopped at [`TrainOptions::time_budget_s`], before [`TrainOptions::steps`].
    pub budget_reached: bool,
    /// The caller asked it to stop ([`cairn_core::Progress::stop_requested`]); the checkpoint holds the
    /// last step, and `--resume` goes on from it.
    pub interrupted: bool,
    /// Moving averages of the batches' loss and PSNR at the end (NaN when no step was taken).
    pub loss: f64,
    pub psnr: f64,
    /// The last validation render's PSNR, when one was scored.
    pub validation_psnr: Option<f64>,
    /// The final checkpoint.
    pub checkpoint: PathBuf,
}

/// A training run, set up: the model (fresh or resumed) and the training rays.
pub struct Trainer {
    engine: AnyEngine,
    rays: PixelRays,
    /// Rays in the central half of their image, for [`TrainOptions::precrop_steps`].
    central: Vec<u32>,
    held_out: Option<View>,
    options: TrainOptions,
    out_dir: PathBuf,
    views: usize,
    /// Training seconds of the checkpoint resumed from.
    trained_before_s: f64,
    resumed: bool,
}

impl Trainer {
    /// Sets up a run into `out_dir` (created): the model, restored from `out_dir/checkpoint.bin` when
    /// `options.resume` and it exists, and `config.json`. `held_out` is the view rendered for validation.
    pub fn new(
        data: TrainingSet,
        held_out: Option<View>,
        options: TrainOptions,
        out_dir: &Path,
    ) -> Result<Self, NerfError> {
        let config = options.config(&data)?;
        create_dir(&out_dir.join("val"))?;
        let ckpt_path = out_dir.join("checkpoint.bin");
        let (engine, trained_before_s, resumed) = if options.resume && ckpt_path.is_file() {
            let mut ck = Checkpoint::read_file(&ckpt_path)?;
            if ck.config.workers == 0 {
                // Written before the worker count was stored: those runs had one worker per thread, as
                // this one then does; recorded, so that the run continues the same from here on.
                ck.config.workers = rayon::current_num_threads();
            }
            ck.check_compatible(&config, AnyEngine::num_params_of(&config)?)
                .map_err(|e| e.in_file(&ckpt_path))?;
            let trained_s = ck.elapsed_s;
            let engine = AnyEngine::from_checkpoint(ck).map_err(|e| e.in_file(&ckpt_path))?;
            (engine, trained_s, true)
        } else {
            (AnyEngine::new(config)?, 0.0, false)
        };
        write_json_atomic(&out_dir.join("config.json"), engine.config())?;
        let views = data.views.len();
        let mut pixels = Vec::with_capacity(views);
        let mut alpha = Vec::with_capacity(views);
        for view in data.views {
            let rgb = view.rgb.ok_or_else(|| {
                NerfError::Data(format!("training view `{}` has no pixels", view.name))
            })?;
            pixels.push((view.camera, view.cam_from_world, rgb));
            alpha.push(view.alpha);
        }
        let c = engine.config();
        let rays = PixelRays::new(pixels, c.near, c.far, c.scene_bound).with_alpha(alpha);
        if rays.is_empty() {
            return Err(NerfError::Data("no training ray crosses the scene".into()));
        }
        let central = rays.central();
        Ok(Self {
            engine,
            rays,
            central,
            held_out,
            options,
            out_dir: out_dir.to_path_buf(),
            views,
            trained_before_s,
            resumed,
        })
    }

    /// The model being trained.
    pub fn engine(&self) -> &AnyEngine {
        &self.engine
    }

    /// Training images and the rays through their pixels that cross the scene.
    pub fn views(&self) -> usize {
        self.views
    }

    pub fn rays(&self) -> usize {
        self.rays.len()
    }

    /// The step and training seconds of the checkpoint the run resumed from.
    pub fn resumed_from(&self) -> Option<(u64, f64)> {
        self.resumed
            .then(|| (self.engine.step(), self.trained_before_s))
    }

    /// Trains to [`TrainOptions::steps`] (or the time budget), writing the run's files; reports to
    /// `progress` one unit per step (from the resumed step on) and a note with the loss and PSNR.
    pub fn run(
        mut self,
        images: &dyn ImageWriter,
        progress: &dyn Progress,
    ) -> Result<TrainReport, NerfError> {
        let o = &self.options;
        let out = &self.out_dir;
        let ckpt_path = out.join("checkpoint.bin");
        let resumed_step = self.resumed.then(|| self.engine.step());
        let mut csv = ProgressCsv::open(&out.join("progress.csv"), resumed_step)?;
        let snapshot_s = o.snapshot_every_min * 60.0;
        if snapshot_s > 0.0 {
            create_dir(&out.join("snapshots"))?;
        }
        let elapsed0 = self.trained_before_s;
        let mut next_snapshot = if snapshot_s > 0.0 {
            ((elapsed0 / snapshot_s).floor() + 1.0) * snapshot_s
        } else {
            f64::INFINITY
        };
        // The held-out photo beside its renders, so that a report can set them side by side.
        if o.val_every > 0
            && let Some(v) = &self.held_out
            && let Some(truth) = &v.rgb
        {
            write_image(
                images,
                &out.join("val").join("held_out.png"),
                truth,
                &v.camera,
            )?;
        }
        let start = Instant::now();
        let elapsed = || elapsed0 + start.elapsed().as_secs_f64();
        let mut status = Status::default();
        let mut validation_psnr = None;
        let mut budget_reached = false;
        let mut interrupted = false;
        progress.begin(Stage::Training, o.steps);
        progress.advance_to(self.engine.step());
        while self.engine.step() < o.steps {
            if o.time_budget_s.is_some_and(|b| elapsed() >= b) {
                budget_reached = true;
                break;
            }
            if progress.stop_requested() {
                interrupted = true;
                break;
            }
            let precrop = self.engine.step() < o.precrop_steps && !self.central.is_empty();
            let pool = precrop.then_some(&self.central[..]);
            let stats = self.engine.train_step(&self.rays, pool);
            let step = self.engine.step();
            status.add(&stats);
            let mut val_psnr = None;
            if o.val_every > 0
                && step.is_multiple_of(o.val_every)
                && let Some(v) = &self.held_out
            {
                let rgb = self.engine.render_image(&v.camera, &v.cam_from_world);
                val_psnr = v.rgb.as_ref().map(|truth| metrics::psnr(&rgb, truth));
                if let Some(p) = val_psnr {
                    status.validation = format!(", validation {} {p:.2} dB at step {step}", v.name);
                    validation_psnr = Some(p);
                }
                let path = out.join("val").join(format!("step_{step:06}.png"));
                write_image(images, &path, &rgb, &v.camera)?;
            }
            progress.advance_to(step);
            let occupancy = self.engine.occupancy();
            status.note_if_due(step, val_psnr.is_some(), occupancy, progress);
            if step.is_multiple_of(50) || val_psnr.is_some() {
                csv.row(step, elapsed(), &stats, val_psnr)?;
            }
            if step.is_multiple_of(o.ckpt_every.max(1)) {
                self.engine.checkpoint(elapsed()).write_file(&ckpt_path)?;
            }
            let now = elapsed();
            if now >= next_snapshot {
                let name = format!("step_{step:06}_{now:04.0}s.bin");
                let path = out.join("snapshots").join(name);
                self.engine.checkpoint(now).write_file(&path)?;
                next_snapshot += snapshot_s;
            }
        }
        let trained_s = elapsed();
        self.engine.checkpoint(trained_s).write_file(&ckpt_path)?;
        progress.end();
        Ok(TrainReport {
            step: self.engine.step(),
            trained_s,
            budget_reached,
            interrupted,
            loss: status.loss,
            psnr: status.psnr,
            validation_psnr,
            checkpoint: ckpt_path,
        })
    }
}

/// The running status a training run notes: moving averages of the batches' loss and PSNR, throughput,
/// and the occupancy grid's fill.
struct Status {
    loss: f64,
    psnr: f64,
    samples: u64,
    window_start: Instant,
    samples_per_s: f64,
    rays: u64,
    validation: String,
    last_note: Option<Instant>,
}

impl Default for Status {
    fn default() -> Self {
        Self {
            loss: f64::NAN,
            psnr: f64::NAN,
            samples: 0,
            window_start: Instant::now(),
            samples_per_s: 0.0,
            rays: 0,
            validation: String::new(),
            last_note: None,
        }
    }
}

impl Status {
    /// Folds in a step (a 20-step moving average: single batches are noisy).
    fn add(&mut self, st: &StepStats) {
        let ema = |avg: f64, x: f64| {
            if avg.is_nan() {
                x
            } else {
                0.95 * avg + 0.05 * x
            }
        };
        self.loss = ema(self.loss, st.loss);
        self.psnr = ema(self.psnr, st.psnr);
        self.samples += st.samples;
        let window = self.window_start.elapsed().as_secs_f64();
        if window > 2.0 {
            self.samples_per_s = self.samples as f64 / window;
            self.samples = 0;
            self.window_start = Instant::now();
        }
        self.rays = st.rays;
    }

    /// Notes the status at most twice a second (a note per step would redraw faster than anyone reads,
    /// and counting the grid's occupied cells scans all of them), and always after a validation.
    fn note_if_due(
        &mut self,
        step: u64,
        validated: bool,
        occupancy: Option<&OccupancyGrid>,
        progress: &dyn Progress,
    ) {
        if !validated
            && self
                .last_note
                .is_some_and(|t| t.elapsed().as_secs_f64() < 0.5)
        {
            return;
        }
        self.last_note = Some(Instant::now());
        let mut line = format!(
            "step {step} loss {:.5} psnr {:.2} dB, {:.0} samples/s",
            self.loss, self.psnr, self.samples_per_s
        );
        if let Some(grid) = occupancy {
            let occupied = 100.0 * grid.occupied_fraction();
            line += &format!(", {} rays, occupied {occupied:.1} %", self.rays);
        }
        line += &self.validation;
        progress.note(&line);
    }
}

/// `progress.csv`, appended a whole line at a time.
struct ProgressCsv {
    file: File,
    path: PathBuf,
}

const CSV_HEADER: &str = "step,seconds,loss,batch_psnr,val_psnr\n";

impl ProgressCsv {
    /// A new file, or, resuming at `resumed_step`, the old one's rows up to that step.
    fn open(path: &Path, resumed_step: Option<u64>) -> Result<Self, NerfError> {
        let mut kept = CSV_HEADER.to_string();
        if let (Some(at), Ok(old)) = (resumed_step, std::fs::read_to_string(path)) {
            // A row cut short by a crash does not parse and goes too.
            for line in old.lines().skip(1) {
                let step = line.split(',').next().and_then(|s| s.parse::<u64>().ok());
                if step.is_some_and(|s| s <= at) && line.split(',').count() == 5 {
                    kept += line;
                    kept.push('\n');
                }
            }
        }
        write_atomic(path, kept.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| NerfError::file(path, e))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
        })
    }

    fn row(
        &mut self,
        step: u64,
        seconds: f64,
        st: &StepStats,
        val_psnr: Option<f64>,
    ) -> Result<(), NerfError> {
        let val = val_psnr.map(|p| format!("{p:.3}")).unwrap_or_default();
        let line = format!("{step},{seconds:.2},{:.6},{:.3},{val}\n", st.loss, st.psnr);
        self.file
            .write_all(line.as_bytes())
            .map_err(|e| NerfError::file(&self.path, e))
    }
}
