//! Solver options, with Ceres's defaults where Ceres has one.

use std::fmt;
use std::str::FromStr;

use crate::OptimError;
use crate::loss::Loss;

/// How the reduced camera system (the Schur complement, points eliminated) is solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LinearSolverType {
    /// By size: dense up to [`DENSE_MAX_DIM`] camera parameters, sparse up to [`SPARSE_MAX_DIM`],
    /// iterative beyond.
    #[default]
    Auto,
    /// Dense Cholesky of the reduced camera system.
    DenseSchur,
    /// Sparse Cholesky (AMD ordering, symbolic factorisation computed once) of the reduced camera system.
    SparseSchur,
    /// Conjugate gradients on the reduced camera system, preconditioned by its block diagonal
    /// (Schur-Jacobi).
    IterativeSchur,
}

/// Auto picks the dense solver up to this many free camera parameters: below it, a dense factorisation
/// costs less than the bookkeeping of a sparse one.
pub const DENSE_MAX_DIM: usize = 1500;
/// Auto picks the sparse solver up to this many free camera parameters, conjugate gradients beyond,
/// where the fill-in of the factor grows faster than the cost of the iterations.
pub const SPARSE_MAX_DIM: usize = 60_000;

impl LinearSolverType {
    /// The concrete solver for a reduced system of `dim` camera parameters.
    pub fn resolve(self, dim: usize) -> LinearSolverType {
        match self {
            LinearSolverType::Auto if dim <= DENSE_MAX_DIM => LinearSolverType::DenseSchur,
            LinearSolverType::Auto if dim <= SPARSE_MAX_DIM => LinearSolverType::SparseSchur,
            LinearSolverType::Auto => LinearSolverType::IterativeSchur,
            other => other,
        }
    }
}

impl fmt::Display for LinearSolverType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            LinearSolverType::Auto => "auto",
            LinearSolverType::DenseSchur => "dense",
            LinearSolverType::SparseSchur => "sparse",
            LinearSolverType::IterativeSchur => "iterative",
        })
    }
}

impl FromStr for LinearSolverType {
    type Err = OptimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(LinearSolverType::Auto),
            "dense" | "dense_schur" => Ok(LinearSolverType::DenseSchur),
            "sparse" | "sparse_schur" => Ok(LinearSolverType::SparseSchur),
            "iterative" | "iterative_schur" | "pcg" => Ok(LinearSolverType::IterativeSchur),
            _ => Err(OptimError::BadLinearSolver(s.to_owned())),
        }
    }
}

/// Options of [`crate::solve`]. The defaults are Ceres's (`max_num_iterations` aside, which is 50
/// there).
#[derive(Clone, Debug, PartialEq)]
pub struct SolverOptions {
    /// Most iterations (successful or not). Default 100.
    pub max_iterations: usize,
    /// Stop when a step changes the cost by less than this fraction of it. Default 1e-6.
    pub function_tolerance: f64,
    /// Stop when the largest gradient component is below this. Default 1e-10.
    pub gradient_tolerance: f64,
    /// Stop when the step is below this fraction of the parameters' norm. Default 1e-8.
    pub parameter_tolerance: f64,
    /// The first trust-region radius (the damping λ is its inverse). Default 1e4.
    pub initial_trust_region_radius: f64,
    /// Default 1e16.
    pub max_trust_region_radius: f64,
    /// Stop when the radius shrinks below this. Default 1e-32.
    pub min_trust_region_radius: f64,
    /// A step is taken when the actual cost decrease is at least this fraction of the decrease the
    /// linear model predicted. Default 1e-3.
    pub min_relative_decrease: f64,
    pub linear_solver: LinearSolverType,
    pub loss: Loss,
    /// Worker threads; 0 runs in the caller's rayon pool (the global one: all cores unless the program
    /// capped it). The result does not depend on it.
    pub num_threads: usize,
    /// Conjugate gradients stop at this residual relative to the right-hand side. Default 1e-2: an inexact step is enough for Levenberg-Marquardt, which checks each step against the cost anyway.
    pub pcg_relative_tolerance: f64,
    /// Most conjugate-gradient iterations per step. Default 500.
    pub pcg_max_iterations: usize,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            initial_trust_region_radius: 1e4,
            max_trust_region_radius: 1e16,
            min_trust_region_radius: 1e-32,
            min_relative_decrease: 1e-3,
            linear_solver: LinearSolverType::Auto,
            loss: Loss::Trivial,
            num_threads: 0,
            pcg_relative_tolerance: 1e-2,
            pcg_max_iterations: 500,
        }
    }
}

impl SolverOptions {
    /// Errors on a negative, non-finite or inconsistent value.
    pub fn validate(&self) -> Result<(), OptimError> {
        let bad = |name: &'static str, message: &str| {
            Err(OptimError::BadOption {
                name,
                message: message.to_owned(),
            })
        };
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !nonneg(self.function_tolerance) {
            return bad("function_tolerance", "must be finite and >= 0");
        }
        if !nonneg(self.gradient_tolerance) {
            return bad("gradient_tolerance", "must be finite and >= 0");
        }
        if !nonneg(self.parameter_tolerance) {
            return bad("parameter_tolerance", "must be finite and >= 0");
        }
        if !(self.min_trust_region_radius > 0.0
            && self.initial_trust_region_radius >= self.min_trust_region_radius
            && self.max_trust_region_radius >= self.initial_trust_region_radius
            && self.max_trust_region_radius.is_finite())
        {
            return bad(
                "trust_region_radius",
                "need 0 < min <= initial <= max < inf",
            );
        }
        if !(self.min_relative_decrease.is_finite() && self.min_relative_decrease >= 0.0) {
            return bad("min_relative_decrease", "must be finite and >= 0");
        }
        if !(self.pcg_relative_tolerance > 0.0 && self.pcg_relative_tolerance < 1.0) {
            return bad("pcg_relative_tolerance", "must be in (0, 1)");
        }
        if self.pcg_max_iterations == 0 {
            return bad("pcg_max_iterations", "must be positive");
        }
        self.loss.validate()
    }
}
