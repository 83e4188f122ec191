//! One level of the solver's grid: the nodes of a regular grid with `2^depth` cells per axis over the
//! unit cube, either all of them (the coarse base level) or a band around the samples' cells. Nodes are
//! stored as x-runs per (z, y) row, rows sorted, so a band costs memory in proportion to its size and a
//! row's nodes are contiguous.

use rayon::prelude::*;

/// No such node.
pub(crate) const NONE: u32 = u32::MAX;

/// Seeds of a band: x-intervals `(row_key, x0, x1)` and the nodes to add below and above them.
pub(crate) type BandSeeds = (Vec<(u64, u32, u32)>, u32, u32);

/// Nodes `x0..x1` of a row are the nodes `base..base + (x1 - x0)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Run {
    pub x0: u32,
    pub x1: u32,
    pub base: u32,
}

pub(crate) struct Level {
    pub depth: u32,
    /// Cells per axis; node coordinates run over `0..=res`.
    pub res: u32,
    /// `(z << 32) | y` per row, sorted.
    pub row_keys: Vec<u64>,
    /// Row `r`'s runs are `runs[row_runs[r]..row_runs[r + 1]]`.
    pub row_runs: Vec<u32>,
    pub runs: Vec<Run>,
    pub num_nodes: usize,
    /// Per node, its neighbours along -x, +x, -y, +y, -z, +z (or `NONE`).
    pub neighbors: Vec<[u32; 6]>,
    /// A node on the band's border (a neighbour inside the domain is missing): its value is given
    /// (Dirichlet, from the coarser level), not solved for.
    pub fixed: Vec<bool>,
}

#[inline]
pub(crate) fn row_key(y: u32, z: u32) -> u64 {
    ((z as u64) << 32) | y as u64
}

/// Sorts (row, x0, x1) intervals and merges those of a row that overlap or touch.
fn merge_intervals(mut v: Vec<(u64, u32, u32)>) -> Vec<(u64, u32, u32)> {
    v.par_sort_unstable();
    let mut out: Vec<(u64, u32, u32)> = Vec::with_capacity(v.len() / 2 + 1);
    for (k, a, b) in v {
        if let Some(last) = out.last_mut()
            && last.0 == k
            && a <= last.2
        {
            last.2 = last.2.max(b);
            continue;
        }
        out.push((k, a, b));
    }
    out
}

/// Walks the runs of one row for increasing x.
pub(crate) struct RowCursor<'a> {
    runs: &'a [Run],
    i: usize,
}

impl<'a> RowCursor<'a> {
    pub fn new(runs: &'a [Run]) -> Self {
        Self { runs, i: 0 }
    }

    /// The node at `x`; calls must not decrease `x`.
    #[inline]
    pub fn get(&mut self, x: u32) -> u32 {
        while self.i < self.runs.len() && self.runs[self.i].x1 <= x {
            self.i += 1;
        }
        match self.runs.get(self.i) {
            Some(r) if r.x0 <= x => r.base + (x - r.x0),
            _ => NONE,
        }
    }
}

impl Level {
    /// Every node of the grid.
    pub fn dense(depth: u32) -> Self {
        let res = 1u32 << depth;
        let mut intervals = Vec::with_capacity(((res + 1) * (res + 1)) as usize);
        for z in 0..=res {
            for y in 0..=res {
                intervals.push((row_key(y, z), 0, res + 1));
            }
        }
        Self::from_intervals(depth, intervals)
    }

    /// The nodes within `lo` below and `hi` above (per axis, in nodes) of the given cells
    /// (`(row_key, x)` per cell, any order, duplicates allowed).
    pub fn band(depth: u32, cells: Vec<(u64, u32)>, lo: u32, hi: u32) -> Self {
        let intervals = cells.into_iter().map(|(k, x)| (k, x, x + 1)).collect();
        Self::band_groups(depth, vec![(intervals, lo, hi)])
    }

    /// The union of bands: per group, the nodes within `lo` below and `hi` above of its x-intervals
    /// (`(row_key, x0, x1)`, x1 exclusive).
    pub fn band_groups(depth: u32, groups: Vec<BandSeeds>) -> Self {
        let res = 1u32 << depth;
        let mut all: Vec<(u64, u32, u32)> = Vec::new();
        for (seeds, lo, hi) in groups {
            if seeds.is_empty() {
                continue;
            }
            let x_dilated: Vec<(u64, u32, u32)> = seeds
                .into_par_iter()
                .map(|(k, a, b)| (k, a.saturating_sub(lo), (b + hi).min(res + 1)))
                .collect();
            let mut intervals = merge_intervals(x_dilated);
            for shift in [0u32, 32] {
                let spread: Vec<(u64, u32, u32)> = intervals
                    .par_iter()
                    .flat_map_iter(|&(k, a, b)| {
                        let c = ((k >> shift) & 0xffff_ffff) as u32;
                        let other = k & !(0xffff_ffffu64 << shift);
                        let from = c.saturating_sub(lo);
                        let to = (c + hi).min(res);
                        (from..=to).map(move |v| (other | ((v as u64) << shift), a, b))
                    })
                    .collect();
                intervals = merge_intervals(spread);
            }
            all.extend(intervals);
        }
        Self::from_intervals(depth, merge_intervals(all))
    }

    /// Seeds (x-intervals of nodes at `depth - 1`) whose band holds every coarse node that this
    /// level's nodes interpolate from.
    pub fn coarse_cover(&self) -> Vec<(u64, u32, u32)> {
        let mut out = Vec::with_capacity(self.runs.len() * 4);
        for r in 0..self.num_rows() {
            let key = self.row_keys[r];
            let (y, z) = ((key & 0xffff_ffff) as u32, (key >> 32) as u32);
            for run in self.row_runs(r) {
                let (a, b) = (run.x0 / 2, (run.x1 - 1).div_ceil(2) + 1);
                for cz in [z / 2, z.div_ceil(2)] {
                    for cy in [y / 2, y.div_ceil(2)] {
                        out.push((row_key(cy, cz), a, b));
                    }
                }
            }
        }
        out
    }

    fn from_intervals(depth: u32, intervals: Vec<(u64, u32, u32)>) -> Self {
        let res = 1u32 << depth;
        let mut row_keys = Vec::new();
        let mut row_runs = Vec::new();
        let mut runs = Vec::with_capacity(intervals.len());
        let mut base = 0u32;
        for (k, a, b) in intervals {
            if row_keys.last() != Some(&k) {
                row_keys.push(k);
                row_runs.push(runs.len() as u32);
            }
            runs.push(Run { x0: a, x1: b, base });
            base += b - a;
        }
        row_runs.push(runs.len() as u32);
        let mut level = Level {
            depth,
            res,
            row_keys,
            row_runs,
            runs,
            num_nodes: base as usize,
            neighbors: Vec::new(),
            fixed: Vec::new(),
        };
        level.link();
        level
    }

    pub fn num_rows(&self) -> usize {
        self.row_keys.len()
    }

    pub fn row_runs(&self, r: usize) -> &[Run] {
        &self.runs[self.row_runs[r] as usize..self.row_runs[r + 1] as usize]
    }

    /// The node range of row `r`.
    pub fn row_nodes(&self, r: usize) -> std::ops::Range<usize> {
        let runs = self.row_runs(r);
        match (runs.first(), runs.last()) {
            (Some(a), Some(b)) => a.base as usize..(b.base + b.x1 - b.x0) as usize,
            _ => 0..0,
        }
    }

    pub fn find_row(&self, y: u32, z: u32) -> Option<usize> {
        self.row_keys.binary_search(&row_key(y, z)).ok()
    }

    /// The node at `(x, y, z)`, or `NONE`.
    pub fn find(&self, x: u32, y: u32, z: u32) -> u32 {
        let Some(r) = self.find_row(y, z) else {
            return NONE;
        };
        let runs = self.row_runs(r);
        let i = runs.partition_point(|run| run.x1 <= x);
        match runs.get(i) {
            Some(run) if run.x0 <= x => run.base + (x - run.x0),
            _ => NONE,
        }
    }

    /// Splits per-node data (with `stride` values per node) into one slice per row.
    pub fn split_rows<'a, T>(&self, data: &'a mut [T], stride: usize) -> Vec<&'a mut [T]> {
        let mut out = Vec::with_capacity(self.num_rows());
        let mut rest = data;
        for r in 0..self.num_rows() {
            let len = self.row_nodes(r).len() * stride;
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(len);
            out.push(head);
            rest = tail;
        }
        out
    }

    /// Fills `neighbors` and `fixed`.
    fn link(&mut self) {
        let mut neighbors = vec![[NONE; 6]; self.num_nodes];
        let mut fixed = vec![false; self.num_nodes];
        let res = self.res;
        {
            let nb_rows = self.split_rows(&mut neighbors, 1);
            let fixed_rows = self.split_rows(&mut fixed, 1);
            let this = &*self;
            nb_rows
                .into_par_iter()
                .zip(fixed_rows)
                .enumerate()
                .for_each(|(r, (nb, fx))| {
                    let key = this.row_keys[r];
                    let (y, z) = ((key & 0xffff_ffff) as u32, (key >> 32) as u32);
                    let other = |dy: i64, dz: i64| -> &[Run] {
                        let (yy, zz) = (y as i64 + dy, z as i64 + dz);
                        if yy < 0 || zz < 0 || yy > res as i64 || zz > res as i64 {
                            return &[];
                        }
                        match this.find_row(yy as u32, zz as u32) {
                            Some(o) => this.row_runs(o),
                            None => &[],
                        }
                    };
                    let mut cursors = [
                        RowCursor::new(other(-1, 0)),
                        RowCursor::new(other(1, 0)),
                        RowCursor::new(other(0, -1)),
                        RowCursor::new(other(0, 1)),
                    ];
                    let first = this.row_nodes(r).start as u32;
                    for run in this.row_runs(r) {
                        for x in run.x0..run.x1 {
                            let n = run.base + (x - run.x0);
                            let slot = &mut nb[(n - first) as usize];
                            slot[0] = if x > run.x0 { n - 1 } else { NONE };
                            slot[1] = if x + 1 < run.x1 { n + 1 } else { NONE };
                            for (k, c) in cursors.iter_mut().enumerate() {
                                slot[2 + k] = c.get(x);
                            }
                            let coord = [x, y, z];
                            let missing_inside = (0..6).any(|k| {
                                let c = coord[k / 2];
                                let in_domain = if k % 2 == 0 { c > 0 } else { c < res };
                                slot[k] == NONE && in_domain
                            });
                            fx[(n - first) as usize] = missing_inside;
                        }
                    }
                });
        }
        self.neighbors = neighbors;
        self.fixed = fixed;
    }

    /// The 8 corner nodes of cell `(x, y, z)` (corner bits x = 0, y = 1, z = 2), `NONE` where missing.
    #[inline]
    pub fn cell_corners_from(&self, n000: u32) -> [u32; 8] {
        let mut c = [NONE; 8];
        if n000 == NONE {
            return c;
        }
        let nb = &self.neighbors;
        c[0] = n000;
        c[1] = nb[n000 as usize][1];
        c[2] = nb[n000 as usize][3];
        c[4] = nb[n000 as usize][5];
        if c[2] != NONE {
            c[3] = nb[c[2] as usize][1];
            c[6] = nb[c[2] as usize][5];
        }
        if c[4] != NONE {
            c[5] = nb[c[4] as usize][1];
        }
        if c[6] != NONE {
            c[7] = nb[c[6] as usize][1];
        }
        c
    }

    /// Values at this level's nodes interpolated from a coarser level's (`depth - 1`), `channels` per
    /// node. A coarse node that is missing is left out of the interpolation.
    pub fn prolong_from(&self, coarse: &Level, values: &[f32], channels: usize) -> Vec<f32> {
        debug_assert_eq!(coarse.depth + 1, self.depth);
        let mut out = vec![0.0f32; self.num_nodes * channels];
        let rows = self.split_rows(&mut out, channels);
        rows.into_par_iter().enumerate().for_each(|(r, dst)| {
            let key = self.row_keys[r];
            let (y, z) = ((key & 0xffff_ffff) as u32, (key >> 32) as u32);
            let taps = |c: u32| -> ([u32; 2], [f32; 2], usize) {
                if c.is_multiple_of(2) {
                    ([c / 2, 0], [1.0, 0.0], 1)
                } else {
                    ([c / 2, c / 2 + 1], [0.5, 0.5], 2)
                }
            };
            let (ys, wy, ny) = taps(y);
            let (zs, wz, nz) = taps(z);
            let mut cursors: Vec<(RowCursor, f32)> = Vec::with_capacity(4);
            for iz in 0..nz {
                for iy in 0..ny {
                    if let Some(cr) = coarse.find_row(ys[iy], zs[iz]) {
                        cursors.push((RowCursor::new(coarse.row_runs(cr)), wy[iy] * wz[iz]));
                    }
                }
            }
            let first = self.row_nodes(r).start;
            let mut acc = [0.0f32; 8];
            for run in self.row_runs(r) {
                for x in run.x0..run.x1 {
                    let n = (run.base + (x - run.x0)) as usize - first;
                    let (xs, wx, nx) = taps(x);
                    acc[..channels].fill(0.0);
                    let mut wsum = 0.0f32;
                    for (cursor, w) in cursors.iter_mut() {
                        for ix in 0..nx {
                            let cn = cursor.get(xs[ix]);
                            if cn == NONE {
                                continue;
                            }
                            let w = *w * wx[ix];
                            wsum += w;
                            let src = &values[cn as usize * channels..(cn as usize + 1) * channels];
                            for (a, &v) in acc.iter_mut().zip(src) {
                                *a += w * v;
                            }
                        }
                    }
                    if wsum > 0.0 {
                        for (d, a) in dst[n * channels..(n + 1) * channels].iter_mut().zip(&acc) {
                            *d = a / wsum;
                        }
                    }
                }
            }
        });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_links_neighbours_and_marks_its_border() {
        let level = Level::band(4, vec![(row_key(5, 5), 5)], 2, 3);
        // x, y, z in 3..=8: 6 nodes per axis.
        assert_eq!(level.num_nodes, 216);
        let n = level.find(6, 6, 6);
        assert_ne!(n, NONE);
        assert_eq!(level.neighbors[n as usize][3], level.find(6, 7, 6));
        assert_eq!(level.neighbors[n as usize][4], level.find(6, 6, 5));
        assert!(!level.fixed[n as usize]);
        assert!(level.fixed[level.find(3, 6, 6) as usize]);
        assert_eq!(level.find(2, 6, 6), NONE);
        let fine = Level::band(5, vec![(row_key(11, 11), 11)], 3, 4);
        // A linear function of position is reproduced exactly.
        let mut vals = vec![0.0f32; level.num_nodes];
        for z in 3..=8u32 {
            for y in 3..=8u32 {
                for x in 3..=8u32 {
                    vals[level.find(x, y, z) as usize] = (x + 2 * y + 3 * z) as f32;
                }
            }
        }
        let p = fine.prolong_from(&level, &vals, 1);
        let m = fine.find(13, 12, 11);
        assert!((p[m as usize] - (6.5 + 12.0 + 16.5)).abs() < 1e-5);
    }
}
