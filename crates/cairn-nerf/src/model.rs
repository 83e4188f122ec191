//! The coarse-and-fine model and the engine that runs it: one worker per core, each with its own
//! preallocated buffers and gradient vector, processing its share of a batch in chunks of rays.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::NerfError;
use crate::adam::{AdamConfig, AdamState};
use crate::field::{Field, VanillaConfig, VanillaField};
use crate::hash_field::{HashField, HashFieldConfig};
use crate::rays::Rays;
use crate::render::{RayOutput, render_ray, render_ray_backward};
use crate::sampler::{importance, merge_sorted, stratified};

/// The fields [`NerfConfig::model`] names.
pub const MODELS: &[&str] = &["vanilla", "hash"];

/// Everything that defines a model and its training; stored in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NerfConfig {
    /// The field's kind: `vanilla` (positional encoding and a big MLP) or `hash` (hash grid and tiny MLPs).
    pub model: String,
    /// The vanilla field's settings.
    pub field: VanillaConfig,
    /// The hash-grid field's settings (its `bound` is replaced by `scene_bound` when the data give one).
    pub hash: HashFieldConfig,
    /// Stratified samples per ray (the coarse pass).
    pub n_coarse: usize,
    /// Importance samples per ray added for the fine pass (0: coarse only).
    pub n_fine: usize,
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
}

impl Default for NerfConfig {
    fn default() -> Self {
        Self {
            model: "vanilla".into(),
            field: VanillaConfig::default(),
            hash: HashFieldConfig::default(),
            n_coarse: 64,
            n_fine: 128,
            near: 2.0,
            far: 6.0,
            scene_bound: None,
            background: [1.0, 1.0, 1.0],
            adam: AdamConfig::default(),
            batch_rays: 1024,
            chunk_rays: 16,
            seed: 0,
            downscale: 1,
        }
    }
}

impl NerfConfig {
    pub fn validate(&self) -> Result<(), NerfError> {
        if !MODELS.contains(&self.model.as_str()) {
            return Err(NerfError::config(
                "model",
                format!(
                    "unknown model `{}` (known: {})",
                    self.model,
                    MODELS.join(", ")
                ),
            ));
        }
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
        if self.adam.lr.is_nan() || self.adam.lr <= 0.0 {
            return Err(NerfError::config(
                "adam.lr",
                "learning rate must be positive",
            ));
        }
        Ok(())
    }
}

/// Coarse and fine fields and their parameters (coarse first, then fine, in one vector).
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
        let coarse = HashField::new(field.clone())?;
        let fine = HashField::new(field)?;
        Ok(Self::new(config, coarse, fine))
    }
}

impl<F: Field> NerfModel<F> {
    pub fn new(config: NerfConfig, coarse: F, fine: F) -> Self {
        let mut params = vec![0.0; coarse.num_params() + fine.num_params()];
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let nc = coarse.num_params();
        coarse.init_params(&mut params[..nc], &mut rng);
        fine.init_params(&mut params[nc..], &mut rng);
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

    fn split(&self) -> (&[f32], &[f32]) {
        self.params.split_at(self.coarse.num_params())
    }

    /// Samples evaluated per ray (coarse plus fine pass).
    pub fn samples_per_ray(&self) -> usize {
        let c = &self.config;
        if c.n_fine > 0 {
            2 * c.n_coarse + c.n_fine
        } else {
            c.n_coarse
        }
    }
}

/// The buffers of one worker (one core).
pub struct Worker<F: Field> {
    cws: F::Workspace,
    fws: F::Workspace,
    pass_c: Pass,
    pass_f: Pass,
    t_imp: Vec<f32>,
    cdf: Vec<f32>,
    pub grads: Vec<f32>,
    /// Sums of squared colour errors (over rays and channels) since the last reset.
    pub sse_coarse: f64,
    pub sse_fine: f64,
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
        Self {
            cws: model.coarse.workspace(r * c.n_coarse),
            fws: model.fine.workspace(r * (c.n_coarse + c.n_fine)),
            pass_c: Pass::new(r, c.n_coarse),
            pass_f: Pass::new(r, c.n_coarse + c.n_fine),
            t_imp: vec![0.0; c.n_fine],
            cdf: vec![0.0; c.n_coarse],
            grads: vec![0.0; model.num_params()],
            sse_coarse: 0.0,
            sse_fine: 0.0,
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
                merge_sorted(tc, &self.t_imp, &mut self.pass_f.t[ray * s..(ray + 1) * s]);
            }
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
            p.render(&rays, r, s, bg);
        }
        let Some(target) = target else { return };
        let (gc, gf) = self.grads.split_at_mut(nfc);
        if nf > 0 {
            let s = nc + nf;
            let p = &mut self.pass_f;
            self.sse_fine += p.backward_render(&rays, target, r, s, bg, scale);
            model
                .fine
                .backward(pf, &mut self.fws, r * s, &p.d_sigma, &p.d_rgb, gf);
        }
        let p = &mut self.pass_c;
        let sse = p.backward_render(&rays, target, r, nc, bg, scale);
        self.sse_coarse += sse;
        if nf == 0 {
            self.sse_fine += sse;
        }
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
    pub samples: u64,
}

/// A model with its optimiser and one worker per core.
pub struct Engine<F: Field> {
    pub model: NerfModel<F>,
    pub adam: AdamState,
    workers: Vec<Worker<F>>,
    batch: Rays,
    batch_target: Vec<[f32; 3]>,
}

impl<F: Field> Engine<F> {
    pub fn new(model: NerfModel<F>, threads: usize) -> Self {
        let workers = (0..threads.max(1)).map(|_| Worker::new(&model)).collect();
        let adam = AdamState::new(model.num_params());
        let b = model.config.batch_rays;
        Self {
            model,
            adam,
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
                None => rng.random_range(0..rays.len()),
            };
            self.batch.origins.push(rays.origins[i]);
            self.batch.dirs.push(rays.dirs[i]);
            self.batch.near.push(rays.near[i]);
            self.batch.far.push(rays.far[i]);
            self.batch_target.push(colors[i]);
        }
        let scale = 1.0 / (3.0 * b as f32);
        let nw = self.workers.len();
        let per = b.div_ceil(nw);
        let model = &self.model;
        let batch = RaySlice::of(&self.batch);
        let target = &self.batch_target;
        let base_seed = rng.random::<u64>();
        self.workers.par_iter_mut().enumerate().for_each(|(wi, w)| {
            w.grads.fill(0.0);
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
        // Sum the workers' gradients into the first one's buffer.
        let (first, rest) = self.workers.split_at_mut(1);
        let g = &mut first[0].grads;
        let (mut sse_c, mut sse_f) = (first[0].sse_coarse, first[0].sse_fine);
        for w in rest.iter() {
            for (a, b) in g.iter_mut().zip(&w.grads) {
                *a += b;
            }
            sse_c += w.sse_coarse;
            sse_f += w.sse_fine;
        }
        self.adam
            .update(&self.model.config.adam, &mut self.model.params, g);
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
        }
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
