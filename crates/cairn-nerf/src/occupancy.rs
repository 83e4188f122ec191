//! The occupancy grid of Instant-NGP (Müller et al. 2022, §5.1 and its NeRF appendix): a `res³` grid of
//! bits per cascade marking where the field may have density, so that ray marching takes samples only
//! there, with steps that grow with distance in unbounded scenes.
//!
//! Cascade `k` covers the box `[-b·2^k, b·2^k]³` (`b`: the half-size of cascade 0, the scene's box) at
//! the same resolution, so its cells are `2^k` times larger; a point belongs to the finest cascade
//! that holds it. Each cell keeps the optical thickness `σ · Δt_k` of its latest density samples
//! (`Δt_k = 2^k · Δt_min`, the cascade's smallest step): an update decays every cell by `decay` and
//! raises the sampled ones to their new value; a cell is occupied while its value exceeds
//! `min(threshold, mean)`. During the warm-up every update samples every cell (a young field's density is
//! nearly uniform, so about half the cells fall below the mean by chance, and a cell wrongly emptied gets
//! no training; without the warm-up those cells showed as square holes in templeRing's renders); after it,
//! a random share of all cells and as many of the occupied ones.
//!
//! Cells are indexed `k·res³ + x + res·(y + res·z)`.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::NerfError;

/// Settings of the grid and of its updates; the defaults are Instant-NGP's, except `cells_per_update`
/// (2^17, half of Instant-NGP's 2^18: a CPU evaluates densities far more slowly than the samples it trains
/// on, and Cairn's steps are a quarter of Instant-NGP's 2^18 samples).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OccupancyConfig {
    /// Cells along each axis of a cascade (128).
    pub resolution: usize,
    /// Nested grids, each twice the size of the last (1 for a bounded scene).
    pub cascades: usize,
    /// Factor every cell's value is multiplied by at each update (0.95).
    pub decay: f32,
    /// Optical thickness over a cascade's smallest step above which a cell is occupied (0.01), lowered
    /// to the grid's mean while that is smaller.
    pub threshold: f32,
    /// Training steps between updates (16).
    pub update_every: u64,
    /// Steps during which every update samples every cell (256).
    pub warmup_steps: u64,
    /// After the warm-up: uniformly drawn cells per update, and as many drawn among the occupied ones.
    pub cells_per_update: usize,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self {
            resolution: 128,
            cascades: 1,
            decay: 0.95,
            threshold: 0.01,
            update_every: 16,
            warmup_steps: 256,
            cells_per_update: 1 << 17,
        }
    }
}

/// Steps per diagonal of cascade 0's box at the finest step (Instant-NGP's `NERF_STEPS`).
pub const STEPS_PER_DIAGONAL: f32 = 1024.0;

#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    pub config: OccupancyConfig,
    /// Half-size of cascade 0.
    bound: f32,
    /// Per cell: the decayed maximum of its sampled optical thickness.
    density: Vec<f32>,
    bits: Vec<u64>,
    /// Scratch of [`OccupancyGrid::apply_update`]: the new samples' maximum per cell.
    fresh: Vec<f32>,
}

impl OccupancyConfig {
    pub fn validate(&self) -> Result<(), NerfError> {
        let config = self;
        if !(2..=512).contains(&config.resolution) {
            return Err(NerfError::config(
                "occupancy.resolution",
                "must be in 2..=512",
            ));
        }
        if !(1..=8).contains(&config.cascades) {
            return Err(NerfError::config("occupancy.cascades", "must be in 1..=8"));
        }
        if !(0.0..1.0).contains(&config.decay) || config.update_every == 0 {
            return Err(NerfError::config(
                "occupancy.decay",
                "decay must be in [0, 1) and update_every positive",
            ));
        }
        Ok(())
    }
}

impl OccupancyGrid {
    /// A grid with every cell occupied (nothing is known yet) around the box `[-bound, bound]³`.
    pub fn new(config: OccupancyConfig, bound: f32) -> Result<Self, NerfError> {
        config.validate()?;
        if !(bound.is_finite() && bound > 0.0) {
            return Err(NerfError::config(
                "occupancy bound",
                "must be finite and positive",
            ));
        }
        let cells = config.cascades * config.resolution.pow(3);
        Ok(Self {
            bound,
            density: vec![0.0; cells],
            bits: vec![u64::MAX; cells.div_ceil(64)],
            fresh: vec![0.0; cells],
            config,
        })
    }

    pub fn cells(&self) -> usize {
        self.density.len()
    }

    /// Half-size of the outermost cascade: where marching stops.
    pub fn outer_bound(&self) -> f32 {
        self.bound * (1u32 << (self.config.cascades - 1)) as f32
    }

    /// The smallest step, in cascade 0: its box's diagonal over [`STEPS_PER_DIAGONAL`].
    pub fn min_step(&self) -> f32 {
        3f32.sqrt() * 2.0 * self.bound / STEPS_PER_DIAGONAL
    }

    /// The largest step, which a cone angle may reach far away: one eighth of a cell of the outermost
    /// cascade at 128 cells (Instant-NGP's bound).
    pub fn max_step(&self) -> f32 {
        self.min_step() * (1u32 << (self.config.cascades - 1)) as f32 * STEPS_PER_DIAGONAL / 128.0
    }

    pub fn occupied_fraction(&self) -> f64 {
        let set: u64 = (0..self.cells()).filter(|&i| self.is_set(i)).count() as u64;
        set as f64 / self.cells() as f64
    }

    /// The values of all cells (for checkpoints).
    pub fn values(&self) -> &[f32] {
        &self.density
    }

    /// Restores the values a checkpoint kept and the bits they give.
    pub fn set_values(&mut self, values: &[f32]) -> Result<(), NerfError> {
        if values.len() != self.cells() {
            return Err(NerfError::config(
                "occupancy",
                format!(
                    "the stored grid has {} cells, this model's {}",
                    values.len(),
                    self.cells()
                ),
            ));
        }
        self.density.copy_from_slice(values);
        self.refresh_bits();
        Ok(())
    }

    /// The finest cascade holding `p`, if any.
    #[inline(always)]
    fn cascade(&self, p: [f32; 3]) -> Option<usize> {
        let m = p[0].abs().max(p[1].abs()).max(p[2].abs()) / self.bound;
        let k = if m <= 1.0 {
            0
        } else {
            // ⌈log2 m⌉ from the exponent bits: m in (2^(e-1), 2^e] needs cascade e.
            let bits = (m.to_bits() - 1) >> 23;
            (bits as i32 - 126) as usize
        };
        (k < self.config.cascades).then_some(k)
    }

    /// Half-size and cell size of cascade `k`.
    #[inline(always)]
    fn geometry(&self, k: usize) -> (f32, f32) {
        let half = self.bound * (1u32 << k) as f32;
        (half, 2.0 * half / self.config.resolution as f32)
    }

    /// The index of the cell of cascade `k` holding `p`.
    #[inline(always)]
    fn cell(&self, p: [f32; 3], k: usize) -> usize {
        let res = self.config.resolution;
        let (half, size) = self.geometry(k);
        let inv = 1.0 / size;
        let idx = |a: usize| (((p[a] + half) * inv) as usize).min(res - 1);
        k * res * res * res + idx(0) + res * (idx(1) + res * idx(2))
    }

    #[inline(always)]
    fn is_set(&self, i: usize) -> bool {
        self.bits[i >> 6] >> (i & 63) & 1 == 1
    }

    /// Whether the cell holding `p` is occupied (`false` outside the outermost cascade).
    pub fn occupied(&self, p: [f32; 3]) -> bool {
        self.cascade(p)
            .is_some_and(|k| self.is_set(self.cell(p, k)))
    }

    /// The step at distance `t`: `t · cone` between the smallest and largest steps.
    #[inline(always)]
    pub fn step_at(&self, t: f32, cone: f32) -> f32 {
        (t * cone).clamp(self.min_step(), self.max_step())
    }

    /// The first sample at or after `t` (and before `far`) on the ray `o + t·d` that lies in an occupied
    /// cell, with its step length; `None` when the ray leaves the grid or reaches `far` first. Empty
    /// cells are crossed in whole steps, so the samples stay on the ray's grid of steps.
    #[inline]
    pub fn next_sample(
        &self,
        o: [f32; 3],
        d: [f32; 3],
        mut t: f32,
        far: f32,
        cone: f32,
    ) -> Option<(f32, f32)> {
        while t < far {
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let k = self.cascade(p)?;
            let dt = self.step_at(t, cone);
            if self.is_set(self.cell(p, k)) {
                return Some((t, dt));
            }
            // The distance to where the ray leaves this cell.
            let (half, size) = self.geometry(k);
            let mut exit = f32::INFINITY;
            for a in 0..3 {
                if d[a] != 0.0 {
                    let g = (p[a] + half) / size;
                    let edge = if d[a] > 0.0 {
                        g.floor() + 1.0
                    } else {
                        g.floor()
                    };
                    exit = exit.min((edge - g) * size / d[a]);
                }
            }
            t += (exit.max(0.0) / dt).ceil().max(1.0) * dt;
        }
        None
    }

    /// Whether training step `step` updates the grid (never at step 0: the untrained field says nothing).
    pub fn due(&self, step: u64) -> bool {
        step > 0 && step.is_multiple_of(self.config.update_every)
    }

    /// The cells an update at `step` samples, each with one random point inside it (column-major
    /// `n × 3` in `positions`): every cell during the warm-up, else `cells_per_update` uniformly drawn
    /// and as many drawn among the occupied ones.
    pub fn plan_update(
        &self,
        step: u64,
        rng: &mut impl Rng,
        cells: &mut Vec<u32>,
        positions: &mut Vec<f32>,
    ) {
        cells.clear();
        let total = self.cells();
        if step < self.config.warmup_steps {
            cells.extend(0..total as u32);
        } else {
            let m = self.config.cells_per_update.min(total);
            cells.extend((0..m).map(|_| rng.random_range(0..total) as u32));
            let occupied: Vec<u32> = (0..total as u32)
                .filter(|&i| self.is_set(i as usize))
                .collect();
            if !occupied.is_empty() {
                cells.extend((0..m).map(|_| occupied[rng.random_range(0..occupied.len())]));
            }
        }
        let n = cells.len();
        positions.clear();
        positions.resize(3 * n, 0.0);
        let res = self.config.resolution;
        let per = res * res * res;
        for (j, &c) in cells.iter().enumerate() {
            let c = c as usize;
            let (k, local) = (c / per, c % per);
            let (half, size) = self.geometry(k);
            let xyz = [local % res, (local / res) % res, local / (res * res)];
            for a in 0..3 {
                positions[a * n + j] = -half + (xyz[a] as f32 + rng.random::<f32>()) * size;
            }
        }
    }

    /// The optical thickness over its cascade's smallest step of density `sigma` in cell `cell`.
    pub fn thickness(&self, cell: u32, sigma: f32) -> f32 {
        let k = cell as usize / self.config.resolution.pow(3);
        sigma * self.min_step() * (1u32 << k) as f32
    }

    /// Applies the densities measured at the planned cells: decays every cell, raises the sampled ones
    /// to their new optical thickness, and recomputes the bits.
    pub fn apply_update(&mut self, cells: &[u32], sigma: &[f32]) {
        self.fresh.fill(0.0);
        for (&c, &s) in cells.iter().zip(sigma) {
            let th = self.thickness(c, s);
            let f = &mut self.fresh[c as usize];
            *f = f.max(th);
        }
        let decay = self.config.decay;
        for (d, &f) in self.density.iter_mut().zip(&self.fresh) {
            *d = (*d * decay).max(f);
        }
        self.refresh_bits();
    }

    fn refresh_bits(&mut self) {
        let mean = self.density.iter().map(|&d| d as f64).sum::<f64>() / self.density.len() as f64;
        let thr = self.config.threshold.min(mean as f32);
        for (w, chunk) in self.bits.iter_mut().zip(self.density.chunks(64)) {
            let mut word = 0u64;
            for (b, &d) in chunk.iter().enumerate() {
                word |= ((d > thr) as u64) << b;
            }
            *w = word;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Full updates measuring a ball of radius 0.3 around `c` as the only density.
    fn measure_ball(g: &mut OccupancyGrid, c: [f32; 3], updates: usize) {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (mut cells, mut pos) = (Vec::new(), Vec::new());
        for _ in 0..updates {
            g.plan_update(0, &mut rng, &mut cells, &mut pos);
            let n = cells.len();
            let sigma: Vec<f32> = (0..n)
                .map(|j| {
                    let r2: f32 = (0..3).map(|a| (pos[a * n + j] - c[a]).powi(2)).sum();
                    if r2 < 0.09 { 100.0 } else { 0.0 }
                })
                .collect();
            g.apply_update(&cells, &sigma);
        }
    }

    fn ball_grid(cascades: usize, c: [f32; 3]) -> OccupancyGrid {
        let cfg = OccupancyConfig {
            resolution: 32,
            cascades,
            ..OccupancyConfig::default()
        };
        let mut g = OccupancyGrid::new(cfg, 1.0).unwrap();
        measure_ball(&mut g, c, 3);
        g
    }

    #[test]
    fn cascades_nest_and_cells_index_their_points() {
        let g = OccupancyGrid::new(
            OccupancyConfig {
                resolution: 16,
                cascades: 3,
                ..OccupancyConfig::default()
            },
            1.0,
        )
        .unwrap();
        assert_eq!(g.cascade([0.5, -1.0, 0.0]), Some(0));
        assert_eq!(g.cascade([1.01, 0.0, 0.0]), Some(1));
        assert_eq!(g.cascade([0.0, 2.0, 0.0]), Some(1));
        assert_eq!(g.cascade([0.0, 0.0, -3.9]), Some(2));
        assert_eq!(g.cascade([4.1, 0.0, 0.0]), None);
        assert_eq!(g.outer_bound(), 4.0);
        // The corners of cascade 0, and a point of cascade 2.
        assert_eq!(g.cell([-1.0, -1.0, -1.0], 0), 0);
        assert_eq!(g.cell([1.0, 1.0, 1.0], 0), 16 * 16 * 16 - 1);
        assert_eq!(g.cell([-4.0, -4.0, 3.99], 2), 2 * 4096 + 15 * 256);
        // Unknown grids are fully occupied.
        assert_eq!(g.occupied_fraction(), 1.0);
    }

    #[test]
    fn updates_mark_the_ball_and_decay_it_away() {
        let c = [0.2, -0.1, 0.3];
        let mut g = ball_grid(1, c);
        let f = g.occupied_fraction();
        // The ball is 0.113 of the box's volume 8; cells it touches add a shell.
        assert!(f > 0.012 && f < 0.03, "occupied fraction {f}");
        assert!(g.occupied(c) && !g.occupied([-0.8, 0.8, -0.8]));
        // When the ball moves, its old cells decay below the grid's mean and empty.
        let c2 = [-0.5, 0.5, -0.4];
        measure_ball(&mut g, c2, 100);
        assert!(!g.occupied(c) && g.occupied(c2));
        let f2 = g.occupied_fraction();
        assert!((f2 - f).abs() < 0.3 * f, "{f2} vs {f}");
    }

    #[test]
    fn marching_samples_only_occupied_cells_on_the_step_grid() {
        let c = [0.0, 0.0, 0.0];
        let g = ball_grid(2, c);
        let (o, d) = ([-3.0f32, 0.01, 0.02], [1.0f32, 0.0, 0.0]);
        let cone = 0.0;
        // Rays start inside the outer box (x = -2): callers clip them to it.
        let t0 = 1.0;
        let mut t = t0;
        let mut samples = Vec::new();
        while let Some((ts, dt)) = g.next_sample(o, d, t, 10.0, cone) {
            samples.push(ts);
            t = ts + dt;
        }
        let dt = g.min_step();
        assert!(!samples.is_empty());
        for &s in &samples {
            let p = [o[0] + s * d[0], o[1], o[2]];
            assert!(g.occupied(p), "sample at x = {}", p[0]);
            // Inside the ball's cells (radius 0.3 plus one cell of 2/32 and a step).
            assert!(p[0].abs() < 0.3 + 0.0625 * 1.8 + dt, "x = {}", p[0]);
            // Whole steps from the start.
            let k = (s - t0) / dt;
            assert!((k - k.round()).abs() < 0.1, "t = {s} is not on the grid");
        }
        // Consecutive inside the ball: about its diameter over the step.
        let want = 0.6 / dt;
        assert!(
            samples.len() as f32 > 0.9 * want && (samples.len() as f32) < 2.0 * want,
            "{} samples, want about {want}",
            samples.len()
        );
        // A ray that misses the ball takes no sample.
        assert!(g.next_sample([-3.0, 0.9, 0.9], d, t0, 10.0, cone).is_none());
    }
}
