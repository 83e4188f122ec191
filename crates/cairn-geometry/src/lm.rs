//! A small dense Levenberg-Marquardt for the non-linear refinements of F, E and H: a handful of local
//! parameters (`N ≤ 8`) on a manifold, hundreds of residuals, analytic Jacobians, robust losses by
//! iteratively reweighted least squares, and no allocation.
//!
//! The three models are 3×3 matrices, so every residual's gradient is taken with respect to the nine
//! entries of the matrix (row-major) and accumulated into 9×9 normal equations ([`Normal9`]); one product
//! `Gᵀ A G` with `G = ∂M/∂p` (9×N, at the current model) then gives the normal equations of the local
//! parameters. This is exactly `Σ Jᵢᵀ wᵢ Jᵢ` with `Jᵢ = gᵢᵀ G`, at 45 instead of N·9 + N(N+1)/2 multiply-adds
//! per residual.

use nalgebra::{Matrix3, SMatrix, SVector, Vector2};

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

    /// Adds the Sampson residuals `scale · e / √d` of the data `indices` under the model `m` (see
    /// [`sampson_gradient`] for `e`, `d`, `a1`, `a2`; `points(i)` gives datum `i`'s two points), with their
    /// gradients, under the loss; returns false for an invalid or non-finite datum. The same sums as
    /// [`Normal9::add_all`] with [`sampson_gradient`], computed [`LANES`] data at a time in
    /// structure-of-arrays form (each quantity an array over the lanes), so that the arithmetic runs on
    /// vector registers; the rank-one updates go to per-lane accumulators, summed over the lanes once at
    /// the end. Compiled three times, for AVX-512 (one register per quantity), for AVX2 and for the
    /// baseline, the processor's features choosing at run time: on the benchmark's F at 0 % outliers
    /// (600 matches, five linearisations) the AVX-512 build made the whole RANSAC call about a third
    /// faster than one datum at a time.
    pub(crate) fn add_sampson(
        &mut self,
        m: &Matrix3<f64>,
        indices: &[usize],
        (a1, a2, scale): (f64, f64, f64),
        points: impl Fn(usize) -> (Vector2<f64>, Vector2<f64>),
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the processor supports AVX-512F, AVX2 and FMA (checked just above).
            return unsafe { self.add_sampson_avx512(m, indices, (a1, a2, scale), points) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the processor supports AVX2 and FMA (checked just above).
            return unsafe { self.add_sampson_avx2(m, indices, (a1, a2, scale), points) };
        }
        self.add_sampson_lanes(m, indices, (a1, a2, scale), points)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    fn add_sampson_avx512(
        &mut self,
        m: &Matrix3<f64>,
        indices: &[usize],
        params: (f64, f64, f64),
        points: impl Fn(usize) -> (Vector2<f64>, Vector2<f64>),
    ) -> bool {
        self.add_sampson_lanes(m, indices, params, points)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn add_sampson_avx2(
        &mut self,
        m: &Matrix3<f64>,
        indices: &[usize],
        params: (f64, f64, f64),
        points: impl Fn(usize) -> (Vector2<f64>, Vector2<f64>),
    ) -> bool {
        self.add_sampson_lanes(m, indices, params, points)
    }

    // Indexed loops over parallel lane arrays: the form that the compiler turns into vector instructions.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn add_sampson_lanes(
        &mut self,
        m: &Matrix3<f64>,
        indices: &[usize],
        (a1, a2, scale): (f64, f64, f64),
        points: impl Fn(usize) -> (Vector2<f64>, Vector2<f64>),
    ) -> bool {
        type L = [f64; LANES];
        let f: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        // Per-lane accumulators of the upper triangle (pair `p` of `PAIRS`), of `Σ w g r`, and of the cost.
        let mut acc_a = [[0.0; LANES]; 45];
        let mut acc_b = [[0.0; LANES]; 9];
        let mut lanes_cost = LaneCost::new(self.cost.loss);
        for chunk in indices.chunks(LANES) {
            let (mut x1x, mut x1y, mut x2x, mut x2y) =
                ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
            // A short last chunk repeats its first datum in the unused lanes, with zero weight.
            let mut used = [0.0; LANES];
            for k in 0..LANES {
                let (p1, p2) = points(chunk[if k < chunk.len() { k } else { 0 }]);
                (x1x[k], x1y[k], x2x[k], x2y[k]) = (p1.x, p1.y, p2.x, p2.y);
                used[k] = if k < chunk.len() { 1.0 } else { 0.0 };
            }
            let lane = |g: &dyn Fn(usize) -> f64| -> L { std::array::from_fn(g) };
            let ux = lane(&|k| f[0][0] * x1x[k] + f[0][1] * x1y[k] + f[0][2]);
            let uy = lane(&|k| f[1][0] * x1x[k] + f[1][1] * x1y[k] + f[1][2]);
            let uz = lane(&|k| f[2][0] * x1x[k] + f[2][1] * x1y[k] + f[2][2]);
            let vx = lane(&|k| f[0][0] * x2x[k] + f[1][0] * x2y[k] + f[2][0]);
            let vy = lane(&|k| f[0][1] * x2x[k] + f[1][1] * x2y[k] + f[2][1]);
            let mut ok = true;
            let mut r = [0.0; LANES];
            let mut g = [[0.0; LANES]; 9];
            let mut r2 = [0.0; LANES];
            for k in 0..LANES {
                let e = x2x[k] * ux[k] + x2y[k] * uy[k] + uz[k];
                let d = a2 * (ux[k] * ux[k] + uy[k] * uy[k]) + a1 * (vx[k] * vx[k] + vy[k] * vy[k]);
                ok &= d > 1e-300;
                let inv = scale / d.sqrt();
                r[k] = e * inv;
                r2[k] = r[k] * r[k];
                let c = e / d;
                // ∂r/∂M_ij = (q_i x1_j - cv_j x2_i) / √d with q = x2 - c a2 (u₀, u₁, 0), cv = c a1 (v₀, v₁, 0).
                let q = [x2x[k] - c * a2 * ux[k], x2y[k] - c * a2 * uy[k], 1.0];
                let cv = [c * a1 * vx[k], c * a1 * vy[k], 0.0];
                let p1 = [x1x[k], x1y[k], 1.0];
                let p2 = [x2x[k], x2y[k], 1.0];
                for i in 0..3 {
                    for j in 0..3 {
                        g[3 * i + j][k] = (q[i] * p1[j] - cv[j] * p2[i]) * inv;
                    }
                }
            }
            if !ok || !r2.iter().all(|v| v.is_finite()) {
                return false;
            }
            let (w, wh) = lanes_cost.add(&r2, &used);
            for row in 0..9 {
                for k in 0..LANES {
                    acc_b[row][k] += g[row][k] * (w[k] * r[k]);
                }
            }
            let mut p = 0;
            for row in 0..9 {
                let wg: L = std::array::from_fn(|k| wh[k] * g[row][k]);
                for col in row..9 {
                    for k in 0..LANES {
                        acc_a[p][k] += wg[k] * g[col][k];
                    }
                    p += 1;
                }
            }
        }
        let mut p = 0;
        for row in 0..9 {
            self.b[row] += acc_b[row].iter().sum::<f64>();
            for col in row..9 {
                self.a[row][col] += acc_a[p].iter().sum::<f64>();
                p += 1;
            }
        }
        self.cost.sum += lanes_cost.total_logs();
        true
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

/// The lanes of [`Normal9::add_sampson`]: eight doubles, one AVX-512 register or two AVX2 ones.
const LANES: usize = 8;

/// The robust cost of [`Normal9::add_sampson`]'s lanes, with each datum's weights: the same as
/// [`RobustCost`] (for Cauchy a running product per lane), so that `total_logs` is what `RobustCost::sum`
/// would have gathered.
struct LaneCost {
    loss: Loss,
    sum: [f64; LANES],
    product: [f64; LANES],
}

impl LaneCost {
    fn new(loss: Loss) -> Self {
        Self {
            loss,
            sum: [0.0; LANES],
            product: [1.0; LANES],
        }
    }

    /// Adds the squared residuals `r2` of the lanes where `used` is 1 (0 elsewhere: weight 0); returns the
    /// gradient weights `ρ'` and the Hessian weights `max(ρ' + 2 ρ'' r², ρ'/10)` (see [`Normal9::add_all`]).
    #[inline(always)]
    fn add(&mut self, r2: &[f64; LANES], used: &[f64; LANES]) -> ([f64; LANES], [f64; LANES]) {
        let mut w = [0.0; LANES];
        let mut wh = [0.0; LANES];
        match self.loss {
            Loss::Cauchy { scale_px } => {
                let inv_c2 = 1.0 / (scale_px * scale_px);
                for k in 0..LANES {
                    let factor = 1.0 + used[k] * r2[k] * inv_c2;
                    self.product[k] *= factor;
                    let rho1 = 1.0 / factor;
                    // ρ'' = -1 / (c² factor²): ρ' + 2 ρ'' r² = ρ' (1 - 2 ρ' r² / c²).
                    w[k] = used[k] * rho1;
                    wh[k] = w[k] * (1.0 - 2.0 * rho1 * r2[k] * inv_c2).max(0.1);
                }
                if self.product.iter().any(|&p| p > 1e150) {
                    for k in 0..LANES {
                        self.sum[k] += self.product[k].ln();
                        self.product[k] = 1.0;
                    }
                }
            }
            loss => {
                let rc = RobustCost::new(loss);
                for k in 0..LANES {
                    if used[k] == 0.0 {
                        continue;
                    }
                    self.sum[k] += loss.rho(r2[k]);
                    w[k] = loss.weight(r2[k]);
                    wh[k] = (w[k] + rc.second_derivative(r2[k]) * 2.0 * r2[k]).max(0.1 * w[k]);
                }
            }
        }
        (w, wh)
    }

    /// The lanes' sum of `ρ` (for Cauchy: of `ln(1 + r²/c²)`, which [`RobustCost::total`] scales by `c²`).
    fn total_logs(&self) -> f64 {
        let logs: f64 = self.product.iter().map(|p| p.ln()).sum();
        self.sum.iter().sum::<f64>() + logs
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

/// The relative decrease of the cost below which [`minimize`] has converged. 1e-6 stopped the robust F and
/// E fits where the Hessian approximation (Gauss-Newton, the Cauchy curvature floored) converges linearly,
/// a few hundredths of a standard error short of the optimum: 1e-5 to 1e-4 degrees on the benchmark, where
/// PoseLib, converged further, tied Cairn's F at 0 % outliers on 46 of 50 problems and ended closer on 3
/// (one of them the median of 10). At 1e-8 all 50 tie; one or two more passes per fit.
const TOL: f64 = 1e-8;

/// Minimises the problem's robust cost from `m0` by Levenberg-Marquardt (Marquardt 1963) with the damping
/// relative to the diagonal of `JᵀWJ`. Each candidate step is linearised at once (one pass over the data per
/// accepted step; a rejected step costs one pass too). Stops when the relative decrease of the cost falls
/// below [`TOL`], when no damping gives a decrease, or after `max_iterations`. Returns the best model and
/// its cost, `None` when even `m0` is invalid.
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
            let last = predicted < TOL * cost;
            let candidate = problem.retract(&model, &step);
            if let Some((j, r, c)) = problem.linearize(&candidate)
                && c < cost
            {
                let relative_gain = (cost - c) / cost.max(1e-300);
                model = candidate;
                (jtj, jtr, cost) = (j, r, c);
                mu = (mu * 0.1).max(1e-12);
                improved = true;
                // A relative gain below the tolerance: the fit has converged.
                if last || relative_gain < TOL {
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
/// `None` when `d` vanishes. The reference of the batched [`Normal9::add_sampson`] (tested against it).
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

    /// The batched Sampson normal equations equal those of one datum at a time ([`Normal9::add_all`] with
    /// [`sampson_gradient`]), for every loss, a short last chunk, unequal scales, and an invalid datum.
    #[test]
    fn add_sampson_matches_add_all() {
        let m = Matrix3::new(0.1, -0.4, 0.3, 0.7, 0.2, -0.5, -0.3, 0.6, 0.05);
        let (_, _, x1, x2) = test_matches(21, 0.05);
        let (a1, a2, scale) = (2.5, 0.7, 3.0);
        let losses = [
            Loss::Trivial,
            Loss::Huber { scale_px: 0.3 },
            Loss::Cauchy { scale_px: 0.3 },
        ];
        for loss in losses {
            for n in [1, 8, 13, 21] {
                let indices: Vec<usize> = (0..n).rev().collect();
                let mut batched = Normal9::new(loss);
                assert!(batched.add_sampson(&m, &indices, (a1, a2, scale), |i| (x1[i], x2[i])));
                // The baseline build too, which this processor's dispatch may not choose.
                let mut plain = Normal9::new(loss);
                assert!(plain.add_sampson_lanes(&m, &indices, (a1, a2, scale), |i| (x1[i], x2[i])));
                let mut reference = Normal9::new(loss);
                assert!(reference.add_all(&indices, |i| {
                    let (r, g) = sampson_gradient(&m, &x1[i], &x2[i], a1, a2)?;
                    Some(([g.map(|v| v * scale)], [r * scale]))
                }));
                let close = |a: f64, b: f64, what: &str| {
                    assert!(
                        (a - b).abs() <= 1e-10 * (1.0 + a.abs().max(b.abs())),
                        "{loss:?} n={n} {what}: {a} vs {b}"
                    );
                };
                for normal in [&batched, &plain] {
                    close(normal.cost(), reference.cost(), "cost");
                    for r in 0..9 {
                        close(normal.b[r], reference.b[r], "b");
                        for c in 0..9 {
                            close(normal.a[r][c], reference.a[r][c], "a");
                        }
                    }
                }
            }
        }
        // A model under which a datum's Sampson denominator vanishes: both report it invalid.
        let zero = Matrix3::zeros();
        let indices = [0, 1, 2];
        assert!(
            !Normal9::new(Loss::Trivial)
                .add_sampson(&zero, &indices, (1.0, 1.0, 1.0), |i| { (x1[i], x2[i]) })
        );
        assert!(!Normal9::new(Loss::Trivial).add_all(&indices, |i| {
            let (r, g) = sampson_gradient(&zero, &x1[i], &x2[i], 1.0, 1.0)?;
            Some(([g], [r]))
        }));
    }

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
