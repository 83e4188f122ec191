//! The one error type of `cairn-pipeline`: a stage's error keeps its type; the pipeline's own say which
//! file, record or option is wrong.

use std::path::PathBuf;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum PipelineError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    #[error("{}: not a COLMAP database: {reason} (the file is left untouched)", path.display())]
    NotColmapDatabase { path: PathBuf, reason: String },
    #[error("database {}: {source}", path.display())]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("database {}: {what}: {reason}", path.display())]
    BadRecord {
        path: PathBuf,
        what: String,
        reason: String,
    },
    #[error("{}: no ground-truth cameras", path.display())]
    EmptyGroundTruth { path: PathBuf },
    #[error("{}: no readable images (PNG, JPEG, PGM, PPM){details}", path.display())]
    NoImages { path: PathBuf, details: String },
    /// The workspace has no sparse model to densify.
    #[error("{}: no sparse model here (run `cairn reconstruct` first, or name another --model)", path.display())]
    NoModel { path: PathBuf },
    /// Multi-view stereo refused its input; `path` is the file or folder it concerns.
    #[error("{}: {source}", path.display())]
    Mvs {
        path: PathBuf,
        #[source]
        source: cairn_mvs::MvsError,
    },
    /// The dense workspace has no fused cloud to mesh.
    #[error("{}: no dense cloud here (run `cairn dense` first)", path.display())]
    NoDenseCloud { path: PathBuf },
    /// The dense workspace has no mesh to texture.
    #[error("{}: no mesh here (run `cairn mesh` first)", path.display())]
    NoMesh { path: PathBuf },
    /// A radiance field's density has no surface at the threshold asked for.
    #[error(
        "{report}: no surface at this density (see occupied share; lower --density-threshold or widen --bound)"
    )]
    NoSurface { report: String },
    /// Meshing or texturing refused its input; `path` is the file it came from.
    #[error("{}: {source}", path.display())]
    Mesh {
        path: PathBuf,
        #[source]
        source: cairn_mesh::MeshError,
    },
    /// The caller asked the work to stop ([`cairn_core::Progress::stop_requested`]); what was finished
    /// is kept, and a new run resumes from it.
    #[error("interrupted during {stage}: the finished work is kept; run again to resume")]
    Interrupted { stage: cairn_core::Stage },
    #[error(transparent)]
    Features(#[from] cairn_features::FeaturesError),
    #[error(transparent)]
    Geometry(#[from] cairn_geometry::GeometryError),
    #[error(transparent)]
    Sfm(#[from] cairn_sfm::SfmError),
    #[error(transparent)]
    Optim(#[from] cairn_optim::OptimError),
    #[error(transparent)]
    File(#[from] cairn_io::IoError),
    #[error(transparent)]
    Core(#[from] cairn_core::CoreError),
    #[error(transparent)]
    Scene(#[from] cairn_scene::SceneError),
    #[error(transparent)]
    Nerf(#[from] cairn_nerf::NerfError),
    #[cfg(feature = "demo")]
    #[error("demo scene: {0}")]
    Testkit(#[from] cairn_testkit::TestkitError),
}
