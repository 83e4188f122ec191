//! Global positioning (Pan et al., "Global Structure-from-Motion Revisited", GLOMAP, 2024): with the
//! rotations known, every observation gives a ray `v` in the world, and camera centres `c`, points `X`
//! and one scale `d ≥ 0` per observation are found jointly from a random start by minimising
//! `Σ ρ(‖v − d (X − c)‖)` (the BATA loss, Huber `ρ`): bounded, so a wrong start cannot dominate. No
//! translation averaging.
//!
//! Levenberg-Marquardt: each observation's `d` is eliminated in closed form; after that an observation
//! couples its point and its camera only through `δX − δc`, with the block `M = w d² (I − (w / a) u uᵀ)`
//! (`u = X − c`, `a = w uᵀu (1 + λ)`). The points are eliminated next (3 × 3 blocks), and the Schur
//! complement on the centres, block-sparse over the pairs of cameras that share a point, is solved by
//! conjugate gradients with a block-Jacobi preconditioner: small (3 per camera) and well conditioned,
//! so a few dozen products with it, each cheap, replace a factorisation.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::cg::conjugate_gradients;

/// One observation: camera `camera`, point `point`, the unit ray towards it in the world.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Ray {
    pub camera: usize,
    pub point: usize,
    pub direction: Vector3<f64>,
}

pub(crate) struct PositioningOptions {
    /// Where the centres start (one per camera); `None`: uniformly in [−1, 1]³, as GLOMAP does.
    pub initial_centers: Option<Vec<Vector3<f64>>>,
    pub max_iterations: usize,
    /// Huber scale on the residual's norm.
    pub loss_scale: f64,
    pub seed: u64,
}

pub(crate) struct Positioned {
    pub centers: Vec<Vector3<f64>>,
    pub points: Vec<Vector3<f64>>,
    pub iterations: usize,
    /// Per ray, the angle between it and its point seen from its camera, radians (π when behind).
    pub angles_rad: Vec<f64>,
}

/// SplitMix64: the random start, reproducible from the seed without a dependency.
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    fn in_cube(&mut self) -> Vector3<f64> {
        Vector3::new(
            2.0 * self.next_unit() - 1.0,
            2.0 * self.next_unit() - 1.0,
            2.0 * self.next_unit() - 1.0,
        )
    }
}

/// The point nearest to the rays from the given centres (least squares on the distances to the
/// lines); `None` when the rays are too close to parallel to place it.
fn midpoint(rays: &[Ray], centers: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    let (mut a, mut b) = (Matrix3::zeros(), Vector3::zeros());
    for r in rays {
        let p = Matrix3::identity() - r.direction * r.direction.transpose();
        a += p;
        b += p * centers[r.camera];
    }
    let eigen = a.symmetric_eigenvalues();
    let (lo, hi) = (eigen.min(), eigen.max());
    if lo.is_nan() || lo <= 1e-6 * hi {
        return None;
    }
    a.try_inverse().map(|inv| inv * b)
}

fn huber(e: f64, s: f64) -> f64 {
    if e <= s { e * e } else { 2.0 * s * e - s * s }
}

/// Per observation: the products the linear system needs, from the current state.
#[derive(Clone, Copy, Default)]
struct Linearised {
    u: Vector3<f64>,
    /// `w d²`.
    alpha: f64,
    /// `w / a`.
    beta: f64,
    /// `w d`, `a` and the right-hand side of `d`: `w uᵀ r`.
    wd: f64,
    a: f64,
    b_d: f64,
    g: Vector3<f64>,
}

/// Positions `num_cameras` centres and `num_points` points from `rays` (grouped by point: each point's
/// rays contiguous, points in order). `None` when `stop` asks to stop.
pub(crate) fn position(
    num_cameras: usize,
    num_points: usize,
    rays: &[Ray],
    options: &PositioningOptions,
    stop: &dyn Fn() -> bool,
) -> Option<Positioned> {
    let mut rng = SplitMix(options.seed ^ 0x5EED_0F61_0B41);
    let layout = Layout::new(num_cameras, num_points, rays);
    let (mut centers, mut points) = match &options.initial_centers {
        Some(c) if c.len() == num_cameras => {
            let points: Vec<Vector3<f64>> = (0..num_points)
                .map(|k| {
                    let own = &rays[layout.point_start[k]..layout.point_start[k + 1]];
                    midpoint(own, c).unwrap_or_else(|| rng.in_cube())
                })
                .collect();
            (c.clone(), points)
        }
        _ => (
            (0..num_cameras).map(|_| rng.in_cube()).collect(),
            (0..num_points).map(|_| rng.in_cube()).collect(),
        ),
    };
    // Each scale at its best for the start: d = max(0, vᵀu) / uᵀu.
    let mut scales: Vec<f64> = rays
        .iter()
        .map(|r| {
            let u = points[r.point] - centers[r.camera];
            let uu = u.norm_squared();
            if uu > 1e-300 {
                (u.dot(&r.direction) / uu).max(0.0)
            } else {
                1.0
            }
        })
        .collect();
    let s = options.loss_scale;
    let cost = |centers: &[Vector3<f64>], points: &[Vector3<f64>], scales: &[f64]| -> f64 {
        rays.par_iter()
            .zip(scales)
            .map(|(r, &d)| {
                huber(
                    (r.direction - d * (points[r.point] - centers[r.camera])).norm(),
                    s,
                )
            })
            .sum()
    };
    let mut current = cost(&centers, &points, &scales);
    let mut lambda = 1e-4;
    let mut lin = vec![Linearised::default(); rays.len()];
    let mut iterations = 0;
    let mut accepted = vec![current];
    while iterations < options.max_iterations {
        if stop() {
            return None;
        }
        iterations += 1;
        lin.par_iter_mut().enumerate().for_each(|(o, l)| {
            let r = &rays[o];
            let d = scales[o];
            let u = points[r.point] - centers[r.camera];
            let res = r.direction - d * u;
            let e = res.norm();
            let w = if e <= s { 1.0 } else { s / e };
            let a = w * u.norm_squared() * (1.0 + lambda) + 1e-12;
            let b_d = w * u.dot(&res);
            *l = Linearised {
                u,
                alpha: w * d * d,
                beta: w / a,
                wd: w * d,
                a,
                b_d,
                // The right-hand side after eliminating `d`, added to the point, taken from the camera.
                g: w * d * (res - u * (b_d / a)),
            };
        });
        let (dx, dc) = layout.solve(rays, &lin, lambda);
        let new_points: Vec<Vector3<f64>> = points.iter().zip(&dx).map(|(p, d)| p + d).collect();
        let new_centers: Vec<Vector3<f64>> = centers.iter().zip(&dc).map(|(c, d)| c + d).collect();
        let new_scales: Vec<f64> = rays
            .par_iter()
            .enumerate()
            .map(|(o, r)| {
                let l = &lin[o];
                let delta = dx[r.point] - dc[r.camera];
                let dd = (l.b_d - l.wd * l.u.dot(&delta)) / l.a;
                (scales[o] + dd).max(0.0)
            })
            .collect();
        let next = cost(&new_centers, &new_points, &new_scales);
        tracing::trace!(
            iteration = iterations,
            cost = current,
            next,
            lambda,
            "positioning step"
        );
        if next < current {
            let gain = (current - next) / current.max(1e-300);
            points = new_points;
            centers = new_centers;
            scales = new_scales;
            current = next;
            lambda = (lambda / 3.0).max(1e-10);
            // The tail, where accepted steps gain a few parts in 10⁵ between rejected ones, is left to
            // bundle adjustment: stop once five accepted steps have gained less than 1e-4 together.
            accepted.push(current);
            if gain < 1e-6
                || (accepted.len() > 5 && accepted[accepted.len() - 6] - current < 1e-4 * current)
            {
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e10 {
                break;
            }
        }
    }
    let angles_rad = rays
        .par_iter()
        .map(|r| {
            let u = points[r.point] - centers[r.camera];
            let cos = (u.dot(&r.direction) / u.norm().max(1e-300)).clamp(-1.0, 1.0);
            cos.acos()
        })
        .collect();
    Some(Positioned {
        centers,
        points,
        iterations,
        angles_rad,
    })
}

/// The fixed structure of the reduced system: each point's rays, and for each pair of its rays the
/// block of the Schur complement they add to.
struct Layout {
    num_cameras: usize,
    point_start: Vec<usize>,
    /// The off-diagonal blocks: `(i, j)` with `i < j`, sorted.
    pairs: Vec<(usize, usize)>,
    /// Per point, for each pair `(p, q)` of its rays with `camera(p) < camera(q)`, in the order the
    /// point's rays give them: the block index in `pairs`.
    pair_of: Vec<u32>,
    pair_start: Vec<usize>,
    /// Per camera, the blocks in its row: `(other camera, block)`.
    rows: Vec<Vec<(usize, usize)>>,
}

impl Layout {
    fn new(num_cameras: usize, num_points: usize, rays: &[Ray]) -> Self {
        let mut point_start = vec![0usize; num_points + 1];
        for r in rays {
            point_start[r.point + 1] += 1;
        }
        for k in 0..num_points {
            point_start[k + 1] += point_start[k];
        }
        let ordered = |p: usize, q: usize| {
            let (a, b) = (rays[p].camera, rays[q].camera);
            (a.min(b), a.max(b))
        };
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        for k in 0..num_points {
            let (s, e) = (point_start[k], point_start[k + 1]);
            for p in s..e {
                for q in p + 1..e {
                    pairs.push(ordered(p, q));
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        let index: std::collections::HashMap<(usize, usize), u32> = pairs
            .iter()
            .enumerate()
            .map(|(b, &ij)| (ij, b as u32))
            .collect();
        let mut pair_of = Vec::new();
        let mut pair_start = vec![0usize; num_points + 1];
        for k in 0..num_points {
            let (s, e) = (point_start[k], point_start[k + 1]);
            for p in s..e {
                for q in p + 1..e {
                    pair_of.push(index[&ordered(p, q)]);
                }
            }
            pair_start[k + 1] = pair_of.len();
        }
        let mut rows = vec![Vec::new(); num_cameras];
        for (b, &(i, j)) in pairs.iter().enumerate() {
            rows[i].push((j, b));
            rows[j].push((i, b));
        }
        Self {
            num_cameras,
            point_start,
            pairs,
            pair_of,
            pair_start,
            rows,
        }
    }

    /// The damped Gauss-Newton step `(δX, δc)`.
    fn solve(
        &self,
        rays: &[Ray],
        lin: &[Linearised],
        lambda: f64,
    ) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let num_points = self.point_start.len() - 1;
        let nc = self.num_cameras;
        let nb = self.pairs.len();
        let block = |o: usize| {
            let l = &lin[o];
            l.alpha * (Matrix3::identity() - l.beta * l.u * l.u.transpose())
        };
        // Per point: P = (Σ M + λ D)⁻¹ and its right-hand side.
        let per_point: Vec<(Matrix3<f64>, Vector3<f64>)> = (0..num_points)
            .into_par_iter()
            .map(|k| {
                let (mut m, mut b, mut damp) = (Matrix3::zeros(), Vector3::zeros(), 0.0);
                let range = self.point_start[k]..self.point_start[k + 1];
                for (o, l) in range.clone().zip(&lin[range]) {
                    m += block(o);
                    b += l.g;
                    damp += l.alpha;
                }
                let damped = m + Matrix3::identity() * (lambda * damp + 1e-12);
                (damped.try_inverse().unwrap_or_else(Matrix3::zeros), b)
            })
            .collect();
        // The Schur complement and its right-hand side, accumulated per thread.
        struct Acc {
            diag: Vec<Matrix3<f64>>,
            off: Vec<Matrix3<f64>>,
            rhs: Vec<Vector3<f64>>,
            damp: Vec<f64>,
        }
        let zero = || Acc {
            diag: vec![Matrix3::zeros(); nc],
            off: vec![Matrix3::zeros(); nb],
            rhs: vec![Vector3::zeros(); nc],
            damp: vec![0.0; nc],
        };
        let acc = (0..num_points)
            .into_par_iter()
            .with_min_len(1024)
            .fold(zero, |mut acc, k| {
                let (p, bx) = &per_point[k];
                let (s, e) = (self.point_start[k], self.point_start[k + 1]);
                let mp: Vec<Matrix3<f64>> = (s..e).map(|o| block(o) * p).collect();
                let mut pair = self.pair_start[k];
                for o in s..e {
                    let i = rays[o].camera;
                    let m = block(o);
                    acc.diag[i] += m - mp[o - s] * m;
                    acc.damp[i] += lin[o].alpha;
                    acc.rhs[i] += mp[o - s] * bx - lin[o].g;
                    for (q, other) in (o + 1..e).zip(&rays[o + 1..e]) {
                        let b = self.pair_of[pair] as usize;
                        pair += 1;
                        // Block (i, j) with i < j: −M_i P M_j for the ray of the lower camera first.
                        let (lo, hi) = if i < other.camera { (o, q) } else { (q, o) };
                        acc.off[b] -= mp[lo - s] * block(hi);
                    }
                }
                acc
            })
            .reduce(zero, |mut a, b| {
                for (x, y) in a.diag.iter_mut().zip(&b.diag) {
                    *x += y;
                }
                for (x, y) in a.off.iter_mut().zip(&b.off) {
                    *x += y;
                }
                for (x, y) in a.rhs.iter_mut().zip(&b.rhs) {
                    *x += y;
                }
                for (x, y) in a.damp.iter_mut().zip(&b.damp) {
                    *x += y;
                }
                a
            });
        let mut diag = acc.diag;
        for (d, damp) in diag.iter_mut().zip(&acc.damp) {
            *d += Matrix3::identity() * (lambda * damp + 1e-12);
        }
        let inv_diag: Vec<Matrix3<f64>> = diag
            .iter()
            .map(|d| d.try_inverse().unwrap_or_else(Matrix3::zeros))
            .collect();
        let apply = |x: &[Vector3<f64>], out: &mut [Vector3<f64>]| {
            out.par_iter_mut().enumerate().for_each(|(i, o)| {
                let mut v = diag[i] * x[i];
                for &(j, b) in &self.rows[i] {
                    // Stored as block (min, max): transposed when this row is the higher camera.
                    v += if i < j {
                        acc.off[b] * x[j]
                    } else {
                        acc.off[b].transpose() * x[j]
                    };
                }
                *o = v;
            });
        };
        let precondition = |r: &[Vector3<f64>], z: &mut [Vector3<f64>]| {
            for ((z, r), m) in z.iter_mut().zip(r).zip(&inv_diag) {
                *z = m * r;
            }
        };
        let dc = conjugate_gradients(&acc.rhs, precondition, apply, 1e-6, 500);
        let dx: Vec<Vector3<f64>> = (0..num_points)
            .into_par_iter()
            .map(|k| {
                let (p, bx) = &per_point[k];
                let mut b = *bx;
                for o in self.point_start[k]..self.point_start[k + 1] {
                    b += block(o) * dc[rays[o].camera];
                }
                p * b
            })
            .collect();
        (dx, dc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_rays_give_the_true_configuration_up_to_a_similarity() {
        // 6 cameras on a ring looking in, 60 points in a ball.
        let mut rng = SplitMix(3);
        let centers: Vec<Vector3<f64>> = (0..6)
            .map(|i| {
                let t = i as f64;
                Vector3::new(4.0 * t.cos(), 4.0 * t.sin(), 0.5 * t.sin())
            })
            .collect();
        let points: Vec<Vector3<f64>> = (0..60).map(|_| rng.in_cube()).collect();
        let mut rays = Vec::new();
        for (k, x) in points.iter().enumerate() {
            for (i, c) in centers.iter().enumerate() {
                if (k + i) % 3 != 0 {
                    rays.push(Ray {
                        camera: i,
                        point: k,
                        direction: (x - c).normalize(),
                    });
                }
            }
        }
        let out = position(
            6,
            60,
            &rays,
            &PositioningOptions {
                initial_centers: None,
                max_iterations: 200,
                loss_scale: 0.1,
                seed: 0,
            },
            &|| false,
        )
        .unwrap();
        let worst = out.angles_rad.iter().copied().fold(0.0, f64::max);
        assert!(
            worst.to_degrees() < 0.1,
            "worst ray angle {}°",
            worst.to_degrees()
        );
        // Same shape: distance ratios between the centres as in the truth.
        let ratio = |c: &[Vector3<f64>], a: usize, b: usize, x: usize, y: usize| {
            (c[a] - c[b]).norm() / (c[x] - c[y]).norm()
        };
        for (a, b) in [(0, 2), (1, 4), (3, 5)] {
            let want = ratio(&centers, a, b, 0, 1);
            let got = ratio(&out.centers, a, b, 0, 1);
            assert!((want - got).abs() < 1e-3 * want, "{want} vs {got}");
        }
    }
}
