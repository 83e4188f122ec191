//! SIFT (Lowe 2004) with VLFeat's and COLMAP's choices as defaults (but for a measured edge threshold
//! of 16 and VLFeat's octave count, see [`SiftOptions`]): DoG extrema refined to sub-pixel and
//! sub-level, peak and edge thresholds, up to two dominant orientations, the 4x4x8 descriptor with
//! trilinear weights, clip at 0.2, RootSIFT, uint8 quantisation.

use std::f32::consts::PI;
use std::path::Path;

use rayon::prelude::*;

use crate::FeaturesError;
use crate::image::{GrayImage, load_gray, recycle_plane, scratch_plane};
use crate::pyramid::{Octave, ScaleSpace, build_octaves, recycle_octaves};

/// Length of a SIFT descriptor.
pub const DESCRIPTOR_LEN: usize = 128;
const NBP: usize = 4; // spatial bins per side
const NBO: usize = 8; // orientation bins
const ORI_BINS: usize = 36;

/// How descriptors are normalised before quantisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Normalization {
    /// Lowe's: unit L2 norm, clip at 0.2, unit L2 norm again.
    L2,
    /// RootSIFT (Arandjelović & Zisserman 2012) after Lowe's: unit L1 norm, then element-wise square root,
    /// so the dot product of two descriptors is the Hellinger kernel. COLMAP's default.
    L1Root,
}

/// SIFT options; the defaults are COLMAP 4's `SiftExtractionOptions` except two, chosen by measurement
/// (`bench/features/compare.py`, Oxford affine graf/boat/bikes, img1 -> img2..6): `num_octaves` is
/// VLFeat's "as many as the image allows" rather than COLMAP's 4, and `edge_threshold` is 16 rather than
/// Lowe's 10. Each gives more correct matches on every one of the 15 pairs; see their fields.
#[derive(Debug, Clone)]
pub struct SiftOptions {
    /// Images whose larger side exceeds this are shrunk first; keypoints are mapped back (COLMAP: 3200).
    pub max_image_size: usize,
    /// Keypoints kept per image, the largest scales first (COLMAP: 8192), with COLMAP's rule: whole
    /// detection levels are kept from the coarsest down until the detected keypoints exceed this number,
    /// the level that crosses it included, and the count is taken before the extra orientations are added;
    /// so an image can hold more (boat img1: about 11800 descriptors, as COLMAP).
    pub max_num_features: usize,
    /// -1 up-samples the image once for the first octave (finds small features); 0 starts at full size.
    pub first_octave: i32,
    /// Octaves at most; the pyramid stops earlier when an octave's smaller side would fall below 8 px,
    /// which is VLFeat's default rule (as many octaves as the image allows). Default 8, all that rule
    /// gives (`floor(log2(smaller side)) - first_octave - 3`) up to a smaller side of 2047 px. COLMAP
    /// uses 4, which loses the coarse features that match the fine ones of a zoomed-out view (boat
    /// 1->6, 0.36x: 97 correct matches with 6 octaves against 93 with 4, edge threshold 10) and of
    /// blurred ones (bikes 1->6: 283 against 266); the extra octaves are small, so they cost little.
    pub num_octaves: usize,
    /// Levels per octave (3).
    pub octave_resolution: usize,
    /// Minimum |DoG| at the refined extremum, on intensities in [0, 1] (0.02 / 3).
    pub peak_threshold: f32,
    /// Maximum ratio of principal curvatures `r`: extrema with `tr(H)^2 / det(H) >= (r + 1)^2 / r` are
    /// dropped as edge responses. Default 16; Lowe, VLFeat and COLMAP use 10. On the Oxford pairs 10
    /// drops many elongated blobs and corners of strong texture that match correctly: with 16 rather
    /// than 10 (both with 6 octaves) graf 1->2 has 1897 correct matches instead of 1480, graf 1->5 9
    /// instead of 5, boat 1->6 110 instead of 97, and every other pair more as well, for 5-30 % more
    /// keypoints.
    /// On templeRing `cairn reconstruct` still registers 47/47 with the same relative-pose accuracy.
    pub edge_threshold: f32,
    /// Orientations kept per keypoint, strongest first (2).
    pub max_num_orientations: usize,
    /// All orientations 0 (no rotation invariance).
    pub upright: bool,
    pub normalization: Normalization,
}

impl Default for SiftOptions {
    fn default() -> Self {
        Self {
            max_image_size: 3200,
            max_num_features: 8192,
            first_octave: -1,
            num_octaves: 8,
            octave_resolution: 3,
            peak_threshold: 0.02 / 3.0,
            edge_threshold: 16.0,
            max_num_orientations: 2,
            upright: false,
            normalization: Normalization::L1Root,
        }
    }
}

impl SiftOptions {
    /// Checks every field; [`extract_sift`] calls it.
    pub fn validate(&self) -> Result<(), FeaturesError> {
        let bad = |name, reason: &str| {
            Err(FeaturesError::InvalidOption {
                name,
                reason: reason.into(),
            })
        };
        if self.max_image_size < crate::image::MIN_IMAGE_SIDE as usize {
            return bad("max_image_size", "must be at least 16");
        }
        if self.max_num_features == 0 {
            return bad("max_num_features", "must be positive");
        }
        if !(-3..=8).contains(&self.first_octave) {
            return bad("first_octave", "must be in -3..=8");
        }
        if self.num_octaves == 0 || self.octave_resolution == 0 {
            return bad(
                "num_octaves",
                "octaves and octave_resolution must be positive",
            );
        }
        if !self.peak_threshold.is_finite() || self.peak_threshold < 0.0 {
            return bad("peak_threshold", "must be finite and non-negative");
        }
        if !self.edge_threshold.is_finite() || self.edge_threshold <= 1.0 {
            return bad("edge_threshold", "must be finite and above 1");
        }
        if self.max_num_orientations == 0 {
            return bad("max_num_orientations", "must be at least 1");
        }
        Ok(())
    }

    fn scale_space(&self) -> ScaleSpace {
        ScaleSpace {
            first_octave: self.first_octave,
            num_octaves: self.num_octaves,
            octave_resolution: self.octave_resolution,
            sigma0: 1.6,
            sigma_nominal: 0.5,
        }
    }
}

/// A keypoint in the input image's pixels, COLMAP's convention (first pixel centre at (0.5, 0.5)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    /// Blur σ of the detection level, in input pixels.
    pub scale: f32,
    /// Dominant gradient direction in radians, measured from +x towards +y (image axes, y down).
    pub orientation: f32,
}

/// COLMAP's keypoint as its database stores it: the position and the affine frame `A = [a11 a12; a21 a22]`
/// that maps the unit circle to the keypoint's region (for SIFT, `scale · R(orientation)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureKeypoint {
    pub x: f32,
    pub y: f32,
    pub a11: f32,
    pub a12: f32,
    pub a21: f32,
    pub a22: f32,
}

impl FeatureKeypoint {
    /// A keypoint without a frame (unit scale, no rotation), as COLMAP reads a 2-column keypoint.
    pub fn at(x: f32, y: f32) -> Self {
        Self {
            x,
            y,
            a11: 1.0,
            a12: 0.0,
            a21: 0.0,
            a22: 1.0,
        }
    }
}

impl Keypoint {
    /// COLMAP's keypoint: `A = scale · R(orientation)`.
    pub fn to_affine(&self) -> FeatureKeypoint {
        let (s, c) = self.orientation.sin_cos();
        FeatureKeypoint {
            x: self.x,
            y: self.y,
            a11: self.scale * c,
            a12: -self.scale * s,
            a21: self.scale * s,
            a22: self.scale * c,
        }
    }

    /// From COLMAP's keypoint (the affine frame reduced to scale and orientation).
    pub fn from_affine(a: &FeatureKeypoint) -> Self {
        let scale =
            (0.5 * ((a.a11 * a.a22 - a.a12 * a.a21).abs())).sqrt() * std::f32::consts::SQRT_2;
        Keypoint {
            x: a.x,
            y: a.y,
            scale,
            orientation: a.a21.atan2(a.a11),
        }
    }
}

/// The features of one image: keypoints and their descriptors (`DESCRIPTOR_LEN` bytes each, row-major).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features {
    pub width: usize,
    pub height: usize,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<u8>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
    /// Descriptor `i`.
    pub fn descriptor(&self, i: usize) -> &[u8] {
        &self.descriptors[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]
    }
}

/// Reads `path` and extracts its SIFT features.
pub fn extract_sift_file(path: &Path, opts: &SiftOptions) -> Result<Features, FeaturesError> {
    let img = load_gray(path)?;
    extract_sift(&img, opts)
}

/// Images with at least this many pixels (after `max_image_size`) first try the pyramid without the
/// up-sampled octave; see [`extract_sift`].
const SKIP_UPSAMPLED_MIN_PIXELS: usize = 1 << 21;

/// Extracts SIFT features from a grey image with intensities in [0, 1]. Deterministic: the same image and
/// options give the same features in the same order, whatever the number of threads.
pub fn extract_sift(img: &GrayImage, opts: &SiftOptions) -> Result<Features, FeaturesError> {
    extract(img, opts, true)
}

/// [`extract_sift`], with the shortcut past the up-sampled octave allowed or not (tests compare both).
fn extract(
    img: &GrayImage,
    opts: &SiftOptions,
    allow_skip_upsampled: bool,
) -> Result<Features, FeaturesError> {
    opts.validate()?;
    let (w0, h0) = (img.width, img.height);
    let longest = w0.max(h0);
    let shrunk;
    let work = if longest > opts.max_image_size {
        let s = opts.max_image_size as f64 / longest as f64;
        let w = ((w0 as f64 * s).round() as usize).max(1);
        let h = ((h0 as f64 * s).round() as usize).max(1);
        shrunk = img.resize_area(w, h);
        &shrunk
    } else {
        img
    };
    // Continuous coordinates scale by the size ratio: both images span the same [0, w] x [0, h] rectangle.
    let sx = w0 as f32 / work.width as f32;
    let sy = h0 as f32 / work.height as f32;

    let ss = opts.scale_space();
    let detect = |ss: &ScaleSpace| {
        let octaves = build_octaves(work, ss);
        // Row bands of every detection level of every octave, scanned in parallel; concatenated in
        // (octave, level, row) order whatever the number of threads.
        let jobs: Vec<(usize, usize, usize, usize)> = octaves
            .iter()
            .enumerate()
            .flat_map(|(oi, oct)| {
                let h = oct.height();
                (1..=ss.octave_resolution).flat_map(move |s| {
                    (1..h - 1)
                        .step_by(DETECT_BAND_ROWS)
                        .map(move |y| (oi, s, y, (y + DETECT_BAND_ROWS).min(h - 1)))
                })
            })
            .collect();
        let cands: Vec<Candidate> = jobs
            .par_iter()
            .map(|&(oi, s, y0, y1)| detect_rows(&octaves[oi], oi, s, y0..y1, ss, opts))
            .collect::<Vec<_>>()
            .concat();
        (octaves, cands)
    };
    // Features of an up-sampled octave are all smaller than those of the octaves above it, so when the
    // octaves from 0 up already give `max_num_features`, keeping the largest scales drops every one of them:
    // large photos skip the up-sampled octave, which costs four times the rest of the pyramid.
    let from_octave_0 = (allow_skip_upsampled
        && ss.first_octave < 0
        && work.width * work.height >= SKIP_UPSAMPLED_MIN_PIXELS)
        .then(|| {
            let top = ss.first_octave + ss.num_octaves as i32;
            detect(&ScaleSpace {
                first_octave: 0,
                num_octaves: top.max(1) as usize,
                ..ss
            })
        })
        .and_then(|(octaves, cands)| {
            if cands.len() > opts.max_num_features {
                Some((octaves, cands))
            } else {
                recycle_octaves(octaves);
                None
            }
        });
    let (octaves, mut cands) = match from_octave_0 {
        Some(found) => found,
        None => detect(&ss),
    };
    // COLMAP's cap: whole detection levels, from the coarsest down, until the detected keypoints (before
    // the extra orientations) exceed `max_num_features`; the level that crosses the cap is kept whole.
    let keep_from = first_level_to_keep(&cands, opts.max_num_features);
    cands.drain(..keep_from);

    let mut keypoints = Vec::with_capacity(cands.len() * 2);
    let mut descriptors = Vec::with_capacity(cands.len() * 2 * DESCRIPTOR_LEN);
    for (oi, oct) in octaves.iter().enumerate() {
        for level in 0..oct.gauss.len() {
            let group: Vec<&Candidate> = cands
                .iter()
                .filter(|c| c.octave == oi && c.level == level)
                .collect();
            if group.is_empty() {
                continue;
            }
            let grad = gradient_polar(&oct.gauss[level]);
            let step = (oct.index as f32).exp2();
            let described: Vec<Vec<(Keypoint, [u8; DESCRIPTOR_LEN])>> = group
                .par_iter()
                .map(|c| {
                    let mut out = Vec::with_capacity(opts.max_num_orientations);
                    let mut angles = [0.0f32; 4];
                    let n = if opts.upright {
                        1
                    } else {
                        orientations(&grad, oct.width(), oct.height(), c, &mut angles)
                    };
                    for &angle in angles.iter().take(n.min(opts.max_num_orientations)) {
                        let desc = descriptor(&grad, oct.width(), oct.height(), c, angle, opts);
                        let kp = Keypoint {
                            x: (c.x * step + 0.5) * sx,
                            y: (c.y * step + 0.5) * sy,
                            scale: c.sigma_oct * step * 0.5 * (sx + sy),
                            orientation: angle,
                        };
                        out.push((kp, desc));
                    }
                    out
                })
                .collect();
            for (kp, d) in described.into_iter().flatten() {
                keypoints.push(kp);
                descriptors.extend_from_slice(&d);
            }
            recycle_plane(grad.mag);
            recycle_plane(grad.ang);
        }
    }
    recycle_octaves(octaves);
    Ok(Features {
        width: w0,
        height: h0,
        keypoints,
        descriptors,
    })
}

/// The index of the first candidate kept by COLMAP's cap: candidates come in (octave, level) groups,
/// finest first; walking the groups from the coarsest, the first group at which the running count exceeds
/// `max` is the last one kept (so every level is kept or dropped whole). 0 when all fit.
fn first_level_to_keep(cands: &[Candidate], max: usize) -> usize {
    let mut end = cands.len();
    while end > 0 {
        let key = (cands[end - 1].octave, cands[end - 1].level);
        let mut start = end - 1;
        while start > 0 && (cands[start - 1].octave, cands[start - 1].level) == key {
            start -= 1;
        }
        // `start` opens the group [start, end); the groups from `start` on hold cands.len() - start.
        if cands.len() - start > max {
            return start;
        }
        end = start;
    }
    0
}

/// Rows per parallel job of the extremum scan.
const DETECT_BAND_ROWS: usize = 64;

/// A refined DoG extremum in its octave's pixel indices.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    octave: usize,
    /// The detection level `s` (the DoG is `gauss[s + 1] - gauss[s]`): orientation and descriptor use
    /// the gradients of `gauss[s]`, as VLFeat does (not the level nearest the refined scale).
    level: usize,
    x: f32,
    y: f32,
    sigma_oct: f32,
}

// Neighbour offsets read clearer as indices than as zipped iterators.
#[allow(clippy::needless_range_loop)]
#[inline(never)]
fn detect_rows(
    oct: &Octave,
    oi: usize,
    s: usize,
    rows: std::ops::Range<usize>,
    ss: &ScaleSpace,
    opts: &SiftOptions,
) -> Vec<Candidate> {
    let w = oct.width();
    // VLFeat screens with 80% of the peak threshold before refinement, which may raise the value.
    let pre = 0.8 * opts.peak_threshold;
    let mut found = Vec::new();
    let mut mask = vec![0u8; w];
    {
        let (d0, d1, d2) = (&oct.dog[s - 1].data, &oct.dog[s].data, &oct.dog[s + 1].data);
        for y in rows {
            let row = y * w;
            // Branch-free screen (SIMD lanes): above threshold and beyond the four in-level neighbours.
            // Few pixels pass, and only those get the full 26-neighbour test.
            screen_row(
                &d1[row..row + w],
                &d1[row - w..row],
                &d1[row + w..row + 2 * w],
                pre,
                &mut mask,
            );
            // Eight mask bytes at a time: most words are zero.
            for (k, word) in mask.chunks(8).enumerate() {
                let mut bytes = [0u8; 8];
                bytes[..word.len()].copy_from_slice(word);
                if u64::from_ne_bytes(bytes) == 0 {
                    continue;
                }
                for (j, &m) in word.iter().enumerate() {
                    if m == 0 {
                        continue;
                    }
                    let x = 8 * k + j;
                    let i = row + x;
                    if !is_extremum(d1[i], i, w, d0, d1, d2) {
                        continue;
                    }
                    if let Some(c) = refine(oct, oi, s, x, y, ss, opts) {
                        found.push(c);
                    }
                }
            }
        }
    }
    found
}

/// `mask[x] = 1` where `c[x]` passes the screen (|v| ≥ pre and beyond its four in-level neighbours),
/// 0 elsewhere, the first and last columns included (never candidates).
fn screen_row(c: &[f32], up: &[f32], down: &[f32], pre: f32, mask: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if crate::pyramid::has_avx512() {
        // SAFETY: the CPU supports AVX-512 F/BW/VL, checked just above.
        return unsafe { screen_row_avx512(c, up, down, pre, mask) };
    } else if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { screen_row_avx2(c, up, down, pre, mask) };
    }
    screen_row_impl(c, up, down, pre, mask)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn screen_row_avx512(c: &[f32], up: &[f32], down: &[f32], pre: f32, mask: &mut [u8]) {
    screen_row_impl(c, up, down, pre, mask)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn screen_row_avx2(c: &[f32], up: &[f32], down: &[f32], pre: f32, mask: &mut [u8]) {
    screen_row_impl(c, up, down, pre, mask)
}

#[inline(always)]
fn screen_row_impl(c: &[f32], up: &[f32], down: &[f32], pre: f32, mask: &mut [u8]) {
    let w = c.len();
    let (up, down, mask) = (&up[..w], &down[..w], &mut mask[..w]);
    mask[0] = 0;
    mask[w - 1] = 0;
    let (left, mid, right) = (&c[..w - 2], &c[1..w - 1], &c[2..]);
    for x in 0..w - 2 {
        let v = mid[x];
        let (l, r, u, d) = (left[x], right[x], up[x + 1], down[x + 1]);
        let is_max = (v >= pre) & (v > l) & (v > r) & (v > u) & (v > d);
        let is_min = (v <= -pre) & (v < l) & (v < r) & (v < u) & (v < d);
        mask[x + 1] = (is_max | is_min) as u8;
    }
}

#[inline]
fn is_extremum(v: f32, i: usize, w: usize, d0: &[f32], d1: &[f32], d2: &[f32]) -> bool {
    let offs = [
        i - w - 1,
        i - w,
        i - w + 1,
        i - 1,
        i,
        i + 1,
        i + w - 1,
        i + w,
        i + w + 1,
    ];
    if v > 0.0 {
        offs.iter()
            .all(|&j| d0[j] < v && d2[j] < v && (j == i || d1[j] < v))
    } else {
        offs.iter()
            .all(|&j| d0[j] > v && d2[j] > v && (j == i || d1[j] > v))
    }
}

/// Newton steps on the DoG's quadratic model (Lowe §4); moves to the neighbouring pixel while the offset
/// exceeds 0.6, at most 5 times, then applies the contrast and edge tests.
#[inline(never)]
fn refine(
    oct: &Octave,
    oi: usize,
    s: usize,
    x0: usize,
    y0: usize,
    ss: &ScaleSpace,
    opts: &SiftOptions,
) -> Option<Candidate> {
    let (w, h) = (oct.width(), oct.height());
    let (mut x, mut y) = (x0, y0);
    let mut b = [0.0f32; 3];
    let mut g = [0.0f32; 3];
    let mut hxx = 0.0;
    let mut hyy = 0.0;
    let mut hxy = 0.0;
    let mut v = 0.0;
    for _ in 0..5 {
        let d0 = &oct.dog[s - 1].data;
        let d1 = &oct.dog[s].data;
        let d2 = &oct.dog[s + 1].data;
        let i = y * w + x;
        let at = |d: &[f32], dx: isize, dy: isize| d[(i as isize + dy * w as isize + dx) as usize];
        v = d1[i];
        g = [
            0.5 * (at(d1, 1, 0) - at(d1, -1, 0)),
            0.5 * (at(d1, 0, 1) - at(d1, 0, -1)),
            0.5 * (d2[i] - d0[i]),
        ];
        hxx = at(d1, 1, 0) + at(d1, -1, 0) - 2.0 * v;
        hyy = at(d1, 0, 1) + at(d1, 0, -1) - 2.0 * v;
        let hss = d2[i] + d0[i] - 2.0 * v;
        hxy = 0.25 * (at(d1, 1, 1) - at(d1, -1, 1) - at(d1, 1, -1) + at(d1, -1, -1));
        let hxs = 0.25 * (at(d2, 1, 0) - at(d2, -1, 0) - at(d0, 1, 0) + at(d0, -1, 0));
        let hys = 0.25 * (at(d2, 0, 1) - at(d2, 0, -1) - at(d0, 0, 1) + at(d0, 0, -1));
        let hm = [[hxx, hxy, hxs], [hxy, hyy, hys], [hxs, hys, hss]];
        b = solve3(&hm, &[-g[0], -g[1], -g[2]])?;
        let dx = if b[0] > 0.6 && x < w - 2 {
            1
        } else if b[0] < -0.6 && x > 1 {
            -1
        } else {
            0
        };
        let dy = if b[1] > 0.6 && y < h - 2 {
            1
        } else if b[1] < -0.6 && y > 1 {
            -1
        } else {
            0
        };
        if dx == 0 && dy == 0 {
            break;
        }
        x = (x as isize + dx) as usize;
        y = (y as isize + dy) as usize;
    }
    if b.iter().any(|v| v.abs() >= 1.5 || !v.is_finite()) {
        return None;
    }
    let peak = v + 0.5 * (g[0] * b[0] + g[1] * b[1] + g[2] * b[2]);
    if peak.abs() < opts.peak_threshold {
        return None;
    }
    let det = hxx * hyy - hxy * hxy;
    let tr = hxx + hyy;
    let r = opts.edge_threshold;
    if det <= 0.0 || tr * tr / det >= (r + 1.0) * (r + 1.0) / r {
        return None;
    }
    let xf = x as f32 + b[0];
    let yf = y as f32 + b[1];
    let sf = s as f32 + b[2];
    if xf < 0.0 || yf < 0.0 || xf > (w - 1) as f32 || yf > (h - 1) as f32 {
        return None;
    }
    let sigma_oct = ss.sigma(sf);
    let level = s;
    Some(Candidate {
        octave: oi,
        level,
        x: xf,
        y: yf,
        sigma_oct,
    })
}

/// Solves the 3x3 system by Gaussian elimination with partial pivoting; `None` when singular.
#[allow(clippy::needless_range_loop)]
fn solve3(a: &[[f32; 3]; 3], b: &[f32; 3]) -> Option<[f32; 3]> {
    let mut m = [
        [a[0][0], a[0][1], a[0][2], b[0]],
        [a[1][0], a[1][1], a[1][2], b[1]],
        [a[2][0], a[2][1], a[2][2], b[2]],
    ];
    for c in 0..3 {
        let p = (c..3).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[p][c].abs() < 1e-10 {
            return None;
        }
        m.swap(c, p);
        for r in c + 1..3 {
            let f = m[r][c] / m[c][c];
            for k in c..4 {
                m[r][k] -= f * m[c][k];
            }
        }
    }
    let mut x = [0.0f32; 3];
    for r in (0..3).rev() {
        let mut s = m[r][3];
        for k in r + 1..3 {
            s -= m[r][k] * x[k];
        }
        x[r] = s / m[r][r];
    }
    Some(x)
}

/// Gradient magnitude and direction (in [0, 2π)) of every pixel by central differences (one-sided at the
/// border, as VLFeat), as two planes. The interior loop is branch-free so it runs in SIMD lanes.
struct Gradient {
    mag: Vec<f32>,
    ang: Vec<f32>,
}

#[inline(never)]
fn gradient_polar(img: &GrayImage) -> Gradient {
    let (w, h) = (img.width, img.height);
    // Every pixel is written below, so recycled planes need no clearing.
    let mut mag = scratch_plane(w * h);
    let mut ang = scratch_plane(w * h);
    mag.par_chunks_mut(w)
        .zip(ang.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (mrow, arow))| gradient_row_dispatch(img, y, mrow, arow));
    Gradient { mag, ang }
}

/// One row of [`gradient_polar`]; inlined into the plain and the AVX2 wrappers (same bits from both).
#[inline(always)]
fn gradient_row(img: &GrayImage, y: usize, mrow: &mut [f32], arow: &mut [f32]) {
    let (w, h) = (img.width, img.height);
    let c = img.row(y);
    let up = img.row(y.saturating_sub(1));
    let down = img.row((y + 1).min(h - 1));
    let fy = if y == 0 || y == h - 1 { 1.0 } else { 0.5 };
    // Interior columns: gx from the row's neighbours, gy from the rows above and below.
    for x in 1..w - 1 {
        let gx = 0.5 * (c[x + 1] - c[x - 1]);
        let gy = fy * (down[x] - up[x]);
        mrow[x] = (gx * gx + gy * gy).sqrt();
        arow[x] = fast_atan2_2pi(gy, gx);
    }
    for x in [0, w - 1] {
        let gx = if x == 0 {
            c[1] - c[0]
        } else {
            c[w - 1] - c[w - 2]
        };
        let gy = fy * (down[x] - up[x]);
        mrow[x] = (gx * gx + gy * gy).sqrt();
        arow[x] = fast_atan2_2pi(gy, gx);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn gradient_row_avx2(img: &GrayImage, y: usize, mrow: &mut [f32], arow: &mut [f32]) {
    gradient_row(img, y, mrow, arow)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn gradient_row_avx512(img: &GrayImage, y: usize, mrow: &mut [f32], arow: &mut [f32]) {
    gradient_row(img, y, mrow, arow)
}

fn gradient_row_dispatch(img: &GrayImage, y: usize, mrow: &mut [f32], arow: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if crate::pyramid::has_avx512() {
        // SAFETY: the CPU supports AVX-512 F/BW/VL, checked just above.
        unsafe { gradient_row_avx512(img, y, mrow, arow) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { gradient_row_avx2(img, y, mrow, arow) };
        return;
    }
    gradient_row(img, y, mrow, arow)
}

/// atan2 in [0, 2π) with a polynomial for the arctangent on [0, 1] (error below 1e-5 rad): several times
/// cheaper than `f32::atan2`, precise far below a histogram bin, and written with selects only so a loop
/// over it vectorises.
#[inline(always)]
fn fast_atan2_2pi(y: f32, x: f32) -> f32 {
    let ax = x.abs();
    let ay = y.abs();
    let mx = ax.max(ay);
    let a = ax.min(ay) / mx.max(f32::MIN_POSITIVE);
    let s = a * a;
    let mut r = ((((-0.013_480_47 * s + 0.057_477_314) * s - 0.121_239_07) * s + 0.195_635_52) * s
        - 0.332_994_57)
        * s
        * a
        + 0.999_995_6 * a;
    r = if ay > ax { 0.5 * PI - r } else { r };
    r = if x < 0.0 { PI - r } else { r };
    r = if y < 0.0 { 2.0 * PI - r } else { r };
    if r >= 2.0 * PI { 0.0 } else { r }
}

/// The window's Gaussian weights along one axis: `exp(-(i - c)² / (2σ²))` for `i` in `lo..=hi`.
fn axis_weights(lo: isize, hi: isize, c: f32, sigma: f32, out: &mut [f32]) {
    let inv = -1.0 / (2.0 * sigma * sigma);
    for (k, o) in out.iter_mut().enumerate().take((hi - lo + 1) as usize) {
        let d = (lo + k as isize) as f32 - c;
        *o = (d * d * inv).exp();
    }
}

/// Dominant orientations (VLFeat): a 36-bin histogram of gradient directions weighted by magnitude and a
/// Gaussian of 1.5σ, smoothed six times, peaks within 80% of the maximum, each refined by a parabola.
/// Writes up to 4 angles, strongest first, and returns their count.
fn orientations(grad: &Gradient, w: usize, h: usize, c: &Candidate, out: &mut [f32; 4]) -> usize {
    #[cfg(target_arch = "x86_64")]
    if crate::pyramid::has_avx512() {
        // SAFETY: the CPU supports AVX-512 F/BW/VL, checked just above.
        return unsafe { orientations_avx512(grad, w, h, c, out) };
    } else if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { orientations_avx2(grad, w, h, c, out) };
    }
    orientations_impl(grad, w, h, c, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn orientations_avx512(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    out: &mut [f32; 4],
) -> usize {
    orientations_impl(grad, w, h, c, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn orientations_avx2(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    out: &mut [f32; 4],
) -> usize {
    orientations_impl(grad, w, h, c, out)
}

/// Asks the CPU to bring `mag[i0..=i1]` and `ang[i0..=i1]` into cache (a hint; nothing on other CPUs).
#[inline(always)]
fn prefetch_span(mag: &[f32], ang: &[f32], i0: usize, i1: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let i1 = i1.min(mag.len().min(ang.len()).saturating_sub(1));
        let mut i = i0;
        while i <= i1 {
            // SAFETY: prefetching is a hint that never faults; the addresses lie inside the planes.
            #[allow(unused_unsafe)]
            unsafe {
                use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
                _mm_prefetch::<_MM_HINT_T0>(mag.as_ptr().add(i) as *const i8);
                _mm_prefetch::<_MM_HINT_T0>(ang.as_ptr().add(i) as *const i8);
            }
            i += 16;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (mag, ang, i0, i1);
}

/// Pixels per chunk of the branch-free passes in [`orientations_impl`] and [`descriptor_impl`].
const CHUNK: usize = 64;

/// The columns `xx` of row offset `dy` whose `(xx - cx)` may satisfy `lo < a·dx + b < hi` for both
/// constraints given, widened by a pixel on each side (the exact test is applied per pixel afterwards).
#[inline(always)]
fn span_of(cx: f32, x0: isize, x1: isize, cons: &[(f32, f32, f32, f32)]) -> Option<(isize, isize)> {
    let mut dmin = f32::NEG_INFINITY;
    let mut dmax = f32::INFINITY;
    for &(a, b, lo, hi) in cons {
        if a == 0.0 {
            if b <= lo || b >= hi {
                return None;
            }
            continue;
        }
        let (p, q) = ((lo - b) / a, (hi - b) / a);
        dmin = dmin.max(p.min(q));
        dmax = dmax.min(p.max(q));
    }
    if dmin > dmax {
        return None;
    }
    let xa = ((cx + dmin).floor() as isize).saturating_sub(1).max(x0);
    let xb = ((cx + dmax).ceil() as isize).saturating_add(1).min(x1);
    (xa <= xb).then_some((xa, xb))
}

/// [`orientations`]' body, inlined into each `target_feature` build: per row, only the columns inside
/// the circle, with the weights and bins of a chunk of pixels computed branch-free (SIMD lanes) before
/// the scalar accumulation, in the same order and with the same operations as a plain loop.
#[inline(always)]
fn orientations_impl(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    out: &mut [f32; 4],
) -> usize {
    let sigmaw = 1.5 * c.sigma_oct;
    let rad = (3.0 * sigmaw).floor().max(1.0) as isize;
    let xi = c.x.round() as isize;
    let yi = c.y.round() as isize;
    let (x0, x1) = ((xi - rad).max(0), (xi + rad).min(w as isize - 1));
    let (y0, y1) = ((yi - rad).max(0), (yi + rad).min(h as isize - 1));
    let mut wx = [0.0f32; 160];
    let mut wy = [0.0f32; 160];
    if (x1 - x0 + 1) as usize > wx.len() || (y1 - y0 + 1) as usize > wy.len() || x1 < x0 || y1 < y0
    {
        return 0;
    }
    axis_weights(x0, x1, c.x, sigmaw, &mut wx);
    axis_weights(y0, y1, c.y, sigmaw, &mut wy);
    let r2max = (rad * rad) as f32 + 0.6;
    let mut hist2 = [[0.0f32; ORI_BINS]; 2];
    let bins_per_rad = ORI_BINS as f32 / (2.0 * PI);
    let mut lo_w = [0.0f32; CHUNK];
    let mut hi_w = [0.0f32; CHUNK];
    let mut lo_i = [0u32; CHUNK];
    let mut hi_i = [0u32; CHUNK];
    for yy in y0..=y1 {
        let dy = yy as f32 - c.y;
        let rem = r2max - dy * dy;
        if rem <= 0.0 {
            continue;
        }
        let half = rem.sqrt();
        let xa = ((c.x - half).floor() as isize - 1).max(x0);
        let xb = ((c.x + half).ceil() as isize + 1).min(x1);
        if xa > xb {
            continue;
        }
        let wyy = wy[(yy - y0) as usize];
        let mrow = &grad.mag[yy as usize * w..(yy as usize + 1) * w];
        let arow = &grad.ang[yy as usize * w..(yy as usize + 1) * w];
        let ahead = yy as usize + 2;
        if ahead < h {
            prefetch_span(
                &grad.mag,
                &grad.ang,
                ahead * w + xa as usize,
                ahead * w + xb as usize,
            );
        }
        let mut xs = xa;
        while xs <= xb {
            let n = ((xb - xs + 1) as usize).min(CHUNK);
            let (xsu, wxo) = (xs as usize, (xs - x0) as usize);
            let (m, a, wxs) = (&mrow[xsu..xsu + n], &arow[xsu..xsu + n], &wx[wxo..wxo + n]);
            for k in 0..n {
                // i32 rather than isize: converts in SIMD lanes, and exactly (small integers).
                let dx = (xs as i32 + k as i32) as f32 - c.x;
                let inside = dx * dx + dy * dy < r2max;
                let wgt = if inside { m[k] * wyy * wxs[k] } else { 0.0 };
                // Linear interpolation between the two nearest bin centres: bin b - 1 (mod 36) and b
                // share the weight; b is in 0..=36.
                let fbin = a[k] * bins_per_rad + 0.5;
                // SAFETY: fbin is finite and in [0.5, 36.5) (angles lie in [0, 2π)); the unchecked
                // conversion vectorises where the saturating `as` does not.
                let b = unsafe { fbin.to_int_unchecked::<i32>() } as u32;
                let r = fbin - b as f32;
                let bi = if b == 0 { ORI_BINS as u32 - 1 } else { b - 1 };
                let bj = if bi + 1 == ORI_BINS as u32 { 0 } else { bi + 1 };
                lo_w[k] = (1.0 - r) * wgt;
                hi_w[k] = r * wgt;
                lo_i[k] = bi.min(ORI_BINS as u32 - 1);
                hi_i[k] = bj.min(ORI_BINS as u32 - 1);
            }
            // Alternate pixels into two copies: neighbours mostly hit the same bins.
            for k in 0..n {
                let hist = &mut hist2[k & 1];
                hist[lo_i[k] as usize] += lo_w[k];
                hist[hi_i[k] as usize] += hi_w[k];
            }
            xs += n as isize;
        }
    }
    let mut hist = [0.0f32; ORI_BINS];
    for (i, h) in hist.iter_mut().enumerate() {
        *h = hist2[0][i] + hist2[1][i];
    }
    for _ in 0..6 {
        let prev = hist;
        for i in 0..ORI_BINS {
            hist[i] =
                (prev[(i + ORI_BINS - 1) % ORI_BINS] + prev[i] + prev[(i + 1) % ORI_BINS]) / 3.0;
        }
    }
    let max = hist.iter().copied().fold(0.0f32, f32::max);
    if max <= 0.0 {
        return 0;
    }
    let mut peaks: Vec<(f32, f32)> = Vec::with_capacity(4);
    for i in 0..ORI_BINS {
        let hm = hist[(i + ORI_BINS - 1) % ORI_BINS];
        let h0 = hist[i];
        let hp = hist[(i + 1) % ORI_BINS];
        if h0 > 0.8 * max && h0 > hm && h0 > hp {
            let den = hp + hm - 2.0 * h0;
            let di = if den.abs() > 0.0 {
                -0.5 * (hp - hm) / den
            } else {
                0.0
            };
            let th = 2.0 * PI * (i as f32 + di + 0.5) / ORI_BINS as f32;
            peaks.push((h0, th.rem_euclid(2.0 * PI)));
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.total_cmp(&b.1)));
    let n = peaks.len().min(4);
    for (o, p) in out.iter_mut().zip(&peaks) {
        *o = p.1;
    }
    n
}

/// The 4x4x8 descriptor (VLFeat's construction): bins of 3σ pixels, a Gaussian window of half the
/// descriptor width, each gradient spread over the 8 nearest (x, y, θ) bins with trilinear weights.
fn descriptor(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    angle: f32,
    opts: &SiftOptions,
) -> [u8; DESCRIPTOR_LEN] {
    #[cfg(target_arch = "x86_64")]
    if crate::pyramid::has_avx512() {
        // SAFETY: the CPU supports AVX-512 F/BW/VL, checked just above.
        return unsafe { descriptor_avx512(grad, w, h, c, angle, opts) };
    } else if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { descriptor_avx2(grad, w, h, c, angle, opts) };
    }
    descriptor_impl(grad, w, h, c, angle, opts)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn descriptor_avx512(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    angle: f32,
    opts: &SiftOptions,
) -> [u8; DESCRIPTOR_LEN] {
    descriptor_impl(grad, w, h, c, angle, opts)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn descriptor_avx2(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    angle: f32,
    opts: &SiftOptions,
) -> [u8; DESCRIPTOR_LEN] {
    descriptor_impl(grad, w, h, c, angle, opts)
}

/// [`descriptor`]'s body, inlined into each `target_feature` build. Per row only the columns that can
/// fall inside the rotated 4x4-bin square are visited; for a chunk of them the bins and the eight
/// trilinear weights are computed branch-free (SIMD lanes; outside pixels get weight 0), then added to the
/// histogram in pixel order, so the sums are those of a plain per-pixel loop.
#[inline(always)]
fn descriptor_impl(
    grad: &Gradient,
    w: usize,
    h: usize,
    c: &Candidate,
    angle: f32,
    opts: &SiftOptions,
) -> [u8; DESCRIPTOR_LEN] {
    const MAGNIF: f32 = 3.0;
    let sbp = MAGNIF * c.sigma_oct;
    let rad = (std::f32::consts::SQRT_2 * sbp * (NBP as f32 + 1.0) * 0.5 + 0.5).floor() as isize;
    let xi = c.x.round() as isize;
    let yi = c.y.round() as isize;
    let (x0, x1) = ((xi - rad).max(1), (xi + rad).min(w as isize - 2));
    let (y0, y1) = ((yi - rad).max(1), (yi + rad).min(h as isize - 2));
    // Padded histogram: spatial bins -1..=4 and orientation bins 0..=8 so the trilinear spread needs no
    // branches; the border cells are discarded afterwards.
    const PX: usize = NBP + 2;
    const PT: usize = NBO + 1;
    // Two interleaved copies (even and odd pixels of a chunk) so that neighbouring pixels, which mostly
    // hit the same bins, do not wait on each other's stores.
    let mut hist2 = [[0.0f32; PX * PX * PT]; 2];
    let (st, ct) = angle.sin_cos();
    let inv_sbp = 1.0 / sbp;
    // Window σ = NBP / 2 bins, i.e. 2 · sbp pixels; separable in (x, y) because rotation keeps distances.
    let wsig = 0.5 * NBP as f32 * sbp;
    let mut wx = [0.0f32; 512];
    let mut wy = [0.0f32; 512];
    if x1 < x0 || y1 < y0 || (x1 - x0 + 1) as usize > wx.len() || (y1 - y0 + 1) as usize > wy.len()
    {
        return [0u8; DESCRIPTOR_LEN];
    }
    axis_weights(x0, x1, c.x, wsig, &mut wx);
    axis_weights(y0, y1, c.y, wsig, &mut wy);
    let half = NBP as f32 * 0.5;
    let nbo_per_rad = NBO as f32 / (2.0 * PI);
    let (lo, hi) = (-0.5f32, NBP as f32 + 0.5);
    let mut base_i = [0u32; CHUNK];
    // The eight trilinear weights of each pixel, one array per weight (plain SIMD stores).
    let mut wts = [[0.0f32; CHUNK]; 8];
    for yy in y0..=y1 {
        let dy = yy as f32 - c.y;
        let (sdy, cdy) = (st * dy, ct * dy);
        // nx = (ct·dx + st·dy) / sbp + half and ny = (-st·dx + ct·dy) / sbp + half, both in (lo, hi).
        let cons = [
            (ct * inv_sbp, sdy * inv_sbp + half, lo, hi),
            (-st * inv_sbp, cdy * inv_sbp + half, lo, hi),
        ];
        let Some((xa, xb)) = span_of(c.x, x0, x1, &cons) else {
            continue;
        };
        let wyy = wy[(yy - y0) as usize];
        let mrow = &grad.mag[yy as usize * w..(yy as usize + 1) * w];
        let arow = &grad.ang[yy as usize * w..(yy as usize + 1) * w];
        // The rows two below are read soon (about the same columns): ask for them now.
        let ahead = yy as usize + 2;
        if ahead < h {
            prefetch_span(
                &grad.mag,
                &grad.ang,
                ahead * w + xa as usize,
                ahead * w + xb as usize,
            );
        }
        let mut xs = xa;
        while xs <= xb {
            let n = ((xb - xs + 1) as usize).min(CHUNK);
            let (xsu, wxo) = (xs as usize, (xs - x0) as usize);
            let (m, a, wxs) = (&mrow[xsu..xsu + n], &arow[xsu..xsu + n], &wx[wxo..wxo + n]);
            for k in 0..n {
                let dx = (xs as i32 + k as i32) as f32 - c.x;
                // Position in bin units, rotated into the keypoint's frame, origin at the window's corner.
                let nx = (ct * dx + sdy) * inv_sbp + half;
                let ny = (-st * dx + cdy) * inv_sbp + half;
                let inside = nx > lo && ny > lo && nx < hi && ny < hi;
                let mut t = (a[k] - angle) * nbo_per_rad;
                t = if t < 0.0 { t + NBO as f32 } else { t };
                t = if t >= NBO as f32 { t - NBO as f32 } else { t };
                let mag = if inside { m[k] * wyy * wxs[k] } else { 0.0 };
                // Bin centres at 0.5, 1.5, ...: the lower neighbour of nx is floor(nx - 0.5), computed as
                // a truncation of nx + 0.5 (positive inside the square).
                // SAFETY: nx, ny lie within a few bins of the square (the row span is clipped to it,
                // give or take a pixel) and t in [0, 8]: finite and far inside i32, so the unchecked
                // conversions (which vectorise, unlike the saturating `as`) are exact truncations.
                let (ixf, iyf, it) = unsafe {
                    (
                        (nx + 0.5).to_int_unchecked::<i32>(),
                        (ny + 0.5).to_int_unchecked::<i32>(),
                        t.to_int_unchecked::<i32>(),
                    )
                };
                let rx = nx + 0.5 - ixf as f32;
                let ry = ny + 0.5 - iyf as f32;
                let rt = t - it as f32;
                let ix = ixf.clamp(0, NBP as i32) as u32;
                let iy = iyf.clamp(0, NBP as i32) as u32;
                let it = it.clamp(0, NBO as i32 - 1) as u32;
                base_i[k] = (iy * PX as u32 + ix) * PT as u32 + it;
                let v00 = mag * (1.0 - ry) * (1.0 - rx);
                let v01 = mag * (1.0 - ry) * rx;
                let v10 = mag * ry * (1.0 - rx);
                let v11 = mag * ry * rx;
                wts[0][k] = v00 * (1.0 - rt);
                wts[1][k] = v00 * rt;
                wts[2][k] = v01 * (1.0 - rt);
                wts[3][k] = v01 * rt;
                wts[4][k] = v10 * (1.0 - rt);
                wts[5][k] = v10 * rt;
                wts[6][k] = v11 * (1.0 - rt);
                wts[7][k] = v11 * rt;
            }
            for k in 0..n {
                let hist = &mut hist2[k & 1];
                // base_i ≤ 259 always (ix, iy ≤ 4, it ≤ 7); the min only tells the compiler, so the
                // eight updates need no bounds checks.
                const MAX_BASE: usize = (NBP * PX + NBP) * PT + NBO - 1;
                let b = (base_i[k] as usize).min(MAX_BASE);
                hist[b] += wts[0][k];
                hist[b + 1] += wts[1][k];
                hist[b + PT] += wts[2][k];
                hist[b + PT + 1] += wts[3][k];
                hist[b + PX * PT] += wts[4][k];
                hist[b + PX * PT + 1] += wts[5][k];
                hist[b + PX * PT + PT] += wts[6][k];
                hist[b + PX * PT + PT + 1] += wts[7][k];
            }
            xs += n as isize;
        }
    }
    let mut hist = [0.0f32; PX * PX * PT];
    for (i, h) in hist.iter_mut().enumerate() {
        *h = hist2[0][i] + hist2[1][i];
    }
    let mut d = [0.0f32; DESCRIPTOR_LEN];
    for by in 0..NBP {
        for bx in 0..NBP {
            let cell = ((by + 1) * PX + bx + 1) * PT;
            for t in 0..NBO {
                let mut v = hist[cell + t];
                if t == 0 {
                    // Orientation bin 8 is bin 0 wrapped around.
                    v += hist[cell + NBO];
                }
                d[(by * NBP + bx) * NBO + t] = v;
            }
        }
    }
    normalize_and_quantize(&mut d, opts.normalization)
}

/// Lowe's normalise / clip 0.2 / renormalise, then RootSIFT if asked, then COLMAP's uint8 quantisation
/// `min(255, round(512 v))` (components of a unit vector rarely exceed 0.5). Inlined into the descriptor's
/// SIMD builds.
#[inline(always)]
fn normalize_and_quantize(
    d: &mut [f32; DESCRIPTOR_LEN],
    norm: Normalization,
) -> [u8; DESCRIPTOR_LEN] {
    let l2 = |d: &[f32]| d.iter().map(|v| v * v).sum::<f32>().sqrt();
    let n = l2(d);
    if n > 0.0 {
        for v in d.iter_mut() {
            *v = (*v / n).min(0.2);
        }
        let n = l2(d);
        if n > 0.0 {
            for v in d.iter_mut() {
                *v /= n;
            }
        }
    }
    if norm == Normalization::L1Root {
        let l1: f32 = d.iter().sum();
        if l1 > 0.0 {
            for v in d.iter_mut() {
                *v = (*v / l1).sqrt();
            }
        }
    }
    let mut out = [0u8; DESCRIPTOR_LEN];
    for (o, &v) in out.iter_mut().zip(d.iter()) {
        *o = (512.0 * v).round().clamp(0.0, 255.0) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_images_skip_the_upsampled_octave_and_keep_the_same_features() {
        // A textured image of 2.3 MP: blurred seeded noise, features at many scales.
        let (w, h) = (1600, 1440);
        let mut state = 12345u64;
        let noise: Vec<f32> = (0..w * h)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect();
        let img = GrayImage::from_vec(w, h, noise).unwrap();
        let img = crate::pyramid::gaussian_blur(&img, 2.0);
        let opts = SiftOptions {
            max_num_features: 1500,
            ..SiftOptions::default()
        };
        let fast = extract(&img, &opts, true).unwrap();
        let full = extract(&img, &opts, false).unwrap();
        assert!(fast.len() >= 1500 && full.len() >= 1500);
        // Octave 0 comes from the input directly rather than from the up-sampled octave: the same
        // keypoints, up to small shifts of the interpolated extrema.
        let close = fast
            .keypoints
            .iter()
            .filter(|a| {
                full.keypoints.iter().any(|b| {
                    (a.x - b.x).abs() < 0.3
                        && (a.y - b.y).abs() < 0.3
                        && (a.scale / b.scale - 1.0).abs() < 0.05
                })
            })
            .count();
        assert!(
            close as f64 >= 0.9 * fast.len() as f64,
            "{close} of {} keypoints also in the full pyramid",
            fast.len()
        );
    }

    fn cand(octave: usize, level: usize) -> Candidate {
        Candidate {
            octave,
            level,
            x: 0.0,
            y: 0.0,
            sigma_oct: 1.6,
        }
    }

    #[test]
    fn cap_keeps_whole_levels_from_the_coarsest_as_colmap() {
        // Levels (0,1) x3, (0,2) x2, (1,1) x2, (1,3) x1: finest first.
        let c: Vec<Candidate> = [
            (0, 1),
            (0, 1),
            (0, 1),
            (0, 2),
            (0, 2),
            (1, 1),
            (1, 1),
            (1, 3),
        ]
        .iter()
        .map(|&(o, l)| cand(o, l))
        .collect();
        assert_eq!(first_level_to_keep(&c, 8), 0);
        assert_eq!(first_level_to_keep(&c, 100), 0);
        // 1 + 2 = 3 > 2: the level (1,1) that crosses the cap is kept whole.
        assert_eq!(first_level_to_keep(&c, 2), 5);
        assert_eq!(first_level_to_keep(&c, 3), 3);
        assert_eq!(first_level_to_keep(&c, 0), 7);
        assert_eq!(first_level_to_keep(&[], 5), 0);
    }

    #[test]
    fn same_features_with_one_and_two_threads() {
        let (w, h) = (700, 560);
        let mut state = 99u64;
        let noise: Vec<f32> = (0..w * h)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect();
        let img = GrayImage::from_vec(w, h, noise).unwrap();
        let img = crate::pyramid::gaussian_blur(&img, 1.5);
        let opts = SiftOptions {
            max_num_features: 3000,
            ..SiftOptions::default()
        };
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| extract_sift(&img, &opts).unwrap())
        };
        let one = run(1);
        assert!(one.len() > 3000, "{}", one.len());
        assert_eq!(one, run(2));
        // Planes recycled on this thread from a larger image hold stale values: they must not leak in.
        let first = extract_sift(&img, &opts).unwrap();
        let big = img.resize_area(w + 64, h + 32);
        assert!(!extract_sift(&big, &opts).unwrap().is_empty());
        assert_eq!(first, extract_sift(&img, &opts).unwrap());
        assert_eq!(first, one);
    }

    #[test]
    fn fast_atan2_matches_std() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let t = i as f32 * 0.0031 - 3.1;
            for r in [0.01f32, 1.0, 7.0] {
                let (y, x) = (r * t.sin(), r * t.cos());
                let want = y.atan2(x).rem_euclid(2.0 * PI);
                let got = fast_atan2_2pi(y, x);
                let mut e = (want - got).abs();
                e = e.min(2.0 * PI - e);
                worst = worst.max(e);
            }
        }
        assert!(worst < 2e-5, "{worst}");
    }

    #[test]
    fn affine_round_trip() {
        let k = Keypoint {
            x: 10.5,
            y: 3.25,
            scale: 2.5,
            orientation: 0.7,
        };
        let back = Keypoint::from_affine(&k.to_affine());
        assert!((back.scale - 2.5).abs() < 1e-5 && (back.orientation - 0.7).abs() < 1e-5);
    }

    /// A bright Gaussian blob of σ_b is a DoG extremum at σ ≈ σ_b, at its centre.
    #[test]
    fn blob_is_found_at_its_centre_and_scale() {
        let (w, h) = (96, 80);
        let (cx, cy, sb) = (40.5f32, 37.5f32, 4.0f32);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
                0.2 + 0.6 * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * sb * sb)).exp()
            })
            .collect();
        let img = GrayImage::from_vec(w, h, data).unwrap();
        let f = extract_sift(&img, &SiftOptions::default()).unwrap();
        let best = f
            .keypoints
            .iter()
            .min_by(|a, b| {
                let da = (a.x - cx).hypot(a.y - cy);
                let db = (b.x - cx).hypot(b.y - cy);
                da.total_cmp(&db)
            })
            .expect("a keypoint");
        assert!(
            (best.x - cx).abs() < 0.2 && (best.y - cy).abs() < 0.2,
            "{best:?}"
        );
        // A blob of σ_b responds most to DoG σ ≈ σ_b (within the pyramid's discretisation).
        assert!(best.scale > 0.7 * sb && best.scale < 1.4 * sb, "{best:?}");
        assert_eq!(f.descriptors.len(), f.keypoints.len() * DESCRIPTOR_LEN);
    }

    #[test]
    fn options_are_validated() {
        let o = SiftOptions {
            peak_threshold: f32::NAN,
            ..Default::default()
        };
        assert!(o.validate().is_err());
        let o = SiftOptions {
            max_num_features: 0,
            ..Default::default()
        };
        assert!(o.validate().is_err());
    }
}
