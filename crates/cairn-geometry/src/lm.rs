//! A small dense Levenberg-Marquardt for the non-linear refinements of F, E and H: a handful of local
//! parameters (`N ≤ 8`) on a manifold, hundreds of residuals, analytic Jacobians, robust losses by
//! iteratively reweighted least squares, and no allocation.
//!
//! The three models are 3×3 matrices, so every residual's gradient is taken with respect to the nine
//! entries of the matrix (row-major) and accumulated into 9×9 normal equations ([`Normal9`]); one product
//! `Gᵀ A G` with `G = ∂M/∂p` (9×N, at the current model) then gives the normal equations of the local
//! parameters. This is exactly `Σ Jᵢᵀ wᵢ Jᵢ` with `Jᵢ = gᵢᵀ G`, at 45 instead of N·9 + N(N+1)/2 multiply-adds
//! per residual.

use nalgebra::{SMatrix, SVector};

use crate::absolute::Loss;
use crate::linalg::{Matrix9, Vector9};

/// Options of the non-linear refinements of F, E and H ([`crate::refine_fundamental_with`],
/// [`crate::refine_essential_with`], [`crate::refine_homography_with`]). Defaults: 20 iterations, trivial
/// loss (least squares).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineOptions {
    /// The most Levenberg-Marquardt iterations (each one linearisation and one or more damped solves).
    pub max_iterations: usize,
    /// The robust loss of each datum's squared error in px² (a match's Sampson or symmetric transfer error).
    pub loss: Loss,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            max_iterations: 20,
            loss: Loss::Trivial,
        }
    }
}

/// Normal equations in the nine entries of a 3×3 model (row-major index `3 i + j`), with the robust cost.
#[derive(Clone, Debug)]
pub(crate) struct Normal9 {
    /// The upper triangle of `Σ w g gᵀ` (the entries below the diagonal stay zero).
    a: [[f64; 9]; 9],
    /// `Σ w g r`.
    b: [f64; 9],
    cost: RobustCost,
}

impl Normal9 {
    pub(crate) fn new(loss: Loss) -> Self {
        Self {
            a: [[0.0; 9]; 9],
            b: [0.0; 9],
            cost: RobustCost::new(loss),
        }
    }

    /// Adds the data `indices`, datum `i` giving `K` residuals (px) with their gradients `g[k] = ∂r[k]/∂M`
    /// (`None`: invalid), under the loss of the residuals' squared norm; returns false for an invalid or
    /// non-finite datum.
    ///
    /// In chunks of eight: first the residuals, gradients and weights of the chunk (each datum a chain of
    /// square roots and divisions, independent across data), then their rank-one updates. Interleaved per
    /// datum, the long update of one datum would keep the processor from overlapping the next one's chain.
    #[inline]
    pub(crate) fn add_all<const K: usize>(
        &mut self,
        indices: &[usize],
        datum: impl Fn(usize) -> Option<([[f64; 9]; K], [f64; K])>,
    ) -> bool {
        const CHUNK: usize = 8;
        let mut buf = [([[0.0; 9]; K], [0.0; K], 0.0, 0.0); CHUNK];
        for chunk in indices.chunks(CHUNK) {
            for (slot, &i) in buf.iter_mut().zip(chunk) {
                let Some((g, r)) = datum(i) else {
                    return false;
                };
                let r2: f64 = r.iter().map(|v| v * v).sum();
                if !r2.is_finite() {
                    return false;
                }
                let w = self.cost.add(r2);
                // One residual per datum (F, E): the curvature of the loss along the residual,
                // `ρ' + 2 ρ'' r²` (Triggs et al. 2000, "Bundle adjustment — a modern synthesis", §4.3), in
                // the Hessian instead of the IRLS weight `ρ'` alone: a Newton step for the loss, which
                // converges in fewer iterations. Kept at least a tenth of `ρ'` where the loss is concave
                // (beyond its scale). The gradient, and so the optimum, is unchanged.
                let wh = if K == 1 {
                    (w + self.cost.second_derivative(r2) * 2.0 * r2).max(0.1 * w)
                } else {
                    w
                };
                *slot = (g, r, w, wh);
            }
            for (g, r, w, wh) in &buf[..chunk.len()] {
                self.accumulate(g, r, *w, *wh);
            }
        }
        true
    }

    /// The rank-one updates of one datum: Hessian weight `wh`, gradient weight `w`.
    #[inline]
    fn accumulate<const K: usize>(&mut self, g: &[[f64; 9]; K], r: &[f64; K], w: f64, wh: f64) {
        for (gk, rk) in g.iter().zip(r) {
            let wr = w * rk;
            for (row, a_row) in self.a.iter_mut().enumerate() {
                let wg = wh * gk[row];
                self.b[row] += gk[row] * wr;
                for col in row..9 {
                    a_row[col] += wg * gk[col];
                }
            }
        }
    }

    /// The robust cost of the data added so far.
    pub(crate) fn cost(&self) -> f64 {
        self.cost.total()
    }

    /// `(Gᵀ A G, Gᵀ b)` for `G = ∂M/∂p` (rows: the nine entries, row-major).
    pub(crate) fn project<const N: usize>(
        &self,
        g: &SMatrix<f64, 9, N>,
    ) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
        let a = Matrix9::from_fn(|r, c| self.a[r.min(c)][r.max(c)]);
        let b = Vector9::from(self.b);
        (g.transpose() * (a * g), g.transpose() * b)
    }
}

/// The sum of a robust loss over squared residuals, and the IRLS weight of each. For the Cauchy loss the
/// logarithms are summed as the logarithm of a running product (flushed long before it could overflow), so
/// that a datum costs one multiplication instead of one `ln_1p`.
#[derive(Clone, Debug)]
struct RobustCost {
    loss: Loss,
    sum: f64,
    product: f64,
}

impl RobustCost {
    fn new(loss: Loss) -> Self {
        Self {
            loss,
            sum: 0.0,
            product: 1.0,
        }
    }

    /// Adds a squared residual (finite, px²); returns its weight `ρ'(r²)`.
    #[inline]
    fn add(&mut self, r2: f64) -> f64 {
        match self.loss {
            Loss::Cauchy { scale_px } => {
                let factor = 1.0 + r2 / (scale_px * scale_px);
                self.product *= factor;
                if self.product > 1e150 {
                    self.sum += self.product.ln();
                    self.product = 1.0;
                }
                1.0 / factor
            }
            loss => {
                self.sum += loss.rho(r2);
                loss.weight(r2)
            }
        }
    }

    /// `ρ''(r²)` (zero for least squares).
    #[inline]
    fn second_derivative(&self, r2: f64) -> f64 {
        match self.loss {
            Loss::Trivial => 0.0,
            Loss::Huber { scale_px } => {
                if r2 <= scale_px * scale_px {
                    0.0
                } else {
                    -0.5 * scale_px / (r2 * r2.sqrt())
                }
            }
            Loss::Cauchy { scale_px } => {
                let c2 = scale_px * scale_px;
                let d = 1.0 + r2 / c2;
                -1.0 / (c2 * d * d)
            }
        }
    }

    fn total(&self) -> f64 {
        match self.loss {
            Loss::Cauchy { scale_px } => scale_px * scale_px * (self.sum + self.product.ln()),
            _ => self.sum,
        }
    }
}

/// A least-squares problem on a manifold, linearised at the current model.
pub(crate) trait Problem<const N: usize> {
    type Model: Clone;
    /// The normal equations `(JᵀWJ, JᵀWr)` of the local parameters at `model` and the robust cost there;
    /// `None` when the model is invalid (a singular homography, a non-finite residual).
    fn linearize(&self, model: &Self::Model) -> Option<(SMatrix<f64, N, N>, SVector<f64, N>, f64)>;
    /// The model moved by the local update `step`.
    fn retract(&self, model: &Self::Model, step: &SVector<f64, N>) -> Self::Model;
}

/// Minimises the problem's robust cost from `m0` by Levenberg-Marquardt (Marquardt 1963) with the damping
/// relative to the diagonal of `JᵀWJ`. Each candidate step is linearised at once (one pass over the data per
/// accepted step; a rejected step costs one pass too). Stops when the relative decrease of the cost falls
/// below 1e-6, when no damping gives a decrease, or after `max_iterations`. Returns the best model and its
/// cost, `None` when even `m0` is invalid.
pub(crate) fn minimize<P: Problem<N>, const N: usize>(
    problem: &P,
    m0: P::Model,
    max_iterations: usize,
) -> Option<(P::Model, f64)> {
    let (mut jtj, mut jtr, mut cost) = problem.linearize(&m0)?;
    if !cost.is_finite() {
        return None;
    }
    let mut model = m0;
    let mut mu = 1e-4;
    for _ in 0..max_iterations {
        let mut improved = false;
        while mu < 1e10 {
            let mut damped = jtj;
            for a in 0..N {
                damped[(a, a)] += mu * jtj[(a, a)].max(1e-12);
            }
            let Some(chol) = damped.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let step = chol.solve(&(-jtr));
            if !step.iter().all(|v| v.is_finite()) {
                mu *= 10.0;
                continue;
            }
            // The decrease the linear model predicts (the cost is `Σ ρ`, its gradient `2 JᵀWr`). A step
            // predicted below the tolerance is the last one: taken when it lowers the cost, and the fit has
            // converged either way (no more damped retries, each of which would cost a pass).
            let predicted = -(2.0 * step.dot(&jtr) + (jtj * step).dot(&step));
            let last = predicted < 1e-6 * cost;
            let candidate = problem.retract(&model, &step);
            if let Some((j, r, c)) = problem.linearize(&candidate)
                && c < cost
            {
                let relative_gain = (cost - c) / cost.max(1e-300);
                model = candidate;
                (jtj, jtr, cost) = (j, r, c);
                mu = (mu * 0.1).max(1e-12);
                improved = true;
                // A relative gain of 1e-6 is far below the noise (on hundreds of data it moves the
                // model by a few hundredths of its standard error): the fit has converged.
                if last || relative_gain < 1e-6 {
                    return Some((model, cost));
                }
                break;
            }
            if last {
                return Some((model, cost));
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Some((model, cost))
}

/// The row-major gradient of the Sampson residual `r = e / √d` with respect to the nine entries of `M`,
/// for `e = x2ᵀ M x1`, `d = a2 ((M x1)₀² + (M x1)₁²) + a1 ((Mᵀ x2)₀² + (Mᵀ x2)₁²)` (homogeneous `x1`, `x2`;
/// `a1`, `a2` the squared scales that turn normalised coordinates back into pixels). Returns `(r, g)`, or
/// `None` when `d` vanishes.
#[inline]
pub(crate) fn sampson_gradient(
    m: &nalgebra::Matrix3<f64>,
    x1: &nalgebra::Vector2<f64>,
    x2: &nalgebra::Vector2<f64>,
    a1: f64,
    a2: f64,
) -> Option<(f64, [f64; 9])> {
    let p1 = [x1.x, x1.y, 1.0];
    let p2 = [x2.x, x2.y, 1.0];
    let u = m * nalgebra::Vector3::new(x1.x, x1.y, 1.0);
    let v = m.transpose() * nalgebra::Vector3::new(x2.x, x2.y, 1.0);
    let e = x2.x * u.x + x2.y * u.y + u.z;
    let d = a2 * (u.x * u.x + u.y * u.y) + a1 * (v.x * v.x + v.y * v.y);
    if !crate::linalg::gt(d, 1e-300) {
        return None;
    }
    let inv_sqrt_d = 1.0 / d.sqrt();
    let r = e * inv_sqrt_d;
    let c = e / d;
    // ∂r/∂M_ij = (x2_i x1_j - c (a2 u_i [i<2] x1_j + a1 v_j [j<2] x2_i)) / √d.
    let cu = [c * a2 * u.x, c * a2 * u.y, 0.0];
    let cv = [c * a1 * v.x, c * a1 * v.y, 0.0];
    let mut g = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            g[3 * i + j] = (p2[i] * p1[j] - cu[i] * p1[j] - cv[j] * p2[i]) * inv_sqrt_d;
        }
    }
    Some((r, g))
}

/// `G` columns from 3×3 matrices: column `k` is `dm[k]` flattened row-major.
pub(crate) fn jacobian_columns<const N: usize>(
    dm: &[nalgebra::Matrix3<f64>; N],
) -> SMatrix<f64, 9, N> {
    let mut g = SMatrix::<f64, 9, N>::zeros();
    for (k, d) in dm.iter().enumerate() {
        for i in 0..3 {
            for j in 0..3 {
                g[(3 * i + j, k)] = d[(i, j)];
            }
        }
    }
    g
}

/// Checks a problem's normal equations against central differences of its cost along the retraction:
/// `∂cost/∂p = 2 JᵀWr` (for a robust loss as for least squares, `ρ'` being the IRLS weight), and that the
/// cost it reports is the one it linearises around. Test support for the three problems.
#[cfg(test)]
pub(crate) fn check_gradient<P: Problem<N>, const N: usize>(problem: &P, model: &P::Model, h: f64) {
    let (_, jtr, cost) = problem.linearize(model).expect("valid model");
    assert!(cost.is_finite() && cost > 0.0);
    for k in 0..N {
        let mut step = SVector::<f64, N>::zeros();
        step[k] = h;
        let plus = problem.linearize(&problem.retract(model, &step)).unwrap().2;
        step[k] = -h;
        let minus = problem.linearize(&problem.retract(model, &step)).unwrap().2;
        let numeric = (plus - minus) / (2.0 * h);
        let analytic = 2.0 * jtr[k];
        let tol = 1e-5 * (1.0 + analytic.abs().max(numeric.abs()));
        assert!(
            (numeric - analytic).abs() < tol,
            "parameter {k}: numeric {numeric} vs analytic {analytic}"
        );
    }
}

/// Deterministic test matches: `n` points in front of two cameras (`cam2 = R cam1 + t`, a small rotation
/// about an oblique axis), normalised coordinates with a pseudo-random perturbation of `noise`.
/// A test scene: the relative pose `(R, t)` and the matches `x1`, `x2`.
#[cfg(test)]
pub(crate) type TestMatches = (
    nalgebra::Matrix3<f64>,
    nalgebra::Vector3<f64>,
    Vec<nalgebra::Vector2<f64>>,
    Vec<nalgebra::Vector2<f64>>,
);

#[cfg(test)]
pub(crate) fn test_matches(n: usize, noise: f64) -> TestMatches {
    use nalgebra::{Rotation3, Vector2, Vector3};
    let r = Rotation3::new(Vector3::new(0.05, -0.2, 0.03)).into_inner();
    let t = Vector3::new(0.8, 0.1, -0.2);
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let (mut x1, mut x2) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let p = Vector3::new(next() * 2.0, next() * 1.5, 5.0 + next() * 2.0);
        let q = r * p + t;
        x1.push(Vector2::new(
            p.x / p.z + noise * next(),
            p.y / p.z + noise * next(),
        ));
        x2.push(Vector2::new(
            q.x / q.z + noise * next(),
            q.y / q.z + noise * next(),
        ));
    }
    (r, t, x1, x2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector2};

    #[test]
    fn sampson_gradient_matches_central_differences() {
        let m = Matrix3::new(0.1, -0.4, 0.3, 0.7, 0.2, -0.5, -0.3, 0.6, 0.05);
        let x1 = Vector2::new(0.3, -0.7);
        let x2 = Vector2::new(-0.2, 0.4);
        let (a1, a2) = (2.5, 0.7);
        let (_, g) = sampson_gradient(&m, &x1, &x2, a1, a2).unwrap();
        let h = 1e-6;
        for k in 0..9 {
            let mut mp = m;
            let mut mm = m;
            mp[(k / 3, k % 3)] += h;
            mm[(k / 3, k % 3)] -= h;
            let rp = sampson_gradient(&mp, &x1, &x2, a1, a2).unwrap().0;
            let rm = sampson_gradient(&mm, &x1, &x2, a1, a2).unwrap().0;
            let numeric = (rp - rm) / (2.0 * h);
            assert!(
                (numeric - g[k]).abs() < 1e-7,
                "entry {k}: {numeric} vs {}",
                g[k]
            );
        }
    }
}
