//! The fixed structure of a problem, built once per solve: which parameters are free, where they sit in
//! the reduced camera system, which observations touch which blocks, and the sparsity pattern of the
//! Schur complement with, for each of its blocks, the list of products that form it. Everything the
//! iterations need is laid out here as flat arrays, so that they allocate nothing.

use cairn_core::CameraModel;
use rayon::slice::ParallelSliceMut;

use crate::problem::BundleProblem;
use crate::residual::MAX_CAMERA_PARAMS;

/// "No block": the pose or intrinsics of an observation is constant.
pub(crate) const NONE: u32 = u32::MAX;

/// One product in the sum that forms a block of the reduced system: observation `a`'s camera-side
/// columns from `ca` against observation `b`'s from `cb`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct Term {
    pub a: u32,
    pub b: u32,
    pub ca: u8,
    pub cb: u8,
}

/// A `Y_a W_bᵀ` product of two observations of one point, and the block of `S` it adds to.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PointTerm {
    pub a: u32,
    pub b: u32,
    pub ca: u8,
    pub cb: u8,
    pub blk: u32,
}

/// The Schur products are summed per chunk of points into a private copy of `S` (points' observations
/// are contiguous, so the products read memory in order), then the copies are added in chunk order.
/// Their number is fixed by the problem, not the thread count, so the sums do not depend on threads.
pub(crate) const MAX_SCHUR_CHUNKS: usize = 8;
/// Cap on the memory of the copies of `S`, in f64 values.
const SCHUR_COPIES_MAX_VALUES: usize = 8 << 20;

pub(crate) struct Structure {
    // Camera-side blocks: the free poses (6 local coordinates each) and intrinsics (their free
    // parameters), in the order poses, then intrinsics.
    pub num_blocks: usize,
    pub block_dim: Vec<usize>,
    /// `num_blocks + 1` offsets into the reduced system.
    pub block_offset: Vec<usize>,
    /// Size of the reduced system.
    pub nc: usize,
    /// Where each pose's 6 coordinates and each camera's free parameters start in the reduced system
    /// (`usize::MAX` when constant). A camera used by one free pose alone shares that pose's block, after
    /// its 6 coordinates, so the observation touches one block instead of two.
    pub pose_col: Vec<usize>,
    pub pose_mask: Vec<[bool; 6]>,
    pub intr_col: Vec<usize>,
    pub intr_model: Vec<CameraModel>,
    /// Offsets of each camera's parameters in the flat parameter array.
    pub intr_offset: Vec<usize>,
    pub intr_free: Vec<[u8; MAX_CAMERA_PARAMS]>,
    pub intr_num_free: Vec<u8>,
    /// Stride of the camera-side Jacobian of one observation: the widest observation.
    pub wmax: usize,

    // Observations, sorted by point (stable), so that each point's are contiguous.
    pub num_obs: usize,
    pub obs_pose: Vec<u32>,
    pub obs_intr: Vec<u32>,
    pub obs_point: Vec<u32>,
    pub obs_pixel: Vec<[f64; 2]>,
    /// First local column of the intrinsics (6 when the pose is free, else 0).
    pub obs_icol: Vec<u8>,
    pub obs_width: Vec<u8>,

    // Points.
    pub num_points: usize,
    /// `num_points + 1` offsets into the observations.
    pub point_obs: Vec<usize>,
    pub point_free: Vec<bool>,
    pub num_free_points: usize,

    /// For each camera-side block, the observations that touch it and the local column where it starts.
    pub block_obs_start: Vec<usize>,
    pub block_obs: Vec<(u32, u8)>,

    // The reduced system, block-sparse, upper triangle (row block <= column block), row-major dense
    // blocks of `block_dim[row] × block_dim[col]` values at `s_offset[k]`.
    pub s_row: Vec<u32>,
    pub s_col: Vec<u32>,
    pub s_offset: Vec<usize>,
    pub s_len: usize,
    /// The diagonal block of each camera-side block.
    pub s_diag: Vec<u32>,
    /// `J_cᵀ J_c` products of one observation (a == b).
    pub h_start: Vec<usize>,
    pub h_terms: Vec<Term>,
    /// `Y_a W_bᵀ` products of two observations of the same (eliminated) point, in point order, cut
    /// into `chunk_terms.len() - 1` chunks.
    pub point_terms: Vec<PointTerm>,
    pub chunk_terms: Vec<usize>,
    /// For each block row, the blocks of the full symmetric matrix in it: (block, transposed).
    pub row_adj_start: Vec<usize>,
    pub row_adj: Vec<(u32, bool)>,
    /// [`BundleProblem::set_project_behind_camera`].
    pub behind_too: bool,
}

impl Structure {
    pub fn build(problem: &BundleProblem) -> Self {
        // Camera-side blocks. Only blocks that some observation touches enter the system: an unobserved
        // free pose has a zero row and would make the system singular.
        let np = problem.poses.len();
        let ni = problem.intrinsics.len();
        let mut pose_used = vec![false; np];
        let mut intr_used = vec![false; ni];
        // The one pose that uses each intrinsics (and the one intrinsics of each pose), or NONE when there
        // are several: a camera private to one image joins that image's pose block.
        let mut intr_pose = vec![NONE - 1; ni];
        let mut pose_intr = vec![NONE - 1; np];
        for obs in &problem.observations {
            let (p, c) = (obs.pose as usize, obs.intrinsics as usize);
            pose_used[p] = true;
            intr_used[c] = true;
            intr_pose[c] = match intr_pose[c] {
                x if x == NONE - 1 || x == obs.pose => obs.pose,
                _ => NONE,
            };
            pose_intr[p] = match pose_intr[p] {
                x if x == NONE - 1 || x == obs.intrinsics => obs.intrinsics,
                _ => NONE,
            };
        }
        let pose_mask: Vec<[bool; 6]> = problem.poses.iter().map(|p| p.constant).collect();
        let pose_free: Vec<bool> = (0..np)
            .map(|i| pose_used[i] && pose_mask[i].iter().any(|c| !c))
            .collect();
        let mut intr_model = Vec::new();
        let mut intr_offset = vec![0];
        let mut intr_free = Vec::new();
        let mut intr_num_free = Vec::new();
        for (i, cam) in problem.intrinsics.iter().enumerate() {
            let free = cam.free.free_idxs(cam.model);
            let mut arr = [0u8; MAX_CAMERA_PARAMS];
            for (dst, &src) in arr.iter_mut().zip(&free) {
                *dst = src as u8;
            }
            intr_model.push(cam.model);
            intr_offset.push(intr_offset[i] + cam.params.len());
            intr_free.push(arr);
            intr_num_free.push(free.len() as u8);
        }
        let intr_free_used = |c: usize| intr_used[c] && intr_num_free[c] > 0;
        let merged = |c: usize| -> bool {
            let p = intr_pose[c];
            intr_free_used(c)
                && p < NONE - 1
                && pose_free[p as usize]
                && pose_intr[p as usize] == c as u32
        };
        let mut block_dim = Vec::new();
        let mut pose_block = vec![NONE; np];
        let mut intr_block = vec![NONE; ni];
        let mut intr_in_block = vec![0usize; ni];
        for i in 0..np {
            if pose_free[i] {
                pose_block[i] = block_dim.len() as u32;
                let c = pose_intr[i];
                let extra = if c < NONE - 1 && merged(c as usize) {
                    intr_block[c as usize] = pose_block[i];
                    intr_in_block[c as usize] = 6;
                    intr_num_free[c as usize] as usize
                } else {
                    0
                };
                block_dim.push(6 + extra);
            }
        }
        for c in 0..ni {
            if intr_free_used(c) && !merged(c) {
                intr_block[c] = block_dim.len() as u32;
                block_dim.push(intr_num_free[c] as usize);
            }
        }
        let num_blocks = block_dim.len();
        let mut block_offset = vec![0usize; num_blocks + 1];
        for k in 0..num_blocks {
            block_offset[k + 1] = block_offset[k] + block_dim[k];
        }
        let nc = block_offset[num_blocks];
        let pose_col: Vec<usize> = pose_block
            .iter()
            .map(|&b| {
                if b == NONE {
                    usize::MAX
                } else {
                    block_offset[b as usize]
                }
            })
            .collect();
        let intr_col: Vec<usize> = (0..ni)
            .map(|c| {
                if intr_block[c] == NONE {
                    usize::MAX
                } else {
                    block_offset[intr_block[c] as usize] + intr_in_block[c]
                }
            })
            .collect();

        // Observations sorted by point.
        let num_points = problem.points.len();
        let mut order: Vec<u32> = (0..problem.observations.len() as u32).collect();
        order.sort_by_key(|&i| problem.observations[i as usize].point);
        let num_obs = order.len();
        let mut obs_pose = Vec::with_capacity(num_obs);
        let mut obs_intr = Vec::with_capacity(num_obs);
        let mut obs_point = Vec::with_capacity(num_obs);
        let mut obs_pixel = Vec::with_capacity(num_obs);
        // The (at most two) blocks of each observation: its pose's (or NONE) and, unless merged into
        // it, its camera's (or NONE).
        let mut obs_pblock = Vec::with_capacity(num_obs);
        let mut obs_iblock = Vec::with_capacity(num_obs);
        let mut obs_icol = Vec::with_capacity(num_obs);
        let mut obs_width = Vec::with_capacity(num_obs);
        let mut wmax = 0usize;
        for &i in &order {
            let obs = &problem.observations[i as usize];
            let pb = pose_block[obs.pose as usize];
            let mut ib = intr_block[obs.intrinsics as usize];
            let icol = if pb == NONE { 0 } else { 6 };
            let iw = if ib == NONE {
                0
            } else {
                intr_num_free[obs.intrinsics as usize] as usize
            };
            // A merged camera is one block with the pose: the observation touches only that block.
            if ib == pb {
                ib = NONE;
            }
            obs_pose.push(obs.pose);
            obs_intr.push(obs.intrinsics);
            obs_point.push(obs.point);
            obs_pixel.push(obs.pixel);
            obs_pblock.push(pb);
            obs_iblock.push(ib);
            obs_icol.push(icol as u8);
            obs_width.push((icol + iw) as u8);
            wmax = wmax.max(icol + iw);
        }
        let wmax = wmax.max(1);
        let mut point_obs = vec![0usize; num_points + 1];
        for &p in &obs_point {
            point_obs[p as usize + 1] += 1;
        }
        for p in 0..num_points {
            point_obs[p + 1] += point_obs[p];
        }
        let point_free: Vec<bool> = (0..num_points)
            .map(|p| !problem.points[p].constant && point_obs[p + 1] > point_obs[p])
            .collect();
        let num_free_points = point_free.iter().filter(|&&f| f).count();

        // The blocks an observation touches, with their local column.
        let blocks_of =
            |o: usize| -> [(u32, u8); 2] { [(obs_pblock[o], 0u8), (obs_iblock[o], obs_icol[o])] };

        // Block → observations.
        let mut block_count = vec![0usize; num_blocks + 1];
        for o in 0..num_obs {
            for (b, _) in blocks_of(o) {
                if b != NONE {
                    block_count[b as usize + 1] += 1;
                }
            }
        }
        for k in 0..num_blocks {
            block_count[k + 1] += block_count[k];
        }
        let block_obs_start = block_count.clone();
        let mut fill = block_count;
        let mut block_obs = vec![(0u32, 0u8); block_obs_start[num_blocks]];
        for o in 0..num_obs {
            for (b, col) in blocks_of(o) {
                if b != NONE {
                    block_obs[fill[b as usize]] = (o as u32, col);
                    fill[b as usize] += 1;
                }
            }
        }

        // Terms of the reduced system, keyed by block pair (row <= col).
        let mut h_list: Vec<(u32, u32, Term)> = Vec::new();
        let mut y_list: Vec<(u32, u32, Term)> = Vec::new();
        let mut term_point: Vec<u32> = Vec::new();
        for o in 0..num_obs {
            for (k, ck) in blocks_of(o) {
                for (l, cl) in blocks_of(o) {
                    if k != NONE && l != NONE && k <= l {
                        let t = Term {
                            a: o as u32,
                            b: o as u32,
                            ca: ck,
                            cb: cl,
                        };
                        h_list.push((k, l, t));
                    }
                }
            }
        }
        for p in 0..num_points {
            if !point_free[p] {
                continue;
            }
            for a in point_obs[p]..point_obs[p + 1] {
                for b in point_obs[p]..point_obs[p + 1] {
                    for (k, ck) in blocks_of(a) {
                        for (l, cl) in blocks_of(b) {
                            if k != NONE && l != NONE && k <= l {
                                let t = Term {
                                    a: a as u32,
                                    b: b as u32,
                                    ca: ck,
                                    cb: cl,
                                };
                                y_list.push((k, l, t));
                                term_point.push(p as u32);
                            }
                        }
                    }
                }
            }
        }
        // A fixed summation order: by block pair, then by observation pair.
        h_list.par_sort_unstable();
        let y_list_by_point = y_list.clone();
        y_list.par_sort_unstable();
        // Every diagonal block exists (it carries the damping), then the pairs the terms name.
        let mut pairs: Vec<(u32, u32)> = (0..num_blocks as u32).map(|k| (k, k)).collect();
        pairs.extend(h_list.iter().map(|&(k, l, _)| (k, l)));
        pairs.extend(y_list.iter().map(|&(k, l, _)| (k, l)));
        pairs.par_sort_unstable();
        pairs.dedup();
        let index = |kl: (u32, u32)| pairs.binary_search(&kl).unwrap_or(0) as u32;
        let num_s = pairs.len();
        let mut s_offset = vec![0usize; num_s + 1];
        for (i, &(k, l)) in pairs.iter().enumerate() {
            s_offset[i + 1] = s_offset[i] + block_dim[k as usize] * block_dim[l as usize];
        }
        let group = |list: &[(u32, u32, Term)]| -> (Vec<usize>, Vec<Term>) {
            let mut start = vec![0usize; num_s + 1];
            let mut i = 0;
            while i < list.len() {
                let kl = (list[i].0, list[i].1);
                let mut j = i;
                while j < list.len() && (list[j].0, list[j].1) == kl {
                    j += 1;
                }
                start[index(kl) as usize + 1] = j - i;
                i = j;
            }
            for i in 0..num_s {
                start[i + 1] += start[i];
            }
            (start, list.iter().map(|&(_, _, t)| t).collect())
        };
        let (h_start, h_terms) = group(&h_list);
        // The point-ordered products, and their chunks (cut at point boundaries, about equal in size).
        let point_terms: Vec<PointTerm> = y_list_by_point
            .iter()
            .map(|&(k, l, t)| PointTerm {
                a: t.a,
                b: t.b,
                ca: t.ca,
                cb: t.cb,
                blk: index((k, l)),
            })
            .collect();
        let num_chunks = (SCHUR_COPIES_MAX_VALUES / s_offset[num_s].max(1))
            .clamp(1, MAX_SCHUR_CHUNKS)
            .min(point_terms.len().max(1));
        let mut chunk_terms = vec![0usize];
        let target = point_terms.len().div_ceil(num_chunks);
        let mut i = 0;
        while i < point_terms.len() {
            // Advance by about `target` terms, then to the end of that point's terms.
            let mut j = (i + target).min(point_terms.len());
            while j < point_terms.len() && term_point[j] == term_point[j - 1] {
                j += 1;
            }
            chunk_terms.push(j);
            i = j;
        }
        if chunk_terms.len() == 1 {
            chunk_terms.push(0);
        }
        let s_diag = (0..num_blocks as u32).map(|k| index((k, k))).collect();

        // Row adjacency of the symmetric matrix for products.
        let mut row_lists: Vec<Vec<(u32, bool)>> = vec![Vec::new(); num_blocks];
        for (i, &(k, l)) in pairs.iter().enumerate() {
            row_lists[k as usize].push((i as u32, false));
            if k != l {
                row_lists[l as usize].push((i as u32, true));
            }
        }
        let mut row_adj_start = vec![0usize; num_blocks + 1];
        let mut row_adj = Vec::new();
        for (k, list) in row_lists.into_iter().enumerate() {
            row_adj.extend(list);
            row_adj_start[k + 1] = row_adj.len();
        }

        Structure {
            num_blocks,
            block_dim,
            block_offset,
            nc,
            pose_col,
            pose_mask,
            intr_col,
            intr_model,
            intr_offset,
            intr_free,
            intr_num_free,
            wmax,
            num_obs,
            obs_pose,
            obs_intr,
            obs_point,
            obs_pixel,
            obs_icol,
            obs_width,
            num_points,
            point_obs,
            point_free,
            num_free_points,
            block_obs_start,
            block_obs,
            s_row: pairs.iter().map(|&(k, _)| k).collect(),
            s_col: pairs.iter().map(|&(_, l)| l).collect(),
            s_len: s_offset[num_s],
            s_offset,
            s_diag,
            h_start,
            h_terms,
            point_terms,
            chunk_terms,
            row_adj_start,
            row_adj,
            behind_too: problem.project_behind_camera,
        }
    }

    pub fn num_s_blocks(&self) -> usize {
        self.s_row.len()
    }
}
