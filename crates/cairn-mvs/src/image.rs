//! Images as stereo reads them: grey levels in `[0, 1]` as `f32`, row-major, and their pyramids.

/// One grey image, row-major, values in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Gray {
    /// Rec. 601 luma of an RGB image (`width × height × 3` bytes).
    pub fn from_rgb(width: usize, height: usize, rgb: &[u8]) -> Self {
        debug_assert_eq!(rgb.len(), 3 * width * height);
        let data = rgb
            .chunks_exact(3)
            .map(|c| (0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32) / 255.0)
            .collect();
        Self {
            width,
            height,
            data,
        }
    }

    /// Half the size (rounded up), each pixel the mean of the 2×2 block it covers. Pixel `j` of the result
    /// is centred on the corner between pixels `2j` and `2j + 1`, so a camera scales by exactly 1/2.
    pub fn half(&self) -> Self {
        let (w, h) = (self.width.div_ceil(2), self.height.div_ceil(2));
        let mut data = vec![0.0; w * h];
        for (y, row) in data.chunks_exact_mut(w).enumerate() {
            let y0 = (2 * y).min(self.height - 1);
            let y1 = (2 * y + 1).min(self.height - 1);
            for (x, out) in row.iter_mut().enumerate() {
                let x0 = (2 * x).min(self.width - 1);
                let x1 = (2 * x + 1).min(self.width - 1);
                let at = |xx: usize, yy: usize| self.data[yy * self.width + xx];
                *out = 0.25 * (at(x0, y0) + at(x1, y0) + at(x0, y1) + at(x1, y1));
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }

    /// The bilinear value at array coordinates `(u, v)` (pixel `(col, row)`'s centre at `(col, row)`), or
    /// `None` outside the pixel centres' hull.
    #[inline(always)]
    pub fn bilinear(&self, u: f32, v: f32) -> Option<f32> {
        if !(u >= 0.0 && v >= 0.0) {
            return None;
        }
        let (x0, y0) = (u as usize, v as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (fx, fy) = (u - x0 as f32, v - y0 as f32);
        let i = y0 * self.width + x0;
        // SAFETY-free indexing: the bounds were checked above, so the compiler can drop its checks.
        let d = &self.data[i..i + self.width + 2];
        let top = d[0] + fx * (d[1] - d[0]);
        let bottom = d[self.width] + fx * (d[self.width + 1] - d[self.width]);
        Some(top + fy * (bottom - top))
    }
}

/// An image and its halvings: level 0 is the image itself.
#[derive(Clone, Debug, PartialEq)]
pub struct Pyramid {
    pub levels: Vec<Gray>,
    /// Per level and pixel, the 2 × 2 block a bilinear read needs, `[I(x, y), I(x+1, y), I(x, y+1),
    /// I(x+1, y+1)]` (clamped at the edges): one 16-byte load instead of four scattered ones.
    pub quads: Vec<Vec<[f32; 4]>>,
}

impl Pyramid {
    /// `num_levels` levels (at least one), each half the one before.
    pub fn new(image: Gray, num_levels: usize) -> Self {
        let mut levels = vec![image];
        while levels.len() < num_levels.max(1) {
            let next = levels[levels.len() - 1].half();
            levels.push(next);
        }
        let quads = levels.iter().map(quads_of).collect();
        Self { levels, quads }
    }
}

fn quads_of(g: &Gray) -> Vec<[f32; 4]> {
    let (w, h) = (g.width, g.height);
    let at = |x: usize, y: usize| g.data[y.min(h - 1) * w + x.min(w - 1)];
    (0..h)
        .flat_map(|y| (0..w).map(move |x| [at(x, y), at(x + 1, y), at(x, y + 1), at(x + 1, y + 1)]))
        .collect()
}

/// Bilinear RGB at array coordinates, black outside.
pub(crate) fn bilinear_rgb(rgb: &[u8], width: usize, height: usize, u: f64, v: f64) -> [u8; 3] {
    if !(u > -0.5 && v > -0.5 && u < width as f64 - 0.5 && v < height as f64 - 0.5) {
        return [0; 3];
    }
    let u = u.clamp(0.0, (width - 1) as f64);
    let v = v.clamp(0.0, (height - 1) as f64);
    let (x0, y0) = (u.floor() as usize, v.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
    let (fx, fy) = (u - x0 as f64, v - y0 as f64);
    let at = |x: usize, y: usize, c: usize| rgb[3 * (y * width + x) + c] as f64;
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
        let bottom = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
        *o = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_keeps_a_ramp_and_bilinear_interpolates() {
        let (w, h) = (9, 6);
        let data = (0..w * h).map(|i| (i % w) as f32 / 8.0).collect();
        let g = Gray {
            width: w,
            height: h,
            data,
        };
        let half = g.half();
        assert_eq!((half.width, half.height), (5, 3));
        // Pixel j of the half image averages columns 2j and 2j+1: (2j + 0.5) / 8.
        assert!((half.data[1] - 2.5 / 8.0).abs() < 1e-6);
        assert!((g.bilinear(2.25, 1.5).unwrap() - 2.25 / 8.0).abs() < 1e-6);
        assert!(g.bilinear(8.0, 0.0).is_none());
        assert!(g.bilinear(-0.1, 0.0).is_none());
    }
}
