//! Absolute pose: P3P (Lambda Twist), the linear PnP (DLT), the non-linear refinement of a pose
//! (Levenberg-Marquardt with an optional robust loss), the reprojection error, and the RANSAC estimator.
//!
//! Observations are in normalised image coordinates ([`cairn_core::Camera::cam_from_img`]); poses are
//! `cam_from_world`. Errors are converted to pixels by `px_per_unit` (the focal length in pixels).

use nalgebra::{
    Matrix2x3, Matrix3, Matrix4, Matrix6, SMatrix, SymmetricEigen, Vector2, Vector3, Vector6,
};

use cairn_core::rotation::{quat_from_angle_axis, quat_from_matrix};
use cairn_core::{Rigid3, UnitQuaternion};

use crate::linalg::{collinear3, gt, hartley_normalization, sorted_svd3};
use crate::poly::{solve_cubic, solve_quadratic};
use crate::ransac::Estimator;

/// Collinearity tolerance of three world points (cross product over squared longest side).
const COLLINEAR_TOL: f64 = 1e-9;

/// The squared reprojection error in px² of `point_in_world` observed at `xn` (normalised coordinates):
/// `px_per_unit² ‖π(R X + t) - xn‖²`; infinite for a point on or behind the camera plane.
#[inline]
pub fn reprojection_error_sq(
    cam_from_world: &Rigid3,
    point_in_world: &Vector3<f64>,
    xn: &Vector2<f64>,
    px_per_unit: f64,
) -> f64 {
    let q = cam_from_world.apply(point_in_world);
    if q.z <= f64::EPSILON {
        return f64::INFINITY;
    }
    let dx = q.x / q.z - xn.x;
    let dy = q.y / q.z - xn.y;
    (dx * dx + dy * dy) * px_per_unit * px_per_unit
}

/// P3P by Lambda Twist (Persson & Nordberg 2018, "Lambda Twist: An Accurate Fast Robust Perspective Three
/// Point (P3P) Solver", ECCV).
///
/// The depths `λᵢ` of three bearings `yᵢ` satisfy `‖λᵢ yᵢ - λⱼ yⱼ‖² = ‖xᵢ - xⱼ‖²`, three quadratic forms
/// `λᵀ Mᵢⱼ λ = aᵢⱼ`. Two homogeneous conics `D1 = a₂₃ M₁₂ - a₁₂ M₂₃`, `D2 = a₂₃ M₁₃ - a₁₃ M₂₃` are combined into
/// the degenerate conic `D0 = D1 + γ D2` (`det D0 = 0`, a cubic in `γ`), whose eigen-decomposition splits it
/// into two lines; on each line one conic becomes a quadratic in one unknown. Each real positive solution is
/// refined by Gauss-Newton on the three distance equations and turned into `(R, t)` from the triangle.
/// Preconditions: exactly three observations (normalised coordinates) and three non-collinear world points.
/// Writes 0..4 candidates `cam_from_world`.
pub fn p3p(xn: &[Vector2<f64>], points_in_world: &[Vector3<f64>], models: &mut Vec<Rigid3>) {
    if xn.len() != 3 || points_in_world.len() != 3 {
        return;
    }
    let y = [0, 1, 2].map(|i| Vector3::new(xn[i].x, xn[i].y, 1.0).normalize());
    let x = [points_in_world[0], points_in_world[1], points_in_world[2]];
    p3p_bearings(&y, &x, models);
}

/// [`p3p`] from unit bearing vectors.
pub fn p3p_bearings(y: &[Vector3<f64>; 3], x: &[Vector3<f64>; 3], models: &mut Vec<Rigid3>) {
    if !y.iter().chain(x).all(|v| v.iter().all(|c| c.is_finite())) {
        return;
    }
    if collinear3(&x[0], &x[1], &x[2], COLLINEAR_TOL) {
        return;
    }
    let b12 = -2.0 * y[0].dot(&y[1]);
    let b13 = -2.0 * y[0].dot(&y[2]);
    let b23 = -2.0 * y[1].dot(&y[2]);
    let a12 = (x[0] - x[1]).norm_squared();
    let a13 = (x[0] - x[2]).norm_squared();
    let a23 = (x[1] - x[2]).norm_squared();
    let m12 = Matrix3::new(1.0, b12 / 2.0, 0.0, b12 / 2.0, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, b13 / 2.0, 0.0, 0.0, 0.0, b13 / 2.0, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, b23 / 2.0, 0.0, b23 / 2.0, 1.0);
    let d1 = m12 * a23 - m23 * a12;
    let d2 = m13 * a23 - m23 * a13;
    let [c3, c2, c1, c0] = crate::linalg::det_pencil_cubic(&d1, &d2);
    let mut gammas = [0.0; 3];
    let num_gammas = solve_cubic(c3, c2, c1, c0, &mut gammas);
    // Any real root gives the same intersection in exact arithmetic; take the first whose degenerate conic
    // is a real line pair (eigenvalues of opposite signs).
    for &gamma in &gammas[..num_gammas] {
        let d0 = d1 + d2 * gamma;
        let eig = SymmetricEigen::new(d0);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| {
            eig.eigenvalues[b]
                .abs()
                .total_cmp(&eig.eigenvalues[a].abs())
        });
        let (s1, s2) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
        if !gt(0.0, s1 * s2) {
            continue;
        }
        let e1: Vector3<f64> = eig.eigenvectors.column(order[0]).into();
        let e2: Vector3<f64> = eig.eigenvectors.column(order[1]).into();
        let s = (-s2 / s1).sqrt();
        let q_conic = if gamma.abs() <= 1.0 { d2 } else { d1 };
        let start = models.len();
        for sign in [1.0, -1.0] {
            let n = e1 - e2 * (sign * s);
            solve_on_line(&n, &q_conic, [a12, a13, a23], [b12, b13, b23], y, x, models);
        }
        if models.len() > start {
            return;
        }
    }
}

/// On the line `nᵀλ = 0`, solves `λᵀ Q λ = 0` for the ratio of two depths, fixes the scale by a distance
/// equation, refines and appends the poses.
fn solve_on_line(
    n: &Vector3<f64>,
    q: &Matrix3<f64>,
    a: [f64; 3],
    b: [f64; 3],
    y: &[Vector3<f64>; 3],
    x: &[Vector3<f64>; 3],
    models: &mut Vec<Rigid3>,
) {
    // Eliminate the depth with the largest coefficient: λ_k = w_i λ_i + w_j λ_j.
    let k = n.iamax();
    if n[k].abs() < 1e-300 {
        return;
    }
    let (i, j) = match k {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let mut p = Vector3::zeros();
    p[i] = 1.0;
    p[k] = -n[i] / n[k];
    let mut r = Vector3::zeros();
    r[j] = 1.0;
    r[k] = -n[j] / n[k];
    // λ = λ_j (τ p + r).
    let qa = p.dot(&(q * p));
    let qb = 2.0 * p.dot(&(q * r));
    let qc = r.dot(&(q * r));
    let mut taus = [0.0; 2];
    let num_taus = solve_quadratic(qa, qb, qc, &mut taus);
    // The distance equation of the pair (i, j): index into a and b.
    let pair = match (i, j) {
        (0, 1) => 0,
        (0, 2) => 1,
        _ => 2,
    };
    for &tau in &taus[..num_taus] {
        let v = p * tau + r;
        let quad = v[i] * v[i] + v[j] * v[j] + b[pair] * v[i] * v[j];
        if !gt(quad, 0.0) {
            continue;
        }
        let mut lambda = v * (a[pair] / quad).sqrt();
        if lambda.iter().all(|&l| l < 0.0) {
            lambda = -lambda;
        }
        if !lambda.iter().all(|&l| l > 0.0) {
            continue;
        }
        refine_depths(&mut lambda, a, b);
        if let Some(pose) = pose_from_depths(&lambda, y, x) {
            models.push(pose);
        }
    }
}

fn depth_residuals(l: &Vector3<f64>, a: [f64; 3], b: [f64; 3]) -> Vector3<f64> {
    Vector3::new(
        l[0] * l[0] + l[1] * l[1] + b[0] * l[0] * l[1] - a[0],
        l[0] * l[0] + l[2] * l[2] + b[1] * l[0] * l[2] - a[1],
        l[1] * l[1] + l[2] * l[2] + b[2] * l[1] * l[2] - a[2],
    )
}

/// Newton steps on the three distance equations (the paper's refinement), kept only while they help.
fn refine_depths(l: &mut Vector3<f64>, a: [f64; 3], b: [f64; 3]) {
    let mut res = depth_residuals(l, a, b);
    for _ in 0..5 {
        let j = Matrix3::new(
            2.0 * l[0] + b[0] * l[1],
            2.0 * l[1] + b[0] * l[0],
            0.0,
            2.0 * l[0] + b[1] * l[2],
            0.0,
            2.0 * l[2] + b[1] * l[0],
            0.0,
            2.0 * l[1] + b[2] * l[2],
            2.0 * l[2] + b[2] * l[1],
        );
        let Some(step) = j.lu().solve(&res) else {
            return;
        };
        let candidate = *l - step;
        let new_res = depth_residuals(&candidate, a, b);
        if new_res.norm_squared() < res.norm_squared() {
            *l = candidate;
            res = new_res;
        } else {
            return;
        }
    }
}

/// `(R, t)` mapping the world triangle onto the camera-frame triangle `λᵢ yᵢ`.
fn pose_from_depths(
    l: &Vector3<f64>,
    y: &[Vector3<f64>; 3],
    x: &[Vector3<f64>; 3],
) -> Option<Rigid3> {
    let c = [y[0] * l[0], y[1] * l[1], y[2] * l[2]];
    let (c12, c13) = (c[0] - c[1], c[0] - c[2]);
    let (x12, x13) = (x[0] - x[1], x[0] - x[2]);
    let yc = Matrix3::from_columns(&[c12, c13, c12.cross(&c13)]);
    let xc = Matrix3::from_columns(&[x12, x13, x12.cross(&x13)]);
    let r = yc * xc.try_inverse()?;
    if !r.iter().all(|v| v.is_finite()) {
        return None;
    }
    let q = quat_from_matrix(&r);
    let t = c[0] - q * x[0];
    let pose = Rigid3::new(q, t);
    pose.is_finite().then_some(pose)
}

/// The linear PnP by the DLT (Hartley & Zisserman §7.1, Algorithm 7.1): each observation gives two rows of
/// `A p = 0` for the 12 entries of `P = [M | p₄]` (`xn × P X = 0`), solved in the least-squares sense after
/// normalising the 3-D points (centroid to the origin, mean distance √3) and the observations; then
/// `R` is the rotation nearest to `M / s` (`s` the mean singular value of `M`, the sign chosen so `det M > 0`)
/// and `t = p₄ / s`. Preconditions: at least six observations of non-coplanar points. `None` when degenerate.
pub fn pnp_dlt(xn: &[Vector2<f64>], points_in_world: &[Vector3<f64>]) -> Option<Rigid3> {
    pnp_dlt_indexed(xn, points_in_world, &mut (0..xn.len()))
}

fn pnp_dlt_indexed(
    xn: &[Vector2<f64>],
    points: &[Vector3<f64>],
    indices: &mut (impl Iterator<Item = usize> + Clone),
) -> Option<Rigid3> {
    if xn.len() != points.len() || indices.clone().count() < 6 {
        return None;
    }
    let t2 = hartley_normalization(indices.clone().map(|i| &xn[i]))?;
    let count = indices.clone().count() as f64;
    let centroid: Vector3<f64> = indices.clone().map(|i| points[i]).sum::<Vector3<f64>>() / count;
    let mean_dist = indices
        .clone()
        .map(|i| (points[i] - centroid).norm())
        .sum::<f64>()
        / count;
    if !(mean_dist > 1e-300 && mean_dist.is_finite()) {
        return None;
    }
    let s3 = 3f64.sqrt() / mean_dist;
    // The rows r1 = [P, 0, -u P], r2 = [0, P, -v P] (P = (p, 1)) make r1 r1ᵀ + r2 r2ᵀ a block matrix of
    // P Pᵀ scaled by 1, -u, -v and u² + v²: four 4×4 sums (ten distinct entries each) per point instead
    // of two 12×12 outer products.
    let mut sums = [[0.0; 10]; 4];
    for i in indices.clone() {
        let p = (points[i] - centroid) * s3;
        let u = crate::linalg::apply_similarity(&t2, &xn[i]);
        let q = [p.x, p.y, p.z, 1.0];
        let mut pp = [0.0; 10];
        let mut k = 0;
        for a in 0..4 {
            for b in a..4 {
                pp[k] = q[a] * q[b];
                k += 1;
            }
        }
        let scale = [1.0, -u.x, -u.y, u.x * u.x + u.y * u.y];
        for (acc, w) in sums.iter_mut().zip(scale) {
            for (a, v) in acc.iter_mut().zip(pp) {
                *a += w * v;
            }
        }
    }
    let block = |b: &[f64; 10]| {
        let mut m = Matrix4::zeros();
        let mut k = 0;
        for r in 0..4 {
            for c in r..4 {
                m[(r, c)] = b[k];
                m[(c, r)] = b[k];
                k += 1;
            }
        }
        m
    };
    let (pp, pu, pv, puv) = (
        block(&sums[0]),
        block(&sums[1]),
        block(&sums[2]),
        block(&sums[3]),
    );
    let mut ata = SMatrix::<f64, 12, 12>::zeros();
    ata.fixed_view_mut::<4, 4>(0, 0).copy_from(&pp);
    ata.fixed_view_mut::<4, 4>(4, 4).copy_from(&pp);
    ata.fixed_view_mut::<4, 4>(8, 8).copy_from(&puv);
    ata.fixed_view_mut::<4, 4>(0, 8).copy_from(&pu);
    ata.fixed_view_mut::<4, 4>(8, 0).copy_from(&pu);
    ata.fixed_view_mut::<4, 4>(4, 8).copy_from(&pv);
    ata.fixed_view_mut::<4, 4>(8, 4).copy_from(&pv);
    if !ata.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::try_new(ata, 1e-15, 1000)?;
    let mut order: [usize; 12] = std::array::from_fn(|i| i);
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    // A second null direction: coplanar or too few independent points.
    if eig.eigenvalues[order[1]] <= 1e-20 * eig.eigenvalues[order[11]].max(1e-300) {
        return None;
    }
    let v = eig.eigenvectors.column(order[0]);
    let p_hat = nalgebra::Matrix3x4::from_row_slice(v.as_slice());
    // Undo the normalisations: P = T2⁻¹ P̂ T3 with T3 = [s3 I, -s3 c; 0, 1].
    let t3 = Matrix4::new(
        s3,
        0.0,
        0.0,
        -s3 * centroid.x,
        0.0,
        s3,
        0.0,
        -s3 * centroid.y,
        0.0,
        0.0,
        s3,
        -s3 * centroid.z,
        0.0,
        0.0,
        0.0,
        1.0,
    );
    let mut p = t2.try_inverse()? * p_hat * t3;
    let mut m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into();
    if m.determinant() < 0.0 {
        p = -p;
        m = -m;
    }
    let (u, s, v) = sorted_svd3(&m)?;
    let scale = (s[0] + s[1] + s[2]) / 3.0;
    if !gt(scale, 1e-300) {
        return None;
    }
    let r = u * v.transpose();
    let t: Vector3<f64> = p.column(3) / scale;
    let pose = Rigid3::new(UnitQuaternion::from_matrix(&r), t);
    pose.is_finite().then_some(pose)
}

/// A robust loss on the reprojection error, with its scale in pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Loss {
    /// Plain least squares.
    #[default]
    Trivial,
    /// Quadratic up to `scale_px`, linear beyond.
    Huber { scale_px: f64 },
    /// `log(1 + (r / scale_px)²)`: outliers lose influence as they grow.
    Cauchy { scale_px: f64 },
}

impl Loss {
    /// The loss of a squared residual `r2` (px²).
    pub(crate) fn rho(self, r2: f64) -> f64 {
        match self {
            Loss::Trivial => r2,
            Loss::Huber { scale_px } => {
                let c2 = scale_px * scale_px;
                if r2 <= c2 {
                    r2
                } else {
                    2.0 * scale_px * r2.sqrt() - c2
                }
            }
            Loss::Cauchy { scale_px } => {
                let c2 = scale_px * scale_px;
                c2 * (r2 / c2).ln_1p()
            }
        }
    }

    /// The iteratively-reweighted-least-squares weight `ρ'(r²)` of a squared residual.
    pub(crate) fn weight(self, r2: f64) -> f64 {
        match self {
            Loss::Trivial => 1.0,
            Loss::Huber { scale_px } => {
                if r2 <= scale_px * scale_px {
                    1.0
                } else {
                    scale_px / r2.sqrt()
                }
            }
            Loss::Cauchy { scale_px } => 1.0 / (1.0 + r2 / (scale_px * scale_px)),
        }
    }
}

/// Options of [`refine_pose`]. Defaults: 50 iterations, trivial loss, initial damping 1e-4.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRefineOptions {
    pub max_iterations: usize,
    pub loss: Loss,
    /// Levenberg-Marquardt's initial damping, relative to the diagonal of `JᵀJ`.
    pub initial_damping: f64,
}

impl Default for PoseRefineOptions {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            loss: Loss::Trivial,
            initial_damping: 1e-4,
        }
    }
}

/// What [`refine_pose`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRefinement {
    pub cam_from_world: Rigid3,
    /// The robust cost (sum of losses of the squared reprojection errors, px²) before and after.
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    /// Whether the step or the cost change fell below tolerance (rather than hitting `max_iterations`).
    pub converged: bool,
}

/// Non-linear refinement of a 6-DoF pose by Levenberg-Marquardt (Marquardt 1963) on the reprojection error
/// in pixels, `Σ ρ(px_per_unit² ‖π(R Xᵢ + t) - xnᵢ‖²)` over the observations `indices` (all when `None`),
/// with the robust loss `ρ` of the options (by iteratively reweighted least squares). The rotation is updated
/// on its manifold, `R ← exp([ω]ₓ) R`, `t ← t + δ`, with analytic Jacobians. Precondition: a start in front
/// of the points. Never makes the cost worse; `None` only on mismatched lengths.
pub fn refine_pose(
    xn: &[Vector2<f64>],
    points_in_world: &[Vector3<f64>],
    indices: Option<&[usize]>,
    initial: &Rigid3,
    px_per_unit: f64,
    options: &PoseRefineOptions,
) -> Option<PoseRefinement> {
    if xn.len() != points_in_world.len() {
        return None;
    }
    let all: Vec<usize>;
    let idx = match indices {
        Some(i) => i,
        None => {
            all = (0..xn.len()).collect();
            &all
        }
    };
    let f2 = px_per_unit * px_per_unit;
    // The normal equations and the robust cost at a pose, in one pass over the observations (a point on or
    // behind the camera plane costs 1e30 and adds no gradient, as in `reprojection_error_sq`).
    let linearize = |pose: &Rigid3| -> (Matrix6<f64>, Vector6<f64>, f64) {
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        let mut cost = 0.0;
        let r_mat = pose.rotation.to_rotation_matrix().into_inner();
        for &i in idx {
            let rx = r_mat * points_in_world[i];
            let q = rx + pose.translation;
            if q.z <= f64::EPSILON {
                cost += 1e30;
                continue;
            }
            let inv_z = 1.0 / q.z;
            let (u, v) = (q.x * inv_z, q.y * inv_z);
            let res = Vector2::new(u - xn[i].x, v - xn[i].y);
            let r2 = res.norm_squared() * f2;
            if !r2.is_finite() {
                cost += 1e30;
                continue;
            }
            cost += options.loss.rho(r2);
            let w = options.loss.weight(r2);
            // ∂π/∂q = [1/z 0 -u/z; 0 1/z -v/z]; dq/dω = -[R X]ₓ, dq/dt = I.
            let dproj = Matrix2x3::new(inv_z, 0.0, -u * inv_z, 0.0, inv_z, -v * inv_z);
            let jr = dproj * (-cairn_core::rotation::skew(&rx));
            let mut j = SMatrix::<f64, 2, 6>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&jr);
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&dproj);
            let jt = j.transpose();
            jtj += (jt * j) * w;
            jtr += (jt * res) * w;
        }
        (jtj, jtr, cost)
    };
    let mut pose = *initial;
    let (mut jtj, mut jtr, initial_cost) = linearize(&pose);
    let mut current = initial_cost;
    let mut mu = options.initial_damping;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        iterations += 1;
        let mut accepted = false;
        while mu < 1e12 {
            let mut a = jtj;
            for d in 0..6 {
                a[(d, d)] += mu * jtj[(d, d)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let step = chol.solve(&(-jtr));
            // The decrease the linear model predicts: a step predicted below the tolerance is the last
            // one, taken when it lowers the cost (no more damped retries, each of which costs a pass).
            let predicted = -(2.0 * step.dot(&jtr) + (jtj * step).dot(&step));
            let last = predicted < 1e-12 * current;
            let omega = Vector3::new(step[0], step[1], step[2]);
            let dt = Vector3::new(step[3], step[4], step[5]);
            let candidate = Rigid3::new(
                quat_from_angle_axis(&omega) * pose.rotation,
                pose.translation + dt,
            );
            // The candidate is linearised at once: accepted steps (most of them) need no second pass.
            let (j, r, c) = linearize(&candidate);
            if c < current {
                let small = last
                    || step.norm() < 1e-12 * (1.0 + pose.translation.norm())
                    || (current - c) < 1e-12 * current;
                pose = candidate;
                current = c;
                (jtj, jtr) = (j, r);
                mu = (mu / 10.0).max(1e-12);
                accepted = true;
                converged = small;
                break;
            }
            if last {
                accepted = true;
                converged = true;
                break;
            }
            mu *= 10.0;
        }
        if !accepted {
            converged = true;
            break;
        }
        if converged {
            break;
        }
    }
    Some(PoseRefinement {
        cam_from_world: pose,
        initial_cost,
        final_cost: current,
        iterations,
        converged,
    })
}

/// RANSAC estimator of a `cam_from_world` pose from 2D-3D correspondences, sampling with [`p3p`]; residual:
/// the squared reprojection error in px². The local optimisation re-fits by [`pnp_dlt`] (when six or more
/// inliers) and refines with [`refine_pose`].
#[derive(Clone, Debug)]
pub struct AbsolutePoseEstimator<'a> {
    xn: &'a [Vector2<f64>],
    points: &'a [Vector3<f64>],
    bearings: Vec<Vector3<f64>>,
    px_per_unit: f64,
}

impl<'a> AbsolutePoseEstimator<'a> {
    /// `xn[i]` (normalised coordinates) observes `points_in_world[i]`; `px_per_unit`: the focal in pixels.
    pub fn new(
        xn: &'a [Vector2<f64>],
        points_in_world: &'a [Vector3<f64>],
        px_per_unit: f64,
    ) -> Self {
        let n = xn.len().min(points_in_world.len());
        let xn = &xn[..n];
        Self {
            xn,
            points: &points_in_world[..n],
            bearings: xn
                .iter()
                .map(|p| Vector3::new(p.x, p.y, 1.0).normalize())
                .collect(),
            px_per_unit,
        }
    }
}

impl Estimator for AbsolutePoseEstimator<'_> {
    type Model = Rigid3;

    fn sample_size(&self) -> usize {
        3
    }

    fn num_data(&self) -> usize {
        self.xn.len()
    }

    fn solve_minimal(&self, sample: &[usize], models: &mut Vec<Rigid3>) {
        let y = [sample[0], sample[1], sample[2]].map(|i| self.bearings[i]);
        let x = [sample[0], sample[1], sample[2]].map(|i| self.points[i]);
        p3p_bearings(&y, &x, models);
    }

    #[inline]
    fn residual_sq(&self, model: &Rigid3, index: usize) -> f64 {
        reprojection_error_sq(
            model,
            &self.points[index],
            &self.xn[index],
            self.px_per_unit,
        )
    }

    fn fit_nonminimal(&self, inliers: &[usize], _model: &Rigid3) -> Option<Rigid3> {
        pnp_dlt_indexed(self.xn, self.points, &mut inliers.iter().copied())
    }

    fn refine(&self, inliers: &[usize], model: &Rigid3) -> Option<Rigid3> {
        let options = PoseRefineOptions {
            max_iterations: 10,
            ..PoseRefineOptions::default()
        };
        refine_pose(
            self.xn,
            self.points,
            Some(inliers),
            model,
            self.px_per_unit,
            &options,
        )
        .map(|r| r.cam_from_world)
    }
}
