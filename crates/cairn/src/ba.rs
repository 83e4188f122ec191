//! `cairn ba`: bundle adjustment of a BAL problem file.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use cairn_io::bal::{read_bal, write_bal};
use cairn_optim::{IterationSummary, LinearSolverType, Loss, SolverOptions, Termination};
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
        println!("{}", IterationSummary::TABLE_HEADER);
    }
    let summary = adjust_bal(&mut bal, &options, |it| {
        if !quiet {
            println!("{it}");
        }
    })?;
    if summary.termination == Termination::NoValidResiduals {
        // Not a solution: say why instead of reporting a cost of 0 as success.
        anyhow::bail!("{}: {}", args.file.display(), summary.message);
    }
    if let Some(out) = &args.out {
        write_bal(out, &bal).with_context(|| format!("writing {}", out.display()))?;
    }
    let text = summary.to_string();
    // Quiet: only the final line (the costs and why the solver stopped).
    let shown = if quiet {
        text.lines().last().unwrap_or("")
    } else {
        &text
    };
    println!(
        "{shown} ({:.3} s with reading)",
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
