//! Preconditioned conjugate gradients over vectors of 3-vectors, the one solver of rotation averaging's
//! and global positioning's normal equations, both given by their products.

use nalgebra::Vector3;

/// Solves `A x = b` from `x = 0`, `apply(p, out)` writing `A p` and `precondition(r, z)` writing
/// `M⁻¹ r`; stops at a residual of `relative_tolerance · |b|`, after `max_iterations`, or when a
/// direction has no positive curvature.
#[allow(clippy::needless_range_loop)] // x, r, p, z in step: clearer by index
pub(crate) fn conjugate_gradients(
    b: &[Vector3<f64>],
    precondition: impl Fn(&[Vector3<f64>], &mut [Vector3<f64>]),
    mut apply: impl FnMut(&[Vector3<f64>], &mut [Vector3<f64>]),
    relative_tolerance: f64,
    max_iterations: usize,
) -> Vec<Vector3<f64>> {
    let n = b.len();
    let dot = |a: &[Vector3<f64>], c: &[Vector3<f64>]| -> f64 {
        a.iter().zip(c).map(|(u, v)| u.dot(v)).sum()
    };
    let mut x = vec![Vector3::zeros(); n];
    let b_norm = dot(b, b).sqrt();
    if b_norm == 0.0 {
        return x;
    }
    let mut r = b.to_vec();
    let mut z = vec![Vector3::zeros(); n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut ap = vec![Vector3::zeros(); n];
    let mut rz = dot(&r, &z);
    for _ in 0..max_iterations {
        apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        if dot(&r, &r).sqrt() <= relative_tolerance * b_norm {
            break;
        }
        precondition(&r, &mut z);
        let rz_next = dot(&r, &z);
        let beta = rz_next / rz;
        rz = rz_next;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    x
}
