//! Volume rendering along one ray and its backward pass.
//!
//! With `δ_i = t_{i+1} - t_i` (the last interval ends at `far`), `α_i = 1 - exp(-σ_i δ_i)`,
//! `T_i = exp(-Σ_{j<i} σ_j δ_j)` and `w_i = T_i α_i`, the colour is `C = Σ w_i c_i + (1 - Σ w_i) · bg`.
//! Writing `C = bg + Σ w_i (c_i - bg)`, the derivatives are `∂C/∂c_i = w_i` and
//! `∂C/∂σ_k = δ_k [T_{k+1} (c_k - bg) - Σ_{i>k} w_i (c_i - bg)]`, computed with one suffix sum.

/// What the forward pass returns for one ray.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RayOutput {
    pub rgb: [f32; 3],
    /// Expected distance `Σ w_i t_i` (plus `far` for the transmitted part, so empty rays read as far).
    pub depth: f32,
    /// Opacity `Σ w_i`.
    pub opacity: f32,
}

/// The colour channels of one ray's samples: `rgb[c][i]`.
pub type Channels<'a> = [&'a [f32]; 3];

/// `δ_i` of sorted samples `t`: the gap to the next one, the last ending at `far`.
#[inline(always)]
fn gap(t: &[f32], far: f32, i: usize) -> f32 {
    if i + 1 < t.len() { t[i + 1] } else { far }.max(t[i]) - t[i]
}

/// Renders one ray and writes the weights `w_i`.
pub fn render_ray(
    t: &[f32],
    far: f32,
    sigma: &[f32],
    rgb: Channels,
    bg: [f32; 3],
    weights: &mut [f32],
) -> RayOutput {
    composite(|i| gap(t, far, i), t, far, sigma, rgb, bg, weights)
}

/// [`render_ray`] for marched samples, each with its own step `dt[i]` (samples skip empty space, so
/// the gap to the next sample is not the step); `far` only sets the depth of what is transmitted.
pub fn render_ray_steps(
    t: &[f32],
    dt: &[f32],
    far: f32,
    sigma: &[f32],
    rgb: Channels,
    bg: [f32; 3],
    weights: &mut [f32],
) -> RayOutput {
    composite(|i| dt[i], t, far, sigma, rgb, bg, weights)
}

#[inline(always)]
fn composite(
    delta: impl Fn(usize) -> f32,
    t: &[f32],
    far: f32,
    sigma: &[f32],
    rgb: Channels,
    bg: [f32; 3],
    weights: &mut [f32],
) -> RayOutput {
    let n = t.len();
    let mut trans = 1.0f32;
    let mut acc = [0.0f32; 3];
    let mut depth = 0.0f32;
    let mut opacity = 0.0f32;
    for i in 0..n {
        let next = trans * crate::fastmath::exp(-sigma[i] * delta(i));
        let w = trans - next;
        weights[i] = w;
        for c in 0..3 {
            acc[c] += w * rgb[c][i];
        }
        depth += w * t[i];
        opacity += w;
        trans = next;
    }
    RayOutput {
        rgb: [
            acc[0] + trans * bg[0],
            acc[1] + trans * bg[1],
            acc[2] + trans * bg[2],
        ],
        depth: depth + trans * far,
        opacity,
    }
}

/// The backward pass of [`render_ray`] for `d_rgb = dL/dC`: writes `dL/dσ_i` and `dL/dc_i`.
#[allow(clippy::too_many_arguments)]
pub fn render_ray_backward(
    t: &[f32],
    far: f32,
    rgb: Channels,
    bg: [f32; 3],
    weights: &[f32],
    d_color: [f32; 3],
    d_sigma: &mut [f32],
    d_rgb: [&mut [f32]; 3],
) {
    composite_backward(
        |i| gap(t, far, i),
        rgb,
        bg,
        weights,
        d_color,
        d_sigma,
        d_rgb,
    );
}

/// The backward pass of [`render_ray_steps`].
pub fn render_ray_steps_backward(
    dt: &[f32],
    rgb: Channels,
    bg: [f32; 3],
    weights: &[f32],
    d_color: [f32; 3],
    d_sigma: &mut [f32],
    d_rgb: [&mut [f32]; 3],
) {
    composite_backward(|i| dt[i], rgb, bg, weights, d_color, d_sigma, d_rgb);
}

#[inline(always)]
fn composite_backward(
    delta: impl Fn(usize) -> f32,
    rgb: Channels,
    bg: [f32; 3],
    weights: &[f32],
    d_color: [f32; 3],
    d_sigma: &mut [f32],
    d_rgb: [&mut [f32]; 3],
) {
    let n = weights.len();
    let [dr, dg, db] = d_rgb;
    // Suffix sum S = Σ_{i>k} w_i g·(c_i - bg), walked from the back; T_{k+1} recovered as
    // 1 - Σ_{i≤k} w_i (more accurate than dividing transmittances).
    let mut cum_w: f32 = weights.iter().sum();
    let mut suffix = 0.0f32;
    for k in (0..n).rev() {
        let w = weights[k];
        let gc = d_color[0] * (rgb[0][k] - bg[0])
            + d_color[1] * (rgb[1][k] - bg[1])
            + d_color[2] * (rgb[2][k] - bg[2]);
        let t_next = (1.0 - cum_w).max(0.0);
        d_sigma[k] = delta(k) * (t_next * gc - suffix);
        suffix += w * gc;
        cum_w -= w;
        dr[k] = w * d_color[0];
        dg[k] = w * d_color[1];
        db[k] = w * d_color[2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A slab of constant density σ from a to b on a ray through [0, far]: the transmittance past it is
    /// exp(-σ (b - a)), so the colour is `c (1 - e) + bg e` with `e = exp(-σ (b - a))`.
    #[test]
    fn constant_slab_matches_analytic_transmittance() {
        let n = 1000;
        let far = 4.0f32;
        let (a, b, sig) = (1.0f32, 2.5f32, 0.8f32);
        let t: Vec<f32> = (0..n).map(|i| i as f32 * far / n as f32).collect();
        let sigma: Vec<f32> = t
            .iter()
            .map(|&x| if x >= a && x < b { sig } else { 0.0 })
            .collect();
        let red = vec![1.0f32; n];
        let zero = vec![0.0f32; n];
        let mut w = vec![0.0; n];
        let out = render_ray(
            &t,
            far,
            &sigma,
            [&red, &zero, &zero],
            [0.0, 0.0, 1.0],
            &mut w,
        );
        let e = (-sig * (b - a)).exp();
        assert!(
            (out.rgb[0] - (1.0 - e)).abs() < 1e-4,
            "{:?} vs {}",
            out.rgb,
            1.0 - e
        );
        assert!((out.rgb[2] - e).abs() < 1e-4);
        assert!((out.opacity - (1.0 - e)).abs() < 1e-4);
        // Expected depth of the slab part: ∫ t σ e^{-σ(t-a)} dt over [a, b].
        let depth_slab = (a + 1.0 / sig) - (b + 1.0 / sig) * e;
        assert!(
            (out.depth - (depth_slab + e * far)).abs() < 2e-3,
            "{} vs {}",
            out.depth,
            depth_slab + e * far
        );
    }

    #[test]
    fn gradient_matches_finite_differences() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 12;
        let far = 5.0f32;
        let mut t: Vec<f32> = (0..n).map(|_| rng.random_range(1.0..far)).collect();
        t.sort_by(f32::total_cmp);
        let sigma: Vec<f32> = (0..n).map(|_| rng.random_range(0.0..3.0)).collect();
        let rgb: Vec<Vec<f32>> = (0..3)
            .map(|_| (0..n).map(|_| rng.random::<f32>()).collect())
            .collect();
        let bg = [0.3f32, 0.9, 0.5];
        let g = [0.7f32, -1.1, 0.4];
        let loss = |s: &[f32], c: &[Vec<f32>]| {
            let mut w = vec![0.0; n];
            let o = render_ray(&t, far, s, [&c[0], &c[1], &c[2]], bg, &mut w);
            (g[0] * o.rgb[0] + g[1] * o.rgb[1] + g[2] * o.rgb[2]) as f64
        };
        let mut w = vec![0.0; n];
        render_ray(&t, far, &sigma, [&rgb[0], &rgb[1], &rgb[2]], bg, &mut w);
        let mut ds = vec![0.0; n];
        let mut dc = vec![vec![0.0f32; n]; 3];
        let [d0, d1, d2] = &mut dc[..] else {
            unreachable!()
        };
        render_ray_backward(
            &t,
            far,
            [&rgb[0], &rgb[1], &rgb[2]],
            bg,
            &w,
            g,
            &mut ds,
            [d0, d1, d2],
        );
        let h = 1e-2f32;
        for i in 0..n {
            let mut sp = sigma.clone();
            sp[i] += h;
            let mut sm = sigma.clone();
            sm[i] -= h;
            let fd = (loss(&sp, &rgb) - loss(&sm, &rgb)) / (2.0 * h as f64);
            assert!(
                (fd - ds[i] as f64).abs() < 2e-3,
                "dσ[{i}]: {} vs fd {fd}",
                ds[i]
            );
            for c in 0..3 {
                let mut cp = rgb.clone();
                cp[c][i] += h;
                let mut cm = rgb.clone();
                cm[c][i] -= h;
                let fd = (loss(&sigma, &cp) - loss(&sigma, &cm)) / (2.0 * h as f64);
                assert!(
                    (fd - dc[c][i] as f64).abs() < 1e-3,
                    "dc[{c}][{i}]: {} vs fd {fd}",
                    dc[c][i]
                );
            }
        }
    }
}
