//! # cairn-pipeline: where the stages meet
//!
//! Like COLMAP's controllers, this crate wires the stage crates into the pipeline and is the one place
//! that does: the binary, the tests, the Python package and cluster jobs call these functions instead of
//! copying them.
//!
//! - [`Workspace`]: one folder in COLMAP's layout (`images/`, `database.db`, `sparse/N`, `dense/N`, `report/`).
//! - [`database`]: the features and matches database in COLMAP's SQLite schema, with typed ids.
//! - [`extract_folder`]: a folder of photos into the database (SIFT, cameras from EXIF or given).
//! - [`match_database`]: descriptor matching over a pair selection.
//! - [`verify_database`]: geometric verification of the matched pairs (`cairn-sfm`'s one verification),
//!   seeded, whose stored geometry the mapper then uses as it is.
//! - [`reconstruct`]: photos to COLMAP models, PLY clouds and a report, re-using what the database holds.
//! - [`evaluate`]: a model against ground-truth cameras (rotation and centre errors, relative-pose AUC).
//! - [`course`]: the course route, calibrated images with precomputed matches, and its figures.
//! - [`bal`]: bundle adjustment of BAL problems.
//! - [`nerf`]: datasets as radiance-field training sets and views, orbit GIFs, PSNR curves (training itself is
//!   `cairn_nerf::train`).
//! - [`mesh`]: surfaces from the dense cloud (screened Poisson, Delaunay + graph cut) and their texture;
//!   [`nerf_mesh`]: a coloured mesh from a radiance field's density.
//! - `demo` (feature `demo`): the pipeline on rendered photos with known cameras, and the keypoint-level demo.
//! - [`figures`]: keypoints and verified matches drawn for looking at the database stages.
//! - [`report`]: `report/index.html`, the page with the 3-D viewer, written from any folder Cairn writes.

//!
//! Every stage takes an options struct with documented defaults, returns a typed report, reports
//! progress through [`cairn_core::Progress`], and draws every random choice from the caller's seed.
//!
//! ```no_run
//! use cairn_core::NoProgress;
//! use cairn_pipeline::{ReconstructOptions, Workspace, reconstruct};
//!
//! let workspace = Workspace::create("out")?;
//! let out = reconstruct("photos".as_ref(), &workspace, &ReconstructOptions::default(), &NoProgress)?;
//! for model in &out.models {
//!     println!("{} images, {} points", model.num_reg_images(), model.num_points3d());
//! }
//! # Ok::<(), cairn_pipeline::PipelineError>(())
//! ```

pub mod bal;
pub mod cloud_score;
pub mod course;
pub mod database;
#[cfg(feature = "demo")]
pub mod demo;
pub mod dense;
mod error;
pub mod evaluate;
mod extract;
pub mod figures;
mod matching;
pub mod mesh;
pub mod nerf;
pub mod nerf_mesh;
pub mod reconstruct;
pub mod report;
mod verify;
mod workspace;

use std::path::Path;

pub use cloud_score::{ChamferDistance, CloudScore, chamfer_distance, sample_mesh, score_cloud};
pub use database::Database;
pub use dense::{DenseOptions, DenseOutput, DenseReport, dense};
pub use error::PipelineError;
pub use evaluate::{Align, Evaluation, evaluate_model, evaluate_reconstruction};
pub use extract::{CameraOptions, ExtractReport, IMAGE_EXTENSIONS, extract_folder, list_images};
pub use matching::{MatchReport, match_database};
pub use reconstruct::{
    ReconstructOptions, ReconstructOutput, ReconstructReport, reconstruct, write_sparse_model,
};
pub use report::{ReportOptions, ReportSummary, refresh_report, write_report};
pub use verify::{VerifyReport, verify_database};
pub use workspace::Workspace;

/// Runs `f` on a rayon pool of `threads` workers, built once for the whole call (every stage inside runs
/// on it, bundle adjustment included); `None`, or the current pool's size, runs `f` where it is.
pub fn with_threads<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> T + Send,
) -> Result<T, PipelineError> {
    match threads {
        Some(0) => Err(PipelineError::InvalidOption {
            name: "threads",
            reason: "must be at least 1 (or unset for all cores)".into(),
        }),
        Some(n) if n != rayon::current_num_threads() => Ok(rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| PipelineError::InvalidOption {
                name: "threads",
                reason: e.to_string(),
            })?
            .install(f)),
        _ => Ok(f()),
    }
}

/// Stops between units of work when the caller asks ([`cairn_core::Progress::stop_requested`]): what
/// was finished is on disk and a new run resumes from it.
pub(crate) fn stop_if_asked(
    progress: &dyn cairn_core::Progress,
    stage: cairn_core::Stage,
) -> Result<(), PipelineError> {
    if progress.stop_requested() {
        Err(PipelineError::Interrupted { stage })
    } else {
        Ok(())
    }
}

/// Writes `value` as pretty JSON to `path` through a temporary file renamed into place, creating the
/// folder.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), PipelineError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let json = serde_json::to_string_pretty(value).map_err(|e| PipelineError::InvalidOption {
        name: "report",
        reason: e.to_string(),
    })?;
    cairn_io::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(json.as_bytes())
            .map_err(|e| cairn_io::IoError::Io {
                path: path.to_path_buf(),
                source: e,
            })
    })?;
    Ok(())
}
