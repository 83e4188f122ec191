//! Real spherical harmonics of a unit direction up to band 3 (16 coefficients: "degree 4" in Instant-NGP's
//! terms), the direction encoding of the hash-grid field. Orthonormal on the sphere: `∫ Y_i Y_j dΩ = δ_ij`.
//! Column-major like the rest of the crate: `dirs` is `n × 3`, `out` is `n × 16`.

/// Number of coefficients of [`sh_encode`].
pub const SH_DIM: usize = 16;

/// Encodes `n` unit directions (column-major `n × 3`) into `out` (column-major `n × 16`). The direction
/// is a constant of training (rays do not move), so there is no backward pass.
pub fn sh_encode(dirs: &[f32], n: usize, out: &mut [f32]) {
    debug_assert!(dirs.len() >= 3 * n && out.len() >= SH_DIM * n);
    let (xs, rest) = dirs.split_at(n);
    let (ys, zs) = rest.split_at(n);
    for i in 0..n {
        let (x, y, z) = (xs[i], ys[i], zs[i]);
        let (xx, yy, zz) = (x * x, y * y, z * z);
        let v = [
            0.282_094_8,
            -0.488_602_5 * y,
            0.488_602_5 * z,
            -0.488_602_5 * x,
            1.092_548_4 * x * y,
            -1.092_548_4 * y * z,
            0.946_174_7 * zz - 0.315_391_57,
            -1.092_548_4 * x * z,
            0.546_274_2 * (xx - yy),
            0.590_043_6 * y * (yy - 3.0 * xx),
            2.890_611_4 * x * y * z,
            0.457_045_8 * y * (1.0 - 5.0 * zz),
            0.373_176_3 * z * (5.0 * zz - 3.0),
            0.457_045_8 * x * (1.0 - 5.0 * zz),
            1.445_305_7 * z * (xx - yy),
            0.590_043_6 * x * (3.0 * yy - xx),
        ];
        for (k, value) in v.into_iter().enumerate() {
            out[k * n + i] = value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_basis_is_orthonormal_on_the_sphere() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 200_000;
        let mut dirs = vec![0.0f32; 3 * n];
        for i in 0..n {
            // Uniform on the sphere: z uniform in [-1, 1], azimuth uniform.
            let z: f32 = rng.random_range(-1.0..1.0);
            let phi: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let r = (1.0 - z * z).sqrt();
            dirs[i] = r * phi.cos();
            dirs[n + i] = r * phi.sin();
            dirs[2 * n + i] = z;
        }
        let mut out = vec![0.0f32; SH_DIM * n];
        sh_encode(&dirs, n, &mut out);
        let area = 4.0 * std::f64::consts::PI;
        for a in 0..SH_DIM {
            for b in a..SH_DIM {
                let dot: f64 = (0..n)
                    .map(|i| out[a * n + i] as f64 * out[b * n + i] as f64)
                    .sum::<f64>()
                    * area
                    / n as f64;
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 0.03, "<Y{a}, Y{b}> = {dot}");
            }
        }
    }
}
