//! Bundle adjustment of a model: the one problem builder behind the mapper's local and global
//! adjustments, and [`bundle_adjust_model`], a whole model refined as COLMAP's `bundle_adjuster` does.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use cairn_core::{ImageId, Point3DId};
use cairn_optim::{BundleProblem, IntrinsicsGroups, Loss, SolverOptions, solve};
use cairn_scene::Reconstruction;
use tracing::{debug, warn};

use crate::SfmError;
use crate::summary::BaReport;

/// What one adjustment refines.
pub(crate) struct Adjustment<'a> {
    /// Images whose poses are refined; every other registered image that sees `points` is held.
    pub free: &'a BTreeSet<ImageId>,
    pub points: &'a [Point3DId],
    /// The gauge: the first image's pose is held, and with `fix_scale` the second's largest translation
    /// coordinate, which fixes the scale.
    pub gauge: Option<(ImageId, ImageId)>,
    pub fix_scale: bool,
    pub refine: IntrinsicsGroups,
    pub solver: SolverOptions,
}

/// Bundle adjustment of `a.points` and the poses of `a.free` in `rec`; the model is changed only when
/// the solver's result is usable. `None` when nothing observes the points.
pub(crate) fn adjust(
    rec: &mut Reconstruction,
    a: &Adjustment<'_>,
) -> Result<Option<BaReport>, SfmError> {
    let mut problem = BundleProblem::new();
    let mut poses = BTreeMap::new();
    let mut intrinsics = BTreeMap::new();
    let mut point_ids = Vec::with_capacity(a.points.len());
    for &pid in a.points {
        let Some(point) = rec.point3d(pid) else {
            continue;
        };
        let ppid = problem.add_point(point.xyz)?;
        point_ids.push((pid, ppid));
        for el in point.track() {
            let Some(image) = rec.image(el.image_id) else {
                continue;
            };
            let (Some(camera), Some(p2d)) =
                (rec.camera(image.camera_id()), image.point2d(el.point2d_idx))
            else {
                continue;
            };
            if !image.is_registered() {
                continue;
            }
            let pose = match poses.get(&el.image_id) {
                Some(&p) => p,
                None => {
                    let p = problem.add_pose(image.cam_from_world)?;
                    if !a.free.contains(&el.image_id) {
                        problem.set_pose_constant(p, true)?;
                    }
                    poses.insert(el.image_id, p);
                    p
                }
            };
            let intr = match intrinsics.get(&camera.id) {
                Some(&i) => i,
                None => {
                    let i = problem.add_intrinsics(camera.model, &camera.params)?;
                    problem.set_intrinsics_free(i, a.refine)?;
                    intrinsics.insert(camera.id, i);
                    i
                }
            };
            problem.add_observation(pose, intr, ppid, p2d.xy)?;
        }
    }
    if problem.num_observations() == 0 {
        return Ok(None);
    }
    if let Some((first, second)) = a.gauge {
        if let Some(&p) = poses.get(&first) {
            problem.set_pose_constant(p, true)?;
        }
        if a.fix_scale
            && a.free.contains(&second)
            && let (Some(&pb), Some(image)) = (poses.get(&second), rec.image(second))
        {
            let t = image.cam_from_world.translation;
            let axis = (0..3)
                .max_by(|&i, &j| t[i].abs().total_cmp(&t[j].abs()))
                .unwrap_or(0);
            problem.set_translation_coordinate_constant(pb, axis, true)?;
        }
    }
    let started = Instant::now();
    let summary = solve(&mut problem, &a.solver, |it| {
        tracing::trace!(
            iteration = it.iteration,
            cost = it.cost,
            change = it.cost_change,
            lambda = it.lambda,
            accepted = it.step_accepted,
            rho = it.relative_decrease,
            "bundle adjustment step"
        )
    })?;
    debug!(
        free = a.free.len(),
        poses = poses.len(),
        points = point_ids.len(),
        observations = problem.num_observations(),
        iterations = summary.num_iterations(),
        seconds = started.elapsed().as_secs_f64(),
        termination = %summary.termination,
        "bundle adjustment"
    );
    if summary.usable {
        for (&image, &p) in &poses {
            if a.free.contains(&image)
                && let Some(pose) = problem.pose(p)
            {
                rec.set_pose(image, pose);
            }
        }
        if a.refine != IntrinsicsGroups::NONE {
            for (&camera, &i) in &intrinsics {
                if let (Some((_, params)), Some(dst)) =
                    (problem.intrinsics(i), rec.camera_params_mut(camera))
                {
                    dst.copy_from_slice(params);
                }
            }
        }
        for &(pid, ppid) in &point_ids {
            if let (Some(xyz), Some((dst, _, _))) =
                (problem.point(ppid), rec.point3d_attrs_mut(pid))
            {
                *dst = xyz;
            }
        }
    } else {
        warn!(termination = %summary.termination, "bundle adjustment not usable; kept the previous model");
    }
    Ok(Some(BaReport {
        num_iterations: summary.num_iterations(),
        initial_cost: summary.initial_cost,
        final_cost: summary.final_cost,
        termination: summary.termination.to_string(),
        usable: summary.usable,
    }))
}

/// Options of [`bundle_adjust_model`]. Defaults: COLMAP's `bundle_adjuster` (100 iterations, function
/// tolerance 1e-6, plain least squares, focal length and distortion refined, principal point held).
#[derive(Clone, Debug)]
pub struct ModelBaOptions {
    pub max_iterations: usize,
    pub function_tolerance: f64,
    pub loss: Loss,
    /// Which intrinsics are refined (for every camera).
    pub refine: IntrinsicsGroups,
    /// Hold every pose (refine the points, and the intrinsics in `refine`, only).
    pub fix_poses: bool,
    /// Worker threads; 0: the caller's rayon pool.
    pub num_threads: usize,
}

impl Default for ModelBaOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            function_tolerance: 1e-6,
            loss: Loss::Trivial,
            refine: IntrinsicsGroups::DEFAULT,
            fix_poses: false,
            num_threads: 0,
        }
    }
}

/// Refines every registered pose, every point and the chosen intrinsics of `rec` (the first two
/// registered images, in id order, fix the gauge: the first pose and the scale). `None` when the model
/// has no observation. `rec` changes only when the result is usable.
pub fn bundle_adjust_model(
    rec: &mut Reconstruction,
    options: &ModelBaOptions,
) -> Result<Option<BaReport>, SfmError> {
    if options.max_iterations == 0 {
        return Err(SfmError::InvalidOption {
            field: "max_iterations",
            value: "0".into(),
            reason: "must be at least 1",
        });
    }
    if !(options.function_tolerance.is_finite() && options.function_tolerance > 0.0) {
        return Err(SfmError::InvalidOption {
            field: "function_tolerance",
            value: options.function_tolerance.to_string(),
            reason: "must be positive",
        });
    }
    let mut registered: Vec<ImageId> = rec.registered_images().map(|i| i.id()).collect();
    registered.sort();
    let free: BTreeSet<ImageId> = if options.fix_poses {
        BTreeSet::new()
    } else {
        registered.iter().copied().collect()
    };
    let points: Vec<Point3DId> = rec.points3d().map(|(id, _)| id).collect();
    let gauge = match registered.as_slice() {
        [a, b, ..] => Some((*a, *b)),
        _ => None,
    };
    let adjustment = Adjustment {
        free: &free,
        points: &points,
        gauge,
        fix_scale: true,
        refine: options.refine,
        solver: SolverOptions {
            max_iterations: options.max_iterations,
            function_tolerance: options.function_tolerance,
            loss: options.loss,
            num_threads: options.num_threads,
            ..SolverOptions::default()
        },
    };
    let report = adjust(rec, &adjustment)?;
    if report.as_ref().is_some_and(|r| r.usable) {
        rec.update_reprojection_errors();
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_core::{CameraModel, Rigid3};
    use cairn_testkit::{CameraLayout, SceneConfig, SyntheticScene};
    use nalgebra::{UnitQuaternion, Vector3};

    /// A noisy ring scene with its poses and points disturbed: the adjustment brings the reprojection
    /// error back to the keypoints' noise and keeps the gauge image where it was.
    #[test]
    fn model_adjustment_recovers_a_disturbed_scene() {
        let scene = SyntheticScene::generate(&SceneConfig {
            num_points: 300,
            num_cameras: 8,
            layout: CameraLayout::Ring,
            camera_model: CameraModel::SimpleRadial,
            noise_px: 0.5,
            seed: 7,
            ..SceneConfig::default()
        })
        .unwrap();
        let mut rec = scene.reconstruction(false).unwrap();
        let truth_error = rec.update_reprojection_errors();
        let ids: Vec<ImageId> = rec.images().map(|i| i.id()).collect();
        let first_pose = rec.image(ids[0]).unwrap().cam_from_world;
        for (k, &id) in ids.iter().enumerate().skip(1) {
            let pose = rec.image(id).unwrap().cam_from_world;
            let nudge =
                UnitQuaternion::from_scaled_axis(Vector3::new(0.006, -0.003, 0.0045) * k as f64);
            let moved = Rigid3::new(
                nudge * pose.rotation,
                pose.translation + Vector3::new(0.01, 0.0, -0.01),
            );
            rec.set_pose(id, moved).unwrap();
        }
        let pids: Vec<Point3DId> = rec.points3d().map(|(id, _)| id).collect();
        for (k, pid) in pids.iter().enumerate() {
            let (xyz, _, _) = rec.point3d_attrs_mut(*pid).unwrap();
            *xyz += Vector3::new(0.03, -0.03, 0.015) * ((k % 7) as f64 - 3.0);
        }
        let disturbed = rec.update_reprojection_errors();
        assert!(
            disturbed > 5.0 * truth_error,
            "{disturbed} vs {truth_error}"
        );
        let report = bundle_adjust_model(&mut rec, &ModelBaOptions::default())
            .unwrap()
            .unwrap();
        assert!(report.usable, "{report:?}");
        assert!(report.final_cost < 0.01 * report.initial_cost, "{report:?}");
        let after = rec.update_reprojection_errors();
        assert!(
            after <= 1.05 * truth_error,
            "{after} px against {truth_error} px at the truth"
        );
        assert_eq!(rec.image(ids[0]).unwrap().cam_from_world, first_pose);
        let bad = ModelBaOptions {
            max_iterations: 0,
            ..ModelBaOptions::default()
        };
        assert!(matches!(
            bundle_adjust_model(&mut rec, &bad),
            Err(SfmError::InvalidOption {
                field: "max_iterations",
                ..
            })
        ));
    }
}
