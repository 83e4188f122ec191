//! The homography between two images: the normalised 4-point DLT, the symmetric transfer error, and its
//! RANSAC estimator.
//!
//! Convention: `x2 ~ H x1` (homogeneous pixels).

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::absolute::Loss;
use crate::fundamental::{NormalizedData, NormalizedPoints};
use crate::linalg::{
    Matrix9, apply_similarity, collinear2, gt, hartley_normalization, matrix_from_rows9,
    normalized_matches, null_space9, sorted_eigen9, unit_frobenius,
};
use crate::lm::{Normal9, Problem, RefineOptions, minimize};
use crate::ransac::Estimator;
use nalgebra::{SMatrix, SVector};

/// A homography with its inverse, so that the symmetric transfer error costs no inversion per datum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography {
    /// `x2 ~ h x1`, `‖h‖_F = 1`.
    pub h: Matrix3<f64>,
    /// `x1 ~ h_inv x2`.
    pub h_inv: Matrix3<f64>,
}

impl Homography {
    /// `None` when `h` is singular or not finite.
    pub fn new(h: Matrix3<f64>) -> Option<Self> {
        let h = unit_frobenius(h)?;
        // The determinant of a unit-norm 3×3 matrix is at most 3^-1.5; far below that it is singular.
        if h.determinant().abs() < 1e-12 {
            return None;
        }
        let h_inv = h.try_inverse()?;
        Some(Self { h, h_inv })
    }
}

#[inline]
fn transfer(h: &Matrix3<f64>, p: &Vector2<f64>) -> Option<Vector2<f64>> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    (q.z.abs() > 1e-300).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

/// The squared symmetric transfer error (Hartley & Zisserman eq. 4.7), in px² for pixels, as the *mean* of
/// the two directions: `(‖x2 - H x1‖² + ‖x1 - H⁻¹ x2‖²) / 2` (inhomogeneous distances). The mean, not H&Z's
/// sum, so that a threshold means the same distance as for a one-sided error and as for the Sampson error of
/// F and E: the two-view classification compares their inlier counts at one threshold.
#[inline]
pub fn symmetric_transfer_error_sq(
    model: &Homography,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> f64 {
    match (transfer(&model.h, x1), transfer(&model.h_inv, x2)) {
        (Some(a), Some(b)) => 0.5 * ((x2 - a).norm_squared() + (x1 - b).norm_squared()),
        _ => f64::INFINITY,
    }
}

fn dlt_normal_matrix(pairs: impl Iterator<Item = (Vector2<f64>, Vector2<f64>)>) -> Matrix9 {
    // The rows r1 = [p̃, 0, -qx p̃], r2 = [0, p̃, -qy p̃] (p̃ = (px, py, 1)) make r1 r1ᵀ + r2 r2ᵀ a block
    // matrix of p̃ p̃ᵀ scaled by 1, -qx, -qy and qx² + qy²: four 3×3 sums (six distinct entries each)
    // instead of two 9×9 outer products per match.
    let mut s = [[0.0; 6]; 4];
    for (p, q) in pairs {
        let pp = [p.x * p.x, p.x * p.y, p.x, p.y * p.y, p.y, 1.0];
        let scale = [1.0, -q.x, -q.y, q.x * q.x + q.y * q.y];
        for (acc, k) in s.iter_mut().zip(scale) {
            for (a, v) in acc.iter_mut().zip(pp) {
                *a += k * v;
            }
        }
    }
    let block = |b: &[f64; 6]| Matrix3::new(b[0], b[1], b[2], b[1], b[3], b[4], b[2], b[4], b[5]);
    let (pp, pqx, pqy, pqq) = (block(&s[0]), block(&s[1]), block(&s[2]), block(&s[3]));
    let mut ata = Matrix9::zeros();
    ata.fixed_view_mut::<3, 3>(0, 0).copy_from(&pp);
    ata.fixed_view_mut::<3, 3>(3, 3).copy_from(&pp);
    ata.fixed_view_mut::<3, 3>(6, 6).copy_from(&pqq);
    ata.fixed_view_mut::<3, 3>(0, 6).copy_from(&pqx);
    ata.fixed_view_mut::<3, 3>(6, 0).copy_from(&pqx);
    ata.fixed_view_mut::<3, 3>(3, 6).copy_from(&pqy);
    ata.fixed_view_mut::<3, 3>(6, 3).copy_from(&pqy);
    ata
}

fn dlt_from_normal(ata: Matrix9) -> Option<Matrix3<f64>> {
    let (values, vectors) = sorted_eigen9(ata)?;
    // A second null direction means the points do not fix H (three or more collinear, or repeated).
    if values[1] <= 1e-24 * values[8].max(1e-300) {
        return None;
    }
    Some(matrix_from_rows9(vectors.column(0).as_slice()))
}

/// The normalised direct linear transform for `x2 ~ H x1` (Hartley & Zisserman, Algorithm 4.2).
///
/// Each match gives two rows of `A h = 0` (from `x2 × H x1 = 0`); `h` is the right null vector of `A` (least
/// squares for `n > 4`), computed after Hartley normalisation of both point sets and denormalised as
/// `H = T2⁻¹ Ĥ T1`. Preconditions: `n ≥ 4` matches, no three of a minimal sample collinear in either image.
/// Writes one candidate or none.
pub fn homography_4pt(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Homography>) {
    if x1.len() != x2.len() || x1.len() < 4 {
        return;
    }
    if x1.len() == 4 && (has_collinear_triple(x1) || has_collinear_triple(x2)) {
        return;
    }
    let Some(((t1, t2), pairs)) = normalized_matches(x1, x2) else {
        return;
    };
    if let Some(h) = dlt_from_normal(dlt_normal_matrix(pairs))
        .and_then(|h| Some(t2.try_inverse()? * h * t1))
        .and_then(Homography::new)
    {
        models.push(h);
    }
}

/// Collinearity tolerance on the doubled triangle area over the squared longest side.
const COLLINEAR_TOL: f64 = 1e-6;

fn has_collinear_triple(p: &[Vector2<f64>]) -> bool {
    const TRIPLES: [[usize; 3]; 4] = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]];
    TRIPLES
        .iter()
        .any(|t| collinear2(&p[t[0]], &p[t[1]], &p[t[2]], COLLINEAR_TOL))
}

/// RANSAC estimator of H from pixel matches; residual: squared symmetric transfer error in px². The local
/// optimisation re-fits by the DLT on the inliers; the final model is refined by [`refine_homography`] on the
/// matches within twice the threshold.
#[derive(Clone, Debug)]
pub struct HomographyEstimator<'a> {
    x1: &'a [Vector2<f64>],
    x2: &'a [Vector2<f64>],
    x1n: Vec<Vector2<f64>>,
    x2n: Vec<Vector2<f64>>,
    t1: Matrix3<f64>,
    t2: Matrix3<f64>,
    t2_inv: Matrix3<f64>,
}

impl<'a> HomographyEstimator<'a> {
    pub fn new(x1: &'a [Vector2<f64>], x2: &'a [Vector2<f64>]) -> Self {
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
            t2_inv: t2.try_inverse().unwrap_or_else(Matrix3::identity),
        }
    }

    fn refine_with(&self, inliers: &[usize], model: &Homography, loss: Loss) -> Option<Homography> {
        if inliers.len() < 5 {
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

    fn fit(&self, indices: &[usize]) -> Option<Homography> {
        let pairs = indices.iter().map(|&i| (self.x1n[i], self.x2n[i]));
        let h = dlt_from_normal(dlt_normal_matrix(pairs))?;
        Homography::new(self.t2_inv * h * self.t1)
    }
}

impl Estimator for HomographyEstimator<'_> {
    type Model = Homography;

    fn sample_size(&self) -> usize {
        4
    }

    fn num_data(&self) -> usize {
        self.x1.len()
    }

    fn solve_minimal(&self, sample: &[usize], models: &mut Vec<Homography>) {
        let p1 = [sample[0], sample[1], sample[2], sample[3]].map(|i| self.x1n[i]);
        let p2 = [sample[0], sample[1], sample[2], sample[3]].map(|i| self.x2n[i]);
        if has_collinear_triple(&p1) || has_collinear_triple(&p2) {
            return;
        }
        // Eight rows of `A h = 0`, one null vector: Gauss-Jordan elimination instead of the
        // eigen-decomposition of `AᵀA` that the over-determined fit needs.
        let mut a = [[0.0; 9]; 8];
        for (k, (p, q)) in p1.iter().zip(&p2).enumerate() {
            a[2 * k] = [p.x, p.y, 1.0, 0.0, 0.0, 0.0, -q.x * p.x, -q.x * p.y, -q.x];
            a[2 * k + 1] = [0.0, 0.0, 0.0, p.x, p.y, 1.0, -q.y * p.x, -q.y * p.y, -q.y];
        }
        let mut null = [[0.0; 9]; 1];
        if !null_space9(&mut a, &mut null, 1e-10) {
            return;
        }
        if let Some(h) = Homography::new(self.t2_inv * matrix_from_rows9(&null[0]) * self.t1) {
            models.push(h);
        }
    }

    #[inline]
    fn residual_sq(&self, model: &Homography, index: usize) -> f64 {
        symmetric_transfer_error_sq(model, &self.x1[index], &self.x2[index])
    }

    fn fit_nonminimal(&self, inliers: &[usize], _model: &Homography) -> Option<Homography> {
        self.fit(inliers)
    }

    /// Least squares, also for the final model: a wrong match falls within the threshold of a homography
    /// only by chance in two dimensions (about `π t² / (w h)`, 4·10⁻⁵ at 2 px in 640 × 480), against one
    /// dimension for an epipolar line, so the inliers hold almost no outliers for a robust loss to discount,
    /// and least squares is the maximum-likelihood fit of Gaussian noise.
    fn refine(&self, inliers: &[usize], model: &Homography) -> Option<Homography> {
        self.refine_with(inliers, model, Loss::Trivial)
    }

    /// The final least-squares refinement fits the matches within twice the threshold: a model's inliers
    /// are the matches it already fits, so a set cut at the threshold of an imperfect model pulls the fit
    /// back towards that model, and it drops the true matches whose noise, magnified where the homography
    /// stretches the image, carries them past the threshold (a tenth of them in the benchmark's planar
    /// scenes). The wider set holds still few outliers (about `4π t² / (w h)` each, 1.6·10⁻⁴ at 2 px). On the
    /// 50 problems per level of `bench/geometry` (`COUNT=50`) it lowered the median transfer error of the
    /// true points by 4, 21 and 22 % at 0, 30 and 60 % outliers (0.1014 -> 0.0806 px at 30 %); 1.5 gave
    /// a little less, 2.5 and 3 the same as 2.
    fn final_fit_factor(&self) -> f64 {
        2.0
    }
}

/// Non-linear refinement of a homography: Levenberg-Marquardt on the symmetric transfer errors (pixels) of
/// the matches `indices`, least squares, at most `max_iterations` iterations; see
/// [`refine_homography_with`].
pub fn refine_homography(
    model: &Homography,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    max_iterations: usize,
) -> Option<Homography> {
    let options = RefineOptions {
        max_iterations,
        loss: Loss::Trivial,
    };
    refine_homography_with(model, x1, x2, indices, &options)
}

/// Non-linear refinement of a homography: Levenberg-Marquardt on the symmetric transfer errors (pixels) of
/// the matches `indices` (the residuals of [`symmetric_transfer_error_sq`], four per match, the loss of
/// `options` on their squared sum), with the 8 free entries of the Hartley-normalised `Ĥ` as parameters (its
/// largest entry held fixed, which removes the scale) and analytic Jacobians. Returns the refined
/// homography, or `None` for fewer than five matches or a singular start.
pub fn refine_homography_with(
    model: &Homography,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    options: &RefineOptions,
) -> Option<Homography> {
    if indices.len() < 5 || indices.iter().any(|&i| i >= x1.len().min(x2.len())) {
        return None;
    }
    let t1 = hartley_normalization(indices.iter().map(|&i| &x1[i]))?;
    let t2 = hartley_normalization(indices.iter().map(|&i| &x2[i]))?;
    let data = NormalizedData {
        x1: &NormalizedPoints::Map(x1, t1),
        x2: &NormalizedPoints::Map(x2, t2),
        indices,
    };
    refine_normalized(model, &data, &t1, &t2, options)
}

struct HomographyProblem<'a> {
    data: &'a NormalizedData<'a>,
    /// `1 / (s √2)` of each image's normalisation: a normalised error times this is the pixel error, scaled
    /// so that the cost is the mean of the two directions.
    k1: f64,
    k2: f64,
    /// The row-major indices of the eight free entries.
    free: [usize; 8],
    loss: Loss,
}

impl Problem<8> for HomographyProblem<'_> {
    type Model = Matrix3<f64>;

    fn linearize(&self, h: &Matrix3<f64>) -> Option<(SMatrix<f64, 8, 8>, SVector<f64, 8>, f64)> {
        let hi = h.try_inverse()?;
        let mut normal = Normal9::new(self.loss);
        let valid = normal.add_all(self.data.indices, |i| {
            let (p1, p2) = (self.data.x1.get(i), self.data.x2.get(i));
            let a = [p1.x, p1.y, 1.0];
            // Forward: q = Ĥ x1, r = (q₀/q₂ - x2) k2; ∂r₀/∂Ĥ₀ⱼ = k2 x1ⱼ/q₂, ∂r₀/∂Ĥ₂ⱼ = -k2 q₀ x1ⱼ/q₂².
            let q = h * Vector3::new(p1.x, p1.y, 1.0);
            // Backward: q' = Ĥ⁻¹ x2, ∂q'/∂Ĥᵢⱼ = -Ĥ⁻¹₍:,ᵢ₎ q'ⱼ.
            let qb = hi * Vector3::new(p2.x, p2.y, 1.0);
            if !(gt(q.z.abs(), 1e-300) && gt(qb.z.abs(), 1e-300)) {
                return None;
            }
            let (pf, pb) = (q.xy() / q.z, qb.xy() / qb.z);
            let r = [
                (pf.x - p2.x) * self.k2,
                (pf.y - p2.y) * self.k2,
                (pb.x - p1.x) * self.k1,
                (pb.y - p1.y) * self.k1,
            ];
            let mut g = [[0.0; 9]; 4];
            let sf = self.k2 / q.z;
            let sb = -self.k1 / qb.z;
            for j in 0..3 {
                g[0][j] = sf * a[j];
                g[0][6 + j] = -sf * pf.x * a[j];
                g[1][3 + j] = sf * a[j];
                g[1][6 + j] = -sf * pf.y * a[j];
            }
            let qbv = [qb.x, qb.y, qb.z];
            for ii in 0..3 {
                let cx = sb * (hi[(0, ii)] - pb.x * hi[(2, ii)]);
                let cy = sb * (hi[(1, ii)] - pb.y * hi[(2, ii)]);
                for j in 0..3 {
                    g[2][3 * ii + j] = cx * qbv[j];
                    g[3][3 * ii + j] = cy * qbv[j];
                }
            }
            Some((g, r))
        });
        if !valid {
            return None;
        }
        let mut sel = SMatrix::<f64, 9, 8>::zeros();
        for (k, &i) in self.free.iter().enumerate() {
            sel[(i, k)] = 1.0;
        }
        let (jtj, jtr) = normal.project(&sel);
        Some((jtj, jtr, normal.cost()))
    }

    fn retract(&self, h: &Matrix3<f64>, p: &SVector<f64, 8>) -> Matrix3<f64> {
        let mut out = *h;
        for (k, &i) in self.free.iter().enumerate() {
            out[(i / 3, i % 3)] += p[k];
        }
        out
    }
}

/// The refinement of [`refine_homography_with`] on normalised data (`T1`, `T2` the normalisations).
fn refine_normalized(
    model: &Homography,
    data: &NormalizedData<'_>,
    t1: &Matrix3<f64>,
    t2: &Matrix3<f64>,
    options: &RefineOptions,
) -> Option<Homography> {
    let (t1_inv, t2_inv) = (t1.try_inverse()?, t2.try_inverse()?);
    let h0 = unit_frobenius(t2 * model.h * t1_inv)?;
    let fixed = (0..9)
        .max_by(|&a, &b| {
            h0[(a / 3, a % 3)]
                .abs()
                .total_cmp(&h0[(b / 3, b % 3)].abs())
        })
        .unwrap_or(8);
    let mut free = [0usize; 8];
    for (k, i) in (0..9).filter(|&i| i != fixed).enumerate() {
        free[k] = i;
    }
    let half = std::f64::consts::FRAC_1_SQRT_2;
    let problem = HomographyProblem {
        data,
        k1: half / t1[(0, 0)],
        k2: half / t2[(0, 0)],
        free,
        loss: options.loss,
    };
    let (h, _) = minimize(&problem, h0, options.max_iterations)?;
    Homography::new(t2_inv * h * t1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_problem_gradient_matches_central_differences() {
        let h = Matrix3::new(1.1, 0.05, 0.2, -0.03, 0.95, -0.1, 0.04, -0.02, 1.0);
        let (_, _, x1, _) = crate::lm::test_matches(30, 0.0);
        let (_, _, noise, _) = crate::lm::test_matches(30, 0.0);
        let x2: Vec<Vector2<f64>> = x1
            .iter()
            .zip(&noise)
            .map(|(p, n)| {
                let q = h * Vector3::new(p.x, p.y, 1.0);
                Vector2::new(q.x / q.z, q.y / q.z) + n * 0.01
            })
            .collect();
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
        let h_hat = t2 * h * t1.try_inverse().unwrap();
        let half = std::f64::consts::FRAC_1_SQRT_2;
        for loss in [Loss::Trivial, Loss::Cauchy { scale_px: 0.01 }] {
            let problem = HomographyProblem {
                data: &data,
                k1: half / t1[(0, 0)],
                k2: half / t2[(0, 0)],
                free: [0, 1, 2, 3, 4, 5, 6, 7],
                loss,
            };
            crate::lm::check_gradient(&problem, &h_hat, 1e-6);
        }
    }
}
