//! Errors of the optimiser.

use cairn_core::CoreError;
use thiserror::Error;

/// What is wrong with a problem or the options handed to the solver.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum OptimError {
    #[error("unknown pose block {0}")]
    UnknownPose(usize),
    #[error("unknown intrinsics block {0}")]
    UnknownIntrinsics(usize),
    #[error("unknown point block {0}")]
    UnknownPoint(usize),
    #[error("intrinsics: {0}")]
    Camera(#[from] CoreError),
    #[error("observation of point {point} in pose {pose}: pixel ({x}, {y}) is not finite")]
    NonFinitePixel {
        pose: usize,
        point: usize,
        x: f64,
        y: f64,
    },
    #[error("{what} {index} is not finite")]
    NonFiniteBlock { what: &'static str, index: usize },
    #[error("option {name}: {message}")]
    BadOption { name: &'static str, message: String },
    #[error(
        "robust loss {0:?}: expected none, huber:S, cauchy:S or soft_l1:S with a scale S > 0 in pixels"
    )]
    BadLoss(String),
    #[error("linear solver {0:?}: expected auto, dense, sparse or iterative")]
    BadLinearSolver(String),
    #[error("thread pool: {0}")]
    ThreadPool(String),
    #[error("sparse Cholesky setup: {0}")]
    SparseSetup(String),
}
