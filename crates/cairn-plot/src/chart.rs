//! Charts: axes with nice ticks, labels, a title, a legend, and scatter/line/segment/histogram series.

use image::RgbImage;

use crate::draw::{Rgb, Segment, draw_disc, draw_line, draw_text, text_width};

/// One data series of a chart, drawn in the order added.
#[derive(Clone, Debug)]
pub enum Series {
    Scatter {
        label: String,
        points: Vec<(f64, f64)>,
        color: Rgb,
        radius: f64,
    },
    Line {
        label: String,
        points: Vec<(f64, f64)>,
        color: Rgb,
        width: f64,
    },
    Segments {
        label: String,
        segments: Vec<Segment>,
        color: Rgb,
        width: f64,
    },
    /// Counts of `values` in equal bins over the chart's x range; several histograms share the bins and
    /// stand side by side within each bin.
    Histogram {
        label: String,
        values: Vec<f64>,
        color: Rgb,
    },
}

impl Series {
    fn label(&self) -> &str {
        match self {
            Series::Scatter { label, .. }
            | Series::Line { label, .. }
            | Series::Segments { label, .. }
            | Series::Histogram { label, .. } => label,
        }
    }
    fn color(&self) -> Rgb {
        match self {
            Series::Scatter { color, .. }
            | Series::Line { color, .. }
            | Series::Segments { color, .. }
            | Series::Histogram { color, .. } => *color,
        }
    }
}

/// A chart, built up and then rendered to an image.
#[derive(Clone, Debug)]
pub struct Chart {
    width: u32,
    height: u32,
    title: String,
    x_label: String,
    y_label: String,
    series: Vec<Series>,
    equal_aspect: bool,
    x_range: Option<(f64, f64)>,
    bins: usize,
}

const LEFT: u32 = 90;
const RIGHT: u32 = 24;
const TOP: u32 = 56;
const BOTTOM: u32 = 64;
const INK: Rgb = [0, 0, 0];
const GRID: Rgb = [225, 225, 225];

impl Chart {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width: width.max(LEFT + RIGHT + 40),
            height: height.max(TOP + BOTTOM + 40),
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            series: Vec::new(),
            equal_aspect: false,
            x_range: None,
            bins: 30,
        }
    }
    pub fn title(mut self, t: impl Into<String>) -> Self {
        self.title = t.into();
        self
    }
    pub fn x_label(mut self, t: impl Into<String>) -> Self {
        self.x_label = t.into();
        self
    }
    pub fn y_label(mut self, t: impl Into<String>) -> Self {
        self.y_label = t.into();
        self
    }
    /// One unit is as long on both axes (for views of a scene).
    pub fn equal_aspect(mut self) -> Self {
        self.equal_aspect = true;
        self
    }
    /// Fixes the x range (histograms: the range the bins cover).
    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some((lo, hi));
        self
    }
    pub fn bins(mut self, n: usize) -> Self {
        self.bins = n.max(1);
        self
    }
    pub fn scatter(
        mut self,
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        color: Rgb,
    ) -> Self {
        self.series.push(Series::Scatter {
            label: label.into(),
            points,
            color,
            radius: 2.0,
        });
        self
    }
    pub fn line(mut self, label: impl Into<String>, points: Vec<(f64, f64)>, color: Rgb) -> Self {
        self.series.push(Series::Line {
            label: label.into(),
            points,
            color,
            width: 1.5,
        });
        self
    }
    pub fn segments(
        mut self,
        label: impl Into<String>,
        segments: Vec<Segment>,
        color: Rgb,
    ) -> Self {
        self.series.push(Series::Segments {
            label: label.into(),
            segments,
            color,
            width: 1.5,
        });
        self
    }
    pub fn histogram(mut self, label: impl Into<String>, values: Vec<f64>, color: Rgb) -> Self {
        self.series.push(Series::Histogram {
            label: label.into(),
            values,
            color,
        });
        self
    }
    pub fn push(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    fn finite(p: &(f64, f64)) -> bool {
        p.0.is_finite() && p.1.is_finite()
    }

    /// The x range the histograms' bins cover.
    fn hist_range(&self) -> Option<(f64, f64)> {
        if let Some(r) = self.x_range {
            return Some(r);
        }
        let vals = self.series.iter().filter_map(|s| match s {
            Series::Histogram { values, .. } => {
                Some(values.iter().copied().filter(|v| v.is_finite()))
            }
            _ => None,
        });
        let (lo, hi) = vals
            .flatten()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                (l.min(v), h.max(v))
            });
        if lo > hi {
            None
        } else if hi > lo {
            Some((lo, hi))
        } else {
            Some((lo - 0.5, hi + 0.5))
        }
    }

    fn hist_counts(&self, range: (f64, f64)) -> Vec<Vec<usize>> {
        let width = (range.1 - range.0) / self.bins as f64;
        self.series
            .iter()
            .filter_map(|s| match s {
                Series::Histogram { values, .. } => {
                    let mut counts = vec![0usize; self.bins];
                    for v in values
                        .iter()
                        .filter(|v| v.is_finite() && **v >= range.0 && **v <= range.1)
                    {
                        let b = (((v - range.0) / width) as usize).min(self.bins - 1);
                        counts[b] += 1;
                    }
                    Some(counts)
                }
                _ => None,
            })
            .collect()
    }

    /// The data bounds of every series (histograms: bins × counts).
    fn bounds(&self) -> (f64, f64, f64, f64) {
        let mut b = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let mut add = |p: (f64, f64)| {
            if Self::finite(&p) {
                b = (b.0.min(p.0), b.1.max(p.0), b.2.min(p.1), b.3.max(p.1));
            }
        };
        for s in &self.series {
            match s {
                Series::Scatter { points, .. } | Series::Line { points, .. } => {
                    points.iter().for_each(|p| add(*p))
                }
                Series::Segments { segments, .. } => segments.iter().for_each(|(p, q)| {
                    add(*p);
                    add(*q)
                }),
                Series::Histogram { .. } => {}
            }
        }
        if let Some(range) = self.hist_range() {
            let max = self
                .hist_counts(range)
                .iter()
                .flatten()
                .copied()
                .max()
                .unwrap_or(0);
            add((range.0, 0.0));
            add((range.1, max.max(1) as f64 * 1.08));
        }
        if let Some((lo, hi)) = self.x_range {
            b.0 = lo;
            b.1 = hi;
        }
        // No finite data at all (the bounds stayed at ±∞ or NaN).
        if b.0.partial_cmp(&b.1).is_none_or(|o| o.is_gt()) {
            return (0.0, 1.0, 0.0, 1.0);
        }
        let has_hist = self
            .series
            .iter()
            .any(|s| matches!(s, Series::Histogram { .. }));
        let pad = |lo: f64, hi: f64, f: f64| {
            let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
            (lo - f * span, hi + f * span)
        };
        let (x0, x1) = if self.x_range.is_some() {
            (b.0, b.1)
        } else {
            pad(b.0, b.1, 0.04)
        };
        let (y0, y1) = if has_hist {
            (0.0, b.3)
        } else {
            pad(b.2, b.3, 0.04)
        };
        (x0, x1, y0, y1)
    }

    pub fn render(&self) -> RgbImage {
        let mut img = RgbImage::from_pixel(self.width, self.height, image::Rgb([255, 255, 255]));
        let (pw, ph) = (
            (self.width - LEFT - RIGHT) as f64,
            (self.height - TOP - BOTTOM) as f64,
        );
        let (mut x0, mut x1, mut y0, mut y1) = self.bounds();
        if self.equal_aspect {
            // Widen the narrower range so a unit has the same length in pixels on both axes.
            let (sx, sy) = ((x1 - x0) / pw, (y1 - y0) / ph);
            if sx > sy {
                let c = 0.5 * (y0 + y1);
                (y0, y1) = (c - 0.5 * sx * ph, c + 0.5 * sx * ph);
            } else {
                let c = 0.5 * (x0 + x1);
                (x0, x1) = (c - 0.5 * sy * pw, c + 0.5 * sy * pw);
            }
        }
        let to_px = |p: (f64, f64)| {
            (
                LEFT as f64 + (p.0 - x0) / (x1 - x0) * pw,
                TOP as f64 + (y1 - p.1) / (y1 - y0) * ph,
            )
        };
        let (left, top, right, bottom) =
            (LEFT as f64, TOP as f64, LEFT as f64 + pw, TOP as f64 + ph);

        // Grid and tick labels.
        for (v, label) in ticks(x0, x1) {
            let (px, _) = to_px((v, y0));
            draw_line(&mut img, (px, top), (px, bottom), 1.0, GRID);
            draw_line(&mut img, (px, bottom), (px, bottom + 5.0), 1.0, INK);
            let w = text_width(&label, 1) as f64;
            draw_text(
                &mut img,
                (px - 0.5 * w) as i64,
                bottom as i64 + 9,
                &label,
                1,
                INK,
            );
        }
        for (v, label) in ticks(y0, y1) {
            let (_, py) = to_px((x0, v));
            draw_line(&mut img, (left, py), (right, py), 1.0, GRID);
            draw_line(&mut img, (left - 5.0, py), (left, py), 1.0, INK);
            let w = text_width(&label, 1) as i64;
            draw_text(&mut img, left as i64 - 9 - w, py as i64 - 4, &label, 1, INK);
        }

        // Data, clipped to the plot area by drawing into a sub-image.
        let mut plot = RgbImage::from_fn(pw as u32, ph as u32, |x, y| {
            *img.get_pixel(x + LEFT, y + TOP)
        });
        let local = |p: (f64, f64)| {
            let (x, y) = to_px(p);
            (x - left, y - top)
        };
        let hist_range = self.hist_range();
        let counts = hist_range.map(|r| self.hist_counts(r)).unwrap_or_default();
        let num_hist = counts.len().max(1);
        let mut hist_k = 0;
        for s in &self.series {
            match s {
                Series::Scatter {
                    points,
                    color,
                    radius,
                    ..
                } => {
                    for p in points.iter().filter(|p| Self::finite(p)) {
                        let (x, y) = local(*p);
                        draw_disc(&mut plot, x, y, *radius, *color);
                    }
                }
                Series::Line {
                    points,
                    color,
                    width,
                    ..
                } => {
                    for w in points.windows(2) {
                        draw_line(&mut plot, local(w[0]), local(w[1]), *width, *color);
                    }
                }
                Series::Segments {
                    segments,
                    color,
                    width,
                    ..
                } => {
                    for (p, q) in segments {
                        draw_line(&mut plot, local(*p), local(*q), *width, *color);
                    }
                }
                Series::Histogram { color, .. } => {
                    let Some(range) = hist_range else { continue };
                    let bin_w = (range.1 - range.0) / self.bins as f64;
                    for (b, &count) in counts[hist_k].iter().enumerate() {
                        let lo = range.0 + bin_w * (b as f64 + hist_k as f64 / num_hist as f64);
                        let hi = lo + bin_w / num_hist as f64;
                        let (xa, ya) = local((lo, count as f64));
                        let (xb, yb) = local((hi, 0.0));
                        for y in ya.round().max(0.0) as u32..yb.round().min(ph) as u32 {
                            for x in xa.round().max(0.0) as u32
                                ..(xb.round() - 1.0).max(xa.round() + 1.0).min(pw) as u32
                            {
                                plot.put_pixel(x, y, image::Rgb(*color));
                            }
                        }
                    }
                    hist_k += 1;
                }
            }
        }
        image::imageops::replace(&mut img, &plot, LEFT as i64, TOP as i64);

        // Frame, title, axis labels.
        for (p, q) in [
            ((left, top), (right, top)),
            ((right, top), (right, bottom)),
            ((right, bottom), (left, bottom)),
            ((left, bottom), (left, top)),
        ] {
            draw_line(&mut img, p, q, 1.0, INK);
        }
        let tw = text_width(&self.title, 2) as i64;
        draw_text(
            &mut img,
            (self.width as i64 - tw) / 2,
            14,
            &self.title,
            2,
            INK,
        );
        let xw = text_width(&self.x_label, 1) as i64;
        draw_text(
            &mut img,
            LEFT as i64 + (pw as i64 - xw) / 2,
            bottom as i64 + 30,
            &self.x_label,
            1,
            INK,
        );
        // Rotated text is not worth its cost here: the y label sits above the axis.
        draw_text(&mut img, 8, TOP as i64 - 16, &self.y_label, 1, INK);

        self.draw_legend(&mut img, right as i64, top as i64);
        img
    }

    fn draw_legend(&self, img: &mut RgbImage, right: i64, top: i64) {
        let entries: Vec<&Series> = self
            .series
            .iter()
            .filter(|s| !s.label().is_empty())
            .collect();
        if entries.is_empty() {
            return;
        }
        let w = entries
            .iter()
            .map(|s| text_width(s.label(), 1))
            .max()
            .unwrap_or(0) as i64
            + 40;
        let h = entries.len() as i64 * 16 + 8;
        let (x0, y0) = (right - w - 8, top + 8);
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                    img.put_pixel(x as u32, y as u32, image::Rgb([255, 255, 255]));
                }
            }
        }
        let (x0f, y0f, x1f, y1f) = (x0 as f64, y0 as f64, (x0 + w) as f64, (y0 + h) as f64);
        for (p, q) in [
            ((x0f, y0f), (x1f, y0f)),
            ((x1f, y0f), (x1f, y1f)),
            ((x1f, y1f), (x0f, y1f)),
            ((x0f, y1f), (x0f, y0f)),
        ] {
            draw_line(img, p, q, 1.0, [120, 120, 120]);
        }
        for (k, s) in entries.iter().enumerate() {
            let y = y0 + 8 + k as i64 * 16;
            let c = s.color();
            match s {
                Series::Scatter { .. } => draw_disc(img, (x0 + 14) as f64, (y + 4) as f64, 3.0, c),
                _ => {
                    for dy in 0..6 {
                        for dx in 0..18 {
                            img.put_pixel((x0 + 6 + dx) as u32, (y + 1 + dy) as u32, image::Rgb(c));
                        }
                    }
                }
            }
            draw_text(img, x0 + 30, y, s.label(), 1, INK);
        }
    }
}

/// Ticks at 1, 2 or 5 × 10^k covering `[lo, hi]`, about six of them, with labels.
pub(crate) fn ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return Vec::new();
    }
    let raw = (hi - lo) / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    // The candidate closest to the raw step on a log scale.
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .min_by(|a, b| (a / raw).ln().abs().total_cmp(&(b / raw).ln().abs()))
        .unwrap_or(mag);
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10()).ceil() as usize
    };
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
            (v, format!("{v:.decimals$}"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice() {
        let t: Vec<String> = ticks(0.0, 10.0).into_iter().map(|(_, s)| s).collect();
        assert_eq!(t, ["0", "2", "4", "6", "8", "10"]);
        let t: Vec<String> = ticks(-0.013, 0.021).into_iter().map(|(_, s)| s).collect();
        assert_eq!(
            t,
            [
                "-0.010", "-0.005", "0.000", "0.005", "0.010", "0.015", "0.020"
            ]
        );
        assert!(ticks(1.0, 1.0).is_empty());
        assert!(ticks(f64::NAN, 1.0).is_empty());
    }
}
