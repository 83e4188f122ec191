//! Brute-force descriptor matching as a matrix product, with COLMAP's rules: distance is the angle
//! between unit descriptors (`acos` of the dot product), Lowe's ratio test, a maximum distance, and a
//! mutual (cross) check.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::FeaturesError;
use crate::sift::DESCRIPTOR_LEN;

/// Rows of the first image matched per block: the block's dot products (`BLOCK x n2` floats) stay in cache
/// while the best two per row and per column are read out, and the full `n1 x n2` matrix is never stored.
const BLOCK: usize = 256;
/// uint8 descriptors are a unit vector times 512 (COLMAP's quantisation).
const SCALE: f32 = 1.0 / 512.0;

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

/// Descriptors as f32 unit vectors, row-major `n x 128`: the matrix-product form, converted once per image
/// rather than once per pair.
#[derive(Debug, Clone, Default)]
pub struct DescriptorMatrix {
    pub rows: usize,
    data: Vec<f32>,
}

impl DescriptorMatrix {
    pub fn from_u8(desc: &[u8]) -> Result<Self, FeaturesError> {
        if !desc.len().is_multiple_of(DESCRIPTOR_LEN) {
            return Err(FeaturesError::BadDescriptorLength { len: desc.len() });
        }
        Ok(Self {
            rows: desc.len() / DESCRIPTOR_LEN,
            data: desc.iter().map(|&v| v as f32 * SCALE).collect(),
        })
    }
}

/// Best and second-best similarity (dot product) and the index of the best.
#[derive(Debug, Clone, Copy)]
struct Top2 {
    best: f32,
    second: f32,
    idx: u32,
}

impl Top2 {
    const EMPTY: Top2 = Top2 {
        best: f32::NEG_INFINITY,
        second: f32::NEG_INFINITY,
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
    /// The best index when it passes the distance and ratio tests.
    fn accepted(&self, opts: &MatchOptions) -> Option<u32> {
        if self.idx == u32::MAX {
            return None;
        }
        let d1 = self.best.min(1.0).acos();
        let d2 = if self.second.is_finite() {
            self.second.min(1.0).acos()
        } else {
            std::f32::consts::PI
        };
        (d1 <= opts.max_distance && d1 < opts.max_ratio * d2).then_some(self.idx)
    }
}

/// Lanes of the row reduction: independent accumulators let the compiler use SIMD max/min (a single
/// running maximum is a serial dependency it may not reorder).
const LANES: usize = 16;

/// Best two values of a row and the best's index.
fn top2_of_line(line: &[f32]) -> Top2 {
    let mut b = [f32::NEG_INFINITY; LANES];
    let mut s = [f32::NEG_INFINITY; LANES];
    let chunks = line.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            s[l] = s[l].max(b[l].min(c[l]));
            b[l] = b[l].max(c[l]);
        }
    }
    for (l, &v) in tail.iter().enumerate() {
        s[l] = s[l].max(b[l].min(v));
        b[l] = b[l].max(v);
    }
    let (mut best, mut bl) = (f32::NEG_INFINITY, 0);
    for (l, &v) in b.iter().enumerate() {
        if v > best {
            best = v;
            bl = l;
        }
    }
    let mut second = s.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for (l, &v) in b.iter().enumerate() {
        if l != bl {
            second = second.max(v);
        }
    }
    let idx = line.iter().position(|&v| v == best).unwrap_or(0) as u32;
    Top2 { best, second, idx }
}

/// Best two values per column over a block's rows, as three arrays so the update is element-wise SIMD.
struct ColTop {
    best: Vec<f32>,
    second: Vec<f32>,
    idx: Vec<u32>,
}

impl ColTop {
    fn new(n: usize) -> Self {
        Self {
            best: vec![f32::NEG_INFINITY; n],
            second: vec![f32::NEG_INFINITY; n],
            idx: vec![u32::MAX; n],
        }
    }
    fn push_row(&mut self, line: &[f32], row: u32) {
        for (((&v, b), s), i) in line
            .iter()
            .zip(self.best.iter_mut())
            .zip(self.second.iter_mut())
            .zip(self.idx.iter_mut())
        {
            // Strictly greater: a tie keeps the earlier row, as a sequential scan would.
            let gt = v > *b;
            *s = s.max(b.min(v));
            *i = if gt { row } else { *i };
            *b = if gt { v } else { *b };
        }
    }
}

/// Matches of `a` to `b` as `(index in a, index in b)` pairs, in increasing order of the first index.
/// Runs the row blocks in parallel; the result does not depend on the number of threads.
pub fn match_descriptors(
    a: &DescriptorMatrix,
    b: &DescriptorMatrix,
    opts: &MatchOptions,
) -> Result<Vec<[u32; 2]>, FeaturesError> {
    opts.validate()?;
    let (n1, n2) = (a.rows, b.rows);
    if n1 == 0 || n2 == 0 {
        return Ok(Vec::new());
    }
    // `b` row-major n2 x 128 is `bᵀ` column-major 128 x n2: the right operand needs no copy.
    let rhs = MatRef::from_column_major_slice(&b.data, DESCRIPTOR_LEN, n2);
    let blocks: Vec<(Vec<Top2>, ColTop)> = (0..n1.div_ceil(BLOCK))
        .into_par_iter()
        .map(|blk| {
            let r0 = blk * BLOCK;
            let rows = BLOCK.min(n1 - r0);
            let lhs = MatRef::from_row_major_slice(
                &a.data[r0 * DESCRIPTOR_LEN..(r0 + rows) * DESCRIPTOR_LEN],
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
            let mut row_top = vec![Top2::EMPTY; rows];
            let mut col = ColTop::new(n2);
            for (r, line) in prod.chunks_exact(n2).enumerate() {
                row_top[r] = top2_of_line(line);
                col.push_row(line, (r0 + r) as u32);
            }
            (row_top, col)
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
    let mut out = Vec::new();
    for (i, t) in row_top.iter().enumerate() {
        let Some(j) = t.accepted(opts) else { continue };
        if opts.cross_check && col_top[j as usize].accepted(opts) != Some(i as u32) {
            continue;
        }
        out.push([i as u32, j]);
    }
    Ok(out)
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
}
