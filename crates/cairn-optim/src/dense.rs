//! Small dense kernels: the inverse of a symmetric positive definite block by Cholesky.

/// Writes the inverse of the `n × n` symmetric positive definite `a` (row-major, only the upper
/// triangle read) into `out`; `false` when `a` is not numerically positive definite. No allocation:
/// `n` is at most 18 here.
pub(crate) fn spd_inverse(a: &[f64], n: usize, out: &mut [f64]) -> bool {
    const MAX: usize = 24;
    if n > MAX {
        return false;
    }
    // Cholesky a = L Lᵀ, L lower, row-major in `l`.
    let mut l = [0.0f64; MAX * MAX];
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= l[j * MAX + k] * l[j * MAX + k];
        }
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let djj = d.sqrt();
        l[j * MAX + j] = djj;
        for i in j + 1..n {
            let mut v = a[j * n + i];
            for k in 0..j {
                v -= l[i * MAX + k] * l[j * MAX + k];
            }
            l[i * MAX + j] = v / djj;
        }
    }
    // inv = L⁻ᵀ L⁻¹: invert L (lower), then multiply.
    let mut li = [0.0f64; MAX * MAX];
    for j in 0..n {
        li[j * MAX + j] = 1.0 / l[j * MAX + j];
        for i in j + 1..n {
            let mut v = 0.0;
            for k in j..i {
                v -= l[i * MAX + k] * li[k * MAX + j];
            }
            li[i * MAX + j] = v / l[i * MAX + i];
        }
    }
    for i in 0..n {
        for j in i..n {
            let mut v = 0.0;
            for k in j..n {
                v += li[k * MAX + i] * li[k * MAX + j];
            }
            out[i * n + j] = v;
            out[j * n + i] = v;
        }
    }
    true
}

/// The inverse of a symmetric positive definite 3×3 matrix given by its upper triangle
/// `[xx, xy, xz, yy, yz, zz]`, row-major; `None` when it is not numerically positive definite.
#[inline]
pub(crate) fn spd_inverse3(h: &[f64; 6]) -> Option<[f64; 9]> {
    let [a, b, c, d, e, f] = *h;
    // Cofactors of the symmetric matrix [[a, b, c], [b, d, e], [c, e, f]].
    let c00 = d * f - e * e;
    let c01 = c * e - b * f;
    let c02 = b * e - c * d;
    let det = a * c00 + b * c01 + c * c02;
    // Positive definite: leading minors positive.
    if !(a > 0.0 && a * d - b * b > 0.0 && det > 0.0 && det.is_finite()) {
        return None;
    }
    let inv = 1.0 / det;
    let c11 = a * f - c * c;
    let c12 = b * c - a * e;
    let c22 = a * d - b * b;
    Some([
        c00 * inv,
        c01 * inv,
        c02 * inv,
        c01 * inv,
        c11 * inv,
        c12 * inv,
        c02 * inv,
        c12 * inv,
        c22 * inv,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverses() {
        let n = 5;
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = 1.0 / (1.0 + i as f64 + j as f64) + if i == j { 2.0 } else { 0.0 };
            }
        }
        let mut inv = vec![0.0; n * n];
        assert!(spd_inverse(&a, n, &mut inv));
        for i in 0..n {
            for j in 0..n {
                let v: f64 = (0..n).map(|k| a[i * n + k] * inv[k * n + j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let h = [4.0, 1.0, 0.5, 3.0, 0.2, 2.0];
        let m = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let inv3 = spd_inverse3(&h).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| m[i][k] * inv3[k * 3 + j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-14);
            }
        }
        assert!(spd_inverse3(&[1.0, 2.0, 0.0, 1.0, 0.0, 1.0]).is_none());
        assert!(!spd_inverse(&[1.0, 2.0, 2.0, 1.0], 2, &mut [0.0; 4]));
    }
}
