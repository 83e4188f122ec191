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
}
