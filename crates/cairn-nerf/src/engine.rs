//! [`AnyEngine`]: an [`Engine`] of whichever field a config or a checkpoint names, so that callers
//! (training runs, rendering, the command line) need not be generic over the field.

use std::fmt;

use cairn_core::{Camera, Rigid3};

use crate::checkpoint::Checkpoint;
use crate::field::VanillaField;
use crate::hash_field::HashField;
use crate::model::{Engine, ModelKind, NerfConfig, NerfModel, StepStats};
use crate::occupancy::OccupancyGrid;
use crate::rays::{RaySource, Rays, camera_rays};
use crate::{Field, NerfError};

/// An engine of the hash-grid or of the vanilla field.
pub enum AnyEngine {
    Hash(Engine<HashField>),
    Vanilla(Engine<VanillaField>),
}

/// Runs `$body` with `$e` bound to the engine, whichever field it has.
macro_rules! with_engine {
    ($self:expr, $e:ident => $body:expr) => {
        match $self {
            AnyEngine::Hash($e) => $body,
            AnyEngine::Vanilla($e) => $body,
        }
    };
}

/// How a model places its samples along rays, as a run reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampling {
    /// The occupancy sampler: a fixed number of samples per step, marched through the grid.
    Marching {
        samples_per_step: usize,
        resolution: usize,
        cascades: usize,
    },
    /// Stratified and importance samples, this many per ray.
    PerRay { samples: usize },
}

impl fmt::Display for Sampling {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Sampling::Marching {
                samples_per_step,
                resolution,
                cascades,
            } => write!(
                f,
                "{samples_per_step} samples per step marched through a {resolution}³ × {cascades} occupancy grid"
            ),
            Sampling::PerRay { samples } => write!(f, "{samples} samples per ray"),
        }
    }
}

impl AnyEngine {
    /// A freshly initialised model of the kind `config.model` names, with its optimiser.
    pub fn new(config: NerfConfig) -> Result<Self, NerfError> {
        Ok(match config.model {
            ModelKind::Hash => AnyEngine::Hash(Engine::new(NerfModel::hash(config)?)),
            ModelKind::Vanilla => AnyEngine::Vanilla(Engine::new(NerfModel::vanilla(config)?)),
        })
    }

    /// The number of parameters of the model `config` describes (without building an engine's
    /// workers).
    pub fn num_params_of(config: &NerfConfig) -> Result<usize, NerfError> {
        Ok(match config.model {
            ModelKind::Hash => NerfModel::hash(config.clone())?.num_params(),
            ModelKind::Vanilla => NerfModel::vanilla(config.clone())?.num_params(),
        })
    }

    /// The model a checkpoint holds, with its optimiser state and occupancy grid, configured by the
    /// checkpoint's config (which a caller may change first where it does not alter the parameters, such
    /// as the samples per ray for rendering).
    pub fn from_checkpoint(checkpoint: Checkpoint) -> Result<Self, NerfError> {
        let mut engine = Self::new(checkpoint.config.clone())?;
        checkpoint.check_compatible(engine.config(), engine.num_params())?;
        engine.restore(checkpoint)?;
        Ok(engine)
    }

    fn restore(&mut self, checkpoint: Checkpoint) -> Result<(), NerfError> {
        with_engine!(self, e => restore(e, checkpoint))
    }

    pub fn config(&self) -> &NerfConfig {
        with_engine!(self, e => &e.model.config)
    }

    /// Training steps taken.
    pub fn step(&self) -> u64 {
        with_engine!(self, e => e.step())
    }

    pub fn num_params(&self) -> usize {
        with_engine!(self, e => e.model.num_params())
    }

    pub fn occupancy(&self) -> Option<&OccupancyGrid> {
        with_engine!(self, e => e.occupancy.as_ref())
    }

    pub fn sampling(&self) -> Sampling {
        let c = self.config();
        match self.occupancy() {
            Some(grid) => Sampling::Marching {
                samples_per_step: c.march.samples_per_step,
                resolution: grid.config.resolution,
                cascades: grid.config.cascades,
            },
            None => Sampling::PerRay {
                samples: with_engine!(self, e => e.model.samples_per_ray()),
            },
        }
    }

    /// One training step ([`Engine::train_step_from`]).
    pub fn train_step<S: RaySource>(&mut self, rays: &S, pool: Option<&[u32]>) -> StepStats {
        with_engine!(self, e => e.train_step_from(rays, pool))
    }

    /// The density and colour rendering sees at world points ([`Engine::query`]).
    pub fn query(&self, positions: &[[f32; 3]], dirs: &[[f32; 3]]) -> (Vec<f32>, Vec<[f32; 3]>) {
        with_engine!(self, e => e.query(positions, dirs))
    }

    /// The half-size of the box `[-b, b]³` that holds the scene: the data's bound, else the hash field's.
    pub fn scene_bound(&self) -> f32 {
        let c = self.config();
        c.scene_bound.unwrap_or(c.hash.bound)
    }

    /// The image `camera` at `cam_from_world` sees: row-major RGB, `width × height × 3`.
    pub fn render_image(&mut self, camera: &Camera, cam_from_world: &Rigid3) -> Vec<f32> {
        let c = self.config();
        let mut rays = Rays::default();
        camera_rays(
            camera,
            cam_from_world,
            c.near,
            c.far,
            c.scene_bound,
            &mut rays,
        );
        let out = with_engine!(self, e => e.render(&rays));
        out.iter().flat_map(|o| o.rgb).collect()
    }

    /// The model and its optimiser as a checkpoint, with `elapsed_s` seconds of training.
    pub fn checkpoint(&self, elapsed_s: f64) -> Checkpoint {
        with_engine!(self, e => Checkpoint {
            config: e.model.config.clone(),
            params: e.model.params.clone(),
            adam: e.adam.clone(),
            elapsed_s,
            occupancy: e.occupancy.as_ref().map(|g| g.values().to_vec()),
        })
    }
}

/// Puts a checkpoint's parameters, optimiser state and occupancy grid into `engine`.
fn restore<F: Field>(engine: &mut Engine<F>, checkpoint: Checkpoint) -> Result<(), NerfError> {
    engine.model.params = checkpoint.params;
    engine.adam = checkpoint.adam;
    match (engine.occupancy.as_mut(), checkpoint.occupancy) {
        (Some(grid), Some(values)) => grid.set_values(&values),
        (Some(_), None) => Err(NerfError::Checkpoint {
            what: "occupancy",
            message: "the checkpoint has no occupancy grid, but its model marches through one"
                .into(),
        }),
        _ => Ok(()),
    }
}
