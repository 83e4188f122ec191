//! Robust losses ρ(s) of the squared residual norm `s = |r|²` (in px²), as in Ceres: the cost of a residual
//! is `½ ρ(s)` and the trivial loss is `ρ(s) = s`.

use std::fmt;
use std::str::FromStr;

use crate::OptimError;

/// A robust loss with its scale `a` in pixels: residuals much larger than `a` are down-weighted.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Loss {
    /// `ρ(s) = s`: plain least squares.
    #[default]
    Trivial,
    /// `ρ(s) = s` for `s ≤ a²`, `2 a √s − a²` beyond: quadratic near zero, linear in |r| far out.
    Huber { scale_px: f64 },
    /// `ρ(s) = a² log(1 + s / a²)`: grows only logarithmically, for data with many outliers.
    Cauchy { scale_px: f64 },
    /// `ρ(s) = 2 a² (√(1 + s / a²) − 1)`: a smooth Huber.
    SoftL1 { scale_px: f64 },
}

/// ρ' is kept above this so that a far outlier still has a (tiny) positive weight and the normal
/// equations stay positive definite (Ceres does the same).
const MIN_RHO1: f64 = f64::MIN_POSITIVE;

impl Loss {
    /// `[ρ(s), ρ'(s), ρ''(s)]` for a squared residual norm `s ≥ 0` in px².
    #[inline]
    pub fn evaluate(&self, s: f64) -> [f64; 3] {
        match *self {
            Loss::Trivial => [s, 1.0, 0.0],
            Loss::Huber { scale_px: a } => {
                let b = a * a;
                if s > b {
                    let r = s.sqrt();
                    let rho1 = (a / r).max(MIN_RHO1);
                    [2.0 * a * r - b, rho1, -rho1 / (2.0 * s)]
                } else {
                    [s, 1.0, 0.0]
                }
            }
            Loss::Cauchy { scale_px: a } => {
                let b = a * a;
                let c = 1.0 / b;
                let sum = 1.0 + s * c;
                let inv = 1.0 / sum;
                // ln_1p keeps the precision of small residuals, where ln(1 + x) would round x away.
                [b * (s * c).ln_1p(), inv.max(MIN_RHO1), -c * inv * inv]
            }
            Loss::SoftL1 { scale_px: a } => {
                let b = a * a;
                let c = 1.0 / b;
                let sum = 1.0 + s * c;
                let tmp = sum.sqrt();
                let rho1 = (1.0 / tmp).max(MIN_RHO1);
                // √(1 + x) − 1 = x / (√(1 + x) + 1), without the cancellation for small x.
                [
                    2.0 * b * (s * c) / (tmp + 1.0),
                    rho1,
                    -(c * rho1) / (2.0 * sum),
                ]
            }
        }
    }

    /// `ρ(s)` alone.
    #[inline]
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            Loss::Trivial => s,
            _ => self.evaluate(s)[0],
        }
    }

    /// The scale in pixels (`None` for the trivial loss).
    pub fn scale_px(&self) -> Option<f64> {
        match *self {
            Loss::Trivial => None,
            Loss::Huber { scale_px } | Loss::Cauchy { scale_px } | Loss::SoftL1 { scale_px } => {
                Some(scale_px)
            }
        }
    }

    /// Errors unless the scale is finite and positive.
    pub fn validate(&self) -> Result<(), OptimError> {
        match self.scale_px() {
            Some(a) if !(a.is_finite() && a > 0.0) => Err(OptimError::BadLoss(self.to_string())),
            _ => Ok(()),
        }
    }
}

impl fmt::Display for Loss {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Loss::Trivial => f.write_str("none"),
            Loss::Huber { scale_px } => write!(f, "huber:{scale_px}"),
            Loss::Cauchy { scale_px } => write!(f, "cauchy:{scale_px}"),
            Loss::SoftL1 { scale_px } => write!(f, "soft_l1:{scale_px}"),
        }
    }
}

impl FromStr for Loss {
    type Err = OptimError;

    /// `none` (or `trivial`), `huber:S`, `cauchy:S`, `soft_l1:S` (or `softl1:S`), the scale `S` in pixels;
    /// a loss without `:S` has scale 1 px.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let bad = || OptimError::BadLoss(text.to_owned());
        let lower = text.trim().to_ascii_lowercase();
        let (name, scale) = match lower.split_once(':') {
            Some((n, s)) => (n, s.trim().parse::<f64>().map_err(|_| bad())?),
            None => (lower.as_str(), 1.0),
        };
        let loss = match name.trim() {
            "none" | "trivial" => Loss::Trivial,
            "huber" => Loss::Huber { scale_px: scale },
            "cauchy" => Loss::Cauchy { scale_px: scale },
            "soft_l1" | "softl1" | "soft-l1" => Loss::SoftL1 { scale_px: scale },
            _ => return Err(bad()),
        };
        loss.validate().map_err(|_| bad())?;
        Ok(loss)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_print() {
        assert_eq!("huber:1".parse::<Loss>(), Ok(Loss::Huber { scale_px: 1.0 }));
        assert_eq!(
            "Cauchy:2.5".parse::<Loss>(),
            Ok(Loss::Cauchy { scale_px: 2.5 })
        );
        assert_eq!(
            "soft_l1".parse::<Loss>(),
            Ok(Loss::SoftL1 { scale_px: 1.0 })
        );
        assert_eq!("none".parse::<Loss>(), Ok(Loss::Trivial));
        assert!("huber:0".parse::<Loss>().is_err());
        assert!("huber:-1".parse::<Loss>().is_err());
        assert!("huber:nan".parse::<Loss>().is_err());
        assert!("tukey:1".parse::<Loss>().is_err());
        for l in [
            Loss::Trivial,
            Loss::Huber { scale_px: 2.0 },
            Loss::SoftL1 { scale_px: 0.5 },
        ] {
            assert_eq!(l.to_string().parse::<Loss>(), Ok(l));
        }
    }

    #[test]
    fn derivatives_match_differences() {
        for loss in [
            Loss::Trivial,
            Loss::Huber { scale_px: 1.5 },
            Loss::Cauchy { scale_px: 1.5 },
            Loss::SoftL1 { scale_px: 1.5 },
        ] {
            for s in [0.01, 0.5, 1.0, 2.0, 3.0, 10.0, 100.0] {
                let h = 1e-5 * s;
                let [rho, d1, d2] = loss.evaluate(s);
                let num1 = (loss.rho(s + h) - loss.rho(s - h)) / (2.0 * h);
                let num2 = (loss.evaluate(s + h)[1] - loss.evaluate(s - h)[1]) / (2.0 * h);
                assert!((d1 - num1).abs() <= 1e-7 * (1.0 + d1.abs()), "{loss} {s}");
                assert!((d2 - num2).abs() <= 1e-6 * (1.0 + d2.abs()), "{loss} {s}");
                // Every loss is s near zero and below s beyond.
                assert!(rho <= s + 1e-12, "{loss} {s}");
            }
            let [rho0, d10, _] = loss.evaluate(1e-12);
            assert!(
                (rho0 - 1e-12).abs() < 1e-20 && (d10 - 1.0).abs() < 1e-9,
                "{loss}"
            );
        }
    }
}
