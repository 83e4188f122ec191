//! Numbers as COLMAP's text files write them: C++ streams at precision 17, i.e. C's `%.17g`.

/// `x` formatted like C's `printf("%.17g", x)`: 17 significant digits, fixed or scientific notation by
/// the exponent, trailing zeros removed. Every finite `f64` parses back to itself.
pub fn fmt_g17(x: f64) -> String {
    const P: i32 = 17;
    if !x.is_finite() {
        return if x.is_nan() {
            "nan".into()
        } else if x > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        };
    }
    if x == 0.0 {
        return if x.is_sign_negative() { "-0" } else { "0" }.into();
    }
    // The exponent after rounding to P significant digits decides the notation.
    let sci = format!("{:.*e}", (P - 1) as usize, x);
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    if (-4..P).contains(&exp) {
        let fixed = format!("{:.*}", (P - 1 - exp) as usize, x);
        trim_zeros(&fixed).to_string()
    } else {
        let m = trim_zeros(mantissa);
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{m}e{sign}{:02}", exp.abs())
    }
}

fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::fmt_g17;

    #[test]
    fn matches_printf() {
        // Values and their `%.17g` as printed by glibc.
        let cases = [
            (531.1221, "531.12210000000005"),
            (558.6, "558.60000000000002"),
            (1.0, "1"),
            (-1.0, "-1"),
            (0.1, "0.10000000000000001"),
            (1e-5, "1.0000000000000001e-05"),
            (0.0001, "0.0001"),
            (1e17, "1e+17"),
            (1e16, "10000000000000000"),
            (123456789012345678.0, "1.2345678901234568e+17"),
            (-2.5e-300, "-2.5e-300"),
            (407.1925, "407.1925"),
            (0.0, "0"),
            (2793.0 / 766.0, "3.64621409921671"),
        ];
        for (x, want) in cases {
            assert_eq!(fmt_g17(x), want, "{x:e}");
        }
    }

    #[test]
    fn round_trips() {
        let mut x = 1.234_567_890_123_456_7e-12;
        for _ in 0..200 {
            let s = fmt_g17(x);
            assert_eq!(s.parse::<f64>().unwrap(), x, "{s}");
            assert_eq!(fmt_g17(-x).parse::<f64>().unwrap(), -x);
            x *= -7.3;
            x = x.abs();
        }
    }
}
