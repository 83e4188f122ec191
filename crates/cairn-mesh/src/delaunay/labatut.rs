//! The visibility graph on the tetrahedra and its minimum cut (Labatut, Pons & Keriven 2009, with the
//! distance-decayed facet weights of COLMAP's `delaunay_mesher`).
//!
//! Every tetrahedron is a node; the source is "outside" (free space) and the sink "inside" (matter).
//! For each input point (also those thinned out of the tetrahedralisation) and each camera that saw
//! it, with `alpha = 1 − exp(−n² / 2σ_v²)` for a point seen in `n` images:
//! * the segment is walked from the point back toward the camera; the cell where the walk ends gets
//!   `alpha` from the source (free space). The walk ends at the camera, or at the first cell outside
//!   the points' convex hull (one with a bounding vertex), since beyond it the bounding vertices' long
//!   thin cells would make every walk long and tell nothing about the surface;
//! * every facet the segment camera → point crosses gets `alpha · (1 − exp(−d² / 2σ²))` on its arc in
//!   the direction of the ray, `d` being the distance from the crossing to the point: cutting there would
//!   put matter in front of a seen point, and the decay lets the surface pass within ~σ of a noisy point;
//! * the cell just behind the point (along the ray) gets `alpha` to the sink;
//! * the cells far outside the points' convex hull (with two or more bounding vertices) are tied to the
//!   source.
//!
//! Each facet also gets, in both directions, Labatut's surface-quality term
//! `λ · ā · (1 − min(cos φ, cos ψ))`, where `ā` is the mean `alpha` of the rays and φ, ψ the angles
//! between the facet's plane and the circumspheres of its two tetrahedra (`cos` = signed distance of
//! the circumcentre to the plane, positive on the tetrahedron's side, over the circumradius). Facets of
//! a well-sampled surface have both circumcentres far off their plane on their own sides (cos ≈ 1), so
//! they are cheap to cut; facets across the matter or of obtuse tetrahedra are expensive.
//!
//! Rays are walked in parallel; their weights are summed as fixed-point integers, so that the sums
//! (and the cut) do not depend on the order in which threads add them.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use super::tetrahedralize::{FACE_VERTICES, NO_TET, Tetrahedralization, morton_order};
use crate::maxflow::Graph;

/// Fixed-point scale of the summed weights (a ray adds at most 1 to one arc).
/// Cells with at least this many bounding vertices are tied to free space (see `label_cells`).
const MIN_BOUNDING: usize = 2;
const FIXED_POINT_SCALE: f64 = (1u64 << 24) as f64;

#[inline]
fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The parameters of the graph's weights.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GraphWeights {
    pub visibility_sigma: f64,
    pub distance_sigma: f64,
    pub quality_regularization: f64,
}

pub(crate) struct CutResult {
    /// Per tetrahedron slot: true when it is inside (sink side).
    pub inside: Vec<bool>,
    pub rays: usize,
    pub flow: f64,
    pub visibility_s: f64,
    /// Building the graph (weights, quality terms) and its max-flow.
    pub graph_s: f64,
    pub cut_s: f64,
}

/// Walks the segment `origin` → `target` from `start` (a tetrahedron containing `origin`), calling
/// `crossed(t, i, s)` for each face `i` of `t` it leaves through at parameter `s`. Stops in the
/// tetrahedron that contains the target, or in the first one with a bounding vertex (outside the
/// points' convex hull, where nothing more is to be learnt and the bounding vertices' long thin
/// tetrahedra would make walks long). Floating point: a near-degenerate crossing may pick a
/// neighbouring facet, which only shifts a weight; the walk always ends.
fn walk_segment(
    tri: &Tetrahedralization,
    start: u32,
    origin: &[f64; 3],
    target: &[f64; 3],
    mut crossed: impl FnMut(u32, usize, f64),
) -> u32 {
    let direction = sub(target, origin);
    let mut t = start;
    let mut entry = 4usize;
    // A guard against a floating-point cycle; real walks are tens of steps.
    let max_steps = 100_000;
    for _ in 0..max_steps {
        let v = tri.cells[t as usize].vertices;
        if v.iter().any(|&x| tri.is_bounding_vertex(x)) {
            return t;
        }
        let mut best_face = 4usize;
        let mut best_s = f64::INFINITY;
        for (i, face) in FACE_VERTICES.iter().enumerate() {
            if i == entry {
                continue;
            }
            let a = &tri.points[v[face[0]] as usize];
            let b = &tri.points[v[face[1]] as usize];
            let c = &tri.points[v[face[2]] as usize];
            // Outward normal (not normalised): the ray leaves through this face when moving along it.
            let normal = cross(&sub(b, a), &sub(c, a));
            let along = dot(&normal, &direction);
            if along > 0.0 {
                let s = dot(&normal, &sub(a, origin)) / along;
                if s < best_s {
                    best_s = s;
                    best_face = i;
                }
            }
        }
        if best_face == 4 || best_s >= 1.0 {
            return t;
        }
        let next = tri.cells[t as usize].neighbors[best_face];
        if next == NO_TET {
            return t;
        }
        crossed(t, best_face, best_s.max(0.0));
        entry = tri.mirror_face(t, best_face);
        t = next;
    }
    t
}

fn circumsphere(tri: &Tetrahedralization, t: usize) -> ([f64; 3], f64) {
    let v = tri.cells[t].vertices;
    let p0 = &tri.points[v[0] as usize];
    let a = sub(&tri.points[v[1] as usize], p0);
    let b = sub(&tri.points[v[2] as usize], p0);
    let c = sub(&tri.points[v[3] as usize], p0);
    let bc = cross(&b, &c);
    let ca = cross(&c, &a);
    let ab = cross(&a, &b);
    let det = 2.0 * dot(&a, &bc);
    let (aa, bb, cc) = (dot(&a, &a), dot(&b, &b), dot(&c, &c));
    let offset = [
        (aa * bc[0] + bb * ca[0] + cc * ab[0]) / det,
        (aa * bc[1] + bb * ca[1] + cc * ab[1]) / det,
        (aa * bc[2] + bb * ca[2] + cc * ab[2]) / det,
    ];
    let radius = dot(&offset, &offset).sqrt();
    (
        [p0[0] + offset[0], p0[1] + offset[1], p0[2] + offset[2]],
        radius,
    )
}

/// cos of the angle between face `i` of `t`'s plane and `t`'s circumsphere.
fn facet_sphere_cos(tri: &Tetrahedralization, t: usize, i: usize, sphere: &([f64; 3], f64)) -> f64 {
    let v = tri.cells[t].vertices;
    let f = FACE_VERTICES[i];
    let a = &tri.points[v[f[0]] as usize];
    let normal = cross(
        &sub(&tri.points[v[f[1]] as usize], a),
        &sub(&tri.points[v[f[2]] as usize], a),
    );
    let norm = dot(&normal, &normal).sqrt();
    // Signed: positive when the circumcentre is on the tetrahedron's side of the face (the normal
    // points away from it), so that obtuse tetrahedra make the facet more expensive.
    let cos = -dot(&normal, &sub(&sphere.0, a)) / (norm * sphere.1);
    if cos.is_finite() {
        cos.clamp(-1.0, 1.0)
    } else {
        0.5
    }
}

/// The rays to cast: every input point (kept or merged into a neighbour by thinning) with the cameras
/// that saw it, as COLMAP does, so that merging points does not weaken the evidence.
pub(crate) struct Rays<'a> {
    pub positions: &'a [[f64; 3]],
    /// Per point, the vertex that represents it (at its position, or the kept neighbour it was merged
    /// into): the walks start next to it.
    pub vertex: &'a [u32],
    pub visibility: &'a [Vec<u32>],
    pub camera_centers: &'a [[f64; 3]],
}

/// Builds the graph, cuts it and returns which tetrahedra are inside.
pub(crate) fn label_cells(
    tri: &Tetrahedralization,
    rays: &Rays<'_>,
    weights: GraphWeights,
) -> CutResult {
    let started = std::time::Instant::now();
    let num_tets = tri.cells.len();
    let vertex_tets = tri.vertex_tets();
    let source: Vec<AtomicU64> = (0..num_tets).map(|_| AtomicU64::new(0)).collect();
    let sink: Vec<AtomicU64> = (0..num_tets).map(|_| AtomicU64::new(0)).collect();
    let facet: Vec<AtomicU64> = (0..4 * num_tets).map(|_| AtomicU64::new(0)).collect();
    let two_sigma_sq = 2.0 * weights.distance_sigma * weights.distance_sigma;
    let two_vis_sigma_sq = 2.0 * weights.visibility_sigma * weights.visibility_sigma;
    // Points in Morton order: consecutive rays touch the same tetrahedra (the tetrahedra were created
    // in a spatially coherent order too), which matters more than anything else for speed here.
    let order = morton_order(rays.positions);
    let (ray_count, alpha_sum_fixed): (usize, u64) = order
        .par_iter()
        .map(|&point_index| {
            let point_index = point_index as usize;
            let cameras = &rays.visibility[point_index];
            if cameras.is_empty() {
                return (0, 0);
            }
            let n = cameras.len() as f64;
            let alpha = 1.0 - (-n * n / two_vis_sigma_sq).exp();
            let alpha_fixed = (alpha * FIXED_POINT_SCALE) as u64;
            let point = &rays.positions[point_index];
            let start = vertex_tets[rays.vertex[point_index] as usize];
            if start == NO_TET {
                return (0, 0);
            }
            let mut count = 0;
            for &camera in cameras {
                let Some(camera_center) = rays.camera_centers.get(camera as usize) else {
                    continue;
                };
                let direction = sub(point, camera_center);
                let length = dot(&direction, &direction).sqrt();
                if length <= 0.0 {
                    continue;
                }
                count += 1;
                // Exactly located cells just in front of and just behind the point, then a walk back
                // toward the camera: walks from the point are short and need no camera cell.
                let step = (1e-3 * weights.distance_sigma).min(0.5 * length) / length;
                let mut state = (point_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    ^ u64::from(camera).wrapping_mul(0xBF58_476D_1CE4_E5B9)
                    | 1;
                let at = |f: f64| {
                    [
                        point[0] + f * direction[0],
                        point[1] + f * direction[1],
                        point[2] + f * direction[2],
                    ]
                };
                let behind = at(step);
                if let Some(cell) = tri.locate(&behind, start, &mut state) {
                    sink[cell as usize].fetch_add(alpha_fixed, Ordering::Relaxed);
                }
                let front = at(-step);
                let Some(front_cell) = tri.locate(&front, start, &mut state) else {
                    continue;
                };
                let remaining = (1.0 - step) * length;
                let last = walk_segment(tri, front_cell, &front, camera_center, |t, i, s| {
                    // Walking backward: the ray (camera → point) crosses this facet from the
                    // neighbour into `t`.
                    let d = step * length + s * remaining;
                    let w = alpha * (1.0 - (-d * d / two_sigma_sq).exp());
                    let n = tri.cells[t as usize].neighbors[i] as usize;
                    facet[4 * n + tri.mirror_face(t, i)]
                        .fetch_add((w * FIXED_POINT_SCALE) as u64, Ordering::Relaxed);
                });
                source[last as usize].fetch_add(alpha_fixed, Ordering::Relaxed);
            }
            (count, alpha_fixed * count as u64)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let visibility_s = started.elapsed().as_secs_f64();

    let started = std::time::Instant::now();
    // The quality term is relative to the mean weight of one ray, so that λ = 1 means "one facet's
    // worst quality weighs as much as an average ray", whatever the visibility weighting.
    let quality_scale = weights.quality_regularization * alpha_sum_fixed as f64
        / FIXED_POINT_SCALE
        / ray_count.max(1) as f64;
    let spheres: Vec<([f64; 3], f64)> = (0..num_tets)
        .into_par_iter()
        .map(|t| {
            if tri.is_live(t) {
                circumsphere(tri, t)
            } else {
                ([0.0; 3], 0.0)
            }
        })
        .collect();
    // Per tetrahedron, the quality term of its faces toward higher-numbered neighbours.
    let quality: Vec<[f32; 4]> = (0..num_tets)
        .into_par_iter()
        .map(|t| {
            let mut out = [0.0f32; 4];
            if !tri.is_live(t) {
                return out;
            }
            for (i, slot) in out.iter_mut().enumerate() {
                let n = tri.cells[t].neighbors[i];
                if n == NO_TET || (n as usize) < t {
                    continue;
                }
                let k = tri.mirror_face(t as u32, i);
                let cos_t = facet_sphere_cos(tri, t, i, &spheres[t]);
                let cos_n = facet_sphere_cos(tri, n as usize, k, &spheres[n as usize]);
                *slot = (1.0 - cos_t.min(cos_n)) as f32;
            }
            out
        })
        .collect();
    drop(spheres);
    let mut graph = Graph::with_capacity(num_tets, 2 * num_tets);
    graph.add_nodes(num_tets);
    // Cells with two or more bounding vertices are far outside the points' convex hull: free space,
    // tied to the source by more than all the rays' evidence. Cells on a hull facet (one bounding
    // vertex) are left to the cut, since the matter behind a hull facet (a ground plane, a wall seen
    // from one side) lies in them.
    let outside_fixed = alpha_sum_fixed.saturating_add(FIXED_POINT_SCALE as u64);
    for t in 0..num_tets {
        let mut s = source[t].load(Ordering::Relaxed);
        if tri.is_live(t)
            && tri.cells[t]
                .vertices
                .iter()
                .filter(|&&v| tri.is_bounding_vertex(v))
                .count()
                >= MIN_BOUNDING
        {
            s = s.saturating_add(outside_fixed);
        }
        let k = sink[t].load(Ordering::Relaxed);
        if s != 0 || k != 0 {
            graph.add_terminal_capacities(
                t,
                s as f64 / FIXED_POINT_SCALE,
                k as f64 / FIXED_POINT_SCALE,
            );
        }
        if !tri.is_live(t) {
            continue;
        }
        for i in 0..4 {
            let n = tri.cells[t].neighbors[i];
            if n == NO_TET || (n as usize) < t {
                continue;
            }
            let k = tri.mirror_face(t as u32, i);
            let q = quality_scale * f64::from(quality[t][i]);
            let forward = facet[4 * t + i].load(Ordering::Relaxed) as f64 / FIXED_POINT_SCALE;
            let backward =
                facet[4 * n as usize + k].load(Ordering::Relaxed) as f64 / FIXED_POINT_SCALE;
            graph.add_edge(t, n as usize, forward + q, backward + q);
        }
    }
    drop(quality);
    drop(facet);
    let graph_s = started.elapsed().as_secs_f64();
    let flow = graph.max_flow();
    let inside = (0..num_tets)
        .map(|t| tri.is_live(t) && !graph.is_source_side(t))
        .collect();
    CutResult {
        inside,
        rays: ray_count,
        flow,
        visibility_s,
        graph_s,
        cut_s: started.elapsed().as_secs_f64() - graph_s,
    }
}

/// The facets between inside and outside cells, counter-clockwise seen from the outside cell, without
/// those that touch a bounding vertex.
pub(crate) fn surface_facets(tri: &Tetrahedralization, inside: &[bool]) -> Vec<[u32; 3]> {
    (0..tri.cells.len())
        .into_par_iter()
        .filter(|&t| inside[t])
        .flat_map_iter(|t| {
            let v = tri.cells[t].vertices;
            (0..4).filter_map(move |i| {
                let n = tri.cells[t].neighbors[i];
                if n == NO_TET || inside[n as usize] {
                    return None;
                }
                let f = FACE_VERTICES[i];
                let face = [v[f[0]], v[f[1]], v[f[2]]];
                if face.iter().any(|&x| tri.is_bounding_vertex(x)) {
                    return None;
                }
                Some(face)
            })
        })
        .collect()
}
