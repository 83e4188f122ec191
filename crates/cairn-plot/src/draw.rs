//! Raster primitives on RGB images.

use image::RgbImage;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// A line segment between two points `(x, y)`.
pub type Segment = ((f64, f64), (f64, f64));

/// The embedded font's glyph size in pixels at scale 1.
const GLYPH: u32 = 8;

fn blend(img: &mut RgbImage, x: i64, y: i64, color: Rgb, alpha: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for (dst, src) in p.0.iter_mut().zip(color) {
        *dst = (*dst as f32 * (1.0 - alpha) + src as f32 * alpha).round() as u8;
    }
}

/// A filled disc of radius `r` pixels centred at `(cx, cy)`, with an anti-aliased rim.
pub fn draw_disc(img: &mut RgbImage, cx: f64, cy: f64, r: f64, color: Rgb) {
    let (x0, x1) = ((cx - r - 1.0).floor() as i64, (cx + r + 1.0).ceil() as i64);
    let (y0, y1) = ((cy - r - 1.0).floor() as i64, (cy + r + 1.0).ceil() as i64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
            let alpha = (r + 0.5 - d).clamp(0.0, 1.0) as f32;
            if alpha > 0.0 {
                blend(img, x, y, color, alpha);
            }
        }
    }
}

/// A line segment `width` pixels wide, anti-aliased (distance to the segment, sampled per pixel).
pub fn draw_line(img: &mut RgbImage, p0: (f64, f64), p1: (f64, f64), width: f64, color: Rgb) {
    if !(p0.0.is_finite() && p0.1.is_finite() && p1.0.is_finite() && p1.1.is_finite()) {
        return;
    }
    let half = 0.5 * width;
    let (dx, dy) = (p1.0 - p0.0, p1.1 - p0.1);
    let len2 = dx * dx + dy * dy;
    let (x0, x1) = (
        (p0.0.min(p1.0) - half - 1.0).floor(),
        (p0.0.max(p1.0) + half + 1.0).ceil(),
    );
    let (y0, y1) = (
        (p0.1.min(p1.1) - half - 1.0).floor(),
        (p0.1.max(p1.1) + half + 1.0).ceil(),
    );
    // Clip the box to the image so off-screen segments cost nothing.
    let x0 = x0.max(0.0) as i64;
    let y0 = y0.max(0.0) as i64;
    let x1 = x1.min(img.width() as f64) as i64;
    let y1 = y1.min(img.height() as f64) as i64;
    for y in y0..y1 {
        for x in x0..x1 {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            let t = if len2 > 0.0 {
                (((px - p0.0) * dx + (py - p0.1) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = ((px - p0.0 - t * dx).powi(2) + (py - p0.1 - t * dy).powi(2)).sqrt();
            let alpha = (half + 0.5 - d).clamp(0.0, 1.0) as f32;
            if alpha > 0.0 {
                blend(img, x, y, color, alpha);
            }
        }
    }
}

/// The width in pixels of `text` at `scale`.
pub fn text_width(text: &str, scale: u32) -> u32 {
    text.chars().count() as u32 * GLYPH * scale
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel `scale` × `scale` image pixels.
/// Characters outside ASCII are drawn as `?`.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: u32, color: Rgb) {
    let s = scale.max(1) as i64;
    for (k, ch) in text.chars().enumerate() {
        let code = if ch.is_ascii() {
            ch as usize
        } else {
            '?' as usize
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        let gx = x + k as i64 * GLYPH as i64 * s;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                // Bit 0 is the glyph's leftmost pixel.
                if bits >> col & 1 == 1 {
                    for dy in 0..s {
                        for dx in 0..s {
                            blend(img, gx + col * s + dx, y + row as i64 * s + dy, color, 1.0);
                        }
                    }
                }
            }
        }
    }
}

/// Images side by side, top-aligned, on a white background.
pub fn hstack(images: &[&RgbImage]) -> RgbImage {
    let width = images.iter().map(|i| i.width()).sum::<u32>().max(1);
    let height = images.iter().map(|i| i.height()).max().unwrap_or(1).max(1);
    let mut out = RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    let mut x = 0;
    for img in images {
        image::imageops::replace(&mut out, *img, x as i64, 0);
        x += img.width();
    }
    out
}

/// Two images side by side with a line per match from `(x, y)` in `a` to `(x, y)` in `b` (pixel
/// coordinates in Cairn's convention: the image corner is (0, 0)), coloured by `colors[i]`, and a
/// title bar on top.
pub fn draw_matches(
    a: &RgbImage,
    b: &RgbImage,
    matches: &[Segment],
    colors: &[Rgb],
    title: &str,
) -> RgbImage {
    let bar = 28;
    let pair = hstack(&[a, b]);
    let mut out = RgbImage::from_pixel(
        pair.width(),
        pair.height() + bar,
        image::Rgb([255, 255, 255]),
    );
    image::imageops::replace(&mut out, &pair, 0, bar as i64);
    draw_text(&mut out, 8, 6, title, 2, [0, 0, 0]);
    let off_b = a.width() as f64;
    for (i, (pa, pb)) in matches.iter().enumerate() {
        let color = colors.get(i).copied().unwrap_or([0, 200, 0]);
        let (xa, ya) = (pa.0, pa.1 + bar as f64);
        let (xb, yb) = (pb.0 + off_b, pb.1 + bar as f64);
        draw_line(&mut out, (xa, ya), (xb, yb), 1.0, color);
        draw_disc(&mut out, xa, ya, 2.0, color);
        draw_disc(&mut out, xb, yb, 2.0, color);
    }
    out
}
