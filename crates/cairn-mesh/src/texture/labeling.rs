//! The view labelling: an MRF over the face adjacency graph, data costs from [`super::views`] plus a
//! Potts cost per edge between different labels, minimised by loopy belief propagation (min-sum) over
//! each face's candidate views only (Waechter et al. use the same sparse label sets). Messages are updated
//! in place by sweeps in alternating order; the labelling of least energy seen after a sweep is kept.

use rayon::prelude::*;

use super::TextureOptions;
use super::views::Candidates;

/// The label of a face that no view sees.
pub(crate) const NO_LABEL: u16 = u16::MAX;
/// No neighbour across this edge (a border, or a non-manifold edge's third face).
pub(crate) const NO_FACE: u32 = u32::MAX;

/// Per face, the neighbour across each edge `(f[k], f[k + 1])`, or [`NO_FACE`]. A non-manifold edge links
/// only the first two faces (in face order) that share it.
pub(crate) fn face_adjacency(faces: &[[u32; 3]]) -> Vec<[u32; 3]> {
    let mut edges: Vec<(u64, u32)> = faces
        .par_iter()
        .enumerate()
        .flat_map_iter(|(fi, f)| {
            (0..3).map(move |k| {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
                (key, (fi as u32) * 3 + k as u32)
            })
        })
        .collect();
    edges.par_sort_unstable();
    let mut adjacency = vec![[NO_FACE; 3]; faces.len()];
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j].0 == edges[i].0 {
            j += 1;
        }
        if j - i >= 2 {
            let (fa, ka) = ((edges[i].1 / 3) as usize, (edges[i].1 % 3) as usize);
            let (fb, kb) = ((edges[i + 1].1 / 3) as usize, (edges[i + 1].1 % 3) as usize);
            if fa != fb {
                adjacency[fa][ka] = fb as u32;
                adjacency[fb][kb] = fa as u32;
            }
        }
        i = j;
    }
    adjacency
}

/// The view of every face ([`NO_LABEL`] where it has no candidate).
pub(crate) fn label_faces(
    cand: &Candidates,
    adjacency: &[[u32; 3]],
    options: &TextureOptions,
) -> Vec<u16> {
    let num_faces = adjacency.len();
    let potts = options.smoothness as f32;
    let len = |f: usize| cand.offsets[f + 1] as usize - cand.offsets[f] as usize;
    // Which slot of face `i` looks back at face `j`.
    let back_slot = |i: usize, j: u32| adjacency[i].iter().position(|&x| x == j).unwrap_or(0);

    let initial: Vec<u16> = (0..num_faces)
        .into_par_iter()
        .map(|f| argmin_label(cand, f))
        .collect();
    if potts == 0.0 || options.labeling_iterations == 0 {
        return initial;
    }
    // Summed over fixed blocks, then in order: the same value whatever the number of threads.
    let energy = |labels: &[u16]| -> f64 {
        let face_energy = |f: usize| -> f64 {
            let l = labels[f];
            if l == NO_LABEL {
                return 0.0;
            }
            let r = cand.range(f);
            let data = cand.views[r.clone()]
                .iter()
                .position(|&v| v == l)
                .map_or(0.0, |k| cand.cost[r.start + k] as f64);
            let cuts = adjacency[f]
                .iter()
                .filter(|&&g| g != NO_FACE && (g as usize) > f)
                .filter(|&&g| labels[g as usize] != l)
                .count();
            data + potts as f64 * cuts as f64
        };
        (0..num_faces.div_ceil(4096))
            .into_par_iter()
            .map(|b| {
                (b * 4096..((b + 1) * 4096).min(num_faces))
                    .map(face_energy)
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    };

    // Incoming messages of face j, slot k, over j's candidates: `msg[3 off(j) + k len(j) ..][.. len(j)]`.
    // Incoming messages, updated in place by sequential sweeps over the faces that alternate between
    // forward and backward order (Gauss-Seidel): a message then crosses the whole mesh in one sweep,
    // where synchronous (Jacobi) updates move it one face per iteration, far too slow on 1 M faces.
    let total = 3 * cand.views.len();
    let mut msgs = vec![0f32; total];
    let mut best_labels = initial;
    let mut best_energy = energy(&best_labels);
    let mut scratch: Vec<f32> = Vec::new();
    for sweep in 0..options.labeling_iterations {
        let forward = sweep % 2 == 0;
        for step in 0..num_faces {
            let j = if forward { step } else { num_faces - 1 - step };
            let lj = len(j);
            if lj == 0 {
                continue;
            }
            let rj = cand.range(j);
            scratch.clear();
            scratch.resize(3 * lj, 0.0);
            for k in 0..3 {
                let i = adjacency[j][k];
                if i == NO_FACE || len(i as usize) == 0 {
                    continue;
                }
                let i = i as usize;
                let li = len(i);
                let ri = cand.range(i);
                let skip = back_slot(i, j as u32);
                let base_i = 3 * ri.start;
                // h_i(l) = D_i(l) + the messages into i from its other neighbours; the message into j is
                // min(h_i(l_j), min h_i + potts) over j's labels. Both label lists are sorted by view, so
                // one merge walk pairs them.
                let h = |a: usize| -> f32 {
                    let mut v = cand.cost[ri.start + a];
                    for kk in 0..3 {
                        if kk != skip {
                            v += msgs[base_i + kk * li + a];
                        }
                    }
                    v
                };
                let mut min_h = f32::INFINITY;
                for a in 0..li {
                    min_h = min_h.min(h(a));
                }
                let cap = min_h + potts;
                let dst = &mut scratch[k * lj..(k + 1) * lj];
                let mut min_m = f32::INFINITY;
                let mut a = 0;
                for (b, d) in dst.iter_mut().enumerate() {
                    let view = cand.views[rj.start + b];
                    while a < li && cand.views[ri.start + a] < view {
                        a += 1;
                    }
                    let m = if a < li && cand.views[ri.start + a] == view {
                        h(a).min(cap)
                    } else {
                        cap
                    };
                    *d = m;
                    min_m = min_m.min(m);
                }
                for d in dst.iter_mut() {
                    *d -= min_m;
                }
            }
            msgs[3 * rj.start..3 * rj.end].copy_from_slice(&scratch);
        }
        let labels: Vec<u16> = (0..num_faces)
            .into_par_iter()
            .map(|f| {
                let base = 3 * cand.offsets[f] as usize;
                let l = len(f);
                let r = cand.range(f);
                let mut best = NO_LABEL;
                let mut best_cost = f32::INFINITY;
                for (a, e) in r.enumerate() {
                    let c =
                        cand.cost[e] + msgs[base + a] + msgs[base + l + a] + msgs[base + 2 * l + a];
                    if c < best_cost {
                        best_cost = c;
                        best = cand.views[e];
                    }
                }
                best
            })
            .collect();
        let e = energy(&labels);
        if e < best_energy {
            best_energy = e;
            best_labels = labels;
        }
    }
    best_labels
}

/// The candidate of face `f` with the least data cost; ties to the lower view.
fn argmin_label(cand: &Candidates, f: usize) -> u16 {
    let r = cand.range(f);
    let mut best = NO_LABEL;
    let mut best_cost = f32::INFINITY;
    for i in r {
        let c = cand.cost[i];
        if c < best_cost {
            best_cost = c;
            best = cand.views[i];
        }
    }
    best
}
