//! # cairn-optim: non-linear least squares for bundle adjustment
//!
//! A [`BundleProblem`] holds parameter blocks (camera poses `cam_from_world`, updated on the rotation
//! manifold; camera intrinsics of any [`cairn_core::CameraModel`], refined by group; 3-D points) and one
//! reprojection residual block per observation, with analytic Jacobians ([`residual`]). [`solve`] runs
//! Levenberg-Marquardt with a Ceres-style trust region on it, eliminating the points first (Schur
//! complement) and solving the reduced camera system densely, by sparse Cholesky or by preconditioned
//! conjugate gradients ([`LinearSolverType`]), with an optional robust [`Loss`]. It reports a
//! [`Summary`]: costs, iterations, why it stopped, whether the result is usable and the time per phase.
//!
//! ```
//! use cairn_core::{CameraModel, Rigid3};
//! use cairn_optim::{BundleProblem, SolverOptions, solve};
//! use nalgebra::{Vector2, Vector3};
//!
//! let mut problem = BundleProblem::new();
//! let pose = problem.add_pose(Rigid3::identity())?;
//! let cam = problem.add_intrinsics(CameraModel::SimplePinhole, &[500.0, 320.0, 240.0])?;
//! problem.set_pose_constant(pose, true)?;
//! let point = problem.add_point(Vector3::new(0.1, 0.0, 2.0))?;
//! problem.add_observation(pose, cam, point, Vector2::new(350.0, 240.0))?;
//! let summary = solve(&mut problem, &SolverOptions::default(), |_| {})?;
//! assert!(summary.usable && summary.final_cost < 1e-12);
//! # Ok::<(), cairn_optim::OptimError>(())
//! ```

// Index loops walk several parallel arrays at once (Jacobian rows, blocks, offsets); iterator chains
// would hide the layout. `!(x > 0.0)` is meant: it is true for NaN too.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

mod dense;
mod error;
mod linear;
mod lm;
pub mod loss;
pub mod options;
pub mod problem;
pub mod residual;
mod structure;
pub mod summary;
mod sync;

pub use error::OptimError;
pub use lm::solve;
pub use loss::Loss;
pub use options::{LinearSolverType, SolverOptions};
pub use problem::{BundleProblem, IntrinsicsGroups, IntrinsicsId, PointId, PoseId};
pub use summary::{IterationSummary, PhaseTimes, Summary, Termination};
