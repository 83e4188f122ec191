//! Training and rendering by ray marching through the occupancy grid ([`SamplerKind::Occupancy`],
//! Instant-NGP's scheme on the CPU).
//!
//! A training step gives each worker an equal share of [`MarchConfig::samples_per_step`]. The worker draws
//! rays in groups and marches each through the occupied cells in rounds of a few samples, evaluating
//! only the density (the grid encoding and the density network) between rounds, until the ray's
//! transmittance falls below [`MarchConfig::min_transmittance`] or it leaves the grid. The samples before
//! that point are the ray's training samples: rays are drawn until their samples fill the share, so
//! the number of rays adapts to the scene and the training. The full field then runs forward and
//! backward on chunks of whole rays. Rendering marches the same way, with the full field in every round.
//!
//! [`SamplerKind::Occupancy`]: crate::model::SamplerKind::Occupancy

use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::fastmath;
use crate::field::Field;
use crate::model::{Engine, MarchConfig, NerfModel, RaySlice, StepStats, Worker, psnr_from_mse};
use crate::occupancy::OccupancyGrid;
use crate::rays::{RaySource, Rays, TrainRay, clip_to_box};
use crate::render::{RayOutput, render_ray_steps, render_ray_steps_backward};

/// Rays a worker draws and marches together before training on them.
const GROUP_RAYS: usize = 32;
/// Samples marched per ray and round before the densities tell which rays have ended.
const ROUND_SAMPLES: usize = 16;
/// Rays a rendering worker takes at a time.
const RENDER_RAYS: usize = 1024;

/// Where a ray stands while it is marched.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum State {
    #[default]
    Marching,
    /// Left the grid, reached `far` or its sample limit.
    Out,
    /// Its transmittance fell below the limit.
    Opaque,
}

/// One ray of a training chunk: its samples are `start..start + len` of the chunk's.
#[derive(Clone, Copy, Debug)]
struct ChunkRay {
    origin: [f32; 3],
    dir: [f32; 3],
    far: f32,
    bg: [f32; 3],
    target: [f32; 3],
    start: usize,
    len: usize,
}

/// A worker's buffers for marching, allocated once.
#[derive(Default)]
pub(crate) struct MarchBufs {
    max_spr: usize,
    cap: usize,
    // The group being marched: rays, and per ray its sample slots `r · max_spr ..`.
    g_ray: Vec<TrainRay>,
    g_bg: Vec<[f32; 3]>,
    g_target: Vec<[f32; 3]>,
    g_far: Vec<f32>,
    g_t: Vec<f32>,
    g_dt: Vec<f32>,
    g_count: Vec<usize>,
    g_next: Vec<f32>,
    g_trans: Vec<f32>,
    g_state: Vec<State>,
    // One round's samples: their ray and slot, positions and directions (column-major, `n × 3`).
    b_ray: Vec<u32>,
    b_slot: Vec<u32>,
    b_t: Vec<f32>,
    b_dt: Vec<f32>,
    b_pos: Vec<f32>,
    b_dir: Vec<f32>,
    b_sigma: Vec<f32>,
    b_rgb: Vec<f32>,
    // The training chunk: whole rays and their samples.
    c_rays: Vec<ChunkRay>,
    c_t: Vec<f32>,
    c_dt: Vec<f32>,
    c_n: usize,
    w: Vec<f32>,
    d_sigma: Vec<f32>,
    d_rgb: Vec<f32>,
    // Rendering: per ray of the piece.
    r_acc: Vec<[f32; 3]>,
    r_depth: Vec<f32>,
    r_alive: Vec<u32>,
}

impl MarchBufs {
    pub(crate) fn new(cfg: &MarchConfig) -> Self {
        let cap = cfg.chunk_samples.max(GROUP_RAYS * ROUND_SAMPLES);
        let g = GROUP_RAYS * cfg.max_samples_per_ray;
        Self {
            max_spr: cfg.max_samples_per_ray,
            cap,
            g_t: vec![0.0; g],
            g_dt: vec![0.0; g],
            b_pos: vec![0.0; 3 * cap],
            b_dir: vec![0.0; 3 * cap],
            b_sigma: vec![0.0; cap],
            b_rgb: vec![0.0; 3 * cap],
            c_t: vec![0.0; cap],
            c_dt: vec![0.0; cap],
            w: vec![0.0; cap],
            d_sigma: vec![0.0; cap],
            d_rgb: vec![0.0; 3 * cap],
            ..Self::default()
        }
    }

    /// Samples per field evaluation.
    pub(crate) fn field_capacity(&self) -> usize {
        self.cap
    }

    /// Positions and directions of the round's samples (column-major, leading dimension `n`), with
    /// `ray(r)` the origin and direction of ray `r`; returns `n`.
    fn fill_round(&mut self, ray: impl Fn(usize) -> ([f32; 3], [f32; 3])) -> usize {
        let n = self.b_ray.len();
        for j in 0..n {
            let (o, d) = ray(self.b_ray[j] as usize);
            let t = self.b_t[j];
            for a in 0..3 {
                self.b_pos[a * n + j] = o[a] + t * d[a];
                self.b_dir[a * n + j] = d[a];
            }
        }
        n
    }

    /// The field on the first `n` samples of `b_pos`/`b_dir`, into `b_sigma`/`b_rgb`.
    fn forward<F: Field>(&mut self, field: &F, params: &[f32], ws: &mut F::Workspace, n: usize) {
        let (pos, dir) = (&self.b_pos, &self.b_dir);
        field.forward(params, ws, pos, dir, n, &mut self.b_sigma, &mut self.b_rgb);
    }

    fn clear_round(&mut self) {
        self.b_ray.clear();
        self.b_slot.clear();
        self.b_t.clear();
        self.b_dt.clear();
    }
}

/// The ray's interval clipped to the grid's outer box, or `None` when it misses it.
fn clip(grid: &OccupancyGrid, o: [f32; 3], d: [f32; 3], near: f32, far: f32) -> Option<(f32, f32)> {
    let (n, f) = clip_to_box(o, d, near, far, grid.outer_bound());
    (n < f).then_some((n, f))
}

impl<F: Field> Worker<F> {
    /// Draws rays and marches them until their samples reach `budget`, training on them: adds the
    /// gradient of `Σ |C - target|²` to `self.grads` and the squared errors to `self.sse_fine`. Returns
    /// the rays and samples trained on and the densities evaluated while marching.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn march_train<S: RaySource>(
        &mut self,
        model: &NerfModel<F>,
        grid: &OccupancyGrid,
        source: &S,
        pool: Option<&[u32]>,
        rng: &mut ChaCha8Rng,
        budget: usize,
    ) -> (u64, u64, u64) {
        let cfg = &model.config;
        let (mut rays, mut samples, mut marched) = (0usize, 0usize, 0u64);
        // Also bounded in rays, so that an empty grid cannot keep a worker drawing forever.
        while samples < budget && rays < budget {
            let mb = &mut self.march;
            mb.g_ray.clear();
            mb.g_bg.clear();
            mb.g_target.clear();
            for _ in 0..GROUP_RAYS {
                let i = match pool {
                    Some(p) => p[rng.random_range(0..p.len())] as usize,
                    None => rng.random_range(0..source.len()),
                };
                let ray = source.ray(i);
                let bg = if cfg.random_background {
                    [rng.random(), rng.random(), rng.random()]
                } else {
                    cfg.background
                };
                let target: [f32; 3] = std::array::from_fn(|c| {
                    ray.color[c] + (1.0 - ray.alpha) * (bg[c] - cfg.background[c])
                });
                mb.g_ray.push(ray);
                mb.g_bg.push(bg);
                mb.g_target.push(target);
            }
            marched += self.march_group(model, grid, rng);
            for r in 0..GROUP_RAYS {
                let len = self.march.g_count[r];
                if self.march.c_n + len > self.march.cap {
                    self.train_chunk(model);
                }
                let mb = &mut self.march;
                let ray = mb.g_ray[r];
                let (s, slots) = (mb.c_n, r * mb.max_spr);
                mb.c_t[s..s + len].copy_from_slice(&mb.g_t[slots..slots + len]);
                mb.c_dt[s..s + len].copy_from_slice(&mb.g_dt[slots..slots + len]);
                mb.c_rays.push(ChunkRay {
                    origin: ray.origin,
                    dir: ray.dir,
                    far: mb.g_far[r],
                    bg: mb.g_bg[r],
                    target: mb.g_target[r],
                    start: s,
                    len,
                });
                mb.c_n += len;
                samples += len;
                rays += 1;
                if samples >= budget {
                    break;
                }
            }
        }
        self.train_chunk(model);
        (rays as u64, samples as u64, marched)
    }

    /// Marches the group's rays, keeping in `g_t`/`g_dt`/`g_count` each one's samples up to where its
    /// transmittance vanishes; returns the densities evaluated.
    fn march_group(
        &mut self,
        model: &NerfModel<F>,
        grid: &OccupancyGrid,
        rng: &mut ChaCha8Rng,
    ) -> u64 {
        let cfg = &model.config;
        let (cone, min_t) = (cfg.march.cone_angle, cfg.march.min_transmittance);
        let mb = &mut self.march;
        let ng = mb.g_ray.len();
        mb.g_far.clear();
        mb.g_next.clear();
        mb.g_count.clear();
        mb.g_trans.clear();
        mb.g_state.clear();
        for r in 0..ng {
            let ray = mb.g_ray[r];
            let (next, far, state) = match clip(grid, ray.origin, ray.dir, ray.near, ray.far) {
                // A random start within the first step, so that training sees every depth.
                Some((n, f)) => (
                    n + rng.random::<f32>() * grid.step_at(n, cone),
                    f,
                    State::Marching,
                ),
                None => (0.0, 0.0, State::Out),
            };
            mb.g_far.push(far);
            mb.g_next.push(next);
            mb.g_count.push(0);
            mb.g_trans.push(1.0);
            mb.g_state.push(state);
        }
        let mut evaluated = 0u64;
        loop {
            mb.clear_round();
            for r in 0..ng {
                if mb.g_state[r] != State::Marching {
                    continue;
                }
                let ray = mb.g_ray[r];
                for _ in 0..ROUND_SAMPLES {
                    if mb.g_count[r] == mb.max_spr {
                        mb.g_state[r] = State::Out;
                        break;
                    }
                    let Some((t, dt)) =
                        grid.next_sample(ray.origin, ray.dir, mb.g_next[r], mb.g_far[r], cone)
                    else {
                        mb.g_state[r] = State::Out;
                        break;
                    };
                    let slot = mb.g_count[r];
                    mb.g_t[r * mb.max_spr + slot] = t;
                    mb.g_dt[r * mb.max_spr + slot] = dt;
                    mb.g_count[r] += 1;
                    mb.g_next[r] = t + dt;
                    mb.b_ray.push(r as u32);
                    mb.b_slot.push(slot as u32);
                    mb.b_t.push(t);
                    mb.b_dt.push(dt);
                }
            }
            // The group's rays move out for the call that fills the buffers they index.
            let group = std::mem::take(&mut mb.g_ray);
            let n = mb.fill_round(|r| (group[r].origin, group[r].dir));
            mb.g_ray = group;
            if n == 0 {
                break;
            }
            evaluated += n as u64;
            model
                .coarse
                .density(&model.params, &mut self.cws, &mb.b_pos, n, &mut mb.b_sigma);
            for j in 0..n {
                let r = mb.b_ray[j] as usize;
                if mb.g_state[r] == State::Opaque {
                    continue;
                }
                let tr = &mut mb.g_trans[r];
                *tr *= fastmath::exp(-mb.b_sigma[j] * mb.b_dt[j]);
                if *tr < min_t {
                    mb.g_state[r] = State::Opaque;
                    mb.g_count[r] = mb.b_slot[j] as usize + 1;
                }
            }
        }
        evaluated
    }

    /// Forward and backward over the chunk's rays; empties it.
    fn train_chunk(&mut self, model: &NerfModel<F>) {
        let mb = &mut self.march;
        let n = mb.c_n;
        if n > 0 {
            for ray in &mb.c_rays {
                for j in ray.start..ray.start + ray.len {
                    for a in 0..3 {
                        mb.b_pos[a * n + j] = ray.origin[a] + mb.c_t[j] * ray.dir[a];
                        mb.b_dir[a * n + j] = ray.dir[a];
                    }
                }
            }
            mb.forward(&model.coarse, &model.params, &mut self.cws, n);
        }
        let (d0, rest) = mb.d_rgb[..3 * n].split_at_mut(n);
        let (d1, d2) = rest.split_at_mut(n);
        let mut sse = 0.0f64;
        for ray in &mb.c_rays {
            if ray.len == 0 {
                sse += (0..3)
                    .map(|c| ((ray.bg[c] - ray.target[c]) as f64).powi(2))
                    .sum::<f64>();
                continue;
            }
            let sl = ray.start..ray.start + ray.len;
            let rgb = [
                &mb.b_rgb[sl.clone()],
                &mb.b_rgb[n + sl.start..n + sl.end],
                &mb.b_rgb[2 * n + sl.start..2 * n + sl.end],
            ];
            let out = render_ray_steps(
                &mb.c_t[sl.clone()],
                &mb.c_dt[sl.clone()],
                ray.far,
                &mb.b_sigma[sl.clone()],
                rgb,
                ray.bg,
                &mut mb.w[sl.clone()],
            );
            let g: [f32; 3] = std::array::from_fn(|c| 2.0 * (out.rgb[c] - ray.target[c]));
            sse += g.iter().map(|&x| (0.25 * x * x) as f64).sum::<f64>();
            render_ray_steps_backward(
                &mb.c_dt[sl.clone()],
                rgb,
                ray.bg,
                &mb.w[sl.clone()],
                g,
                &mut mb.d_sigma[sl.clone()],
                [&mut d0[sl.clone()], &mut d1[sl.clone()], &mut d2[sl]],
            );
        }
        if n > 0 {
            model.coarse.backward(
                &model.params,
                &mut self.cws,
                n,
                &mb.d_sigma,
                &mb.d_rgb,
                &mut self.grads,
            );
        }
        self.sse_fine += sse;
        mb.c_rays.clear();
        mb.c_n = 0;
    }

    /// Renders `rays` (at most [`RENDER_RAYS`]) into `out`, marching all of them in rounds.
    fn march_render(
        &mut self,
        model: &NerfModel<F>,
        grid: &OccupancyGrid,
        rays: RaySlice,
        out: &mut [RayOutput],
    ) {
        let cfg = &model.config;
        let (cone, min_t) = (cfg.march.cone_angle, cfg.march.min_transmittance);
        let mb = &mut self.march;
        let nr = rays.len();
        mb.g_far.clear();
        mb.g_next.clear();
        mb.g_trans.clear();
        mb.g_state.clear();
        mb.r_acc.clear();
        mb.r_depth.clear();
        mb.r_alive.clear();
        for r in 0..nr {
            let c = clip(
                grid,
                rays.origins[r],
                rays.dirs[r],
                rays.near[r],
                rays.far[r],
            );
            // Marching stops at the clipped far; the depth of what is transmitted is the ray's own.
            // The first sample sits where training's jittered ones do on average, half a step in
            // (which also keeps it off the box's face, where rounding may put it outside).
            let (next, far) = c.map_or((0.0, 0.0), |(n, f)| (n + 0.5 * grid.step_at(n, cone), f));
            mb.g_far.push(far);
            mb.g_next.push(next);
            mb.g_trans.push(1.0);
            mb.g_state.push(if c.is_some() {
                State::Marching
            } else {
                State::Out
            });
            mb.r_acc.push([0.0; 3]);
            mb.r_depth.push(0.0);
            if c.is_some() {
                mb.r_alive.push(r as u32);
            }
        }
        let per_round = (mb.cap / ROUND_SAMPLES).max(1);
        while !mb.r_alive.is_empty() {
            let alive = std::mem::take(&mut mb.r_alive);
            for piece in alive.chunks(per_round) {
                mb.clear_round();
                for &r in piece {
                    let r = r as usize;
                    let (o, d) = (rays.origins[r], rays.dirs[r]);
                    for _ in 0..ROUND_SAMPLES {
                        let Some((t, dt)) = grid.next_sample(o, d, mb.g_next[r], mb.g_far[r], cone)
                        else {
                            mb.g_state[r] = State::Out;
                            break;
                        };
                        mb.g_next[r] = t + dt;
                        mb.b_ray.push(r as u32);
                        mb.b_t.push(t);
                        mb.b_dt.push(dt);
                    }
                }
                let n = mb.fill_round(|r| (rays.origins[r], rays.dirs[r]));
                if n == 0 {
                    continue;
                }
                mb.forward(&model.coarse, &model.params, &mut self.cws, n);
                for j in 0..n {
                    let r = mb.b_ray[j] as usize;
                    if mb.g_state[r] == State::Opaque {
                        continue;
                    }
                    let tr = mb.g_trans[r];
                    let next = tr * fastmath::exp(-mb.b_sigma[j] * mb.b_dt[j]);
                    let w = tr - next;
                    for c in 0..3 {
                        mb.r_acc[r][c] += w * mb.b_rgb[c * n + j];
                    }
                    mb.r_depth[r] += w * mb.b_t[j];
                    mb.g_trans[r] = next;
                    if next < min_t {
                        mb.g_state[r] = State::Opaque;
                    }
                }
            }
            mb.r_alive = alive;
            let state = &mb.g_state;
            mb.r_alive.retain(|&r| state[r as usize] == State::Marching);
        }
        let bg = cfg.background;
        for (r, o) in out.iter_mut().enumerate().take(nr) {
            let tr = mb.g_trans[r];
            *o = RayOutput {
                rgb: std::array::from_fn(|c| mb.r_acc[r][c] + tr * bg[c]),
                depth: mb.r_depth[r] + tr * rays.far[r],
                opacity: 1.0 - tr,
            };
        }
    }
}

impl<F: Field> Engine<F> {
    /// A training step of the occupancy sampler (see the module's documentation).
    pub(crate) fn march_step<S: RaySource>(
        &mut self,
        source: &S,
        pool: Option<&[u32]>,
    ) -> StepStats {
        let step = self.adam.step;
        let cfg = &self.model.config;
        let mut rng =
            ChaCha8Rng::seed_from_u64(cfg.seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        if self.occupancy.as_ref().is_some_and(|g| g.due(step)) {
            self.update_occupancy(step, &mut rng);
        }
        let cfg = &self.model.config;
        let nw = self.workers.len();
        let budget = cfg.march.samples_per_step.div_ceil(nw);
        let base_seed = rng.random::<u64>();
        let grid = self.occupancy.as_ref().expect("occupancy sampler");
        let model = &self.model;
        let counts: Vec<(u64, u64, u64)> = self
            .workers
            .par_iter_mut()
            .enumerate()
            .map(|(wi, w)| {
                // The gradients are zero: Adam's update leaves them so.
                w.sse_fine = 0.0;
                let mut wrng = ChaCha8Rng::seed_from_u64(
                    base_seed ^ (wi as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03),
                );
                w.march_train(model, grid, source, pool, &mut wrng, budget)
            })
            .collect();
        let sse: f64 = self.workers.iter().map(|w| w.sse_fine).sum();
        let rays: u64 = counts.iter().map(|c| c.0).sum();
        let samples: u64 = counts.iter().map(|c| c.1).sum();
        let marched: u64 = counts.iter().map(|c| c.2).sum();
        let denom = 3.0 * rays.max(1) as f64;
        let mut grads: Vec<&mut [f32]> =
            self.workers.iter_mut().map(|w| &mut w.grads[..]).collect();
        self.adam.update(
            &self.model.config.adam,
            &mut self.model.params,
            &mut grads,
            (1.0 / denom) as f32,
        );
        StepStats {
            loss: sse / denom,
            psnr: psnr_from_mse(sse / denom),
            samples,
            rays,
            marched,
        }
    }

    /// Measures the field's density at the cells the grid's update plans, on all workers.
    fn update_occupancy(&mut self, step: u64, rng: &mut ChaCha8Rng) {
        let Some(grid) = self.occupancy.as_mut() else {
            return;
        };
        let (mut cells, mut pos) = (Vec::new(), Vec::new());
        grid.plan_update(step, rng, &mut cells, &mut pos);
        let n = cells.len();
        let mut sigma = vec![0.0f32; n];
        let per = n.div_ceil(self.workers.len()).max(1);
        let model = &self.model;
        self.workers
            .par_iter_mut()
            .zip(sigma.par_chunks_mut(per))
            .enumerate()
            .for_each(|(wi, (w, dst))| {
                let cap = w.march.cap;
                let lo = wi * per;
                let mut s = 0;
                while s < dst.len() {
                    let m = cap.min(dst.len() - s);
                    for a in 0..3 {
                        w.march.b_pos[a * m..(a + 1) * m]
                            .copy_from_slice(&pos[a * n + lo + s..a * n + lo + s + m]);
                    }
                    model.coarse.density(
                        &model.params,
                        &mut w.cws,
                        &w.march.b_pos,
                        m,
                        &mut dst[s..s + m],
                    );
                    s += m;
                }
            });
        grid.apply_update(&cells, &sigma);
    }

    /// Renders `rays` by marching, the workers taking pieces of [`RENDER_RAYS`] as they finish.
    pub(crate) fn march_render(&mut self, rays: &Rays, out: &mut [RayOutput]) {
        let grid = self.occupancy.as_ref().expect("occupancy sampler");
        let model = &self.model;
        let all = RaySlice::of(rays);
        let pieces = rays.len().div_ceil(RENDER_RAYS);
        let next = AtomicUsize::new(0);
        let done: Vec<Vec<(usize, Vec<RayOutput>)>> = self
            .workers
            .par_iter_mut()
            .map(|w| {
                let mut mine = Vec::new();
                loop {
                    let p = next.fetch_add(1, Ordering::Relaxed);
                    if p >= pieces {
                        break;
                    }
                    let lo = p * RENDER_RAYS;
                    let hi = (lo + RENDER_RAYS).min(rays.len());
                    let mut o = vec![RayOutput::default(); hi - lo];
                    w.march_render(model, grid, all.range(lo..hi), &mut o);
                    mine.push((lo, o));
                }
                mine
            })
            .collect();
        for (lo, o) in done.into_iter().flatten() {
            out[lo..lo + o.len()].copy_from_slice(&o);
        }
    }
}
