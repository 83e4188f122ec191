//! Levenberg-Marquardt with a Ceres-style trust region, the points eliminated by the Schur complement.
//!
//! Each iteration solves `(JᵀJ + λ D) δ = −Jᵀr` with `D = diag(JᵀJ)` clamped to `[1e-6, 1e32]` and
//! `λ = 1 / radius`. A step is taken when the cost falls by at least `min_relative_decrease` of what the
//! linear model predicted (`ρ`); then the radius grows by `1 / max(1/3, 1 − (2ρ − 1)³)`, otherwise it
//! shrinks by a factor that doubles with each failure in a row (Nielsen's rule, as in Ceres).
//!
//! The normal equations are never formed whole. With `W_o = J_cᵀ J_p` for each observation `o` and
//! `H_p = Σ J_pᵀ J_p + λ D_p` for each point, the reduced camera system is
//! `S = H_cc + λ D_c − Σ_p Σ_{a, b ∈ p} Y_a W_bᵀ` with `Y_a = W_a H_p⁻¹`, its right-hand side
//! `−g_c + Σ_o Y_o g_p`, and after solving it each point's step is `δp = −H_p⁻¹ g_p − Σ_{o ∈ p} Y_oᵀ δc_o`.
//!
//! Parallel loops run over observations in fixed-size chunks, over points and over blocks of `S`; every
//! sum is taken in a fixed order, so the result does not depend on the number of threads.

use std::time::Instant;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use cairn_core::rotation::{angle_axis_from_quat, quat_from_angle_axis};

use crate::OptimError;
use crate::dense::spd_inverse3;
use crate::linear::LinearSolver;
use crate::loss::Loss;
use crate::options::SolverOptions;
use crate::problem::BundleProblem;
use crate::residual::{MAX_CAMERA_PARAMS, fill_pose_point, project, project_with_jacobians};
use crate::structure::{PointTerm, Structure};
use crate::summary::{IterationSummary, PhaseTimes, Summary, Termination};
use crate::sync::SharedMut;

/// Observations per parallel chunk: the unit of work and of the fixed summation order.
const CHUNK: usize = 256;
/// Ceres's clamp of the damping diagonal.
const MIN_DIAGONAL: f64 = 1e-6;
const MAX_DIAGONAL: f64 = 1e32;

/// The parameters in the solver's layout.
#[derive(Clone)]
struct State {
    rotation: Vec<UnitQuaternion<f64>>,
    rotation_matrix: Vec<Matrix3<f64>>,
    translation: Vec<Vector3<f64>>,
    intrinsics: Vec<f64>,
    points: Vec<Vector3<f64>>,
}

impl State {
    fn from_problem(problem: &BundleProblem) -> Self {
        let rotation: Vec<_> = problem
            .poses
            .iter()
            .map(|p| p.cam_from_world.rotation)
            .collect();
        Self {
            rotation_matrix: rotation
                .iter()
                .map(|q| q.to_rotation_matrix().into_inner())
                .collect(),
            rotation,
            translation: problem
                .poses
                .iter()
                .map(|p| p.cam_from_world.translation)
                .collect(),
            intrinsics: problem
                .intrinsics
                .iter()
                .flat_map(|c| c.params.iter().copied())
                .collect(),
            points: problem.points.iter().map(|p| p.xyz).collect(),
        }
    }

    fn write_back(&self, problem: &mut BundleProblem) {
        for (i, pose) in problem.poses.iter_mut().enumerate() {
            pose.cam_from_world.rotation = self.rotation[i];
            pose.cam_from_world.translation = self.translation[i];
        }
        let mut off = 0;
        for cam in problem.intrinsics.iter_mut() {
            let n = cam.params.len();
            cam.params.copy_from_slice(&self.intrinsics[off..off + n]);
            off += n;
        }
        for (i, p) in problem.points.iter_mut().enumerate() {
            p.xyz = self.points[i];
        }
    }

    /// The norm of the free parameters (rotations as angle-axis vectors), for the parameter tolerance.
    fn free_norm(&self, st: &Structure) -> f64 {
        let mut sq = 0.0;
        for (i, &col) in st.pose_col.iter().enumerate() {
            if col != usize::MAX {
                sq += angle_axis_from_quat(&self.rotation[i]).norm_squared()
                    + self.translation[i].norm_squared();
            }
        }
        for (i, &col) in st.intr_col.iter().enumerate() {
            if col != usize::MAX {
                let off = st.intr_offset[i];
                for &j in &st.intr_free[i][..st.intr_num_free[i] as usize] {
                    sq += self.intrinsics[off + j as usize].powi(2);
                }
            }
        }
        for (p, &free) in st.point_free.iter().enumerate() {
            if free {
                sq += self.points[p].norm_squared();
            }
        }
        sq.sqrt()
    }
}

/// Buffers of one solve, allocated once.
struct Work {
    /// Residuals (scaled by the robust loss), per observation.
    r: Vec<[f64; 2]>,
    /// Camera-side Jacobian, per observation 2 rows of `wmax`.
    jc: Vec<f64>,
    /// Point Jacobian, per observation 2×3 row-major.
    jp: Vec<[f64; 6]>,
    /// `W = J_cᵀ J_p`, per observation stored transposed: 3 rows of `wmax`.
    w: Vec<f64>,
    /// `Y = W H_p⁻¹`, per observation `wmax × 3`.
    y: Vec<f64>,
    /// Per chunk of observations: cost and number without a projection.
    chunk_cost: Vec<(f64, usize)>,
    chunk_sum: Vec<f64>,
    /// Per point: `Σ J_pᵀ J_p` (upper triangle), `Σ J_pᵀ r`, the damped inverse, and `H_p⁻¹ g_p`.
    hpp: Vec<[f64; 6]>,
    gp: Vec<[f64; 3]>,
    hpp_inv: Vec<[f64; 9]>,
    hinv_g: Vec<[f64; 3]>,
    /// Camera side: gradient, undamped `H_cc` blocks, its diagonal, the reduced system and its rhs.
    gc: Vec<f64>,
    hcc: Vec<f64>,
    cdiag: Vec<f64>,
    s: Vec<f64>,
    /// Per chunk of points, its share of the Schur products (see `Structure::chunk_terms`).
    s_chunks: Vec<f64>,
    rhs: Vec<f64>,
    dc: Vec<f64>,
    dp: Vec<[f64; 3]>,
}

impl Work {
    fn new(st: &Structure) -> Self {
        let n = st.num_obs;
        let chunks = n.div_ceil(CHUNK).max(1);
        Self {
            r: vec![[0.0; 2]; n],
            jc: vec![0.0; n * 2 * st.wmax],
            jp: vec![[0.0; 6]; n],
            w: vec![0.0; n * 3 * st.wmax],
            y: vec![0.0; n * 3 * st.wmax],
            chunk_cost: vec![(0.0, 0); chunks],
            chunk_sum: vec![0.0; chunks],
            hpp: vec![[0.0; 6]; st.num_points],
            gp: vec![[0.0; 3]; st.num_points],
            hpp_inv: vec![[0.0; 9]; st.num_points],
            hinv_g: vec![[0.0; 3]; st.num_points],
            gc: vec![0.0; st.nc],
            hcc: vec![0.0; st.s_len],
            cdiag: vec![0.0; st.nc],
            s: vec![0.0; st.s_len],
            s_chunks: vec![0.0; st.s_len.max(1) * (st.chunk_terms.len() - 1)],
            rhs: vec![0.0; st.nc],
            dc: vec![0.0; st.nc],
            dp: vec![[0.0; 3]; st.num_points],
        }
    }
}

/// Refines `problem` in place and reports what happened. `on_iteration` sees each iteration as it ends
/// (for progress output).
///
/// Errors only on invalid options or a thread pool that cannot start; a problem that cannot be solved
/// (nothing free, a non-finite cost) gives a [`Summary`] that says so, with the parameters untouched.
pub fn solve(
    problem: &mut BundleProblem,
    options: &SolverOptions,
    mut on_iteration: impl FnMut(&IterationSummary) + Send,
) -> Result<Summary, OptimError> {
    options.validate()?;
    // The caller's pool is used as it is (the mapper runs hundreds of local solves: a pool per solve
    // would cost its start-up each time and ignore the caller's thread cap); only an explicit count
    // different from the current pool's builds one.
    if options.num_threads == 0 || options.num_threads == rayon::current_num_threads() {
        return solve_in_pool(problem, options, &mut on_iteration);
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.num_threads)
        .build()
        .map_err(|e| OptimError::ThreadPool(e.to_string()))?;
    pool.install(|| solve_in_pool(problem, options, &mut on_iteration))
}

fn solve_in_pool(
    problem: &mut BundleProblem,
    options: &SolverOptions,
    on_iteration: &mut (dyn FnMut(&IterationSummary) + Send),
) -> Result<Summary, OptimError> {
    let start = Instant::now();
    let mut times = PhaseTimes::default();
    let st = Structure::build(problem);
    let num_threads = rayon::current_num_threads();
    let loss = options.loss;
    let kind = options.linear_solver.resolve(st.nc);
    let mut summary = Summary {
        initial_cost: 0.0,
        final_cost: 0.0,
        iterations: Vec::new(),
        num_successful_steps: 0,
        num_unsuccessful_steps: 0,
        termination: Termination::NothingToOptimize,
        message: String::new(),
        usable: false,
        linear_solver: kind,
        num_residual_blocks: st.num_obs,
        num_invalid_observations: 0,
        num_camera_parameters: st.nc,
        num_point_parameters: 3 * st.num_free_points,
        num_threads,
        times,
    };
    let finish =
        |mut summary: Summary, termination: Termination, message: String, times: PhaseTimes| {
            summary.termination = termination;
            summary.usable = termination.is_usable() && summary.final_cost.is_finite();
            summary.message = message;
            summary.times = times;
            summary.times.total_s = start.elapsed().as_secs_f64();
            Ok(summary)
        };

    if st.num_obs == 0 || (st.nc == 0 && st.num_free_points == 0) {
        let (cost, invalid) = problem.cost(&loss);
        summary.initial_cost = cost;
        summary.final_cost = cost;
        summary.num_invalid_observations = invalid;
        let why = if st.num_obs == 0 {
            "nothing to optimise: the problem has no residual blocks".to_owned()
        } else {
            "nothing to optimise: every parameter block is constant".to_owned()
        };
        return finish(summary, Termination::NothingToOptimize, why, times);
    }

    let mut solver = LinearSolver::new(
        &st,
        kind,
        num_threads,
        options.pcg_relative_tolerance,
        options.pcg_max_iterations,
    )?;
    summary.linear_solver = solver.kind();
    let mut x = State::from_problem(problem);
    let mut candidate = x.clone();
    let mut ws = Work::new(&st);
    times.setup_s = start.elapsed().as_secs_f64();

    let t = Instant::now();
    let (mut cost, mut invalid) = evaluate(&st, &x, &loss, &mut ws);
    times.evaluate_s += t.elapsed().as_secs_f64();
    summary.initial_cost = cost;
    summary.final_cost = cost;
    summary.num_invalid_observations = invalid;
    if invalid == st.num_obs {
        return finish(
            summary,
            Termination::NoValidResiduals,
            format!(
                "every one of the {invalid} observations has its point at or behind its camera: nothing to fit"
            ),
            times,
        );
    }
    if !cost.is_finite() {
        return finish(
            summary,
            Termination::NumericalFailure,
            format!("the initial cost is not finite ({cost})"),
            times,
        );
    }

    let mut radius = options.initial_trust_region_radius;
    let mut decrease_factor = 2.0;
    let mut termination = Termination::MaxIterations;
    let mut message = format!("{} iterations", options.max_iterations);
    for iteration in 1..=options.max_iterations {
        let it_start = Instant::now();
        let gradient_max_norm = ws
            .gc
            .iter()
            .chain(ws.gp.iter().flatten())
            .fold(0.0f64, |m, g| m.max(g.abs()));
        if gradient_max_norm <= options.gradient_tolerance {
            termination = Termination::GradientTolerance;
            message = format!(
                "gradient max norm {gradient_max_norm:e} <= {:e}",
                options.gradient_tolerance
            );
            break;
        }
        let lambda = 1.0 / radius;

        let t = Instant::now();
        let points_ok = eliminate_points(&st, &mut ws, lambda);
        let schur_ok = points_ok && {
            form_reduced_system(&st, &mut ws, lambda);
            true
        };
        times.schur_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let linear = if schur_ok {
            solver.solve(&st, &ws.s, &ws.rhs, &mut ws.dc)
        } else {
            None
        };
        times.linear_solve_s += t.elapsed().as_secs_f64();

        let mut record = IterationSummary {
            iteration,
            cost,
            cost_change: 0.0,
            gradient_max_norm,
            step_norm: 0.0,
            lambda,
            relative_decrease: 0.0,
            step_accepted: false,
            linear_iterations: linear.unwrap_or(0),
            iteration_time_s: 0.0,
            cumulative_time_s: 0.0,
        };

        let mut stop = None;
        if linear.is_some() {
            let t = Instant::now();
            back_substitute(&st, &mut ws);
            let model_decrease = model_decrease(&st, &mut ws);
            let step_norm = (ws.dc.iter().map(|v| v * v).sum::<f64>()
                + ws.dp.iter().flatten().map(|v| v * v).sum::<f64>())
            .sqrt();
            record.step_norm = step_norm;
            let x_norm = x.free_norm(&st);
            if step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance) {
                stop = Some((
                    Termination::ParameterTolerance,
                    format!(
                        "step norm {step_norm:e} <= {:e} × (parameter norm {x_norm:e} + tolerance)",
                        options.parameter_tolerance
                    ),
                ));
                times.step_s += t.elapsed().as_secs_f64();
            } else {
                apply_step(&st, &x, &ws, &mut candidate);
                let (new_cost, new_invalid) = evaluate_cost(&st, &candidate, &loss, &mut ws);
                times.step_s += t.elapsed().as_secs_f64();
                let change = cost - new_cost;
                let rho = change / model_decrease;
                record.relative_decrease = rho;
                let accepted = new_cost.is_finite()
                    && new_invalid <= invalid
                    && model_decrease > 0.0
                    && rho > options.min_relative_decrease;
                if accepted {
                    std::mem::swap(&mut x, &mut candidate);
                    let old_cost = cost;
                    cost = new_cost;
                    invalid = new_invalid;
                    record.cost = cost;
                    record.cost_change = change;
                    record.step_accepted = true;
                    summary.num_successful_steps += 1;
                    let factor = 1.0 - (2.0 * rho - 1.0).powi(3);
                    radius = (radius / factor.max(1.0 / 3.0)).min(options.max_trust_region_radius);
                    decrease_factor = 2.0;
                    if change.abs() <= options.function_tolerance * old_cost {
                        stop = Some((
                            Termination::FunctionTolerance,
                            format!(
                                "relative cost change {:e} <= {:e}",
                                change.abs() / old_cost,
                                options.function_tolerance
                            ),
                        ));
                    } else {
                        let t = Instant::now();
                        let (c, inv) = evaluate(&st, &x, &loss, &mut ws);
                        cost = c;
                        invalid = inv;
                        times.evaluate_s += t.elapsed().as_secs_f64();
                    }
                } else {
                    record.cost_change = change.min(0.0);
                    if new_cost.is_finite()
                        && new_invalid <= invalid
                        && change.abs() <= options.function_tolerance * cost
                    {
                        stop = Some((
                            Termination::FunctionTolerance,
                            format!(
                                "relative cost change {:e} <= {:e}",
                                change.abs() / cost,
                                options.function_tolerance
                            ),
                        ));
                    }
                }
            }
        }
        if !record.step_accepted {
            summary.num_unsuccessful_steps += 1;
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            if stop.is_none() && radius < options.min_trust_region_radius {
                stop = Some((
                    Termination::TrustRegionTooSmall,
                    format!(
                        "trust region radius {radius:e} < {:e}",
                        options.min_trust_region_radius
                    ),
                ));
            }
        }
        record.iteration_time_s = it_start.elapsed().as_secs_f64();
        record.cumulative_time_s = start.elapsed().as_secs_f64();
        on_iteration(&record);
        summary.iterations.push(record);
        if let Some((t, m)) = stop {
            termination = t;
            message = m;
            break;
        }
    }

    x.write_back(problem);
    summary.final_cost = cost;
    summary.num_invalid_observations = invalid;
    finish(summary, termination, message, times)
}

/// Residuals and Jacobians at `x`, and from them the per-point and camera-side blocks of the normal
/// equations. Returns the cost and the number of observations without a projection.
fn evaluate(st: &Structure, x: &State, loss: &Loss, ws: &mut Work) -> (f64, usize) {
    let wmax = st.wmax;
    ws.r.par_chunks_mut(CHUNK)
        .zip(ws.jc.par_chunks_mut(CHUNK * 2 * wmax))
        .zip(ws.jp.par_chunks_mut(CHUNK))
        .zip(ws.w.par_chunks_mut(CHUNK * 3 * wmax))
        .zip(ws.chunk_cost.par_iter_mut())
        .enumerate()
        .for_each(|(chunk, ((((r, jc), jp), w), out))| {
            let mut cost = 0.0;
            let mut invalid = 0;
            for i in 0..r.len() {
                let o = chunk * CHUNK + i;
                let jc = &mut jc[i * 2 * wmax..(i + 1) * 2 * wmax];
                let w = &mut w[i * 3 * wmax..(i + 1) * 3 * wmax];
                match linearize(st, x, loss, o, &mut r[i], jc, &mut jp[i], w) {
                    Some(c) => cost += c,
                    None => invalid += 1,
                }
            }
            *out = (cost, invalid);
        });
    let (cost, invalid) = ws
        .chunk_cost
        .iter()
        .fold((0.0, 0), |(c, n), &(dc, dn)| (c + dc, n + dn));

    // Per point: Σ J_pᵀ J_p and Σ J_pᵀ r.
    let (jp, r) = (&ws.jp, &ws.r);
    ws.hpp
        .par_iter_mut()
        .zip(ws.gp.par_iter_mut())
        .enumerate()
        .for_each(|(p, (h, g))| {
            *h = [0.0; 6];
            *g = [0.0; 3];
            if !st.point_free[p] {
                return;
            }
            for o in st.point_obs[p]..st.point_obs[p + 1] {
                let j = &jp[o];
                let (r0, r1) = (r[o][0], r[o][1]);
                h[0] += j[0] * j[0] + j[3] * j[3];
                h[1] += j[0] * j[1] + j[3] * j[4];
                h[2] += j[0] * j[2] + j[3] * j[5];
                h[3] += j[1] * j[1] + j[4] * j[4];
                h[4] += j[1] * j[2] + j[4] * j[5];
                h[5] += j[2] * j[2] + j[5] * j[5];
                g[0] += j[0] * r0 + j[3] * r1;
                g[1] += j[1] * r0 + j[4] * r1;
                g[2] += j[2] * r0 + j[5] * r1;
            }
        });

    // Camera side: gradient per block.
    let jc = &ws.jc;
    {
        let gc = SharedMut::new(&mut ws.gc);
        (0..st.num_blocks).into_par_iter().for_each(|k| {
            let (ok, dk) = (st.block_offset[k], st.block_dim[k]);
            // SAFETY: block k owns `ok..ok + dk`.
            let g = unsafe { gc.slice(ok, dk) };
            g.fill(0.0);
            for &(o, col) in &st.block_obs[st.block_obs_start[k]..st.block_obs_start[k + 1]] {
                let o = o as usize;
                let row0 = &jc[o * 2 * wmax + col as usize..];
                let row1 = &jc[o * 2 * wmax + wmax + col as usize..];
                let (r0, r1) = (r[o][0], r[o][1]);
                for i in 0..dk {
                    g[i] += row0[i] * r0 + row1[i] * r1;
                }
            }
        });
    }
    // Camera side: the blocks of J_cᵀ J_c.
    {
        let hcc = SharedMut::new(&mut ws.hcc);
        (0..st.num_s_blocks()).into_par_iter().for_each(|blk| {
            let (k, l) = (st.s_row[blk] as usize, st.s_col[blk] as usize);
            let (dk, dl) = (st.block_dim[k], st.block_dim[l]);
            // SAFETY: block `blk` owns its value range.
            let out = unsafe { hcc.slice(st.s_offset[blk], dk * dl) };
            out.fill(0.0);
            for t in &st.h_terms[st.h_start[blk]..st.h_start[blk + 1]] {
                let o = t.a as usize;
                let base = o * 2 * wmax;
                for i in 0..dk {
                    let a0 = jc[base + t.ca as usize + i];
                    let a1 = jc[base + wmax + t.ca as usize + i];
                    let row = &mut out[i * dl..(i + 1) * dl];
                    let b0 = &jc[base + t.cb as usize..base + t.cb as usize + dl];
                    let b1 = &jc[base + wmax + t.cb as usize..base + wmax + t.cb as usize + dl];
                    for j in 0..dl {
                        row[j] += a0 * b0[j] + a1 * b1[j];
                    }
                }
            }
        });
    }
    for k in 0..st.num_blocks {
        let (ok, dk) = (st.block_offset[k], st.block_dim[k]);
        let blk = st.s_diag[k] as usize;
        for i in 0..dk {
            ws.cdiag[ok + i] = ws.hcc[st.s_offset[blk] + i * dk + i];
        }
    }
    (cost, invalid)
}

/// One observation: its residual and Jacobians (scaled by the robust loss), and `W = J_cᵀ J_p`.
/// Returns its cost, or `None` (and zeros) when the point has no projection.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn linearize(
    st: &Structure,
    x: &State,
    loss: &Loss,
    o: usize,
    r: &mut [f64; 2],
    jc: &mut [f64],
    jp: &mut [f64; 6],
    w: &mut [f64],
) -> Option<f64> {
    let wmax = st.wmax;
    let pose = st.obs_pose[o] as usize;
    let intr = st.obs_intr[o] as usize;
    let point = st.obs_point[o] as usize;
    let model = st.intr_model[intr];
    let params = &x.intrinsics[st.intr_offset[intr]..st.intr_offset[intr + 1]];
    let n = params.len();
    let rot = &x.rotation_matrix[pose];
    let rotated = rot * x.points[point];
    let point_in_cam = rotated + x.translation[pose];
    let mut d_params = [0.0; 2 * MAX_CAMERA_PARAMS];
    let Some((pixel, d_point_in_cam)) = project_with_jacobians(
        model,
        params,
        &point_in_cam,
        st.behind_too,
        &mut d_params[..2 * n],
    ) else {
        *r = [0.0; 2];
        jc.fill(0.0);
        *jp = [0.0; 6];
        w.fill(0.0);
        return None;
    };
    let obs = st.obs_pixel[o];
    let (r0, r1) = (pixel.x - obs[0], pixel.y - obs[1]);
    let sq = r0 * r0 + r1 * r1;
    let (cost, scale) = match loss {
        Loss::Trivial => (0.5 * sq, 1.0),
        _ => {
            // ρ'' <= 0 for every loss here, where Ceres's second-order correction reduces to scaling
            // the residual and Jacobian by √ρ'.
            let [rho, rho1, _] = loss.evaluate(sq);
            (0.5 * rho, rho1.sqrt())
        }
    };
    *r = [scale * r0, scale * r1];

    let mut pose_j = [[0.0; 6]; 2];
    let mut point_j = [[0.0; 3]; 2];
    fill_pose_point(&d_point_in_cam, rot, &rotated, &mut pose_j, &mut point_j);
    for row in 0..2 {
        for c in 0..3 {
            jp[row * 3 + c] = scale * point_j[row][c];
        }
    }
    let width = st.obs_width[o] as usize;
    let (row0, row1) = jc.split_at_mut(wmax);
    if st.pose_col[pose] != usize::MAX {
        let mask = &st.pose_mask[pose];
        for c in 0..6 {
            let keep = if mask[c] { 0.0 } else { scale };
            row0[c] = keep * pose_j[0][c];
            row1[c] = keep * pose_j[1][c];
        }
    }
    if st.intr_col[intr] != usize::MAX {
        let icol = st.obs_icol[o] as usize;
        let nf = st.intr_num_free[intr] as usize;
        for (c, &idx) in st.intr_free[intr][..nf].iter().enumerate() {
            row0[icol + c] = scale * d_params[idx as usize];
            row1[icol + c] = scale * d_params[n + idx as usize];
        }
    }
    if st.point_free[point] {
        // Stored transposed, `Wᵀ` as 3 rows of `wmax`, so that the Schur products run along rows.
        let (w0, rest) = w.split_at_mut(wmax);
        let (w1, w2) = rest.split_at_mut(wmax);
        for c in 0..width {
            let (a0, a1) = (row0[c], row1[c]);
            w0[c] = a0 * jp[0] + a1 * jp[3];
            w1[c] = a0 * jp[1] + a1 * jp[4];
            w2[c] = a0 * jp[2] + a1 * jp[5];
        }
    }
    Some(cost)
}

/// The cost at `x` alone (for a trial point).
fn evaluate_cost(st: &Structure, x: &State, loss: &Loss, ws: &mut Work) -> (f64, usize) {
    ws.chunk_cost
        .par_iter_mut()
        .enumerate()
        .for_each(|(chunk, out)| {
            let mut cost = 0.0;
            let mut invalid = 0;
            for o in chunk * CHUNK..((chunk + 1) * CHUNK).min(st.num_obs) {
                let pose = st.obs_pose[o] as usize;
                let intr = st.obs_intr[o] as usize;
                let params = &x.intrinsics[st.intr_offset[intr]..st.intr_offset[intr + 1]];
                let point_in_cam = x.rotation_matrix[pose] * x.points[st.obs_point[o] as usize]
                    + x.translation[pose];
                match project(st.intr_model[intr], params, &point_in_cam, st.behind_too) {
                    Some(px) => {
                        let obs = st.obs_pixel[o];
                        let sq = (px.x - obs[0]).powi(2) + (px.y - obs[1]).powi(2);
                        cost += 0.5 * loss.rho(sq);
                    }
                    None => invalid += 1,
                }
            }
            *out = (cost, invalid);
        });
    ws.chunk_cost
        .iter()
        .fold((0.0, 0), |(c, n), &(dc, dn)| (c + dc, n + dn))
}

/// Damps and inverts each point's block and forms `Y_o = W_o H_p⁻¹` for its observations. `false` when
/// a block is not positive definite.
fn eliminate_points(st: &Structure, ws: &mut Work, lambda: f64) -> bool {
    let wmax = st.wmax;
    let w = &ws.w;
    let y = SharedMut::new(&mut ws.y);
    let gp = &ws.gp;
    let hpp = &ws.hpp;
    ws.hpp_inv
        .par_iter_mut()
        .zip(ws.hinv_g.par_iter_mut())
        .enumerate()
        .all(|(p, (inv, hg))| {
            if !st.point_free[p] {
                return true;
            }
            let mut h = hpp[p];
            for d in [0, 3, 5] {
                h[d] += lambda * h[d].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
            }
            let Some(hi) = spd_inverse3(&h) else {
                return false;
            };
            *inv = hi;
            let g = gp[p];
            for i in 0..3 {
                hg[i] = hi[i * 3] * g[0] + hi[i * 3 + 1] * g[1] + hi[i * 3 + 2] * g[2];
            }
            let (o0, o1) = (st.point_obs[p], st.point_obs[p + 1]);
            // SAFETY: the observations of point p are `o0..o1`, disjoint from every other point's.
            let yp = unsafe { y.slice(o0 * 3 * wmax, (o1 - o0) * 3 * wmax) };
            for o in o0..o1 {
                let width = st.obs_width[o] as usize;
                let wo = &w[o * 3 * wmax..];
                let yo = &mut yp[(o - o0) * 3 * wmax..];
                for c in 0..width {
                    let (a, b, d) = (wo[c], wo[wmax + c], wo[2 * wmax + c]);
                    for k in 0..3 {
                        yo[c * 3 + k] = a * hi[k] + b * hi[3 + k] + d * hi[6 + k];
                    }
                }
            }
            true
        })
}

/// The reduced camera system `S` and its right-hand side.
fn form_reduced_system(st: &Structure, ws: &mut Work, lambda: f64) {
    let wmax = st.wmax;
    let (w, y, hcc, cdiag) = (&ws.w, &ws.y, &ws.hcc, &ws.cdiag);
    // The products, per chunk of points into a private copy of S, reading Y and W in order.
    let len = st.s_len.max(1);
    ws.s_chunks
        .par_chunks_mut(len)
        .enumerate()
        .for_each(|(c, buf)| {
            buf.fill(0.0);
            for t in &st.point_terms[st.chunk_terms[c]..st.chunk_terms[c + 1]] {
                let blk = t.blk as usize;
                let (dk, dl) = (
                    st.block_dim[st.s_row[blk] as usize],
                    st.block_dim[st.s_col[blk] as usize],
                );
                let out = &mut buf[st.s_offset[blk]..st.s_offset[blk + 1]];
                // Fixed sizes for the common blocks (a pose; a pose with f, k1, k2; a pose with a 2-
                // or 4-parameter camera's free ones) let the compiler unroll and vectorise.
                match (dk, dl) {
                    (9, 9) => add_product::<9, 9>(t, y, w, wmax, out),
                    (6, 6) => add_product::<6, 6>(t, y, w, wmax, out),
                    (8, 8) => add_product::<8, 8>(t, y, w, wmax, out),
                    (10, 10) => add_product::<10, 10>(t, y, w, wmax, out),
                    (6, 3) => add_product::<6, 3>(t, y, w, wmax, out),
                    (3, 6) => add_product::<3, 6>(t, y, w, wmax, out),
                    (3, 3) => add_product::<3, 3>(t, y, w, wmax, out),
                    _ => add_product_dyn(t, y, w, wmax, dk, dl, out),
                }
            }
        });
    let chunks = &ws.s_chunks;
    let num_chunks = st.chunk_terms.len() - 1;
    {
        let s = SharedMut::new(&mut ws.s);
        (0..st.num_s_blocks()).into_par_iter().for_each(|blk| {
            let (k, l) = (st.s_row[blk] as usize, st.s_col[blk] as usize);
            let (dk, dl) = (st.block_dim[k], st.block_dim[l]);
            let off = st.s_offset[blk];
            // SAFETY: block `blk` owns its value range.
            let out = unsafe { s.slice(off, dk * dl) };
            out.copy_from_slice(&hcc[off..off + dk * dl]);
            for c in 0..num_chunks {
                let part = &chunks[c * len + off..c * len + off + dk * dl];
                for (v, p) in out.iter_mut().zip(part) {
                    *v -= p;
                }
            }
            if k == l {
                let ok = st.block_offset[k];
                for i in 0..dk {
                    out[i * dk + i] += lambda * cdiag[ok + i].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
                }
            }
        });
    }
    let gp = &ws.gp;
    let gc = &ws.gc;
    let rhs = SharedMut::new(&mut ws.rhs);
    (0..st.num_blocks).into_par_iter().for_each(|k| {
        let (ok, dk) = (st.block_offset[k], st.block_dim[k]);
        // SAFETY: block k owns `ok..ok + dk`.
        let b = unsafe { rhs.slice(ok, dk) };
        for i in 0..dk {
            b[i] = -gc[ok + i];
        }
        for &(o, col) in &st.block_obs[st.block_obs_start[k]..st.block_obs_start[k + 1]] {
            let o = o as usize;
            let p = st.obs_point[o] as usize;
            if !st.point_free[p] {
                continue;
            }
            let g = gp[p];
            let yo = &y[(o * wmax + col as usize) * 3..];
            for i in 0..dk {
                b[i] += yo[i * 3] * g[0] + yo[i * 3 + 1] * g[1] + yo[i * 3 + 2] * g[2];
            }
        }
    });
}

/// `out += Y_a[ca.., :] W_b[cb.., :]ᵀ` for a `DK × DL` block.
#[inline(always)]
fn add_product<const DK: usize, const DL: usize>(
    t: &PointTerm,
    y: &[f64],
    w: &[f64],
    wmax: usize,
    out: &mut [f64],
) {
    let ya = &y[(t.a as usize * wmax + t.ca as usize) * 3..][..DK * 3];
    let base = t.b as usize * 3 * wmax + t.cb as usize;
    let w0 = &w[base..base + DL];
    let w1 = &w[base + wmax..base + wmax + DL];
    let w2 = &w[base + 2 * wmax..base + 2 * wmax + DL];
    let out = &mut out[..DK * DL];
    for i in 0..DK {
        let (y0, y1, y2) = (ya[i * 3], ya[i * 3 + 1], ya[i * 3 + 2]);
        let row = &mut out[i * DL..(i + 1) * DL];
        for j in 0..DL {
            row[j] += y0 * w0[j] + y1 * w1[j] + y2 * w2[j];
        }
    }
}

/// [`add_product`] for any block size.
fn add_product_dyn(
    t: &PointTerm,
    y: &[f64],
    w: &[f64],
    wmax: usize,
    dk: usize,
    dl: usize,
    out: &mut [f64],
) {
    let ya = &y[(t.a as usize * wmax + t.ca as usize) * 3..];
    let base = t.b as usize * 3 * wmax + t.cb as usize;
    let (w0, w1, w2) = (
        &w[base..base + dl],
        &w[base + wmax..base + wmax + dl],
        &w[base + 2 * wmax..base + 2 * wmax + dl],
    );
    for i in 0..dk {
        let (y0, y1, y2) = (ya[i * 3], ya[i * 3 + 1], ya[i * 3 + 2]);
        let row = &mut out[i * dl..(i + 1) * dl];
        for (j, v) in row.iter_mut().enumerate() {
            *v += y0 * w0[j] + y1 * w1[j] + y2 * w2[j];
        }
    }
}

/// Gathers the camera-side step of observation `o` in its local column order.
#[inline(always)]
fn local_step(
    st: &Structure,
    dc: &[f64],
    o: usize,
    out: &mut [f64; 6 + MAX_CAMERA_PARAMS],
) -> usize {
    let mut width = 0;
    let pc = st.pose_col[st.obs_pose[o] as usize];
    if pc != usize::MAX {
        out[..6].copy_from_slice(&dc[pc..pc + 6]);
        width = 6;
    }
    let intr = st.obs_intr[o] as usize;
    let ic = st.intr_col[intr];
    if ic != usize::MAX {
        let d = st.intr_num_free[intr] as usize;
        out[width..width + d].copy_from_slice(&dc[ic..ic + d]);
        width += d;
    }
    width
}

/// `δp = −H_p⁻¹ g_p − Σ_{o ∈ p} Y_oᵀ δc_o` for every free point.
fn back_substitute(st: &Structure, ws: &mut Work) {
    let wmax = st.wmax;
    let (y, dc, hinv_g) = (&ws.y, &ws.dc, &ws.hinv_g);
    ws.dp.par_iter_mut().enumerate().for_each(|(p, dp)| {
        if !st.point_free[p] {
            *dp = [0.0; 3];
            return;
        }
        let mut v = [-hinv_g[p][0], -hinv_g[p][1], -hinv_g[p][2]];
        let mut local = [0.0; 6 + MAX_CAMERA_PARAMS];
        for o in st.point_obs[p]..st.point_obs[p + 1] {
            let width = local_step(st, dc, o, &mut local);
            let yo = &y[o * 3 * wmax..];
            for c in 0..width {
                let d = local[c];
                v[0] -= yo[c * 3] * d;
                v[1] -= yo[c * 3 + 1] * d;
                v[2] -= yo[c * 3 + 2] * d;
            }
        }
        *dp = v;
    });
}

/// The decrease of the linear model, `−(J δ)·(r + ½ J δ)`.
fn model_decrease(st: &Structure, ws: &mut Work) -> f64 {
    let wmax = st.wmax;
    let (jc, jp, r, dc, dp) = (&ws.jc, &ws.jp, &ws.r, &ws.dc, &ws.dp);
    ws.chunk_sum
        .par_iter_mut()
        .enumerate()
        .for_each(|(chunk, out)| {
            let mut sum = 0.0;
            let mut local = [0.0; 6 + MAX_CAMERA_PARAMS];
            for o in chunk * CHUNK..((chunk + 1) * CHUNK).min(st.num_obs) {
                let width = local_step(st, dc, o, &mut local);
                let row0 = &jc[o * 2 * wmax..o * 2 * wmax + width];
                let row1 = &jc[o * 2 * wmax + wmax..o * 2 * wmax + wmax + width];
                let mut f0 = 0.0;
                let mut f1 = 0.0;
                for c in 0..width {
                    f0 += row0[c] * local[c];
                    f1 += row1[c] * local[c];
                }
                let p = st.obs_point[o] as usize;
                if st.point_free[p] {
                    let (j, d) = (&jp[o], &dp[p]);
                    f0 += j[0] * d[0] + j[1] * d[1] + j[2] * d[2];
                    f1 += j[3] * d[0] + j[4] * d[1] + j[5] * d[2];
                }
                sum -= f0 * (r[o][0] + 0.5 * f0) + f1 * (r[o][1] + 0.5 * f1);
            }
            *out = sum;
        });
    ws.chunk_sum.iter().sum()
}

/// `candidate = x ⊞ δ`: rotations by `Exp(δω) R`, everything else by addition.
fn apply_step(st: &Structure, x: &State, ws: &Work, candidate: &mut State) {
    for (i, &off) in st.pose_col.iter().enumerate() {
        if off == usize::MAX {
            continue;
        }
        let d = &ws.dc[off..off + 6];
        let mask = &st.pose_mask[i];
        let pick = |c: usize| if mask[c] { 0.0 } else { d[c] };
        let omega = Vector3::new(pick(0), pick(1), pick(2));
        let q = quat_from_angle_axis(&omega) * x.rotation[i];
        // Renormalise so that rounding does not accumulate over the iterations.
        let q = UnitQuaternion::new_normalize(q.into_inner());
        candidate.rotation[i] = q;
        candidate.rotation_matrix[i] = q.to_rotation_matrix().into_inner();
        candidate.translation[i] = x.translation[i] + Vector3::new(pick(3), pick(4), pick(5));
    }
    for (i, &off) in st.intr_col.iter().enumerate() {
        let (o0, o1) = (st.intr_offset[i], st.intr_offset[i + 1]);
        candidate.intrinsics[o0..o1].copy_from_slice(&x.intrinsics[o0..o1]);
        if off == usize::MAX {
            continue;
        }
        for (c, &idx) in st.intr_free[i][..st.intr_num_free[i] as usize]
            .iter()
            .enumerate()
        {
            candidate.intrinsics[o0 + idx as usize] += ws.dc[off + c];
        }
    }
    candidate
        .points
        .par_iter_mut()
        .enumerate()
        .for_each(|(p, out)| {
            let d = ws.dp[p];
            *out = x.points[p] + Vector3::new(d[0], d[1], d[2]);
        });
}
