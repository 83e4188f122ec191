//! # cairn-nerf: neural radiance fields on the CPU
//!
//! The pieces, each usable alone: [`rays`] (pixel-centre rays through any Cairn camera model),
//! [`encoding`] (frequency positional encoding), [`hash_grid`] (Instant-NGP's multiresolution hash
//! encoding), [`sh`] (spherical harmonics of the direction), [`hash_field`] (the hash-grid field), [`mlp`] (networks with hand-written forward/backward on
//! column-major `f32` batches, products on faer's f32 GEMM or, where the CPU has AMX, on [`gemm`]'s bf16
//! tiles with f32 accumulation), [`field`] (the [`Field`] trait and the vanilla
//! field with the course's and the paper's presets), [`sampler`] (stratified and hierarchical),
//! [`occupancy`] (Instant-NGP's occupancy grid: cascades, updates, marching through occupied cells; the
//! engine's marching trainer and renderer, with early ray termination and a fixed sample budget per step,
//! are in the private `march` module),
//! [`render`] (volume rendering and its gradient), [`fastmath`] (vectorisable `exp`, `sigmoid`, `softplus`), [`adam`] (the optimiser, its state apart from the
//! parameters), [`model`] (coarse + fine model and the [`Engine`]: logical workers, each with its own
//! batch share, generator and gradient, so that results depend on the worker count, not on the threads), [`engine`] ([`AnyEngine`]: an engine of whichever field a config or checkpoint names),
//! [`checkpoint`] and [`metrics`].
//!
//! Runs, as the command line makes them: [`train`] (a [`Trainer`] from [`TrainOptions`] and a
//! [`TrainingSet`]: resume, checkpoints, validation renders, `progress.csv`, `config.json`, progress
//! through `cairn_core::Progress`, a [`TrainReport`]) and [`views`] ([`render_views`]: render and score
//! held-out [`View`]s into `metrics.json`; [`Circle`] and [`render_orbit`]: novel views around the scene).
//! Image files are encoded by the caller through an [`ImageWriter`]; everything else a run writes goes to
//! a temporary file renamed into place.
//!
//! Conventions are Cairn's (`cairn-core`): poses `cam_from_world`, camera x right / y down / z forward,
//! pixel centres at `i + 0.5`. Images are row-major RGB `f32` in `[0, 1]`. Every random choice is seeded.

pub mod adam;
pub mod checkpoint;
pub mod encoding;
pub mod engine;
mod error;
pub mod fastmath;
pub mod field;
mod files;
pub mod gemm;
pub mod hash_field;
pub mod hash_grid;
mod march;
pub mod metrics;
pub mod mlp;
pub mod model;
pub mod occupancy;
pub mod rays;
pub mod render;
pub mod sampler;
pub mod sh;
pub mod train;
pub mod views;

pub use adam::{AdamConfig, AdamState};
pub use checkpoint::Checkpoint;
pub use engine::{AnyEngine, Sampling};
pub use error::NerfError;
pub use field::{Field, MlpPreset, VanillaConfig, VanillaField};
pub use hash_field::{HashField, HashFieldConfig};
pub use hash_grid::{HashGrid, HashGridConfig};
pub use model::{Engine, MarchConfig, ModelKind, NerfConfig, NerfModel, SamplerKind, StepStats};
pub use occupancy::{OccupancyConfig, OccupancyGrid};
pub use rays::{PixelRays, RaySource, Rays, StoredRays, TrainRay, camera_rays, look_at};
pub use render::RayOutput;
pub use train::{TrainOptions, TrainReport, Trainer, TrainingSet};
pub use views::{
    Circle, ImageWriter, NoImages, OrbitOptions, RenderReport, View, ViewScore, orbit_cameras,
    render_orbit, render_views,
};
