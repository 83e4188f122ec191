//! Frequency positional encoding `γ(p) = (p, sin(2⁰p), cos(2⁰p), …, sin(2^{L-1}p), cos(2^{L-1}p))`.
//!
//! As in the NeRF authors' code the frequencies are `2^k` without a factor π (scene coordinates are a few
//! units across). Buffers are column-major `n × dim`: feature `f` of all `n` samples is contiguous, so
//! each column is one SIMD-friendly loop and the matrix products read it without copies.

/// Encodes 3-D inputs with `bands` frequencies, the input itself included.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrequencyEncoding {
    pub bands: usize,
}

impl FrequencyEncoding {
    pub fn new(bands: usize) -> Self {
        Self { bands }
    }

    /// Output width: `3 + 3 · 2 · bands`.
    pub fn dim(&self) -> usize {
        3 + 6 * self.bands
    }

    /// `x`: column-major `n × 3`; `out`: column-major `n × dim`. Column order: x, y, z, then for each
    /// band k: sin(2^k x), sin(2^k y), sin(2^k z), cos(2^k x), cos(2^k y), cos(2^k z).
    pub fn encode(&self, x: &[f32], n: usize, out: &mut [f32]) {
        debug_assert!(x.len() >= 3 * n && out.len() >= self.dim() * n);
        out[..3 * n].copy_from_slice(&x[..3 * n]);
        if self.bands == 0 {
            return;
        }
        // One sin_cos per coordinate, then the double-angle recurrence sin 2a = 2 sin a cos a,
        // cos 2a = 1 - 2 sin² a in f64: libm's sincosf at arguments up to 2⁹·|x| took a third of a training
        // step, the recurrence vectorises, and in f64 its error (about 2^k ulp) stays far below f32's.
        for c in 0..3 {
            let xs = &x[c * n..(c + 1) * n];
            for block in (0..n).step_by(64) {
                let len = (n - block).min(64);
                let mut s = [0.0f64; 64];
                let mut co = [0.0f64; 64];
                for i in 0..len {
                    let (a, b) = (xs[block + i] as f64).sin_cos();
                    s[i] = a;
                    co[i] = b;
                }
                for k in 0..self.bands {
                    let s_col = (3 + 6 * k + c) * n + block;
                    let c_col = (3 + 6 * k + 3 + c) * n + block;
                    for i in 0..len {
                        out[s_col + i] = s[i] as f32;
                    }
                    for i in 0..len {
                        out[c_col + i] = co[i] as f32;
                    }
                    for i in 0..len {
                        let (a, b) = (s[i], co[i]);
                        s[i] = 2.0 * a * b;
                        co[i] = 1.0 - 2.0 * a * a;
                    }
                }
            }
        }
    }

    /// Accumulates `d x += (d γ / d x)ᵀ d_out`, using the encoded values `enc` (for models whose inputs are
    /// learned; the vanilla field's inputs are not, but the hash-grid and pose refinement will be).
    pub fn backward(&self, enc: &[f32], d_out: &[f32], n: usize, d_x: &mut [f32]) {
        for c in 0..3 {
            let dx = &mut d_x[c * n..(c + 1) * n];
            for i in 0..n {
                dx[i] += d_out[c * n + i];
            }
            for k in 0..self.bands {
                let freq = (1u32 << k) as f32;
                let s_col = (3 + 6 * k + c) * n;
                let c_col = (3 + 6 * k + 3 + c) * n;
                for i in 0..n {
                    // d sin(fx) = f cos(fx), d cos(fx) = -f sin(fx).
                    dx[i] += freq
                        * (d_out[s_col + i] * enc[c_col + i] - d_out[c_col + i] * enc[s_col + i]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_and_gradient() {
        let enc = FrequencyEncoding::new(4);
        let n = 5;
        let x: Vec<f32> = (0..3 * n).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut out = vec![0.0; enc.dim() * n];
        enc.encode(&x, n, &mut out);
        // Band 2, channel y (c = 1), sample 3: sin(4 y) then cos(4 y) three columns later.
        let y3 = x[n + 3];
        assert!((out[(3 + 12 + 1) * n + 3] - (4.0 * y3).sin()).abs() < 1e-6);
        assert!((out[(3 + 12 + 4) * n + 3] - (4.0 * y3).cos()).abs() < 1e-6);
        let g: Vec<f32> = (0..enc.dim() * n)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.1)
            .collect();
        let mut dx = vec![0.0; 3 * n];
        enc.backward(&out, &g, n, &mut dx);
        let loss = |x: &[f32]| {
            let mut o = vec![0.0; enc.dim() * n];
            enc.encode(x, n, &mut o);
            o.iter().zip(&g).map(|(a, b)| (a * b) as f64).sum::<f64>()
        };
        let h = 1e-3;
        for i in 0..3 * n {
            let (mut a, mut b) = (x.clone(), x.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (loss(&a) - loss(&b)) / (2.0 * h as f64);
            assert!(
                (fd - dx[i] as f64).abs() < 1e-2 * (1.0 + fd.abs()),
                "{i}: {} vs {fd}",
                dx[i]
            );
        }
    }
}
