//! The essential matrix: the 5-point solver, E from F with known intrinsics, the four poses of an E and the
//! cheirality test, and its RANSAC estimator.
//!
//! Convention: `x2ᵀ E x1 = 0` for normalised image coordinates, `E = [t]ₓ R` with `(R, t) = cam2_from_cam1`.

use nalgebra::{Matrix3, Matrix3x4, SMatrix, Vector2, Vector3};
use nalgebra::{Matrix5, Schur, Vector5};

use cairn_core::{Rigid3, UnitQuaternion};

use crate::absolute::Loss;
use crate::fundamental::{epipolar_row, sampson_error_sq};
use crate::linalg::{
    gt, matrix_from_rows9, null_space9, sorted_svd3, unit_frobenius, with_singular_values,
};
use crate::lm::{Normal9, Problem, RefineOptions, minimize};
use crate::ransac::{Estimator, final_loss};
use crate::triangulation::{depth, triangulate_two_view};
use nalgebra::SVector;

// ---- Polynomials in (x, y, z) of degree ≤ 3, in graded reverse-lexicographic order. ----

/// Exponents of the 20 monomials: x³ x²y x²z xy² xyz xz² y³ y²z yz² z³ | x² xy xz y² yz z² | x y z | 1.
const EXP: [[u8; 3]; 20] = [
    [3, 0, 0],
    [2, 1, 0],
    [2, 0, 1],
    [1, 2, 0],
    [1, 1, 1],
    [1, 0, 2],
    [0, 3, 0],
    [0, 2, 1],
    [0, 1, 2],
    [0, 0, 3],
    [2, 0, 0],
    [1, 1, 0],
    [1, 0, 1],
    [0, 2, 0],
    [0, 1, 1],
    [0, 0, 2],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
];

const NONE: u8 = u8::MAX;

/// `MUL[i][j]`: the index of monomial i × monomial j, or NONE above degree 3 (never needed).
const MUL: [[u8; 20]; 20] = {
    let mut table = [[NONE; 20]; 20];
    let mut i = 0;
    while i < 20 {
        let mut j = 0;
        while j < 20 {
            let e = [
                EXP[i][0] + EXP[j][0],
                EXP[i][1] + EXP[j][1],
                EXP[i][2] + EXP[j][2],
            ];
            let mut k = 0;
            while k < 20 {
                if EXP[k][0] == e[0] && EXP[k][1] == e[1] && EXP[k][2] == e[2] {
                    table[i][j] = k as u8;
                }
                k += 1;
            }
            j += 1;
        }
        i += 1;
    }
    table
};

type Poly = [f64; 20];
/// Where the linear and the quadratic-or-lower monomials start.
const LIN: usize = 16;
const QUAD: usize = 10;

#[inline]
fn poly_mul(a: &Poly, a_from: usize, b: &Poly, b_from: usize) -> Poly {
    let mut out = [0.0; 20];
    for i in a_from..20 {
        if a[i] == 0.0 {
            continue;
        }
        for j in b_from..20 {
            let k = MUL[i][j];
            if k != NONE {
                out[k as usize] += a[i] * b[j];
            }
        }
    }
    out
}

#[inline]
fn poly_axpy(out: &mut Poly, s: f64, a: &Poly) {
    for (o, v) in out.iter_mut().zip(a) {
        *o += s * v;
    }
}

/// The 5-point essential matrix solver (Stewénius, Engels & Nistér 2006, "Recent developments on direct
/// relative orientation", ISPRS J. 60; the constraints of Nistér 2004, "An efficient solution to the
/// five-point relative pose problem", PAMI 26(6)).
///
/// Five matches in normalised coordinates give a 4-dimensional null space `E = x X + y Y + z Z + W` of the
/// epipolar constraints. The ten cubic constraints `det E = 0` and `2 E Eᵀ E - tr(E Eᵀ) E = 0` are reduced by
/// Gauss-Jordan elimination (10 × 20 in graded reverse-lexicographic order); the action matrix of `x` on the
/// basis `{x², xy, xz, y², yz, z², x, y, z, 1}` has the solutions' `x` as eigenvalues, and `y, z` follow from a
/// linear system per real eigenvalue. Preconditions: exactly five matches in general position (not all on a
/// line, not at the same points). Writes 0..10 candidates with `‖E‖_F = 1`.
pub fn essential_5pt(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
    if x1.len() != 5 || x2.len() != 5 {
        return;
    }
    let mut a = [[0.0; 9]; 5];
    for (row, (p, q)) in a.iter_mut().zip(x1.iter().zip(x2)) {
        *row = epipolar_row(p, q).into();
    }
    let mut null = [[0.0; 9]; 4];
    if null_space9(&mut a, &mut null, 1e-10) {
        essential_5pt_from_basis(&mix_basis(&null), models);
    }
}

/// A fixed generic orthogonal mixing (a Householder reflection `I - 2uuᵀ`) of a null-space basis.
///
/// The parametrisation `E = x X + y Y + z Z + W` misses every solution with no `W` component. The basis from
/// elimination has a unit entry in its own free column and zeros in the others', so a true E with a zero in
/// `W`'s free column (structural zeros are common: a rotation about the vertical with a horizontal baseline)
/// would be lost; after a generic mixing that needs a coincidence, not a structure.
/// Orthonormalised first (modified Gram-Schmidt), which conditions the polynomial system like the
/// eigenvector basis would.
fn mix_basis(v: &[[f64; 9]; 4]) -> [Matrix3<f64>; 4] {
    const U: [f64; 4] = [0.312_5, -0.571_3, 0.233_9, 0.722_6];
    let mut v = *v;
    for i in 0..4 {
        for j in 0..i {
            let vj = v[j];
            let d: f64 = v[i].iter().zip(&vj).map(|(a, b)| a * b).sum();
            for (a, b) in v[i].iter_mut().zip(&vj) {
                *a -= d * b;
            }
        }
        let n = v[i].iter().map(|x| x * x).sum::<f64>().sqrt();
        for x in v[i].iter_mut() {
            *x /= n;
        }
    }
    let norm_sq: f64 = U.iter().map(|u| u * u).sum();
    std::array::from_fn(|i| {
        let mut m = [0.0; 9];
        for (j, vj) in v.iter().enumerate() {
            let q = f64::from(u8::from(i == j)) - 2.0 * U[i] * U[j] / norm_sq;
            for (mk, vk) in m.iter_mut().zip(vj) {
                *mk += q * vk;
            }
        }
        matrix_from_rows9(&m)
    })
}

/// The 5-point solutions `E = x X + y Y + z Z + W` from a basis `[X, Y, Z, W]` of the null space.
fn essential_5pt_from_basis(basis: &[Matrix3<f64>; 4], models: &mut Vec<Matrix3<f64>>) {
    // E(x, y, z) entries as linear polynomials: x X + y Y + z Z + W.
    let mut e = [[[0.0; 20]; 3]; 3];
    for (r, row) in e.iter_mut().enumerate() {
        for (c, p) in row.iter_mut().enumerate() {
            p[16] = basis[0][(r, c)];
            p[17] = basis[1][(r, c)];
            p[18] = basis[2][(r, c)];
            p[19] = basis[3][(r, c)];
        }
    }
    let mut eet = [[[0.0; 20]; 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            let mut p = [0.0; 20];
            for (eik, ejk) in e[i].iter().zip(&e[j]) {
                poly_axpy(&mut p, 1.0, &poly_mul(eik, LIN, ejk, LIN));
            }
            eet[i][j] = p;
            eet[j][i] = p;
        }
    }
    let mut trace = [0.0; 20];
    for (i, row) in eet.iter().enumerate() {
        poly_axpy(&mut trace, 1.0, &row[i]);
    }
    let mut m = SMatrix::<f64, 10, 20>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            let mut p = poly_mul(&trace, QUAD, &e[i][j], LIN);
            for v in p.iter_mut() {
                *v = -*v;
            }
            for k in 0..3 {
                poly_axpy(&mut p, 2.0, &poly_mul(&eet[i][k], QUAD, &e[k][j], LIN));
            }
            for (c, v) in p.iter().enumerate() {
                m[(3 * i + j, c)] = *v;
            }
        }
    }
    let minor = |a: &Poly, b: &Poly, c: &Poly, d: &Poly| {
        let mut p = poly_mul(a, LIN, b, LIN);
        poly_axpy(&mut p, -1.0, &poly_mul(c, LIN, d, LIN));
        p
    };
    let mut det = poly_mul(
        &minor(&e[0][1], &e[1][2], &e[0][2], &e[1][1]),
        QUAD,
        &e[2][0],
        LIN,
    );
    poly_axpy(
        &mut det,
        1.0,
        &poly_mul(
            &minor(&e[0][2], &e[1][0], &e[0][0], &e[1][2]),
            QUAD,
            &e[2][1],
            LIN,
        ),
    );
    poly_axpy(
        &mut det,
        1.0,
        &poly_mul(
            &minor(&e[0][0], &e[1][1], &e[0][1], &e[1][0]),
            QUAD,
            &e[2][2],
            LIN,
        ),
    );
    for (c, v) in det.iter().enumerate() {
        m[(9, c)] = *v;
    }

    // Gauss-Jordan on the ten cubic monomials, partial pivoting by rows.
    for col in 0..10 {
        let mut pivot = col;
        for r in col + 1..10 {
            if m[(r, col)].abs() > m[(pivot, col)].abs() {
                pivot = r;
            }
        }
        let scale = m.row(pivot).amax();
        // `gt` is false for NaN too.
        if !gt(m[(pivot, col)].abs(), 1e-12 * scale) {
            return;
        }
        m.swap_rows(col, pivot);
        let inv = 1.0 / m[(col, col)];
        for c in col..20 {
            m[(col, c)] *= inv;
        }
        for r in 0..10 {
            if r != col {
                let f = m[(r, col)];
                if f != 0.0 {
                    for c in col..20 {
                        m[(r, c)] -= f * m[(col, c)];
                    }
                }
            }
        }
    }
    // B[r][j]: cubic monomial r = -Σ_j B[r][j] b_j with b = (x², xy, xz, y², yz, z², x, y, z, 1).
    let b = |r: usize, j: usize| m[(r, 10 + j)];
    let mut action = SMatrix::<f64, 10, 10>::zeros();
    for r in 0..6 {
        for j in 0..10 {
            action[(r, j)] = -b(r, j);
        }
    }
    action[(6, 0)] = 1.0;
    action[(7, 1)] = 1.0;
    action[(8, 2)] = 1.0;
    action[(9, 6)] = 1.0;
    if !action.iter().all(|v| v.is_finite()) {
        return;
    }
    // A relative 1e-13 is ample (the local optimisation refines the winner) and saves Schur sweeps.
    let Some(schur) = Schur::try_new(action, 1e-13, 1000) else {
        return;
    };
    for lambda in schur.complex_eigenvalues().iter() {
        if lambda.im.abs() > 1e-8 * (1.0 + lambda.re.abs()) {
            continue;
        }
        let x = lambda.re;
        // Rows 0..5 of (M - x I) b = 0 with b0 = x², b1 = x y, b2 = x z, b6 = x, b9 = 1: linear in
        // u = (y², yz, z², y, z).
        let mut a = SMatrix::<f64, 6, 5>::zeros();
        let mut rhs = SMatrix::<f64, 6, 1>::zeros();
        for r in 0..6 {
            let diag = |k: usize| if r == k { x } else { 0.0 };
            a[(r, 0)] = b(r, 3) + diag(3);
            a[(r, 1)] = b(r, 4) + diag(4);
            a[(r, 2)] = b(r, 5) + diag(5);
            a[(r, 3)] = b(r, 7) + x * (b(r, 1) + diag(1));
            a[(r, 4)] = b(r, 8) + x * (b(r, 2) + diag(2));
            rhs[r] = -((b(r, 0) + diag(0)) * x * x + b(r, 6) * x + b(r, 9));
        }
        let ata: Matrix5<f64> = a.transpose() * a;
        let atb: Vector5<f64> = a.transpose() * rhs;
        let Some(u) = ata.lu().solve(&atb) else {
            continue;
        };
        let (y, z) = (u[3], u[4]);
        let ess = basis[0] * x + basis[1] * y + basis[2] * z + basis[3];
        if let Some(ess) = unit_frobenius(ess) {
            models.push(ess);
        }
    }
}

/// The essential matrix of a fundamental matrix with known intrinsics (Hartley & Zisserman eq. 9.12):
/// `E = K2ᵀ F K1`, then projected onto the essential manifold by setting its singular values to (1, 1, 0).
/// `None` when the SVD fails or the result is not finite.
pub fn essential_from_fundamental(
    f: &Matrix3<f64>,
    k1: &Matrix3<f64>,
    k2: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let e = k2.transpose() * f * k1;
    project_to_essential(&e)
}

/// The nearest essential matrix in Frobenius norm (singular values (1, 1, 0)), normalised.
pub fn project_to_essential(e: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    with_singular_values(e, |_| Vector3::new(1.0, 1.0, 0.0)).and_then(unit_frobenius)
}

/// The four `cam2_from_cam1` poses of an essential matrix (Hartley & Zisserman Result 9.19):
/// with `E = U diag(1, 1, 0) Vᵀ` (`U`, `V` rotations), `R ∈ {U W Vᵀ, U Wᵀ Vᵀ}` and `t = ±u₃` (unit length).
/// `None` when the SVD fails.
pub fn poses_from_essential(e: &Matrix3<f64>) -> Option<[Rigid3; 4]> {
    let (mut u, _, mut v) = sorted_svd3(e)?;
    // Flipping the sign of the null-vector column keeps U diag(1,1,0) Vᵀ unchanged and makes U, V rotations.
    if u.determinant() < 0.0 {
        u.set_column(2, &(-u.column(2)));
    }
    if v.determinant() < 0.0 {
        v.set_column(2, &(-v.column(2)));
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * v.transpose();
    let r2 = u * w.transpose() * v.transpose();
    let t: Vector3<f64> = u.column(2).into();
    let q = |r: Matrix3<f64>| UnitQuaternion::from_matrix(&r);
    let (q1, q2) = (q(r1), q(r2));
    Some([
        Rigid3::new(q1, t),
        Rigid3::new(q1, -t),
        Rigid3::new(q2, t),
        Rigid3::new(q2, -t),
    ])
}

/// A relative pose chosen by cheirality.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativePose {
    /// `cam2_from_cam1` with a unit translation (the scale of two views is free).
    pub cam2_from_cam1: Rigid3,
    /// How many of the given matches triangulate in front of both cameras.
    pub num_in_front: usize,
}

/// The cheirality test: of the four poses of `e`, the one with the most matches (normalised coordinates)
/// that triangulate (DLT) to a point in front of both cameras. `None` when no pose puts any point in front.
pub fn relative_pose_from_essential(
    e: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
) -> Option<RelativePose> {
    let poses = poses_from_essential(e)?;
    let p1 = Matrix3x4::identity();
    // The poses come in pairs (R, t), (R, -t). Flipping t negates the right-hand side of the inhomogeneous
    // two-view DLT (camera 1's rows have none), so the point triangulates to -X, with both depths negated:
    // one triangulation per rotation counts the matches in front for both signs of t.
    let mut counts = [0usize; 4];
    for (pair, pose) in [(0, &poses[0]), (2, &poses[2])] {
        let p2 = pose.matrix();
        for (a, b) in x1.iter().zip(x2) {
            if let Some(x) = triangulate_two_view(&p1, &p2, a, b) {
                let (z1, z2) = (x.z, depth(&p2, &x));
                if z1 > 0.0 && z2 > 0.0 {
                    counts[pair] += 1;
                } else if z1 < 0.0 && z2 < 0.0 {
                    counts[pair + 1] += 1;
                }
            }
        }
    }
    let mut best: Option<RelativePose> = None;
    for (pose, count) in poses.into_iter().zip(counts) {
        if count > 0 && best.is_none_or(|b| count > b.num_in_front) {
            best = Some(RelativePose {
                cam2_from_cam1: pose,
                num_in_front: count,
            });
        }
    }
    best
}

/// `[t]ₓ R`, the essential matrix of `cam2_from_cam1 = (R, t)`, normalised (`None` for `t = 0`).
pub fn essential_from_pose(cam2_from_cam1: &Rigid3) -> Option<Matrix3<f64>> {
    let r = cam2_from_cam1.rotation.to_rotation_matrix().into_inner();
    unit_frobenius(cairn_core::rotation::skew(&cam2_from_cam1.translation) * r)
}

/// RANSAC estimator of E from matches in normalised image coordinates, sampling with the 5-point solver;
/// residual: the squared Sampson distance scaled to px² by `px_per_unit` (the focal length in pixels), so
/// that the threshold is in pixels like the others. The local optimisation refines on the essential
/// manifold with [`refine_essential`] (a few steps per re-fit, more for the final refinement).
#[derive(Clone, Debug)]
pub struct EssentialEstimator<'a> {
    x1: &'a [Vector2<f64>],
    x2: &'a [Vector2<f64>],
    px_per_unit_sq: f64,
    px_per_unit: f64,
}

impl<'a> EssentialEstimator<'a> {
    /// `x1[i] ↔ x2[i]` in normalised coordinates; `px_per_unit`: pixels per normalised unit (e.g. the mean
    /// focal length of the two cameras).
    pub fn new(x1: &'a [Vector2<f64>], x2: &'a [Vector2<f64>], px_per_unit: f64) -> Self {
        let n = x1.len().min(x2.len());
        Self {
            x1: &x1[..n],
            x2: &x2[..n],
            px_per_unit_sq: px_per_unit * px_per_unit,
            px_per_unit,
        }
    }
}

impl EssentialEstimator<'_> {
    fn refine_with(
        &self,
        inliers: &[usize],
        model: &Matrix3<f64>,
        max_iterations: usize,
        loss: Loss,
    ) -> Option<Matrix3<f64>> {
        let options = RefineOptions {
            max_iterations,
            loss,
        };
        refine_essential_with(model, self.x1, self.x2, inliers, self.px_per_unit, &options)
    }
}

impl Estimator for EssentialEstimator<'_> {
    type Model = Matrix3<f64>;

    fn sample_size(&self) -> usize {
        5
    }

    fn num_data(&self) -> usize {
        self.x1.len()
    }

    fn solve_minimal(&self, sample: &[usize], models: &mut Vec<Matrix3<f64>>) {
        let mut a = [[0.0; 9]; 5];
        for (row, &i) in a.iter_mut().zip(sample) {
            *row = epipolar_row(&self.x1[i], &self.x2[i]).into();
        }
        let mut null = [[0.0; 9]; 4];
        if null_space9(&mut a, &mut null, 1e-10) {
            essential_5pt_from_basis(&mix_basis(&null), models);
        }
    }

    #[inline]
    fn residual_sq(&self, model: &Matrix3<f64>, index: usize) -> f64 {
        sampson_error_sq(model, &self.x1[index], &self.x2[index]) * self.px_per_unit_sq
    }

    fn fit_nonminimal(&self, inliers: &[usize], model: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        // The linear 8-point fit projected onto the essential manifold is often worse than the 5-point model
        // it starts from (the projection undoes the least-squares fit); a few manifold steps are not.
        self.refine_with(inliers, model, 3, Loss::Trivial)
    }

    fn refine(&self, inliers: &[usize], model: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        self.refine_with(inliers, model, 20, Loss::Trivial)
    }

    fn refine_final(
        &self,
        inliers: &[usize],
        model: &Matrix3<f64>,
        max_error_px: f64,
    ) -> Option<Matrix3<f64>> {
        self.refine_with(inliers, model, 20, final_loss(max_error_px))
    }
}

/// Two unit vectors completing `t` (unit) to an orthonormal basis.
fn tangent_basis(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let axis = if t.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let b1 = t.cross(&axis).normalize();
    (b1, t.cross(&b1))
}

/// Non-linear refinement of an essential matrix: Levenberg-Marquardt on the Sampson distances of the matches
/// `indices` (normalised coordinates), least squares, at most `max_iterations` iterations; see
/// [`refine_essential_with`].
pub fn refine_essential(
    e: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    max_iterations: usize,
) -> Option<Matrix3<f64>> {
    let options = RefineOptions {
        max_iterations,
        loss: Loss::Trivial,
    };
    refine_essential_with(e, x1, x2, indices, 1.0, &options)
}

/// Non-linear refinement of an essential matrix: Levenberg-Marquardt on the Sampson distances of the matches
/// `indices` (normalised coordinates, scaled to pixels by `px_per_unit` for the loss of `options`), over the
/// 5-dimensional manifold `E = [t]ₓ R` (`R ← exp([ω]ₓ) R`, `t` on the unit sphere), with analytic
/// Jacobians. Returns the refined `E` (unit norm), or `None` when `e` cannot be decomposed or fewer than six
/// matches are given.
pub fn refine_essential_with(
    e: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    px_per_unit: f64,
    options: &RefineOptions,
) -> Option<Matrix3<f64>> {
    if indices.len() < 6 || indices.iter().any(|&i| i >= x1.len().min(x2.len())) {
        return None;
    }
    if !(px_per_unit.is_finite() && px_per_unit > 0.0) {
        return None;
    }
    let pose = poses_from_essential(e)?[0];
    let start = EssentialModel {
        r: pose.rotation.to_rotation_matrix().into_inner(),
        t: pose.translation,
    };
    let problem = EssentialProblem {
        x1,
        x2,
        indices,
        px_per_unit,
        loss: options.loss,
    };
    let (m, _) = minimize(&problem, start, options.max_iterations)?;
    unit_frobenius(m.matrix())
}

#[derive(Clone, Copy, Debug)]
struct EssentialModel {
    r: Matrix3<f64>,
    /// Unit length.
    t: Vector3<f64>,
}

impl EssentialModel {
    fn matrix(&self) -> Matrix3<f64> {
        cairn_core::rotation::skew(&self.t) * self.r
    }
}

struct EssentialProblem<'a> {
    x1: &'a [Vector2<f64>],
    x2: &'a [Vector2<f64>],
    indices: &'a [usize],
    px_per_unit: f64,
    loss: Loss,
}

impl Problem<5> for EssentialProblem<'_> {
    type Model = EssentialModel;

    fn linearize(&self, m: &EssentialModel) -> Option<(SMatrix<f64, 5, 5>, SVector<f64, 5>, f64)> {
        let e = m.matrix();
        let f = self.px_per_unit;
        let mut normal = Normal9::new(self.loss);
        let valid = normal.add_sampson(&e, self.indices, (1.0, 1.0, f), |i| {
            (self.x1[i], self.x2[i])
        });
        if !valid {
            return None;
        }
        let tx = cairn_core::rotation::skew(&m.t);
        let skew = cairn_core::rotation::skew;
        let (b1, b2) = tangent_basis(&m.t);
        let g = crate::lm::jacobian_columns(&[
            tx * skew(&Vector3::x()) * m.r,
            tx * skew(&Vector3::y()) * m.r,
            tx * skew(&Vector3::z()) * m.r,
            skew(&b1) * m.r,
            skew(&b2) * m.r,
        ]);
        let (jtj, jtr) = normal.project(&g);
        Some((jtj, jtr, normal.cost()))
    }

    fn retract(&self, m: &EssentialModel, p: &SVector<f64, 5>) -> EssentialModel {
        let (b1, b2) = tangent_basis(&m.t);
        EssentialModel {
            r: nalgebra::Rotation3::new(Vector3::new(p[0], p[1], p[2])).into_inner() * m.r,
            t: (m.t + b1 * p[3] + b2 * p[4]).normalize(),
        }
    }
}

#[cfg(test)]
mod refine_tests {
    use super::*;

    #[test]
    fn essential_problem_gradient_matches_central_differences() {
        let (r, t, x1, x2) = crate::lm::test_matches(40, 0.002);
        let indices: Vec<usize> = (0..x1.len()).collect();
        let model = EssentialModel {
            r,
            t: t.normalize(),
        };
        for loss in [Loss::Trivial, Loss::Cauchy { scale_px: 1.0 }] {
            let problem = EssentialProblem {
                x1: &x1,
                x2: &x2,
                indices: &indices,
                px_per_unit: 500.0,
                loss,
            };
            crate::lm::check_gradient(&problem, &model, 1e-6);
        }
    }
}
