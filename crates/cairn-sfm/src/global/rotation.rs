//! Rotation averaging (Chatterjee and Govindu, "Robust relative rotation averaging", 2017): rotations
//! from a maximum spanning tree of the view graph, then iteratively reweighted least squares in the
//! tangent space of SO(3), first with L1 weights, then with the Geman-McClure loss.
//!
//! Each camera's `cam_from_world` rotation `R_i` is updated on the left, `R_i ← exp(w_i) R_i`. An edge
//! `b_from_a` wants `R_b R_aᵀ = R_ba`; to first order, with `Q = R_b R_aᵀ`, that is
//! `w_b − Q w_a = log(R_ba Qᵀ)`. The normal equations of these 3-vectors are solved matrix-free by
//! conjugate gradients: `Qᵀ Q = I`, so each node's diagonal block is a multiple of the identity and the
//! Jacobi preconditioner is one number per node.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use super::cg::conjugate_gradients;
use super::view_graph::ViewGraph;

/// The rotations and how they came out.
pub(crate) struct Averaged {
    /// `cam_from_world` per node of the graph.
    pub rotations: Vec<Rotation3<f64>>,
    pub iterations: usize,
}

/// Options of [`average`].
pub(crate) struct RotationOptions {
    pub max_iterations: usize,
    /// Geman-McClure scale, radians.
    pub loss_scale_rad: f64,
}

/// The angle between edge `k`'s relative rotation and the one `rotations` imply, radians.
pub(crate) fn edge_error_rad(graph: &ViewGraph, rotations: &[Rotation3<f64>], k: usize) -> f64 {
    let e = &graph.edges[k];
    let implied = rotations[e.b] * rotations[e.a].inverse();
    log(&(e.b_from_a * implied.inverse())).norm()
}

/// The rotation's axis times its angle, through the quaternion: `Rotation3`'s own goes through
/// `acos` of the trace, which is NaN when rounding puts the trace of a near-identity rotation above 3.
fn log(r: &Rotation3<f64>) -> Vector3<f64> {
    UnitQuaternion::from_rotation_matrix(r).scaled_axis()
}

/// Rotations for a connected graph, `root`'s held at the identity.
pub(crate) fn average(graph: &ViewGraph, root: usize, options: &RotationOptions) -> Averaged {
    let mut rotations = spanning_tree(graph, root);
    let iterations = refine(graph, root, &mut rotations, options);
    Averaged {
        rotations,
        iterations,
    }
}

/// Rotations chained along the maximum spanning tree by inlier count, from `root`.
fn spanning_tree(graph: &ViewGraph, root: usize) -> Vec<Rotation3<f64>> {
    let mut rotations = vec![Rotation3::identity(); graph.images.len()];
    for (k, from, to) in graph.spanning_tree(root) {
        rotations[to] = graph.rotation(k, from) * rotations[from];
    }
    rotations
}

/// IRLS: L1 weights until the updates settle, then Geman-McClure. Returns the iterations run.
fn refine(
    graph: &ViewGraph,
    root: usize,
    rotations: &mut [Rotation3<f64>],
    options: &RotationOptions,
) -> usize {
    let n = rotations.len();
    let m = graph.edges.len();
    if n < 2 || m == 0 {
        return 0;
    }
    // Per edge: Q = R_b R_aᵀ, the residual log(R_ba Qᵀ) and the weight.
    let mut q = vec![Rotation3::identity(); m];
    let mut r = vec![Vector3::zeros(); m];
    let mut w = vec![0.0; m];
    let mut x = vec![Vector3::zeros(); n];
    let mut l1 = true;
    let sigma2 = options.loss_scale_rad * options.loss_scale_rad;
    for iteration in 0..options.max_iterations {
        for (k, e) in graph.edges.iter().enumerate() {
            q[k] = rotations[e.b] * rotations[e.a].inverse();
            r[k] = log(&(e.b_from_a * q[k].inverse()));
            let norm2 = r[k].norm_squared();
            w[k] = if l1 {
                1.0 / norm2.sqrt().max(1e-4)
            } else {
                sigma2 / (norm2 + sigma2).powi(2)
            };
        }
        x = solve_step(graph, root, &q, &r, &w);
        let mut largest: f64 = 0.0;
        for (rot, xi) in rotations.iter_mut().zip(&x) {
            *rot = Rotation3::new(*xi) * *rot;
            largest = largest.max(xi.norm());
        }
        if largest < 1e-5 {
            if l1 {
                l1 = false;
            } else {
                return iteration + 1;
            }
        }
    }
    options.max_iterations
}

/// The weighted normal equations `Aᵀ W A x = Aᵀ W r` of one IRLS step, the root's rows and columns left
/// out, solved matrix-free by conjugate gradients with the Jacobi preconditioner (each node's diagonal
/// block is its summed weight times the identity).
fn solve_step(
    graph: &ViewGraph,
    root: usize,
    q: &[Rotation3<f64>],
    r: &[Vector3<f64>],
    w: &[f64],
) -> Vec<Vector3<f64>> {
    let mut b = vec![Vector3::zeros(); graph.images.len()];
    let mut diag = vec![0.0; graph.images.len()];
    for (k, e) in graph.edges.iter().enumerate() {
        b[e.b] += w[k] * r[k];
        b[e.a] -= w[k] * (q[k].inverse() * r[k]);
        diag[e.a] += w[k];
        diag[e.b] += w[k];
    }
    b[root] = Vector3::zeros();
    let precondition = |res: &[Vector3<f64>], z: &mut [Vector3<f64>]| {
        for (i, (z, res)) in z.iter_mut().zip(res).enumerate() {
            *z = if i == root || diag[i] <= 0.0 {
                Vector3::zeros()
            } else {
                res / diag[i]
            };
        }
    };
    let apply = |p: &[Vector3<f64>], out: &mut [Vector3<f64>]| {
        out.iter_mut().for_each(|o| *o = Vector3::zeros());
        for (k, e) in graph.edges.iter().enumerate() {
            let d = w[k] * (p[e.b] - q[k] * p[e.a]);
            out[e.b] += d;
            out[e.a] -= q[k].inverse() * d;
        }
        out[root] = Vector3::zeros();
    };
    conjugate_gradients(
        &b,
        precondition,
        apply,
        1e-10,
        (3 * graph.images.len()).min(500),
    )
}

#[cfg(test)]
mod tests {
    use super::super::view_graph::Edge;
    use super::*;
    use cairn_core::ImageId;

    #[test]
    fn noisy_relative_rotations_and_an_outlier_average_to_the_truth() {
        // 12 cameras, every pair an edge, 1° noise on each, one edge 60° wrong.
        let n = 12;
        let truth: Vec<Rotation3<f64>> = (0..n)
            .map(|i| {
                let t = i as f64;
                Rotation3::from_euler_angles(0.3 * t.sin(), 0.5 * t, 0.2 * t.cos())
            })
            .collect();
        let mut edges = Vec::new();
        let mut s = 1u64;
        let mut noise = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2f64.to_radians()
        };
        for a in 0..n {
            for b in a + 1..n {
                let jitter = Rotation3::from_euler_angles(noise(), noise(), noise());
                edges.push(Edge {
                    a,
                    b,
                    b_from_a: jitter * truth[b] * truth[a].inverse(),
                    b_center_in_a: Vector3::x(),
                    num_inliers: 100 + a + b,
                    median_tri_angle_deg: 5.0,
                });
            }
        }
        edges[5].b_from_a = Rotation3::from_euler_angles(1.0, 0.0, 0.0) * edges[5].b_from_a;
        let graph = ViewGraph {
            images: (1..=n as u32).map(ImageId).collect(),
            edges,
            num_triplet_rejected: 0,
        };
        let out = average(
            &graph,
            0,
            &RotationOptions {
                max_iterations: 100,
                loss_scale_rad: 5f64.to_radians(),
            },
        );
        let worst = (0..n)
            .map(|i| {
                let rel = out.rotations[i] * out.rotations[0].inverse();
                let true_rel = truth[i] * truth[0].inverse();
                (rel * true_rel.inverse()).angle().to_degrees()
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.5, "worst rotation error {worst}°");
        assert!(edge_error_rad(&graph, &out.rotations, 5).to_degrees() > 50.0);
    }
}
