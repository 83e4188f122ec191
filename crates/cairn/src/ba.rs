//! `cairn ba`: bundle adjustment of a BAL problem file.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use cairn_io::bal::{BalCamera, BalProblem, read_bal, write_bal};
use cairn_optim::{
    BundleProblem, IntrinsicsId, LinearSolverType, Loss, PointId, PoseId, SolverOptions, solve,
};
use clap::Args;

#[derive(Args)]
pub struct BaArgs {
    /// The BAL problem file (`problem-49-7776-pre.txt`, ...).
    pub file: PathBuf,
    /// Linear solver of the reduced camera system: auto, dense, sparse or iterative.
    #[arg(long, default_value = "auto")]
    pub solver: LinearSolverType,
    /// Robust loss: none, huber:S, cauchy:S or soft_l1:S (scale S in pixels).
    #[arg(long, default_value = "none")]
    pub loss: Loss,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Most iterations.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Write the refined problem here (BAL format).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print only the final line.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The BAL problem as a bundle-adjustment problem: one pose and one RADIAL camera (focal and k1, k2
/// refined, principal point fixed at BAL's image centre) per BAL camera. Points behind a camera keep
/// their residual, as in BAL's (and Ceres's) plain projective division.
fn to_problem(bal: &BalProblem) -> Result<BundleProblem> {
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

fn from_problem(problem: &BundleProblem, bal: &mut BalProblem) {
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

pub fn run(args: BaArgs) -> Result<()> {
    let start = Instant::now();
    let mut bal =
        read_bal(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let mut problem = to_problem(&bal)?;
    let read_s = start.elapsed().as_secs_f64();
    let options = SolverOptions {
        linear_solver: args.solver,
        loss: args.loss,
        num_threads: args.threads,
        max_iterations: args.max_iterations,
        ..SolverOptions::default()
    };
    if !args.quiet {
        println!(
            "{}: {} cameras, {} points, {} observations (read in {read_s:.3} s)",
            args.file.display(),
            bal.cameras.len(),
            bal.points_in_world.len(),
            bal.observations.len()
        );
        println!(
            "{:>4} {:>14} {:>12} {:>11} {:>10} {:>4} {:>9} {:>9}",
            "iter", "cost", "gradient", "lambda", "step", "ok", "lin_iter", "time_s"
        );
    }
    let quiet = args.quiet;
    let summary = solve(&mut problem, &options, |it| {
        if !quiet {
            println!(
                "{:>4} {:>14.6e} {:>12.3e} {:>11.3e} {:>10.3e} {:>4} {:>9} {:>9.3}",
                it.iteration,
                it.cost,
                it.gradient_max_norm,
                it.lambda,
                it.step_norm,
                if it.step_accepted { "yes" } else { "no" },
                it.linear_iterations,
                it.cumulative_time_s
            );
        }
    })?;
    if let Some(out) = &args.out {
        from_problem(&problem, &mut bal);
        write_bal(out, &bal).with_context(|| format!("writing {}", out.display()))?;
    }
    let t = &summary.times;
    if !quiet {
        println!(
            "times: setup {:.3} s, evaluate {:.3} s, schur {:.3} s, linear solve {:.3} s, step {:.3} s ({} solver, {} threads)",
            t.setup_s,
            t.evaluate_s,
            t.schur_s,
            t.linear_solve_s,
            t.step_s,
            summary.linear_solver,
            summary.num_threads
        );
    }
    println!(
        "initial cost {:.6e}, final cost {:.6e}, iterations {} ({} successful), {:.3} s ({:.3} s with reading): {}{}",
        summary.initial_cost,
        summary.final_cost,
        summary.num_iterations(),
        summary.num_successful_steps,
        t.total_s,
        start.elapsed().as_secs_f64(),
        summary.termination,
        if summary.usable { "" } else { " (not usable)" }
    );
    Ok(())
}
