//! Progress of long work, reported by the libraries and drawn by whoever calls them.
//!
//! A library stage calls [`Progress::begin`] when it starts, [`Progress::advance_to`] as units of work
//! finish (from any thread), [`Progress::note`] for a status line worth showing (a NeRF step's PSNR), and
//! [`Progress::end`] when it is done, and ask [`Progress::stop_requested`] between units of work. The
//! binary draws a bar per stage; tests pass [`NoProgress`]. Reporting never changes what is computed.

use std::fmt;

/// The stages that report progress (what a bar is labelled with).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// SIFT extraction, one unit per image.
    Features,
    /// Descriptor matching, one unit per pair.
    Matching,
    /// Geometric verification, one unit per pair.
    Verification,
    /// The incremental mapper, one unit per registered image.
    Mapping,
    /// Writing models and reports.
    Outputs,
    /// Rendering photos of a synthetic scene (the demo).
    Rendering,
    /// Training a radiance field, one unit per step.
    Training,
    /// Rendering views of a radiance field, one unit per view or frame.
    RenderingViews,
    /// Undistorting the registered images into the dense workspace, one unit per image.
    Undistortion,
    /// PatchMatch stereo from the photos alone, one unit per image.
    Stereo,
    /// PatchMatch's geometric-consistency pass, one unit per image.
    GeometricStereo,
    /// Fusing the depth maps into a cloud, one unit per image.
    Fusion,
    /// Meshing the dense cloud (Poisson or Delaunay), or a radiance field's density.
    Meshing,
    /// Texturing a mesh from the photos.
    Texturing,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Features => "features",
            Stage::Matching => "matching",
            Stage::Verification => "verification",
            Stage::Mapping => "mapping",
            Stage::Outputs => "outputs",
            Stage::Rendering => "rendering",
            Stage::Training => "training",
            Stage::RenderingViews => "views",
            Stage::Undistortion => "undistortion",
            Stage::Stereo => "stereo",
            Stage::GeometricStereo => "geometric stereo",
            Stage::Fusion => "fusion",
            Stage::Meshing => "meshing",
            Stage::Texturing => "texturing",
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Receives progress. Every method has an empty default, so a receiver implements what it draws. Calls
/// come from worker threads too, hence `Sync`.
pub trait Progress: Sync {
    /// `stage` starts with `total` units of work (0 when unknown).
    fn begin(&self, stage: Stage, total: u64) {
        let _ = (stage, total);
    }
    /// `done` units of the current stage are finished (monotone; calls may come from several threads).
    fn advance_to(&self, done: u64) {
        let _ = done;
    }
    /// The current stage's total changed (known only once work started).
    fn set_total(&self, total: u64) {
        let _ = total;
    }
    /// A status line about the current stage.
    fn note(&self, message: &str) {
        let _ = message;
    }
    /// The current stage is finished.
    fn end(&self) {}
    /// Whether the caller asks the work to stop (Ctrl-C in the binary or the Python package). Stages ask between units
    /// of work and stop where what is written is consistent: a database keeps every finished batch, a
    /// training run writes its checkpoint. The pipeline's stages then return an `Interrupted` error.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// Reports nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoProgress;

impl Progress for NoProgress {}
