//! Brute-force descriptor matching as a matrix product, with COLMAP's rules: distance is the angle
//! between unit descriptors (`acos` of the dot product), Lowe's ratio test, a maximum distance, and a
//! mutual (cross) check.
//!
//! The dot products are computed exactly in integers: a uint8 descriptor is a unit vector times 512, so
//! the dot product of two is an integer below `128 · 255² < 2²⁴` over `2¹⁸`, which is also exactly what
//! an f32 product of the scaled vectors gives (every partial sum is such an integer, representable in
//! f32's 24-bit significand). The integer kernels therefore give bit-for-bit the matches of the f32
//! matrix product ([`match_descriptors_reference`]), whatever their summation order.
//!
//! Kernels ([`Kernel`], picked at run time): AVX-512 VNNI (`vpdpbusd`, 64 multiply-adds per
//! instruction), AVX2 (`vpmaddubsw` on the low 7 bits and the top bit of the row descriptor separately,
//! so no 16-bit sum saturates) and a portable one. Each fills an 8 x 32 tile of dot products; the best two
//! per row and per column are kept as the tiles are produced, so the `n1 x n2` matrix is never stored.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::FeaturesError;
use crate::sift::DESCRIPTOR_LEN;

/// Rows of the first image per parallel task (each keeps its own column maxima, merged in row order).
const BLOCK: usize = 256;
/// uint8 descriptors are a unit vector times 512 (COLMAP's quantisation).
const SCALE: f32 = 1.0 / 512.0;
/// An integer dot product of two uint8 descriptors times this is their f32 dot product, exactly.
const DOT_SCALE: f32 = SCALE * SCALE;
/// Tile of the integer kernels: rows of the first image by columns (descriptors of the second).
const TR: usize = 8;
const TC: usize = 32;
/// Columns per packed panel, and bytes per panel (32 groups of 4 bytes for each of its 16 columns).
const PANEL: usize = 16;
const PANEL_BYTES: usize = PANEL * DESCRIPTOR_LEN;

/// Matching options; the defaults are COLMAP's `SiftMatchingOptions`.
#[derive(Debug, Clone, Copy)]
pub struct MatchOptions {
    /// Best over second-best distance must be below this (0.8).
    pub max_ratio: f32,
    /// Largest accepted distance, the angle between descriptors in radians (0.7).
    pub max_distance: f32,
    /// Keep a match only when each descriptor is the other's accepted best (true).
    pub cross_check: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self {
            max_ratio: 0.8,
            max_distance: 0.7,
            cross_check: true,
        }
    }
}

impl MatchOptions {
    pub fn validate(&self) -> Result<(), FeaturesError> {
        if !(self.max_ratio > 0.0 && self.max_ratio <= 1.0) {
            return Err(FeaturesError::InvalidOption {
                name: "max_ratio",
                reason: format!("{} is not in (0, 1]", self.max_ratio),
            });
        }
        if !self.max_distance.is_finite() || self.max_distance <= 0.0 {
            return Err(FeaturesError::InvalidOption {
                name: "max_distance",
                reason: format!("{} is not positive", self.max_distance),
            });
        }
        Ok(())
    }
}

/// One image's descriptors in the forms the matching kernels read, prepared once per image rather than
/// once per pair: the raw uint8 rows, the rows packed as column panels for the SIMD kernels, and per-row
/// sums.
#[derive(Debug, Clone, Default)]
pub struct DescriptorMatrix {
    pub rows: usize,
    /// `rows x 128` uint8, row-major, as stored.
    raw: Vec<u8>,
    /// Panels of 16 descriptors (the last padded with zeros up to a multiple of [`TC`] descriptors): byte
    /// `q` of group `s` of descriptor `c` of panel `p` is at `((p · 32 + s) · 16 + c) · 4 + q`, XOR 0x80 so
    /// that it reads as the signed `v - 128` that `vpdpbusd` and `vpmaddubsw` multiply by.
    packed: Vec<u8>,
    /// `128 · Σ row`: adding it to `Σ a · (b - 128)` gives `Σ a · b`.
    bias: Vec<i32>,
    /// Whether a row has a byte above 127 (only then does the AVX2 kernel need its top-bit pass).
    high: Vec<bool>,
}

impl DescriptorMatrix {
    pub fn from_u8(desc: &[u8]) -> Result<Self, FeaturesError> {
        if !desc.len().is_multiple_of(DESCRIPTOR_LEN) {
            return Err(FeaturesError::BadDescriptorLength { len: desc.len() });
        }
        let rows = desc.len() / DESCRIPTOR_LEN;
        let padded = rows.div_ceil(TC) * TC;
        let mut packed = vec![0x80u8; padded * DESCRIPTOR_LEN];
        for (j, d) in desc.chunks_exact(DESCRIPTOR_LEN).enumerate() {
            let (p, c) = (j / PANEL, j % PANEL);
            for (s, g) in d.chunks_exact(4).enumerate() {
                let at = ((p * 32 + s) * PANEL + c) * 4;
                for q in 0..4 {
                    packed[at + q] = g[q] ^ 0x80;
                }
            }
        }
        let rows_iter = desc.chunks_exact(DESCRIPTOR_LEN);
        let bias = rows_iter
            .clone()
            .map(|d| 128 * d.iter().map(|&v| v as i32).sum::<i32>())
            .collect();
        let high = rows_iter.map(|d| d.iter().any(|&v| v > 127)).collect();
        Ok(Self {
            rows,
            raw: desc.to_vec(),
            packed,
            bias,
            high,
        })
    }

    fn tiles(&self) -> usize {
        self.rows.div_ceil(TC)
    }
}

/// A descriptor-distance kernel. All give identical results; [`Kernel::detect`] picks the fastest the
/// CPU runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Plain integer loops, any CPU.
    Portable,
    /// x86-64 AVX2.
    Avx2,
    /// x86-64 AVX-512F with VNNI.
    Avx512Vnni,
}

impl Kernel {
    /// Whether this CPU runs the kernel.
    pub fn is_available(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512Vnni => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512vnni")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The fastest available kernel (detected once).
    pub fn detect() -> Kernel {
        static KERNEL: std::sync::OnceLock<Kernel> = std::sync::OnceLock::new();
        *KERNEL.get_or_init(|| {
            [Kernel::Avx512Vnni, Kernel::Avx2]
                .into_iter()
                .find(|k| k.is_available())
                .unwrap_or(Kernel::Portable)
        })
    }
}

/// Best and second-best integer dot product and the index of the best.
#[derive(Debug, Clone, Copy)]
struct Top2 {
    best: i32,
    second: i32,
    idx: u32,
}

impl Top2 {
    const EMPTY: Top2 = Top2 {
        best: i32::MIN,
        second: i32::MIN,
        idx: u32::MAX,
    };
    fn merge(&mut self, o: &Top2) {
        // Blocks arrive in index order; a tie keeps the earlier (smaller) index, as a sequential scan would.
        if o.best > self.best {
            self.second = self.best.max(o.second);
            self.best = o.best;
            self.idx = o.idx;
        } else {
            self.second = self.second.max(o.best);
        }
    }
    /// The best index when it passes the distance and ratio tests (on the f32 similarities, as the
    /// reference path computes them).
    fn accepted(&self, opts: &MatchOptions) -> Option<u32> {
        if self.idx == u32::MAX {
            return None;
        }
        let d1 = (self.best as f32 * DOT_SCALE).min(1.0).acos();
        let d2 = if self.second != i32::MIN {
            (self.second as f32 * DOT_SCALE).min(1.0).acos()
        } else {
            std::f32::consts::PI
        };
        (d1 <= opts.max_distance && d1 < opts.max_ratio * d2).then_some(self.idx)
    }
}

/// What a tile kernel reads: it fills `out[r][c]` with the exact dot product of row `r` of `a8` and
/// descriptor `c` of the tile (columns past the second image's end hold anything).
struct TileArgs<'a> {
    /// `TR x 128` bytes: the rows (zero rows pad a short group).
    a8: &'a [u8],
    bias: [i32; TR],
    high: [bool; TR],
    /// `2 · PANEL_BYTES` packed bytes of the second image.
    panels: &'a [u8],
    /// The same descriptors raw (for the portable kernel): `valid x 128`.
    braw: &'a [u8],
}

#[inline(always)]
fn tile_portable(t: &TileArgs, out: &mut [[i32; TC]; TR]) {
    for (r, o) in out.iter_mut().enumerate() {
        let a = &t.a8[r * DESCRIPTOR_LEN..(r + 1) * DESCRIPTOR_LEN];
        for (c, b) in t.braw.chunks_exact(DESCRIPTOR_LEN).enumerate() {
            o[c] = dot_u8(a, b);
        }
    }
}

/// The integer dot product of two descriptors, written as 16 independent lanes of 16-bit operands so
/// that the compiler emits multiply-add instructions (SSE2 `pmaddwd`, NEON) without being told to:
/// about 3x faster than a plain zipped sum here.
#[inline(always)]
fn dot_u8(a: &[u8], b: &[u8]) -> i32 {
    let (Ok(a), Ok(b)) = (
        <&[u8; DESCRIPTOR_LEN]>::try_from(a),
        <&[u8; DESCRIPTOR_LEN]>::try_from(b),
    ) else {
        return 0;
    };
    let mut s = [0i32; 16];
    for k in 0..DESCRIPTOR_LEN / 16 {
        for l in 0..16 {
            s[l] += (a[16 * k + l] as i16 as i32) * (b[16 * k + l] as i16 as i32);
        }
    }
    s.iter().sum()
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{DESCRIPTOR_LEN, PANEL_BYTES, TC, TR, TileArgs};
    use std::arch::x86_64::*;

    #[inline(always)]
    fn group(a8: &[u8], r: usize, s: usize) -> i32 {
        let at = r * DESCRIPTOR_LEN + 4 * s;
        i32::from_le_bytes([a8[at], a8[at + 1], a8[at + 2], a8[at + 3]])
    }

    /// `Σ a · (b - 128)` by `vpdpbusd` (unsigned a, signed b, four products summed into each 32-bit
    /// lane without saturation), plus the row bias.
    #[target_feature(enable = "avx512f,avx512vnni")]
    pub(super) fn tile_avx512(t: &TileArgs, out: &mut [[i32; TC]; TR]) {
        assert!(t.panels.len() >= 2 * PANEL_BYTES && t.a8.len() >= TR * DESCRIPTOR_LEN);
        let mut acc = [[_mm512_setzero_si512(); 2]; TR];
        let p = t.panels.as_ptr();
        for s in 0..32 {
            // SAFETY: both loads are inside `panels` (asserted above); unaligned loads.
            let (b0, b1) = unsafe {
                (
                    _mm512_loadu_si512(p.add(s * 64) as *const _),
                    _mm512_loadu_si512(p.add(PANEL_BYTES + s * 64) as *const _),
                )
            };
            for (r, acc) in acc.iter_mut().enumerate() {
                let a = _mm512_set1_epi32(group(t.a8, r, s));
                acc[0] = _mm512_dpbusd_epi32(acc[0], a, b0);
                acc[1] = _mm512_dpbusd_epi32(acc[1], a, b1);
            }
        }
        for (r, o) in out.iter_mut().enumerate() {
            let bias = _mm512_set1_epi32(t.bias[r]);
            // SAFETY: `o` holds 32 i32, two 512-bit stores.
            unsafe {
                _mm512_storeu_si512(o.as_mut_ptr() as *mut _, _mm512_add_epi32(acc[r][0], bias));
                _mm512_storeu_si512(
                    o.as_mut_ptr().add(16) as *mut _,
                    _mm512_add_epi32(acc[r][1], bias),
                );
            }
        }
    }

    /// `vpmaddubsw` sums two `u8 · i8` products into 16 bits, which saturates for bytes above 127; the row
    /// bytes are split into their low 7 bits (sums within ±32512) and their top bit (weight 128, a pass
    /// only for rows that have one).
    #[target_feature(enable = "avx2")]
    pub(super) fn tile_avx2(t: &TileArgs, out: &mut [[i32; TC]; TR]) {
        assert!(t.panels.len() >= 2 * PANEL_BYTES && t.a8.len() >= TR * DESCRIPTOR_LEN);
        let p = t.panels.as_ptr();
        let ones = _mm256_set1_epi16(1);
        for (r, o) in out.iter_mut().enumerate() {
            let mut lo = [_mm256_setzero_si256(); 4];
            let mut hi = [_mm256_setzero_si256(); 4];
            for s in 0..32 {
                let g = group(t.a8, r, s);
                let alo = _mm256_set1_epi32(g & 0x7f7f_7f7f);
                // SAFETY: four 256-bit loads inside `panels` (asserted above).
                let b = unsafe {
                    [
                        _mm256_loadu_si256(p.add(s * 64) as *const _),
                        _mm256_loadu_si256(p.add(s * 64 + 32) as *const _),
                        _mm256_loadu_si256(p.add(PANEL_BYTES + s * 64) as *const _),
                        _mm256_loadu_si256(p.add(PANEL_BYTES + s * 64 + 32) as *const _),
                    ]
                };
                for v in 0..4 {
                    let prod = _mm256_madd_epi16(_mm256_maddubs_epi16(alo, b[v]), ones);
                    lo[v] = _mm256_add_epi32(lo[v], prod);
                }
                if t.high[r] {
                    let ahi = _mm256_set1_epi32((g >> 7) & 0x0101_0101);
                    for v in 0..4 {
                        let prod = _mm256_madd_epi16(_mm256_maddubs_epi16(ahi, b[v]), ones);
                        hi[v] = _mm256_add_epi32(hi[v], prod);
                    }
                }
            }
            let bias = _mm256_set1_epi32(t.bias[r]);
            for v in 0..4 {
                let d =
                    _mm256_add_epi32(_mm256_add_epi32(lo[v], _mm256_slli_epi32(hi[v], 7)), bias);
                // SAFETY: `o` holds 32 i32; lanes 8v..8v+8.
                unsafe { _mm256_storeu_si256(o.as_mut_ptr().add(8 * v) as *mut _, d) };
            }
        }
    }

    #[target_feature(enable = "avx512f,avx512vnni")]
    pub(super) fn block_avx512(
        a: &super::DescriptorMatrix,
        b: &super::DescriptorMatrix,
        r0: usize,
        r1: usize,
    ) -> (Vec<super::Top2>, super::ColTop) {
        super::block(a, b, r0, r1, |t, o| tile_avx512(t, o))
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn block_avx2(
        a: &super::DescriptorMatrix,
        b: &super::DescriptorMatrix,
        r0: usize,
        r1: usize,
    ) -> (Vec<super::Top2>, super::ColTop) {
        super::block(a, b, r0, r1, |t, o| tile_avx2(t, o))
    }
}

/// Best two values per column over a block's rows, as three arrays so the update is element-wise SIMD.
struct ColTop {
    best: Vec<i32>,
    second: Vec<i32>,
    idx: Vec<u32>,
}

/// Per row of a row group, the best two dot products and the best's column in each of the 32 lanes
/// (lane = column mod 32).
struct RowLanes {
    best: [[i32; TC]; TR],
    second: [[i32; TC]; TR],
    idx: [[u32; TC]; TR],
}

impl RowLanes {
    const EMPTY: RowLanes = RowLanes {
        best: [[i32::MIN; TC]; TR],
        second: [[i32::MIN; TC]; TR],
        idx: [[u32::MAX; TC]; TR],
    };

    /// Adds the products `out` of rows `g..g + nr` with columns `c0..c0 + valid` to the row and column
    /// maxima. (The lane loops index several arrays at once, which is what lets them vectorise.)
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn update(
        &mut self,
        col: &mut ColTop,
        out: &mut [[i32; TC]; TR],
        g: usize,
        nr: usize,
        c0: usize,
        valid: usize,
    ) {
        if valid < TC {
            // Padding columns can never win: the smallest value leaves every maximum as it was.
            for o in out.iter_mut() {
                o[valid..].fill(i32::MIN);
            }
        }
        // The tile's best two per column over its rows (in registers), merged into `col` once.
        let mut tb = [i32::MIN; TC];
        let mut ts = [i32::MIN; TC];
        let mut ti = [0u32; TC];
        for r in 0..nr {
            let o = &out[r];
            let (b_, s_, i_) = (&mut self.best[r], &mut self.second[r], &mut self.idx[r]);
            for l in 0..TC {
                let v = o[l];
                let gt = v > b_[l];
                s_[l] = s_[l].max(b_[l].min(v));
                i_[l] = if gt { (c0 + l) as u32 } else { i_[l] };
                b_[l] = b_[l].max(v);
            }
            let row = (g + r) as u32;
            for l in 0..TC {
                // Strictly greater: a tie keeps the earlier row, as a sequential scan would.
                let v = o[l];
                let gt = v > tb[l];
                ts[l] = ts[l].max(tb[l].min(v));
                ti[l] = if gt { row } else { ti[l] };
                tb[l] = tb[l].max(v);
            }
        }
        // Fixed-size views: with slice lengths unknown to it, the compiler leaves this loop scalar.
        let cb: &mut [i32; TC] = (&mut col.best[c0..c0 + TC]).try_into().unwrap();
        let cs: &mut [i32; TC] = (&mut col.second[c0..c0 + TC]).try_into().unwrap();
        let ci: &mut [u32; TC] = (&mut col.idx[c0..c0 + TC]).try_into().unwrap();
        for l in 0..TC {
            // The earlier rows win ties; the second is the larger of the loser's best and the winner's
            // second.
            // (Masks rather than `if`: the compiler turns a select of two loads into a load from a
            // selected address, which does not vectorise.)
            let gt = -((tb[l] > cb[l]) as i32);
            let s_ = (ts[l] & gt) | (cs[l] & !gt);
            cs[l] = cb[l].min(tb[l]).max(s_);
            ci[l] = (ti[l] & gt as u32) | (ci[l] & !gt as u32);
            cb[l] = cb[l].max(tb[l]);
        }
    }

    /// The best two over the lanes of the first `nr` rows, appended to `row_top`.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn finish(&self, nr: usize, row_top: &mut Vec<Top2>) {
        for r in 0..nr {
            let (rb, rs, ri) = (&self.best[r], &self.second[r], &self.idx[r]);
            let best = rb.iter().copied().max().unwrap_or(i32::MIN);
            // Among lanes holding the best, the smallest column: the first in a sequential scan.
            let (mut idx, mut lane) = (u32::MAX, 0);
            for l in 0..TC {
                if rb[l] == best && ri[l] < idx {
                    idx = ri[l];
                    lane = l;
                }
            }
            let mut second = rs.iter().copied().max().unwrap_or(i32::MIN);
            for l in 0..TC {
                if l != lane {
                    second = second.max(rb[l]);
                }
            }
            row_top.push(Top2 { best, second, idx });
        }
    }
}

impl ColTop {
    fn new(b: &DescriptorMatrix) -> ColTop {
        let ncol = b.tiles() * TC;
        ColTop {
            best: vec![i32::MIN; ncol],
            second: vec![i32::MIN; ncol],
            idx: vec![u32::MAX; ncol],
        }
    }
}

/// Rows `g..g + nr` of `a`, zero-padded to a whole group, with their biases and top-bit flags.
#[inline(always)]
fn row_group(
    a: &DescriptorMatrix,
    g: usize,
    nr: usize,
    a8: &mut [u8; TR * DESCRIPTOR_LEN],
) -> ([i32; TR], [bool; TR]) {
    a8.fill(0);
    a8[..nr * DESCRIPTOR_LEN]
        .copy_from_slice(&a.raw[g * DESCRIPTOR_LEN..(g + nr) * DESCRIPTOR_LEN]);
    let mut bias = [0i32; TR];
    let mut high = [false; TR];
    bias[..nr].copy_from_slice(&a.bias[g..g + nr]);
    high[..nr].copy_from_slice(&a.high[g..g + nr]);
    (bias, high)
}

/// The best two dot products of rows `r0..r1` of `a` (against all of `b`) and of every column of `b`
/// (against those rows), from tiles `tile` fills. Inlined into each kernel's `target_feature` wrapper, so
/// the bookkeeping is compiled with the same instruction set.
#[inline(always)]
fn block(
    a: &DescriptorMatrix,
    b: &DescriptorMatrix,
    r0: usize,
    r1: usize,
    tile: impl Fn(&TileArgs, &mut [[i32; TC]; TR]),
) -> (Vec<Top2>, ColTop) {
    let mut col = ColTop::new(b);
    let mut row_top = Vec::with_capacity(r1 - r0);
    let mut a8 = [0u8; TR * DESCRIPTOR_LEN];
    let mut out = [[0i32; TC]; TR];
    for g in (r0..r1).step_by(TR) {
        let nr = TR.min(r1 - g);
        let (bias, high) = row_group(a, g, nr, &mut a8);
        let mut lanes = RowLanes::EMPTY;
        for t in 0..b.tiles() {
            let c0 = t * TC;
            let valid = TC.min(b.rows - c0);
            let args = TileArgs {
                a8: &a8,
                bias,
                high,
                panels: &b.packed[c0 * DESCRIPTOR_LEN..(c0 + TC) * DESCRIPTOR_LEN],
                braw: &b.raw[c0 * DESCRIPTOR_LEN..(c0 + valid) * DESCRIPTOR_LEN],
            };
            tile(&args, &mut out);
            lanes.update(&mut col, &mut out, g, nr, c0, valid);
        }
        lanes.finish(nr, &mut row_top);
    }
    (row_top, col)
}

fn block_portable(
    a: &DescriptorMatrix,
    b: &DescriptorMatrix,
    r0: usize,
    r1: usize,
) -> (Vec<Top2>, ColTop) {
    block(a, b, r0, r1, tile_portable)
}

/// Matches of `a` to `b` as `(index in a, index in b)` pairs, in increasing order of the first index, with
/// the fastest kernel this CPU runs. Runs the row blocks in parallel; the result does not depend on the
/// number of threads or on the kernel.
pub fn match_descriptors(
    a: &DescriptorMatrix,
    b: &DescriptorMatrix,
    opts: &MatchOptions,
) -> Result<Vec<[u32; 2]>, FeaturesError> {
    match_descriptors_with(a, b, opts, Kernel::detect())
}

/// [`match_descriptors`] with a chosen kernel; an unavailable one falls back to [`Kernel::Portable`].
pub fn match_descriptors_with(
    a: &DescriptorMatrix,
    b: &DescriptorMatrix,
    opts: &MatchOptions,
    kernel: Kernel,
) -> Result<Vec<[u32; 2]>, FeaturesError> {
    opts.validate()?;
    let (n1, n2) = (a.rows, b.rows);
    if n1 == 0 || n2 == 0 {
        return Ok(Vec::new());
    }
    let kernel = if kernel.is_available() {
        kernel
    } else {
        Kernel::Portable
    };
    let blocks: Vec<(Vec<Top2>, ColTop)> = (0..n1.div_ceil(BLOCK))
        .into_par_iter()
        .map(|blk| {
            let r0 = blk * BLOCK;
            let r1 = (r0 + BLOCK).min(n1);
            match kernel {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `is_available` checked the CPU features the wrapper enables.
                Kernel::Avx512Vnni => unsafe { x86::block_avx512(a, b, r0, r1) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above.
                Kernel::Avx2 => unsafe { x86::block_avx2(a, b, r0, r1) },
                _ => block_portable(a, b, r0, r1),
            }
        })
        .collect();
    let mut col_top = vec![Top2::EMPTY; n2];
    let mut row_top = Vec::with_capacity(n1);
    for (rows, cols) in &blocks {
        row_top.extend_from_slice(rows);
        for (j, c) in col_top.iter_mut().enumerate() {
            c.merge(&Top2 {
                best: cols.best[j],
                second: cols.second[j],
                idx: cols.idx[j],
            });
        }
    }
    Ok(accept(&row_top, &col_top, opts))
}

fn accept(row_top: &[Top2], col_top: &[Top2], opts: &MatchOptions) -> Vec<[u32; 2]> {
    let mut out = Vec::new();
    for (i, t) in row_top.iter().enumerate() {
        let Some(j) = t.accepted(opts) else { continue };
        if opts.cross_check && col_top[j as usize].accepted(opts) != Some(i as u32) {
            continue;
        }
        out.push([i as u32, j]);
    }
    out
}

/// The reference the integer kernels are tested against: the f32 matrix product of the unit descriptors
/// (`faer`), with the best two per row and column read from each block of it, and the same tests.
pub fn match_descriptors_reference(
    a: &DescriptorMatrix,
    b: &DescriptorMatrix,
    opts: &MatchOptions,
) -> Result<Vec<[u32; 2]>, FeaturesError> {
    opts.validate()?;
    let (n1, n2) = (a.rows, b.rows);
    if n1 == 0 || n2 == 0 {
        return Ok(Vec::new());
    }
    let af: Vec<f32> = a.raw.iter().map(|&v| v as f32 * SCALE).collect();
    let bf: Vec<f32> = b.raw.iter().map(|&v| v as f32 * SCALE).collect();
    // `b` row-major n2 x 128 is `bᵀ` column-major 128 x n2: the right operand needs no copy.
    let rhs = MatRef::from_column_major_slice(&bf, DESCRIPTOR_LEN, n2);
    let mut row_top = vec![Top2::EMPTY; n1];
    let mut col_top = vec![Top2::EMPTY; n2];
    for r0 in (0..n1).step_by(BLOCK) {
        let rows = BLOCK.min(n1 - r0);
        let lhs = MatRef::from_row_major_slice(
            &af[r0 * DESCRIPTOR_LEN..(r0 + rows) * DESCRIPTOR_LEN],
            rows,
            DESCRIPTOR_LEN,
        );
        let mut prod = vec![0.0f32; rows * n2];
        faer::linalg::matmul::matmul(
            MatMut::from_row_major_slice_mut(&mut prod, rows, n2),
            Accum::Replace,
            lhs,
            rhs,
            1.0f32,
            Par::Seq,
        );
        for (r, line) in prod.chunks_exact(n2).enumerate() {
            for (j, &v) in line.iter().enumerate() {
                // Exact: `v` is an integer below 2²⁴ times 2⁻¹⁸ (see the module docs).
                let d = (v / DOT_SCALE) as i32;
                debug_assert_eq!(d as f32 * DOT_SCALE, v);
                let one = Top2 {
                    best: d,
                    second: i32::MIN,
                    idx: j as u32,
                };
                row_top[r0 + r].merge(&one);
                col_top[j].merge(&Top2 {
                    idx: (r0 + r) as u32,
                    ..one
                });
            }
        }
    }
    Ok(accept(&row_top, &col_top, opts))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_desc(seed: u32) -> [u8; DESCRIPTOR_LEN] {
        // A deterministic pseudo-random non-negative unit vector, quantised like SIFT.
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(12345);
        let mut v = [0.0f32; DESCRIPTOR_LEN];
        for x in &mut v {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            *x = (s % 1000) as f32;
        }
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        let mut out = [0u8; DESCRIPTOR_LEN];
        for (o, x) in out.iter_mut().zip(v) {
            *o = (512.0 * x / n).round().min(255.0) as u8;
        }
        out
    }

    #[test]
    fn permuted_copies_match_back() {
        let n = 600;
        let a: Vec<u8> = (0..n).flat_map(|i| unit_desc(i as u32)).collect();
        // b holds a's descriptors in reverse order plus unrelated ones.
        let mut b: Vec<u8> = (0..n).rev().flat_map(|i| unit_desc(i as u32)).collect();
        b.extend((0..50).flat_map(|i| unit_desc(100_000 + i)));
        let ma = DescriptorMatrix::from_u8(&a).unwrap();
        let mb = DescriptorMatrix::from_u8(&b).unwrap();
        let m = match_descriptors(&ma, &mb, &MatchOptions::default()).unwrap();
        assert_eq!(m.len(), n);
        for &[i, j] in &m {
            assert_eq!(j as usize, n - 1 - i as usize);
        }
    }

    #[test]
    fn ambiguous_matches_fail_the_ratio_test() {
        let d = unit_desc(7);
        let a: Vec<u8> = d.to_vec();
        let b: Vec<u8> = [d, d].concat();
        let m = match_descriptors(
            &DescriptorMatrix::from_u8(&a).unwrap(),
            &DescriptorMatrix::from_u8(&b).unwrap(),
            &MatchOptions::default(),
        )
        .unwrap();
        assert!(m.is_empty());
        assert!(DescriptorMatrix::from_u8(&[0u8; 100]).is_err());
    }

    fn kernels() -> Vec<Kernel> {
        [Kernel::Portable, Kernel::Avx2, Kernel::Avx512Vnni]
            .into_iter()
            .filter(|k| k.is_available())
            .collect()
    }

    /// Random bytes over the whole 0..=255 range (bytes above 127 exercise the AVX2 top-bit pass and the
    /// signed offset), duplicated rows (ties), and sizes that are not multiples of the tile.
    fn random_desc(n: usize, seed: u64, max: u8) -> Vec<u8> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n * DESCRIPTOR_LEN)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                ((s >> 24) % (max as u64 + 1)) as u8
            })
            .collect()
    }

    #[test]
    fn every_kernel_gives_the_reference_matches() {
        let loose = MatchOptions {
            max_ratio: 1.0,
            max_distance: 3.0,
            cross_check: true,
        };
        let no_cross = MatchOptions {
            cross_check: false,
            ..loose
        };
        for &(n1, n2, max) in &[
            (1, 1, 255),
            (1, 5, 255),
            (7, 33, 255),
            (300, 257, 255),
            (513, 95, 40),
            (64, 64, 0),
        ] {
            let a = random_desc(n1, n1 as u64, max);
            let mut b = random_desc(n2, 1000 + n2 as u64, max);
            // Ties: some of b's descriptors repeated, and some of a's copied into b.
            for k in 0..n2.min(n1).min(6) {
                let (src, dst) = (k * DESCRIPTOR_LEN, (n2 - 1 - k) * DESCRIPTOR_LEN);
                b[dst..dst + DESCRIPTOR_LEN].copy_from_slice(&a[src..src + DESCRIPTOR_LEN]);
            }
            if n2 > 3 {
                b.copy_within(0..DESCRIPTOR_LEN, 2 * DESCRIPTOR_LEN);
            }
            let (ma, mb) = (
                DescriptorMatrix::from_u8(&a).unwrap(),
                DescriptorMatrix::from_u8(&b).unwrap(),
            );
            for opts in [MatchOptions::default(), loose, no_cross] {
                let want = match_descriptors_reference(&ma, &mb, &opts).unwrap();
                for k in kernels() {
                    let got = match_descriptors_with(&ma, &mb, &opts, k).unwrap();
                    assert_eq!(got, want, "{k:?} on {n1}x{n2} (max {max}) {opts:?}");
                }
            }
        }
    }

    #[test]
    fn every_kernel_gives_the_exact_dot_products() {
        let a = random_desc(TR, 5, 255);
        let b = random_desc(TC, 6, 255);
        let mb = DescriptorMatrix::from_u8(&b).unwrap();
        let ma = DescriptorMatrix::from_u8(&a).unwrap();
        let args = TileArgs {
            a8: &a,
            bias: ma.bias[..TR].try_into().unwrap(),
            high: ma.high[..TR].try_into().unwrap(),
            panels: &mb.packed,
            braw: &b,
        };
        let mut want = [[0i32; TC]; TR];
        tile_portable(&args, &mut want);
        for r in 0..TR {
            for c in 0..TC {
                let d: i32 = (0..DESCRIPTOR_LEN)
                    .map(|k| a[r * DESCRIPTOR_LEN + k] as i32 * b[c * DESCRIPTOR_LEN + k] as i32)
                    .sum();
                assert_eq!(want[r][c], d);
            }
        }
        #[cfg(target_arch = "x86_64")]
        for k in kernels() {
            let mut got = [[0i32; TC]; TR];
            match k {
                // SAFETY: only kernels the CPU runs.
                Kernel::Avx2 => unsafe { x86::tile_avx2(&args, &mut got) },
                Kernel::Avx512Vnni => unsafe { x86::tile_avx512(&args, &mut got) },
                Kernel::Portable => continue,
            }
            assert_eq!(got, want, "{k:?}");
        }
    }
}
