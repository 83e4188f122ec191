//! Charts as inline SVG for the report: crisp at any zoom, selectable text, a tooltip on every bar and
//! cell (`<title>`), and no script. Colours follow [`crate::PALETTE`].

use std::fmt::Write as _;

use super::escape;
use crate::chart::ticks;
use crate::{PALETTE, turbo};

fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// A number as a person reads it: counts whole, others to 3 significant digits, thousands apart.
pub fn fmt_num(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    let a = v.abs();
    if a >= 1000.0 {
        let s = format!("{:.0}", v.abs());
        let mut out = String::new();
        for (i, ch) in s.chars().enumerate() {
            if i > 0 && (s.len() - i) % 3 == 0 {
                out.push(',');
            }
            out.push(ch);
        }
        if v < 0.0 { format!("-{out}") } else { out }
    } else if a >= 100.0 || v.fract() == 0.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// One bar of [`bar_chart`].
pub struct Bar {
    pub label: String,
    pub value: f64,
    /// Shown after the value ("re-used").
    pub note: String,
}

/// Horizontal bars, one per label, with the value (and `unit`) at the end of each.
pub fn bar_chart(title: &str, bars: &[Bar], unit: &str) -> String {
    let label_w = 170.0;
    let w = 640.0;
    let row = 22.0;
    let h = 30.0 + row * bars.len() as f64 + 8.0;
    let max = bars
        .iter()
        .map(|b| b.value)
        .fold(0.0f64, f64::max)
        .max(1e-12);
    let plot_w = w - label_w - 130.0;
    let mut s = svg_open(w, h, title);
    for (i, b) in bars.iter().enumerate() {
        let y = 30.0 + row * i as f64;
        let bw = (b.value.max(0.0) / max * plot_w).max(1.0);
        let note = if b.note.is_empty() {
            String::new()
        } else {
            format!(" ({})", escape(&b.note))
        };
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" class=\"lbl\">{}</text>\
             <rect x=\"{label_w}\" y=\"{:.1}\" width=\"{bw:.1}\" height=\"{:.1}\" fill=\"{}\"><title>{}: {} {unit}{note}</title></rect>\
             <text x=\"{:.1}\" y=\"{:.1}\" class=\"val\">{} {unit}{note}</text>",
            label_w - 6.0,
            y + 14.0,
            escape(&b.label),
            y + 3.0,
            row - 6.0,
            hex(PALETTE[0]),
            escape(&b.label),
            fmt_num(b.value),
            label_w + bw + 5.0,
            y + 14.0,
            fmt_num(b.value),
        );
    }
    s.push_str("</svg></figure>");
    s
}

/// A histogram of `values` over `bins` equal bins from the smallest to `max` (larger values go in the
/// last bin, which says so).
pub fn histogram(
    title: &str,
    x_label: &str,
    values: &[f64],
    bins: usize,
    max: Option<f64>,
) -> String {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let (w, h) = (640.0, 260.0);
    let mut s = svg_open(w, h, title);
    if finite.is_empty() || bins == 0 {
        s.push_str("<text x=\"20\" y=\"60\" class=\"lbl\">no values</text></svg></figure>");
        return s;
    }
    let lo = finite
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let data_max = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let hi = max.unwrap_or(data_max).max(lo + 1e-9);
    let mut counts = vec![0usize; bins];
    for v in &finite {
        let k = (((v - lo) / (hi - lo)) * bins as f64).floor();
        counts[(k.max(0.0) as usize).min(bins - 1)] += 1;
    }
    let (l, r, t, b) = (60.0, 20.0, 30.0, 40.0);
    let (pw, ph) = (w - l - r, h - t - b);
    let cmax = *counts.iter().max().unwrap_or(&1) as f64;
    axes(
        &mut s,
        l,
        t,
        pw,
        ph,
        (lo, hi),
        (0.0, cmax),
        x_label,
        "count",
    );
    let bw = pw / bins as f64;
    for (k, &c) in counts.iter().enumerate() {
        let bh = c as f64 / cmax.max(1.0) * ph;
        let a = lo + (hi - lo) * k as f64 / bins as f64;
        let z = lo + (hi - lo) * (k + 1) as f64 / bins as f64;
        let last = if k + 1 == bins && data_max > hi {
            " and more"
        } else {
            ""
        };
        let _ = write!(
            s,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{bh:.1}\" fill=\"{}\"><title>{}–{}{last}: {c}</title></rect>",
            l + bw * k as f64 + 0.5,
            t + ph - bh,
            (bw - 1.0).max(0.5),
            hex(PALETTE[0]),
            fmt_num(a),
            fmt_num(z),
        );
    }
    s.push_str("</svg></figure>");
    s
}

/// A series of [`line_chart`].
pub struct Line {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Lines over shared axes, with a legend; points on their own (one per series) get a marker.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, lines: &[Line]) -> String {
    let (w, h) = (640.0, 300.0);
    let mut s = svg_open(w, h, title);
    let pts = lines
        .iter()
        .flat_map(|l| l.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        s.push_str("<text x=\"20\" y=\"60\" class=\"lbl\">no values</text></svg></figure>");
        return s;
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let (l, r, t, b) = (60.0, 20.0, 30.0, 40.0);
    let (pw, ph) = (w - l - r, h - t - b);
    axes(&mut s, l, t, pw, ph, (x0, x1), (y0, y1), x_label, y_label);
    let sx = |x: f64| l + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| t + ph - (y - y0) / (y1 - y0) * ph;
    for (i, line) in lines.iter().enumerate() {
        let c = hex(PALETTE[i % PALETTE.len()]);
        let finite: Vec<_> = line
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        if finite.len() == 1 {
            let p = finite[0];
            let _ = write!(
                s,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"4\" fill=\"{c}\"><title>{}: {}</title></circle>",
                sx(p.0),
                sy(p.1),
                escape(&line.name),
                fmt_num(p.1)
            );
        } else if finite.len() > 1 {
            let mut d = String::new();
            for (k, p) in finite.iter().enumerate() {
                let _ = write!(
                    d,
                    "{}{:.1},{:.1}",
                    if k == 0 { "M" } else { " L" },
                    sx(p.0),
                    sy(p.1)
                );
            }
            let _ = write!(
                s,
                "<path d=\"{d}\" fill=\"none\" stroke=\"{c}\" stroke-width=\"1.8\"><title>{}</title></path>",
                escape(&line.name)
            );
        }
        let _ = write!(
            s,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"12\" height=\"3\" fill=\"{c}\"/><text x=\"{:.1}\" y=\"{:.1}\" class=\"lbl\">{}</text>",
            l + 10.0,
            t + 8.0 + 16.0 * i as f64,
            l + 26.0,
            t + 12.0 + 16.0 * i as f64,
            escape(&line.name)
        );
    }
    s.push_str("</svg></figure>");
    s
}

/// A symmetric `n × n` matrix (row-major) as a heat map with a tooltip per cell; zero cells stay blank.
/// Past 160 labels the cells get too small to point at and only the colours are drawn.
pub fn heat_map(title: &str, labels: &[String], values: &[f64], value_name: &str) -> String {
    let n = labels.len();
    let size = 520.0;
    let cell = size / n.max(1) as f64;
    // Rows are named where the names fit beside them (columns are in the same order).
    let named = n <= 48;
    let (l, t) = (if named { 120.0 } else { 10.0 }, 30.0);
    let mut s = svg_open(size + l + 90.0, size + t + 10.0, title);
    let max = values.iter().copied().fold(0.0f64, f64::max).max(1e-12);
    let tooltips = n <= 160;
    if named {
        for (i, name) in labels.iter().enumerate() {
            let short: String = if name.chars().count() > 20 {
                let tail: String = name
                    .chars()
                    .rev()
                    .take(19)
                    .collect::<Vec<_>>()
                    .into_iter()
                    .rev()
                    .collect();
                format!("…{tail}")
            } else {
                name.clone()
            };
            let _ = write!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" class=\"tick\" font-size=\"{:.1}\">{}</text>",
                l - 4.0,
                t + cell * (i as f64 + 0.5) + cell.min(11.0) * 0.35,
                cell.min(11.0),
                escape(&short)
            );
        }
    }
    let _ = write!(
        s,
        "<rect x=\"{l}\" y=\"{t}\" width=\"{size}\" height=\"{size}\" fill=\"#f4f4f4\"/>"
    );
    for i in 0..n {
        for j in 0..n {
            let v = values.get(i * n + j).copied().unwrap_or(0.0);
            if v <= 0.0 {
                continue;
            }
            let c = hex(turbo((v / max) as f32));
            let _ = write!(
                s,
                "<rect x=\"{:.2}\" y=\"{:.2}\" width=\"{:.2}\" height=\"{:.2}\" fill=\"{c}\">",
                l + cell * j as f64,
                t + cell * i as f64,
                cell + 0.05,
                cell + 0.05
            );
            if tooltips {
                let _ = write!(
                    s,
                    "<title>{} – {}: {} {value_name}</title>",
                    escape(&labels[i]),
                    escape(&labels[j]),
                    fmt_num(v)
                );
            }
            s.push_str("</rect>");
        }
    }
    // The colour scale.
    let bx = l + size + 20.0;
    for k in 0..50 {
        let f = 1.0 - k as f64 / 49.0;
        let _ = write!(
            s,
            "<rect x=\"{bx}\" y=\"{:.1}\" width=\"14\" height=\"{:.1}\" fill=\"{}\"/>",
            t + size * k as f64 / 50.0,
            size / 50.0 + 0.5,
            hex(turbo(f as f32))
        );
    }
    let _ = write!(
        s,
        "<text x=\"{:.1}\" y=\"{:.1}\" class=\"lbl\">{}</text><text x=\"{:.1}\" y=\"{:.1}\" class=\"lbl\">0</text>",
        bx + 18.0,
        t + 10.0,
        fmt_num(max),
        bx + 18.0,
        t + size
    );
    s.push_str("</svg></figure>");
    s
}

fn svg_open(w: f64, h: f64, title: &str) -> String {
    format!(
        "<figure class=\"chart\"><svg viewBox=\"0 0 {w} {h}\" width=\"{w}\" height=\"{h}\" role=\"img\" aria-label=\"{t}\">\
         <text x=\"{:.1}\" y=\"18\" text-anchor=\"middle\" class=\"ttl\">{t}</text>",
        w / 2.0,
        t = escape(title)
    )
}

#[allow(clippy::too_many_arguments)]
fn axes(
    s: &mut String,
    l: f64,
    t: f64,
    pw: f64,
    ph: f64,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    x_label: &str,
    y_label: &str,
) {
    let _ = write!(
        s,
        "<path d=\"M{l},{t} V{:.1} H{:.1}\" fill=\"none\" stroke=\"#555\"/>",
        t + ph,
        l + pw
    );
    for (v, label) in ticks(x0, x1) {
        let x = l + (v - x0) / (x1 - x0) * pw;
        let _ = write!(
            s,
            "<path d=\"M{x:.1},{:.1} v4\" stroke=\"#555\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\" class=\"tick\">{label}</text>",
            t + ph,
            t + ph + 15.0
        );
    }
    for (v, label) in ticks(y0, y1) {
        let y = t + ph - (v - y0) / (y1 - y0) * ph;
        let _ = write!(
            s,
            "<path d=\"M{:.1},{y:.1} h4\" stroke=\"#555\"/><path d=\"M{l},{y:.1} h{pw:.1}\" stroke=\"#eee\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" class=\"tick\">{label}</text>",
            l - 4.0,
            l - 6.0,
            y + 4.0
        );
    }
    let _ = write!(
        s,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" class=\"lbl\">{}</text>\
         <text x=\"14\" y=\"{:.1}\" text-anchor=\"middle\" class=\"lbl\" transform=\"rotate(-90 14 {:.1})\">{}</text>",
        l + pw / 2.0,
        t + ph + 33.0,
        escape(x_label),
        t + ph / 2.0,
        t + ph / 2.0,
        escape(y_label)
    );
}

/// A chart of the functions above with a caption under it.
pub fn caption(chart: String, caption: &str) -> String {
    let body = chart.strip_suffix("</figure>").unwrap_or(&chart);
    format!(
        "{body}<figcaption>{}</figcaption></figure>",
        escape(caption)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_well() {
        assert_eq!(fmt_num(1234567.0), "1,234,567");
        assert_eq!(fmt_num(12.345), "12.3");
        assert_eq!(fmt_num(0.4567), "0.457");
        assert_eq!(fmt_num(-2500.0), "-2,500");
    }

    #[test]
    fn charts_are_svg_with_their_values() {
        let b = bar_chart(
            "Stages",
            &[Bar {
                label: "features".into(),
                value: 2.5,
                note: String::new(),
            }],
            "s",
        );
        assert!(b.starts_with("<figure") && b.contains("features: 2.50 s"));
        let h = histogram(
            "Track length",
            "images",
            &[2.0, 2.0, 3.0, 9.0],
            4,
            Some(5.0),
        );
        // 9 goes in the last bin, which says it holds the larger values.
        assert!(h.contains("and more: 1"), "{h}");
        let m = heat_map(
            "Matches",
            &["a".into(), "b".into()],
            &[0.0, 5.0, 5.0, 0.0],
            "inliers",
        );
        assert_eq!(m.matches("a – b: 5 inliers").count(), 1);
        assert!(
            line_chart(
                "PSNR",
                "s",
                "dB",
                &[Line {
                    name: "val".into(),
                    points: vec![(1.0, 20.0)]
                }]
            )
            .contains("<circle")
        );
    }
}
