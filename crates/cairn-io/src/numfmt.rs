//! Numbers as COLMAP's text files write them: C++ streams at precision 17, i.e. C's `%.17g`.

use std::fmt::Write;

/// `x` formatted like C's `printf("%.17g", x)`: 17 significant digits, fixed or scientific notation by
/// the exponent, trailing zeros removed. Every finite `f64` parses back to itself.
pub fn fmt_g17(x: f64) -> String {
    let mut s = String::with_capacity(24);
    push_g17(&mut s, x);
    s
}

/// [`fmt_g17`] appended to `out`, without allocating (writers call it for every number).
pub fn push_g17(out: &mut String, x: f64) {
    const P: i32 = 17;
    if !x.is_finite() {
        out.push_str(if x.is_nan() {
            "nan"
        } else if x > 0.0 {
            "inf"
        } else {
            "-inf"
        });
        return;
    }
    if x == 0.0 {
        out.push_str(if x.is_sign_negative() { "-0" } else { "0" });
        return;
    }
    // One correctly rounded conversion to P significant digits; its exponent decides the notation, and the
    // fixed form is laid out from the same digits.
    let mut sci = StackStr::new();
    let _ = write!(sci, "{:.*e}", (P - 1) as usize, x);
    let (mantissa, exp) = sci.as_str().split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let (negative, mantissa) = match mantissa.strip_prefix('-') {
        Some(m) => (true, m),
        None => (false, mantissa),
    };
    if negative {
        out.push('-');
    }
    if (-4..P).contains(&exp) {
        // The P digits without the point, the last nonzero one kept.
        let mut digits = [0u8; P as usize];
        for (d, c) in digits
            .iter_mut()
            .zip(mantissa.bytes().filter(u8::is_ascii_digit))
        {
            *d = c;
        }
        let last = digits.iter().rposition(|&d| d != b'0').unwrap_or(0);
        let push = |out: &mut String, ds: &[u8]| ds.iter().for_each(|&d| out.push(d as char));
        if exp >= 0 {
            let int_len = exp as usize + 1;
            push(out, &digits[..int_len]);
            if last >= int_len {
                out.push('.');
                push(out, &digits[int_len..=last]);
            }
        } else {
            out.push_str("0.");
            for _ in 0..(-exp - 1) {
                out.push('0');
            }
            push(out, &digits[..=last]);
        }
    } else {
        out.push_str(trim_zeros(mantissa));
        out.push('e');
        out.push(if exp < 0 { '-' } else { '+' });
        let e = exp.unsigned_abs();
        if e < 10 {
            out.push('0');
        }
        let _ = write!(out, "{e}");
    }
}

/// A fixed buffer that `write!` fills; every `%.17g` form fits in 32 bytes.
struct StackStr {
    buf: [u8; 40],
    len: usize,
}

impl StackStr {
    fn new() -> Self {
        Self {
            buf: [0; 40],
            len: 0,
        }
    }
    fn as_str(&self) -> &str {
        // Only whole `&str`s are ever copied in, so the bytes are UTF-8.
        std::str::from_utf8(&self.buf[..self.len]).unwrap_or("")
    }
}

impl Write for StackStr {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let end = self.len + s.len();
        if end > self.buf.len() {
            return Err(std::fmt::Error);
        }
        self.buf[self.len..end].copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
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
