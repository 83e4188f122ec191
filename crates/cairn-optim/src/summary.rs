//! What a solve did: costs, iterations, why it stopped, time per phase.

use std::fmt;

use crate::options::LinearSolverType;

/// Why the solver stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Termination {
    /// The relative cost change of a step fell below `function_tolerance`: converged.
    FunctionTolerance,
    /// The largest gradient component fell below `gradient_tolerance`: converged.
    GradientTolerance,
    /// The step fell below `parameter_tolerance` of the parameters: converged.
    ParameterTolerance,
    /// The trust region shrank below its minimum: no step decreases the cost, a (local) minimum.
    TrustRegionTooSmall,
    /// `max_iterations` were done before convergence; the result is the best point found.
    MaxIterations,
    /// Nothing can change: no residuals, or every parameter block is constant.
    NothingToOptimize,
    /// The cost at the start is not finite, or the linear algebra broke down without recovery.
    NumericalFailure,
    /// Every observation's point is at or behind its camera at the start: no residual to fit.
    NoValidResiduals,
}

impl Termination {
    /// Whether the parameters are a converged (or at least improved) solution.
    pub fn is_usable(self) -> bool {
        matches!(
            self,
            Termination::FunctionTolerance
                | Termination::GradientTolerance
                | Termination::ParameterTolerance
                | Termination::TrustRegionTooSmall
                | Termination::MaxIterations
        )
    }
}

impl fmt::Display for Termination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Termination::FunctionTolerance => "function tolerance reached",
            Termination::GradientTolerance => "gradient tolerance reached",
            Termination::ParameterTolerance => "parameter tolerance reached",
            Termination::TrustRegionTooSmall => "trust region below its minimum",
            Termination::MaxIterations => "maximum number of iterations",
            Termination::NothingToOptimize => "nothing to optimise",
            Termination::NumericalFailure => "numerical failure",
            Termination::NoValidResiduals => "no valid residuals",
        })
    }
}

/// One iteration (one trial step, taken or not).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationSummary {
    /// 1-based.
    pub iteration: usize,
    /// The cost after this iteration (the old cost when the step was rejected).
    pub cost: f64,
    /// The decrease the step brought (negative or zero when rejected).
    pub cost_change: f64,
    /// The largest gradient component at the start of the iteration.
    pub gradient_max_norm: f64,
    /// The norm of the trial step.
    pub step_norm: f64,
    /// The damping used, the inverse of the trust-region radius.
    pub lambda: f64,
    /// Actual over predicted cost decrease.
    pub relative_decrease: f64,
    pub step_accepted: bool,
    /// Conjugate-gradient iterations (0 for the direct solvers).
    pub linear_iterations: usize,
    pub iteration_time_s: f64,
    pub cumulative_time_s: f64,
}

/// Seconds spent in each phase.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PhaseTimes {
    /// Building the structure (block layout, Schur pattern, symbolic factorisation).
    pub setup_s: f64,
    /// Residuals and Jacobians, and the blocks of the normal equations built from them.
    pub evaluate_s: f64,
    /// Eliminating the points: forming the reduced camera system and its right-hand side.
    pub schur_s: f64,
    /// Solving the reduced camera system.
    pub linear_solve_s: f64,
    /// Back-substituting the points, the model decrease and the cost of the trial point.
    pub step_s: f64,
    pub total_s: f64,
}

/// The outcome of [`crate::solve`].
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: Vec<IterationSummary>,
    pub num_successful_steps: usize,
    pub num_unsuccessful_steps: usize,
    pub termination: Termination,
    /// A sentence for people.
    pub message: String,
    /// Whether the parameters hold a usable solution ([`Termination::is_usable`]).
    pub usable: bool,
    /// The solver that ran (never `Auto`).
    pub linear_solver: LinearSolverType,
    pub num_residual_blocks: usize,
    /// Observations whose point was at or behind the camera at the solution (their residual is left out).
    pub num_invalid_observations: usize,
    /// Free camera-side parameters (the size of the reduced system).
    pub num_camera_parameters: usize,
    /// Free point parameters (eliminated).
    pub num_point_parameters: usize,
    pub num_threads: usize,
    pub times: PhaseTimes,
}

impl Summary {
    /// Number of iterations (steps tried).
    pub fn num_iterations(&self) -> usize {
        self.iterations.len()
    }
}

impl IterationSummary {
    /// The header of [`IterationSummary`]'s table rows (Ceres's columns).
    pub const TABLE_HEADER: &'static str =
        "iter           cost     gradient      lambda       step   ok  lin_iter    time_s";
}

impl fmt::Display for IterationSummary {
    /// One row of the per-iteration table, under [`IterationSummary::TABLE_HEADER`].
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:>4} {:>14.6e} {:>12.3e} {:>11.3e} {:>10.3e} {:>4} {:>9} {:>9.3}",
            self.iteration,
            self.cost,
            self.gradient_max_norm,
            self.lambda,
            self.step_norm,
            if self.step_accepted { "yes" } else { "no" },
            self.linear_iterations,
            self.cumulative_time_s
        )
    }
}

impl fmt::Display for Summary {
    /// Where the time went, then the costs and why the solver stopped.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = &self.times;
        writeln!(
            f,
            "times: setup {:.3} s, evaluate {:.3} s, schur {:.3} s, linear solve {:.3} s, step {:.3} s ({} solver, {} threads)",
            t.setup_s,
            t.evaluate_s,
            t.schur_s,
            t.linear_solve_s,
            t.step_s,
            self.linear_solver,
            self.num_threads
        )?;
        write!(
            f,
            "initial cost {:.6e}, final cost {:.6e}, iterations {} ({} successful), {:.3} s: {}{}",
            self.initial_cost,
            self.final_cost,
            self.num_iterations(),
            self.num_successful_steps,
            t.total_s,
            self.termination,
            if self.usable { "" } else { " (not usable)" }
        )
    }
}
