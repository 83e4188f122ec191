//! The view labelling: an MRF over the face adjacency graph, data costs from [`super::views`] plus a
//! Potts cost per edge between different labels, minimised by loopy belief propagation (min-sum) over
//! each face's candidate views only (Waechter et al. use the same sparse label sets).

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
    let energy = |labels: &[u16]| -> f64 {
        (0..num_faces)
            .into_par_iter()
            .map(|f| {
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
            })
            .sum()
    };

    // Incoming messages of face j, slot k, over j's candidates: `msg[3 off(j) + k len(j) ..][.. len(j)]`.
    let total = 3 * cand.views.len();
    let mut old = vec![0f32; total];
    let mut new = vec![0f32; total];
    // The face of each candidate entry, and the entry's index among its face's candidates.
    let mut owner = vec![(0u32, 0u32); cand.views.len()];
    for f in 0..num_faces {
        for (a, e) in cand.range(f).enumerate() {
            owner[e] = (f as u32, a as u32);
        }
    }
    let mut belief = vec![0f32; cand.views.len()];
    let mut best_labels = initial;
    let mut best_energy = energy(&best_labels);
    let chunks_len: Vec<usize> = (0..num_faces).map(|f| 3 * len(f)).collect();
    for iteration in 0..=options.labeling_iterations {
        // Beliefs from the current messages: data cost plus the three incoming messages.
        belief.par_iter_mut().enumerate().for_each(|(e, b)| {
            let (f, a) = (owner[e].0 as usize, owner[e].1 as usize);
            let base = 3 * cand.offsets[f] as usize;
            let l = len(f);
            *b = cand.cost[e] + old[base + a] + old[base + l + a] + old[base + 2 * l + a];
        });
        if iteration > 0 {
            let labels: Vec<u16> = (0..num_faces)
                .into_par_iter()
                .map(|f| argmin_belief(cand, &belief, f))
                .collect();
            let e = energy(&labels);
            if e < best_energy {
                best_energy = e;
                best_labels = labels;
            }
        }
        if iteration == options.labeling_iterations {
            break;
        }
        {
            let mut chunks: Vec<&mut [f32]> = Vec::with_capacity(num_faces);
            let mut rest: &mut [f32] = &mut new;
            for n in chunks_len.iter() {
                let (head, tail) = rest.split_at_mut(*n);
                chunks.push(head);
                rest = tail;
            }
            let (old, belief) = (&old, &belief);
            chunks.into_par_iter().enumerate().for_each(|(j, out)| {
                let lj = len(j);
                if lj == 0 {
                    return;
                }
                let rj = cand.range(j);
                for k in 0..3 {
                    let dst = &mut out[k * lj..(k + 1) * lj];
                    let i = adjacency[j][k];
                    if i == NO_FACE || len(i as usize) == 0 {
                        dst.fill(0.0);
                        continue;
                    }
                    let i = i as usize;
                    let li = len(i);
                    let ri = cand.range(i);
                    let skip = back_slot(i, j as u32);
                    let from_j = 3 * ri.start + skip * li;
                    // h_i(l) = belief_i(l) minus j's own message into i; the message into j is
                    // min(h_i(l_j), min h_i + potts) over j's labels. Both label lists are sorted by view,
                    // so one merge walk pairs them.
                    let h = |a: usize| belief[ri.start + a] - old[from_j + a];
                    let mut min_h = f32::INFINITY;
                    for a in 0..li {
                        min_h = min_h.min(h(a));
                    }
                    let cap = min_h + potts;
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
            });
        }
        std::mem::swap(&mut old, &mut new);
    }
    best_labels
}

/// The candidate of face `f` with the least belief; ties to the lower view.
fn argmin_belief(cand: &Candidates, belief: &[f32], f: usize) -> u16 {
    let mut best = NO_LABEL;
    let mut best_cost = f32::INFINITY;
    for e in cand.range(f) {
        if belief[e] < best_cost {
            best_cost = belief[e];
            best = cand.views[e];
        }
    }
    best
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
