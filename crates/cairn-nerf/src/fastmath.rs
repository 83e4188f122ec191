//! Branch-free `exp`, `sigmoid` and `softplus` for the per-sample activations and the renderer.
//!
//! libm's `expf` is a call per element, so loops over a batch stay scalar; these are plain arithmetic and
//! bit operations, so the same loops vectorise. Relative error below 3·10⁻⁷ (a few f32 ulps), checked
//! against f64 in the tests.

const LOG2_E: f32 = std::f32::consts::LOG2_E;
// ln 2 split so that `k · LN2_HI` is exact for |k| < 2⁹.
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;
/// Adding and subtracting 1.5 · 2²³ rounds an f32 of magnitude below 2²² to the nearest integer.
const ROUND: f32 = 12_582_912.0;

/// `e^x`, with `x` clamped to [-87, 88] (the result stays a normal f32; `exp(-inf)` gives ~1.6e-38).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let k = (x * LOG2_E + ROUND) - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // e^r on |r| ≤ ln2/2: Taylor to degree 7 (truncation below 2·10⁻⁸ relative).
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r / 5040.0))))));
    let scale = f32::from_bits(((k as i32 + 127) as u32) << 23);
    p * scale
}

/// `1 / (1 + e^-x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `ln(1 + e^x)`, as `max(x, 0) + ln(1 + e^-|x|)` so that neither side overflows.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + ln_1p_unit(exp(-x.abs()))
}

/// `ln(1 + e)` for `e` in [0, 1]: `2 atanh(s)` with `s = e / (2 + e) ≤ 1/3`, odd series to `s¹³`.
#[inline(always)]
fn ln_1p_unit(e: f32) -> f32 {
    let s = e / (2.0 + e);
    let s2 = s * s;
    let p = 1.0
        + s2 * (1.0 / 3.0
            + s2 * (1.0 / 5.0
                + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0 + s2 * (1.0 / 11.0 + s2 / 13.0)))));
    2.0 * s * p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> impl Iterator<Item = f32> {
        (0..=400_000).map(|i| -86.0 + i as f32 * (174.0 / 400_000.0))
    }

    #[test]
    fn exp_is_within_a_few_ulps() {
        let mut worst = 0.0f64;
        for x in grid() {
            let want = (x as f64).exp();
            let rel = ((exp(x) as f64 - want) / want).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 3e-7, "worst relative error {worst:e}");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(f32::NEG_INFINITY) >= 0.0 && exp(f32::NEG_INFINITY) < 1e-37);
        assert!(exp(1000.0).is_finite());
    }

    #[test]
    fn sigmoid_and_softplus_match_f64() {
        let (mut ws, mut wp) = (0.0f64, 0.0f64);
        for x in grid().map(|x| x * 0.4) {
            let xd = x as f64;
            let s = 1.0 / (1.0 + (-xd).exp());
            ws = ws.max(((sigmoid(x) as f64 - s) / s).abs());
            let sp = xd.max(0.0) + (-xd.abs()).exp().ln_1p();
            wp = wp.max(((softplus(x) as f64 - sp) / sp.max(1e-30)).abs());
        }
        assert!(ws < 5e-7, "sigmoid worst relative error {ws:e}");
        assert!(wp < 5e-7, "softplus worst relative error {wp:e}");
    }
}
