//! Where along a ray the field is evaluated: stratified samples between near and far, then importance
//! samples drawn from the coarse pass's weights (hierarchical sampling, NeRF §5.2).

use rand::Rng;

/// `t[j] = near + (j + u_j) / n · (far - near)`: `u_j` uniform in [0, 1) when `rng` is given (training),
/// 0.5 otherwise (rendering).
pub fn stratified<R: Rng>(near: f32, far: f32, t: &mut [f32], rng: Option<&mut R>) {
    let n = t.len() as f32;
    let step = (far - near) / n;
    match rng {
        Some(rng) => {
            for (j, tj) in t.iter_mut().enumerate() {
                *tj = near + (j as f32 + rng.random::<f32>()) * step;
            }
        }
        None => {
            for (j, tj) in t.iter_mut().enumerate() {
                *tj = near + (j as f32 + 0.5) * step;
            }
        }
    }
}

/// Draws `out.len()` sorted samples from the piecewise-constant density whose bins have edges at the
/// midpoints of the sorted `t` and masses `weights[1..n-1]` (plus a small floor so that an empty ray
/// still spreads its samples), by inverting the CDF at stratified `u` (jittered with `rng`, else centred).
/// `cdf` is scratch of length `t.len() - 1`.
pub fn importance<R: Rng>(
    t: &[f32],
    weights: &[f32],
    out: &mut [f32],
    cdf: &mut [f32],
    rng: Option<&mut R>,
) {
    let n = t.len();
    debug_assert!(n >= 3 && weights.len() == n && cdf.len() >= n - 1);
    // Bin b (0..n-2) spans [mid(b), mid(b+1)] with mid(b) = (t[b] + t[b+1]) / 2 and mass weights[b+1].
    let nb = n - 2;
    let mut total = 0.0f32;
    cdf[0] = 0.0;
    for b in 0..nb {
        total += weights[b + 1] + 1e-5;
        cdf[b + 1] = total;
    }
    let inv = 1.0 / total;
    for c in &mut cdf[..nb + 1] {
        *c *= inv;
    }
    let m = out.len() as f32;
    let mut rng = rng;
    let mut b = 0;
    for (j, o) in out.iter_mut().enumerate() {
        let jitter = match rng.as_mut() {
            Some(r) => r.random::<f32>(),
            None => 0.5,
        };
        let u = ((j as f32 + jitter) / m).min(1.0);
        // u increases with j, so the bin search continues from the last bin.
        while b + 1 < nb && cdf[b + 1] < u {
            b += 1;
        }
        let (c0, c1) = (cdf[b], cdf[b + 1]);
        let frac = if c1 > c0 {
            ((u - c0) / (c1 - c0)).clamp(0.0, 1.0)
        } else {
            0.5
        };
        let lo = 0.5 * (t[b] + t[b + 1]);
        let hi = 0.5 * (t[b + 1] + t[b + 2]);
        *o = lo + frac * (hi - lo);
    }
}

/// Merges two sorted lists into `out` (length `a.len() + b.len()`); with `src`, also records where each
/// merged value came from: `i` for `a[i]`, `a.len() + j` for `b[j]`.
pub fn merge_sorted(a: &[f32], b: &[f32], out: &mut [f32], mut src: Option<&mut [u32]>) {
    let (mut i, mut j) = (0, 0);
    for (k, o) in out.iter_mut().enumerate() {
        let from_a = j >= b.len() || (i < a.len() && a[i] <= b[j]);
        let origin = if from_a {
            *o = a[i];
            i += 1;
            i - 1
        } else {
            *o = b[j];
            j += 1;
            a.len() + j - 1
        };
        if let Some(s) = src.as_deref_mut() {
            s[k] = origin as u32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// With all the coarse weight on two bins, the importance samples fall in those bins in proportion.
    #[test]
    fn hierarchical_samples_concentrate_on_weights() {
        let n = 64;
        let t: Vec<f32> = (0..n)
            .map(|i| 2.0 + 4.0 * (i as f32 + 0.5) / n as f32)
            .collect();
        let mut w = vec![0.0f32; n];
        w[20] = 0.75;
        w[40] = 0.25;
        let mut out = vec![0.0f32; 128];
        let mut cdf = vec![0.0f32; n - 1];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        importance(&t, &w, &mut out, &mut cdf, Some(&mut rng));
        assert!(out.windows(2).all(|p| p[0] <= p[1]), "sorted");
        let bin = |k: usize| (0.5 * (t[k - 1] + t[k]), 0.5 * (t[k] + t[k + 1]));
        let count = |k: usize| {
            let (lo, hi) = bin(k);
            out.iter().filter(|&&x| x >= lo && x <= hi).count()
        };
        let (a, b) = (count(20), count(40));
        // The floor of 1e-5 per bin takes < 0.1 % of the mass.
        assert!(a + b >= 126, "{a} + {b} of 128 in the weighted bins");
        assert!((a as f32 / 128.0 - 0.75).abs() < 0.02, "{a}");
        let mut merged = vec![0.0f32; n + 128];
        let mut src = vec![0u32; n + 128];
        merge_sorted(&t, &out, &mut merged, Some(&mut src));
        assert!(merged.windows(2).all(|p| p[0] <= p[1]));
        // Every value's origin holds that value, and every origin appears once.
        for (&m, &s) in merged.iter().zip(&src) {
            let s = s as usize;
            assert_eq!(m, if s < n { t[s] } else { out[s - n] });
        }
        let mut seen = src.clone();
        seen.sort_unstable();
        assert!(seen.iter().enumerate().all(|(k, &s)| s as usize == k));
    }

    #[test]
    fn stratified_stays_in_bins() {
        let mut t = vec![0.0f32; 16];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        stratified(2.0, 6.0, &mut t, Some(&mut rng));
        for (j, &x) in t.iter().enumerate() {
            assert!(x >= 2.0 + j as f32 * 0.25 && x < 2.0 + (j + 1) as f32 * 0.25);
        }
    }
}
