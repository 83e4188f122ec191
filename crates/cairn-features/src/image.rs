//! Grey f32 images: decoding (PNG, JPEG, PGM, PPM; grey or colour; 8 or 16 bit), down-scaling and the 2x
//! up-sampling of SIFT's octave -1.

use std::path::Path;

use crate::FeaturesError;

/// Smallest side SIFT accepts: below this no octave has room for a descriptor window.
pub const MIN_IMAGE_SIDE: u32 = 16;

/// Most bytes of spare planes kept per thread between images (see [`scratch_plane`]).
const SPARE_MAX_BYTES: usize = 192 << 20;

thread_local! {
    /// Planes handed back by [`recycle_plane`], for the next pyramid built on this thread: re-using them
    /// saves the kernel's page faults and zeroing of fresh memory (a tenth of SIFT's time on 1 MP images).
    static SPARE: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A buffer of `n` floats for a plane that the caller overwrites in full: a recycled one when this thread
/// has one large enough (its contents are then left from earlier use), else a fresh zeroed one.
pub(crate) fn scratch_plane(n: usize) -> Vec<f32> {
    let reused = SPARE.with(|spare| {
        let mut spare = spare.borrow_mut();
        let best = spare
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= n)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i);
        best.map(|i| spare.swap_remove(i))
    });
    match reused {
        Some(mut v) => {
            if v.len() >= n {
                v.truncate(n);
            } else {
                v.resize(n, 0.0);
            }
            v
        }
        None => vec![0.0; n],
    }
}

/// Hands a plane back for [`scratch_plane`] (dropped when this thread already keeps enough).
pub(crate) fn recycle_plane(v: Vec<f32>) {
    if v.capacity() < 1 << 14 {
        return;
    }
    SPARE.with(|spare| {
        let mut spare = spare.borrow_mut();
        let kept: usize = spare.iter().map(|v| v.capacity() * 4).sum();
        if kept + v.capacity() * 4 <= SPARE_MAX_BYTES {
            spare.push(v);
        }
    });
}

/// A grey image, row-major, intensities in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl GrayImage {
    /// A `width` x `height` image filled with `value`.
    pub fn new(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Wraps row-major data; `None` when the length does not match.
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == width * height).then_some(Self {
            width,
            height,
            data,
        })
    }

    #[inline]
    pub fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Twice the size, by linear interpolation, with VLFeat's index convention: output pixel `2i` is input
    /// pixel `i` (so a keypoint at octave-(-1) index `x` lies at input index `x / 2`).
    pub fn upsample2(&self) -> GrayImage {
        let (w, h) = (self.width, self.height);
        let (ow, oh) = (2 * w, 2 * h);
        // Each input row widened once, then output row 2y is that row and 2y + 1 the mean with the next.
        let mut wide = scratch_plane(ow * h);
        for y in 0..h {
            let src = self.row(y);
            let dst = &mut wide[y * ow..(y + 1) * ow];
            for x in 0..w {
                let a = src[x];
                let b = src[(x + 1).min(w - 1)];
                dst[2 * x] = a;
                dst[2 * x + 1] = 0.5 * (a + b);
            }
        }
        let mut out = scratch_plane(ow * oh);
        for y in 0..h {
            let a = &wide[y * ow..(y + 1) * ow];
            let y1 = (y + 1).min(h - 1);
            let b = &wide[y1 * ow..(y1 + 1) * ow];
            let (even, odd) = out[2 * y * ow..(2 * y + 2) * ow].split_at_mut(ow);
            even.copy_from_slice(a);
            for ((o, &p), &q) in odd.iter_mut().zip(a).zip(b) {
                *o = 0.5 * (p + q);
            }
        }
        recycle_plane(wide);
        GrayImage {
            width: ow,
            height: oh,
            data: out,
        }
    }

    /// Every other pixel (index `2i` becomes `i`), VLFeat's octave step; the caller has blurred first.
    pub fn downsample2(&self) -> GrayImage {
        let ow = self.width.div_ceil(2);
        let oh = self.height.div_ceil(2);
        let mut data = Vec::with_capacity(ow * oh);
        for y in 0..oh {
            let src = self.row(2 * y);
            data.extend(src.iter().step_by(2));
        }
        GrayImage {
            width: ow,
            height: oh,
            data,
        }
    }

    /// Resized to `width` x `height` with a box-averaging (area) filter for shrinking, so no detail aliases
    /// into false keypoints. Pixel centres follow the continuous convention: output pixel `i` covers input
    /// `[i * sx, (i + 1) * sx)`.
    pub fn resize_area(&self, width: usize, height: usize) -> GrayImage {
        let sx = self.width as f64 / width as f64;
        let sy = self.height as f64 / height as f64;
        let xw = area_weights(self.width, width, sx);
        let yw = area_weights(self.height, height, sy);
        // Horizontal pass into a temporary, then vertical.
        let mut tmp = vec![0.0f32; width * self.height];
        for y in 0..self.height {
            let src = self.row(y);
            let dst = &mut tmp[y * width..(y + 1) * width];
            for (x, taps) in xw.iter().enumerate() {
                dst[x] = taps.iter().map(|&(i, w)| w * src[i]).sum();
            }
        }
        let mut out = vec![0.0f32; width * height];
        for (y, taps) in yw.iter().enumerate() {
            let dst = &mut out[y * width..(y + 1) * width];
            for &(i, w) in taps {
                let src = &tmp[i * width..(i + 1) * width];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += w * s;
                }
            }
        }
        GrayImage {
            width,
            height,
            data: out,
        }
    }
}

/// For each output index, the input indices and overlap weights of the box `[i * s, (i + 1) * s)`.
fn area_weights(n_in: usize, n_out: usize, s: f64) -> Vec<Vec<(usize, f32)>> {
    (0..n_out)
        .map(|i| {
            let a = i as f64 * s;
            let b = ((i + 1) as f64 * s).min(n_in as f64);
            let mut taps = Vec::new();
            let mut j = a.floor() as usize;
            while (j as f64) < b && j < n_in {
                let lo = a.max(j as f64);
                let hi = b.min((j + 1) as f64);
                if hi > lo {
                    taps.push((j, ((hi - lo) / (b - a)) as f32));
                }
                j += 1;
            }
            taps
        })
        .collect()
}

/// Reads `path` as a grey f32 image in [0, 1]: colour is converted with Rec. 709 luma weights, 16-bit
/// samples keep their precision. Errors name the file.
pub fn load_gray(path: &Path) -> Result<GrayImage, FeaturesError> {
    Ok(gray_of(&load_image(path)?))
}

/// Decodes image bytes (format guessed from the content); `path` only labels errors.
pub fn decode_gray(bytes: &[u8], path: &Path) -> Result<GrayImage, FeaturesError> {
    Ok(gray_of(&decode_image(bytes, path)?))
}

/// Reads `path` as decoded (colour kept), with the checks of [`load_gray`].
pub fn load_image(path: &Path) -> Result<image::DynamicImage, FeaturesError> {
    let bytes = std::fs::read(path).map_err(|source| FeaturesError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_image(&bytes, path)
}

/// Decodes image bytes (format guessed from the content), refusing images below the minimum size;
/// `path` only labels errors.
pub fn decode_image(bytes: &[u8], path: &Path) -> Result<image::DynamicImage, FeaturesError> {
    if bytes.is_empty() {
        return Err(FeaturesError::Decode {
            path: path.to_path_buf(),
            reason: "the file is empty".into(),
        });
    }
    let decoded = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| FeaturesError::Decode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?
        .decode()
        .map_err(|e| FeaturesError::Decode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    let (w, h) = (decoded.width(), decoded.height());
    if w < MIN_IMAGE_SIDE || h < MIN_IMAGE_SIDE {
        return Err(FeaturesError::ImageTooSmall {
            path: path.to_path_buf(),
            width: w,
            height: h,
            min: MIN_IMAGE_SIDE,
        });
    }
    Ok(decoded)
}

/// The grey f32 image in [0, 1] of a decoded one: colour by Rec. 709 luma weights, 16-bit samples keep
/// their precision.
pub fn gray_of(decoded: &image::DynamicImage) -> GrayImage {
    let data = match decoded {
        // The common 8-bit cases directly, without an intermediate f32 colour image.
        image::DynamicImage::ImageLuma8(img) => {
            img.as_raw().iter().map(|&v| v as f32 / 255.0).collect()
        }
        image::DynamicImage::ImageRgb8(img) => img
            .as_raw()
            .chunks_exact(3)
            .map(|p| (0.2126 * p[0] as f32 + 0.7152 * p[1] as f32 + 0.0722 * p[2] as f32) / 255.0)
            .collect(),
        other => other.to_luma32f().into_raw(),
    };
    GrayImage {
        width: decoded.width() as usize,
        height: decoded.height() as usize,
        data,
    }
}

/// The 8-bit colour of the pixel under each point `(x, y)` (COLMAP's convention: pixel `(i, j)` covers
/// `[i, i + 1) × [j, j + 1)`), clamped to the image.
pub fn colors_at(
    decoded: &image::DynamicImage,
    xy: impl Iterator<Item = (f32, f32)>,
) -> Vec<[u8; 3]> {
    use image::{GenericImageView, Pixel};
    let (w, h) = (decoded.width(), decoded.height());
    xy.map(|(x, y)| {
        let i = (x.floor().max(0.0) as u32).min(w.saturating_sub(1));
        let j = (y.floor().max(0.0) as u32).min(h.saturating_sub(1));
        decoded.get_pixel(i, j).to_rgb().0
    })
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsample_keeps_even_pixels_and_averages_odd() {
        let img = GrayImage::from_vec(2, 2, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        let up = img.upsample2();
        assert_eq!((up.width, up.height), (4, 4));
        assert_eq!(up.row(0), &[0.0, 0.5, 1.0, 1.0]);
        assert_eq!(up.row(1), &[1.0, 1.5, 2.0, 2.0]);
        assert_eq!(up.row(2), &[2.0, 2.5, 3.0, 3.0]);
        assert_eq!(up.row(3), &[2.0, 2.5, 3.0, 3.0]);
    }

    #[test]
    fn area_resize_preserves_mean() {
        let data: Vec<f32> = (0..30 * 20).map(|i| (i % 7) as f32 / 7.0).collect();
        let img = GrayImage::from_vec(30, 20, data).unwrap();
        let small = img.resize_area(13, 9);
        let m0: f32 = img.data.iter().sum::<f32>() / img.data.len() as f32;
        let m1: f32 = small.data.iter().sum::<f32>() / small.data.len() as f32;
        assert!((m0 - m1).abs() < 0.01, "{m0} vs {m1}");
    }

    #[test]
    fn bad_bytes_name_the_file() {
        let err = decode_gray(b"not an image", Path::new("dir/x.png")).unwrap_err();
        assert!(err.to_string().contains("dir/x.png"), "{err}");
        let err = decode_gray(b"", Path::new("dir/empty.jpg")).unwrap_err();
        assert!(err.to_string().contains("empty.jpg"), "{err}");
    }
}
