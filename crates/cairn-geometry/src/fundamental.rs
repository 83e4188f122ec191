//! The fundamental matrix: normalised 8-point and 7-point solvers, the Sampson error, and its RANSAC
//! estimator.
//!
//! Convention: `x2ᵀ F x1 = 0` for a match `x1 ↔ x2` (pixels of image 1 and image 2, homogeneous), so `F x1` is
//! the epipolar line of `x1` in image 2.

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::linalg::null_space9;
use crate::linalg::{
    Matrix9, Vector9, apply_similarity, det_pencil_cubic, hartley_normalization, matrix_from_rows9,
    normalized_matches, sorted_eigen9, unit_frobenius, with_singular_values,
};
use crate::poly::solve_cubic;

/// Relative pivot below which a minimal sample's design matrix is rank deficient (degenerate).
const MINIMAL_PIVOT_TOL: f64 = 1e-10;
use crate::absolute::Loss;
use crate::lm::{Normal9, Problem, RefineOptions, jacobian_columns, minimize, sampson_gradient};
use crate::ransac::{Estimator, final_loss};
use nalgebra::{SMatrix, SVector};

/// The row of the epipolar constraint `x2ᵀ F x1 = aᵀ f` for `f` the rows of `F`.
#[inline]
pub(crate) fn epipolar_row(x1: &Vector2<f64>, x2: &Vector2<f64>) -> Vector9 {
    Vector9::from([
        x2.x * x1.x,
        x2.x * x1.y,
        x2.x,
        x2.y * x1.x,
        x2.y * x1.y,
        x2.y,
        x1.x,
        x1.y,
        1.0,
    ])
}

/// Accumulates `Σ wᵢ² aᵢ aᵢᵀ` of the epipolar rows.
pub(crate) fn epipolar_normal_matrix(
    pairs: impl Iterator<Item = (Vector2<f64>, Vector2<f64>, f64)>,
) -> Matrix9 {
    // Rank-1 updates of the upper triangle in a plain array (no bounds-checked matrix indexing in the
    // loop), mirrored into the matrix once.
    let mut upper = [[0.0; 9]; 9];
    for (x1, x2, w) in pairs {
        let a: [f64; 9] = (epipolar_row(&x1, &x2) * w).into();
        for (r, row) in upper.iter_mut().enumerate() {
            for c in r..9 {
                row[c] += a[r] * a[c];
            }
        }
    }
    Matrix9::from_fn(|r, c| upper[r.min(c)][r.max(c)])
}

/// The relative size below which a singular value of the design matrix counts as zero: a sample whose
/// null space is larger than the solver expects is degenerate (e.g. all points on one plane).
const NULL_SPACE_TOL: f64 = 1e-12;

/// Linear F from `n ≥ 8` pre-normalised matches given as a normal matrix, rank 2 enforced, still in the
/// normalised frame.
fn eight_point_from_normal(ata: Matrix9) -> Option<Matrix3<f64>> {
    let (values, vectors) = sorted_eigen9(ata)?;
    let largest = values[8].max(1e-300);
    // Eigenvalues of AᵀA are squared singular values of A: compare against the tolerance squared.
    if values[1] <= NULL_SPACE_TOL * NULL_SPACE_TOL * largest {
        return None;
    }
    let f = matrix_from_rows9(vectors.column(0).as_slice());
    with_singular_values(&f, |s| Vector3::new(s[0], s[1], 0.0))
}

/// The normalised 8-point algorithm (Hartley 1997, "In defense of the eight-point algorithm", PAMI 19(6)).
///
/// Solves `x2ᵢᵀ F x1ᵢ = 0` for `n ≥ 8` matches in the least-squares sense (`min ‖A f‖`, `‖f‖ = 1`) after
/// Hartley normalisation of each image's points, then enforces rank 2 by zeroing the smallest singular value
/// and undoes the normalisation: `F = T2ᵀ F̂ T1`. Precondition: the points are in general position (not all on
/// one plane of the scene, not all at one pixel). Writes one candidate, `‖F‖_F = 1`, or none when degenerate.
pub fn fundamental_8pt(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
    if x1.len() != x2.len() || x1.len() < 8 {
        return;
    }
    let Some(((t1, t2), matches)) = normalized_matches(x1, x2) else {
        return;
    };
    let pairs = matches.map(|(a, b)| (a, b, 1.0));
    if let Some(f) = eight_point_from_normal(epipolar_normal_matrix(pairs))
        .and_then(|f| unit_frobenius(t2.transpose() * f * t1))
    {
        models.push(f);
    }
}

/// The 7-point algorithm (Hartley & Zisserman, "Multiple View Geometry", 2nd ed., §11.1.2).
///
/// Seven matches leave a two-dimensional null space `F = α F1 + (1 - α) F2`; the rank constraint
/// `det F = 0` is a cubic in `α` with one or three real roots, each a candidate (normalised by Hartley's
/// transform and denormalised as in [`fundamental_8pt`]). Precondition: exactly seven matches in general
/// position. Writes 0..3 candidates, `‖F‖_F = 1`.
pub fn fundamental_7pt(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
    if x1.len() != 7 || x2.len() != 7 {
        return;
    }
    let Some(((t1, t2), matches)) = normalized_matches(x1, x2) else {
        return;
    };
    let pairs = matches.map(|(a, b)| (a, b, 1.0));
    seven_point_from_normal(epipolar_normal_matrix(pairs), &t1, &t2, models);
}

fn seven_point_from_normal(
    ata: Matrix9,
    t1: &Matrix3<f64>,
    t2: &Matrix3<f64>,
    models: &mut Vec<Matrix3<f64>>,
) {
    let Some((values, vectors)) = sorted_eigen9(ata) else {
        return;
    };
    if values[2] <= NULL_SPACE_TOL * NULL_SPACE_TOL * values[8].max(1e-300) {
        return;
    }
    let f1 = matrix_from_rows9(vectors.column(0).as_slice());
    let f2 = matrix_from_rows9(vectors.column(1).as_slice());
    seven_point_from_basis(&f1, &f2, t1, t2, models);
}

/// The 7-point candidates `F = F2 + α (F1 - F2)` with `det F = 0`, denormalised.
fn seven_point_from_basis(
    f1: &Matrix3<f64>,
    f2: &Matrix3<f64>,
    t1: &Matrix3<f64>,
    t2: &Matrix3<f64>,
    models: &mut Vec<Matrix3<f64>>,
) {
    // F = F2 + α (F1 - F2); det is a cubic in α.
    let d = f1 - f2;
    let [c3, c2, c1, c0] = det_pencil_cubic(f2, &d);
    let mut roots = [0.0; 3];
    let n = solve_cubic(c3, c2, c1, c0, &mut roots);
    for &alpha in &roots[..n] {
        let f = f2 + d * alpha;
        if let Some(f) = unit_frobenius(t2.transpose() * f * t1) {
            models.push(f);
        }
    }
}

/// The squared Sampson distance of a match under `F` (Hartley & Zisserman eq. 11.9), in the squared unit
/// of the coordinates (px² for pixels): the first-order approximation of the squared distance to the nearest
/// exact match, `(x2ᵀF x1)² / ((F x1)₁² + (F x1)₂² + (Fᵀx2)₁² + (Fᵀx2)₂²)`.
#[inline]
pub fn sampson_error_sq(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let fx1 = f * Vector3::new(x1.x, x1.y, 1.0);
    let ftx2 = f.transpose() * Vector3::new(x2.x, x2.y, 1.0);
    let e = x2.x * fx1.x + x2.y * fx1.y + fx1.z;
    let denom = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
    if denom > 0.0 {
        e * e / denom
    } else {
        f64::INFINITY
    }
}

/// Which minimal solver a [`FundamentalEstimator`] samples with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FundamentalMethod {
    /// 8 matches per sample, one candidate (the course method).
    #[default]
    EightPoint,
    /// 7 matches per sample, up to three candidates: fewer trials for the same confidence.
    SevenPoint,
}

/// RANSAC estimator of F from pixel matches; residual: squared Sampson distance in px².
///
/// The points are normalised once (Hartley) for the whole run; the local optimisation re-fits with the
/// 8-point algorithm on the inliers and refines with [`refine_fundamental`] (Sampson error, rank-2 manifold).
#[derive(Clone, Debug)]
pub struct FundamentalEstimator<'a> {
    x1: &'a [Vector2<f64>],
    x2: &'a [Vector2<f64>],
    x1n: Vec<Vector2<f64>>,
    x2n: Vec<Vector2<f64>>,
    t1: Matrix3<f64>,
    t2: Matrix3<f64>,
    method: FundamentalMethod,
}

impl<'a> FundamentalEstimator<'a> {
    /// An estimator over matches `x1[i] ↔ x2[i]` (pixels). Lengths must match (the shorter wins otherwise).
    pub fn new(x1: &'a [Vector2<f64>], x2: &'a [Vector2<f64>], method: FundamentalMethod) -> Self {
        let n = x1.len().min(x2.len());
        let (x1, x2) = (&x1[..n], &x2[..n]);
        let t1 = hartley_normalization(x1.iter()).unwrap_or_else(Matrix3::identity);
        let t2 = hartley_normalization(x2.iter()).unwrap_or_else(Matrix3::identity);
        Self {
            x1,
            x2,
            x1n: x1.iter().map(|p| apply_similarity(&t1, p)).collect(),
            x2n: x2.iter().map(|p| apply_similarity(&t2, p)).collect(),
            t1,
            t2,
            method,
        }
    }

    fn denormalize(&self, f: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        unit_frobenius(self.t2.transpose() * f * self.t1)
    }

    fn refine_with(
        &self,
        inliers: &[usize],
        model: &Matrix3<f64>,
        loss: Loss,
    ) -> Option<Matrix3<f64>> {
        if inliers.len() < 8 {
            return None;
        }
        let data = NormalizedData {
            x1: &NormalizedPoints::Pre(&self.x1n),
            x2: &NormalizedPoints::Pre(&self.x2n),
            indices: inliers,
        };
        let options = RefineOptions {
            max_iterations: 20,
            loss,
        };
        refine_normalized(model, &data, &self.t1, &self.t2, &options)
    }

    /// Weighted 8-point on `indices`, weights from the Sampson denominators of `weights_from` (or 1).
    fn weighted_fit(
        &self,
        indices: &[usize],
        weights_from: Option<&Matrix3<f64>>,
    ) -> Option<Matrix3<f64>> {
        if indices.len() < 8 {
            return None;
        }
        let pairs = indices.iter().map(|&i| {
            let w = match weights_from {
                Some(f) => {
                    let fx1 = f * Vector3::new(self.x1[i].x, self.x1[i].y, 1.0);
                    let ftx2 = f.transpose() * Vector3::new(self.x2[i].x, self.x2[i].y, 1.0);
                    let d = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
                    if d > 1e-300 { 1.0 / d.sqrt() } else { 0.0 }
                }
                None => 1.0,
            };
            (self.x1n[i], self.x2n[i], w)
        });
        eight_point_from_normal(epipolar_normal_matrix(pairs)).and_then(|f| self.denormalize(&f))
    }
}

impl Estimator for FundamentalEstimator<'_> {
    type Model = Matrix3<f64>;

    fn sample_size(&self) -> usize {
        match self.method {
            FundamentalMethod::EightPoint => 8,
            FundamentalMethod::SevenPoint => 7,
        }
    }

    fn num_data(&self) -> usize {
        self.x1.len()
    }

    fn solve_minimal(&self, sample: &[usize], models: &mut Vec<Matrix3<f64>>) {
        match self.method {
            FundamentalMethod::EightPoint => {
                let mut a = [[0.0; 9]; 8];
                for (row, &i) in a.iter_mut().zip(sample) {
                    *row = epipolar_row(&self.x1n[i], &self.x2n[i]).into();
                }
                let mut null = [[0.0; 9]; 1];
                if !null_space9(&mut a, &mut null, MINIMAL_PIVOT_TOL) {
                    return;
                }
                if let Some(f) = with_singular_values(&matrix_from_rows9(&null[0]), |s| {
                    Vector3::new(s[0], s[1], 0.0)
                })
                .and_then(|f| self.denormalize(&f))
                {
                    models.push(f);
                }
            }
            FundamentalMethod::SevenPoint => {
                let mut a = [[0.0; 9]; 7];
                for (row, &i) in a.iter_mut().zip(sample) {
                    *row = epipolar_row(&self.x1n[i], &self.x2n[i]).into();
                }
                let mut null = [[0.0; 9]; 2];
                if null_space9(&mut a, &mut null, MINIMAL_PIVOT_TOL) {
                    seven_point_from_basis(
                        &matrix_from_rows9(&null[0]),
                        &matrix_from_rows9(&null[1]),
                        &self.t1,
                        &self.t2,
                        models,
                    );
                }
            }
        }
    }

    #[inline]
    fn residual_sq(&self, model: &Matrix3<f64>, index: usize) -> f64 {
        sampson_error_sq(model, &self.x1[index], &self.x2[index])
    }

    fn fit_nonminimal(&self, inliers: &[usize], _model: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        self.weighted_fit(inliers, None)
    }

    fn refine(&self, inliers: &[usize], model: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        self.refine_with(inliers, model, Loss::Trivial)
    }

    fn refine_final(
        &self,
        inliers: &[usize],
        model: &Matrix3<f64>,
        max_error_px: f64,
    ) -> Option<Matrix3<f64>> {
        let mut set = inliers.to_vec();
        self.add_consistent(inliers, model, max_error_px, &mut set);
        self.refine_with(&set, model, final_loss(max_error_px))
    }
}

/// The matches outside the threshold within this factor of it are the candidates of
/// [`FundamentalEstimator::add_consistent`]; their number over that band estimates the density of the
/// outliers' distances near the threshold.
const CONSISTENT_BAND: f64 = 5.0;

impl FundamentalEstimator<'_> {
    /// Appends to `set` (the inliers of `model`) the matches just outside the threshold that belong to the
    /// inliers of MSAC's own optimum, the least-squares fit of its inliers, by two tests:
    ///
    /// - *consistency*: with `H = JᵀJ` and `δ = -H⁻¹ Jᵀr` the Gauss-Newton step of the Sampson distances
    ///   of `inliers` at `model`, a match `i` outside has the residual `rᵢ' = rᵢ + Jᵢ δ` at that fit, and the
    ///   fit including it moves it to `rᵢ' / (1 + hᵢ)`, `hᵢ = Jᵢ H⁻¹ Jᵢᵀ` its leverage (Sherman-Morrison): it
    ///   must land within the threshold (the set including it lowers the truncated cost);
    /// - *likelihood*: at `|rᵢ'|`, the density of the inliers' distances (their number times a half-normal
    ///   of their RMS distance, widened by `√(1 + hᵢ)`, the spread of a residual predicted for a datum left
    ///   out of the fit) must exceed that of the outliers (uniform near the threshold, estimated from the
    ///   other candidates within [`CONSISTENT_BAND`] times the threshold). Consistency alone also took the
    ///   outliers that a fit bends to (high leverage), and on the benchmark's 30 and 60 % outlier levels
    ///   every match it added was one.
    ///
    /// Without the tests, a true match whose distance the 8-point re-fit left just past the threshold stays
    /// out of the final fit, although the least-squares fit of the set including it keeps it.
    fn add_consistent(
        &self,
        inliers: &[usize],
        model: &Matrix3<f64>,
        max_error_px: f64,
        set: &mut Vec<usize>,
    ) -> Option<()> {
        let n = self.x1.len();
        let t2 = max_error_px * max_error_px;
        let band_sq = (CONSISTENT_BAND * max_error_px).powi(2);
        let mut is_inlier = vec![false; n];
        for &i in inliers {
            is_inlier[i] = true;
        }
        let candidates: Vec<usize> = (0..n)
            .filter(|&i| !is_inlier[i])
            .filter(|&i| {
                let r2 = self.residual_sq(model, i);
                r2 > t2 && r2 <= band_sq
            })
            .collect();
        if candidates.is_empty() || inliers.len() <= 8 {
            return Some(());
        }
        let f_hat = self.t2.try_inverse()?.transpose() * model * self.t1.try_inverse()?;
        let start = rank_two(&f_hat)?;
        let data = NormalizedData {
            x1: &NormalizedPoints::Pre(&self.x1n),
            x2: &NormalizedPoints::Pre(&self.x2n),
            indices: inliers,
        };
        let problem = FundamentalProblem {
            data: &data,
            a1: self.t1[(0, 0)] * self.t1[(0, 0)],
            a2: self.t2[(0, 0)] * self.t2[(0, 0)],
            loss: Loss::Trivial,
        };
        let (h, jtr, cost) = problem.linearize(&start)?;
        let chol = h.cholesky()?;
        let step = chol.solve(&(-jtr));
        let f_model = start.matrix();
        let g = rank_two_jacobian(&start, &f_model);
        // The inliers' RMS Sampson distance (7 parameters fitted) and the outliers' density per pixel of
        // distance, each candidate leaving itself out.
        let sigma = (cost / (inliers.len() as f64 - 7.0)).sqrt();
        let outlier_density =
            (candidates.len() - 1) as f64 / ((CONSISTENT_BAND - 1.0) * max_error_px);
        for &i in &candidates {
            let Some((r, gi)) =
                sampson_gradient(&f_model, &self.x1n[i], &self.x2n[i], problem.a1, problem.a2)
            else {
                continue;
            };
            let j = g.transpose() * Vector9::from(gi);
            let predicted = r + j.dot(&step);
            let leverage = j.dot(&chol.solve(&j));
            let consistent = predicted.abs() <= max_error_px * (1.0 + leverage);
            let spread = sigma * (1.0 + leverage).sqrt();
            let z = predicted / spread;
            let inlier_density = inliers.len() as f64 * 2.0 * (-0.5 * z * z).exp()
                / (spread * (2.0 * std::f64::consts::PI).sqrt());
            if consistent && inlier_density > outlier_density {
                set.push(i);
            }
        }
        Some(())
    }
}

/// Non-linear refinement of a fundamental matrix: Levenberg-Marquardt on the Sampson distances (pixels) of
/// the matches `indices`, least squares, at most `max_iterations` iterations; see
/// [`refine_fundamental_with`].
pub fn refine_fundamental(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    max_iterations: usize,
) -> Option<Matrix3<f64>> {
    refine_fundamental_with(
        f,
        x1,
        x2,
        indices,
        &RefineOptions {
            max_iterations,
            loss: Loss::Trivial,
        },
    )
}

/// Non-linear refinement of a fundamental matrix: Levenberg-Marquardt on the Sampson distances (pixels) of
/// the matches `indices` under the robust loss of `options`, over the rank-2 manifold
/// `F = T2ᵀ U diag(1, s, 0) Vᵀ T1` (Bartoli & Sturm 2004, "Non-linear estimation of the fundamental matrix
/// with minimal parameters": `U`, `V` rotations updated as `exp([ω]ₓ) U`, 7 parameters), in
/// Hartley-normalised coordinates for conditioning, with analytic Jacobians. Returns the refined `F` (unit
/// norm), or `None` for fewer than eight matches or an SVD failure.
pub fn refine_fundamental_with(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    options: &RefineOptions,
) -> Option<Matrix3<f64>> {
    if indices.len() < 8 || indices.iter().any(|&i| i >= x1.len().min(x2.len())) {
        return None;
    }
    let t1 = hartley_normalization(indices.iter().map(|&i| &x1[i]))?;
    let t2 = hartley_normalization(indices.iter().map(|&i| &x2[i]))?;
    let data = NormalizedData {
        x1: &NormalizedPoints::Map(x1, t1),
        x2: &NormalizedPoints::Map(x2, t2),
        indices,
    };
    refine_normalized(f, &data, &t1, &t2, options)
}

/// Points seen through a Hartley normalisation: precomputed, or mapped on the fly.
pub(crate) enum NormalizedPoints<'a> {
    Pre(&'a [Vector2<f64>]),
    Map(&'a [Vector2<f64>], Matrix3<f64>),
}

impl NormalizedPoints<'_> {
    #[inline]
    pub(crate) fn get(&self, i: usize) -> Vector2<f64> {
        match self {
            NormalizedPoints::Pre(p) => p[i],
            NormalizedPoints::Map(p, t) => apply_similarity(t, &p[i]),
        }
    }
}

pub(crate) struct NormalizedData<'a> {
    pub x1: &'a NormalizedPoints<'a>,
    pub x2: &'a NormalizedPoints<'a>,
    pub indices: &'a [usize],
}

/// `F̂ = U diag(1, s, 0) Vᵀ` in normalised coordinates.
#[derive(Clone, Copy, Debug)]
struct RankTwo {
    u: Matrix3<f64>,
    v: Matrix3<f64>,
    s: f64,
}

impl RankTwo {
    fn matrix(&self) -> Matrix3<f64> {
        let mut d = self.u;
        d.set_column(1, &(self.u.column(1) * self.s));
        d.set_column(2, &Vector3::zeros());
        d * self.v.transpose()
    }
}

struct FundamentalProblem<'a> {
    data: &'a NormalizedData<'a>,
    /// Squared scales of the normalisations (pixels per normalised unit, squared).
    a1: f64,
    a2: f64,
    loss: Loss,
}

impl Problem<7> for FundamentalProblem<'_> {
    type Model = RankTwo;

    fn linearize(&self, m: &RankTwo) -> Option<(SMatrix<f64, 7, 7>, SVector<f64, 7>, f64)> {
        let f = m.matrix();
        let mut normal = Normal9::new(self.loss);
        let valid = normal.add_sampson(&f, self.data.indices, (self.a1, self.a2, 1.0), |i| {
            (self.data.x1.get(i), self.data.x2.get(i))
        });
        if !valid {
            return None;
        }
        let (jtj, jtr) = normal.project(&rank_two_jacobian(m, &f));
        Some((jtj, jtr, normal.cost()))
    }

    fn retract(&self, m: &RankTwo, p: &SVector<f64, 7>) -> RankTwo {
        RankTwo {
            u: nalgebra::Rotation3::new(Vector3::new(p[0], p[1], p[2])).into_inner() * m.u,
            v: nalgebra::Rotation3::new(Vector3::new(p[3], p[4], p[5])).into_inner() * m.v,
            s: m.s + p[6],
        }
    }
}

/// `∂F̂/∂p` (rows: the nine entries, row-major) of the local update of [`FundamentalProblem::retract`] at
/// `m`, `f` its matrix.
fn rank_two_jacobian(m: &RankTwo, f: &Matrix3<f64>) -> SMatrix<f64, 9, 7> {
    let f = *f;
    let e = [Vector3::x(), Vector3::y(), Vector3::z()];
    let skew = |k: usize| cairn_core::rotation::skew(&e[k]);
    let mut uv = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            uv[(i, j)] = m.u[(i, 1)] * m.v[(j, 1)];
        }
    }
    jacobian_columns(&[
        skew(0) * f,
        skew(1) * f,
        skew(2) * f,
        -f * skew(0),
        -f * skew(1),
        -f * skew(2),
        uv,
    ])
}

/// `F̂ = U diag(1, s, 0) Vᵀ` of a normalised `F̂` (rank 2 or near it), with `U`, `V` rotations.
fn rank_two(f_hat: &Matrix3<f64>) -> Option<RankTwo> {
    let (mut u, s, mut v) = crate::linalg::sorted_svd3(f_hat)?;
    if !crate::linalg::gt(s[0], 0.0) {
        return None;
    }
    // F is defined up to sign: flipping U's or V's sign makes both rotations without changing the model.
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v.determinant() < 0.0 {
        v = -v;
    }
    Some(RankTwo {
        u,
        v,
        s: s[1] / s[0],
    })
}

/// The refinement of [`refine_fundamental_with`] on normalised data (`T1`, `T2` the normalisations).
pub(crate) fn refine_normalized(
    f: &Matrix3<f64>,
    data: &NormalizedData<'_>,
    t1: &Matrix3<f64>,
    t2: &Matrix3<f64>,
    options: &RefineOptions,
) -> Option<Matrix3<f64>> {
    let f_hat = t2.try_inverse()?.transpose() * f * t1.try_inverse()?;
    let start = rank_two(&f_hat)?;
    let problem = FundamentalProblem {
        data,
        a1: t1[(0, 0)] * t1[(0, 0)],
        a2: t2[(0, 0)] * t2[(0, 0)],
        loss: options.loss,
    };
    let (m, _) = minimize(&problem, start, options.max_iterations)?;
    unit_frobenius(t2.transpose() * m.matrix() * t1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fundamental_problem_gradient_matches_central_differences() {
        let (r, t, x1, x2) = crate::lm::test_matches(40, 0.01);
        // Pixels: K = [500 0 320; 0 500 240].
        let px = |p: &Vector2<f64>| Vector2::new(500.0 * p.x + 320.0, 500.0 * p.y + 240.0);
        let (x1, x2): (Vec<_>, Vec<_>) = x1.iter().zip(&x2).map(|(a, b)| (px(a), px(b))).unzip();
        let indices: Vec<usize> = (0..x1.len()).collect();
        let t1 = hartley_normalization(x1.iter()).unwrap();
        let t2 = hartley_normalization(x2.iter()).unwrap();
        let (p1, p2) = (
            NormalizedPoints::Map(&x1, t1),
            NormalizedPoints::Map(&x2, t2),
        );
        let data = NormalizedData {
            x1: &p1,
            x2: &p2,
            indices: &indices,
        };
        let e = cairn_core::rotation::skew(&t) * r;
        let k_inv = Matrix3::new(
            1.0 / 500.0,
            0.0,
            -0.64,
            0.0,
            1.0 / 500.0,
            -0.48,
            0.0,
            0.0,
            1.0,
        );
        let f = k_inv.transpose() * e * k_inv;
        let f_hat = t2.try_inverse().unwrap().transpose() * f * t1.try_inverse().unwrap();
        let (mut u, s, mut v) = crate::linalg::sorted_svd3(&f_hat).unwrap();
        if u.determinant() < 0.0 {
            u = -u;
        }
        if v.determinant() < 0.0 {
            v = -v;
        }
        let model = RankTwo {
            u,
            v,
            s: s[1] / s[0],
        };
        for loss in [Loss::Trivial, Loss::Cauchy { scale_px: 1.0 }] {
            let problem = FundamentalProblem {
                data: &data,
                a1: t1[(0, 0)] * t1[(0, 0)],
                a2: t2[(0, 0)] * t2[(0, 0)],
                loss,
            };
            crate::lm::check_gradient(&problem, &model, 1e-6);
        }
    }
}
