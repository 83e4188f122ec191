//! The screened Poisson system on one level and its Jacobi-preconditioned conjugate-gradient solve.
//!
//! In grid units (cell size 1) the level minimises
//! `Σ_edges (χ_hi − χ_lo − g_e)² + Σ_samples β_i χ(p_i)²`, where `g_e = −h (V_lo + V_hi)·axis / 2` is the
//! jump the splatted normal field `V` asks for along the edge (the indicator falls by one across the
//! surface, outward), `χ(p)` is trilinear and `β_i` the screening weight of sample `i`. The normal
//! equations are the graph Laplacian of the band (a missing neighbour outside the domain drops its edge:
//! Neumann) plus the screening term; border nodes of a band keep their given values (Dirichlet).

use super::grid::{Level, NONE};
use rayon::prelude::*;

/// Per sample, the 8 corner nodes of its cell at one level and its trilinear weights.
pub(crate) struct SampleStencil {
    pub nodes: Vec<[u32; 8]>,
    pub weights: Vec<[f32; 8]>,
}

impl SampleStencil {
    /// `points` are in the unit cube.
    pub fn new(level: &Level, points: &[[f64; 3]]) -> Self {
        let res = level.res as f64;
        let (nodes, weights): (Vec<[u32; 8]>, Vec<[f32; 8]>) = points
            .par_iter()
            .map(|p| {
                let mut cell = [0u32; 3];
                let mut frac = [0.0f64; 3];
                for a in 0..3 {
                    let g = (p[a] * res).clamp(0.0, res - 1e-9);
                    let c = (g.floor() as u32).min(level.res - 1);
                    cell[a] = c;
                    frac[a] = g - c as f64;
                }
                let corners = level.cell_corners_from(level.find(cell[0], cell[1], cell[2]));
                let mut w = [0.0f32; 8];
                for (c, wc) in w.iter_mut().enumerate() {
                    if corners[c] == NONE {
                        continue;
                    }
                    let mut v = 1.0;
                    for (a, f) in frac.iter().enumerate() {
                        v *= if (c >> a) & 1 == 1 { *f } else { 1.0 - f };
                    }
                    *wc = v as f32;
                }
                (corners.map(|n| if n == NONE { 0 } else { n }), w)
            })
            .unzip();
        Self { nodes, weights }
    }

    /// Trilinear interpolation of per-node values at every sample.
    pub fn interpolate(&self, values: &[f32]) -> Vec<f32> {
        self.nodes
            .par_iter()
            .zip(&self.weights)
            .map(|(n, w)| (0..8).map(|k| w[k] * values[n[k] as usize]).sum())
            .collect()
    }
}

/// For each node, the samples whose cell it is a corner of, with their weights (a transposed
/// [`SampleStencil`]), so that splatting and the screening product gather instead of scatter.
pub(crate) struct NodeSamples {
    pub offsets: Vec<u32>,
    pub entries: Vec<(u32, f32)>,
}

impl NodeSamples {
    pub fn new(num_nodes: usize, stencil: &SampleStencil) -> Self {
        let mut offsets = vec![0u32; num_nodes + 1];
        for (n, w) in stencil.nodes.iter().zip(&stencil.weights) {
            for k in 0..8 {
                if w[k] != 0.0 {
                    offsets[n[k] as usize + 1] += 1;
                }
            }
        }
        for i in 0..num_nodes {
            offsets[i + 1] += offsets[i];
        }
        let mut fill = offsets.clone();
        let mut entries = vec![(0u32, 0.0f32); offsets[num_nodes] as usize];
        for (s, (n, w)) in stencil.nodes.iter().zip(&stencil.weights).enumerate() {
            for k in 0..8 {
                if w[k] != 0.0 {
                    let slot = &mut fill[n[k] as usize];
                    entries[*slot as usize] = (s as u32, w[k]);
                    *slot += 1;
                }
            }
        }
        Self { offsets, entries }
    }

    #[inline]
    pub fn of(&self, node: usize) -> &[(u32, f32)] {
        &self.entries[self.offsets[node] as usize..self.offsets[node + 1] as usize]
    }

    /// Per node, `Σ w · values[sample]` over its samples, `channels` values per sample.
    pub fn gather(&self, values: &[f32], channels: usize) -> Vec<f32> {
        let n = self.offsets.len() - 1;
        let mut out = vec![0.0f32; n * channels];
        out.par_chunks_mut(channels)
            .enumerate()
            .for_each(|(node, dst)| {
                for &(s, w) in self.of(node) {
                    let src = &values[s as usize * channels..(s as usize + 1) * channels];
                    for (d, v) in dst.iter_mut().zip(src) {
                        *d += w * v;
                    }
                }
            });
        out
    }
}

/// The screening term summed per cell, `M_c = Σ_{i in c} β_i w_i w_iᵀ`: where cells hold several
/// samples (the coarse levels) one 8×8 product per cell is cheaper than one rank-one product per sample.
pub(crate) struct CellScreening {
    corners: Vec<[u32; 8]>,
    matrices: Vec<[f32; 64]>,
    /// Per node, `cell << 3 | corner` of the cells it is a corner of.
    offsets: Vec<u32>,
    entries: Vec<u32>,
}

impl CellScreening {
    /// `None` when cells hold too few samples for the sums to pay.
    pub fn new(num_nodes: usize, stencil: &SampleStencil, beta: &[f32]) -> Option<Self> {
        let mut keys: Vec<(u32, u32)> = stencil
            .nodes
            .par_iter()
            .zip(&stencil.weights)
            .enumerate()
            .filter(|(_, (_, w))| w.iter().any(|&v| v != 0.0))
            .map(|(i, (n, _))| (n[0], i as u32))
            .collect();
        keys.par_sort_unstable();
        let mut starts: Vec<usize> = Vec::new();
        for i in 0..keys.len() {
            if i == 0 || keys[i].0 != keys[i - 1].0 {
                starts.push(i);
            }
        }
        if starts.len() * 3 > keys.len() {
            return None;
        }
        starts.push(keys.len());
        let (corners, matrices): (Vec<[u32; 8]>, Vec<[f32; 64]>) = starts
            .par_windows(2)
            .map(|g| {
                let mut m = [0.0f32; 64];
                for &(_, s) in &keys[g[0]..g[1]] {
                    let w = &stencil.weights[s as usize];
                    let b = beta[s as usize];
                    for r in 0..8 {
                        let bw = b * w[r];
                        for c in 0..8 {
                            m[r * 8 + c] += bw * w[c];
                        }
                    }
                }
                (stencil.nodes[keys[g[0]].1 as usize], m)
            })
            .unzip();
        let mut offsets = vec![0u32; num_nodes + 1];
        for c in &corners {
            for &n in c {
                offsets[n as usize + 1] += 1;
            }
        }
        for i in 0..num_nodes {
            offsets[i + 1] += offsets[i];
        }
        let mut fill = offsets.clone();
        let mut entries = vec![0u32; offsets[num_nodes] as usize];
        for (ci, c) in corners.iter().enumerate() {
            for (k, &n) in c.iter().enumerate() {
                let slot = &mut fill[n as usize];
                entries[*slot as usize] = ((ci as u32) << 3) | k as u32;
                *slot += 1;
            }
        }
        Some(Self {
            corners,
            matrices,
            offsets,
            entries,
        })
    }

    #[inline]
    fn of(&self, node: usize) -> &[u32] {
        &self.entries[self.offsets[node] as usize..self.offsets[node + 1] as usize]
    }
}

/// One level's system.
pub(crate) struct System<'a> {
    pub level: &'a Level,
    pub stencil: &'a SampleStencil,
    pub node_samples: &'a NodeSamples,
    /// Screening weight per sample, in grid units.
    pub beta: &'a [f32],
    /// The same screening summed per cell, when that is cheaper.
    pub cells: Option<&'a CellScreening>,
}

pub(crate) struct SolveResult {
    pub iterations: usize,
    /// `‖b − A x‖ / ‖b‖` at the end.
    pub relative_residual: f64,
}

impl System<'_> {
    /// The right-hand side from the normal field `field` (3 per node, physical units, h = cell size in
    /// the unit cube).
    pub fn rhs(&self, field: &[f32]) -> Vec<f32> {
        let h = 1.0 / self.level.res as f32;
        let level = self.level;
        let mut b = vec![0.0f32; level.num_nodes];
        b.par_iter_mut().enumerate().for_each(|(n, bn)| {
            if level.fixed[n] {
                return;
            }
            let nb = &level.neighbors[n];
            let mut sum = 0.0;
            for (k, &m) in nb.iter().enumerate() {
                if m == NONE {
                    continue;
                }
                let axis = k / 2;
                let g = -0.5 * h * (field[n * 3 + axis] + field[m as usize * 3 + axis]);
                // The edge's target jump counts + where this node is the upper end, − where the lower.
                if k % 2 == 0 {
                    sum += g;
                } else {
                    sum -= g;
                }
            }
            *bn = sum;
        });
        b
    }

    /// Per sample `β_i w_iᵀ x` (or per cell and corner `(M_c x_c)_k`), for [`Self::apply`] to gather.
    fn screening_products(&self, x: &[f32], out: &mut [f32]) {
        if let Some(cells) = self.cells {
            out[..cells.corners.len() * 8]
                .par_chunks_mut(8)
                .zip(&cells.corners)
                .zip(&cells.matrices)
                .for_each(|((o, c), m)| {
                    let xc = c.map(|n| x[n as usize]);
                    for (r, or) in o.iter_mut().enumerate() {
                        let row = &m[r * 8..r * 8 + 8];
                        *or = row.iter().zip(&xc).map(|(a, b)| a * b).sum();
                    }
                });
            return;
        }
        out.par_iter_mut()
            .zip(&self.stencil.nodes)
            .zip(&self.stencil.weights)
            .zip(self.beta)
            .for_each(|(((o, n), w), &beta)| {
                let mut v = 0.0;
                for k in 0..8 {
                    v += w[k] * x[n[k] as usize];
                }
                *o = beta * v;
            });
    }

    /// `out = A x` on the unknown nodes (0 on fixed ones); `sample_buf` has one slot per sample.
    fn apply(&self, x: &[f32], out: &mut [f32], sample_buf: &mut [f32]) {
        self.screening_products(x, sample_buf);
        let level = self.level;
        let buf = &*sample_buf;
        out.par_iter_mut().enumerate().for_each(|(n, o)| {
            if level.fixed[n] {
                *o = 0.0;
                return;
            }
            let nb = &level.neighbors[n];
            let mut v = 0.0;
            let mut deg = 0.0;
            for &m in nb {
                if m != NONE {
                    v -= x[m as usize];
                    deg += 1.0;
                }
            }
            v += deg * x[n];
            match self.cells {
                Some(cells) => {
                    for &e in cells.of(n) {
                        v += buf[e as usize];
                    }
                }
                None => {
                    for &(s, w) in self.node_samples.of(n) {
                        v += w * buf[s as usize];
                    }
                }
            }
            *o = v;
        });
    }

    fn diagonal(&self) -> Vec<f32> {
        let level = self.level;
        (0..level.num_nodes)
            .into_par_iter()
            .map(|n| {
                if level.fixed[n] {
                    return 1.0;
                }
                let deg = level.neighbors[n].iter().filter(|&&m| m != NONE).count() as f32;
                let screen: f32 = match self.cells {
                    Some(cells) => cells
                        .of(n)
                        .iter()
                        .map(|&e| {
                            let k = (e & 7) as usize;
                            cells.matrices[(e >> 3) as usize][k * 9]
                        })
                        .sum(),
                    None => self
                        .node_samples
                        .of(n)
                        .iter()
                        .map(|&(s, w)| self.beta[s as usize] * w * w)
                        .sum(),
                };
                (deg + screen).max(1e-6)
            })
            .collect()
    }

    /// Improves `x` (whose fixed nodes hold their given values) by at most `max_iterations` steps of
    /// Jacobi-preconditioned conjugate gradients, stopping early at `‖r‖ ≤ tolerance ‖b‖`.
    pub fn solve(
        &self,
        b: &[f32],
        x: &mut [f32],
        max_iterations: usize,
        tolerance: f64,
    ) -> SolveResult {
        let n = self.level.num_nodes;
        let buf_len = match self.cells {
            Some(cells) => cells.corners.len() * 8,
            None => self.stencil.nodes.len(),
        };
        let mut sample_buf = vec![0.0f32; buf_len];
        let mut r = vec![0.0f32; n];
        self.apply(x, &mut r, &mut sample_buf);
        let fixed = &self.level.fixed;
        r.par_iter_mut()
            .zip(b)
            .zip(fixed)
            .for_each(|((ri, &bi), &f)| *ri = if f { 0.0 } else { bi - *ri });
        let b_norm = dot(b, b).sqrt().max(1e-30);
        let inv_diag: Vec<f32> = self.diagonal().into_iter().map(|d| 1.0 / d).collect();
        let mut z: Vec<f32> = r.par_iter().zip(&inv_diag).map(|(a, d)| a * d).collect();
        let mut p = z.clone();
        let mut q = vec![0.0f32; n];
        let mut rz = dot(&r, &z);
        let mut r_norm = dot(&r, &r).sqrt();
        let mut iterations = 0;
        while iterations < max_iterations && r_norm > tolerance * b_norm && rz > 0.0 {
            self.apply(&p, &mut q, &mut sample_buf);
            let pq = dot(&p, &q);
            if pq <= 0.0 {
                break;
            }
            let alpha = (rz / pq) as f32;
            x.par_iter_mut()
                .zip(&p)
                .for_each(|(xi, &pi)| *xi += alpha * pi);
            r.par_iter_mut()
                .zip(&q)
                .for_each(|(ri, &qi)| *ri -= alpha * qi);
            z.par_iter_mut()
                .zip(&r)
                .zip(&inv_diag)
                .for_each(|((zi, &ri), &d)| *zi = ri * d);
            let rz_new = dot(&r, &z);
            let beta = (rz_new / rz) as f32;
            rz = rz_new;
            p.par_iter_mut()
                .zip(&z)
                .for_each(|(pi, &zi)| *pi = zi + beta * *pi);
            r_norm = dot(&r, &r).sqrt();
            iterations += 1;
        }
        SolveResult {
            iterations,
            relative_residual: r_norm / b_norm,
        }
    }
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.par_chunks(4096)
        .zip(b.par_chunks(4096))
        .map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(&u, &v)| u as f64 * v as f64)
                .sum::<f64>()
        })
        .sum()
}
