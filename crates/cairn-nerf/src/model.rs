//! The coarse-and-fine model and the engine that runs it: [`NerfConfig::workers`] logical workers, each
//! with its own preallocated buffers, gradient vector, random generator and share of a batch, processing
//! it in chunks of rays. Rayon's threads run the workers and the gradients are summed in worker order, so
//! a step's result depends on the seed and the worker count, never on which thread ran which worker.
//!
//! The worker count defaults to the thread count: each worker's gradient is as large as the parameters
//! (49 MB for the default hash grid), and Adam sums them all every step, so workers beyond the threads
//! cost memory bandwidth (15 % slower with 8 workers on 2 threads). A fixed count makes runs on different
//! thread counts give the same bits.

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::NerfError;
use crate::adam::{AdamConfig, AdamState};
use crate::field::{Field, VanillaConfig, VanillaField};
use crate::hash_field::{HashField, HashFieldConfig};
use crate::march::MarchBufs;
use crate::occupancy::{OccupancyConfig, OccupancyGrid};
use crate::rays::{RaySource, Rays, StoredRays};
use crate::render::{RayOutput, render_ray, render_ray_backward};
use crate::sampler::{importance, merge_sorted, stratified};

/// The field a model is made of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// Instant-NGP's multiresolution hash grid and tiny MLPs (the default: far faster to train).
    #[default]
    Hash,
    /// NeRF's positional encoding and MLP.
    Vanilla,
}

impl ModelKind {
    pub const ALL: [ModelKind; 2] = [ModelKind::Hash, ModelKind::Vanilla];

    /// The name in configs and on the command line (`hash`, `vanilla`).
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Hash => "hash",
            ModelKind::Vanilla => "vanilla",
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ModelKind {
    type Err = NerfError;

    fn from_str(s: &str) -> Result<Self, NerfError> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let known: Vec<_> = Self::ALL.iter().map(|k| k.name()).collect();
                NerfError::config(
                    "model",
                    format!("unknown model `{s}` (known: {})", known.join(", ")),
                )
            })
    }
}

/// Where along a ray the field is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SamplerKind {
    /// NeRF's: stratified samples for the coarse pass, importance samples from its weights for the fine.
    Hierarchical,
    /// Instant-NGP's: one field, samples marched through an [`OccupancyGrid`]'s occupied cells until the
    /// transmittance vanishes, and a fixed number of samples per step (the rays adapt).
    Occupancy,
}

/// Settings of [`SamplerKind::Occupancy`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MarchConfig {
    /// Samples one training step trains on: it draws rays until their samples reach this.
    pub samples_per_step: usize,
    /// At most this many samples per ray (Instant-NGP's 1024 steps across the box).
    pub max_samples_per_ray: usize,
    /// The step grows as `t · cone_angle` (0: a constant step, for bounded scenes; 1/256 for unbounded).
    pub cone_angle: f32,
    /// A ray stops once its transmittance falls below this (early ray termination).
    pub min_transmittance: f32,
    /// Samples per field evaluation in a worker: bounds its activation buffers.
    pub chunk_samples: usize,
}

impl Default for MarchConfig {
    fn default() -> Self {
        Self {
            samples_per_step: 1 << 16,
            max_samples_per_ray: 1024,
            cone_angle: 0.0,
            min_transmittance: 1e-4,
            chunk_samples: 2048,
        }
    }
}

/// Everything that defines a model and its training; stored in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NerfConfig {
    /// The field's kind.
    pub model: ModelKind,
    /// The vanilla field's settings.
    pub field: VanillaConfig,
    /// The hash-grid field's settings (its `bound` is replaced by `scene_bound` when the data give one).
    pub hash: HashFieldConfig,
    /// Stratified samples per ray (the coarse pass).
    pub n_coarse: usize,
    /// Importance samples per ray added for the fine pass (0: coarse only).
    pub n_fine: usize,
    /// One field for both passes (mip-NeRF's choice) instead of the paper's separate coarse and fine
    /// fields: the fine pass reuses the coarse samples' outputs and evaluates only the importance
    /// samples, so a ray costs `n_coarse + n_fine` evaluations instead of `2 n_coarse + n_fine`, and the
    /// coarse pass, trained by both losses, places the importance samples with the fine field's detail.
    pub shared_field: bool,
    pub near: f32,
    pub far: f32,
    /// Half-size of the scene box rays are clipped to, when known.
    pub scene_bound: Option<f32>,
    pub background: [f32; 3],
    pub adam: AdamConfig,
    pub batch_rays: usize,
    /// Rays per worker chunk: bounds the activation buffers (chunk × samples × width floats). Small
    /// enough that a layer's activations stay near the L2 cache (16 rays × 64 samples × 256 floats = 1 MiB).
    pub chunk_rays: usize,
    pub seed: u64,
    /// The downscale factor of the training images (so rendering defaults to the same size).
    pub downscale: u32,
    pub sampler: SamplerKind,
    pub march: MarchConfig,
    pub occupancy: OccupancyConfig,
    /// Train on a random background colour per ray (composited through the pixels' opacity), so that
    /// the field cannot paint the data's background into empty space (Instant-NGP's choice for RGBA).
    pub random_background: bool,
    /// Logical workers a batch is split among (see the module's documentation): the results depend on
    /// it, the thread count only sets how many run at once. 0: one per thread of the rayon pool the
    /// [`Engine`] is made in (what checkpoints written before this field existed did).
    pub workers: usize,
}

impl Default for NerfConfig {
    fn default() -> Self {
        Self {
            // NerfConfig's defaults are the NeRF paper's model, and a checkpoint written before the hash
            // field existed has no `model`: it is vanilla. Training's default is `ModelKind::default()`.
            model: ModelKind::Vanilla,
            field: VanillaConfig::default(),
            hash: HashFieldConfig::default(),
            n_coarse: 64,
            n_fine: 128,
            shared_field: false,
            near: 2.0,
            far: 6.0,
            scene_bound: None,
            background: [1.0, 1.0, 1.0],
            adam: AdamConfig::default(),
            batch_rays: 1024,
            chunk_rays: 16,
            seed: 0,
            downscale: 1,
            sampler: SamplerKind::Hierarchical,
            march: MarchConfig::default(),
            occupancy: OccupancyConfig::default(),
            random_background: false,
            workers: 0,
        }
    }
}

impl NerfConfig {
    pub fn validate(&self) -> Result<(), NerfError> {
        if self.n_coarse < 3 {
            return Err(NerfError::config(
                "n_coarse",
                "need at least 3 samples per ray",
            ));
        }
        if !(self.near >= 0.0 && self.far > self.near) {
            return Err(NerfError::config(
                "near",
                format!("need 0 <= near < far, got {} and {}", self.near, self.far),
            ));
        }
        if self.batch_rays == 0 || self.chunk_rays == 0 {
            return Err(NerfError::config(
                "batch_rays",
                "batch and chunk sizes must be positive",
            ));
        }
        if self.field.width < 2 || self.field.pos_bands > 20 || self.field.dir_bands > 20 {
            return Err(NerfError::config(
                "field",
                "width must be ≥ 2 and at most 20 bands",
            ));
        }
        if self.sampler == SamplerKind::Occupancy {
            self.occupancy.validate()?;
            let m = &self.march;
            if !self.shared_field {
                return Err(NerfError::config(
                    "shared_field",
                    "the occupancy sampler trains one field: set shared_field",
                ));
            }
            if m.samples_per_step == 0
                || m.max_samples_per_ray == 0
                || m.chunk_samples < m.max_samples_per_ray
            {
                return Err(NerfError::config(
                    "march",
                    "samples per step and per ray must be positive, and chunk_samples at least max_samples_per_ray",
                ));
            }
            if !(m.cone_angle >= 0.0 && m.min_transmittance >= 0.0 && m.min_transmittance < 1.0) {
                return Err(NerfError::config(
                    "march",
                    "cone_angle must be ≥ 0 and min_transmittance in [0, 1)",
                ));
            }
        }
        if self.adam.lr.is_nan() || self.adam.lr <= 0.0 {
            return Err(NerfError::config(
                "adam.lr",
                "learning rate must be positive",
            ));
        }
        Ok(())
    }
}

/// Coarse and fine fields and their parameters (coarse first, then fine, in one vector; only the coarse
/// field's with [`NerfConfig::shared_field`], which both passes then evaluate).
pub struct NerfModel<F: Field> {
    pub config: NerfConfig,
    pub coarse: F,
    pub fine: F,
    pub params: Vec<f32>,
}

impl NerfModel<VanillaField> {
    /// A vanilla model with freshly initialised parameters.
    pub fn vanilla(config: NerfConfig) -> Result<Self, NerfError> {
        config.validate()?;
        let coarse = VanillaField::new(config.field.clone());
        let fine = VanillaField::new(config.field.clone());
        Ok(Self::new(config, coarse, fine))
    }
}

impl NerfModel<HashField> {
    /// A hash-grid model with freshly initialised parameters.
    pub fn hash(config: NerfConfig) -> Result<Self, NerfError> {
        config.validate()?;
        let mut field = config.hash.clone();
        if let Some(b) = config.scene_bound {
            field.bound = b;
        }
        if config.sampler == SamplerKind::Occupancy {
            // The field covers the occupancy grid's outermost cascade, with its finest level as fine
            // there as it would be in the innermost (Instant-NGP scales it by the scene's size).
            let scale = 1u32 << (config.occupancy.cascades.clamp(1, 8) - 1);
            field.bound *= scale as f32;
            field.grid.finest_resolution = field.grid.finest_resolution.saturating_mul(scale);
        }
        let coarse = HashField::new(field.clone())?;
        let fine = HashField::new(field)?;
        Ok(Self::new(config, coarse, fine))
    }
}

impl<F: Field> NerfModel<F> {
    pub fn new(config: NerfConfig, coarse: F, fine: F) -> Self {
        let nc = coarse.num_params();
        let nf = if config.shared_field {
            0
        } else {
            fine.num_params()
        };
        let mut params = vec![0.0; nc + nf];
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        coarse.init_params(&mut params[..nc], &mut rng);
        if nf > 0 {
            fine.init_params(&mut params[nc..], &mut rng);
        }
        Self {
            config,
            coarse,
            fine,
            params,
        }
    }

    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// The coarse and the fine pass's parameters (the same slice for a shared field).
    fn split(&self) -> (&[f32], &[f32]) {
        if self.config.shared_field {
            (&self.params, &self.params)
        } else {
            self.params.split_at(self.coarse.num_params())
        }
    }

    /// Samples evaluated per ray (coarse plus fine pass).
    pub fn samples_per_ray(&self) -> usize {
        let c = &self.config;
        match (c.n_fine, c.shared_field) {
            (0, _) => c.n_coarse,
            (nf, true) => c.n_coarse + nf,
            (nf, false) => 2 * c.n_coarse + nf,
        }
    }
}

/// The buffers of one logical worker.
pub struct Worker<F: Field> {
    pub(crate) cws: F::Workspace,
    fws: F::Workspace,
    pass_c: Pass,
    /// The fine pass's merged samples (coarse and importance, sorted along each ray).
    pass_f: Pass,
    /// A shared field's importance samples alone (the only new evaluations of its fine pass).
    pass_i: Pass,
    /// Per merged sample of a shared field: its coarse index `j < n_coarse` in the ray, or
    /// `n_coarse + k` for importance sample `k`.
    src: Vec<u32>,
    t_imp: Vec<f32>,
    cdf: Vec<f32>,
    pub grads: Vec<f32>,
    /// Sums of squared colour errors (over rays and channels) since the last reset.
    pub sse_coarse: f64,
    pub sse_fine: f64,
    /// The occupancy sampler's buffers (empty for the hierarchical one).
    pub(crate) march: MarchBufs,
}

/// Per-sample buffers of one pass for a chunk of rays, column-major with leading dimension `cap`.
struct Pass {
    t: Vec<f32>,
    pos: Vec<f32>,
    dir: Vec<f32>,
    sigma: Vec<f32>,
    rgb: Vec<f32>,
    w: Vec<f32>,
    d_sigma: Vec<f32>,
    d_rgb: Vec<f32>,
    out: Vec<RayOutput>,
}

impl Pass {
    fn new(rays: usize, spr: usize) -> Self {
        let cap = rays * spr;
        Self {
            t: vec![0.0; cap],
            pos: vec![0.0; 3 * cap],
            dir: vec![0.0; 3 * cap],
            sigma: vec![0.0; cap],
            rgb: vec![0.0; 3 * cap],
            w: vec![0.0; cap],
            d_sigma: vec![0.0; cap],
            d_rgb: vec![0.0; 3 * cap],
            out: vec![RayOutput::default(); rays],
        }
    }

    /// Positions and directions of `r` rays with `s` samples each, from the `t` already written.
    fn fill_points(&mut self, rays: &RaySlice, r: usize, s: usize) {
        let n = r * s;
        for ray in 0..r {
            let o = rays.origins[ray];
            let d = rays.dirs[ray];
            for c in 0..3 {
                let pos = &mut self.pos[c * n + ray * s..c * n + (ray + 1) * s];
                let ts = &self.t[ray * s..(ray + 1) * s];
                for (p, &t) in pos.iter_mut().zip(ts) {
                    *p = o[c] + t * d[c];
                }
                self.dir[c * n + ray * s..c * n + (ray + 1) * s].fill(d[c]);
            }
        }
    }

    fn render(&mut self, rays: &RaySlice, r: usize, s: usize, bg: [f32; 3]) {
        let n = r * s;
        for ray in 0..r {
            let sl = ray * s..(ray + 1) * s;
            let rgb = [
                &self.rgb[sl.start..sl.end],
                &self.rgb[n + sl.start..n + sl.end],
                &self.rgb[2 * n + sl.start..2 * n + sl.end],
            ];
            self.out[ray] = render_ray(
                &self.t[sl.clone()],
                rays.far[ray],
                &self.sigma[sl.clone()],
                rgb,
                bg,
                &mut self.w[sl],
            );
        }
    }

    /// Loss gradient of the rendered colours, backward through the renderer; returns the squared error.
    // One ray index addresses the outputs, the targets and the sample ranges together.
    #[allow(clippy::needless_range_loop)]
    fn backward_render(
        &mut self,
        rays: &RaySlice,
        target: &[[f32; 3]],
        r: usize,
        s: usize,
        bg: [f32; 3],
        scale: f32,
    ) -> f64 {
        let n = r * s;
        let mut sse = 0.0f64;
        let (d0, rest) = self.d_rgb[..3 * n].split_at_mut(n);
        let (d1, d2) = rest.split_at_mut(n);
        for ray in 0..r {
            let o = self.out[ray].rgb;
            let mut g = [0.0f32; 3];
            for c in 0..3 {
                let e = o[c] - target[ray][c];
                sse += (e * e) as f64;
                g[c] = 2.0 * scale * e;
            }
            let sl = ray * s..(ray + 1) * s;
            let rgb = [
                &self.rgb[sl.start..sl.end],
                &self.rgb[n + sl.start..n + sl.end],
                &self.rgb[2 * n + sl.start..2 * n + sl.end],
            ];
            render_ray_backward(
                &self.t[sl.clone()],
                rays.far[ray],
                rgb,
                bg,
                &self.w[sl.clone()],
                g,
                &mut self.d_sigma[sl.clone()],
                [&mut d0[sl.clone()], &mut d1[sl.clone()], &mut d2[sl]],
            );
        }
        sse
    }
}

/// Calls `visit(m, from_coarse, i)` for every merged sample `m` of `r` rays (see [`Worker::src`]), with
/// the pass it came from and its index in that pass's column-major buffers.
fn for_each_merged(
    src: &[u32],
    r: usize,
    nc: usize,
    nf: usize,
    mut visit: impl FnMut(usize, bool, usize),
) {
    let s = nc + nf;
    for (m, &o) in src[..r * s].iter().enumerate() {
        let (ray, o) = (m / s, o as usize);
        if o < nc {
            visit(m, true, ray * nc + o);
        } else {
            visit(m, false, ray * nf + o - nc);
        }
    }
}

/// Fills the fine pass's densities and colours (merged order) from the coarse and importance passes.
fn gather_merged(
    coarse: &Pass,
    imp: &Pass,
    src: &[u32],
    merged: &mut Pass,
    r: usize,
    nc: usize,
    nf: usize,
) {
    let (n_c, n_i, n_m) = (r * nc, r * nf, r * (nc + nf));
    for_each_merged(src, r, nc, nf, |m, from_c, i| {
        let (p, n) = if from_c { (coarse, n_c) } else { (imp, n_i) };
        merged.sigma[m] = p.sigma[i];
        for ch in 0..3 {
            merged.rgb[ch * n_m + m] = p.rgb[ch * n + i];
        }
    });
}

/// Sends the fine pass's gradients (merged order) back to the samples they came from: added to the
/// coarse pass's own (its samples feed both renders), written to the importance pass's.
fn scatter_merged(
    merged: &Pass,
    src: &[u32],
    coarse: &mut Pass,
    imp: &mut Pass,
    r: usize,
    nc: usize,
    nf: usize,
) {
    let (n_c, n_i, n_m) = (r * nc, r * nf, r * (nc + nf));
    for_each_merged(src, r, nc, nf, |m, from_c, i| {
        if from_c {
            coarse.d_sigma[i] += merged.d_sigma[m];
            for ch in 0..3 {
                coarse.d_rgb[ch * n_c + i] += merged.d_rgb[ch * n_m + m];
            }
        } else {
            imp.d_sigma[i] = merged.d_sigma[m];
            for ch in 0..3 {
                imp.d_rgb[ch * n_i + i] = merged.d_rgb[ch * n_m + m];
            }
        }
    });
}

/// A borrowed run of rays.
#[derive(Clone, Copy)]
pub struct RaySlice<'a> {
    pub origins: &'a [[f32; 3]],
    pub dirs: &'a [[f32; 3]],
    pub near: &'a [f32],
    pub far: &'a [f32],
}

impl<'a> RaySlice<'a> {
    pub fn of(rays: &'a Rays) -> Self {
        Self {
            origins: &rays.origins,
            dirs: &rays.dirs,
            near: &rays.near,
            far: &rays.far,
        }
    }

    pub fn len(&self) -> usize {
        self.origins.len()
    }

    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }

    pub fn range(&self, r: std::ops::Range<usize>) -> Self {
        Self {
            origins: &self.origins[r.clone()],
            dirs: &self.dirs[r.clone()],
            near: &self.near[r.clone()],
            far: &self.far[r],
        }
    }
}

impl<F: Field> Worker<F> {
    pub fn new(model: &NerfModel<F>) -> Self {
        let c = &model.config;
        let r = c.chunk_rays;
        if c.sampler == SamplerKind::Occupancy {
            let march = MarchBufs::new(&c.march);
            return Self {
                cws: model.coarse.workspace(march.field_capacity()),
                fws: model.fine.workspace(0),
                pass_c: Pass::new(0, 0),
                pass_f: Pass::new(0, 0),
                pass_i: Pass::new(0, 0),
                src: Vec::new(),
                t_imp: Vec::new(),
                cdf: Vec::new(),
                grads: vec![0.0; model.num_params()],
                sse_coarse: 0.0,
                sse_fine: 0.0,
                march,
            };
        }
        Self {
            cws: model.coarse.workspace(r * c.n_coarse),
            fws: model.fine.workspace(r * (c.n_coarse + c.n_fine)),
            pass_c: Pass::new(r, c.n_coarse),
            pass_f: Pass::new(r, c.n_coarse + c.n_fine),
            pass_i: Pass::new(if c.shared_field { r } else { 0 }, c.n_fine),
            src: vec![
                0;
                if c.shared_field {
                    r * (c.n_coarse + c.n_fine)
                } else {
                    0
                }
            ],
            t_imp: vec![0.0; c.n_fine],
            cdf: vec![0.0; c.n_coarse],
            grads: vec![0.0; model.num_params()],
            sse_coarse: 0.0,
            sse_fine: 0.0,
            march: MarchBufs::default(),
        }
    }

    /// Forward (and with `target`, backward) over one chunk of at most `chunk_rays` rays. Outputs are in
    /// the fine pass (or the coarse one when there is none); gradients of `scale · Σ |C - target|²` over
    /// both passes are added to `self.grads`.
    fn chunk(
        &mut self,
        model: &NerfModel<F>,
        rays: RaySlice,
        target: Option<&[[f32; 3]]>,
        mut rng: Option<&mut ChaCha8Rng>,
        scale: f32,
    ) {
        let c = &model.config;
        let r = rays.len();
        let (pc, pf) = model.split();
        let (nc, nf) = (c.n_coarse, c.n_fine);
        let bg = c.background;
        let nfc = model.coarse.num_params();
        // Coarse pass.
        for ray in 0..r {
            stratified(
                rays.near[ray],
                rays.far[ray],
                &mut self.pass_c.t[ray * nc..(ray + 1) * nc],
                rng.as_deref_mut(),
            );
        }
        let p = &mut self.pass_c;
        p.fill_points(&rays, r, nc);
        model.coarse.forward(
            pc,
            &mut self.cws,
            &p.pos,
            &p.dir,
            r * nc,
            &mut p.sigma,
            &mut p.rgb,
        );
        p.render(&rays, r, nc, bg);
        // Fine pass: importance samples from the coarse weights, merged with the coarse samples.
        let shared = c.shared_field;
        if nf > 0 {
            let s = nc + nf;
            for ray in 0..r {
                let tc = &self.pass_c.t[ray * nc..(ray + 1) * nc];
                importance(
                    tc,
                    &self.pass_c.w[ray * nc..(ray + 1) * nc],
                    &mut self.t_imp,
                    &mut self.cdf,
                    rng.as_deref_mut(),
                );
                let src = shared.then(|| &mut self.src[ray * s..(ray + 1) * s]);
                merge_sorted(
                    tc,
                    &self.t_imp,
                    &mut self.pass_f.t[ray * s..(ray + 1) * s],
                    src,
                );
                if shared {
                    self.pass_i.t[ray * nf..(ray + 1) * nf].copy_from_slice(&self.t_imp);
                }
            }
            if shared {
                let p = &mut self.pass_i;
                p.fill_points(&rays, r, nf);
                model.fine.forward(
                    pf,
                    &mut self.fws,
                    &p.pos,
                    &p.dir,
                    r * nf,
                    &mut p.sigma,
                    &mut p.rgb,
                );
                gather_merged(
                    &self.pass_c,
                    &self.pass_i,
                    &self.src,
                    &mut self.pass_f,
                    r,
                    nc,
                    nf,
                );
            } else {
                let p = &mut self.pass_f;
                p.fill_points(&rays, r, s);
                model.fine.forward(
                    pf,
                    &mut self.fws,
                    &p.pos,
                    &p.dir,
                    r * s,
                    &mut p.sigma,
                    &mut p.rgb,
                );
            }
            self.pass_f.render(&rays, r, s, bg);
        }
        let Some(target) = target else { return };
        let s = nc + nf;
        if nf > 0 {
            self.sse_fine += self.pass_f.backward_render(&rays, target, r, s, bg, scale);
        }
        let sse = self.pass_c.backward_render(&rays, target, r, nc, bg, scale);
        self.sse_coarse += sse;
        if nf == 0 {
            self.sse_fine += sse;
        }
        if shared && nf > 0 {
            scatter_merged(
                &self.pass_f,
                &self.src,
                &mut self.pass_c,
                &mut self.pass_i,
                r,
                nc,
                nf,
            );
            let g = &mut self.grads[..];
            let p = &self.pass_i;
            model
                .fine
                .backward(pf, &mut self.fws, r * nf, &p.d_sigma, &p.d_rgb, g);
            let p = &self.pass_c;
            model
                .coarse
                .backward(pc, &mut self.cws, r * nc, &p.d_sigma, &p.d_rgb, g);
            return;
        }
        let (gc, gf) = self.grads.split_at_mut(nfc);
        if nf > 0 {
            let p = &self.pass_f;
            model
                .fine
                .backward(pf, &mut self.fws, r * s, &p.d_sigma, &p.d_rgb, gf);
        }
        let p = &self.pass_c;
        model
            .coarse
            .backward(pc, &mut self.cws, r * nc, &p.d_sigma, &p.d_rgb, gc);
    }

    fn outputs(&self, model: &NerfModel<F>, r: usize) -> &[RayOutput] {
        if model.config.n_fine > 0 {
            &self.pass_f.out[..r]
        } else {
            &self.pass_c.out[..r]
        }
    }
}

/// Statistics of one training step.
#[derive(Clone, Copy, Debug)]
pub struct StepStats {
    pub loss: f64,
    /// PSNR of the fine pass on this batch.
    pub psnr: f64,
    /// Samples trained on (forward and backward).
    pub samples: u64,
    /// Rays trained on.
    pub rays: u64,
    /// Densities evaluated while marching to find where rays end (occupancy sampler; 0 otherwise).
    pub marched: u64,
}

/// A model with its optimiser and its [`NerfConfig::workers`] logical workers.
pub struct Engine<F: Field> {
    pub model: NerfModel<F>,
    pub adam: AdamState,
    /// The occupancy sampler's grid (`None` for the hierarchical sampler).
    pub occupancy: Option<OccupancyGrid>,
    pub(crate) workers: Vec<Worker<F>>,
    batch: Rays,
    batch_target: Vec<[f32; 3]>,
}

impl<F: Field> Engine<F> {
    /// # Panics
    /// When the occupancy grid's settings are invalid (checked by [`NerfConfig::validate`] first).
    pub fn new(model: NerfModel<F>) -> Self {
        let n = match model.config.workers {
            0 => rayon::current_num_threads(),
            n => n,
        };
        let workers = (0..n).map(|_| Worker::new(&model)).collect();
        let adam = AdamState::new(model.num_params());
        let c = &model.config;
        let b = c.batch_rays;
        let occupancy = (c.sampler == SamplerKind::Occupancy).then(|| {
            OccupancyGrid::new(c.occupancy.clone(), c.scene_bound.unwrap_or(c.hash.bound))
                .expect("occupancy settings validated with the config")
        });
        Self {
            model,
            adam,
            occupancy,
            workers,
            batch: Rays {
                origins: Vec::with_capacity(b),
                dirs: Vec::with_capacity(b),
                near: Vec::with_capacity(b),
                far: Vec::with_capacity(b),
            },
            batch_target: Vec::with_capacity(b),
        }
    }

    pub fn step(&self) -> u64 {
        self.adam.step
    }

    /// One step of Adam on a batch drawn from `rays` (all with `near < far`) and their colours, or only
    /// from the rays listed in `pool`. The batch depends only on the seed and the step number, so a
    /// resumed run draws the same batches.
    pub fn train_step(
        &mut self,
        rays: &Rays,
        colors: &[[f32; 3]],
        pool: Option<&[u32]>,
    ) -> StepStats {
        self.train_step_from(&StoredRays { rays, colors }, pool)
    }

    /// [`Engine::train_step`] on the rays of any [`RaySource`] (all with `near < far`).
    pub fn train_step_from<S: RaySource>(&mut self, source: &S, pool: Option<&[u32]>) -> StepStats {
        if self.occupancy.is_some() {
            return self.march_step(source, pool);
        }
        let cfg = &self.model.config;
        let b = cfg.batch_rays;
        let step = self.adam.step;
        let mut rng =
            ChaCha8Rng::seed_from_u64(cfg.seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        self.batch.origins.clear();
        self.batch.dirs.clear();
        self.batch.near.clear();
        self.batch.far.clear();
        self.batch_target.clear();
        for _ in 0..b {
            let i = match pool {
                Some(p) => p[rng.random_range(0..p.len())] as usize,
                None => rng.random_range(0..source.len()),
            };
            let ray = source.ray(i);
            self.batch.origins.push(ray.origin);
            self.batch.dirs.push(ray.dir);
            self.batch.near.push(ray.near);
            self.batch.far.push(ray.far);
            self.batch_target.push(ray.color);
        }
        let scale = 1.0 / (3.0 * b as f32);
        let nw = self.workers.len();
        let per = b.div_ceil(nw);
        let model = &self.model;
        let batch = RaySlice::of(&self.batch);
        let target = &self.batch_target;
        let base_seed = rng.random::<u64>();
        // The gradients are zero: Adam's update leaves them so.
        self.workers.par_iter_mut().enumerate().for_each(|(wi, w)| {
            w.sse_coarse = 0.0;
            w.sse_fine = 0.0;
            let mut wrng = ChaCha8Rng::seed_from_u64(
                base_seed ^ (wi as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03),
            );
            let (lo, hi) = ((wi * per).min(b), ((wi + 1) * per).min(b));
            let mut s = lo;
            while s < hi {
                let e = (s + model.config.chunk_rays).min(hi);
                w.chunk(
                    model,
                    batch.range(s..e),
                    Some(&target[s..e]),
                    Some(&mut wrng),
                    scale,
                );
                s = e;
            }
        });
        let (sse_c, sse_f) = self
            .workers
            .iter()
            .fold((0.0, 0.0), |(c, f), w| (c + w.sse_coarse, f + w.sse_fine));
        let mut grads: Vec<&mut [f32]> =
            self.workers.iter_mut().map(|w| &mut w.grads[..]).collect();
        self.adam.update(
            &self.model.config.adam,
            &mut self.model.params,
            &mut grads,
            1.0,
        );
        let denom = 3.0 * b as f64;
        let loss = if self.model.config.n_fine > 0 {
            (sse_c + sse_f) / denom
        } else {
            sse_c / denom
        };
        StepStats {
            loss,
            psnr: psnr_from_mse(sse_f / denom),
            samples: (b * self.model.samples_per_ray()) as u64,
            rays: b as u64,
            marched: 0,
        }
    }

    /// The density and colour that rendering sees at world points (`positions`, looked at along the unit
    /// `dirs`): the fine field's, or the only field's; zero density where the occupancy grid (when there
    /// is one) marks the space empty, since rendering skips it. Runs on rayon's threads.
    pub fn query(&self, positions: &[[f32; 3]], dirs: &[[f32; 3]]) -> (Vec<f32>, Vec<[f32; 3]>) {
        debug_assert_eq!(positions.len(), dirs.len());
        let model = &self.model;
        let (pc, pf) = model.split();
        let (field, params) = if model.config.n_fine > 0 {
            (&model.fine, pf)
        } else {
            (&model.coarse, pc)
        };
        // Not `self` in the tasks: the workers' buffers are not `Sync`.
        let occupancy = self.occupancy.as_ref();
        // Each parallel task owns its buffers (a workspace per task, reused over its field batches).
        const BATCH: usize = 4096;
        const TASK: usize = 16 * BATCH;
        let n = positions.len();
        let mut sigma = vec![0.0f32; n];
        let mut rgb = vec![[0.0f32; 3]; n];
        sigma
            .par_chunks_mut(TASK)
            .zip(rgb.par_chunks_mut(TASK))
            .enumerate()
            .for_each(|(ti, (s_task, c_task))| {
                let mut ws = field.workspace(BATCH);
                let mut pos = vec![0.0f32; 3 * BATCH];
                let mut dir = vec![0.0f32; 3 * BATCH];
                let mut col = vec![0.0f32; 3 * BATCH];
                for (bi, (s_out, c_out)) in s_task
                    .chunks_mut(BATCH)
                    .zip(c_task.chunks_mut(BATCH))
                    .enumerate()
                {
                    let lo = ti * TASK + bi * BATCH;
                    let m = s_out.len();
                    // The fields take column-major batches: all x, then all y, then all z.
                    for k in 0..m {
                        for a in 0..3 {
                            pos[a * m + k] = positions[lo + k][a];
                            dir[a * m + k] = dirs[lo + k][a];
                        }
                    }
                    field.forward(
                        params,
                        &mut ws,
                        &pos[..3 * m],
                        &dir[..3 * m],
                        m,
                        s_out,
                        &mut col[..3 * m],
                    );
                    for k in 0..m {
                        c_out[k] = [col[k], col[m + k], col[2 * m + k]];
                        if occupancy.is_some_and(|g| !g.occupied(positions[lo + k])) {
                            s_out[k] = 0.0;
                        }
                    }
                }
            });
        (sigma, rgb)
    }

    /// Renders `rays` (deterministic samples); rays with `near >= far` get the background.
    pub fn render(&mut self, rays: &Rays) -> Vec<RayOutput> {
        let bg = self.model.config.background;
        let empty = RayOutput {
            rgb: bg,
            depth: 0.0,
            opacity: 0.0,
        };
        let mut out = vec![empty; rays.len()];
        if self.occupancy.is_some() {
            self.march_render(rays, &mut out);
            return out;
        }
        let valid: Vec<usize> = (0..rays.len())
            .filter(|&i| rays.near[i] < rays.far[i])
            .collect();
        let compact = Rays {
            origins: valid.iter().map(|&i| rays.origins[i]).collect(),
            dirs: valid.iter().map(|&i| rays.dirs[i]).collect(),
            near: valid.iter().map(|&i| rays.near[i]).collect(),
            far: valid.iter().map(|&i| rays.far[i]).collect(),
        };
        let nv = valid.len();
        let nw = self.workers.len();
        let per = nv.div_ceil(nw.max(1)).max(1);
        let model = &self.model;
        let cr = model.config.chunk_rays;
        let all = RaySlice::of(&compact);
        let mut compact_out = vec![empty; nv];
        self.workers
            .par_iter_mut()
            .zip(compact_out.par_chunks_mut(per))
            .enumerate()
            .for_each(|(wi, (w, dst))| {
                let lo = wi * per;
                let mut s = 0;
                while s < dst.len() {
                    let e = (s + cr).min(dst.len());
                    w.chunk(model, all.range(lo + s..lo + e), None, None, 0.0);
                    dst[s..e].copy_from_slice(w.outputs(model, e - s));
                    s = e;
                }
            });
        for (k, &i) in valid.iter().enumerate() {
            out[i] = compact_out[k];
        }
        out
    }
}

pub fn psnr_from_mse(mse: f64) -> f64 {
    -10.0 * mse.max(1e-12).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `query` batches points over tasks and field calls; every point must get what one call of the
    /// rendering field gives for it alone, including the last partial batch.
    #[test]
    fn query_matches_the_field_point_by_point() {
        let config = NerfConfig {
            field: VanillaConfig {
                width: 16,
                pos_bands: 3,
                dir_bands: 2,
                ..VanillaConfig::default()
            },
            n_coarse: 8,
            n_fine: 8,
            seed: 5,
            ..NerfConfig::default()
        };
        let engine = Engine::new(NerfModel::vanilla(config).unwrap());
        let n = 16 * 4096 + 4096 + 7;
        let positions: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let t = i as f32 * 1e-4;
                [t.sin(), (2.0 * t).cos(), t.fract() - 0.5]
            })
            .collect();
        let dirs = vec![[0.0, 0.0, 1.0]; n];
        let (sigma, rgb) = engine.query(&positions, &dirs);
        let model = &engine.model;
        let (_, pf) = model.split();
        let mut ws = model.fine.workspace(1);
        for i in [0, 4095, 4096, 16 * 4096, n - 1] {
            let (mut s, mut c) = ([0.0f32], [0.0f32; 3]);
            let p = positions[i];
            model
                .fine
                .forward(pf, &mut ws, &p, &[0.0, 0.0, 1.0], 1, &mut s, &mut c);
            assert!((s[0] - sigma[i]).abs() <= 1e-4 * s[0].abs().max(1.0), "{i}");
            for a in 0..3 {
                assert!((c[a] - rgb[i][a]).abs() < 1e-4, "{i}");
            }
        }
    }

    /// A shared field's fine pass reuses the coarse outputs, so its gradient must equal what a two-field
    /// model whose halves hold the same parameters gives summed over both halves, with the same colours.
    #[test]
    fn shared_field_gradient_is_the_sum_of_both_passes() {
        let two_cfg = NerfConfig {
            field: VanillaConfig {
                width: 16,
                pos_bands: 3,
                dir_bands: 2,
                ..VanillaConfig::default()
            },
            n_coarse: 8,
            n_fine: 8,
            near: 1.0,
            far: 4.0,
            chunk_rays: 6,
            seed: 3,
            ..NerfConfig::default()
        };
        let mut shared = NerfModel::vanilla(NerfConfig {
            shared_field: true,
            ..two_cfg.clone()
        })
        .unwrap();
        let mut two = NerfModel::vanilla(two_cfg).unwrap();
        // f32 products: bf16 would round the coarse samples' summed output gradients differently from
        // the two fields' separate ones.
        for f in [
            &mut shared.coarse,
            &mut shared.fine,
            &mut two.coarse,
            &mut two.fine,
        ] {
            f.mlp.backend = crate::gemm::Backend::F32;
        }
        let n = shared.num_params();
        assert_eq!(two.num_params(), 2 * n);
        assert_eq!(shared.samples_per_ray(), 16);
        assert_eq!(two.samples_per_ray(), 24);
        two.params[..n].copy_from_slice(&shared.params);
        two.params[n..].copy_from_slice(&shared.params);

        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut rays = Rays::default();
        let mut target = Vec::new();
        for _ in 0..6 {
            let o = [
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                -2.5f32,
            ];
            let d = [
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
                1.0f32,
            ];
            let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            rays.origins.push(o);
            rays.dirs.push([d[0] / l, d[1] / l, d[2] / l]);
            rays.near.push(1.0);
            rays.far.push(4.0);
            target.push([rng.random(), rng.random(), rng.random()]);
        }
        let (mut ws, mut wt) = (Worker::new(&shared), Worker::new(&two));
        let slice = RaySlice::of(&rays);
        ws.chunk(&shared, slice, Some(&target), None, 0.25);
        wt.chunk(&two, slice, Some(&target), None, 0.25);
        for (a, b) in ws.outputs(&shared, 6).iter().zip(wt.outputs(&two, 6)) {
            for c in 0..3 {
                assert!((a.rgb[c] - b.rgb[c]).abs() < 1e-5, "{a:?} vs {b:?}");
            }
        }
        assert!((ws.sse_coarse - wt.sse_coarse).abs() < 1e-6);
        assert!((ws.sse_fine - wt.sse_fine).abs() < 1e-6);
        let scale = wt.grads.iter().fold(0.0f32, |m, g| m.max(g.abs()));
        assert!(scale > 1e-4, "the loss has a gradient");
        for i in 0..n {
            let sum = wt.grads[i] + wt.grads[n + i];
            assert!(
                (ws.grads[i] - sum).abs() <= 1e-4 * scale,
                "parameter {i}: {} vs {sum}",
                ws.grads[i]
            );
        }
    }
}
