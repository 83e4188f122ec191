//! A small dense Levenberg-Marquardt for the non-linear refinements of the local optimisation: a handful
//! of parameters (`N ≤ 8`), hundreds of residuals, forward-difference Jacobians. It allocates (the residual
//! and Jacobian buffers), which is fine: the local optimisation runs once per new best model, not per trial.

use nalgebra::{SMatrix, SVector};

/// Minimises `Σ rᵢ(p)²` from `p0`. `residuals(p, out)` writes all residuals and returns false when `p` is
/// invalid (the step is then rejected). Returns the best parameters found and their cost, `None` when even
/// `p0` is invalid.
pub(crate) fn levenberg_marquardt<const N: usize>(
    p0: SVector<f64, N>,
    num_residuals: usize,
    max_iterations: usize,
    residuals: impl Fn(&SVector<f64, N>, &mut [f64]) -> bool,
) -> Option<(SVector<f64, N>, f64)> {
    let mut r = vec![0.0; num_residuals];
    let mut r_step = vec![0.0; num_residuals];
    let mut jac = vec![0.0; num_residuals * N];
    if !residuals(&p0, &mut r) {
        return None;
    }
    let cost_of = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut p = p0;
    let mut cost = cost_of(&r);
    if !cost.is_finite() {
        return None;
    }
    let mut mu = 1e-3;
    for _ in 0..max_iterations {
        // Forward differences: the parameters are local updates of order 1e-3, so a step of 1e-7 keeps the
        // truncation error far below the noise while staying well above rounding.
        let h = 1e-7;
        for k in 0..N {
            let mut pk = p;
            pk[k] += h;
            if !residuals(&pk, &mut r_step) {
                return Some((p, cost));
            }
            for i in 0..num_residuals {
                jac[i * N + k] = (r_step[i] - r[i]) / h;
            }
        }
        let mut jtj = SMatrix::<f64, N, N>::zeros();
        let mut jtr = SVector::<f64, N>::zeros();
        for i in 0..num_residuals {
            let row = &jac[i * N..(i + 1) * N];
            for a in 0..N {
                jtr[a] += row[a] * r[i];
                for b in a..N {
                    jtj[(a, b)] += row[a] * row[b];
                }
            }
        }
        for a in 0..N {
            for b in 0..a {
                jtj[(a, b)] = jtj[(b, a)];
            }
        }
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
            let candidate = p + step;
            if residuals(&candidate, &mut r_step) {
                let c = cost_of(&r_step);
                if c < cost {
                    let relative_gain = (cost - c) / cost.max(1e-300);
                    p = candidate;
                    cost = c;
                    std::mem::swap(&mut r, &mut r_step);
                    mu = (mu * 0.1).max(1e-12);
                    improved = true;
                    // A relative gain of 1e-8 is far below the noise: the fit has converged.
                    if relative_gain < 1e-8 {
                        return Some((p, cost));
                    }
                    break;
                }
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Some((p, cost))
}
