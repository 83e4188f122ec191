//! `cairn ba`: bundle adjustment of a BAL problem file.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use cairn_io::bal::{read_bal, write_bal};
use cairn_optim::{LinearSolverType, Loss, SolverOptions};
use cairn_pipeline::bal::adjust_bal;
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
}

/// `quiet` (the global `-q`) prints only the final line.
pub fn run(args: BaArgs, quiet: bool) -> Result<()> {
    let start = Instant::now();
    let mut bal =
        read_bal(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let read_s = start.elapsed().as_secs_f64();
    let options = SolverOptions {
        linear_solver: args.solver,
        loss: args.loss,
        num_threads: args.threads,
        max_iterations: args.max_iterations,
        ..SolverOptions::default()
    };
    if !quiet {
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
    let summary = adjust_bal(&mut bal, &options, |it| {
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
