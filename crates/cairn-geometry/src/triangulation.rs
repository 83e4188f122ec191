//! Triangulation of a point from two or more views: linear (DLT) and non-linear (reprojection error), and
//! the triangulation angle.
//!
//! Views are given by their `cam_from_world` matrices `[R | t]` and observations in *normalised* image
//! coordinates (`x = (X/Z, Y/Z)` in the camera frame: [`cairn_core::Camera::cam_from_img`]).

use nalgebra::{Matrix3, Matrix3x4, Matrix4, SymmetricEigen, Vector2, Vector3, Vector4};

/// Linear triangulation by the DLT (Hartley & Zisserman §12.2): each view `P` and observation `(x, y)` give
/// the rows `x P₃ - P₁` and `y P₃ - P₂` of `A X = 0`; `X` is the right null vector of `A` (least squares for
/// more than two views), dehomogenised. Preconditions: at least two views with distinct centres and
/// `poses.len() == points.len()`. `None` for a point at infinity (zero baseline, parallel rays) or on bad
/// input; the depth is not checked here.
pub fn triangulate_dlt(poses: &[Matrix3x4<f64>], points: &[Vector2<f64>]) -> Option<Vector3<f64>> {
    if poses.len() != points.len() || poses.len() < 2 {
        return None;
    }
    let mut ata = Matrix4::zeros();
    for (p, x) in poses.iter().zip(points) {
        let r1: Vector4<f64> = (p.row(2) * x.x - p.row(0)).transpose();
        let r2: Vector4<f64> = (p.row(2) * x.y - p.row(1)).transpose();
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    smallest_eigvec4_point(ata)
}

/// Two-view triangulation for the cheirality test's inner loop: the DLT rows of [`triangulate_dlt`] with the
/// homogeneous coordinate fixed to 1 (the inhomogeneous DLT), solved by the 3×3 normal equations, which is
/// an order of magnitude cheaper than the 4×4 eigen-decomposition. `None` when the rays are parallel (the
/// normal matrix is singular) or the result is not finite.
#[inline]
pub fn triangulate_two_view(
    pose1: &Matrix3x4<f64>,
    pose2: &Matrix3x4<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> Option<Vector3<f64>> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (p, x) in [(pose1, x1), (pose2, x2)] {
        for (coord, row) in [(x.x, 0), (x.y, 1)] {
            let r = p.row(2) * coord - p.row(row);
            let a = Vector3::new(r[0], r[1], r[2]);
            ata += a * a.transpose();
            atb -= a * r[3];
        }
    }
    let x = solve_spd3(&ata, &atb)?;
    x.iter().all(|c| c.is_finite()).then_some(x)
}

/// `A x = b` for a symmetric positive-definite 3×3 `A` by an unrolled Cholesky factorisation; `None` when a
/// pivot is not positive (as `nalgebra`'s `cholesky`, without its generic loops).
#[inline]
fn solve_spd3(a: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let pos = |v: f64| (v > 0.0).then(|| v.sqrt());
    let l00 = pos(a[(0, 0)])?;
    let l10 = a[(1, 0)] / l00;
    let l20 = a[(2, 0)] / l00;
    let l11 = pos(a[(1, 1)] - l10 * l10)?;
    let l21 = (a[(2, 1)] - l20 * l10) / l11;
    let l22 = pos(a[(2, 2)] - l20 * l20 - l21 * l21)?;
    let y0 = b.x / l00;
    let y1 = (b.y - l10 * y0) / l11;
    let y2 = (b.z - l20 * y0 - l21 * y1) / l22;
    let x2 = y2 / l22;
    let x1 = (y1 - l21 * x2) / l11;
    let x0 = (y0 - l10 * x1 - l20 * x2) / l00;
    Some(Vector3::new(x0, x1, x2))
}

fn smallest_eigvec4_point(ata: Matrix4<f64>) -> Option<Vector3<f64>> {
    if !ata.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::try_new(ata, 1e-15, 500)?;
    let mut order = [0usize, 1, 2, 3];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    // Two null directions: the rays coincide (same centre and direction), any point on them fits.
    if eig.eigenvalues[order[1]] <= 1e-14 * eig.eigenvalues[order[3]].max(1e-300) {
        return None;
    }
    let v = eig.eigenvectors.column(order[0]);
    // A homogeneous w near zero is a point at infinity: no Euclidean point to return.
    if v[3].abs() < 1e-12 * v.norm() {
        return None;
    }
    let p = Vector3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3]);
    p.iter().all(|c| c.is_finite()).then_some(p)
}

/// Non-linear triangulation: Gauss-Newton on the sum of squared reprojection errors (in normalised
/// coordinates) over all views, from `initial` (e.g. [`triangulate_dlt`]). Stops after `max_iterations` or
/// when the step is negligible. Returns `None` if a point leaves the front of a camera or the normal equations
/// become singular; the initial point is then the better answer.
pub fn triangulate_nonlinear(
    poses: &[Matrix3x4<f64>],
    points: &[Vector2<f64>],
    initial: &Vector3<f64>,
    max_iterations: usize,
) -> Option<Vector3<f64>> {
    if poses.len() != points.len() || poses.len() < 2 {
        return None;
    }
    let mut x = *initial;
    for _ in 0..max_iterations {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (p, obs) in poses.iter().zip(points) {
            let r = p.fixed_view::<3, 3>(0, 0);
            let q = r * x + p.column(3);
            if q.z <= 1e-12 {
                return None;
            }
            let inv_z = 1.0 / q.z;
            let res = Vector2::new(q.x * inv_z - obs.x, q.y * inv_z - obs.y);
            // d(q.x/q.z)/dq = (1/z, 0, -x/z²), chained with dq/dX = R.
            let dproj = nalgebra::Matrix2x3::new(
                inv_z,
                0.0,
                -q.x * inv_z * inv_z,
                0.0,
                inv_z,
                -q.y * inv_z * inv_z,
            );
            let j = dproj * r;
            jtj += j.transpose() * j;
            jtr += j.transpose() * res;
        }
        let step = jtj.cholesky()?.solve(&(-jtr));
        x += step;
        if step.norm() <= 1e-12 * (1.0 + x.norm()) {
            break;
        }
    }
    x.iter().all(|c| c.is_finite()).then_some(x)
}

/// The angle in radians between the rays from two camera centres to `point` (0 for a point on the baseline,
/// larger is better conditioned).
pub fn triangulation_angle_rad(
    center1: &Vector3<f64>,
    center2: &Vector3<f64>,
    point: &Vector3<f64>,
) -> f64 {
    let a = point - center1;
    let b = point - center2;
    let denom = a.norm() * b.norm();
    if denom <= 0.0 {
        return 0.0;
    }
    (a.dot(&b) / denom).clamp(-1.0, 1.0).acos()
}

/// The depth of `point_in_world` in the camera `[R | t]`: the `z` of `R X + t`.
#[inline]
pub fn depth(pose: &Matrix3x4<f64>, point_in_world: &Vector3<f64>) -> f64 {
    pose.row(2)
        .fixed_columns::<3>(0)
        .dot(&point_in_world.transpose())
        + pose[(2, 3)]
}
