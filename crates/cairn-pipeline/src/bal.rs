//! Bundle adjustment of BAL problems (Agarwal et al.'s "Bundle Adjustment in the Large" files): the
//! conversion between a [`BalProblem`] and `cairn-optim`'s [`BundleProblem`], and the refinement.

use cairn_io::bal::{BalCamera, BalProblem};
use cairn_optim::{
    BundleProblem, IntrinsicsId, IterationSummary, OptimError, PointId, PoseId, SolverOptions,
    Summary, solve,
};

/// The BAL problem as a bundle-adjustment problem: one pose and one RADIAL camera (focal and k1, k2
/// refined, principal point fixed at BAL's image centre) per BAL camera. Points behind a camera keep
/// their residual, as in BAL's (and Ceres's) plain projective division.
pub fn bundle_problem(bal: &BalProblem) -> Result<BundleProblem, OptimError> {
    let mut problem = BundleProblem::new();
    problem.set_project_behind_camera(true);
    for cam in &bal.cameras {
        problem.add_pose(cam.cam_from_world)?;
        problem.add_intrinsics(BalCamera::MODEL, &cam.params())?;
    }
    for p in &bal.points_in_world {
        problem.add_point(*p)?;
    }
    for obs in &bal.observations {
        let c = obs.camera as u32;
        problem.add_observation(
            PoseId(c),
            IntrinsicsId(c),
            PointId(obs.point as u32),
            obs.pixel,
        )?;
    }
    Ok(problem)
}

/// Copies the refined poses, intrinsics and points of `problem` (made by [`bundle_problem`]) back into `bal`.
pub fn update_bal(problem: &BundleProblem, bal: &mut BalProblem) {
    for (i, cam) in bal.cameras.iter_mut().enumerate() {
        let id = i as u32;
        if let Some(pose) = problem.pose(PoseId(id)) {
            cam.cam_from_world = pose;
        }
        if let Some((_, params)) = problem.intrinsics(IntrinsicsId(id)) {
            cam.focal_px = params[0];
            cam.k1 = params[3];
            cam.k2 = params[4];
        }
    }
    for (i, p) in bal.points_in_world.iter_mut().enumerate() {
        if let Some(x) = problem.point(PointId(i as u32)) {
            *p = x;
        }
    }
}

/// Refines `bal` in place by Levenberg-Marquardt with `options`; `on_iteration` sees every iteration.
pub fn adjust_bal(
    bal: &mut BalProblem,
    options: &SolverOptions,
    on_iteration: impl FnMut(&IterationSummary) + Send,
) -> Result<Summary, OptimError> {
    let mut problem = bundle_problem(bal)?;
    let summary = solve(&mut problem, options, on_iteration)?;
    update_bal(&problem, bal);
    Ok(summary)
}
