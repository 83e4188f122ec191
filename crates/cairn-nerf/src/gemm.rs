//! Mixed-precision matrix products for the MLP on Intel AMX: operands rounded to bf16 (nearest even),
//! products accumulated and written in f32.
//!
//! Every product is `C (m × n) = Σ_s A_s (m × k_s) · B_s (k_s × n)`, with `C` written row-major into a
//! caller's buffer with leading dimension `ldc` (so a column-major `n × m` activation buffer is `C = Yᵀ`).
//! The operands are [`View`]s of f32 slices with arbitrary strides, packed per tile into bf16: `A` as
//! 16 rows × 32 `k`, `B` in AMX's VNNI layout (16 rows of `k` pairs × 16 columns × 2). Sizes that are not
//! multiples of the tile are zero-padded while packing; the padding never reaches `C`. Several `(A_s, B_s)`
//! segments (a layer with two sources) are one product: the tiles of `C` stay in registers over all of `K`.
//!
//! Two drivers: [`product_n`] for short `K` and long `n` (the forward pass and the input gradient; `B` is
//! packed one 256-column chunk at a time, `C` goes through a 32 × 32 block epilogue that adds a bias and a
//! ReLU) and [`product_k`] for long `K` (the weight gradient `Xᵀ dY`, `K` = samples; packed 256 samples at a
//! time, `C` accumulated in an f32 scratch then added to the destination).
//!
//! [`amx_available`] says whether this machine and OS run AMX; it asks the kernel for permission once per
//! process (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`). Each product loads its own tile
//! configuration and releases the tiles when it returns, so any thread (every rayon worker) may call it.
//! `CAIRN_NERF_GEMM=f32` makes [`Backend::auto`] pick the f32 path.

use std::sync::OnceLock;

/// bf16 values per packed tile (16 rows × 64 bytes).
const TILE: usize = 512;
/// Columns of `C` (or samples of `K`) packed at a time.
const CHUNK: usize = 256;

/// Which kernels the MLP's products use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// faer's f32 GEMM.
    F32,
    /// bf16 operands on AMX tiles, f32 accumulation.
    Amx,
}

impl Backend {
    /// AMX when [`amx_available`] and the environment variable `CAIRN_NERF_GEMM` is not `f32`.
    pub fn auto() -> Self {
        static CHOICE: OnceLock<Backend> = OnceLock::new();
        *CHOICE.get_or_init(|| {
            let forced_f32 = std::env::var("CAIRN_NERF_GEMM")
                .map(|v| v.eq_ignore_ascii_case("f32"))
                .unwrap_or(false);
            if !forced_f32 && amx_available() {
                Backend::Amx
            } else {
                Backend::F32
            }
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Backend::F32 => "f32 (faer)",
            Backend::Amx => "bf16 AMX",
        }
    }
}

/// Whether the CPU has AMX-BF16 and AMX-TILE (and AVX-512BW), and the OS lets this process use the tiles.
pub fn amx_available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(detect)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    use std::arch::x86_64::__cpuid_count;
    if !(std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw"))
    {
        return false;
    }
    let leaf7 = __cpuid_count(7, 0);
    let amx_bf16 = leaf7.edx & (1 << 22) != 0;
    let amx_tile = leaf7.edx & (1 << 24) != 0;
    if !(amx_bf16 && amx_tile) {
        return false;
    }
    const SYS_ARCH_PRCTL: usize = 158;
    const ARCH_REQ_XCOMP_PERM: usize = 0x1023;
    const XFEATURE_XTILEDATA: usize = 18;
    let ret: isize;
    // SAFETY: arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) only asks the kernel to extend this
    // process's XSAVE state; it reads and writes no user memory. `syscall` clobbers rcx and r11.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL as isize => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

/// f32 to bf16, rounding to nearest even; NaN stays NaN.
#[inline(always)]
pub fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    let r = b.wrapping_add(0x7fff + ((b >> 16) & 1));
    if x.is_nan() { 0x7fc0 } else { (r >> 16) as u16 }
}

/// bf16 back to f32 (exact).
#[inline(always)]
pub fn bf16_to_f32(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// A strided f32 matrix: element `(i, j)` is `data[i * rs + j * cs]`, multiplied by `mask > 0` when a mask
/// (of the same layout: a ReLU's output) is given.
#[derive(Clone, Copy)]
pub struct View<'a> {
    pub data: &'a [f32],
    pub mask: Option<&'a [f32]>,
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> View<'a> {
    /// A column-major `rows × cols` matrix with leading dimension `ld`.
    pub fn col_major(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Self {
        Self {
            data,
            mask: None,
            rows,
            cols,
            rs: 1,
            cs: ld,
        }
    }

    pub fn transpose(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    pub fn masked(self, mask: &'a [f32]) -> Self {
        Self {
            mask: Some(mask),
            ..self
        }
    }

    fn check(&self) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            assert!(last < self.data.len(), "view exceeds its slice");
            if let Some(m) = self.mask {
                assert!(last < m.len(), "mask shorter than its view");
            }
        }
    }

    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> f32 {
        if i >= self.rows || j >= self.cols {
            return 0.0;
        }
        let idx = i * self.rs + j * self.cs;
        let v = self.data[idx];
        match self.mask {
            Some(m) if m[idx] <= 0.0 => 0.0,
            _ => v,
        }
    }
}

#[inline(always)]
fn masked(v: f32, m: f32) -> f32 {
    if m > 0.0 { v } else { 0.0 }
}

/// One `A` tile: `dst[r * 32 + c] = A(m0 + r, k0 + c)`; with `sums`, also adds the tile's values of row
/// `r` (in 16 lanes, a fixed order) to `sums[r]`.
#[inline(always)]
fn pack_a_tile(a: &View, m0: usize, k0: usize, dst: &mut [u16], sums: Option<&mut [[f32; 16]]>) {
    let dst = &mut dst[..TILE];
    let full = m0 + 16 <= a.rows && k0 + 32 <= a.cols;
    if full && a.cs == 1 {
        let mut sums = sums;
        for r in 0..16 {
            let o = (m0 + r) * a.rs + k0;
            let row = &a.data[o..o + 32];
            let mut v = [0.0f32; 32];
            match a.mask {
                None => v.copy_from_slice(row),
                Some(m) => {
                    for ((v, &x), &m) in v.iter_mut().zip(row).zip(&m[o..o + 32]) {
                        *v = masked(x, m);
                    }
                }
            }
            for (d, &x) in dst[r * 32..r * 32 + 32].iter_mut().zip(&v) {
                *d = bf16(x);
            }
            if let Some(s) = sums.as_deref_mut() {
                for (c, acc) in s[r].iter_mut().enumerate() {
                    *acc += v[c] + v[c + 16];
                }
            }
        }
    } else if full && a.rs == 1 && a.mask.is_none() && sums.is_none() {
        for c in 0..32 {
            let o = m0 + (k0 + c) * a.cs;
            for (r, &v) in a.data[o..o + 16].iter().enumerate() {
                dst[r * 32 + c] = bf16(v);
            }
        }
    } else {
        let mut sums = sums;
        for r in 0..16 {
            for c in 0..32 {
                let v = a.at(m0 + r, k0 + c);
                dst[r * 32 + c] = bf16(v);
                if let Some(s) = sums.as_deref_mut() {
                    s[r][c % 16] += v;
                }
            }
        }
    }
}

/// One `B` tile in VNNI pairs: `dst[r * 32 + 2 j + p] = B(k0 + 2 r + p, n0 + j)`.
#[inline(always)]
fn pack_b_tile(b: &View, k0: usize, n0: usize, dst: &mut [u16]) {
    let dst = &mut dst[..TILE];
    let full = k0 + 32 <= b.rows && n0 + 16 <= b.cols;
    if full && b.cs == 1 {
        for r in 0..16 {
            let o0 = (k0 + 2 * r) * b.rs + n0;
            let o1 = o0 + b.rs;
            let (x0, x1) = (&b.data[o0..o0 + 16], &b.data[o1..o1 + 16]);
            let d = &mut dst[r * 32..r * 32 + 32];
            match b.mask {
                None => {
                    for j in 0..16 {
                        d[2 * j] = bf16(x0[j]);
                        d[2 * j + 1] = bf16(x1[j]);
                    }
                }
                Some(m) => {
                    let (m0, m1) = (&m[o0..o0 + 16], &m[o1..o1 + 16]);
                    for j in 0..16 {
                        d[2 * j] = bf16(masked(x0[j], m0[j]));
                        d[2 * j + 1] = bf16(masked(x1[j], m1[j]));
                    }
                }
            }
        }
    } else if full && b.rs == 1 && b.mask.is_none() {
        // Each column's 32 values become 16 words (pairs of k), then a 16 × 16 word transpose.
        let mut words = [[0u32; 16]; 16];
        for (j, w) in words.iter_mut().enumerate() {
            let o = k0 + (n0 + j) * b.cs;
            let col = &b.data[o..o + 32];
            for (r, w) in w.iter_mut().enumerate() {
                *w = bf16(col[2 * r]) as u32 | (bf16(col[2 * r + 1]) as u32) << 16;
            }
        }
        for r in 0..16 {
            for j in 0..16 {
                let w = words[j][r];
                dst[r * 32 + 2 * j] = w as u16;
                dst[r * 32 + 2 * j + 1] = (w >> 16) as u16;
            }
        }
    } else {
        for r in 0..16 {
            for j in 0..16 {
                dst[r * 32 + 2 * j] = bf16(b.at(k0 + 2 * r, n0 + j));
                dst[r * 32 + 2 * j + 1] = bf16(b.at(k0 + 2 * r + 1, n0 + j));
            }
        }
    }
}

// The packers compiled for AVX-512 (the only machines that reach them have AMX, hence AVX-512BW).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn pack_a_avx512(a: &View, m0: usize, k0: usize, dst: &mut [u16], sums: Option<&mut [[f32; 16]]>) {
    pack_a_tile(a, m0, k0, dst, sums)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn pack_b_avx512(b: &View, k0: usize, n0: usize, dst: &mut [u16]) {
    pack_b_tile(b, k0, n0, dst)
}

// Elsewhere the products are never called (no AMX); these keep the crate compiling.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn pack_a_avx512(
    a: &View,
    m0: usize,
    k0: usize,
    dst: &mut [u16],
    sums: Option<&mut [[f32; 16]]>,
) {
    pack_a_tile(a, m0, k0, dst, sums)
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn pack_b_avx512(b: &View, k0: usize, n0: usize, dst: &mut [u16]) {
    pack_b_tile(b, k0, n0, dst)
}

/// `Σ col ⊙ [mask > 0]` (the bias gradient of a ReLU layer) in 16 lanes, compiled for AVX-512 where
/// the CPU has it; the summation order is fixed, so the result is deterministic.
pub fn col_sum(col: &[f32], mask: Option<&[f32]>) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if amx_available() {
        // SAFETY: AMX implies AVX-512F/BW/VL (checked in `detect`).
        return unsafe { col_sum_avx512(col, mask) };
    }
    col_sum_lanes(col, mask)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn col_sum_avx512(col: &[f32], mask: Option<&[f32]>) -> f32 {
    col_sum_lanes(col, mask)
}

#[inline(always)]
fn col_sum_lanes(col: &[f32], mask: Option<&[f32]>) -> f32 {
    let mut acc = [0.0f32; 16];
    let mut tail = 0.0f32;
    match mask {
        None => {
            let mut it = col.chunks_exact(16);
            for c in &mut it {
                for (a, &v) in acc.iter_mut().zip(c) {
                    *a += v;
                }
            }
            tail += it.remainder().iter().sum::<f32>();
        }
        Some(m) => {
            let m = &m[..col.len()];
            let mut it = col.chunks_exact(16).zip(m.chunks_exact(16));
            for (c, mm) in &mut it {
                for ((a, &v), &y) in acc.iter_mut().zip(c).zip(mm) {
                    *a += masked(v, y);
                }
            }
            let r = col.len() / 16 * 16;
            for (&v, &y) in col[r..].iter().zip(&m[r..]) {
                tail += masked(v, y);
            }
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Reusable packing buffers (they grow on first use, then stay).
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    a: Vec<u16>,
    b: Vec<u16>,
    c: Vec<f32>,
    lanes: Vec<[f32; 16]>,
}

/// Where and how the products' `C` lands: `dst[i * ldc + j]` for `i < m`, `j < n`.
pub struct Out<'a> {
    pub dst: &'a mut [f32],
    pub ldc: usize,
    /// Add to `dst` instead of overwriting it.
    pub accumulate: bool,
    /// Added to row `i` (a layer's bias when `C = Yᵀ`).
    pub bias: Option<&'a [f32]>,
    pub relu: bool,
}

fn kb_count(segs: &[(View, View)]) -> Vec<usize> {
    segs.iter().map(|(a, _)| a.cols.div_ceil(32)).collect()
}

fn check_segments(segs: &[(View, View)], m: usize, n: usize) {
    assert!(amx_available(), "AMX products called without AMX");
    for (a, b) in segs {
        assert_eq!(a.rows, m, "A rows");
        assert_eq!(b.cols, n, "B columns");
        assert_eq!(a.cols, b.rows, "inner dimensions");
        a.check();
        b.check();
    }
}

fn check_out(out: &Out, m: usize, n: usize) {
    if m > 0 && n > 0 {
        assert!(n <= out.ldc, "ldc smaller than n");
        assert!(
            (m - 1) * out.ldc + n <= out.dst.len(),
            "C exceeds its slice"
        );
    }
    if let Some(b) = out.bias {
        assert!(b.len() >= m, "bias shorter than m");
    }
}

/// `C = Σ_s A_s B_s` for short inner dimensions (all of `K` at once) and long `n`, with `out`'s bias,
/// ReLU and accumulation applied as each 32 × 32 block of `C` is finished.
///
/// # Panics
/// When AMX is not available or the views and `out` do not fit together.
pub fn product_n(segs: &[(View, View)], m: usize, n: usize, mut out: Out, scratch: &mut Scratch) {
    check_segments(segs, m, n);
    check_out(&out, m, n);
    if m == 0 || n == 0 {
        return;
    }
    let kbs = kb_count(segs);
    let kb_total: usize = kbs.iter().sum();
    let mb_total = m.div_ceil(16);
    let a_len = mb_total * kb_total * TILE;
    let b_len = (CHUNK / 16) * kb_total * TILE;
    if scratch.a.len() < a_len {
        scratch.a.resize(a_len, 0);
    }
    if scratch.b.len() < b_len {
        scratch.b.resize(b_len, 0);
    }
    // A: tile (mb, kb) at (mb * kb_total + kb) * TILE.
    for mb in 0..mb_total {
        let mut kb = 0;
        for ((a, _), &nk) in segs.iter().zip(&kbs) {
            for t in 0..nk {
                let dst = &mut scratch.a[(mb * kb_total + kb) * TILE..];
                // SAFETY: AMX (checked above) implies AVX-512F/BW/VL (checked in `detect`).
                unsafe { pack_a_avx512(a, mb * 16, t * 32, dst, None) };
                kb += 1;
            }
        }
    }
    let mut block = [0.0f32; 32 * 32];
    let mut n0 = 0;
    while n0 < n {
        let nc = CHUNK.min(n - n0);
        let nb_chunk = nc.div_ceil(16);
        // B: tile (nb, kb) of this chunk at (nb * kb_total + kb) * TILE; nb innermost, so consecutive
        // tiles read consecutive columns of the same rows.
        let mut kb = 0;
        for ((_, b), &nk) in segs.iter().zip(&kbs) {
            for t in 0..nk {
                for nb in 0..nb_chunk {
                    let dst = &mut scratch.b[(nb * kb_total + kb) * TILE..];
                    // SAFETY: as for A.
                    unsafe { pack_b_avx512(b, t * 32, n0 + nb * 16, dst) };
                }
                kb += 1;
            }
        }
        let mut guard = TileGuard::new();
        for nb in (0..nb_chunk).step_by(2) {
            let nr = (nb_chunk - nb).min(2);
            for mb in (0..mb_total).step_by(2) {
                let mr = (mb_total - mb).min(2);
                let a = &scratch.a[mb * kb_total * TILE..(mb + mr) * kb_total * TILE];
                let b = &scratch.b[nb * kb_total * TILE..(nb + nr) * kb_total * TILE];
                guard.block(a, b, kb_total, mr, nr, &mut block, 32, false);
                // SAFETY: AMX (checked above) implies AVX-512F/BW/VL (checked in `detect`).
                unsafe { epilogue_avx512(&block, mb * 16, n0 + nb * 16, m, n, &mut out) };
            }
        }
        drop(guard);
        n0 += nc;
    }
}

/// Writes a finished 32 × 32 block of `C` (row-major, leading dimension 32) whose corner is `(i0, j0)`.
#[cfg_attr(
    target_arch = "x86_64",
    target_feature(enable = "avx512f,avx512bw,avx512vl")
)]
fn epilogue_avx512(block: &[f32; 1024], i0: usize, j0: usize, m: usize, n: usize, out: &mut Out) {
    let rows = (m - i0).min(32);
    let cols = (n - j0).min(32);
    let dst = &mut *out.dst;
    for r in 0..rows {
        let i = i0 + r;
        let bias = out.bias.map_or(0.0, |b| b[i]);
        let src = &block[r * 32..r * 32 + cols];
        let d = &mut dst[i * out.ldc + j0..i * out.ldc + j0 + cols];
        match (out.accumulate, out.relu) {
            (false, false) => {
                for (d, &c) in d.iter_mut().zip(src) {
                    *d = c + bias;
                }
            }
            (false, true) => {
                for (d, &c) in d.iter_mut().zip(src) {
                    *d = (c + bias).max(0.0);
                }
            }
            (true, false) => {
                for (d, &c) in d.iter_mut().zip(src) {
                    *d += c + bias;
                }
            }
            (true, true) => {
                for (d, &c) in d.iter_mut().zip(src) {
                    *d = (*d + c + bias).max(0.0);
                }
            }
        }
    }
}

/// `dst[i * ldc + j] += Σ_s (A_s B_s)(i, j)` for long inner dimensions (`K` packed 256 at a time) and
/// small `m × n` (the weight gradient: `A = dYᵀ`, `B = X`). With `row_sums`, also adds the row sums of
/// the first segment's `A` (the bias gradient `Σ dY`) to `row_sums[i]`, read in the same pass.
///
/// # Panics
/// When AMX is not available or the views and `dst` do not fit together.
pub fn product_k(
    segs: &[(View, View)],
    m: usize,
    n: usize,
    dst: &mut [f32],
    ldc: usize,
    row_sums: Option<&mut [f32]>,
    scratch: &mut Scratch,
) {
    check_segments(segs, m, n);
    if let Some(r) = row_sums.as_deref() {
        assert!(r.len() >= m, "row_sums shorter than m");
    }
    check_out(
        &Out {
            dst,
            ldc,
            accumulate: true,
            bias: None,
            relu: false,
        },
        m,
        n,
    );
    if m == 0 || n == 0 {
        return;
    }
    let mb_total = m.div_ceil(16);
    let nb_total = n.div_ceil(16);
    let kc_tiles = CHUNK / 32;
    let (mp, np) = (mb_total * 16, nb_total * 16);
    if scratch.a.len() < mb_total * kc_tiles * TILE {
        scratch.a.resize(mb_total * kc_tiles * TILE, 0);
    }
    if scratch.b.len() < nb_total * kc_tiles * TILE {
        scratch.b.resize(nb_total * kc_tiles * TILE, 0);
    }
    // Whole tiles: accumulate straight into `dst` (its tiles are loaded, summed into and stored back);
    // otherwise into a zeroed padded scratch added to `dst` at the end.
    let direct = m.is_multiple_of(16) && n.is_multiple_of(16);
    if !direct {
        if scratch.c.len() < mp * np {
            scratch.c.resize(mp * np, 0.0);
        }
        scratch.c[..mp * np].fill(0.0);
    }
    scratch.lanes.clear();
    scratch.lanes.resize(mp, [0.0; 16]);
    for (si, (a, b)) in segs.iter().enumerate() {
        let want_sums = si == 0 && row_sums.is_some();
        let k = a.cols;
        let mut k0 = 0;
        while k0 < k {
            let kt = (k - k0).min(CHUNK).div_ceil(32);
            for mb in 0..mb_total {
                for t in 0..kt {
                    let d = &mut scratch.a[(mb * kc_tiles + t) * TILE..];
                    let sums = want_sums.then(|| &mut scratch.lanes[mb * 16..mb * 16 + 16]);
                    // SAFETY: AMX (checked above) implies AVX-512F/BW/VL (checked in `detect`).
                    unsafe { pack_a_avx512(a, mb * 16, k0 + t * 32, d, sums) };
                }
            }
            for nb in 0..nb_total {
                for t in 0..kt {
                    let d = &mut scratch.b[(nb * kc_tiles + t) * TILE..];
                    // SAFETY: as for A.
                    unsafe { pack_b_avx512(b, k0 + t * 32, nb * 16, d) };
                }
            }
            let mut guard = TileGuard::new();
            for mb in (0..mb_total).step_by(2) {
                let mr = (mb_total - mb).min(2);
                for nb in (0..nb_total).step_by(2) {
                    let nr = (nb_total - nb).min(2);
                    // Tiles of this chunk are `kc_tiles` apart per row/column block, `kt` of them used.
                    let a = &scratch.a[mb * kc_tiles * TILE..(mb + mr) * kc_tiles * TILE];
                    let b = &scratch.b[nb * kc_tiles * TILE..(nb + nr) * kc_tiles * TILE];
                    if direct {
                        let c = &mut dst[mb * 16 * ldc + nb * 16..];
                        guard.block_strided(a, b, kc_tiles, kt, mr, nr, c, ldc, true);
                    } else {
                        let c = &mut scratch.c[mb * 16 * np + nb * 16..];
                        guard.block_strided(a, b, kc_tiles, kt, mr, nr, c, np, true);
                    }
                }
            }
            drop(guard);
            k0 += CHUNK;
        }
    }
    if let Some(r) = row_sums {
        for (r, lanes) in r[..m].iter_mut().zip(&scratch.lanes) {
            *r += lanes.iter().sum::<f32>();
        }
    }
    if direct {
        return;
    }
    for i in 0..m {
        let src = &scratch.c[i * np..i * np + n];
        for (d, &c) in dst[i * ldc..i * ldc + n].iter_mut().zip(src) {
            *d += c;
        }
    }
}

/// The tiles of this thread, configured (16 rows × 64 bytes each) while the guard lives.
struct TileGuard;

#[repr(C, align(64))]
struct TileConfig([u8; 64]);

const fn tile_config() -> TileConfig {
    let mut c = [0u8; 64];
    c[0] = 1; // palette 1
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = 64; // bytes per row
        c[48 + t] = 16; // rows
        t += 1;
    }
    TileConfig(c)
}

static TILE_CONFIG: TileConfig = tile_config();

#[cfg(target_arch = "x86_64")]
macro_rules! tload {
    ($t:literal, $p:expr, $stride:expr) => {
        std::arch::asm!(
            concat!("tileloadd ", $t, ", [{p} + {s}]"),
            p = in(reg) $p,
            s = in(reg) $stride,
            options(nostack, readonly, preserves_flags)
        )
    };
}

#[cfg(target_arch = "x86_64")]
macro_rules! tstore {
    ($t:literal, $p:expr, $stride:expr) => {
        std::arch::asm!(
            concat!("tilestored [{p} + {s}], ", $t),
            p = in(reg) $p,
            s = in(reg) $stride,
            options(nostack, preserves_flags)
        )
    };
}

#[cfg(target_arch = "x86_64")]
macro_rules! tzero {
    ($t:literal) => {
        std::arch::asm!(
            concat!("tilezero ", $t),
            options(nostack, nomem, preserves_flags)
        )
    };
}

#[cfg(target_arch = "x86_64")]
macro_rules! tdp {
    ($c:literal, $a:literal, $b:literal) => {
        std::arch::asm!(
            concat!("tdpbf16ps ", $c, ", ", $a, ", ", $b),
            options(nostack, nomem, preserves_flags)
        )
    };
}

impl TileGuard {
    fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: only reached after `amx_available()` (the process has tile permission and the CPU AMX);
        // the configuration is a valid palette-1 config, 64-byte aligned, read-only.
        unsafe {
            std::arch::asm!(
                "ldtilecfg [{}]",
                in(reg) &TILE_CONFIG as *const TileConfig,
                options(nostack, readonly, preserves_flags)
            );
        }
        TileGuard
    }

    /// `C (mr × nr tiles) = Σ_{kb < kbs} A[.][kb] B[.][kb]` with tiles `kbs` apart per block row of A and
    /// block column of B, `C` row-major with leading dimension 32 (floats).
    #[allow(clippy::too_many_arguments)]
    fn block(
        &mut self,
        a: &[u16],
        b: &[u16],
        kbs: usize,
        mr: usize,
        nr: usize,
        c: &mut [f32],
        ldc: usize,
        load_c: bool,
    ) {
        self.block_strided(a, b, kbs, kbs, mr, nr, c, ldc, load_c)
    }

    /// As [`TileGuard::block`], with the tile step `step` per block row/column and `kbs ≤ step` tiles used.
    #[allow(clippy::too_many_arguments)]
    fn block_strided(
        &mut self,
        a: &[u16],
        b: &[u16],
        step: usize,
        kbs: usize,
        mr: usize,
        nr: usize,
        c: &mut [f32],
        ldc: usize,
        load_c: bool,
    ) {
        assert!((1..=2).contains(&mr) && (1..=2).contains(&nr) && kbs <= step);
        assert!(a.len() >= ((mr - 1) * step + kbs) * TILE);
        assert!(b.len() >= ((nr - 1) * step + kbs) * TILE);
        assert!(ldc >= 16 * nr && c.len() >= (16 * mr - 1) * ldc + 16 * nr);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the asserts above keep every tile load (16 rows of 64 bytes, contiguous) inside `a`
        // and `b` and every C tile (16 rows of 16 floats, `ldc` apart) inside `c`; the tiles were
        // configured by `new` on this thread.
        unsafe {
            match (mr, nr) {
                (2, 2) => kernel::<2, 2>(
                    a.as_ptr(),
                    b.as_ptr(),
                    step,
                    kbs,
                    c.as_mut_ptr(),
                    ldc,
                    load_c,
                ),
                (2, 1) => kernel::<2, 1>(
                    a.as_ptr(),
                    b.as_ptr(),
                    step,
                    kbs,
                    c.as_mut_ptr(),
                    ldc,
                    load_c,
                ),
                (1, 2) => kernel::<1, 2>(
                    a.as_ptr(),
                    b.as_ptr(),
                    step,
                    kbs,
                    c.as_mut_ptr(),
                    ldc,
                    load_c,
                ),
                _ => kernel::<1, 1>(
                    a.as_ptr(),
                    b.as_ptr(),
                    step,
                    kbs,
                    c.as_mut_ptr(),
                    ldc,
                    load_c,
                ),
            }
        }
    }
}

impl Drop for TileGuard {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: releases this thread's tile state; no memory is touched.
        unsafe {
            std::arch::asm!("tilerelease", options(nostack, nomem, preserves_flags));
        }
    }
}

/// The micro-kernel: C tiles tmm0..tmm3 (2 × 2), A tiles tmm4/5, B tiles tmm6/7.
///
/// # Safety
/// Tiles configured on this thread; `a` and `b` hold `(MR - 1) * step + kbs` and `(NR - 1) * step + kbs`
/// packed tiles, `c` holds `16 MR` rows of `16 NR` floats with leading dimension `ldc`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn kernel<const MR: usize, const NR: usize>(
    a: *const u16,
    b: *const u16,
    step: usize,
    kbs: usize,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
) {
    let ls = ldc * 4;
    // SAFETY: the caller's contract (see above) bounds every pointer formed here.
    unsafe {
        let c00 = c;
        let c01 = c.add(16);
        let c10 = c.add(16 * ldc);
        let c11 = c.add(16 * ldc + 16);
        if load_c {
            tload!("tmm0", c00, ls);
            if NR == 2 {
                tload!("tmm1", c01, ls);
            }
            if MR == 2 {
                tload!("tmm2", c10, ls);
                if NR == 2 {
                    tload!("tmm3", c11, ls);
                }
            }
        } else {
            tzero!("tmm0");
            if NR == 2 {
                tzero!("tmm1");
            }
            if MR == 2 {
                tzero!("tmm2");
                if NR == 2 {
                    tzero!("tmm3");
                }
            }
        }
        let (a1, b1) = (a.add(step * TILE), b.add(step * TILE));
        for kb in 0..kbs {
            let o = kb * TILE;
            tload!("tmm4", a.add(o), 64usize);
            tload!("tmm6", b.add(o), 64usize);
            tdp!("tmm0", "tmm4", "tmm6");
            if NR == 2 {
                tload!("tmm7", b1.add(o), 64usize);
                tdp!("tmm1", "tmm4", "tmm7");
            }
            if MR == 2 {
                tload!("tmm5", a1.add(o), 64usize);
                tdp!("tmm2", "tmm5", "tmm6");
                if NR == 2 {
                    tdp!("tmm3", "tmm5", "tmm7");
                }
            }
        }
        tstore!("tmm0", c00, ls);
        if NR == 2 {
            tstore!("tmm1", c01, ls);
        }
        if MR == 2 {
            tstore!("tmm2", c10, ls);
            if NR == 2 {
                tstore!("tmm3", c11, ls);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn bf16_rounds_to_nearest_even() {
        assert_eq!(bf16(1.0), 0x3f80);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties to even (1.0).
        assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3f80);
        // 1 + 3·2^-8 is halfway between 1 + 2^-7 (odd) and 1 + 2^-6: to 1 + 2^-6.
        assert_eq!(bf16(1.0 + 3.0 / 256.0), 0x3f82);
        assert_eq!(bf16(-2.0), 0xc000);
        assert!(bf16_to_f32(bf16(f32::NAN)).is_nan());
        for x in [0.1f32, 3.3, -7.77e-3, 1e30] {
            assert!(((bf16_to_f32(bf16(x)) - x) / x).abs() <= 1.0 / 256.0);
        }
    }

    fn rand_vec(rng: &mut ChaCha8Rng, len: usize) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// Checks `got` (m × n, row-major, `ldc`) against `reference` within the bf16 bound: each product
    /// term has relative error ≤ 2·2^-8 (both operands rounded), so the error is at most
    /// `2^-7 Σ_k |a_ik b_kj|`, and a random-sign sum makes it ~ sqrt(K) 2^-8 of the terms' scale.
    fn assert_close(
        got: &[f32],
        reference: &[f64],
        abs_sum: &[f64],
        m: usize,
        n: usize,
        ldc: usize,
    ) {
        for i in 0..m {
            for j in 0..n {
                let (g, r, s) = (
                    got[i * ldc + j] as f64,
                    reference[i * n + j],
                    abs_sum[i * n + j],
                );
                assert!(
                    (g - r).abs() <= s * 2.0f64.powi(-7) + 1e-5,
                    "({i}, {j}): {g} vs {r} (Σ|ab| {s})"
                );
            }
        }
    }

    /// Both drivers and the three layouts the MLP uses (forward with two sources, bias and ReLU; masked input
    /// gradient; masked weight gradient) against the f64 product of the f32 inputs, on sizes around the
    /// tile edges.
    #[test]
    fn products_match_f64_reference() {
        if !amx_available() {
            eprintln!("no AMX on this machine: skipping the AMX product test");
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let sizes = [1usize, 3, 15, 16, 17, 27, 31, 32, 33, 63, 64, 100, 256];
        let mut scratch = Scratch::default();
        for &m in &[1usize, 3, 16, 17, 33, 64, 256] {
            for &k in &sizes {
                for &n in &[1usize, 5, 16, 31, 100, 257, 600] {
                    if m * k * n > 3_000_000 && !(m == 256 && k == 256 && n == 600) {
                        continue;
                    }
                    // Forward: Y (n × m col-major) = relu(X W + b), X n × k, plus a second 27-wide source.
                    let k2 = 27;
                    let x = rand_vec(&mut rng, n * k);
                    let w = rand_vec(&mut rng, k * m);
                    let x2 = rand_vec(&mut rng, n * k2);
                    let w2 = rand_vec(&mut rng, k2 * m);
                    let bias = rand_vec(&mut rng, m);
                    let mut y = vec![f32::NAN; n * m];
                    let segs = [
                        (
                            View::col_major(&w, k, m, k).transpose(),
                            View::col_major(&x, n, k, n).transpose(),
                        ),
                        (
                            View::col_major(&w2, k2, m, k2).transpose(),
                            View::col_major(&x2, n, k2, n).transpose(),
                        ),
                    ];
                    let out = Out {
                        dst: &mut y,
                        ldc: n,
                        accumulate: false,
                        bias: Some(&bias),
                        relu: true,
                    };
                    product_n(&segs, m, n, out, &mut scratch);
                    let (mut r, mut s) = (vec![0.0f64; m * n], vec![0.0f64; m * n]);
                    for j in 0..m {
                        for i in 0..n {
                            let mut acc = bias[j] as f64;
                            let mut abs = bias[j].abs() as f64;
                            for kk in 0..k {
                                let t = x[i + kk * n] as f64 * w[kk + j * k] as f64;
                                acc += t;
                                abs += t.abs();
                            }
                            for kk in 0..k2 {
                                let t = x2[i + kk * n] as f64 * w2[kk + j * k2] as f64;
                                acc += t;
                                abs += t.abs();
                            }
                            r[j * n + i] = acc.max(0.0);
                            s[j * n + i] = abs;
                        }
                    }
                    assert_close(&y, &r, &s, m, n, n);

                    // Input gradient: dX (n × k) += (dZ ⊙ [Y > 0]) Wᵀ, i.e. dXᵀ = W · maskedᵀ.
                    let dz = rand_vec(&mut rng, n * m);
                    let mut dx = rand_vec(&mut rng, n * k);
                    let dx0 = dx.clone();
                    let dzv = View::col_major(&dz, n, m, n).masked(&y).transpose();
                    let segs = [(View::col_major(&w, k, m, k), dzv)];
                    let out = Out {
                        dst: &mut dx,
                        ldc: n,
                        accumulate: true,
                        bias: None,
                        relu: false,
                    };
                    product_n(&segs, k, n, out, &mut scratch);
                    let (mut r, mut s) = (vec![0.0f64; k * n], vec![0.0f64; k * n]);
                    for kk in 0..k {
                        for i in 0..n {
                            let (mut acc, mut abs) = (dx0[i + kk * n] as f64, 0.0);
                            for j in 0..m {
                                let d = if y[i + j * n] > 0.0 {
                                    dz[i + j * n] as f64
                                } else {
                                    0.0
                                };
                                let t = d * w[kk + j * k] as f64;
                                acc += t;
                                abs += t.abs();
                            }
                            r[kk * n + i] = acc;
                            s[kk * n + i] = abs;
                        }
                    }
                    assert_close(&dx, &r, &s, k, n, n);

                    // Weight gradient: dW (k × m col-major) += Xᵀ masked, i.e. dWᵀ (m × k) += maskedᵀ X.
                    let mut gw = rand_vec(&mut rng, k * m);
                    let gw0 = gw.clone();
                    let dzv = View::col_major(&dz, n, m, n).masked(&y).transpose();
                    let segs = [(dzv, View::col_major(&x, n, k, n))];
                    let mut sums = vec![0.5f32; m];
                    product_k(&segs, m, k, &mut gw, k, Some(&mut sums), &mut scratch);
                    for j in 0..m {
                        let (mut r, mut s) = (0.5f64, 0.5f64);
                        for i in 0..n {
                            let d = if y[i + j * n] > 0.0 {
                                dz[i + j * n] as f64
                            } else {
                                0.0
                            };
                            r += d;
                            s += d.abs();
                        }
                        assert!((sums[j] as f64 - r).abs() <= 1e-6 * s + 1e-6, "row sum {j}");
                    }
                    let (mut r, mut s) = (vec![0.0f64; m * k], vec![0.0f64; m * k]);
                    for j in 0..m {
                        for kk in 0..k {
                            let (mut acc, mut abs) = (gw0[kk + j * k] as f64, 0.0);
                            for i in 0..n {
                                let d = if y[i + j * n] > 0.0 {
                                    dz[i + j * n] as f64
                                } else {
                                    0.0
                                };
                                let t = d * x[i + kk * n] as f64;
                                acc += t;
                                abs += t.abs();
                            }
                            r[j * k + kk] = acc;
                            s[j * k + kk] = abs;
                        }
                    }
                    assert_close(&gw, &r, &s, m, k, k);
                }
            }
        }
    }

    /// The realistic error: on K = 256 random products the typical relative error is ~ sqrt(K)·2^-8 of
    /// the terms' scale, far inside the worst-case bound the test above uses.
    #[test]
    fn typical_error_is_sqrt_k_bf16() {
        if !amx_available() {
            eprintln!("no AMX on this machine: skipping");
            return;
        }
        let (m, k, n) = (64, 256, 256);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let a = rand_vec(&mut rng, m * k);
        let b = rand_vec(&mut rng, k * n);
        let mut c = vec![0.0f32; m * n];
        let segs = [(View::col_major(&a, m, k, m), View::col_major(&b, k, n, k))];
        let out = Out {
            dst: &mut c,
            ldc: n,
            accumulate: false,
            bias: None,
            relu: false,
        };
        product_n(&segs, m, n, out, &mut Scratch::default());
        let mut err2 = 0.0f64;
        for i in 0..m {
            for j in 0..n {
                let r: f64 = (0..k)
                    .map(|kk| a[i + kk * m] as f64 * b[kk + j * k] as f64)
                    .sum();
                err2 += (c[i * n + j] as f64 - r).powi(2);
            }
        }
        let rms = (err2 / (m * n) as f64).sqrt();
        // Terms are products of two U(-1, 1): rms 1/3. Each rounding adds ~2^-9 rms relative error.
        let bound = (k as f64).sqrt() / 3.0 * 2.0f64.powi(-8);
        assert!(rms < bound, "rms error {rms} vs sqrt(K)·2^-8 scale {bound}");
    }
}
