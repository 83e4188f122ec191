//! Small fixed-size linear algebra shared by the solvers.

use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector2, Vector3};

pub type Matrix9 = SMatrix<f64, 9, 9>;
pub type Vector9 = SVector<f64, 9>;

/// Hartley's normalisation (Hartley 1997, "In defense of the eight-point algorithm"): the similarity that
/// moves the centroid of `points` to the origin and scales their mean distance to it to √2, so that the
/// linear systems built from them are well conditioned. `None` when all points coincide or one is not finite.
pub fn hartley_normalization<'a>(
    points: impl Iterator<Item = &'a Vector2<f64>> + Clone,
) -> Option<Matrix3<f64>> {
    let mut count = 0usize;
    let mut centroid = Vector2::zeros();
    for p in points.clone() {
        centroid += p;
        count += 1;
    }
    if count == 0 {
        return None;
    }
    centroid /= count as f64;
    let mean_dist: f64 = points.map(|p| (p - centroid).norm()).sum::<f64>() / count as f64;
    if !(mean_dist.is_finite() && mean_dist > 1e-300) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(
        s,
        0.0,
        -s * centroid.x,
        0.0,
        s,
        -s * centroid.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// `T · (x, 1)` for a normalisation `T` of the form of [`hartley_normalization`] (no projective row).
#[inline]
pub fn apply_similarity(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(t[(0, 0)] * p.x + t[(0, 2)], t[(1, 1)] * p.y + t[(1, 2)])
}

/// The Hartley normalisations `(t1, t2)` of the two images' points.
pub(crate) type NormalizationPair = (Matrix3<f64>, Matrix3<f64>);

/// One match `(x1, x2)` in normalised coordinates.
pub(crate) type NormalizedMatch = (Vector2<f64>, Vector2<f64>);

/// The Hartley normalisations of each image's points and the matches mapped through them, as the
/// normalised linear solvers (8-, 7-point F, 4-point H) take them. `None` when either set is degenerate.
pub(crate) fn normalized_matches<'a>(
    x1: &'a [Vector2<f64>],
    x2: &'a [Vector2<f64>],
) -> Option<(
    NormalizationPair,
    impl Iterator<Item = NormalizedMatch> + Clone + 'a,
)> {
    let t1 = hartley_normalization(x1.iter())?;
    let t2 = hartley_normalization(x2.iter())?;
    let pairs = x1
        .iter()
        .zip(x2)
        .map(move |(a, b)| (apply_similarity(&t1, a), apply_similarity(&t2, b)));
    Some(((t1, t2), pairs))
}

/// The eigen-decomposition of a symmetric 9×9 normal matrix `AᵀA`, as (eigenvalues ascending, matching
/// eigenvectors as columns). The null space of `A` is spanned by the first columns.
pub fn sorted_eigen9(ata: Matrix9) -> Option<([f64; 9], Matrix9)> {
    if !ata.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::try_new(ata, 1e-15, 1000)?;
    let mut order = [0usize, 1, 2, 3, 4, 5, 6, 7, 8];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let mut values = [0.0; 9];
    let mut vectors = Matrix9::zeros();
    for (k, &i) in order.iter().enumerate() {
        values[k] = eig.eigenvalues[i];
        vectors.set_column(k, &eig.eigenvectors.column(i));
    }
    Some((values, vectors))
}

/// A 9-vector as the 3×3 matrix whose rows it lists.
#[inline]
pub fn matrix_from_rows9(v: &[f64]) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

/// `adj(m)`, the transposed cofactor matrix: `m · adj(m) = det(m) I`.
pub fn adjugate(m: &Matrix3<f64>) -> Matrix3<f64> {
    let c = |r0: usize, r1: usize, c0: usize, c1: usize| {
        m[(r0, c0)] * m[(r1, c1)] - m[(r0, c1)] * m[(r1, c0)]
    };
    Matrix3::new(
        c(1, 2, 1, 2),
        -c(0, 2, 1, 2),
        c(0, 1, 1, 2),
        -c(1, 2, 0, 2),
        c(0, 2, 0, 2),
        -c(0, 1, 0, 2),
        c(1, 2, 0, 1),
        -c(0, 2, 0, 1),
        c(0, 1, 0, 1),
    )
}

/// The coefficients `[c3, c2, c1, c0]` of `det(a + γ b)` as a cubic in `γ`.
pub fn det_pencil_cubic(a: &Matrix3<f64>, b: &Matrix3<f64>) -> [f64; 4] {
    // det(A + γB) = det A + γ tr(adj(A) B) + γ² tr(A adj(B)) + γ³ det B for 3×3 matrices.
    let c0 = a.determinant();
    let c1 = (adjugate(a) * b).trace();
    let c2 = (a * adjugate(b)).trace();
    let c3 = b.determinant();
    [c3, c2, c1, c0]
}

/// The matrix with the singular values of `m` replaced: `U diag(s) Vᵀ`. `None` if the SVD fails.
pub fn with_singular_values(
    m: &Matrix3<f64>,
    s: impl FnOnce(Vector3<f64>) -> Vector3<f64>,
) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // nalgebra does not sort 3×3 singular values in every path: order them so "the smallest" is last.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let mut u_s = Matrix3::zeros();
    let mut v_s = Matrix3::zeros();
    let mut sv = Vector3::zeros();
    for (k, &i) in order.iter().enumerate() {
        u_s.set_column(k, &u.column(i));
        v_s.set_row(k, &v_t.row(i));
        sv[k] = svd.singular_values[i];
    }
    let sv = s(sv);
    Some(u_s * Matrix3::from_diagonal(&sv) * v_s)
}

/// Sorted SVD of a 3×3 matrix: `(U, singular values descending, V)` with `m = U diag(s) Vᵀ`.
pub fn sorted_svd3(m: &Matrix3<f64>) -> Option<(Matrix3<f64>, Vector3<f64>, Matrix3<f64>)> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let mut u_s = Matrix3::zeros();
    let mut v_s = Matrix3::zeros();
    let mut sv = Vector3::zeros();
    for (k, &i) in order.iter().enumerate() {
        u_s.set_column(k, &u.column(i));
        v_s.set_column(k, &v_t.row(i).transpose());
        sv[k] = svd.singular_values[i];
    }
    Some((u_s, sv, v_s))
}

/// Normalises a 3×3 matrix to unit Frobenius norm; `None` when it is zero or not finite.
pub fn unit_frobenius(m: Matrix3<f64>) -> Option<Matrix3<f64>> {
    let n = m.norm();
    if n.is_finite() && n > 1e-300 && m.iter().all(|v| v.is_finite()) {
        Some(m / n)
    } else {
        None
    }
}

/// Whether three points are collinear up to `tol` (twice the triangle's area against the squared longest
/// side, a scale-free test).
pub fn collinear2(a: &Vector2<f64>, b: &Vector2<f64>, c: &Vector2<f64>, tol: f64) -> bool {
    let ab = b - a;
    let ac = c - a;
    let area2 = (ab.x * ac.y - ab.y * ac.x).abs();
    let scale = ab
        .norm_squared()
        .max(ac.norm_squared())
        .max((c - b).norm_squared());
    area2 <= tol * scale
}

/// Whether three 3-D points are collinear up to `tol` (cross product against the squared longest side).
pub fn collinear3(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>, tol: f64) -> bool {
    let ab = b - a;
    let ac = c - a;
    let scale = ab
        .norm_squared()
        .max(ac.norm_squared())
        .max((c - b).norm_squared());
    ab.cross(&ac).norm() <= tol * scale
}

/// `a > b`, false when either is NaN: `!gt(x, tol)` rejects NaN along with small values.
#[inline]
pub fn gt(a: f64, b: f64) -> bool {
    a > b
}

/// The null space of a `R × 9` matrix (`R < 9`) of full row rank, by Gauss-Jordan elimination with full
/// pivoting: writes the `9 - R` basis vectors (not orthonormal) into `out` and returns true, or false when a
/// pivot falls below `tol` times the largest entry (the rank is below `R`: a degenerate sample). Cheaper
/// than the eigen-decomposition of `AᵀA` for the minimal samples, and exact for exact data.
pub fn null_space9<const R: usize>(a: &mut [[f64; 9]; R], out: &mut [[f64; 9]], tol: f64) -> bool {
    debug_assert!(out.len() == 9 - R);
    let mut perm = [0usize, 1, 2, 3, 4, 5, 6, 7, 8];
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    if !gt(scale, 0.0) || !scale.is_finite() {
        return false;
    }
    for k in 0..R {
        let (mut best_r, mut best_c, mut best) = (k, k, 0.0);
        for (r, row) in a.iter().enumerate().skip(k) {
            for (c, &pc) in perm.iter().enumerate().skip(k) {
                let v = row[pc].abs();
                if v > best {
                    best = v;
                    best_r = r;
                    best_c = c;
                }
            }
        }
        if !gt(best, tol * scale) {
            return false;
        }
        a.swap(k, best_r);
        perm.swap(k, best_c);
        let pc = perm[k];
        let inv = 1.0 / a[k][pc];
        for v in a[k].iter_mut() {
            *v *= inv;
        }
        let pivot_row = a[k];
        for (r, row) in a.iter_mut().enumerate() {
            if r != k {
                let f = row[pc];
                if f != 0.0 {
                    for (v, p) in row.iter_mut().zip(&pivot_row) {
                        *v -= f * p;
                    }
                }
            }
        }
    }
    for (n, v) in out.iter_mut().enumerate() {
        let free = perm[R + n];
        *v = [0.0; 9];
        v[free] = 1.0;
        for (k, row) in a.iter().enumerate() {
            v[perm[k]] = -row[free];
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        for x in v.iter_mut() {
            *x /= norm;
        }
    }
    true
}
