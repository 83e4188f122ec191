//! The incremental mapper: verification of every pair, tracks, the initial pair, registration of one image
//! after another by PnP, triangulation, local and global bundle adjustment, filtering, retriangulation.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Instant;

use cairn_core::{Camera, CameraId, ImageId, NoProgress, Point3DId, Progress, Rigid3, Stage};
use cairn_geometry::{
    AbsolutePoseEstimator, PoseRefineOptions, Ransac, RansacOptions, TwoViewConfiguration,
    refine_pose, triangulate_dlt, triangulate_nonlinear, triangulation_angle_rad,
};
use cairn_optim::{IntrinsicsGroups, Loss, SolverOptions};

use crate::ba::{Adjustment, adjust};
use cairn_scene::{Image, Reconstruction, TrackElement};
use nalgebra::{Matrix3x4, Vector2, Vector3};
use rayon::prelude::*;
use tracing::{debug, info, warn};

use crate::input::{MatchGraph, Node, Tracks};
use crate::summary::{
    BaReport, ImageFailure, InitialPairAttempt, PairReport, PhaseSeconds, SfmSummary,
};
use crate::verification::{PairGeometry, PairKeypoints, pair_pose, verify_pair};
use crate::{MapperOptions, SfmError};

/// The geometric verification of one input pair.
#[derive(Clone, Debug, PartialEq)]
pub struct VerifiedPair {
    pub image_a: ImageId,
    pub image_b: ImageId,
    /// The putative matches, as given.
    pub matches: Vec<(u32, u32)>,
    /// One flag per match (all false when not verified).
    pub inlier_mask: Vec<bool>,
    /// `None` when the pair had too few matches to try.
    pub geometry: Option<PairGeometry>,
    /// Whether the inliers entered the tracks.
    pub used: bool,
    pub note: Option<String>,
}

/// The first pair's triangulation, for the report's figure: the same tracks triangulated linearly (DLT)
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

/// The incremental mapper, with validated options.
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
        let mut seconds = PhaseSeconds::default();
        let mut clock = Instant::now();
        // Seconds since the last lap.
        let mut lap = || {
            let now = Instant::now();
            let s = (now - clock).as_secs_f64();
            clock = now;
            s
        };
        let opts = &self.options;
        let names: HashMap<ImageId, String> = input
            .images
            .iter()
            .map(|i| (i.id, i.name.clone()))
            .collect();
        let name = |id: ImageId| names.get(&id).cloned().unwrap_or_else(|| id.to_string());
        let cameras: HashMap<CameraId, &Camera> = input.cameras.iter().map(|c| (c.id, c)).collect();
        let image_camera: HashMap<ImageId, CameraId> =
            input.images.iter().map(|i| (i.id, i.camera_id)).collect();
        let keypoints: HashMap<ImageId, &[Vector2<f64>]> = input
            .images
            .iter()
            .map(|i| (i.id, i.keypoints.as_slice()))
            .collect();

        // ---- geometric verification of the pairs that come with putative matches only ----
        // Pairs are independent and each RANSAC seed derives from the pair's image ids: verifying them in
        // parallel gives the same result as in sequence.
        let kp = |id: ImageId| {
            keypoints
                .get(&id)
                .copied()
                .ok_or(SfmError::UnknownImage(id, id))
        };
        let cameras_of = |a: ImageId, b: ImageId| {
            let cam = |i: ImageId| image_camera.get(&i).and_then(|c| cameras.get(c)).copied();
            cam(a).zip(cam(b)).ok_or(SfmError::UnknownImage(a, b))
        };
        let mut verified: Vec<VerifiedPair> = input
            .pairs
            .par_iter()
            .map(|pair| -> Result<VerifiedPair, SfmError> {
                let n = pair.matches.len();
                let mut vp = VerifiedPair {
                    image_a: pair.image_a,
                    image_b: pair.image_b,
                    matches: pair.matches.clone(),
                    inlier_mask: vec![false; n],
                    geometry: None,
                    used: false,
                    note: None,
                };
                if let Some(g) = &pair.geometry {
                    // Verified before (a database): its matches are the inliers.
                    vp.inlier_mask = vec![true; n];
                    vp.used = !g.is_degenerate() && n >= opts.min_pair_inliers;
                    if !vp.used {
                        vp.note = Some(format!(
                            "{:?} with {n} inliers (< {})",
                            g.configuration, opts.min_pair_inliers
                        ));
                    }
                    vp.geometry = Some(g.clone());
                    return Ok(vp);
                }
                // 8 matches is the least the 8-point F needs; below the inlier minimum nothing can pass.
                let min_matches = opts.min_pair_inliers.max(8);
                if n < min_matches {
                    vp.note = Some(format!("too few matches ({n} < {min_matches})"));
                    return Ok(vp);
                }
                let pair_keypoints = PairKeypoints {
                    image_a: pair.image_a,
                    image_b: pair.image_b,
                    keypoints_a: kp(pair.image_a)?,
                    keypoints_b: kp(pair.image_b)?,
                    matches: &pair.matches,
                };
                let (geometry, mask) = verify_pair(
                    &pair_keypoints,
                    Some(cameras_of(pair.image_a, pair.image_b)?),
                    &opts.two_view,
                    opts.seed,
                )?;
                vp.inlier_mask = mask;
                if geometry.is_degenerate() || geometry.num_inliers() < opts.min_pair_inliers {
                    vp.note = Some(format!(
                        "too few inliers ({} < {})",
                        geometry.num_inliers(),
                        opts.min_pair_inliers
                    ));
                } else {
                    vp.used = true;
                }
                vp.geometry = Some(geometry);
                Ok(vp)
            })
            .collect::<Result<_, _>>()?;
        for vp in &verified {
            match &vp.geometry {
                Some(g) if vp.used => debug!(
                    a = %name(vp.image_a), b = %name(vp.image_b), matches = vp.matches.len(),
                    inliers = g.num_inliers(), configuration = ?g.configuration,
                    tri_angle_deg = g.median_tri_angle_deg.unwrap_or(0.0), "pair used"
                ),
                _ => debug!(
                    a = %name(vp.image_a), b = %name(vp.image_b), matches = vp.matches.len(),
                    note = vp.note.as_deref().unwrap_or(""), "pair not used"
                ),
            }
        }
        let num_used = verified.iter().filter(|vp| vp.used).count();
        info!(
            pairs = verified.len(),
            used = num_used,
            not_used = verified.len() - num_used,
            "image pairs verified"
        );

        // ---- tracks ----
        let mut order: Vec<usize> = (0..verified.len()).filter(|&i| verified[i].used).collect();
        // The best-supported pairs first, so that they win conflicts.
        order.sort_by_key(|&i| {
            std::cmp::Reverse(verified[i].inlier_mask.iter().filter(|b| **b).count())
        });
        let inlier_matches: Vec<Vec<(u32, u32)>> = verified
            .iter()
            .map(|vp| {
                vp.matches
                    .iter()
                    .zip(&vp.inlier_mask)
                    .filter_map(|(m, &ok)| ok.then_some(*m))
                    .collect()
            })
            .collect();
        let tracks = Tracks::build(order.iter().map(|&i| {
            (
                verified[i].image_a,
                verified[i].image_b,
                inlier_matches[i].as_slice(),
            )
        }));
        info!(
            tracks = tracks.len(),
            conflicts = tracks.num_conflicts,
            "tracks built"
        );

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
        let mut state = State {
            opts,
            rec,
            tracks,
            colors,
            gauge: None,
            num_local_ba: 0,
            num_global_ba: 0,
        };
        let empty = state.rec.clone();

        let mut summary = SfmSummary {
            num_images: input.images.len(),
            num_tracks: state.tracks.len(),
            num_track_conflicts: state.tracks.num_conflicts,
            ..Default::default()
        };
        seconds.verification = lap();

        // ---- initial pair: many inliers, not planar, enough triangulation angle; several tried ----
        let qualifies = |g: &PairGeometry| {
            matches!(
                g.configuration,
                TwoViewConfiguration::Calibrated | TwoViewConfiguration::Uncalibrated
            ) && g.cam2_from_cam1.is_some()
                && g.num_inliers() >= opts.init_min_inliers
                && g.median_tri_angle_deg.unwrap_or(0.0) >= opts.init_min_tri_angle_deg
                // Without the models' counts (a database written by COLMAP) the configuration alone
                // says whether H explains the pair.
                && g.inlier_counts.is_none_or(|c| {
                    (c.h as f64) <= opts.init_max_h_inlier_ratio * c.e.max(c.f) as f64
                })
        };
        let support = |vp: &VerifiedPair| vp.geometry.as_ref().map_or(0, |g| g.num_inliers());
        let mut order: Vec<usize> = (0..verified.len()).filter(|&i| verified[i].used).collect();
        order.sort_by(|&a, &b| {
            support(&verified[b])
                .cmp(&support(&verified[a]))
                .then(a.cmp(&b))
        });
        // The qualifying candidates (at most `init_num_candidates`) are reconstructed, and the one whose
        // two-view model keeps the most points after bundle adjustment and filtering is kept. A two-view
        // model's points are about its pair's inliers (give or take what the tracks add and the filter
        // drops), and candidates come in order of inliers: the search stops at the first candidate with
        // no more inliers than the best model has points.
        // (attempt index, its model and gauge, its report)
        type Kept = (
            usize,
            Reconstruction,
            Option<(ImageId, ImageId)>,
            InitialPairReport,
        );
        let mut best: Option<Kept> = None;
        let mut num_candidates = 0;
        for i in order {
            if num_candidates == opts.init_num_candidates {
                break;
            }
            let best_points = best
                .as_ref()
                .map_or(0, |b| summary.initial_pair_attempts[b.0].num_points);
            if best.is_some() && support(&verified[i]) <= best_points {
                break;
            }
            // A pair verified without trusted intrinsics (F) gets its pose from the mapper's cameras here,
            // only as far down the list as needed.
            let (a, b) = (verified[i].image_a, verified[i].image_b);
            if let Some(g) = verified[i].geometry.as_mut()
                && (g.cam2_from_cam1.is_none() || g.median_tri_angle_deg.is_none())
            {
                let (cam_a, cam_b) = cameras_of(a, b)?;
                if let Some((pose, angle)) = pair_pose(g, kp(a)?, kp(b)?, cam_a, cam_b) {
                    g.cam2_from_cam1 = Some(pose);
                    g.median_tri_angle_deg = Some(angle);
                }
            }
            let vp = &verified[i];
            let Some(g) = vp.geometry.as_ref().filter(|g| qualifies(g)) else {
                continue;
            };
            num_candidates += 1;
            let Some(cam2_from_cam1) = g.cam2_from_cam1 else {
                continue;
            };
            state.rec = empty.clone();
            let (report, num_points) = state.init_pair(vp.image_a, vp.image_b, cam2_from_cam1)?;
            let enough = num_points >= opts.init_min_points;
            info!(a = %name(vp.image_a), b = %name(vp.image_b), points = num_points, enough, "initial pair tried");
            summary.initial_pair_attempts.push(InitialPairAttempt {
                image_a: name(vp.image_a),
                image_b: name(vp.image_b),
                num_inliers: g.num_inliers(),
                median_tri_angle_deg: g.median_tri_angle_deg,
                accepted: false,
                num_points,
                reason: (!enough).then(|| {
                    format!(
                        "only {num_points} points after bundle adjustment (< {})",
                        opts.init_min_points
                    )
                }),
            });
            if enough && num_points > best_points {
                let k = summary.initial_pair_attempts.len() - 1;
                best = Some((k, std::mem::take(&mut state.rec), state.gauge, report));
            }
        }
        let mut initial_report = None;
        if let Some((k, rec, gauge, report)) = best {
            let kept_points = summary.initial_pair_attempts[k].num_points;
            for (j, a) in summary.initial_pair_attempts.iter_mut().enumerate() {
                if j == k {
                    a.accepted = true;
                } else if a.reason.is_none() {
                    a.reason = Some(format!(
                        "{} points, fewer than the kept pair's {kept_points}",
                        a.num_points
                    ));
                }
            }
            let kept = &summary.initial_pair_attempts[k];
            summary.initial_pair = Some([kept.image_a.clone(), kept.image_b.clone()]);
            summary.registered_images = vec![kept.image_a.clone(), kept.image_b.clone()];
            state.rec = rec;
            state.gauge = gauge;
            initial_report = Some(report);
            progress.advance_to(2);
        }
        seconds.initial_pair = lap();
        for vp in &verified {
            let g = vp.geometry.as_ref();
            summary.pairs.push(PairReport {
                image_a: name(vp.image_a),
                image_b: name(vp.image_b),
                num_matches: vp.matches.len(),
                num_inliers: g.map_or(0, |g| g.num_inliers()),
                configuration: match g {
                    Some(g) => format!("{:?}", g.configuration),
                    None => "NotVerified".into(),
                },
                num_inliers_e: g.and_then(|g| g.inlier_counts).map_or(0, |c| c.e),
                num_inliers_f: g.and_then(|g| g.inlier_counts).map_or(0, |c| c.f),
                num_inliers_h: g.and_then(|g| g.inlier_counts).map_or(0, |c| c.h),
                median_tri_angle_deg: g.and_then(|g| g.median_tri_angle_deg),
                used: vp.used,
                note: vp.note.clone(),
            });
        }

        let mut failures: BTreeMap<ImageId, String> = BTreeMap::new();
        if initial_report.is_none() {
            state.rec = empty.clone();
            warn!("no initial pair: nothing registered");
            let reason = if num_candidates == 0 {
                "no pair qualifies as initial pair (inliers, homography ratio, triangulation angle)"
            } else {
                "no initial pair kept enough points"
            };
            for image in &input.images {
                failures.insert(image.id, reason.to_string());
            }
        } else {
            // ---- registration of one image after another ----
            let mut attempts: HashMap<ImageId, (usize, usize)> = HashMap::new();
            let mut last_global = state.rec.num_reg_images();
            loop {
                if progress.stop_requested() {
                    return Err(SfmError::Interrupted);
                }
                let counts = state.count_2d3d();
                // The image whose correspondences cover its frame best (COLMAP's visibility pyramid):
                // many points bunched in a corner constrain a pose less than fewer spread out.
                let next = counts
                    .iter()
                    .filter(|(id, n, _)| {
                        *n >= opts.min_num_2d3d
                            && attempts.get(id).is_none_or(|&(k, last)| {
                                k < opts.max_registration_attempts && *n > last
                            })
                    })
                    .max_by(|a, b| a.2.cmp(&b.2).then(a.1.cmp(&b.1)).then(b.0.cmp(&a.0)))
                    .map(|&(id, n, _)| (id, n));
                let Some((image, n)) = next else {
                    for (id, n, _) in counts {
                        failures.entry(id).or_insert_with(|| {
                            format!(
                                "sees only {n} triangulated points (at least {} needed)",
                                opts.min_num_2d3d
                            )
                        });
                    }
                    break;
                };
                match state.register(image)? {
                    Ok(num_inliers) => {
                        failures.remove(&image);
                        let new_points = state.triangulate_image(image)?;
                        seconds.registration += lap();
                        state.local_ba(image)?;
                        seconds.local_ba += lap();
                        summary.registered_images.push(name(image));
                        info!(
                            image = %name(image), correspondences = n, inliers = num_inliers,
                            new_points, points = state.rec.num_points3d(),
                            registered = state.rec.num_reg_images(), "image registered"
                        );
                        let reg = state.rec.num_reg_images();
                        progress.advance_to(reg as u64);
                        if reg as f64 >= last_global as f64 * opts.global_ba_growth_ratio {
                            state.global_round()?;
                            last_global = reg;
                            seconds.global_ba += lap();
                        }
                    }
                    Err(reason) => {
                        seconds.registration += lap();
                        warn!(image = %name(image), %reason, "registration failed");
                        let e = attempts.entry(image).or_insert((0, 0));
                        e.0 += 1;
                        e.1 = n;
                        failures.insert(image, reason);
                    }
                }
            }
        }

        seconds.registration += lap();
        // ---- final global bundle adjustment, filtering and retriangulation ----
        let errors_before = state.observation_errors();
        summary.mean_reprojection_error_before_final_ba_px = mean(&errors_before);
        if state.rec.num_reg_images() >= 2 {
            let mut last_changed = usize::MAX;
            for round in 0..opts.final_ba_rounds {
                let (created, continued) = state.retriangulate()?;
                let ba = state.global_ba(opts.final_ba_function_tolerance)?;
                let removed = state.filter(None)?;
                info!(
                    round,
                    created,
                    continued,
                    removed,
                    points = state.rec.num_points3d(),
                    "global bundle adjustment"
                );
                summary.final_ba = ba;
                let changed = created + continued + removed;
                let observations = cairn_scene::ModelStats::of(&state.rec).observations;
                if (changed as f64) < opts.final_ba_min_change * observations as f64
                    || changed >= last_changed
                {
                    break;
                }
                last_changed = changed;
            }
        }
        seconds.final_ba = lap();
        let errors_after = state.observation_errors();
        summary.mean_reprojection_error_after_final_ba_px = mean(&errors_after);
        state.rec.update_reprojection_errors();

        let stats = cairn_scene::ModelStats::of(&state.rec);
        summary.num_registered_images = state.rec.num_reg_images();
        summary.num_points = stats.points;
        summary.num_observations = stats.observations;
        summary.mean_track_length = stats.mean_track_length;
        summary.num_local_ba = state.num_local_ba;
        summary.num_global_ba = state.num_global_ba;
        summary.seconds = seconds;
        summary.unregistered_images = input
            .images
            .iter()
            .filter(|i| state.rec.image(i.id).is_some_and(|im| !im.is_registered()))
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
            reconstruction: state.rec,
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

/// The mapper's working state.
struct State<'a> {
    opts: &'a MapperOptions,
    rec: Reconstruction,
    tracks: Tracks,
    colors: HashMap<ImageId, &'a [[u8; 3]]>,
    /// The initial pair: the first image's pose and one translation coordinate of the second fix the
    /// similarity that images alone cannot determine.
    gauge: Option<(ImageId, ImageId)>,
    num_local_ba: usize,
    num_global_ba: usize,
}

/// Cells of a 2^l × 2^l grid over the image at levels l = 1 … 6 that hold a 2-D-3-D correspondence;
/// a cell counts 2^l the first time it is hit, so fine levels reward spread (Schönberger and Frahm 2016).
struct VisibilityPyramid {
    /// One bit per cell, the levels one after another (4 + 16 + … + 4096 cells).
    occupied: [u64; VISIBILITY_WORDS],
    score: u64,
}

const VISIBILITY_LEVELS: u32 = 6;
const VISIBILITY_WORDS: usize = (((4usize << (2 * VISIBILITY_LEVELS)) - 4) / 3).div_ceil(64);

impl Default for VisibilityPyramid {
    fn default() -> Self {
        Self {
            occupied: [0; VISIBILITY_WORDS],
            score: 0,
        }
    }
}

impl VisibilityPyramid {
    /// Adds a point at normalised image coordinates (0 to 1).
    fn add(&mut self, u: f64, v: f64) {
        let mut first_cell = 0usize;
        for level in 1..=VISIBILITY_LEVELS {
            let side = 1usize << level;
            let cx = ((u.clamp(0.0, 1.0) * side as f64) as usize).min(side - 1);
            let cy = ((v.clamp(0.0, 1.0) * side as f64) as usize).min(side - 1);
            let bit = first_cell + cy * side + cx;
            let (word, mask) = (bit / 64, 1u64 << (bit % 64));
            if self.occupied[word] & mask == 0 {
                self.occupied[word] |= mask;
                self.score += side as u64;
            }
            first_cell += side * side;
        }
    }
}

/// One view of a point: pose matrix, normalised coordinates, camera centre.
struct View {
    node: Node,
    pose: Matrix3x4<f64>,
    xn: Vector2<f64>,
    center: Vector3<f64>,
}

impl State<'_> {
    fn camera(&self, image: ImageId) -> Option<&Camera> {
        let im = self.rec.image(image)?;
        self.rec.camera(im.camera_id())
    }

    fn is_registered(&self, image: ImageId) -> bool {
        self.rec.image(image).is_some_and(|i| i.is_registered())
    }

    fn point_of_node(&self, node: Node) -> Option<Point3DId> {
        self.rec.image(node.0)?.point2d(node.1)?.point3d_id
    }

    fn point_of_track(&self, t: usize) -> Option<Point3DId> {
        self.tracks.tracks[t]
            .iter()
            .find_map(|&n| self.point_of_node(n))
    }

    /// The reprojection error (px) of `xyz` in keypoint `node`, `None` when behind the camera or unprojectable.
    fn error_px(&self, node: Node, xyz: &Vector3<f64>) -> Option<f64> {
        let image = self.rec.image(node.0)?;
        let camera = self.rec.camera(image.camera_id())?;
        let in_cam = image.cam_from_world.apply(xyz);
        if in_cam.z <= f64::EPSILON {
            return None;
        }
        let px = camera.img_from_cam(&in_cam)?;
        Some((px - image.point2d(node.1)?.xy).norm())
    }

    fn view(&self, node: Node) -> Option<View> {
        let image = self.rec.image(node.0)?;
        let camera = self.rec.camera(image.camera_id())?;
        let xn = camera.cam_from_img(&image.point2d(node.1)?.xy)?;
        Some(View {
            node,
            pose: image.cam_from_world.matrix(),
            xn,
            center: image.cam_from_world.center(),
        })
    }

    fn color(&self, node: Node) -> [u8; 3] {
        self.colors
            .get(&node.0)
            .and_then(|c| c.get(node.1 as usize))
            .copied()
            .unwrap_or([128, 128, 128])
    }

    /// Triangulates from `views`: DLT, then the non-linear refinement (kept only when it succeeds). Returns
    /// `(linear, refined)`.
    fn triangulate(views: &[View]) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let poses: Vec<Matrix3x4<f64>> = views.iter().map(|v| v.pose).collect();
        let xs: Vec<Vector2<f64>> = views.iter().map(|v| v.xn).collect();
        let linear = triangulate_dlt(&poses, &xs)?;
        let refined = triangulate_nonlinear(&poses, &xs, &linear, 10).unwrap_or(linear);
        Some((linear, refined))
    }

    fn max_angle_deg(centers: &[Vector3<f64>], xyz: &Vector3<f64>) -> f64 {
        let mut best: f64 = 0.0;
        for (i, a) in centers.iter().enumerate() {
            for b in &centers[i + 1..] {
                best = best.max(triangulation_angle_rad(a, b, xyz));
            }
        }
        best.to_degrees()
    }

    /// Triangulates `views` and keeps the ones within the error threshold and in front; re-triangulates
    /// once without the rejected ones. `None` when fewer than two views survive or the angle is too small.
    fn triangulate_checked(&self, mut views: Vec<View>) -> Option<(Vector3<f64>, Vec<View>)> {
        let max_err = self.opts.tri_max_reproj_error_px;
        for _ in 0..2 {
            if views.len() < 2 {
                return None;
            }
            let (_, xyz) = Self::triangulate(&views)?;
            let before = views.len();
            views.retain(|v| self.error_px(v.node, &xyz).is_some_and(|e| e <= max_err));
            if views.len() == before {
                let centers: Vec<Vector3<f64>> = views.iter().map(|v| v.center).collect();
                return (Self::max_angle_deg(&centers, &xyz) >= self.opts.tri_min_angle_deg)
                    .then_some((xyz, views));
            }
        }
        None
    }

    /// Adds the point of track `t` from its registered keypoints; whether it did.
    fn add_track_point(&mut self, t: usize) -> Result<bool, SfmError> {
        let views: Vec<View> = self.tracks.tracks[t]
            .iter()
            .filter(|n| self.is_registered(n.0) && self.point_of_node(**n).is_none())
            .filter_map(|&n| self.view(n))
            .collect();
        let Some((xyz, views)) = self.triangulate_checked(views) else {
            return Ok(false);
        };
        let color = self.color(views[0].node);
        let track: Vec<TrackElement> = views
            .iter()
            .map(|v| TrackElement::new(v.node.0, v.node.1))
            .collect();
        self.rec.add_point3d(xyz, color, track)?;
        Ok(true)
    }

    /// Adds the free registered keypoints of track `t` that its point reprojects into within the threshold.
    fn continue_track(&mut self, t: usize, point: Point3DId) -> Result<usize, SfmError> {
        let Some(xyz) = self.rec.point3d(point).map(|p| p.xyz) else {
            return Ok(0);
        };
        let nodes: Vec<Node> = self.tracks.tracks[t]
            .iter()
            .copied()
            .filter(|&n| self.is_registered(n.0) && self.point_of_node(n).is_none())
            .filter(|&n| {
                self.error_px(n, &xyz)
                    .is_some_and(|e| e <= self.opts.tri_max_reproj_error_px)
            })
            .collect();
        for &n in &nodes {
            self.rec
                .add_observation(point, TrackElement::new(n.0, n.1))?;
        }
        Ok(nodes.len())
    }

    /// Sets up the initial pair `a` (at the origin) and `b` (unit baseline), triangulates the tracks they
    /// share, adjusts and filters. Returns the figure's data and the number of points kept.
    fn init_pair(
        &mut self,
        a: ImageId,
        b: ImageId,
        cam2_from_cam1: Rigid3,
    ) -> Result<(InitialPairReport, usize), SfmError> {
        self.rec.set_pose(a, Rigid3::identity());
        self.rec.set_pose(b, cam2_from_cam1);
        self.rec.register_image(a)?;
        self.rec.register_image(b)?;
        self.gauge = Some((a, b));
        let mut report = InitialPairReport {
            image_a: a,
            image_b: b,
            cam_from_world_a: Rigid3::identity(),
            cam_from_world_b: cam2_from_cam1,
            points_linear: Vec::new(),
            points_nonlinear: Vec::new(),
        };
        for t in 0..self.tracks.len() {
            let track = &self.tracks.tracks[t];
            let (Some(&na), Some(&nb)) = (
                track.iter().find(|n| n.0 == a),
                track.iter().find(|n| n.0 == b),
            ) else {
                continue;
            };
            let (Some(va), Some(vb)) = (self.view(na), self.view(nb)) else {
                continue;
            };
            let views = [va, vb];
            let Some((linear, refined)) = Self::triangulate(&views) else {
                continue;
            };
            let ok = views.iter().all(|v| {
                self.error_px(v.node, &refined)
                    .is_some_and(|e| e <= self.opts.tri_max_reproj_error_px)
            }) && Self::max_angle_deg(&[views[0].center, views[1].center], &refined)
                >= self.opts.tri_min_angle_deg;
            if !ok {
                continue;
            }
            report.points_linear.push(linear);
            report.points_nonlinear.push(refined);
            let color = self.color(na);
            self.rec.add_point3d(
                refined,
                color,
                vec![TrackElement::new(na.0, na.1), TrackElement::new(nb.0, nb.1)],
            )?;
        }
        debug!(
            points = self.rec.num_points3d(),
            "initial pair triangulated"
        );
        // Tight: everything that follows grows from these two views.
        self.global_ba(self.opts.final_ba_function_tolerance)?;
        self.filter(None)?;
        Ok((report, self.rec.num_points3d()))
    }

    /// For every unregistered image, how many of its keypoints belong to a track with a point.
    fn count_2d3d(&self) -> Vec<(ImageId, usize, u64)> {
        // Which tracks have a point, from the points' observations: one pass over the model instead of a
        // search through the track of every keypoint of every unregistered image.
        let mut has_point = vec![false; self.tracks.len()];
        for (_, point) in self.rec.points3d() {
            if let Some(&t) = point
                .track()
                .iter()
                .find_map(|el| self.tracks.track_of.get(&(el.image_id, el.point2d_idx)))
            {
                has_point[t] = true;
            }
        }
        self.rec
            .images()
            .filter(|i| !i.is_registered())
            .map(|i| {
                let (w, h) = self.rec.camera(i.camera_id()).map_or((1.0, 1.0), |c| {
                    (c.width.max(1) as f64, c.height.max(1) as f64)
                });
                let mut pyramid = VisibilityPyramid::default();
                let mut n = 0;
                for (k, p) in i.points2d().iter().enumerate() {
                    let seen = self
                        .tracks
                        .track_of
                        .get(&(i.id(), k as u32))
                        .is_some_and(|&t| has_point[t]);
                    if seen {
                        n += 1;
                        pyramid.add(p.xy.x / w, p.xy.y / h);
                    }
                }
                (i.id(), n, pyramid.score)
            })
            .collect()
    }

    /// Registers `image` by PnP RANSAC and refinement on its 2-D-3-D correspondences, and adds the inlier
    /// observations. `Ok(Err(reason))` when it cannot be registered.
    fn register(&mut self, image: ImageId) -> Result<Result<usize, String>, SfmError> {
        let Some(camera) = self.camera(image).cloned() else {
            return Ok(Err("no camera".into()));
        };
        let Some(num_kp) = self.rec.image(image).map(|i| i.points2d().len()) else {
            return Ok(Err("unknown image".into()));
        };
        let mut xn = Vec::new();
        let mut xyz = Vec::new();
        let mut corr: Vec<(u32, Point3DId)> = Vec::new();
        for k in 0..num_kp as u32 {
            let Some(&t) = self.tracks.track_of.get(&(image, k)) else {
                continue;
            };
            let Some(p) = self.point_of_track(t) else {
                continue;
            };
            let (Some(v), Some(point)) = (self.view((image, k)), self.rec.point3d(p)) else {
                continue;
            };
            xn.push(v.xn);
            xyz.push(point.xyz);
            corr.push((k, p));
        }
        if corr.len() < self.opts.min_num_2d3d {
            return Ok(Err(format!(
                "only {} 2-D-3-D correspondences (at least {} needed)",
                corr.len(),
                self.opts.min_num_2d3d
            )));
        }
        let focal_px = camera.mean_focal_px();
        let mut ransac = Ransac::msac(RansacOptions {
            max_error_px: self.opts.abs_pose_max_error_px,
            seed: self.opts.seed.wrapping_add(7919 * image.0 as u64 + 1),
            ..RansacOptions::default()
        })?;
        let estimator = AbsolutePoseEstimator::new(&xn, &xyz, focal_px);
        let report = ransac.estimate(&estimator);
        let Some(pose) = report.model else {
            return Ok(Err(format!(
                "PnP RANSAC found no pose from {} correspondences",
                corr.len()
            )));
        };
        let inliers = report.inlier_indices();
        let refined = refine_pose(
            &xn,
            &xyz,
            Some(&inliers),
            &pose,
            focal_px,
            &PoseRefineOptions::default(),
        )
        .map_or(pose, |r| r.cam_from_world);
        let max_sq = self.opts.abs_pose_max_error_px.powi(2);
        let inliers: Vec<usize> = (0..xn.len())
            .filter(|&i| {
                cairn_geometry::reprojection_error_sq(&refined, &xyz[i], &xn[i], focal_px) <= max_sq
            })
            .collect();
        let ratio = inliers.len() as f64 / corr.len() as f64;
        if inliers.len() < self.opts.abs_pose_min_inliers
            || ratio < self.opts.abs_pose_min_inlier_ratio
        {
            return Ok(Err(format!(
                "PnP: {} inliers of {} correspondences (at least {} and {:.0} % needed)",
                inliers.len(),
                corr.len(),
                self.opts.abs_pose_min_inliers,
                100.0 * self.opts.abs_pose_min_inlier_ratio
            )));
        }
        self.rec.set_pose(image, refined);
        self.rec.register_image(image)?;
        for &i in &inliers {
            let (k, p) = corr[i];
            self.rec.add_observation(p, TrackElement::new(image, k))?;
        }
        Ok(Ok(inliers.len()))
    }

    /// Triangulates the tracks of `image`'s keypoints that have no point yet.
    fn triangulate_image(&mut self, image: ImageId) -> Result<usize, SfmError> {
        let Some(num_kp) = self.rec.image(image).map(|i| i.points2d().len()) else {
            return Ok(0);
        };
        let mut created = 0;
        for k in 0..num_kp as u32 {
            let Some(&t) = self.tracks.track_of.get(&(image, k)) else {
                continue;
            };
            if self.point_of_track(t).is_none() && self.add_track_point(t)? {
                created += 1;
            }
        }
        Ok(created)
    }

    /// Retriangulation over all tracks: new points where a track has none, and tracks continued into
    /// registered images whose keypoint the point reprojects into. Returns `(created, continued)`.
    fn retriangulate(&mut self) -> Result<(usize, usize), SfmError> {
        let (mut created, mut continued) = (0, 0);
        for t in 0..self.tracks.len() {
            match self.point_of_track(t) {
                Some(p) => continued += self.continue_track(t, p)?,
                None => created += usize::from(self.add_track_point(t)?),
            }
        }
        Ok((created, continued))
    }

    /// Bundle adjustment of `points` with the poses of `free` images refined and every other pose that
    /// sees them held constant; the intrinsics groups `refine` refined, the others held.
    fn bundle_adjust(
        &mut self,
        free: &BTreeSet<ImageId>,
        points: &[Point3DId],
        (max_iterations, function_tolerance): (usize, f64),
        fix_scale: bool,
        refine: IntrinsicsGroups,
    ) -> Result<Option<BaReport>, SfmError> {
        let loss = if self.opts.ba_loss_scale_px > 0.0 {
            Loss::Cauchy {
                scale_px: self.opts.ba_loss_scale_px,
            }
        } else {
            Loss::Trivial
        };
        let adjustment = Adjustment {
            free,
            points,
            gauge: self.gauge,
            fix_scale,
            refine,
            solver: SolverOptions {
                max_iterations,
                function_tolerance,
                loss,
                ..SolverOptions::default()
            },
        };
        adjust(&mut self.rec, &adjustment)
    }

    fn all_points(&self) -> Vec<Point3DId> {
        self.rec.points3d().map(|(id, _)| id).collect()
    }

    /// Global bundle adjustment to `function_tolerance`.
    fn global_ba(&mut self, function_tolerance: f64) -> Result<Option<BaReport>, SfmError> {
        let free: BTreeSet<ImageId> = self.rec.registered_images().map(|i| i.id()).collect();
        let points = self.all_points();
        self.num_global_ba += 1;
        // Two views cannot tell focal length from depth: intrinsics wait for a third image.
        let refine = if free.len() >= 3 {
            self.opts.refine_intrinsics
        } else {
            IntrinsicsGroups::NONE
        };
        self.bundle_adjust(
            &free,
            &points,
            (self.opts.global_ba_max_iterations, function_tolerance),
            true,
            refine,
        )
    }

    /// Global adjustment during the incremental phase: adjust, filter, retriangulate.
    fn global_round(&mut self) -> Result<(), SfmError> {
        self.global_ba(self.opts.global_ba_function_tolerance)?;
        self.filter(None)?;
        self.retriangulate()?;
        Ok(())
    }

    /// Local bundle adjustment around `image`: it and its best-connected registered neighbours are refined
    /// with the points they see; cameras outside that set hold the gauge.
    fn local_ba(&mut self, image: ImageId) -> Result<(), SfmError> {
        let mut shared: BTreeMap<ImageId, usize> = BTreeMap::new();
        let Some(im) = self.rec.image(image) else {
            return Ok(());
        };
        for p2d in im.points2d() {
            let Some(point) = p2d.point3d_id.and_then(|p| self.rec.point3d(p)) else {
                continue;
            };
            for el in point.track() {
                if el.image_id != image {
                    *shared.entry(el.image_id).or_default() += 1;
                }
            }
        }
        let mut neighbours: Vec<(ImageId, usize)> = shared.into_iter().collect();
        neighbours.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut free: BTreeSet<ImageId> = neighbours
            .iter()
            .take(self.opts.local_ba_num_images)
            .map(|n| n.0)
            .collect();
        free.insert(image);
        let mut points = BTreeSet::new();
        for &id in &free {
            if let Some(im) = self.rec.image(id) {
                points.extend(im.points2d().iter().filter_map(|p| p.point3d_id));
            }
        }
        let points: Vec<Point3DId> = points.into_iter().collect();
        let all_free = free.len() == self.rec.num_reg_images();
        self.num_local_ba += 1;
        self.bundle_adjust(
            &free,
            &points,
            (
                self.opts.local_ba_max_iterations,
                self.opts.local_ba_function_tolerance,
            ),
            all_free,
            IntrinsicsGroups::NONE,
        )?;
        self.filter(Some(&points))?;
        Ok(())
    }

    /// Removes observations above the error threshold (or behind their camera) and points whose rays are
    /// too close to parallel. Returns the number of observations removed.
    fn filter(&mut self, points: Option<&[Point3DId]>) -> Result<usize, SfmError> {
        let points = match points {
            Some(p) => p.to_vec(),
            None => self.all_points(),
        };
        let mut removed = 0;
        for pid in points {
            let Some(point) = self.rec.point3d(pid) else {
                continue;
            };
            let xyz = point.xyz;
            let bad: Vec<TrackElement> = point
                .track()
                .iter()
                .copied()
                .filter(|el| {
                    self.error_px((el.image_id, el.point2d_idx), &xyz)
                        .is_none_or(|e| e > self.opts.filter_max_reproj_error_px)
                })
                .collect();
            for el in bad {
                if self.rec.point3d(pid).is_none() {
                    break;
                }
                removed += 1;
                self.rec.remove_observation(el.image_id, el.point2d_idx)?;
            }
            let Some(point) = self.rec.point3d(pid) else {
                continue;
            };
            let centers: Vec<Vector3<f64>> = point
                .track()
                .iter()
                .filter_map(|el| self.rec.image(el.image_id))
                .map(|i| i.cam_from_world.center())
                .collect();
            if Self::max_angle_deg(&centers, &point.xyz) < self.opts.filter_min_tri_angle_deg {
                removed += point.track().len();
                self.rec.delete_point3d(pid)?;
            }
        }
        Ok(removed)
    }

    /// The reprojection error of every observation, px.
    fn observation_errors(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.rec.num_observations());
        for (_, point) in self.rec.points3d() {
            for el in point.track() {
                if let Some(e) = self.error_px((el.image_id, el.point2d_idx), &point.xyz) {
                    out.push(e);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_points_score_higher_than_bunched_ones() {
        let mut spread = VisibilityPyramid::default();
        let mut bunched = VisibilityPyramid::default();
        for i in 0..16 {
            let (a, b) = ((i % 4) as f64 / 4.0 + 0.1, (i / 4) as f64 / 4.0 + 0.1);
            spread.add(a, b);
            bunched.add(0.01 * a, 0.01 * b);
        }
        assert!(
            spread.score > 2 * bunched.score,
            "{} vs {}",
            spread.score,
            bunched.score
        );
        // A repeated point adds nothing; a point at the far corner stays in range.
        let before = spread.score;
        spread.add(0.1, 0.1);
        assert_eq!(spread.score, before);
        spread.add(1.0, 1.0);
        assert!(spread.score > before);
        assert_eq!(VISIBILITY_WORDS, 86);
    }
}
