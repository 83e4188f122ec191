//! Real roots of low-degree polynomials, for the closed-form steps of the minimal solvers.

/// Real roots of `a x² + b x + c` (a degenerate `a ≈ 0` falls back to the linear equation). Written into
/// `roots`; returns how many.
pub fn solve_quadratic(a: f64, b: f64, c: f64, roots: &mut [f64; 2]) -> usize {
    let scale = a.abs().max(b.abs()).max(c.abs());
    if scale == 0.0 || !scale.is_finite() {
        return 0;
    }
    if a.abs() <= 1e-14 * scale {
        if b.abs() <= 1e-14 * scale {
            return 0;
        }
        roots[0] = -c / b;
        return 1;
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return 0;
    }
    // The form without cancellation: q = -(b + sign(b) √disc) / 2, roots q/a and c/q.
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    if q == 0.0 {
        roots[0] = 0.0;
        return 1;
    }
    roots[0] = q / a;
    roots[1] = c / q;
    2
}

/// Real roots of `a x³ + b x² + c x + d`, polished by Newton steps. Returns how many (1..3, or the
/// quadratic's count when `a ≈ 0`).
pub fn solve_cubic(a: f64, b: f64, c: f64, d: f64, roots: &mut [f64; 3]) -> usize {
    let scale = a.abs().max(b.abs()).max(c.abs()).max(d.abs());
    if scale == 0.0 || !scale.is_finite() {
        return 0;
    }
    if a.abs() <= 1e-12 * scale {
        let mut r2 = [0.0; 2];
        let n = solve_quadratic(b, c, d, &mut r2);
        roots[..n].copy_from_slice(&r2[..n]);
        return n;
    }
    // Depressed cubic t³ + p t + q with x = t - b / (3a) (Cardano / Viète).
    let (b, c, d) = (b / a, c / a, d / a);
    let shift = b / 3.0;
    let p = c - b * b / 3.0;
    let q = 2.0 * b * b * b / 27.0 - b * c / 3.0 + d;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let n = if disc > 0.0 {
        let sq = disc.sqrt();
        let u = (-q / 2.0 + sq).cbrt();
        let v = (-q / 2.0 - sq).cbrt();
        roots[0] = u + v - shift;
        1
    } else if p == 0.0 {
        roots[0] = -shift;
        1
    } else {
        // Three real roots: the trigonometric form.
        let m = 2.0 * (-p / 3.0).sqrt();
        let arg = (3.0 * q / (p * m)).clamp(-1.0, 1.0);
        let theta = arg.acos() / 3.0;
        for (k, root) in roots.iter_mut().enumerate() {
            *root = m * (theta - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() - shift;
        }
        3
    };
    for root in &mut roots[..n] {
        for _ in 0..2 {
            let x = *root;
            let f = ((x + b) * x + c) * x + d;
            let df = (3.0 * x + 2.0 * b) * x + c;
            if df != 0.0 {
                let step = f / df;
                if step.is_finite() {
                    *root = x - step;
                }
            }
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_roots() {
        // (x - 1)(x - 2)(x + 3) = x³ - 7x + 6
        let mut r = [0.0; 3];
        let n = solve_cubic(1.0, 0.0, -7.0, 6.0, &mut r);
        assert_eq!(n, 3);
        let mut v = r.to_vec();
        v.sort_by(f64::total_cmp);
        for (a, b) in v.iter().zip([-3.0, 1.0, 2.0]) {
            assert!((a - b).abs() < 1e-12);
        }
        // x³ + x + 1 has one real root near -0.6823.
        let n = solve_cubic(2.0, 0.0, 2.0, 2.0, &mut r);
        assert_eq!(n, 1);
        assert!((r[0] + 0.682_327_803_8).abs() < 1e-9);
        let mut q = [0.0; 2];
        assert_eq!(solve_quadratic(1.0, -3.0, 2.0, &mut q), 2);
        assert_eq!(solve_quadratic(1.0, 0.0, 2.0, &mut q), 0);
    }
}
