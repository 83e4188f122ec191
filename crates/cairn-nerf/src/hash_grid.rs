//! Multiresolution hash encoding (Müller, Evans, Schied, Keller, "Instant Neural Graphics Primitives with
//! a Multiresolution Hash Encoding", SIGGRAPH 2022).
//!
//! `L` grids whose resolutions grow geometrically from `N_min` to `N_max`
//! (`N_l = ⌊N_min · b^l⌋`, `b = exp((ln N_max - ln N_min) / (L - 1))`), each vertex holding `F` trainable
//! features. A point's feature at level `l` is the trilinear interpolation of the 8 vertices of its cell;
//! the output concatenates the `L` levels. A level whose `(N_l + 1)³` vertices fit the table is indexed
//! densely (one entry per vertex, no collisions); a finer one through the spatial hash
//! `(x · 1 ⊕ y · 2654435761 ⊕ z · 805459861) mod T`, and the MLP behind it resolves the collisions.
//!
//! The encoding is linear in the table, so the backward pass scatters `dL/d(output) · weight` into the 8
//! entries of each level; it recomputes the indices instead of storing them (8 · L indices per sample would
//! cost more memory traffic than the hashing). Positions are in the unit cube `[0, 1]³`; outside it they
//! are clamped. Buffers are column-major like the rest of the crate: `positions` is `n × 3`, `out` is
//! `n × (L · F)` with column `l · F + f` holding feature `f` of level `l`.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::NerfError;

/// Settings of the encoding; the defaults are Instant-NGP's for NeRF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HashGridConfig {
    /// Number of levels `L` (16).
    pub levels: usize,
    /// Features per level `F` (2).
    pub features_per_level: usize,
    /// `log2` of the table size `T` per level (19).
    pub log2_table_size: u32,
    /// Coarsest resolution `N_min` (16).
    pub base_resolution: u32,
    /// Finest resolution `N_max` (2048; Instant-NGP scales it by the scene's bound).
    pub finest_resolution: u32,
}

impl Default for HashGridConfig {
    fn default() -> Self {
        Self {
            levels: 16,
            features_per_level: 2,
            log2_table_size: 19,
            base_resolution: 16,
            finest_resolution: 2048,
        }
    }
}

/// One level's layout: resolution, where its entries start in the parameters, and its indexing.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Level {
    resolution: u32,
    /// Index of the level's first entry (entries are `F` floats each).
    first_entry: usize,
    num_entries: usize,
    dense: bool,
}

/// The encoding with its level layout; the table itself is a slice of the model's parameters.
#[derive(Clone, Debug)]
pub struct HashGrid {
    config: HashGridConfig,
    levels: Vec<Level>,
    num_entries: usize,
}

/// Samples whose corners are found (and their entries prefetched) before any is read.
const BLOCK: usize = 16;

/// Asks for the cache line holding `p` (a hint: no effect on results, none on other targets).
#[inline(always)]
fn prefetch(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults, whatever the address; SSE is part of x86_64.
    #[allow(unused_unsafe)]
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

const PRIME_Y: u32 = 2_654_435_761;
const PRIME_Z: u32 = 805_459_861;

impl HashGrid {
    pub fn new(config: HashGridConfig) -> Result<Self, NerfError> {
        let bad = |field, what: &str| Err(NerfError::config(field, what));
        if config.levels == 0 || config.levels > 32 {
            return bad("levels", "must be in 1..=32");
        }
        if config.features_per_level == 0 || config.features_per_level > 8 {
            return bad("features_per_level", "must be in 1..=8");
        }
        if !(4..=24).contains(&config.log2_table_size) {
            return bad("log2_table_size", "must be in 4..=24");
        }
        if config.base_resolution < 2 || config.finest_resolution < config.base_resolution {
            return bad(
                "base_resolution",
                "must be at least 2 and at most finest_resolution",
            );
        }
        if config.finest_resolution > 1 << 20 {
            return bad("finest_resolution", "must be at most 2^20");
        }
        let table = 1usize << config.log2_table_size;
        let growth = if config.levels > 1 {
            ((config.finest_resolution as f64).ln() - (config.base_resolution as f64).ln())
                / (config.levels - 1) as f64
        } else {
            0.0
        };
        let mut levels = Vec::with_capacity(config.levels);
        let mut first_entry = 0;
        for l in 0..config.levels {
            let resolution =
                ((config.base_resolution as f64) * (growth * l as f64).exp()).floor() as u32;
            let vertices = (resolution as u64 + 1).pow(3);
            let dense = vertices <= table as u64;
            let num_entries = if dense { vertices as usize } else { table };
            levels.push(Level {
                resolution,
                first_entry,
                num_entries,
                dense,
            });
            first_entry += num_entries;
        }
        Ok(Self {
            config,
            levels,
            num_entries: first_entry,
        })
    }

    pub fn config(&self) -> &HashGridConfig {
        &self.config
    }

    /// Output width `L · F`.
    pub fn dim(&self) -> usize {
        self.config.levels * self.config.features_per_level
    }

    pub fn num_params(&self) -> usize {
        self.num_entries * self.config.features_per_level
    }

    /// The resolution of each level.
    pub fn resolutions(&self) -> Vec<u32> {
        self.levels.iter().map(|l| l.resolution).collect()
    }

    /// Instant-NGP's initialisation: uniform in ±1e-4, so that the field starts nearly constant.
    pub fn init_params(&self, params: &mut [f32], rng: &mut impl Rng) {
        for p in params.iter_mut() {
            *p = rng.random_range(-1e-4..1e-4);
        }
    }

    /// The entry index of vertex `(x, y, z)` of `level` (what [`HashGrid::corners`] computes for all 8
    /// corners at once).
    #[cfg(test)]
    fn entry(level: &Level, x: u32, y: u32, z: u32) -> usize {
        let local = if level.dense {
            let side = level.resolution as usize + 1;
            x as usize + side * (y as usize + side * z as usize)
        } else {
            // num_entries is a power of two for hashed levels.
            (x ^ y.wrapping_mul(PRIME_Y) ^ z.wrapping_mul(PRIME_Z)) as usize
                & (level.num_entries - 1)
        };
        level.first_entry + local
    }

    /// The 8 entries and trilinear weights of `p` (unit cube) at `level`, corner `c` at offset
    /// `(c & 1, c >> 1 & 1, c >> 2)`.
    #[inline(always)]
    fn corners(level: &Level, p: [f32; 3]) -> ([usize; 8], [f32; 8]) {
        let r = level.resolution as f32;
        let mut base = [0u32; 3];
        let mut frac = [0f32; 3];
        for k in 0..3 {
            let g = p[k].clamp(0.0, 1.0) * r;
            // The cell's lower corner; the upper face (g = r) belongs to the last cell.
            let i = (g as u32).min(level.resolution - 1);
            base[k] = i;
            frac[k] = g - i as f32;
        }
        // The per-axis terms of the index, for the lower and the upper corner: the dense index and
        // the hash are both sums (xors) of one term per axis, so 6 terms give all 8 corners.
        let (tx, ty, tz) = if level.dense {
            let side = level.resolution as usize + 1;
            let (y, z) = (base[1] as usize * side, base[2] as usize * side * side);
            (
                [base[0] as usize, base[0] as usize + 1],
                [y, y + side],
                [z, z + side * side],
            )
        } else {
            let hy = base[1].wrapping_mul(PRIME_Y);
            let hz = base[2].wrapping_mul(PRIME_Z);
            (
                [base[0] as usize, base[0] as usize + 1],
                [hy as usize, hy.wrapping_add(PRIME_Y) as usize],
                [hz as usize, hz.wrapping_add(PRIME_Z) as usize],
            )
        };
        let mask = level.num_entries - 1;
        let (wx, wy, wz) = (
            [1.0 - frac[0], frac[0]],
            [1.0 - frac[1], frac[1]],
            [1.0 - frac[2], frac[2]],
        );
        let mut idx = [0usize; 8];
        let mut w = [0f32; 8];
        for c in 0..8 {
            let (dx, dy, dz) = (c & 1, (c >> 1) & 1, c >> 2);
            let local = if level.dense {
                tx[dx] + ty[dy] + tz[dz]
            } else {
                // num_entries is a power of two for hashed levels; the hash works on u32.
                ((tx[dx] ^ ty[dy] ^ tz[dz]) as u32 as usize) & mask
            };
            idx[c] = level.first_entry + local;
            w[c] = wx[dx] * wy[dy] * wz[dz];
        }
        (idx, w)
    }

    /// The corners and weights of samples `block` (of `n` column-major positions) at `level`, with the
    /// two-feature entries of `table` they address prefetched.
    #[inline(always)]
    fn block_corners(
        level: &Level,
        positions: &[f32],
        n: usize,
        block: std::ops::Range<usize>,
        table: &[f32],
        idx: &mut [[usize; 8]; BLOCK],
        w: &mut [[f32; 8]; BLOCK],
    ) {
        for (k, i) in block.enumerate() {
            let p = [positions[i], positions[n + i], positions[2 * n + i]];
            (idx[k], w[k]) = Self::corners(level, p);
            for &e in &idx[k] {
                prefetch(table.as_ptr().wrapping_add(2 * e));
            }
        }
    }

    /// Encodes `n` positions (column-major `n × 3`, unit cube) into `out` (column-major `n × dim`).
    pub fn encode(&self, params: &[f32], positions: &[f32], n: usize, out: &mut [f32]) {
        let f = self.config.features_per_level;
        debug_assert!(params.len() >= self.num_params());
        debug_assert!(positions.len() >= 3 * n && out.len() >= self.dim() * n);
        for (l, level) in self.levels.iter().enumerate() {
            if f == 2 {
                // Instant-NGP's two features: both from one 8-byte entry per corner.
                let (o0, o1) = out[2 * l * n..(2 * l + 2) * n].split_at_mut(n);
                // In blocks: all corners of a block first, their entries prefetched, then the reads,
                // so that many table reads are in flight at once (the table lives in L2/L3).
                let mut idx = [[0usize; 8]; BLOCK];
                let mut w = [[0f32; 8]; BLOCK];
                let mut i0 = 0;
                while i0 < n {
                    let m = BLOCK.min(n - i0);
                    Self::block_corners(level, positions, n, i0..i0 + m, params, &mut idx, &mut w);
                    for k in 0..m {
                        let (mut a0, mut a1) = (0.0f32, 0.0f32);
                        for c in 0..8 {
                            let e = &params[2 * idx[k][c]..2 * idx[k][c] + 2];
                            a0 += w[k][c] * e[0];
                            a1 += w[k][c] * e[1];
                        }
                        o0[i0 + k] = a0;
                        o1[i0 + k] = a1;
                    }
                    i0 += m;
                }
                continue;
            }
            for i in 0..n {
                let p = [positions[i], positions[n + i], positions[2 * n + i]];
                let (idx, w) = Self::corners(level, p);
                for j in 0..f {
                    let mut acc = 0.0f32;
                    for c in 0..8 {
                        acc += w[c] * params[idx[c] * f + j];
                    }
                    out[(l * f + j) * n + i] = acc;
                }
            }
        }
    }

    /// Accumulates `dL/d(table)` into `grads` from `d_out = dL/d(output)` (column-major `n × dim`) at the
    /// same positions as the forward pass.
    pub fn backward(&self, positions: &[f32], n: usize, d_out: &[f32], grads: &mut [f32]) {
        let f = self.config.features_per_level;
        debug_assert!(grads.len() >= self.num_params());
        for (l, level) in self.levels.iter().enumerate() {
            if f == 2 {
                let (g0, g1) = d_out[2 * l * n..(2 * l + 2) * n].split_at(n);
                let mut idx = [[0usize; 8]; BLOCK];
                let mut w = [[0f32; 8]; BLOCK];
                let mut i0 = 0;
                while i0 < n {
                    let m = BLOCK.min(n - i0);
                    Self::block_corners(level, positions, n, i0..i0 + m, grads, &mut idx, &mut w);
                    for k in 0..m {
                        let (d0, d1) = (g0[i0 + k], g1[i0 + k]);
                        for c in 0..8 {
                            let e = &mut grads[2 * idx[k][c]..2 * idx[k][c] + 2];
                            e[0] += w[k][c] * d0;
                            e[1] += w[k][c] * d1;
                        }
                    }
                    i0 += m;
                }
                continue;
            }
            for i in 0..n {
                let p = [positions[i], positions[n + i], positions[2 * n + i]];
                let (idx, w) = Self::corners(level, p);
                for j in 0..f {
                    let g = d_out[(l * f + j) * n + i];
                    if g == 0.0 {
                        continue;
                    }
                    for c in 0..8 {
                        grads[idx[c] * f + j] += w[c] * g;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn small() -> HashGrid {
        HashGrid::new(HashGridConfig {
            levels: 4,
            features_per_level: 2,
            log2_table_size: 10,
            base_resolution: 4,
            finest_resolution: 32,
        })
        .unwrap()
    }

    #[test]
    fn levels_grow_geometrically_and_switch_to_hashing() {
        let g = HashGrid::new(HashGridConfig::default()).unwrap();
        let r = g.resolutions();
        assert_eq!(r.len(), 16);
        assert_eq!(r[0], 16);
        assert!((2047..=2048).contains(&r[15]), "{r:?}");
        assert!(r.windows(2).all(|w| w[1] > w[0]));
        // 17³ = 4913 vertices fit 2^19 entries; 2048³ do not.
        assert!(g.levels[0].dense && !g.levels[15].dense);
        assert_eq!(g.levels[15].num_entries, 1 << 19);
        let s = small();
        assert_eq!(s.resolutions(), vec![4, 8, 16, 32]);
        // 5³ and 9³ fit 1024 entries, 17³ does not.
        assert_eq!(
            s.levels.iter().map(|l| l.dense).collect::<Vec<_>>(),
            vec![true, true, false, false]
        );
        assert_eq!(s.num_params(), 2 * (125 + 729 + 1024 + 1024));
        assert!(
            HashGrid::new(HashGridConfig {
                base_resolution: 64,
                finest_resolution: 32,
                ..HashGridConfig::default()
            })
            .is_err()
        );
    }

    #[test]
    fn interpolates_vertices_exactly_and_linear_fields_everywhere() {
        let g = small();
        let f = g.config.features_per_level;
        // Table = a linear function of the vertex position on the dense levels: the interpolation
        // reproduces it at any point.
        let mut params = vec![0.0f32; g.num_params()];
        for level in g.levels.iter().filter(|l| l.dense) {
            let side = level.resolution + 1;
            for z in 0..side {
                for y in 0..side {
                    for x in 0..side {
                        let e = HashGrid::entry(level, x, y, z);
                        let r = level.resolution as f32;
                        params[e * f] = 2.0 * x as f32 / r - y as f32 / r + 0.5 * z as f32 / r;
                        params[e * f + 1] = 1.0;
                    }
                }
            }
        }
        let pts = [
            [0.1f32, 0.7, 0.33],
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            [0.5, 0.25, 0.999],
        ];
        let n = pts.len();
        let mut pos = vec![0.0f32; 3 * n];
        for (i, p) in pts.iter().enumerate() {
            for k in 0..3 {
                pos[k * n + i] = p[k];
            }
        }
        let mut out = vec![0.0f32; g.dim() * n];
        g.encode(&params, &pos, n, &mut out);
        for (i, p) in pts.iter().enumerate() {
            let want = 2.0 * p[0] - p[1] + 0.5 * p[2];
            for l in 0..2 {
                assert!(
                    (out[(l * f) * n + i] - want).abs() < 1e-5,
                    "level {l} point {p:?}"
                );
                // Weights sum to one.
                assert!((out[(l * f + 1) * n + i] - 1.0).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn corners_index_their_vertices() {
        let g = HashGrid::new(HashGridConfig::default()).unwrap();
        let p = [0.3172f32, 0.9, 0.0401];
        for level in &g.levels {
            let (idx, w) = HashGrid::corners(level, p);
            let r = level.resolution as f32;
            let base = p.map(|x| (x * r) as u32);
            for (c, &got) in idx.iter().enumerate() {
                let (dx, dy, dz) = ((c & 1) as u32, (c >> 1 & 1) as u32, (c >> 2) as u32);
                let want = HashGrid::entry(level, base[0] + dx, base[1] + dy, base[2] + dz);
                assert_eq!(got, want, "level {} corner {c}", level.resolution);
            }
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn backward_is_the_transpose_of_encode() {
        // The encoding is linear in the table: <d_out, encode(θ)> = <backward(d_out), θ> for any θ, d_out.
        let g = small();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 257;
        let pos: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-0.05..1.05)).collect();
        let params: Vec<f32> = (0..g.num_params())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let d_out: Vec<f32> = (0..g.dim() * n)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut out = vec![0.0f32; g.dim() * n];
        g.encode(&params, &pos, n, &mut out);
        let lhs: f64 = out
            .iter()
            .zip(&d_out)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum();
        let mut grads = vec![0.0f32; g.num_params()];
        g.backward(&pos, n, &d_out, &mut grads);
        let rhs: f64 = grads
            .iter()
            .zip(&params)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum();
        assert!(
            (lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0),
            "{lhs} vs {rhs}"
        );
        // And it accumulates.
        g.backward(&pos, n, &d_out, &mut grads);
        let twice: f64 = grads
            .iter()
            .zip(&params)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum();
        assert!((twice - 2.0 * rhs).abs() < 1e-3 * rhs.abs().max(1.0));
    }

    #[test]
    fn init_is_small_and_seeded() {
        let g = small();
        let mut a = vec![0.0f32; g.num_params()];
        let mut b = vec![0.0f32; g.num_params()];
        g.init_params(&mut a, &mut ChaCha8Rng::seed_from_u64(1));
        g.init_params(&mut b, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(a, b);
        assert!(a.iter().all(|v| v.abs() <= 1e-4) && a.iter().any(|v| *v != 0.0));
    }
}
