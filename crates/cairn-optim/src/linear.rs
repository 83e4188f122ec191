//! Solvers of the reduced camera system `S δc = b`, with `S` given block-sparse (upper triangle) as laid
//! out by [`Structure`]. Each solver allocates its buffers once, in `new`.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, Mat, Par, Side};
use rayon::prelude::*;

use crate::OptimError;
use crate::options::LinearSolverType;
use crate::structure::Structure;
use crate::sync::SharedMut;

pub(crate) enum LinearSolver {
    Dense(DenseSolver),
    Sparse(Box<SparseSolver>),
    Iterative(PcgSolver),
}

impl LinearSolver {
    pub fn new(
        st: &Structure,
        kind: LinearSolverType,
        num_threads: usize,
        pcg_relative_tolerance: f64,
        pcg_max_iterations: usize,
    ) -> Result<Self, OptimError> {
        // faer's own parallelism pays only on large factorisations.
        let par = if st.nc >= 600 && num_threads > 1 {
            Par::rayon(num_threads)
        } else {
            Par::Seq
        };
        Ok(match kind.resolve(st.nc) {
            LinearSolverType::DenseSchur => LinearSolver::Dense(DenseSolver::new(st.nc, par)),
            LinearSolverType::SparseSchur => {
                LinearSolver::Sparse(Box::new(SparseSolver::new(st, par)?))
            }
            _ => LinearSolver::Iterative(PcgSolver::new(
                st,
                pcg_relative_tolerance,
                pcg_max_iterations,
            )),
        })
    }

    pub fn kind(&self) -> LinearSolverType {
        match self {
            LinearSolver::Dense(_) => LinearSolverType::DenseSchur,
            LinearSolver::Sparse(_) => LinearSolverType::SparseSchur,
            LinearSolver::Iterative(_) => LinearSolverType::IterativeSchur,
        }
    }

    /// Solves `S x = b`. Returns the number of iterations (0 for the direct solvers), or `None` when
    /// `S` is not numerically positive definite (the caller raises the damping).
    pub fn solve(&mut self, st: &Structure, s: &[f64], b: &[f64], x: &mut [f64]) -> Option<usize> {
        match self {
            LinearSolver::Dense(d) => d.solve(st, s, b, x).then_some(0),
            LinearSolver::Sparse(d) => d.solve(s, b, x).then_some(0),
            LinearSolver::Iterative(d) => d.solve(st, s, b, x),
        }
    }
}

pub(crate) struct DenseSolver {
    a: Mat<f64>,
    rhs: Mat<f64>,
    mem: MemBuffer,
    par: Par,
}

impl DenseSolver {
    fn new(n: usize, par: Par) -> Self {
        let req = StackReq::any_of(&[
            llt::factor::cholesky_in_place_scratch::<f64>(n, par, Default::default()),
            llt::solve::solve_in_place_scratch::<f64>(n, 1, par),
        ]);
        Self {
            a: Mat::zeros(n, n),
            rhs: Mat::zeros(n, 1),
            mem: MemBuffer::new(req),
            par,
        }
    }

    fn solve(&mut self, st: &Structure, s: &[f64], b: &[f64], x: &mut [f64]) -> bool {
        // The factorisation overwrote the lower triangle, fill-in included: start from zeros, as blocks
        // that S does not store are zero.
        for j in 0..self.a.ncols() {
            self.a.col_as_slice_mut(j)[j..].fill(0.0);
        }
        // Lower triangle, column-major: block (K, L) with K <= L holds S[K rows, L cols]; its transpose
        // is the lower block (L, K), whose column oK + i is row i of the stored block.
        for blk in 0..st.num_s_blocks() {
            let (k, l) = (st.s_row[blk] as usize, st.s_col[blk] as usize);
            let (dk, dl) = (st.block_dim[k], st.block_dim[l]);
            let (ok, ol) = (st.block_offset[k], st.block_offset[l]);
            let vals = &s[st.s_offset[blk]..st.s_offset[blk + 1]];
            for i in 0..dk {
                let col = self.a.col_as_slice_mut(ok + i);
                let row = &vals[i * dl..(i + 1) * dl];
                let j0 = if k == l { i } else { 0 };
                col[ol + j0..ol + dl].copy_from_slice(&row[j0..]);
            }
        }
        let stack = MemStack::new(&mut self.mem);
        if llt::factor::cholesky_in_place(
            self.a.as_mut(),
            Default::default(),
            self.par,
            stack,
            Default::default(),
        )
        .is_err()
        {
            return false;
        }
        self.rhs.col_as_slice_mut(0).copy_from_slice(b);
        let stack = MemStack::new(&mut self.mem);
        llt::solve::solve_in_place_with_conj(
            self.a.as_ref(),
            Conj::No,
            self.rhs.as_mut(),
            self.par,
            stack,
        );
        x.copy_from_slice(self.rhs.col_as_slice(0));
        x.iter().all(|v| v.is_finite())
    }
}

pub(crate) struct SparseSolver {
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: Vec<f64>,
    /// Position in `values` of each entry of the block-sparse `S`, or `usize::MAX` for the entries of
    /// diagonal blocks above the diagonal.
    map: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    rhs: Mat<f64>,
    mem: MemBuffer,
    par: Par,
}

impl SparseSolver {
    fn new(st: &Structure, par: Par) -> Result<Self, OptimError> {
        let n = st.nc;
        // Column pattern of the lower triangle: in the columns of block K, the rows of the diagonal
        // block from the diagonal down, then those of each block L > K that S couples to K.
        let mut col_ptr = vec![0usize; n + 1];
        let mut row_idx = Vec::new();
        let mut map = vec![usize::MAX; st.s_len];
        let mut blk = 0;
        for k in 0..st.num_blocks {
            let (ok, dk) = (st.block_offset[k], st.block_dim[k]);
            let first = blk;
            while blk < st.num_s_blocks() && st.s_row[blk] as usize == k {
                blk += 1;
            }
            for i in 0..dk {
                for b in first..blk {
                    let l = st.s_col[b] as usize;
                    let (ol, dl) = (st.block_offset[l], st.block_dim[l]);
                    let j0 = if l == k { i } else { 0 };
                    for j in j0..dl {
                        map[st.s_offset[b] + i * dl + j] = row_idx.len();
                        row_idx.push(ol + j);
                    }
                }
                col_ptr[ok + i + 1] = row_idx.len();
            }
        }
        let symbolic_a = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        let symbolic = factorize_symbolic_cholesky(
            symbolic_a,
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| OptimError::SparseSetup(format!("{e:?}")))?;
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(1, par),
        ]);
        let l_values = vec![0.0; symbolic.len_val()];
        let values = vec![0.0; row_idx.len()];
        Ok(Self {
            col_ptr,
            row_idx,
            values,
            map,
            symbolic,
            l_values,
            rhs: Mat::zeros(n, 1),
            mem: MemBuffer::new(req),
            par,
        })
    }

    fn solve(&mut self, s: &[f64], b: &[f64], x: &mut [f64]) -> bool {
        for (&m, &v) in self.map.iter().zip(s) {
            if m != usize::MAX {
                self.values[m] = v;
            }
        }
        let sym = SymbolicSparseColMatRef::new_checked(
            self.col_ptr.len() - 1,
            self.col_ptr.len() - 1,
            &self.col_ptr,
            None,
            &self.row_idx,
        );
        let a = SparseColMatRef::new(sym, &self.values);
        let stack = MemStack::new(&mut self.mem);
        let Ok(factor) = self.symbolic.factorize_numeric_llt(
            &mut self.l_values,
            a,
            Side::Lower,
            Default::default(),
            self.par,
            stack,
            Default::default(),
        ) else {
            return false;
        };
        self.rhs.col_as_slice_mut(0).copy_from_slice(b);
        let stack = MemStack::new(&mut self.mem);
        factor.solve_in_place_with_conj(Conj::No, self.rhs.as_mut(), self.par, stack);
        x.copy_from_slice(self.rhs.col_as_slice(0));
        x.iter().all(|v| v.is_finite())
    }
}

/// Conjugate gradients on `S`, preconditioned by the inverse of its block diagonal (Schur-Jacobi).
pub(crate) struct PcgSolver {
    tolerance: f64,
    max_iterations: usize,
    /// Inverse of each diagonal block, row-major, at `diag_offset[k]`.
    diag_inv: Vec<f64>,
    diag_offset: Vec<usize>,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
}

impl PcgSolver {
    fn new(st: &Structure, tolerance: f64, max_iterations: usize) -> Self {
        let mut diag_offset = vec![0usize; st.num_blocks + 1];
        for k in 0..st.num_blocks {
            diag_offset[k + 1] = diag_offset[k] + st.block_dim[k] * st.block_dim[k];
        }
        let n = st.nc;
        Self {
            tolerance,
            max_iterations,
            diag_inv: vec![0.0; diag_offset[st.num_blocks]],
            diag_offset,
            r: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            q: vec![0.0; n],
        }
    }

    fn solve(&mut self, st: &Structure, s: &[f64], b: &[f64], x: &mut [f64]) -> Option<usize> {
        // The preconditioner: invert each diagonal block (symmetric positive definite when S is).
        {
            let out = SharedMut::new(&mut self.diag_inv);
            let offsets = &self.diag_offset;
            let ok = (0..st.num_blocks).into_par_iter().all(|k| {
                let d = st.block_dim[k];
                let blk = st.s_diag[k] as usize;
                let src = &s[st.s_offset[blk]..st.s_offset[blk + 1]];
                // SAFETY: block k owns `diag_offset[k]..diag_offset[k + 1]`; the ranges are disjoint.
                let dst = unsafe { out.slice(offsets[k], d * d) };
                crate::dense::spd_inverse(src, d, dst)
            });
            if !ok {
                return None;
            }
        }
        x.fill(0.0);
        self.r.copy_from_slice(b);
        let b_norm = dot(b, b).sqrt();
        if b_norm == 0.0 {
            return Some(0);
        }
        self.precondition(st);
        self.p.copy_from_slice(&self.z);
        let mut rz = dot(&self.r, &self.z);
        for it in 1..=self.max_iterations {
            symmetric_product(st, s, &self.p, &mut self.q);
            let pq = dot(&self.p, &self.q);
            if !(pq > 0.0) {
                // S is not positive definite along p (or p vanished): stop with what we have.
                return if it == 1 { None } else { Some(it) };
            }
            let alpha = rz / pq;
            for i in 0..x.len() {
                x[i] += alpha * self.p[i];
                self.r[i] -= alpha * self.q[i];
            }
            if dot(&self.r, &self.r).sqrt() <= self.tolerance * b_norm {
                return x.iter().all(|v| v.is_finite()).then_some(it);
            }
            self.precondition(st);
            let rz_new = dot(&self.r, &self.z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..x.len() {
                self.p[i] = self.z[i] + beta * self.p[i];
            }
        }
        x.iter()
            .all(|v| v.is_finite())
            .then_some(self.max_iterations)
    }

    fn precondition(&mut self, st: &Structure) {
        for k in 0..st.num_blocks {
            let (o, d) = (st.block_offset[k], st.block_dim[k]);
            let inv = &self.diag_inv[self.diag_offset[k]..self.diag_offset[k + 1]];
            for i in 0..d {
                let row = &inv[i * d..(i + 1) * d];
                self.z[o + i] = dot(row, &self.r[o..o + d]);
            }
        }
    }
}

/// `q = S p` with `S` symmetric, stored as its upper blocks; parallel over block rows, each summed in a
/// fixed order.
pub(crate) fn symmetric_product(st: &Structure, s: &[f64], p: &[f64], q: &mut [f64]) {
    let out = SharedMut::new(q);
    (0..st.num_blocks).into_par_iter().for_each(|k| {
        let (ok, dk) = (st.block_offset[k], st.block_dim[k]);
        // SAFETY: block row k owns `ok..ok + dk` of q; block rows are disjoint.
        let qk = unsafe { out.slice(ok, dk) };
        qk.fill(0.0);
        for &(blk, transposed) in &st.row_adj[st.row_adj_start[k]..st.row_adj_start[k + 1]] {
            let blk = blk as usize;
            let vals = &s[st.s_offset[blk]..st.s_offset[blk + 1]];
            if transposed {
                // Stored block (L, K), dl × dk: q_K += S_LKᵀ p_L.
                let l = st.s_row[blk] as usize;
                let (ol, dl) = (st.block_offset[l], st.block_dim[l]);
                for j in 0..dl {
                    let pj = p[ol + j];
                    let row = &vals[j * dk..(j + 1) * dk];
                    for (qi, v) in qk.iter_mut().zip(row) {
                        *qi += v * pj;
                    }
                }
            } else {
                let l = st.s_col[blk] as usize;
                let (ol, dl) = (st.block_offset[l], st.block_dim[l]);
                let pl = &p[ol..ol + dl];
                for (i, qi) in qk.iter_mut().enumerate() {
                    *qi += dot(&vals[i * dl..(i + 1) * dl], pl);
                }
            }
        }
    });
}

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
