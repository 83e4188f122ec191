//! PatchMatch stereo: a depth and a normal per pixel of a reference image, found by propagating and
//! refining plane hypotheses against the source images.
//!
//! The method follows ACMH and ACMM (Xu & Tao, CVPR 2019) with COLMAP's matching cost (Schönberger et al.,
//! ECCV 2016):
//! - **Cost**: 1 − NCC between the reference window and its image in a source through the hypothesis's
//!   plane-induced homography, with bilateral weights (colour and distance to the centre) over a window of
//!   `window_radius` sampled every `window_step` pixels.
//! - **Propagation**: red-black checkerboard. While the pixels of one colour are updated, all of the other
//!   colour are fixed, so rows run in parallel and the result does not depend on the thread count. Each
//!   pixel takes the best hypothesis of each of eight regions around it (four V-shaped near regions and four
//!   long arms), evaluated in every source.
//! - **View selection** per pixel (ACMH): a source counts when at least two candidates match well in it
//!   (cost below a threshold that tightens with the iterations) and few match badly; its weight is the mean
//!   confidence of its good costs. The multi-view cost is the weighted mean over the chosen sources.
//! - **Refinement**: random and perturbed depths and normals, combined with the current ones.
//! - **Coarse to fine** (ACMM): iterations on a pyramid, each level started from the one below, initial
//!   hypotheses from the sparse points where they exist. Finer levels evaluate only the sources the pixel
//!   already chose (the full selection runs at the coarse levels), which makes them several times cheaper.
//! - **Geometric consistency** (a second pass, as COLMAP's `geom_consistency`): the cost adds the
//!   forward-backward reprojection error through each source's depth map, and the result is filtered to the
//!   pixels that at least `filter_min_consistent_views` sources confirm.
//!
//! Coordinates inside are array coordinates (pixel `(col, row)`'s centre at `(col, row)`); cameras come in
//! COLMAP's convention (first centre at (0.5, 0.5)) and are shifted once.

// Index loops over fixed-size arrays are how the window kernels vectorise.
#![allow(clippy::needless_range_loop)]

use cairn_core::Rigid3;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::image::{Gray, Pyramid};
use crate::{MAX_SOURCES, MvsError};

const MAX_WINDOW: usize = 128;
/// The current hypothesis and one from each of the eight regions.
const MAX_CANDIDATES: usize = 9;
const NUM_PROPOSALS: usize = 6;

/// PINHOLE intrinsics in COLMAP's pixel convention.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The intrinsics of the image scaled by `2^-level` (a [`Pyramid`] level), as a matrix in array
    /// coordinates.
    fn array_k(&self, level: usize) -> Matrix3<f64> {
        let s = 0.5f64.powi(level as i32);
        Matrix3::new(
            self.fx * s,
            0.0,
            self.cx * s - 0.5,
            0.0,
            self.fy * s,
            self.cy * s - 0.5,
            0.0,
            0.0,
            1.0,
        )
    }
}

/// An image taking part in stereo: its pyramid, camera and pose.
#[derive(Clone, Copy, Debug)]
pub struct StereoImage<'a> {
    pub pyramid: &'a Pyramid,
    pub intrinsics: Intrinsics,
    pub cam_from_world: Rigid3,
}

/// A reference image, its sources, and what the sparse model knows of its depths.
#[derive(Clone, Debug)]
pub struct StereoProblem<'a> {
    pub reference: StereoImage<'a>,
    pub sources: Vec<StereoImage<'a>>,
    /// Depths to draw random hypotheses from (z in the reference camera).
    pub depth_range: [f32; 2],
    /// `(x, y, depth)` of sparse points in the reference image (COLMAP pixel convention, level 0).
    pub sparse_depths: Vec<[f32; 3]>,
}

/// A depth map and a normal map of one image, with the matching cost of each pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthNormalMap {
    pub width: usize,
    pub height: usize,
    /// z-depth per pixel, row-major; 0 where there is no value (COLMAP's convention).
    pub depth: Vec<f32>,
    /// Three planes (x, y, z) of `width × height`: the unit normal in the camera frame, facing the camera.
    pub normals: Vec<f32>,
    /// The multi-view cost of each pixel's hypothesis (1 − NCC, plus the geometric term in that pass).
    pub cost: Vec<f32>,
}

impl DepthNormalMap {
    pub fn normal(&self, i: usize) -> [f32; 3] {
        let n = self.width * self.height;
        [
            self.normals[i],
            self.normals[n + i],
            self.normals[2 * n + i],
        ]
    }

    /// The share of pixels with a depth.
    pub fn coverage(&self) -> f64 {
        let valid = self.depth.iter().filter(|&&d| d > 0.0).count();
        valid as f64 / self.depth.len().max(1) as f64
    }
}

/// Options of PatchMatch stereo; defaults follow COLMAP and ACMM where they agree.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PatchMatchOptions {
    /// The window's half size in pixels. Default 5 (an 11 × 11 window).
    pub window_radius: usize,
    /// Every how many pixels the window is sampled. Default 2 (ACMM): 36 samples instead of 121.
    pub window_step: usize,
    /// The bilateral weight's colour scale (grey levels in [0, 1]). Default 0.2.
    pub sigma_color: f32,
    /// The bilateral weight's distance scale in pixels. Default 3.
    pub sigma_spatial: f32,
    /// Pyramid levels are added until the longer side is at most this. Default 320: the full view
    /// selection runs there, on a sixteenth of the pixels of a 1280-pixel image.
    pub coarsest_max_size: usize,
    /// Iterations at the coarsest level. Default 6.
    pub coarsest_iterations: usize,
    /// Iterations at each finer level. Default 2.
    pub level_iterations: usize,
    /// Iterations at full size (the photometric pass's last level). Default 2; 1 is about a fifth faster
    /// for 2 % less of the surface within 1 % on the rendered scenes.
    pub finest_iterations: usize,
    /// Iterations of the geometric-consistency pass (at full size). Default 1.
    pub geometric_iterations: usize,
    /// Each pixel weighs at most this many of the sources ACMH's selection chose (the best by weight);
    /// finer levels and the geometric pass evaluate only those. Default 3.
    pub max_views: usize,
    /// The weight of the forward-backward reprojection error in the geometric cost. Default 0.2.
    pub geom_consistency_weight: f32,
    /// The reprojection error is capped at this in the cost. Default 3 px.
    pub geom_consistency_max_px: f32,
    /// After the geometric pass, a pixel is kept when this many sources confirm it. Default 1 (fusion then
    /// asks for more views; two here cost a third of the true surface on the rendered scenes).
    pub filter_min_consistent_views: usize,
    /// ... each within this forward-backward reprojection error. Default 1 px.
    pub filter_max_reproj_px: f32,
    /// ... with a photometric cost (1 − NCC) in that source of at most this. Default 1 (NCC ≥ 0).
    pub filter_max_cost: f32,
}

impl Default for PatchMatchOptions {
    fn default() -> Self {
        Self {
            window_radius: 5,
            window_step: 2,
            sigma_color: 0.2,
            sigma_spatial: 3.0,
            coarsest_max_size: 320,
            coarsest_iterations: 6,
            level_iterations: 2,
            finest_iterations: 2,
            geometric_iterations: 1,
            max_views: 3,
            geom_consistency_weight: 0.2,
            geom_consistency_max_px: 3.0,
            filter_min_consistent_views: 1,
            filter_max_reproj_px: 1.0,
            filter_max_cost: 1.0,
        }
    }
}

impl PatchMatchOptions {
    pub fn validate(&self) -> Result<(), MvsError> {
        let bad = |field, message: String| Err(MvsError::InvalidOption { field, message });
        if self.window_radius == 0 || self.window_step == 0 || self.window_step > self.window_radius
        {
            return bad(
                "window_radius",
                "the radius and step must be positive, the step at most the radius".into(),
            );
        }
        if self.window_offsets().count > MAX_WINDOW {
            return bad(
                "window_radius",
                format!("the window has more than {MAX_WINDOW} samples; raise window_step"),
            );
        }
        if !(self.sigma_color > 0.0 && self.sigma_spatial > 0.0) {
            return bad(
                "sigma_color",
                "the bilateral scales must be positive".into(),
            );
        }
        if self.coarsest_max_size < 16 {
            return bad("coarsest_max_size", "must be at least 16".into());
        }
        if self.max_views == 0 {
            return bad("max_views", "must be at least 1".into());
        }
        if self.coarsest_iterations == 0 {
            return bad("coarsest_iterations", "must be at least 1".into());
        }
        if !(self.geom_consistency_weight >= 0.0 && self.geom_consistency_max_px > 0.0) {
            return bad(
                "geom_consistency_weight",
                "the weight must be non-negative and the cap positive".into(),
            );
        }
        if self.filter_min_consistent_views == 0
            || !(self.filter_max_reproj_px.is_finite() && self.filter_max_reproj_px > 0.0)
        {
            return bad(
                "filter_min_consistent_views",
                "at least one view within a positive reprojection error".into(),
            );
        }
        Ok(())
    }

    /// The number of pyramid levels for an image of `width × height`.
    pub fn num_levels(&self, width: usize, height: usize) -> usize {
        let mut levels = 1;
        let mut longer = width.max(height);
        while longer > self.coarsest_max_size && levels < 6 {
            longer = longer.div_ceil(2);
            levels += 1;
        }
        levels
    }

    /// The window's samples.
    fn window_offsets(&self) -> WindowOffsets {
        let r = self.window_radius as i64;
        let mut samples: Vec<(i64, i64)> = Vec::new();
        for dv in (-r..=r).step_by(self.window_step) {
            for du in (-r..=r).step_by(self.window_step) {
                samples.push((du, dv));
            }
        }
        // Whole lanes of eight: the samples farthest from the centre (the corners, whose spatial weight is
        // smallest) go first, so 6 × 6 = 36 becomes 32 and the kernel runs four lanes instead of five.
        if samples.len() > LANES {
            samples.sort_by_key(|&(du, dv)| du * du + dv * dv);
            samples.truncate(samples.len() - samples.len() % LANES);
            samples.sort_by_key(|&(du, dv)| (dv, du));
        }
        let mut out = WindowOffsets {
            du: [0.0; MAX_WINDOW],
            dv: [0.0; MAX_WINDOW],
            spatial: [0.0; MAX_WINDOW],
            count: samples.len(),
            len: samples.len().div_ceil(LANES) * LANES,
        };
        for (i, &(du, dv)) in samples.iter().enumerate().take(MAX_WINDOW) {
            let d2 = (du * du + dv * dv) as f32;
            out.du[i] = du as f32;
            out.dv[i] = dv as f32;
            out.spatial[i] = (-d2 / (2.0 * self.sigma_spatial * self.sigma_spatial)).exp();
        }
        out
    }
}

/// Lanes of the window loops: the samples are processed eight at a time (padded with weight-0 samples at
/// the centre), so that the arithmetic vectorises.
const LANES: usize = 8;

/// The window's samples as structure of arrays.
struct WindowOffsets {
    du: [f32; MAX_WINDOW],
    dv: [f32; MAX_WINDOW],
    /// The spatial part of the bilateral weight; 0 for the padding.
    spatial: [f32; MAX_WINDOW],
    /// Real samples.
    count: usize,
    /// `count` rounded up to whole lanes.
    len: usize,
}

/// One plane hypothesis and what it cost.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Hyp {
    depth: f32,
    normal: [f32; 3],
    cost: f32,
    /// The sources chosen for this pixel, one bit each.
    views: u32,
}

const INVALID: Hyp = Hyp {
    depth: 0.0,
    normal: [0.0, 0.0, -1.0],
    cost: 2.0,
    views: 0,
};

/// A source at one level: its image and the parts of the homography that do not depend on the plane.
struct Source<'a> {
    image: &'a Gray,
    /// The image's 2 × 2 blocks ([`Pyramid::quads`]).
    quads: &'a [[f32; 4]],
    /// `K_s R K_r⁻¹`, row-major.
    a: [f32; 9],
    /// `K_s t`.
    b: [f32; 3],
}

/// What the geometric pass needs of a source: its depth map and the transforms between the cameras.
struct GeoSource<'a> {
    depth: &'a [f32],
    width: usize,
    height: usize,
    k: Matrix3<f32>,
    k_inv: Matrix3<f32>,
    src_from_ref_r: Matrix3<f32>,
    src_from_ref_t: Vector3<f32>,
}

/// Everything a pass reads at one level.
struct Level<'a> {
    width: usize,
    height: usize,
    reference: &'a Gray,
    k: Matrix3<f32>,
    /// `1/fx, 1/fy, cx, cy`, for rays.
    inv: [f32; 4],
    sources: Vec<Source<'a>>,
    geo: Vec<GeoSource<'a>>,
    offsets: &'a WindowOffsets,
    options: &'a PatchMatchOptions,
    depth_range: [f32; 2],
    /// Evaluate every source for every candidate (the full view selection), or only the pixel's own.
    full_selection: bool,
    /// Run the AVX2 window kernel.
    avx2: bool,
    seed: u64,
}

/// The reference window at one pixel: its values, normalised weights, mean and variance.
struct Window {
    values: [f32; MAX_WINDOW],
    weights: [f32; MAX_WINDOW],
    mean: f32,
    var: f32,
}

/// A small counter-based generator: the same pixel, pass and iteration draw the same numbers whichever
/// thread runs them.
struct PixelRng(u64);

impl PixelRng {
    fn new(seed: u64, pass: u64, x: usize, y: usize) -> Self {
        Self(splitmix(
            seed ^ splitmix(pass ^ splitmix(((y as u64) << 32) | x as u64)),
        ))
    }
    fn next_f32(&mut self) -> f32 {
        self.0 = splitmix(self.0);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The checkerboard regions (offsets of the other colour: odd Manhattan distance), for the upward direction;
/// the others are its rotations.
const NEAR_UP: [(i32, i32); 6] = [(0, -1), (-1, -2), (1, -2), (0, -3), (-2, -3), (2, -3)];
const FAR_UP: [(i32, i32); 10] = [
    (0, -5),
    (0, -7),
    (0, -9),
    (0, -11),
    (0, -13),
    (0, -15),
    (0, -17),
    (0, -19),
    (0, -21),
    (0, -23),
];

fn rotate(d: (i32, i32), dir: usize) -> (i32, i32) {
    match dir {
        0 => d,
        1 => (d.0, -d.1),
        2 => (d.1, d.0),
        _ => (-d.1, d.0),
    }
}

impl Level<'_> {
    #[inline]
    fn ray(&self, x: f32, y: f32) -> [f32; 3] {
        [
            (x - self.inv[2]) * self.inv[0],
            (y - self.inv[3]) * self.inv[1],
            1.0,
        ]
    }

    #[inline(always)]
    fn window(&self, x: usize, y: usize) -> Option<Window> {
        let (w, h) = (self.width as i64, self.height as i64);
        let img = &self.reference.data;
        let center = img[y * self.width + x];
        let inv_2sc2 = 1.0 / (2.0 * self.options.sigma_color * self.options.sigma_color);
        let mut win = Window {
            values: [0.0; MAX_WINDOW],
            weights: [0.0; MAX_WINDOW],
            mean: 0.0,
            var: 0.0,
        };
        let o = self.offsets;
        let mut sum_w = 0.0;
        for i in 0..o.len.min(MAX_WINDOW) {
            let xx = (x as i64 + o.du[i] as i64).clamp(0, w - 1) as usize;
            let yy = (y as i64 + o.dv[i] as i64).clamp(0, h - 1) as usize;
            let v = img[yy * self.width + xx];
            let dc = v - center;
            let wt = o.spatial[i] * (-dc * dc * inv_2sc2).exp();
            win.values[i] = v;
            win.weights[i] = wt;
            sum_w += wt;
        }
        let inv = 1.0 / sum_w;
        let (mut mean, mut sq) = (0.0, 0.0);
        for i in 0..o.len.min(MAX_WINDOW) {
            win.weights[i] *= inv;
            mean += win.weights[i] * win.values[i];
            sq += win.weights[i] * win.values[i] * win.values[i];
        }
        win.mean = mean;
        win.var = sq - mean * mean;
        // A flat window matches anything: no depth can be told there.
        (win.var > 1e-5).then_some(win)
    }

    /// The plane of a hypothesis as `K⁻ᵀ n / (n · X)`, so that the homography to a source is
    /// `A + b ⊗ plane`; `None` when the plane is seen edge-on or from behind.
    #[inline(always)]
    fn plane(&self, x: usize, y: usize, h: &Hyp) -> Option<[f32; 3]> {
        let ray = self.ray(x as f32, y as f32);
        let n = h.normal;
        let n_dot_ray = n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2];
        let ray_len = (ray[0] * ray[0] + ray[1] * ray[1] + 1.0).sqrt();
        if h.depth <= 0.0 || n_dot_ray > -0.05 * ray_len {
            return None;
        }
        let c = h.depth * n_dot_ray;
        let (ifx, ify, cx, cy) = (self.inv[0], self.inv[1], self.inv[2], self.inv[3]);
        let m = [
            n[0] * ifx,
            n[1] * ify,
            n[2] - n[0] * cx * ifx - n[1] * cy * ify,
        ];
        Some([m[0] / c, m[1] / c, m[2] / c])
    }

    /// 1 − NCC of the window at `(x, y)` against source `s` through `plane`, in [0, 2].
    #[inline(always)]
    fn cost(&self, x: usize, y: usize, win: &Window, plane: &[f32; 3], s: usize) -> f32 {
        let src = &self.sources[s];
        let (a, b) = (&src.a, &src.b);
        let hm = [
            a[0] + b[0] * plane[0],
            a[1] + b[0] * plane[1],
            a[2] + b[0] * plane[2],
            a[3] + b[1] * plane[0],
            a[4] + b[1] * plane[1],
            a[5] + b[1] * plane[2],
            a[6] + b[2] * plane[0],
            a[7] + b[2] * plane[1],
            a[8] + b[2] * plane[2],
        ];
        let (xf, yf) = (x as f32, y as f32);
        let h0 = [
            hm[0] * xf + hm[1] * yf + hm[2],
            hm[3] * xf + hm[4] * yf + hm[5],
            hm[6] * xf + hm[7] * yf + hm[8],
        ];
        // The window's image is a convex quadrilateral when the homography's w is positive at its corners
        // (w is affine): with the corners inside the source, every sample is, and the loop needs no checks.
        let r = self.options.window_radius as f32;
        let (max_u, max_v) = (
            (src.image.width - 1) as f32 - 1e-3,
            (src.image.height - 1) as f32 - 1e-3,
        );
        for (du, dv) in [(-r, -r), (r, -r), (-r, r), (r, r)] {
            let pz = h0[2] + du * hm[6] + dv * hm[7];
            if pz <= 0.0 {
                return 2.0;
            }
            let u = (h0[0] + du * hm[0] + dv * hm[1]) / pz;
            let v = (h0[1] + du * hm[3] + dv * hm[4]) / pz;
            if !(u >= 0.0 && v >= 0.0 && u < max_u && v < max_v) {
                return 2.0;
            }
        }
        #[cfg(target_arch = "x86_64")]
        let (sw_s, sw_ss, sw_rs) = if self.avx2 {
            // SAFETY: `avx2` is set only when the CPU has AVX2 and FMA; the window is inside the image.
            unsafe { window_sums_avx2(src.image, src.quads, self.offsets, win, &hm, &h0) }
        } else {
            window_sums(src.image, self.offsets, win, &hm, &h0)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let (sw_s, sw_ss, sw_rs) = window_sums(src.image, self.offsets, win, &hm, &h0);
        let var_s = sw_ss - sw_s * sw_s;
        if var_s < 1e-5 {
            return 2.0;
        }
        let cov = sw_rs - win.mean * sw_s;
        (1.0 - cov / (win.var * var_s).sqrt()).clamp(0.0, 2.0)
    }

    /// The forward-backward reprojection error in pixels through source `s`'s depth map.
    #[inline(always)]
    fn reprojection_error(&self, x: usize, y: usize, depth: f32, s: usize) -> f32 {
        let g = &self.geo[s];
        let ray = self.ray(x as f32, y as f32);
        let point_ref = Vector3::new(ray[0], ray[1], ray[2]) * depth;
        let point_src = g.src_from_ref_r * point_ref + g.src_from_ref_t;
        if point_src.z <= 0.0 {
            return f32::INFINITY;
        }
        let q = g.k * (point_src / point_src.z);
        let (qx, qy) = (q.x.round(), q.y.round());
        if !(qx >= 0.0 && qy >= 0.0 && (qx as usize) < g.width && (qy as usize) < g.height) {
            return f32::INFINITY;
        }
        let d_src = g.depth[qy as usize * g.width + qx as usize];
        if d_src <= 0.0 {
            return f32::INFINITY;
        }
        let back_src = g.k_inv * Vector3::new(qx, qy, 1.0) * d_src;
        let back_ref = g.src_from_ref_r.transpose() * (back_src - g.src_from_ref_t);
        if back_ref.z <= 0.0 {
            return f32::INFINITY;
        }
        let p = self.k * (back_ref / back_ref.z);
        ((p.x - x as f32).powi(2) + (p.y - y as f32).powi(2)).sqrt()
    }

    fn random_hyp(&self, x: usize, y: usize, rng: &mut PixelRng) -> Hyp {
        let [lo, hi] = self.depth_range;
        let inv = 1.0 / hi + rng.next_f32() * (1.0 / lo - 1.0 / hi);
        Hyp {
            depth: 1.0 / inv,
            normal: self.random_normal(x, y, rng),
            ..INVALID
        }
    }

    fn random_normal(&self, x: usize, y: usize, rng: &mut PixelRng) -> [f32; 3] {
        let ray = self.ray(x as f32, y as f32);
        loop {
            let v = [
                2.0 * rng.next_f32() - 1.0,
                2.0 * rng.next_f32() - 1.0,
                2.0 * rng.next_f32() - 1.0,
            ];
            let len2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
            if !(1e-4..=1.0).contains(&len2) {
                continue;
            }
            let len = len2.sqrt();
            let mut n = [v[0] / len, v[1] / len, v[2] / len];
            if n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2] > 0.0 {
                n = [-n[0], -n[1], -n[2]];
            }
            return n;
        }
    }

    fn perturb_normal(&self, n: [f32; 3], amount: f32, rng: &mut PixelRng) -> [f32; 3] {
        let v = [
            n[0] + amount * (2.0 * rng.next_f32() - 1.0),
            n[1] + amount * (2.0 * rng.next_f32() - 1.0),
            n[2] + amount * (2.0 * rng.next_f32() - 1.0),
        ];
        let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / len, v[1] / len, v[2] / len]
    }

    fn all_views(&self) -> u32 {
        ((1u64 << self.sources.len()) - 1) as u32
    }

    /// The cost of `h` over all sources with a plain mean of the better half, and the sources it matches
    /// in: the start of each level, before any view selection.
    #[inline(always)]
    fn initial_cost(&self, x: usize, y: usize, h: &Hyp) -> Hyp {
        let (Some(win), Some(plane)) = (self.window(x, y), self.plane(x, y, h)) else {
            return Hyp {
                cost: 2.0,
                views: 0,
                ..*h
            };
        };
        let mut costs = [2.0f32; MAX_SOURCES];
        for (s, c) in costs.iter_mut().enumerate().take(self.sources.len()) {
            *c = self.cost(x, y, &win, &plane, s);
        }
        let n = self.sources.len();
        let mut sorted = costs;
        sorted[..n].sort_unstable_by(f32::total_cmp);
        let k = n.div_ceil(2);
        let cost = sorted[..k].iter().sum::<f32>() / k as f32;
        // The better half of the sources, those below 0.8, and always the best one.
        let threshold = sorted[k - 1].min(0.8).max(sorted[0]);
        let mut views = 0u32;
        for (s, &c) in costs.iter().enumerate().take(n) {
            if c <= threshold {
                views |= 1 << s;
            }
        }
        Hyp { cost, views, ..*h }
    }

    /// One red-black update of pixel `(x, y)`: propagation from the other colour, view selection,
    /// refinement.
    #[inline(always)]
    fn update(
        &self,
        x: usize,
        y: usize,
        current: Hyp,
        other: &[Hyp],
        iteration: usize,
        pass: u64,
    ) -> Hyp {
        let Some(win) = self.window(x, y) else {
            return Hyp {
                cost: 2.0,
                ..current
            };
        };
        let hw = self.width.div_ceil(2);
        let at = |xx: i32, yy: i32| -> Option<&Hyp> {
            if xx < 0 || yy < 0 || xx as usize >= self.width || yy as usize >= self.height {
                return None;
            }
            other.get(yy as usize * hw + xx as usize / 2)
        };
        let mut candidates = [INVALID; MAX_CANDIDATES];
        candidates[0] = current;
        let mut num = 1;
        for dir in 0..4 {
            for region in [&NEAR_UP[..], &FAR_UP[..]] {
                let mut best: Option<&Hyp> = None;
                for &d in region {
                    let (dx, dy) = rotate(d, dir);
                    if let Some(h) = at(x as i32 + dx, y as i32 + dy)
                        && h.depth > 0.0
                        && best.is_none_or(|b| h.cost < b.cost)
                    {
                        best = Some(h);
                    }
                }
                if let Some(b) = best {
                    candidates[num] = *b;
                    num += 1;
                }
            }
        }
        let eval_views = if self.full_selection || current.views == 0 {
            self.all_views()
        } else {
            current.views
        };
        let n_src = self.sources.len();
        let mut costs = [[2.0f32; MAX_SOURCES]; MAX_CANDIDATES];
        let mut planes = [None; MAX_CANDIDATES];
        for k in 0..num {
            planes[k] = self.plane(x, y, &candidates[k]);
            if let Some(plane) = &planes[k] {
                for s in 0..n_src {
                    if eval_views & (1 << s) != 0 {
                        costs[k][s] = self.cost(x, y, &win, plane, s);
                    }
                }
            }
        }
        // ACMH's view selection over the candidates' costs.
        let tau_good = 0.8 * (-((iteration * iteration) as f32) / 90.0).exp();
        let mut weights = [0.0f32; MAX_SOURCES];
        let mut any = false;
        for s in 0..n_src {
            if eval_views & (1 << s) == 0 {
                continue;
            }
            let (mut good, mut bad, mut conf) = (0, 0, 0.0);
            for row in costs.iter().take(num) {
                let c = row[s];
                if c < tau_good {
                    good += 1;
                    conf += (-c * c / (2.0 * 0.3 * 0.3)).exp();
                } else if c > 1.2 {
                    bad += 1;
                }
            }
            if good >= 2 && bad < 3 {
                weights[s] = conf / good as f32;
                any = true;
            }
        }
        if !any {
            // No source agrees with the neighbourhood: trust the one that matches best.
            let best = (0..n_src)
                .filter(|&s| eval_views & (1 << s) != 0)
                .min_by(|&a, &b| {
                    let ma = costs.iter().take(num).map(|r| r[a]).fold(2.0, f32::min);
                    let mb = costs.iter().take(num).map(|r| r[b]).fold(2.0, f32::min);
                    ma.total_cmp(&mb)
                });
            if let Some(s) = best {
                weights[s] = 1.0;
            }
        }
        {
            // The pixel keeps its best few sources (by weight) for the refinement and the finer levels:
            // they carry most of the cost and little of the accuracy.
            let max_views = self.options.max_views;
            loop {
                let chosen = weights.iter().take(n_src).filter(|&&w| w > 0.0).count();
                if chosen <= max_views {
                    break;
                }
                let weakest = (0..n_src)
                    .filter(|&s| weights[s] > 0.0)
                    .min_by(|&a, &b| weights[a].total_cmp(&weights[b]))
                    .expect("more than max_views chosen");
                weights[weakest] = 0.0;
            }
        }
        let mut views = 0u32;
        let mut weight_sum = 0.0;
        for (s, &w) in weights.iter().enumerate().take(n_src) {
            if w > 0.0 {
                views |= 1 << s;
                weight_sum += w;
            }
        }
        let aggregate = |row: &[f32; MAX_SOURCES], depth: f32| -> f32 {
            let mut sum = 0.0;
            for s in 0..n_src {
                if weights[s] > 0.0 {
                    let mut c = row[s];
                    if !self.geo.is_empty() {
                        let err = self.reprojection_error(x, y, depth, s);
                        c += self.options.geom_consistency_weight
                            * err.min(self.options.geom_consistency_max_px);
                    }
                    sum += weights[s] * c;
                }
            }
            sum / weight_sum
        };
        let mut best = current;
        best.cost = f32::INFINITY;
        for k in 0..num {
            if planes[k].is_some() {
                let c = aggregate(&costs[k], candidates[k].depth);
                if c < best.cost {
                    best = Hyp {
                        cost: c,
                        views,
                        ..candidates[k]
                    };
                }
            }
        }
        if !best.cost.is_finite() {
            best = Hyp {
                cost: 2.0,
                views,
                ..current
            };
        }
        // Refinement: random and perturbed depths and normals around the best.
        let mut rng = PixelRng::new(self.seed, pass, x, y);
        let amount = 0.5f32.powi(iteration as i32 + 1);
        let [lo, hi] = self.depth_range;
        let random = self.random_hyp(x, y, &mut rng);
        let d_pert = (best.depth * (1.0 + 0.1 * amount * (2.0 * rng.next_f32() - 1.0)))
            .clamp(lo * 0.5, hi * 2.0);
        let n_pert = self.perturb_normal(best.normal, amount, &mut rng);
        let proposals: [(f32, [f32; 3]); NUM_PROPOSALS] = [
            (d_pert, best.normal),
            (best.depth, n_pert),
            (d_pert, n_pert),
            (random.depth, best.normal),
            (best.depth, random.normal),
            (random.depth, random.normal),
        ];
        for (depth, normal) in proposals {
            let h = Hyp {
                depth,
                normal,
                ..best
            };
            let Some(plane) = self.plane(x, y, &h) else {
                continue;
            };
            let mut row = [2.0f32; MAX_SOURCES];
            for (s, r) in row.iter_mut().enumerate().take(n_src) {
                if weights[s] > 0.0 {
                    *r = self.cost(x, y, &win, &plane, s);
                }
            }
            let c = aggregate(&row, depth);
            if c < best.cost {
                best = Hyp { cost: c, ..h };
            }
        }
        best
    }

    /// Updates the pixels of one colour in one row (`row` holds that colour's hypotheses).
    #[inline(always)]
    fn update_row(
        &self,
        y: usize,
        color: usize,
        row: &mut [Hyp],
        read: &[Hyp],
        it: usize,
        pass: u64,
    ) {
        for (k, h) in row.iter_mut().enumerate() {
            let x = 2 * k + (color + y) % 2;
            if x < self.width {
                *h = self.update(x, y, *h, read, it, pass);
            }
        }
    }

    /// [`Level::update_row`] compiled for AVX2: the window loops run eight samples at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn update_row_avx2(
        &self,
        y: usize,
        color: usize,
        row: &mut [Hyp],
        read: &[Hyp],
        it: usize,
        pass: u64,
    ) {
        self.update_row(y, color, row, read, it, pass);
    }

    /// Recosts the pixels of one colour in one row ([`Level::initial_cost`]).
    #[inline(always)]
    fn recost_row(&self, y: usize, color: usize, row: &mut [Hyp]) {
        for (k, h) in row.iter_mut().enumerate() {
            let x = 2 * k + (color + y) % 2;
            if x < self.width {
                *h = self.initial_cost(x, y, h);
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn recost_row_avx2(&self, y: usize, color: usize, row: &mut [Hyp]) {
        self.recost_row(y, color, row);
    }

    /// Runs `iterations` red-black sweeps over `state` (the two colours' hypotheses).
    fn sweep(&self, state: &mut [Vec<Hyp>; 2], iterations: usize, pass: u64) {
        let hw = self.width.div_ceil(2);
        let avx2 = has_avx2();
        for it in 0..iterations {
            for color in 0..2 {
                let (first, second) = state.split_at_mut(1);
                let (write, read) = if color == 0 {
                    (&mut first[0], &second[0])
                } else {
                    (&mut second[0], &first[0])
                };
                let pass = pass
                    .wrapping_mul(1000)
                    .wrapping_add((2 * it + color) as u64);
                write.par_chunks_mut(hw).enumerate().for_each(|(y, row)| {
                    #[cfg(target_arch = "x86_64")]
                    if avx2 {
                        // SAFETY: the CPU has AVX2 and FMA (checked by `has_avx2`).
                        unsafe { self.update_row_avx2(y, color, row, read, it, pass) };
                        return;
                    }
                    self.update_row(y, color, row, read, it, pass);
                });
            }
        }
    }

    /// Each pixel's hypothesis recosted over all sources ([`Level::initial_cost`]).
    fn recost(&self, state: &mut [Vec<Hyp>; 2]) {
        let hw = self.width.div_ceil(2);
        let avx2 = has_avx2();
        for (color, hyps) in state.iter_mut().enumerate() {
            hyps.par_chunks_mut(hw).enumerate().for_each(|(y, row)| {
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: the CPU has AVX2 and FMA (checked by `has_avx2`).
                    unsafe { self.recost_row_avx2(y, color, row) };
                    return;
                }
                self.recost_row(y, color, row);
            });
        }
    }
}

/// Tests set this to run the generic code on an AVX2 machine.
#[cfg(test)]
static FORCE_GENERIC: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether the AVX2 kernels can run (run-time dispatch; the generic code runs everywhere else).
fn has_avx2() -> bool {
    #[cfg(test)]
    if FORCE_GENERIC.load(std::sync::atomic::Ordering::Relaxed) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The weighted sums `Σ w s`, `Σ w s²` and `Σ w r s` of the window's image in a source through the
/// homography `hm` (row-major; `h0` is its product with the window's centre). The window must lie inside
/// the image ([`Level::cost`] checks its corners).
#[inline(always)]
fn window_sums(
    image: &Gray,
    offsets: &WindowOffsets,
    win: &Window,
    hm: &[f32; 9],
    h0: &[f32; 3],
) -> (f32, f32, f32) {
    let data = &image.data[..];
    let stride = image.width;
    let o = offsets;
    // The bound lets the compiler drop the index checks, which is what lets the loops vectorise.
    let n = o.len.min(MAX_WINDOW);
    // Three passes over fixed-size arrays, each of which vectorises: the projections with their integer
    // and fractional parts, the four reads of each sample, then the bilinear values and weighted sums.
    let mut fxs = [0.0f32; MAX_WINDOW];
    let mut fys = [0.0f32; MAX_WINDOW];
    let mut idx = [0i32; MAX_WINDOW];
    // Clamping keeps every read inside the image whatever the rounding (the corner test above already
    // put the window inside), which is what makes the unchecked reads below sound.
    let max_idx = (data.len() - stride - 2) as i32;
    for i in 0..n {
        let inv_z = 1.0 / (h0[2] + o.du[i] * hm[6] + o.dv[i] * hm[7]);
        let u = (h0[0] + o.du[i] * hm[0] + o.dv[i] * hm[1]) * inv_z;
        let v = (h0[1] + o.du[i] * hm[3] + o.dv[i] * hm[4]) * inv_z;
        let (xi, yi) = (u as i32, v as i32);
        fxs[i] = u - xi as f32;
        fys[i] = v - yi as f32;
        idx[i] = (yi * stride as i32 + xi).clamp(0, max_idx);
    }
    let mut p = [[0.0f32; MAX_WINDOW]; 4];
    for i in 0..n {
        let j = idx[i] as usize;
        // SAFETY: 0 <= j <= len - stride - 2, so j + stride + 1 < len.
        unsafe {
            p[0][i] = *data.get_unchecked(j);
            p[1][i] = *data.get_unchecked(j + 1);
            p[2][i] = *data.get_unchecked(j + stride);
            p[3][i] = *data.get_unchecked(j + stride + 1);
        }
    }
    let mut vals = [0.0f32; MAX_WINDOW];
    for i in 0..n {
        let top = p[0][i] + fxs[i] * (p[1][i] - p[0][i]);
        let bottom = p[2][i] + fxs[i] * (p[3][i] - p[2][i]);
        vals[i] = top + fys[i] * (bottom - top);
    }
    let mut acc_s = [0.0f32; LANES];
    let mut acc_ss = [0.0f32; LANES];
    let mut acc_rs = [0.0f32; LANES];
    for c in 0..n / LANES {
        for l in 0..LANES {
            let i = c * LANES + l;
            let wv = win.weights[i] * vals[i];
            acc_s[l] += wv;
            acc_ss[l] += wv * vals[i];
            acc_rs[l] += wv * win.values[i];
        }
    }
    let sw_s: f32 = acc_s.iter().sum();
    let sw_ss: f32 = acc_ss.iter().sum();
    let sw_rs: f32 = acc_rs.iter().sum();
    (sw_s, sw_ss, sw_rs)
}

/// [`window_sums`] with AVX2, eight samples at a time: each sample's 2 × 2 block is one 16-byte load from
/// `quads` ([`Pyramid::quads`]), transposed into four vectors. The same operations in the same order (no
/// fused multiply-adds), so the result is bit for bit the generic one's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn window_sums_avx2(
    image: &Gray,
    quads: &[[f32; 4]],
    offsets: &WindowOffsets,
    win: &Window,
    hm: &[f32; 9],
    h0: &[f32; 3],
) -> (f32, f32, f32) {
    // SAFETY: see the loop; the function's caller guarantees AVX2 and FMA.
    unsafe {
        use std::arch::x86_64::*;
        let stride = image.width as i32;
        let max_idx = _mm256_set1_epi32((image.data.len() - image.width - 2) as i32);
        let zero_i = _mm256_setzero_si256();
        let set = _mm256_set1_ps;
        let (h00, h01, h02) = (set(hm[0]), set(hm[1]), set(h0[0]));
        let (h10, h11, h12) = (set(hm[3]), set(hm[4]), set(h0[1]));
        let (h20, h21, h22) = (set(hm[6]), set(hm[7]), set(h0[2]));
        let one = set(1.0);
        let stride_v = _mm256_set1_epi32(stride);
        let mut acc_s = _mm256_setzero_ps();
        let mut acc_ss = _mm256_setzero_ps();
        let mut acc_rs = _mm256_setzero_ps();
        let n = offsets.len.min(MAX_WINDOW);
        let mut i = 0;
        while i + LANES <= n {
            // SAFETY (whole block): i + 8 <= n <= MAX_WINDOW keeps the loads inside the arrays; the gather
            // indices are clamped to [0, len - stride - 2], so every read (+1, +stride, +stride+1) is inside
            // the image.
            let du = _mm256_loadu_ps(offsets.du.as_ptr().add(i));
            let dv = _mm256_loadu_ps(offsets.dv.as_ptr().add(i));
            let pz = _mm256_add_ps(
                _mm256_add_ps(h22, _mm256_mul_ps(du, h20)),
                _mm256_mul_ps(dv, h21),
            );
            let inv_z = _mm256_div_ps(one, pz);
            let u = _mm256_mul_ps(
                _mm256_add_ps(
                    _mm256_add_ps(h02, _mm256_mul_ps(du, h00)),
                    _mm256_mul_ps(dv, h01),
                ),
                inv_z,
            );
            let v = _mm256_mul_ps(
                _mm256_add_ps(
                    _mm256_add_ps(h12, _mm256_mul_ps(du, h10)),
                    _mm256_mul_ps(dv, h11),
                ),
                inv_z,
            );
            let xi = _mm256_cvttps_epi32(u);
            let yi = _mm256_cvttps_epi32(v);
            let fx = _mm256_sub_ps(u, _mm256_cvtepi32_ps(xi));
            let fy = _mm256_sub_ps(v, _mm256_cvtepi32_ps(yi));
            let idx = _mm256_add_epi32(_mm256_mullo_epi32(yi, stride_v), xi);
            let idx = _mm256_min_epi32(_mm256_max_epi32(idx, zero_i), max_idx);
            let mut at = [0i32; LANES];
            _mm256_storeu_si256(at.as_mut_ptr() as *mut __m256i, idx);
            let quad = |k: usize| _mm_loadu_ps(quads.as_ptr().add(at[k] as usize) as *const f32);
            let pair = |lo: usize| {
                _mm256_insertf128_ps::<1>(_mm256_castps128_ps256(quad(lo)), quad(lo + 4))
            };
            let (a, b, c, d) = (pair(0), pair(1), pair(2), pair(3));
            let (t0, t1) = (_mm256_unpacklo_ps(a, b), _mm256_unpackhi_ps(a, b));
            let (t2, t3) = (_mm256_unpacklo_ps(c, d), _mm256_unpackhi_ps(c, d));
            let p00 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let p01 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let p10 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let p11 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let top = _mm256_add_ps(p00, _mm256_mul_ps(fx, _mm256_sub_ps(p01, p00)));
            let bottom = _mm256_add_ps(p10, _mm256_mul_ps(fx, _mm256_sub_ps(p11, p10)));
            let val = _mm256_add_ps(top, _mm256_mul_ps(fy, _mm256_sub_ps(bottom, top)));
            let w = _mm256_loadu_ps(win.weights.as_ptr().add(i));
            let r = _mm256_loadu_ps(win.values.as_ptr().add(i));
            let wv = _mm256_mul_ps(w, val);
            acc_s = _mm256_add_ps(acc_s, wv);
            acc_ss = _mm256_add_ps(acc_ss, _mm256_mul_ps(wv, val));
            acc_rs = _mm256_add_ps(acc_rs, _mm256_mul_ps(wv, r));
            i += LANES;
        }
        let mut lanes = [[0.0f32; LANES]; 3];
        _mm256_storeu_ps(lanes[0].as_mut_ptr(), acc_s);
        _mm256_storeu_ps(lanes[1].as_mut_ptr(), acc_ss);
        _mm256_storeu_ps(lanes[2].as_mut_ptr(), acc_rs);
        (
            lanes[0].iter().sum(),
            lanes[1].iter().sum(),
            lanes[2].iter().sum(),
        )
    }
}

fn new_state(width: usize, height: usize) -> [Vec<Hyp>; 2] {
    let n = width.div_ceil(2) * height;
    [vec![INVALID; n], vec![INVALID; n]]
}

fn hyp_at(state: &[Vec<Hyp>; 2], width: usize, x: usize, y: usize) -> &Hyp {
    &state[(x + y) % 2][y * width.div_ceil(2) + x / 2]
}

fn hyp_at_mut(state: &mut [Vec<Hyp>; 2], width: usize, x: usize, y: usize) -> &mut Hyp {
    &mut state[(x + y) % 2][y * width.div_ceil(2) + x / 2]
}

/// `b_from_a` of two poses as f32 matrices: `(R, t)` with `x_b = R x_a + t`.
fn relative(a: &Rigid3, b: &Rigid3) -> (Matrix3<f32>, Vector3<f32>) {
    let b_from_a = *b * a.inverse();
    let r = b_from_a
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .cast::<f32>();
    (r, b_from_a.translation.cast::<f32>())
}

impl<'a> StereoProblem<'a> {
    fn check(&self, options: &PatchMatchOptions) -> Result<usize, MvsError> {
        options.validate()?;
        if self.sources.is_empty() || self.sources.len() > MAX_SOURCES {
            return Err(MvsError::InvalidOption {
                field: "sources",
                message: format!(
                    "{} sources; between 1 and {MAX_SOURCES}",
                    self.sources.len()
                ),
            });
        }
        let [lo, hi] = self.depth_range;
        if !(lo > 0.0 && hi > lo && hi.is_finite()) {
            return Err(MvsError::InvalidOption {
                field: "depth_range",
                message: format!("[{lo}, {hi}] must be positive and increasing"),
            });
        }
        let levels = self.reference.pyramid.levels.len();
        if self.sources.iter().any(|s| s.pyramid.levels.len() < levels) {
            return Err(MvsError::InvalidOption {
                field: "sources",
                message: "every source needs as many pyramid levels as the reference".into(),
            });
        }
        Ok(levels)
    }

    fn level(
        &'a self,
        level: usize,
        options: &'a PatchMatchOptions,
        offsets: &'a WindowOffsets,
        full_selection: bool,
        seed: u64,
    ) -> Level<'a> {
        let reference = &self.reference.pyramid.levels[level];
        let k_ref = self.reference.intrinsics.array_k(level);
        let k_ref_inv = k_ref
            .try_inverse()
            .expect("a pinhole matrix with positive focals");
        let sources = self
            .sources
            .iter()
            .map(|src| {
                let k_src = src.intrinsics.array_k(level);
                let (r, t) = relative(&self.reference.cam_from_world, &src.cam_from_world);
                let a = k_src * r.cast::<f64>() * k_ref_inv;
                let b = k_src * t.cast::<f64>();
                Source {
                    image: &src.pyramid.levels[level],
                    quads: &src.pyramid.quads[level],
                    a: std::array::from_fn(|i| a[(i / 3, i % 3)] as f32),
                    b: [b.x as f32, b.y as f32, b.z as f32],
                }
            })
            .collect();
        let k = k_ref.cast::<f32>();
        Level {
            width: reference.width,
            height: reference.height,
            reference,
            k,
            inv: [1.0 / k[(0, 0)], 1.0 / k[(1, 1)], k[(0, 2)], k[(1, 2)]],
            sources,
            geo: Vec::new(),
            offsets,
            options,
            depth_range: self.depth_range,
            full_selection,
            avx2: has_avx2(),
            seed,
        }
    }

    /// The photometric pass: depth and normal maps from the images alone, coarse to fine.
    pub fn photometric(
        &self,
        options: &PatchMatchOptions,
        seed: u64,
    ) -> Result<DepthNormalMap, MvsError> {
        let levels = self.check(options)?;
        let offsets = options.window_offsets();
        let coarsest = levels - 1;
        let mut state = {
            let lvl = self.level(coarsest, options, &offsets, true, seed);
            let mut state = new_state(lvl.width, lvl.height);
            for y in 0..lvl.height {
                for x in 0..lvl.width {
                    let mut rng = PixelRng::new(seed, u64::MAX, x, y);
                    *hyp_at_mut(&mut state, lvl.width, x, y) = lvl.random_hyp(x, y, &mut rng);
                }
            }
            // Sparse points seed their pixels, facing the camera.
            let s = 0.5f32.powi(coarsest as i32);
            for &[px, py, depth] in &self.sparse_depths {
                let (x, y) = ((px * s - 0.5).round(), (py * s - 0.5).round());
                if x >= 0.0 && y >= 0.0 && (x as usize) < lvl.width && (y as usize) < lvl.height {
                    let ray = lvl.ray(x, y);
                    let len = (ray[0] * ray[0] + ray[1] * ray[1] + 1.0).sqrt();
                    *hyp_at_mut(&mut state, lvl.width, x as usize, y as usize) = Hyp {
                        depth,
                        normal: [-ray[0] / len, -ray[1] / len, -1.0 / len],
                        ..INVALID
                    };
                }
            }
            lvl.recost(&mut state);
            lvl.sweep(&mut state, options.coarsest_iterations, coarsest as u64);
            state
        };
        for level in (0..coarsest).rev() {
            let lvl = self.level(level, options, &offsets, false, seed);
            let coarse_width = self.reference.pyramid.levels[level + 1].width;
            let mut fine = new_state(lvl.width, lvl.height);
            for y in 0..lvl.height {
                for x in 0..lvl.width {
                    *hyp_at_mut(&mut fine, lvl.width, x, y) =
                        *hyp_at(&state, coarse_width, x / 2, y / 2);
                }
            }
            state = fine;
            lvl.recost(&mut state);
            let iterations = if level == 0 {
                options.finest_iterations
            } else {
                options.level_iterations
            };
            lvl.sweep(&mut state, iterations, level as u64);
        }
        let lvl = self.level(0, options, &offsets, false, seed);
        Ok(to_map(&state, lvl.width, lvl.height, |_, _, h| {
            h.cost < 2.0
        }))
    }

    /// The geometric pass at full size: starts from this image's photometric map, adds the
    /// forward-backward reprojection error through the sources' maps (`source_maps[i]` of
    /// `self.sources[i]`), and keeps the pixels that enough sources confirm.
    pub fn geometric(
        &self,
        photometric: &DepthNormalMap,
        source_maps: &[&DepthNormalMap],
        options: &PatchMatchOptions,
        seed: u64,
    ) -> Result<DepthNormalMap, MvsError> {
        self.check(options)?;
        let offsets = options.window_offsets();
        let mut lvl = self.level(0, options, &offsets, false, seed);
        if (photometric.width, photometric.height) != (lvl.width, lvl.height) {
            return Err(MvsError::Map {
                what: "photometric map",
                name: String::new(),
                message: format!(
                    "{}x{}, the image is {}x{}",
                    photometric.width, photometric.height, lvl.width, lvl.height
                ),
            });
        }
        if source_maps.len() != self.sources.len() {
            return Err(MvsError::InvalidOption {
                field: "source_maps",
                message: "one map per source".into(),
            });
        }
        for (src, map) in self.sources.iter().zip(source_maps) {
            let image = &src.pyramid.levels[0];
            if (map.width, map.height) != (image.width, image.height) {
                return Err(MvsError::Map {
                    what: "source depth map",
                    name: String::new(),
                    message: format!(
                        "{}x{}, its image is {}x{}",
                        map.width, map.height, image.width, image.height
                    ),
                });
            }
            let k = src.intrinsics.array_k(0).cast::<f32>();
            let (r, t) = relative(&self.reference.cam_from_world, &src.cam_from_world);
            lvl.geo.push(GeoSource {
                depth: &map.depth,
                width: map.width,
                height: map.height,
                k,
                k_inv: k
                    .try_inverse()
                    .expect("a pinhole matrix with positive focals"),
                src_from_ref_r: r,
                src_from_ref_t: t,
            });
        }
        let (w, h) = (lvl.width, lvl.height);
        let mut state = new_state(w, h);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let depth = photometric.depth[i];
                *hyp_at_mut(&mut state, w, x, y) = if depth > 0.0 {
                    Hyp {
                        depth,
                        normal: photometric.normal(i),
                        ..INVALID
                    }
                } else {
                    let mut rng = PixelRng::new(seed, u64::MAX - 1, x, y);
                    lvl.random_hyp(x, y, &mut rng)
                };
            }
        }
        lvl.recost(&mut state);
        lvl.sweep(&mut state, options.geometric_iterations, 100);
        // Keep what the sources confirm: enough of them within the reprojection error, and a match.
        let geo_lvl = &lvl;
        let keep = |x: usize, y: usize, hyp: &Hyp| -> bool {
            let (Some(win), Some(plane)) = (geo_lvl.window(x, y), geo_lvl.plane(x, y, hyp)) else {
                return false;
            };
            let mut confirmed = 0;
            for s in 0..geo_lvl.sources.len() {
                if geo_lvl.reprojection_error(x, y, hyp.depth, s) <= options.filter_max_reproj_px
                    && geo_lvl.cost(x, y, &win, &plane, s) <= options.filter_max_cost
                {
                    confirmed += 1;
                }
            }
            confirmed >= options.filter_min_consistent_views
        };
        Ok(to_map(&state, w, h, keep))
    }
}

/// The state as maps, with depth 0 where `keep` says no.
fn to_map(
    state: &[Vec<Hyp>; 2],
    width: usize,
    height: usize,
    keep: impl Fn(usize, usize, &Hyp) -> bool + Sync,
) -> DepthNormalMap {
    let n = width * height;
    let rows: Vec<Vec<(f32, [f32; 3], f32)>> = (0..height)
        .into_par_iter()
        .map(|y| {
            (0..width)
                .map(|x| {
                    let h = hyp_at(state, width, x, y);
                    if h.depth > 0.0 && keep(x, y, h) {
                        (h.depth, h.normal, h.cost)
                    } else {
                        (0.0, [0.0; 3], h.cost)
                    }
                })
                .collect()
        })
        .collect();
    let mut map = DepthNormalMap {
        width,
        height,
        depth: vec![0.0; n],
        normals: vec![0.0; 3 * n],
        cost: vec![0.0; n],
    };
    for (y, row) in rows.iter().enumerate() {
        for (x, &(d, nrm, c)) in row.iter().enumerate() {
            let i = y * width + x;
            map.depth[i] = d;
            map.normals[i] = nrm[0];
            map.normals[n + i] = nrm[1];
            map.normals[2 * n + i] = nrm[2];
            map.cost[i] = c;
        }
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_testkit::{RenderOptions, RenderScene, demo_views};

    /// The AVX2 kernels and the generic code give the same bits, so a run does not depend on the CPU.
    #[test]
    fn avx2_and_generic_paths_agree_bit_for_bit() {
        let scene = RenderScene::demo(5).unwrap();
        let views = demo_views(12, 160, 120, 144.0, 5, None).unwrap();
        let photos = scene
            .render_views(&views[..3], &RenderOptions::default())
            .unwrap();
        let pyramids: Vec<Pyramid> = photos
            .iter()
            .map(|p| Pyramid::new(Gray::from_rgb(p.width, p.height, &p.rgb), 1))
            .collect();
        let image = |i: usize| StereoImage {
            pyramid: &pyramids[i],
            intrinsics: Intrinsics {
                fx: views[i].camera.params[0],
                fy: views[i].camera.params[1],
                cx: views[i].camera.params[2],
                cy: views[i].camera.params[3],
            },
            cam_from_world: views[i].cam_from_world,
        };
        let problem = StereoProblem {
            reference: image(0),
            sources: vec![image(1), image(2)],
            depth_range: [4.0, 16.0],
            sparse_depths: Vec::new(),
        };
        let options = PatchMatchOptions {
            coarsest_iterations: 3,
            ..PatchMatchOptions::default()
        };
        let fast = problem.photometric(&options, 3).unwrap();
        FORCE_GENERIC.store(true, std::sync::atomic::Ordering::Relaxed);
        let generic = problem.photometric(&options, 3).unwrap();
        FORCE_GENERIC.store(false, std::sync::atomic::Ordering::Relaxed);
        assert!(fast.coverage() > 0.5);
        let bits = |m: &DepthNormalMap| m.depth.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast), bits(&generic));
        assert_eq!(fast.normals, generic.normals);
    }
}
