//! The real BAL problems: Cairn reaches a final cost no higher than Ceres's (Ceres 2.1, 2 threads, no
//! robust loss, default tolerances: 1.334432e+04 after 31 iterations on Ladybug 49-7776 and 3.037865e+04
//! after 7 on Trafalgar 21-11315), with every linear solver.

use cairn_io::bal::read_bal;
use cairn_optim::{LinearSolverType, SolverOptions, Termination, solve};
use cairn_pipeline::bal::bundle_problem;

fn check(file: &str, ceres_cost: f64, solver: LinearSolverType) {
    let Some(path) = cairn_testkit::data::dataset(&format!("bal/{file}")) else {
        return;
    };
    let bal = read_bal(&path).unwrap();
    let mut problem = bundle_problem(&bal).unwrap();
    let options = SolverOptions {
        linear_solver: solver,
        num_threads: 2,
        ..SolverOptions::default()
    };
    let summary = solve(&mut problem, &options, |it| {
        eprintln!(
            "{file} {solver}: iter {:3} cost {:.6e} |g| {:.3e} lambda {:.2e} {} lin {} {:.3}s rho {:.3e} step {:.3e} change {:.3e}",
            it.iteration,
            it.cost,
            it.gradient_max_norm,
            it.lambda,
            if it.step_accepted { "ok " } else { "rej" },
            it.linear_iterations,
            it.cumulative_time_s, it.relative_decrease, it.step_norm, it.cost_change
        )
    })
    .unwrap();
    eprintln!("{file} {solver}: {summary:?}");
    assert!(summary.usable, "{}", summary.message);
    assert_ne!(summary.termination, Termination::NumericalFailure);
    assert!(
        summary.final_cost <= ceres_cost,
        "{file} {solver}: final cost {:.6e} > Ceres's {ceres_cost:.6e}",
        summary.final_cost
    );
    // The refined problem's own cost agrees with the summary.
    let (cost, _) = problem.cost(&options.loss);
    assert!((cost - summary.final_cost).abs() <= 1e-9 * cost);
}

#[test]
fn ladybug_49_dense() {
    check(
        "problem-49-7776-pre.txt",
        1.334432e4,
        LinearSolverType::DenseSchur,
    );
}
#[test]
fn ladybug_49_sparse() {
    check(
        "problem-49-7776-pre.txt",
        1.334432e4,
        LinearSolverType::SparseSchur,
    );
}
#[test]
fn ladybug_49_iterative() {
    check(
        "problem-49-7776-pre.txt",
        1.334432e4,
        LinearSolverType::IterativeSchur,
    );
}
#[test]
fn trafalgar_21_dense() {
    check(
        "problem-21-11315-pre.txt",
        3.037865e4,
        LinearSolverType::DenseSchur,
    );
}
#[test]
fn trafalgar_21_sparse() {
    check(
        "problem-21-11315-pre.txt",
        3.037865e4,
        LinearSolverType::SparseSchur,
    );
}
#[test]
fn trafalgar_21_iterative() {
    check(
        "problem-21-11315-pre.txt",
        3.037865e4,
        LinearSolverType::IterativeSchur,
    );
}
