//! The view graph: one node per image, one edge per verified pair with a relative pose, cleaned by the
//! loop consistency of rotations over triangles, and its largest connected part.

use std::collections::{BTreeMap, HashMap};

use cairn_core::ImageId;
use nalgebra::{Rotation3, UnitQuaternion};
use rayon::prelude::*;

use crate::MapperOptions;
use crate::prepare::{Lookup, VerifiedPair};
use crate::verification::pair_pose;

/// A pair in the view graph, oriented from the lower node index to the higher.
#[derive(Clone, Debug)]
pub(crate) struct Edge {
    pub a: usize,
    pub b: usize,
    /// `b`'s camera from `a`'s camera.
    pub b_from_a: Rotation3<f64>,
    /// The pair's inlier count, the edge's weight in the spanning tree.
    pub num_inliers: usize,
    pub median_tri_angle_deg: f64,
}

/// Nodes (images, sorted by id) and edges.
#[derive(Clone, Debug, Default)]
pub(crate) struct ViewGraph {
    pub images: Vec<ImageId>,
    pub edges: Vec<Edge>,
    /// Edges dropped because every triangle they close is inconsistent.
    pub num_triplet_rejected: usize,
}

/// The view graph of the used pairs with at least `global.min_pair_inliers` inliers. Pairs verified
/// without a pose (F only, or a database written by COLMAP) get theirs from the cameras here.
pub(crate) fn build(
    verified: &mut [VerifiedPair],
    lookup: &Lookup<'_>,
    opts: &MapperOptions,
) -> ViewGraph {
    let min_inliers = opts.global.min_pair_inliers;
    verified.par_iter_mut().for_each(|vp| {
        let (a, b) = (vp.image_a, vp.image_b);
        let Some(g) = vp
            .geometry
            .as_mut()
            .filter(|g| g.num_inliers() >= min_inliers)
        else {
            return;
        };
        if !vp.used || (g.cam2_from_cam1.is_some() && g.median_tri_angle_deg.is_some()) {
            return;
        }
        let (Ok(ka), Ok(kb), Ok((ca, cb))) = (
            lookup.keypoints(a),
            lookup.keypoints(b),
            lookup.cameras_of(a, b),
        ) else {
            return;
        };
        if let Some((pose, angle)) = pair_pose(g, ka, kb, ca, cb) {
            g.cam2_from_cam1 = Some(pose);
            g.median_tri_angle_deg = Some(angle);
        }
    });
    let mut pairs: Vec<(ImageId, ImageId, Rotation3<f64>, usize, f64)> = Vec::new();
    for vp in verified.iter().filter(|vp| vp.used) {
        let Some(g) = &vp.geometry else { continue };
        let Some(pose) = g.cam2_from_cam1.filter(|p| p.is_finite()) else {
            continue;
        };
        if g.num_inliers() < min_inliers {
            continue;
        }
        pairs.push((
            vp.image_a,
            vp.image_b,
            pose.rotation.to_rotation_matrix(),
            g.num_inliers(),
            g.median_tri_angle_deg.unwrap_or(0.0),
        ));
    }
    let mut images: Vec<ImageId> = pairs.iter().flat_map(|p| [p.0, p.1]).collect();
    images.sort();
    images.dedup();
    let index: HashMap<ImageId, usize> =
        images.iter().enumerate().map(|(i, &id)| (id, i)).collect();
    let mut edges: Vec<Edge> = pairs
        .into_iter()
        .map(|(ia, ib, r, n, angle)| {
            let (a, b) = (index[&ia], index[&ib]);
            let (a, b, b_from_a) = if a < b {
                (a, b, r)
            } else {
                (b, a, r.inverse())
            };
            Edge {
                a,
                b,
                b_from_a,
                num_inliers: n,
                median_tri_angle_deg: angle,
            }
        })
        .collect();
    edges.sort_by_key(|e| (e.a, e.b));
    // A pair given twice (both orders) keeps its better-supported entry.
    edges.dedup_by(|later, earlier| {
        if (later.a, later.b) != (earlier.a, earlier.b) {
            return false;
        }
        if later.num_inliers > earlier.num_inliers {
            std::mem::swap(later, earlier);
        }
        true
    });
    let mut graph = ViewGraph {
        images,
        edges,
        num_triplet_rejected: 0,
    };
    graph.reject_inconsistent_triplets(opts.global.max_triplet_error_deg.to_radians());
    graph
}

impl ViewGraph {
    /// The rotation from `from`'s camera to `to`'s along edge `e`.
    pub(crate) fn rotation(&self, e: usize, from: usize) -> Rotation3<f64> {
        let edge = &self.edges[e];
        if edge.a == from {
            edge.b_from_a
        } else {
            edge.b_from_a.inverse()
        }
    }

    /// Per node, its neighbours and the edges to them.
    pub(crate) fn adjacency(&self) -> Vec<BTreeMap<usize, usize>> {
        let mut adj = vec![BTreeMap::new(); self.images.len()];
        for (k, e) in self.edges.iter().enumerate() {
            adj[e.a].insert(e.b, k);
            adj[e.b].insert(e.a, k);
        }
        adj
    }

    /// Drops each edge that closes at least one triangle and whose triangles all compose to more than
    /// `max_error_rad` from the identity: a wrong relative rotation breaks every loop through it, while a
    /// right one closes some loop unless both its neighbours in it are wrong too. Edges in no triangle (a
    /// chain) are kept: nothing can check them.
    fn reject_inconsistent_triplets(&mut self, max_error_rad: f64) {
        let adj = self.adjacency();
        let keep: Vec<bool> = (0..self.edges.len())
            .into_par_iter()
            .map(|k| {
                let (a, b) = (self.edges[k].a, self.edges[k].b);
                let (small, large) = if adj[a].len() <= adj[b].len() {
                    (a, b)
                } else {
                    (b, a)
                };
                let mut in_triangle = false;
                for (&c, &ac) in &adj[small] {
                    let Some(&bc) = adj[large].get(&c) else {
                        continue;
                    };
                    in_triangle = true;
                    // a → b → c → a.
                    let (ab, bc_, ca) = (
                        self.rotation(k, a),
                        self.rotation(bc, b),
                        self.rotation(ac, c),
                    );
                    let around = ca * bc_ * ab;
                    if UnitQuaternion::from_rotation_matrix(&around).angle() <= max_error_rad {
                        return true;
                    }
                }
                !in_triangle
            })
            .collect();
        let before = self.edges.len();
        let mut k = 0;
        self.edges.retain(|_| {
            k += 1;
            keep[k - 1]
        });
        self.num_triplet_rejected = before - self.edges.len();
    }

    /// The nodes of the largest connected part (the most images; the lowest node index on a tie), sorted.
    pub(crate) fn largest_component(&self) -> Vec<usize> {
        let n = self.images.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(parent: &mut [usize], mut x: usize) -> usize {
            while parent[x] != x {
                parent[x] = parent[parent[x]];
                x = parent[x];
            }
            x
        }
        for e in &self.edges {
            let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
            if ra != rb {
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
        let mut members: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for i in 0..n {
            let r = find(&mut parent, i);
            members.entry(r).or_default().push(i);
        }
        members
            .into_values()
            .max_by(|x, y| x.len().cmp(&y.len()).then(y[0].cmp(&x[0])))
            .unwrap_or_default()
    }

    /// Keeps only the nodes in `nodes` (sorted) and the edges between them, renumbered.
    pub(crate) fn restrict(&mut self, nodes: &[usize]) {
        let mut new_index = vec![usize::MAX; self.images.len()];
        for (i, &n) in nodes.iter().enumerate() {
            new_index[n] = i;
        }
        self.images = nodes.iter().map(|&n| self.images[n]).collect();
        self.edges
            .retain(|e| new_index[e.a] != usize::MAX && new_index[e.b] != usize::MAX);
        for e in &mut self.edges {
            e.a = new_index[e.a];
            e.b = new_index[e.b];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(x: f64, y: f64, z: f64) -> Rotation3<f64> {
        Rotation3::from_euler_angles(x, y, z)
    }

    #[test]
    fn a_wrong_edge_of_a_triangle_is_rejected_and_chains_are_kept() {
        // World rotations of four cameras; edges 0-1, 1-2, 0-2 (a triangle), and 2-3 (a tail).
        let r = [
            rot(0.0, 0.0, 0.0),
            rot(0.1, 0.2, 0.0),
            rot(0.0, 0.3, 0.1),
            rot(0.2, 0.0, 0.4),
        ];
        let edge = |a: usize, b: usize| Edge {
            a,
            b,
            b_from_a: r[b] * r[a].inverse(),
            num_inliers: 100,
            median_tri_angle_deg: 5.0,
        };
        let mut graph = ViewGraph {
            images: (1..=4).map(ImageId).collect(),
            edges: vec![edge(0, 1), edge(1, 2), edge(0, 2), edge(2, 3)],
            num_triplet_rejected: 0,
        };
        graph.reject_inconsistent_triplets(2f64.to_radians());
        assert_eq!(graph.edges.len(), 4, "consistent triangle and tail kept");
        // 1-2 off by 20°: the triangle breaks. Both other edges of the triangle are in that broken
        // triangle only, so all three go; the tail stays.
        graph.edges[1].b_from_a = rot(0.35, 0.0, 0.0) * graph.edges[1].b_from_a;
        graph.reject_inconsistent_triplets(2f64.to_radians());
        assert_eq!(graph.num_triplet_rejected, 3);
        assert_eq!(graph.edges.len(), 1);
        assert_eq!((graph.edges[0].a, graph.edges[0].b), (2, 3));
        assert_eq!(graph.largest_component(), vec![2, 3]);
    }
}
