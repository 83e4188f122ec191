//! Seam levelling. Global: Lempitsky & Ivanov's adjustment in Waechter et al.'s form, an additive colour
//! correction `g` per (vertex, view) minimising
//! `Σ_seam vertices Σ_view pairs (f_a + g_a − f_b − g_b)² + λ Σ_chart edges (g_u − g_w)² + ε Σ g²`,
//! where `f` is the vertex's colour in a view averaged along its seam edges. The normal equations are a
//! sparse symmetric positive definite system, solved for the three channels at once by Jacobi-
//! preconditioned conjugate gradients; the correction is interpolated over each face of each patch.
//! Local: the seam difference left after levelling (each view against the mean of the views at the
//! vertex) is added at the seam pixels and faded linearly to zero over a strip of `blend_strip_px`
//! pixels into the patch (feathering toward the common seam colour, a simpler stand-in for Waechter's
//! Poisson editing of the strip).

use std::collections::VecDeque;

use rayon::prelude::*;

use super::labeling::{NO_FACE, NO_LABEL};
use super::patches::{MASK_COVERED, MASK_EMPTY, Patch, barycentric, project};
use super::{PreparedView, TextureOptions};
use crate::TriangleMesh;
use crate::render::sample_bilinear;

/// Weight λ of the correction's smoothness along chart edges, against 1 for a seam difference.
const SMOOTHNESS_WEIGHT: f64 = 1.0;
/// Ridge ε that pins the free constant of each connected group of corrections to zero.
const RIDGE_WEIGHT: f64 = 1e-3;
/// Relative residual at which conjugate gradients stop.
const CG_TOLERANCE: f64 = 3e-3;
/// How far inside its face (pixels) a seam colour is sampled.
const INWARD_PX: f64 = 1.5;
/// Rows per block of the solver's sums (see `solve`).
const SUM_BLOCK: usize = 4096;
/// Samples per half seam edge (from the vertex to the edge's midpoint).
const EDGE_SAMPLES: usize = 5;

/// The levelling's result: a correction per (vertex, view) slot, and the seam statistics.
pub(crate) struct Leveling {
    /// Slots of vertex `v`: `vertex_offsets[v] .. vertex_offsets[v + 1]`, their views in `slot_views`.
    pub vertex_offsets: Vec<u32>,
    pub slot_views: Vec<u16>,
    /// Global correction per slot (grey levels).
    pub correction: Vec<[f32; 3]>,
    /// Per slot, the seam difference left after the global correction: the mean over the vertex's
    /// sampled views minus this view (zero away from seams).
    pub residual: Vec<[f32; 3]>,
    pub jump_before: f64,
    pub jump_after: f64,
    pub iterations: usize,
}

impl Leveling {
    #[inline]
    pub fn slot(&self, vertex: u32, view: u16) -> Option<usize> {
        let a = self.vertex_offsets[vertex as usize] as usize;
        let b = self.vertex_offsets[vertex as usize + 1] as usize;
        self.slot_views[a..b]
            .iter()
            .position(|&v| v == view)
            .map(|k| a + k)
    }
}

pub(crate) fn global_leveling(
    mesh: &TriangleMesh,
    views: &[PreparedView],
    labels: &[u16],
    adjacency: &[[u32; 3]],
    options: &TextureOptions,
) -> Leveling {
    let nv = mesh.positions.len();
    // Slots: the sorted unique (vertex, view) pairs of labelled faces.
    let mut keys: Vec<u64> = mesh
        .faces
        .par_iter()
        .zip(labels.par_iter())
        .filter(|(_, l)| **l != NO_LABEL)
        .flat_map_iter(|(f, &l)| f.iter().map(move |&v| ((v as u64) << 16) | l as u64))
        .collect();
    keys.par_sort_unstable();
    keys.dedup();
    let mut vertex_offsets = vec![0u32; nv + 1];
    for &k in &keys {
        vertex_offsets[(k >> 16) as usize + 1] += 1;
    }
    for v in 0..nv {
        vertex_offsets[v + 1] += vertex_offsets[v];
    }
    let slot_views: Vec<u16> = keys.iter().map(|&k| (k & 0xffff) as u16).collect();
    drop(keys);
    let ns = slot_views.len();
    let mut lev = Leveling {
        vertex_offsets,
        slot_views,
        correction: vec![[0.0; 3]; ns],
        residual: vec![[0.0; 3]; ns],
        jump_before: 0.0,
        jump_after: 0.0,
        iterations: 0,
    };

    // Seam colours: along every seam edge, each side's view sampled from each endpoint to the midpoint.
    let mut colour_sum = vec![[0f64; 3]; ns];
    let mut colour_count = vec![0u32; ns];
    // (edge start, edge end, opposite corner, the face's view)
    let mut seam_edges: Vec<(u32, u32, u32, u16)> = Vec::new();
    for (f, face) in mesh.faces.iter().enumerate() {
        let lf = labels[f];
        for k in 0..3 {
            let g = adjacency[f][k];
            if g == NO_FACE || labels[g as usize] == lf {
                continue;
            }
            if lf != NO_LABEL {
                seam_edges.push((face[k], face[(k + 1) % 3], face[(k + 2) % 3], lf));
            }
        }
    }
    let samples: Vec<[[f32; 3]; 2]> = seam_edges
        .par_iter()
        .map(|&(a, b, o, l)| {
            let view = &views[l as usize];
            let pa = project(view, &mesh.positions[a as usize]);
            let pb = project(view, &mesh.positions[b as usize]);
            let po = project(view, &mesh.positions[o as usize]);
            let mut out = [[0f32; 3]; 2];
            for (end, (p, q)) in [(pa, pb), (pb, pa)].into_iter().enumerate() {
                for s in 0..EDGE_SAMPLES {
                    let t = 0.5 * s as f64 / (EDGE_SAMPLES - 1) as f64;
                    let (ex, ey) = (p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t);
                    // A little inside this face: on the edge itself the photo may blend in whatever lies
                    // beyond (the background at a silhouette).
                    let (dx, dy) = (po[0] - ex, po[1] - ey);
                    let d = dx.hypot(dy);
                    let step = if d > 0.0 {
                        INWARD_PX.min(0.5 * d) / d
                    } else {
                        0.0
                    };
                    let (x, y) = (ex + dx * step, ey + dy * step);
                    let c =
                        sample_bilinear(view.view.rgb, view.width, view.height, x as f32, y as f32);
                    for ch in 0..3 {
                        out[end][ch] += c[ch] / EDGE_SAMPLES as f32;
                    }
                }
            }
            out
        })
        .collect();
    for (&(a, b, _, l), s) in seam_edges.iter().zip(&samples) {
        for (v, c) in [(a, s[0]), (b, s[1])] {
            if let Some(slot) = lev.slot(v, l) {
                for ch in 0..3 {
                    colour_sum[slot][ch] += c[ch] as f64;
                }
                colour_count[slot] += 1;
            }
        }
    }
    let colour: Vec<[f64; 3]> = colour_sum
        .iter()
        .zip(&colour_count)
        .map(|(s, &n)| {
            if n == 0 {
                [0.0; 3]
            } else {
                [s[0] / n as f64, s[1] / n as f64, s[2] / n as f64]
            }
        })
        .collect();
    drop(samples);

    // Seam pairs: the sampled slots of each vertex, pairwise.
    let mut pairs: Vec<(u32, u32)> = Vec::new();
    for v in 0..nv {
        let a = lev.vertex_offsets[v] as usize;
        let b = lev.vertex_offsets[v + 1] as usize;
        for i in a..b {
            if colour_count[i] == 0 {
                continue;
            }
            for j in i + 1..b {
                if colour_count[j] > 0 {
                    pairs.push((i as u32, j as u32));
                }
            }
        }
    }
    let jump = |g: &[[f32; 3]]| -> f64 {
        if pairs.is_empty() {
            return 0.0;
        }
        let s: f64 = pairs
            .iter()
            .map(|&(i, j)| {
                let (i, j) = (i as usize, j as usize);
                (0..3)
                    .map(|ch| {
                        (colour[i][ch] + g[i][ch] as f64 - colour[j][ch] - g[j][ch] as f64).abs()
                    })
                    .sum::<f64>()
                    / 3.0
            })
            .sum();
        s / pairs.len() as f64
    };
    lev.jump_before = jump(&lev.correction);

    if options.seam_leveling && !pairs.is_empty() {
        let (g, iterations) = solve(mesh, labels, &lev, &pairs, &colour, options);
        lev.correction = g;
        lev.iterations = iterations;
    }
    lev.jump_after = jump(&lev.correction);

    // What is left at each seam vertex: the mean of its sampled views minus each view.
    for v in 0..nv {
        let a = lev.vertex_offsets[v] as usize;
        let b = lev.vertex_offsets[v + 1] as usize;
        let sampled: Vec<usize> = (a..b).filter(|&i| colour_count[i] > 0).collect();
        if sampled.len() < 2 {
            continue;
        }
        let mut mean = [0f64; 3];
        for &i in &sampled {
            for ch in 0..3 {
                mean[ch] += (colour[i][ch] + lev.correction[i][ch] as f64) / sampled.len() as f64;
            }
        }
        for &i in &sampled {
            for ch in 0..3 {
                lev.residual[i][ch] =
                    (mean[ch] - colour[i][ch] - lev.correction[i][ch] as f64) as f32;
            }
        }
    }
    lev
}

/// Builds the normal equations and solves them by conjugate gradients; returns the correction and the
/// number of iterations.
fn solve(
    mesh: &TriangleMesh,
    labels: &[u16],
    lev: &Leveling,
    pairs: &[(u32, u32)],
    colour: &[[f64; 3]],
    options: &TextureOptions,
) -> (Vec<[f32; 3]>, usize) {
    let ns = lev.slot_views.len();
    // Off-diagonal couplings (i < j) with their weights: chart edges, then seam pairs.
    let mut couplings: Vec<(u64, f64)> = mesh
        .faces
        .par_iter()
        .zip(labels.par_iter())
        .filter(|(_, l)| **l != NO_LABEL)
        .flat_map_iter(|(f, &l)| {
            (0..3).filter_map(move |k| {
                let a = lev.slot(f[k], l)? as u64;
                let b = lev.slot(f[(k + 1) % 3], l)? as u64;
                Some(((a.min(b) << 32) | a.max(b), SMOOTHNESS_WEIGHT))
            })
        })
        .collect();
    couplings.extend(pairs.iter().map(|&(i, j)| {
        let (a, b) = (i.min(j) as u64, i.max(j) as u64);
        ((a << 32) | b, 1.0)
    }));
    couplings.par_sort_unstable_by_key(|c| c.0);
    let mut merged: Vec<(u32, u32, f64)> = Vec::with_capacity(couplings.len());
    for (key, w) in couplings {
        let (i, j) = ((key >> 32) as u32, key as u32);
        match merged.last_mut() {
            Some(last) if last.0 == i && last.1 == j => last.2 += w,
            _ => merged.push((i, j, w)),
        }
    }
    // CSR of the symmetric matrix (without the diagonal, kept apart).
    let mut diag = vec![RIDGE_WEIGHT; ns];
    let mut row_len = vec![0u32; ns + 1];
    for &(i, j, w) in &merged {
        diag[i as usize] += w;
        diag[j as usize] += w;
        row_len[i as usize + 1] += 1;
        row_len[j as usize + 1] += 1;
    }
    for i in 0..ns {
        row_len[i + 1] += row_len[i];
    }
    let row_start = row_len;
    let mut fill: Vec<u32> = row_start[..ns].to_vec();
    let mut cols = vec![0u32; row_start[ns] as usize];
    let mut vals = vec![0f64; row_start[ns] as usize];
    for &(i, j, w) in &merged {
        for (r, c) in [(i, j), (j, i)] {
            let at = fill[r as usize] as usize;
            cols[at] = c;
            vals[at] = -w;
            fill[r as usize] += 1;
        }
    }
    drop(merged);
    // Right-hand side: each seam pair pulls slot i toward f_j − f_i.
    let mut rhs = vec![[0f64; 3]; ns];
    for &(i, j) in pairs {
        let (i, j) = (i as usize, j as usize);
        for ch in 0..3 {
            let d = colour[j][ch] - colour[i][ch];
            rhs[i][ch] += d;
            rhs[j][ch] -= d;
        }
    }
    // Jacobi-preconditioned conjugate gradients, three right-hand sides at once, with the vector
    // updates fused into three passes per iteration (memory traffic, not arithmetic, bounds it).
    let add3 = |s: [f64; 3], t: [f64; 3]| [s[0] + t[0], s[1] + t[1], s[2] + t[2]];
    let inv_diag: Vec<f64> = diag.iter().map(|d| 1.0 / d).collect();
    let mut x = vec![[0f64; 3]; ns];
    let mut r = rhs.clone();
    let mut p: Vec<[f64; 3]> = r
        .iter()
        .zip(&inv_diag)
        .map(|(ri, d)| [ri[0] * d, ri[1] * d, ri[2] * d])
        .collect();
    // Sums are taken over fixed blocks and then in block order, so the result does not depend on the
    // number of threads.
    let mut rz = r
        .iter()
        .zip(&p)
        .map(|(a, b)| [a[0] * b[0], a[1] * b[1], a[2] * b[2]])
        .fold([0.0; 3], add3);
    let b_norm: [f64; 3] = rhs
        .iter()
        .map(|a| [a[0] * a[0], a[1] * a[1], a[2] * a[2]])
        .fold([0.0; 3], add3)
        .map(f64::sqrt);
    let mut ap = vec![[0f64; 3]; ns];
    let mut iterations = 0;
    for _ in 0..options.leveling_max_iterations {
        iterations += 1;
        // ap = A p and pᵀ A p.
        let pap = ap
            .par_chunks_mut(SUM_BLOCK)
            .enumerate()
            .map(|(block, rows)| {
                let mut sum = [0.0; 3];
                for (o, out) in rows.iter_mut().enumerate() {
                    let row = block * SUM_BLOCK + o;
                    let d = diag[row];
                    let pr = p[row];
                    let mut acc = [d * pr[0], d * pr[1], d * pr[2]];
                    for k in row_start[row] as usize..row_start[row + 1] as usize {
                        let c = cols[k] as usize;
                        let v = vals[k];
                        acc[0] += v * p[c][0];
                        acc[1] += v * p[c][1];
                        acc[2] += v * p[c][2];
                    }
                    *out = acc;
                    sum = add3(sum, [pr[0] * acc[0], pr[1] * acc[1], pr[2] * acc[2]]);
                }
                sum
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold([0.0; 3], add3);
        let alpha: [f64; 3] =
            std::array::from_fn(|ch| if pap[ch] > 0.0 { rz[ch] / pap[ch] } else { 0.0 });
        // x += α p, r −= α A p, and the new rᵀ z and rᵀ r with z = r / diag (z is not stored: it is
        // recomputed in the p update).
        let (rz_new, rr) = x
            .par_chunks_mut(SUM_BLOCK)
            .zip(r.par_chunks_mut(SUM_BLOCK))
            .enumerate()
            .map(|(block, (xs, rs))| {
                let mut out = ([0.0; 3], [0.0; 3]);
                for (o, (xi, ri)) in xs.iter_mut().zip(rs.iter_mut()).enumerate() {
                    let i = block * SUM_BLOCK + o;
                    let (pi, api, d) = (p[i], ap[i], inv_diag[i]);
                    for ch in 0..3 {
                        xi[ch] += alpha[ch] * pi[ch];
                        ri[ch] -= alpha[ch] * api[ch];
                        out.0[ch] += ri[ch] * ri[ch] * d;
                        out.1[ch] += ri[ch] * ri[ch];
                    }
                }
                out
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold(([0.0; 3], [0.0; 3]), |a, b| {
                (add3(a.0, b.0), add3(a.1, b.1))
            });
        if (0..3).all(|ch| rr[ch].sqrt() <= CG_TOLERANCE * b_norm[ch].max(1e-12)) {
            break;
        }
        let beta: [f64; 3] = std::array::from_fn(|ch| {
            if rz[ch] > 0.0 {
                rz_new[ch] / rz[ch]
            } else {
                0.0
            }
        });
        rz = rz_new;
        p.par_iter_mut()
            .zip(r.par_iter().zip(inv_diag.par_iter()))
            .for_each(|(pi, (ri, &d))| {
                for ch in 0..3 {
                    pi[ch] = ri[ch] * d + beta[ch] * pi[ch];
                }
            });
    }
    let g = x
        .iter()
        .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
        .collect();
    (g, iterations)
}

/// Adds the corrections to every photo patch: the global one interpolated over each face, then (when
/// asked) the local strip blending along seam edges.
pub(crate) fn apply(
    patches: &mut [Patch],
    lev: &Leveling,
    mesh: &TriangleMesh,
    labels: &[u16],
    adjacency: &[[u32; 3]],
    options: &TextureOptions,
) {
    let strip = options.blend_strip_px as usize;
    patches.par_iter_mut().for_each(|patch| {
        if patch.label == NO_LABEL {
            return;
        }
        let l = patch.label;
        let (w, h) = (patch.width, patch.height);
        let slot_of = |v: u32| lev.slot(v, l);
        let mut correction = vec![[0f32; 3]; w * h];
        if options.seam_leveling {
            for r in 0..h {
                for c in 0..w {
                    let k = patch.face_px[r * w + c];
                    if k == u32::MAX {
                        continue;
                    }
                    let face = mesh.faces[patch.faces[k as usize] as usize];
                    let bw =
                        barycentric(&patch.corners[k as usize], c as f32 + 0.5, r as f32 + 0.5);
                    let bw = clamp_weights(bw);
                    let mut acc = [0f32; 3];
                    for (corner, &wt) in bw.iter().enumerate() {
                        if let Some(s) = slot_of(face[corner]) {
                            for ch in 0..3 {
                                acc[ch] += wt * lev.correction[s][ch];
                            }
                        }
                    }
                    correction[r * w + c] = acc;
                }
            }
        }
        if options.local_blending {
            local_blend(patch, lev, mesh, labels, adjacency, strip, &mut correction);
        }
        for (i, c) in correction.iter().enumerate() {
            if patch.mask[i] != MASK_COVERED {
                continue;
            }
            for ch in 0..3 {
                patch.rgb[i * 3 + ch] = (patch.rgb[i * 3 + ch] + c[ch]).clamp(0.0, 255.0);
            }
        }
    });
}

fn clamp_weights(w: [f32; 3]) -> [f32; 3] {
    let c = [w[0].max(0.0), w[1].max(0.0), w[2].max(0.0)];
    let s = c[0] + c[1] + c[2];
    if s > 0.0 {
        [c[0] / s, c[1] / s, c[2] / s]
    } else {
        [1.0 / 3.0; 3]
    }
}

/// Feathers the remaining seam difference into the patch: seam edges (toward a face of another view) are
/// drawn with the residual interpolated between their endpoints, and each covered pixel within `strip`
/// pixels (4-connected distance) of one gets that value scaled by `1 − distance / strip`.
fn local_blend(
    patch: &Patch,
    lev: &Leveling,
    mesh: &TriangleMesh,
    labels: &[u16],
    adjacency: &[[u32; 3]],
    strip: usize,
    correction: &mut [[f32; 3]],
) {
    let (w, h) = (patch.width, patch.height);
    let l = patch.label;
    let mut dist = vec![u16::MAX; w * h];
    let mut target = vec![[0f32; 3]; w * h];
    let mut queue = VecDeque::new();
    for (k, &f) in patch.faces.iter().enumerate() {
        let face = mesh.faces[f as usize];
        for e in 0..3 {
            let g = adjacency[f as usize][e];
            if g == NO_FACE || labels[g as usize] == l || labels[g as usize] == NO_LABEL {
                continue;
            }
            let (a, b) = (face[e], face[(e + 1) % 3]);
            let (Some(sa), Some(sb)) = (lev.slot(a, l), lev.slot(b, l)) else {
                continue;
            };
            let (ra, rb) = (lev.residual[sa], lev.residual[sb]);
            let pa = patch.corners[k][e];
            let pb = patch.corners[k][(e + 1) % 3];
            let len = ((pb[0] - pa[0]).hypot(pb[1] - pa[1])).ceil() as usize * 2 + 1;
            for s in 0..=len {
                let t = s as f32 / len as f32;
                let x = pa[0] + (pb[0] - pa[0]) * t;
                let y = pa[1] + (pb[1] - pa[1]) * t;
                let c = (x.max(0.0) as usize).min(w - 1);
                let r = (y.max(0.0) as usize).min(h - 1);
                let i = r * w + c;
                if dist[i] != 0 {
                    dist[i] = 0;
                    target[i] = std::array::from_fn(|ch| ra[ch] + (rb[ch] - ra[ch]) * t);
                    queue.push_back(i);
                }
            }
        }
    }
    while let Some(i) = queue.pop_front() {
        let d = dist[i] as usize;
        if d + 1 >= strip {
            continue;
        }
        let (r, c) = (i / w, i % w);
        let mut visit = |j: usize| {
            if dist[j] == u16::MAX && patch.mask[j] != MASK_EMPTY {
                dist[j] = (d + 1) as u16;
                target[j] = target[i];
                queue.push_back(j);
            }
        };
        if c > 0 {
            visit(i - 1);
        }
        if c + 1 < w {
            visit(i + 1);
        }
        if r > 0 {
            visit(i - w);
        }
        if r + 1 < h {
            visit(i + w);
        }
    }
    for i in 0..w * h {
        if dist[i] != u16::MAX && patch.mask[i] == MASK_COVERED {
            let fade = 1.0 - dist[i] as f32 / strip as f32;
            for ch in 0..3 {
                correction[i][ch] += target[i][ch] * fade;
            }
        }
    }
}
