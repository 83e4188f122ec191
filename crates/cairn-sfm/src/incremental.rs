//! The incremental mapper: the initial pair, then one image after another registered by PnP, its
//! tracks triangulated, local and (as the model grows) global bundle adjustment.

use std::collections::{BTreeMap, HashMap};

use cairn_core::{ImageId, Progress};
use cairn_geometry::TwoViewConfiguration;
use cairn_scene::Reconstruction;
use tracing::{info, warn};

use crate::builder::ModelBuilder;
use crate::mapper::{InitialPairReport, Lap};
use crate::prepare::{Lookup, VerifiedPair};
use crate::summary::{InitialPairAttempt, PhaseSeconds, SfmSummary};
use crate::verification::{PairGeometry, pair_pose};
use crate::{MatchGraph, SfmError};

/// Builds the model image by image into `builder` (whose images are all unregistered). Returns the
/// initial pair's report and why each image left unregistered was not.
#[allow(clippy::too_many_arguments)]
pub(crate) fn build(
    builder: &mut ModelBuilder<'_>,
    verified: &mut [VerifiedPair],
    input: &MatchGraph,
    lookup: &Lookup<'_>,
    summary: &mut SfmSummary,
    seconds: &mut PhaseSeconds,
    clock: &mut Lap,
    progress: &dyn Progress,
) -> Result<(Option<InitialPairReport>, BTreeMap<ImageId, String>), SfmError> {
    let opts = builder.opts;
    let empty = builder.rec.clone();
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
            let (cam_a, cam_b) = lookup.cameras_of(a, b)?;
            if let Some((pose, angle)) =
                pair_pose(g, lookup.keypoints(a)?, lookup.keypoints(b)?, cam_a, cam_b)
            {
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
        builder.rec = empty.clone();
        let (report, num_points) = builder.init_pair(vp.image_a, vp.image_b, cam2_from_cam1)?;
        let enough = num_points >= opts.init_min_points;
        info!(a = %lookup.name(vp.image_a), b = %lookup.name(vp.image_b), points = num_points, enough, "initial pair tried");
        summary.initial_pair_attempts.push(InitialPairAttempt {
            image_a: lookup.name(vp.image_a),
            image_b: lookup.name(vp.image_b),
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
            best = Some((k, std::mem::take(&mut builder.rec), builder.gauge, report));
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
        builder.rec = rec;
        builder.gauge = gauge;
        initial_report = Some(report);
        progress.advance_to(2);
    }
    seconds.initial_pair = clock.lap();

    let mut failures: BTreeMap<ImageId, String> = BTreeMap::new();
    if initial_report.is_none() {
        builder.rec = empty.clone();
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
        let mut last_global = builder.rec.num_reg_images();
        loop {
            if progress.stop_requested() {
                return Err(SfmError::Interrupted);
            }
            let counts = builder.count_2d3d();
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
            match builder.register(image)? {
                Ok(num_inliers) => {
                    failures.remove(&image);
                    let new_points = builder.triangulate_image(image)?;
                    seconds.registration += clock.lap();
                    builder.local_ba(image)?;
                    seconds.local_ba += clock.lap();
                    summary.registered_images.push(lookup.name(image));
                    info!(
                        image = %lookup.name(image), correspondences = n, inliers = num_inliers,
                        new_points, points = builder.rec.num_points3d(),
                        registered = builder.rec.num_reg_images(), "image registered"
                    );
                    let reg = builder.rec.num_reg_images();
                    progress.advance_to(reg as u64);
                    if reg as f64 >= last_global as f64 * opts.global_ba_growth_ratio {
                        builder.global_round()?;
                        last_global = reg;
                        seconds.global_ba += clock.lap();
                    }
                }
                Err(reason) => {
                    seconds.registration += clock.lap();
                    warn!(image = %lookup.name(image), %reason, "registration failed");
                    let e = attempts.entry(image).or_insert((0, 0));
                    e.0 += 1;
                    e.1 = n;
                    failures.insert(image, reason);
                }
            }
        }
    }
    Ok((initial_report, failures))
}
