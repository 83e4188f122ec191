//! A dense cloud against a true surface, ETH3D's way (Schöps et al., CVPR 2017): **precision** is the
//! share of the cloud's points within `τ` of the true surface, **recall** the share of the true surface
//! within `τ` of the cloud, and F1 their harmonic mean. The true surface is given as dense samples (for
//! the demo, the rendered depth maps back-projected), so distances are to the nearest sample.

use std::collections::HashMap;

use serde::Serialize;

/// Precision, recall and F1 at one tolerance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CloudScore {
    pub tolerance: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

/// Points bucketed in cubes of side `cell`, for "is there a point within `cell`" queries.
struct Grid<'a> {
    points: &'a [[f64; 3]],
    cell: f64,
    /// Sorted point indices and, per occupied cube, its range in them.
    order: Vec<u32>,
    cubes: HashMap<[i64; 3], (u32, u32)>,
}

impl<'a> Grid<'a> {
    fn new(points: &'a [[f64; 3]], cell: f64) -> Self {
        let key = |p: &[f64; 3]| p.map(|c| (c / cell).floor() as i64);
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        order.sort_unstable_by_key(|&i| key(&points[i as usize]));
        let mut cubes = HashMap::new();
        let mut start = 0;
        while start < order.len() {
            let k = key(&points[order[start] as usize]);
            let mut end = start + 1;
            while end < order.len() && key(&points[order[end] as usize]) == k {
                end += 1;
            }
            cubes.insert(k, (start as u32, end as u32));
            start = end;
        }
        Self {
            points,
            cell,
            order,
            cubes,
        }
    }

    /// The distance from `q` to the nearest point of the grid, or `cap` when none is nearer (rings of
    /// cubes are searched outward until no nearer point can lie beyond them).
    fn nearest(&self, q: &[f64; 3], cap: f64) -> f64 {
        let c = q.map(|v| (v / self.cell).floor() as i64);
        let mut best2 = cap * cap;
        let max_ring = (cap / self.cell).ceil() as i64 + 1;
        for ring in 0..=max_ring {
            // Every point in ring `ring` is at least (ring - 1) cells away.
            let reach = (ring - 1).max(0) as f64 * self.cell;
            if reach * reach >= best2 {
                break;
            }
            for dz in -ring..=ring {
                for dy in -ring..=ring {
                    for dx in -ring..=ring {
                        if dx.abs().max(dy.abs()).max(dz.abs()) != ring {
                            continue;
                        }
                        let Some(&(a, b)) = self.cubes.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                        else {
                            continue;
                        };
                        for &i in &self.order[a as usize..b as usize] {
                            let p = &self.points[i as usize];
                            let d2 = (p[0] - q[0]).powi(2)
                                + (p[1] - q[1]).powi(2)
                                + (p[2] - q[2]).powi(2);
                            best2 = best2.min(d2);
                        }
                    }
                }
            }
        }
        best2.sqrt()
    }

    /// Whether a point of the grid lies within `cell` of `q`.
    fn has_neighbor(&self, q: &[f64; 3]) -> bool {
        let c = q.map(|v| (v / self.cell).floor() as i64);
        let r2 = self.cell * self.cell;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let Some(&(a, b)) = self.cubes.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    for &i in &self.order[a as usize..b as usize] {
                        let p = &self.points[i as usize];
                        let d2 =
                            (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                        if d2 <= r2 {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// `cloud` against the samples `truth` of the true surface at tolerance `tolerance` (same units).
pub fn score_cloud(cloud: &[[f64; 3]], truth: &[[f64; 3]], tolerance: f64) -> CloudScore {
    use rayon::prelude::*;
    let share = |of: &[[f64; 3]], grid: &Grid| {
        if of.is_empty() {
            return 0.0;
        }
        let hits = of.par_iter().filter(|p| grid.has_neighbor(p)).count();
        hits as f64 / of.len() as f64
    };
    let precision = share(cloud, &Grid::new(truth, tolerance));
    let recall = share(truth, &Grid::new(cloud, tolerance));
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    CloudScore {
        tolerance,
        precision,
        recall,
        f1,
    }
}

/// The mean nearest-neighbour distances between two point sets, both ways, each distance capped at
/// `cap` (so that a few far outliers do not dominate), and their mean: the Chamfer distance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ChamferDistance {
    /// From each point of the first set (a mesh's samples: accuracy) to the second.
    pub accuracy: f64,
    /// From each point of the second set (the truth: completeness) to the first.
    pub completeness: f64,
    pub chamfer: f64,
    pub cap: f64,
}

/// The Chamfer distance between `estimate` and `truth` (see [`ChamferDistance`]).
pub fn chamfer_distance(estimate: &[[f64; 3]], truth: &[[f64; 3]], cap: f64) -> ChamferDistance {
    use rayon::prelude::*;
    let mean = |of: &[[f64; 3]], to: &[[f64; 3]]| {
        if of.is_empty() {
            return cap;
        }
        // Cubes of a tenth of the cap: few points per cube, few rings per query.
        let grid = Grid::new(to, cap / 10.0);
        of.par_iter().map(|p| grid.nearest(p, cap)).sum::<f64>() / of.len() as f64
    };
    let accuracy = mean(estimate, truth);
    let completeness = mean(truth, estimate);
    ChamferDistance {
        accuracy,
        completeness,
        chamfer: 0.5 * (accuracy + completeness),
        cap,
    }
}

/// Points spread over a mesh's faces, about one per `spacing²` of area (at least one per face), at
/// positions drawn from a hash of the face index (deterministic): how a mesh is compared with point
/// samples of the true surface.
pub fn sample_mesh(positions: &[[f64; 3]], faces: &[[u32; 3]], spacing: f64) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    let unit = |h: u64| (h >> 11) as f64 / (1u64 << 53) as f64;
    for (fi, f) in faces.iter().enumerate() {
        let [a, b, c] = f.map(|v| nalgebra::Vector3::from(positions[v as usize]));
        let area = 0.5 * (b - a).cross(&(c - a)).norm();
        let n = ((area / (spacing * spacing)).round() as usize).max(1);
        for k in 0..n {
            let mut h = (fi as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (k as u64);
            h ^= h >> 33;
            h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
            let u = unit(h);
            h ^= h >> 29;
            h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
            let v = unit(h);
            // Uniform over the triangle: fold the unit square's upper half back.
            let (u, v) = if u + v > 1.0 {
                (1.0 - u, 1.0 - v)
            } else {
                (u, v)
            };
            let p = a + (b - a) * u + (c - a) * v;
            out.push([p.x, p.y, p.z]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_noisy_half_of_a_plane() {
        // The truth: a 1 × 1 plane sampled every 0.01; the cloud: its left half, lifted by 0.005, and 100
        // points far off.
        let truth: Vec<[f64; 3]> = (0..100)
            .flat_map(|i| (0..100).map(move |j| [i as f64 * 0.01, j as f64 * 0.01, 0.0]))
            .collect();
        let mut cloud: Vec<[f64; 3]> = truth
            .iter()
            .filter(|p| p[0] < 0.495)
            .map(|p| [p[0], p[1], 0.005])
            .collect();
        cloud.extend((0..100).map(|i| [i as f64, 5.0, 5.0]));
        let s = score_cloud(&cloud, &truth, 0.01);
        assert!((s.precision - 5000.0 / 5100.0).abs() < 1e-9, "{s:?}");
        // Within 0.01 of the lifted left half: the left half itself (0.005 away); the next column is
        // sqrt(0.01² + 0.005²) away.
        assert!((s.recall - 0.5).abs() < 1e-9, "{s:?}");
        let tight = score_cloud(&cloud, &truth, 0.004);
        assert_eq!(tight.precision, 0.0);
    }

    #[test]
    fn chamfer_of_a_lifted_half_plane() {
        let truth: Vec<[f64; 3]> = (0..100)
            .flat_map(|i| (0..100).map(move |j| [i as f64 * 0.01, j as f64 * 0.01, 0.0]))
            .collect();
        let lifted: Vec<[f64; 3]> = truth.iter().map(|p| [p[0], p[1], 0.003]).collect();
        let d = chamfer_distance(&lifted, &truth, 0.05);
        assert!(
            (d.accuracy - 0.003).abs() < 1e-12 && (d.chamfer - 0.003).abs() < 1e-12,
            "{d:?}"
        );
        // Half the truth is 0.3 to 1 away from the left half: capped at 0.05.
        let half: Vec<[f64; 3]> = truth.iter().copied().filter(|p| p[0] < 0.495).collect();
        let d = chamfer_distance(&half, &truth, 0.05);
        assert_eq!(d.accuracy, 0.0);
        assert!(
            d.completeness > 0.4 * 0.05 && d.completeness < 0.5 * 0.05,
            "{d:?}"
        );
    }

    #[test]
    fn mesh_samples_cover_the_faces_evenly() {
        // A unit square of two triangles, sampled every 0.01: about 10 000 points, all on the square.
        let positions = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let samples = sample_mesh(&positions, &[[0, 1, 2], [0, 2, 3]], 0.01);
        assert_eq!(samples.len(), 10_000);
        assert!(
            samples
                .iter()
                .all(|p| p[2] == 0.0 && (0.0..=1.0).contains(&p[0]))
        );
        let left = samples.iter().filter(|p| p[0] < 0.5).count();
        assert!((left as f64 / 10_000.0 - 0.5).abs() < 0.03, "{left}");
    }
}
