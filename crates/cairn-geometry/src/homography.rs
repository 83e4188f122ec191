//! The homography between two images: the normalised 4-point DLT, the symmetric transfer error, and its
//! RANSAC estimator.
//!
//! Convention: `x2 ~ H x1` (homogeneous pixels).

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::linalg::{
    Matrix9, Vector9, apply_similarity, collinear2, hartley_normalization, matrix_from_rows9,
    normalized_matches, sorted_eigen9, unit_frobenius,
};
use crate::ransac::Estimator;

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
    let mut ata = Matrix9::zeros();
    for (p, q) in pairs {
        let r1 = Vector9::from([p.x, p.y, 1.0, 0.0, 0.0, 0.0, -q.x * p.x, -q.x * p.y, -q.x]);
        let r2 = Vector9::from([0.0, 0.0, 0.0, p.x, p.y, 1.0, -q.y * p.x, -q.y * p.y, -q.y]);
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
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
/// optimisation re-fits by the DLT on the inliers; the final model is refined by [`refine_homography`].
#[derive(Clone, Debug)]
pub struct HomographyEstimator<'a> {
    x1: &'a [Vector2<f64>],
    x2: &'a [Vector2<f64>],
    x1n: Vec<Vector2<f64>>,
    x2n: Vec<Vector2<f64>>,
    t1: Matrix3<f64>,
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
            t2_inv: t2.try_inverse().unwrap_or_else(Matrix3::identity),
        }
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
        if let Some(h) = self.fit(sample) {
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

    fn refine(&self, inliers: &[usize], model: &Homography) -> Option<Homography> {
        refine_homography(model, self.x1, self.x2, inliers, 20)
    }
}

/// Non-linear refinement of a homography: Levenberg-Marquardt on the symmetric transfer errors (pixels) of
/// the matches `indices` (the residuals of [`symmetric_transfer_error_sq`], four per match), with the 8
/// free entries of the Hartley-normalised `Ĥ` as parameters (its largest entry held fixed, which removes the
/// scale). Returns the refined homography, or `None` for fewer than five matches or a singular start.
pub fn refine_homography(
    model: &Homography,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    indices: &[usize],
    max_iterations: usize,
) -> Option<Homography> {
    if indices.len() < 5 || indices.iter().any(|&i| i >= x1.len().min(x2.len())) {
        return None;
    }
    let t1 = hartley_normalization(indices.iter().map(|&i| &x1[i]))?;
    let t2 = hartley_normalization(indices.iter().map(|&i| &x2[i]))?;
    let (t1_inv, t2_inv) = (t1.try_inverse()?, t2.try_inverse()?);
    let h0 = unit_frobenius(t2 * model.h * t1_inv)?;
    // Column-major linear index of the largest entry (nalgebra's storage order, as `h[i]` below).
    let fixed = (0..9)
        .max_by(|&a, &b| h0[a].abs().total_cmp(&h0[b].abs()))
        .unwrap_or(8);
    let free: [usize; 8] = {
        let mut f = [0usize; 8];
        let mut k = 0;
        for i in 0..9 {
            if i != fixed {
                f[k] = i;
                k += 1;
            }
        }
        f
    };
    let model_of = |p: &nalgebra::SVector<f64, 8>| {
        let mut h = h0;
        for (k, &i) in free.iter().enumerate() {
            h[i] += p[k];
        }
        t2_inv * h * t1
    };
    let half = std::f64::consts::FRAC_1_SQRT_2;
    let (p, _) = crate::lm::levenberg_marquardt(
        nalgebra::SVector::<f64, 8>::zeros(),
        4 * indices.len(),
        max_iterations,
        |p, out| {
            let h = model_of(p);
            let Some(h_inv) = h.try_inverse() else {
                return false;
            };
            for (o, &i) in out.chunks_exact_mut(4).zip(indices) {
                let (Some(a), Some(b)) = (transfer(&h, &x1[i]), transfer(&h_inv, &x2[i])) else {
                    return false;
                };
                // Scaled by 1/√2 so that the cost is the mean of the two directions, as the residual.
                o[0] = (a.x - x2[i].x) * half;
                o[1] = (a.y - x2[i].y) * half;
                o[2] = (b.x - x1[i].x) * half;
                o[3] = (b.y - x1[i].y) * half;
            }
            out.iter().all(|v| v.is_finite())
        },
    )?;
    Homography::new(model_of(&p))
}
