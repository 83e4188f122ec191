//! Image metrics: PSNR and SSIM on row-major RGB `f32` images in `[0, 1]`.

/// `-10 log10(MSE)` over all pixels and channels.
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        / a.len().max(1) as f64;
    crate::model::psnr_from_mse(mse)
}

/// SSIM (Wang et al. 2004) with an 11×11 Gaussian window of σ = 1.5, `K1 = 0.01`, `K2 = 0.03`, over the
/// positions where the window fits, averaged over the channels — the setting NeRF papers report.
pub fn ssim(a: &[f32], b: &[f32], width: usize, height: usize) -> f64 {
    const R: usize = 5;
    let g: Vec<f64> = (0..=2 * R)
        .map(|i| (-((i as f64 - R as f64).powi(2)) / (2.0 * 1.5 * 1.5)).exp())
        .collect();
    let gs: f64 = g.iter().sum();
    let g: Vec<f64> = g.iter().map(|v| v / gs).collect();
    if width <= 2 * R || height <= 2 * R {
        return f64::NAN;
    }
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let (wo, ho) = (width - 2 * R, height - 2 * R);
    let mut total = 0.0;
    // Separable filtering of x, y, x², y², xy: horizontal pass into `h`, then vertical.
    let mut h = vec![[0.0f64; 5]; wo * height];
    for ch in 0..3 {
        for y in 0..height {
            for x in 0..wo {
                let mut s = [0.0f64; 5];
                for (k, &gk) in g.iter().enumerate() {
                    let i = (y * width + x + k) * 3 + ch;
                    let (p, q) = (a[i] as f64, b[i] as f64);
                    s[0] += gk * p;
                    s[1] += gk * q;
                    s[2] += gk * p * p;
                    s[3] += gk * q * q;
                    s[4] += gk * p * q;
                }
                h[y * wo + x] = s;
            }
        }
        let mut sum = 0.0;
        for y in 0..ho {
            for x in 0..wo {
                let mut s = [0.0f64; 5];
                for (k, &gk) in g.iter().enumerate() {
                    let v = h[(y + k) * wo + x];
                    for j in 0..5 {
                        s[j] += gk * v[j];
                    }
                }
                let (mx, my) = (s[0], s[1]);
                let (vx, vy, cxy) = (s[2] - mx * mx, s[3] - my * my, s[4] - mx * my);
                sum += ((2.0 * mx * my + c1) * (2.0 * cxy + c2))
                    / ((mx * mx + my * my + c1) * (vx + vy + c2));
            }
        }
        total += sum / (wo * ho) as f64;
    }
    total / 3.0
}
