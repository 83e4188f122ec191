//! The mappers' common frame: the input checked, the pairs verified and the tracks built
//! ([`crate::prepare`]), then the incremental ([`crate::incremental`]) or the global
//! ([`crate::global`]) construction, and the final rounds of bundle adjustment and the report that both
//! share.

use std::collections::{BTreeSet, HashMap};
use std::time::Instant;

use cairn_core::{ImageId, NoProgress, Progress, Rigid3, Stage};
use cairn_scene::{Image, Reconstruction};
use nalgebra::Vector3;
use tracing::info;

use crate::builder::ModelBuilder;
use crate::input::MatchGraph;
use crate::options::MapperKind;
use crate::prepare::{Lookup, VerifiedPair, build_tracks, pair_reports, verify_pairs};
use crate::summary::{ImageFailure, PhaseSeconds, SfmSummary};
use crate::{MapperOptions, SfmError};

/// and non-linearly, with both poses, before any bundle adjustment.
#[derive(Clone, Debug, PartialEq)]
pub struct InitialPairReport {
    pub image_a: ImageId,
    pub image_b: ImageId,
    pub cam_from_world_a: Rigid3,
    pub cam_from_world_b: Rigid3,
    pub points_linear: Vec<Vector3<f64>>,
    pub points_nonlinear: Vec<Vector3<f64>>,
}

/// What [`Mapper::run`] returns: the model it could build (possibly with nothing registered) and the report.
#[derive(Clone, Debug)]
pub struct MapperOutput {
    pub reconstruction: Reconstruction,
    pub summary: SfmSummary,
    pub verified_pairs: Vec<VerifiedPair>,
    pub initial_pair: Option<InitialPairReport>,
    /// The reprojection error of every observation before and after the final bundle adjustment, px.
    pub errors_before_final_ba_px: Vec<f64>,
    pub errors_after_final_ba_px: Vec<f64>,
}

/// Forwards a model's registrations as counts over all models.
struct Offset<'a> {
    progress: &'a dyn Progress,
    offset: usize,
}

impl Progress for Offset<'_> {
    fn advance_to(&self, done: u64) {
        self.progress.advance_to(done + self.offset as u64);
    }
    fn stop_requested(&self) -> bool {
        self.progress.stop_requested()
    }
}

/// The mapper (incremental or global, [`MapperOptions::kind`]), with validated options.
#[derive(Clone, Debug)]
pub struct Mapper {
    options: MapperOptions,
}

impl Mapper {
    pub fn new(options: MapperOptions) -> Result<Self, SfmError> {
        options.validate()?;
        Ok(Self { options })
    }

    pub fn options(&self) -> &MapperOptions {
        &self.options
    }

    /// Reconstructs every model it can: [`Mapper::run`] on `input`, then again on the images left
    /// unregistered (and the pairs among them), until fewer than two images remain, a run registers nothing,
    /// or `max_models` models were built. Images that fall apart in disconnected groups give one model
    /// each; the largest comes first.
    pub fn run_models(
        &self,
        input: &MatchGraph,
        max_models: usize,
    ) -> Result<Vec<MapperOutput>, SfmError> {
        self.run_models_reporting(input, max_models, &NoProgress)
    }

    /// [`Mapper::run_models`], reporting [`Stage::Mapping`] with one unit per registered image.
    pub fn run_models_reporting(
        &self,
        input: &MatchGraph,
        max_models: usize,
        progress: &dyn Progress,
    ) -> Result<Vec<MapperOutput>, SfmError> {
        progress.begin(Stage::Mapping, input.images.len() as u64);
        let mut models: Vec<MapperOutput> = Vec::new();
        let mut remaining = input.clone();
        while models.len() < max_models && remaining.images.len() >= 2 {
            let offset = input.images.len() - remaining.images.len();
            let out = self.run_reporting(&remaining, &Offset { progress, offset })?;
            if out.reconstruction.num_reg_images() < 2 {
                if models.is_empty() {
                    models.push(out);
                }
                break;
            }
            let registered: BTreeSet<ImageId> = out
                .reconstruction
                .registered_images()
                .map(|i| i.id())
                .collect();
            remaining.images.retain(|i| !registered.contains(&i.id));
            remaining
                .pairs
                .retain(|p| !registered.contains(&p.image_a) && !registered.contains(&p.image_b));
            info!(
                model = models.len(),
                registered = registered.len(),
                left = remaining.images.len(),
                "model done"
            );
            models.push(out);
        }
        // A model found later can be larger than an earlier one when the first initial pair sat in a small group.
        models.sort_by_key(|m| std::cmp::Reverse(m.reconstruction.num_reg_images()));
        progress.end();
        Ok(models)
    }

    /// Reconstructs what it can from `input`. Errors only on invalid input (unknown images, keypoints out of
    /// range) or an internal inconsistency; pairs and images that cannot be used are reported in the summary.
    pub fn run(&self, input: &MatchGraph) -> Result<MapperOutput, SfmError> {
        self.run_reporting(input, &NoProgress)
    }

    /// [`Mapper::run`], calling `progress.advance_to(n)` whenever `n` images are registered.
    pub fn run_reporting(
        &self,
        input: &MatchGraph,
        progress: &dyn Progress,
    ) -> Result<MapperOutput, SfmError> {
        input.validate()?;
        let opts = &self.options;
        let mut seconds = PhaseSeconds::default();
        let mut clock = Lap::start();
        let lookup = Lookup::new(input);
        let mut verified = verify_pairs(input, &lookup, opts)?;
        let tracks = build_tracks(&verified);

        let mut rec = Reconstruction::new();
        for camera in &input.cameras {
            rec.add_camera(camera.clone())?;
        }
        for image in &input.images {
            rec.add_image(Image::new(
                image.id,
                image.name.clone(),
                image.camera_id,
                Rigid3::identity(),
                image.keypoints.iter().copied(),
            ))?;
            rec.deregister_image(image.id)?;
        }
        let colors: HashMap<ImageId, &[[u8; 3]]> = input
            .images
            .iter()
            .map(|i| (i.id, i.colors.as_slice()))
            .collect();
        let mut builder = ModelBuilder {
            opts,
            rec,
            tracks,
            colors,
            gauge: None,
            num_local_ba: 0,
            num_global_ba: 0,
        };
        let mut summary = SfmSummary {
            mapper: opts.kind,
            num_images: input.images.len(),
            num_tracks: builder.tracks.len(),
            num_track_conflicts: builder.tracks.num_conflicts,
            ..Default::default()
        };
        seconds.verification = clock.lap();

        let (initial_report, failures) = match opts.kind {
            MapperKind::Incremental => crate::incremental::build(
                &mut builder,
                &mut verified,
                input,
                &lookup,
                &mut summary,
                &mut seconds,
                &mut clock,
                progress,
            )?,
            MapperKind::Global => (
                None,
                crate::global::build(
                    &mut builder,
                    &mut verified,
                    &lookup,
                    &mut summary,
                    &mut seconds,
                    &mut clock,
                    progress,
                )?,
            ),
        };
        summary.pairs = pair_reports(&verified, &lookup);

        // ---- final global bundle adjustment, filtering and retriangulation ----
        let errors_before = builder.observation_errors();
        summary.mean_reprojection_error_before_final_ba_px = mean(&errors_before);
        // Both mappers end at the tight tolerance. The global mapper's model has not been through the
        // incremental mapper's many adjustments: its rounds run at the incremental phase's looser
        // tolerance, then one adjustment takes it to the tight one (on the 1000-image street, stopping
        // at the loose one costs AUC@1 62.4 against 66.7; all rounds tight costs templeRing 1.9 s of
        // mapping instead of 1.2, for the same AUC; BENCHMARKS.md).
        summary.final_ba = match opts.kind {
            MapperKind::Incremental => builder.final_rounds(opts.final_ba_function_tolerance)?,
            MapperKind::Global => {
                builder.final_rounds(opts.global_ba_function_tolerance)?;
                let ba = builder.global_ba(opts.final_ba_function_tolerance)?;
                builder.filter(None)?;
                ba
            }
        };
        seconds.final_ba = clock.lap();
        let errors_after = builder.observation_errors();
        summary.mean_reprojection_error_after_final_ba_px = mean(&errors_after);
        builder.rec.update_reprojection_errors();

        let stats = cairn_scene::ModelStats::of(&builder.rec);
        summary.num_registered_images = builder.rec.num_reg_images();
        summary.num_points = stats.points;
        summary.num_observations = stats.observations;
        summary.mean_track_length = stats.mean_track_length;
        summary.num_local_ba = builder.num_local_ba;
        summary.num_global_ba = builder.num_global_ba;
        summary.seconds = seconds;
        summary.unregistered_images = input
            .images
            .iter()
            .filter(|i| {
                builder
                    .rec
                    .image(i.id)
                    .is_some_and(|im| !im.is_registered())
            })
            .map(|i| ImageFailure {
                image: i.name.clone(),
                reason: failures
                    .get(&i.id)
                    .cloned()
                    .unwrap_or_else(|| "not registered".into()),
            })
            .collect();
        info!(
            registered = summary.num_registered_images,
            images = summary.num_images,
            points = summary.num_points,
            observations = summary.num_observations,
            error_before_px = summary
                .mean_reprojection_error_before_final_ba_px
                .unwrap_or(f64::NAN),
            error_after_px = summary
                .mean_reprojection_error_after_final_ba_px
                .unwrap_or(f64::NAN),
            "mapping done"
        );
        Ok(MapperOutput {
            reconstruction: builder.rec,
            summary,
            verified_pairs: verified,
            initial_pair: initial_report,
            errors_before_final_ba_px: errors_before,
            errors_after_final_ba_px: errors_after,
        })
    }
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Seconds between laps of a wall clock, for the report's phases.
pub(crate) struct Lap(Instant);

impl Lap {
    pub(crate) fn start() -> Self {
        Self(Instant::now())
    }

    /// Seconds since the last lap (or the start).
    pub(crate) fn lap(&mut self) -> f64 {
        let now = Instant::now();
        let s = (now - self.0).as_secs_f64();
        self.0 = now;
        s
    }
}
