//! The view graph: one node per image, one edge per verified pair with a relative pose, cleaned by the
//! loop consistency of rotations over triangles, and its largest connected part.

use std::collections::{BTreeMap, HashMap};

use cairn_core::{ImageId, Rigid3};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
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
    /// Where `b`'s centre lies seen from `a`'s camera: a unit direction (the pair's scale is free).
    pub b_center_in_a: Vector3<f64>,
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
    let mut pairs: Vec<(ImageId, ImageId, Rigid3, usize, f64)> = Vec::new();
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
            pose,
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
        .map(|(ia, ib, pose, n, angle)| {
            let (a, b) = (index[&ia], index[&ib]);
            let (a, b, b_from_a) = if a < b {
                (a, b, pose)
            } else {
                (b, a, pose.inverse())
            };
            // b's centre in a's frame: x_a = −R_baᵀ t_ba (zero for a panoramic pair).
            let center = b_from_a.inverse().translation;
            Edge {
                a,
                b,
                b_from_a: b_from_a.rotation.to_rotation_matrix(),
                b_center_in_a: center.try_normalize(1e-12).unwrap_or_else(Vector3::zeros),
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

/// The root of `x` in a union-find forest, halving the path on the way.
fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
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

    /// The maximum spanning tree by inlier count (Kruskal), as `(edge, from, to)` in breadth-first order
    /// from `root`: `from` is reached before `to`.
    pub(crate) fn spanning_tree(&self, root: usize) -> Vec<(usize, usize, usize)> {
        let n = self.images.len();
        let mut order: Vec<usize> = (0..self.edges.len()).collect();
        order.sort_by(|&x, &y| {
            self.edges[y]
                .num_inliers
                .cmp(&self.edges[x].num_inliers)
                .then(x.cmp(&y))
        });
        let mut parent: Vec<usize> = (0..n).collect();
        let mut tree: Vec<Vec<usize>> = vec![Vec::new(); n];
        for k in order {
            let e = &self.edges[k];
            let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
            if ra != rb {
                parent[ra] = rb;
                tree[e.a].push(k);
                tree[e.b].push(k);
            }
        }
        let mut out = Vec::with_capacity(n.saturating_sub(1));
        let mut seen = vec![false; n];
        if root < n {
            seen[root] = true;
        }
        let mut queue = std::collections::VecDeque::from([root]);
        while let Some(i) = queue.pop_front() {
            for &k in tree.get(i).into_iter().flatten() {
                let e = &self.edges[k];
                let j = if e.a == i { e.b } else { e.a };
                if !seen[j] {
                    seen[j] = true;
                    out.push((k, i, j));
                    queue.push_back(j);
                }
            }
        }
        out
    }

    /// Where `to`'s centre lies seen from `from`'s camera along edge `e`, a unit direction.
    pub(crate) fn center_direction(&self, e: usize, from: usize) -> Vector3<f64> {
        let edge = &self.edges[e];
        if edge.a == from {
            edge.b_center_in_a
        } else {
            // a's centre in b's frame: the opposite direction, turned into b's frame.
            -(edge.b_from_a * edge.b_center_in_a)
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
                // The third nodes from the endpoint with fewer neighbours.
                let (small, large) = if adj[a].len() <= adj[b].len() {
                    (a, b)
                } else {
                    (b, a)
                };
                let mut in_triangle = false;
                for (&c, &small_c) in &adj[small] {
                    let Some(&large_c) = adj[large].get(&c) else {
                        continue;
                    };
                    in_triangle = true;
                    let (ac, bc) = if small == a {
                        (small_c, large_c)
                    } else {
                        (large_c, small_c)
                    };
                    // a → b → c → a.
                    let around = self.rotation(ac, c) * self.rotation(bc, b) * self.rotation(k, a);
                    if UnitQuaternion::from_rotation_matrix(&around).angle() <= max_error_rad {
                        return true;
                    }
                }
                !in_triangle
            })
            .collect();
        self.num_triplet_rejected = self.retain_edges(&keep);
    }

    /// Keeps the edges whose flag in `keep` (one per edge) is set; returns how many went.
    pub(crate) fn retain_edges(&mut self, keep: &[bool]) -> usize {
        let before = self.edges.len();
        let mut flags = keep.iter();
        self.edges
            .retain(|_| flags.next().copied().unwrap_or(false));
        before - self.edges.len()
    }

    /// The nodes of the largest connected part (the most images; the lowest node index on a tie), sorted.
    pub(crate) fn largest_component(&self) -> Vec<usize> {
        let n = self.images.len();
        let mut parent: Vec<usize> = (0..n).collect();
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
            b_center_in_a: Vector3::x(),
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

    #[test]
    fn in_a_dense_graph_only_the_wrong_edge_goes() {
        // Five cameras, every pair an edge, and a sixth seen from 0 and 1 only: the nodes' degrees
        // differ, so triangles are searched from either end of an edge.
        let r: Vec<Rotation3<f64>> = (0..6)
            .map(|i| rot(0.1 * i as f64, 0.05 * (i * i) as f64, -0.07 * i as f64))
            .collect();
        let edge = |a: usize, b: usize| Edge {
            a,
            b,
            b_from_a: r[b] * r[a].inverse(),
            b_center_in_a: Vector3::x(),
            num_inliers: 100,
            median_tri_angle_deg: 5.0,
        };
        let mut edges = Vec::new();
        for a in 0..5 {
            for b in a + 1..5 {
                edges.push(edge(a, b));
            }
        }
        edges.push(edge(0, 5));
        edges.push(edge(1, 5));
        let wrong = edges.iter().position(|e| (e.a, e.b) == (2, 3)).unwrap();
        edges[wrong].b_from_a = rot(0.0, 0.0, 0.3) * edges[wrong].b_from_a;
        let mut graph = ViewGraph {
            images: (1..=6).map(ImageId).collect(),
            edges,
            num_triplet_rejected: 0,
        };
        graph.reject_inconsistent_triplets(2f64.to_radians());
        assert_eq!(graph.num_triplet_rejected, 1);
        assert!(graph.edges.iter().all(|e| (e.a, e.b) != (2, 3)));
    }
}
