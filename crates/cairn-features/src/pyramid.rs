//! Separable Gaussian blurs and the SIFT scale space (Gaussian octaves and their differences).
//!
//! Both blur passes are written as runs of `dst[x] += w * src[x + k]` over contiguous rows, which the
//! compiler turns into SIMD; rows are blurred in parallel bands for large images.

use rayon::prelude::*;

use crate::image::{GrayImage, recycle_plane, scratch_plane};

/// Rows per parallel band: large enough that the per-band scratch row and rayon's overhead are negligible.
const BAND_ROWS: usize = 32;
/// Below this many pixels a blur runs on the calling thread (images are already spread across threads).
const PARALLEL_MIN_PIXELS: usize = 1 << 18;

/// Half-kernel of a normalised Gaussian: `k[0]` the centre tap, `k[i]` the taps at `±i`; radius `ceil(4σ)`
/// as in VLFeat, so the truncated mass is below 1e-4.
pub fn gaussian_half_kernel(sigma: f32) -> Vec<f32> {
    let radius = (4.0 * sigma).ceil().max(1.0) as usize;
    let mut k: Vec<f32> = (0..=radius)
        .map(|i| (-(i as f32 * i as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum = k[0] + 2.0 * k[1..].iter().sum::<f32>();
    for v in &mut k {
        *v /= sum;
    }
    k
}

/// `src` blurred by a Gaussian of standard deviation `sigma` pixels, borders extended by replication.
pub fn gaussian_blur(src: &GrayImage, sigma: f32) -> GrayImage {
    let mut out = GrayImage::new(src.width, src.height, 0.0);
    gaussian_blur_into(src, sigma, &mut out);
    out
}

/// As [`gaussian_blur`], writing into `out` (resized to `src`'s shape).
pub fn gaussian_blur_into(src: &GrayImage, sigma: f32, out: &mut GrayImage) {
    blur_impl(src, sigma, out, None);
}

/// `src` blurred by `sigma` and the difference `blurred - src`, in one pass over the image (the
/// difference is taken while the blurred row is still in cache).
pub fn gaussian_blur_and_difference(src: &GrayImage, sigma: f32) -> (GrayImage, GrayImage) {
    let n = src.width * src.height;
    let plane = || GrayImage {
        width: src.width,
        height: src.height,
        data: scratch_plane(n),
    };
    let (mut out, mut dog) = (plane(), plane());
    blur_impl(src, sigma, &mut out, Some(&mut dog));
    (out, dog)
}

fn blur_impl(src: &GrayImage, sigma: f32, out: &mut GrayImage, dog: Option<&mut GrayImage>) {
    let (w, h) = (src.width, src.height);
    out.width = w;
    out.height = h;
    out.data.resize(w * h, 0.0);
    let mut no_dog: [f32; 0] = [];
    let dog_data: &mut [f32] = match dog {
        Some(d) => {
            d.width = w;
            d.height = h;
            d.data.resize(w * h, 0.0);
            &mut d.data
        }
        None => &mut no_dog,
    };
    if sigma <= 0.0 {
        out.data.copy_from_slice(&src.data);
        dog_data.fill(0.0);
        return;
    }
    let k = gaussian_half_kernel(sigma);
    let band =
        |y0: usize, dst: &mut [f32], dog: &mut [f32]| blur_band_dispatch(src, &k, y0, dst, dog);
    if w * h >= PARALLEL_MIN_PIXELS {
        if dog_data.is_empty() {
            out.data
                .par_chunks_mut(BAND_ROWS * w)
                .enumerate()
                .for_each(|(b, dst)| band(b * BAND_ROWS, dst, &mut []));
        } else {
            out.data
                .par_chunks_mut(BAND_ROWS * w)
                .zip(dog_data.par_chunks_mut(BAND_ROWS * w))
                .enumerate()
                .for_each(|(b, (dst, dog))| band(b * BAND_ROWS, dst, dog));
        }
    } else {
        band(0, &mut out.data, dog_data);
    }
}

/// One band of output rows: a vertical-then-horizontal pass per row. Inlined into the plain and the AVX2
/// wrappers below, so the same source runs 8 lanes wide where the CPU allows (no FMA contraction, so both
/// give identical bits).
#[inline(always)]
fn blur_band(src: &GrayImage, k: &[f32], y0: usize, dst: &mut [f32], dog: &mut [f32]) {
    // No fused multiply-adds: the SIMD and the plain builds give the same bits (FMA measured no faster,
    // the passes are bound by loads).
    let madd = |acc: f32, ki: f32, s: f32| acc + ki * s;
    let (w, h) = (src.width, src.height);
    let r = k.len() - 1;
    // One vertical-then-horizontal pass per output row; `col` holds the vertically blurred row with
    // `r` replicated pixels on each side so the horizontal taps need no bounds logic. Both passes run over
    // strips of `STRIP` columns whose sums stay in registers across the taps; the operations on each
    // pixel, and their order, are those of a plain loop.
    const STRIP: usize = 64;
    let mut col = vec![0.0f32; w + 2 * r];
    let mut ups: Vec<&[f32]> = Vec::with_capacity(r + 1);
    let mut downs: Vec<&[f32]> = Vec::with_capacity(r + 1);
    let strips = w / STRIP * STRIP;
    for (dy, out_row) in dst.chunks_exact_mut(w).enumerate() {
        let y = y0 + dy;
        let c = src.row(y);
        ups.clear();
        downs.clear();
        for i in 0..=r {
            ups.push(src.row(y.saturating_sub(i)));
            downs.push(src.row((y + i).min(h - 1)));
        }
        {
            let mid = &mut col[r..r + w];
            for x in (0..strips).step_by(STRIP) {
                let mut acc = [0.0f32; STRIP];
                for (a, &v) in acc.iter_mut().zip(&c[x..x + STRIP]) {
                    *a = k[0] * v;
                }
                for i in 1..=r {
                    let ki = k[i];
                    let (u, d) = (&ups[i][x..x + STRIP], &downs[i][x..x + STRIP]);
                    for ((a, &p), &q) in acc.iter_mut().zip(u).zip(d) {
                        *a = madd(*a, ki, p + q);
                    }
                }
                mid[x..x + STRIP].copy_from_slice(&acc);
            }
            let tail = &mut mid[strips..];
            for (m, &v) in tail.iter_mut().zip(&c[strips..]) {
                *m = k[0] * v;
            }
            for i in 1..=r {
                let ki = k[i];
                for ((m, &a), &b) in tail
                    .iter_mut()
                    .zip(&ups[i][strips..])
                    .zip(&downs[i][strips..])
                {
                    *m = madd(*m, ki, a + b);
                }
            }
        }
        let (left, right) = (col[r], col[r + w - 1]);
        col[..r].fill(left);
        col[r + w..].fill(right);
        for x in (0..strips).step_by(STRIP) {
            let mut acc = [0.0f32; STRIP];
            for (a, &v) in acc.iter_mut().zip(&col[r + x..r + x + STRIP]) {
                *a = k[0] * v;
            }
            for i in 1..=r {
                let ki = k[i];
                let p = &col[r + x - i..r + x - i + STRIP];
                let q = &col[r + x + i..r + x + i + STRIP];
                for ((a, &p), &q) in acc.iter_mut().zip(p).zip(q) {
                    *a = madd(*a, ki, p + q);
                }
            }
            out_row[x..x + STRIP].copy_from_slice(&acc);
        }
        let tail = &mut out_row[strips..];
        for (x, o) in tail.iter_mut().enumerate() {
            *o = k[0] * col[strips + x + r];
        }
        for i in 1..=r {
            let ki = k[i];
            let a = &col[strips + r - i..r - i + w];
            let b = &col[strips + r + i..r + i + w];
            for ((o, &p), &q) in tail.iter_mut().zip(a).zip(b) {
                *o = madd(*o, ki, p + q);
            }
        }
        if !dog.is_empty() {
            let d = &mut dog[dy * w..(dy + 1) * w];
            for ((d, &o), &v) in d.iter_mut().zip(out_row.iter()).zip(c) {
                *d = o - v;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn blur_band_avx2(src: &GrayImage, k: &[f32], y0: usize, dst: &mut [f32], dog: &mut [f32]) {
    blur_band(src, k, y0, dst, dog)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn blur_band_avx512(src: &GrayImage, k: &[f32], y0: usize, dst: &mut [f32], dog: &mut [f32]) {
    blur_band(src, k, y0, dst, dog)
}

/// Whether the AVX-512 (F, BW, VL) builds of the kernels can run here.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512vl")
}

fn blur_band_dispatch(src: &GrayImage, k: &[f32], y0: usize, dst: &mut [f32], dog: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU supports AVX-512 F/BW/VL, checked just above.
        unsafe { blur_band_avx512(src, k, y0, dst, dog) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { blur_band_avx2(src, k, y0, dst, dog) };
        return;
    }
    blur_band(src, k, y0, dst, dog)
}

/// One octave of the scale space: `levels` Gaussian images with blur `sigma0 · 2^(s / S)` (in this octave's
/// pixels) for `s = 0..S+3`, and their `S + 2` differences `dog[s] = gauss[s + 1] - gauss[s]`.
#[derive(Debug, Clone)]
pub struct Octave {
    /// The octave index `o`: one octave pixel spans `2^o` input pixels (o = -1 is the up-sampled image).
    pub index: i32,
    pub gauss: Vec<GrayImage>,
    pub dog: Vec<GrayImage>,
}

impl Octave {
    pub fn width(&self) -> usize {
        self.gauss[0].width
    }
    pub fn height(&self) -> usize {
        self.gauss[0].height
    }
}

/// The scale-space parameters shared by the pyramid and the detector.
#[derive(Debug, Clone, Copy)]
pub struct ScaleSpace {
    pub first_octave: i32,
    pub num_octaves: usize,
    /// Levels per octave `S`.
    pub octave_resolution: usize,
    /// Blur of level 0 in octave pixels (1.6, Lowe's and VLFeat's).
    pub sigma0: f32,
    /// Blur the camera already applied, in input pixels (0.5).
    pub sigma_nominal: f32,
}

impl ScaleSpace {
    /// Blur of level `s` (fractional allowed) in octave pixels.
    pub fn sigma(&self, s: f32) -> f32 {
        self.sigma0 * (s / self.octave_resolution as f32).exp2()
    }
}

/// Builds the octaves of `img` (at most `num_octaves`; fewer when the image becomes too small).
pub fn build_octaves(img: &GrayImage, ss: &ScaleSpace) -> Vec<Octave> {
    let s_count = ss.octave_resolution;
    let levels = s_count + 3;
    // The starting image: up-sampled for octave -1 (any negative first octave up-samples repeatedly),
    // down-sampled for a positive one.
    let mut base = img.clone();
    for _ in ss.first_octave..0 {
        base = base.upsample2();
    }
    for _ in 0..ss.first_octave.max(0) {
        base = base.downsample2();
    }
    // The input's nominal blur measured in the first octave's pixels.
    let sigma_have = ss.sigma_nominal * (-ss.first_octave as f32).exp2();
    let s0 = ss.sigma(0.0);
    let mut first = GrayImage {
        width: base.width,
        height: base.height,
        data: scratch_plane(base.data.len()),
    };
    gaussian_blur_into(
        &base,
        (s0 * s0 - sigma_have * sigma_have).max(0.0).sqrt(),
        &mut first,
    );
    recycle_plane(base.data);
    let mut octaves = Vec::with_capacity(ss.num_octaves.min(16));
    for o in 0..ss.num_octaves {
        if first.width < 8 || first.height < 8 {
            break;
        }
        let mut gauss = Vec::with_capacity(levels);
        let mut dog = Vec::with_capacity(levels - 1);
        gauss.push(first);
        for s in 1..levels {
            let a = ss.sigma(s as f32 - 1.0);
            let b = ss.sigma(s as f32);
            let (next, d) = gaussian_blur_and_difference(&gauss[s - 1], (b * b - a * a).sqrt());
            gauss.push(next);
            dog.push(d);
        }
        // Level S has twice the base blur: sampled every other pixel it is the next octave's level 0.
        first = gauss[s_count].downsample2();
        octaves.push(Octave {
            index: ss.first_octave + o as i32,
            gauss,
            dog,
        });
    }
    octaves
}

/// Hands the octaves' planes back for the next pyramid built on this thread.
pub fn recycle_octaves(octaves: Vec<Octave>) {
    for oct in octaves {
        for img in oct.gauss.into_iter().chain(oct.dog) {
            recycle_plane(img.data);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_preserves_constant_and_mass() {
        let img = GrayImage::new(40, 30, 0.25);
        let b = gaussian_blur(&img, 2.0);
        assert!(b.data.iter().all(|v| (v - 0.25).abs() < 1e-5));
        let mut d = GrayImage::new(41, 41, 0.0);
        d.data[20 * 41 + 20] = 1.0;
        let b = gaussian_blur(&d, 1.5);
        let sum: f32 = b.data.iter().sum();
        assert!((sum - 1.0).abs() < 1e-4);
        // Variance of the blurred impulse along x is sigma^2.
        let var: f32 = (0..41)
            .flat_map(|y| (0..41).map(move |x| (x, y)))
            .map(|(x, y)| b.data[y * 41 + x] * ((x as f32 - 20.0).powi(2)))
            .sum();
        assert!((var - 2.25).abs() < 0.02, "{var}");
    }

    #[test]
    fn octaves_halve_in_size() {
        let img = GrayImage::new(64, 48, 0.5);
        let ss = ScaleSpace {
            first_octave: -1,
            num_octaves: 4,
            octave_resolution: 3,
            sigma0: 1.6,
            sigma_nominal: 0.5,
        };
        let oct = build_octaves(&img, &ss);
        assert_eq!(oct.len(), 4);
        assert_eq!((oct[0].width(), oct[0].height()), (128, 96));
        assert_eq!((oct[3].width(), oct[3].height()), (16, 12));
        assert_eq!(oct[0].gauss.len(), 6);
        assert_eq!(oct[0].dog.len(), 5);
    }
}
