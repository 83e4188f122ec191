//! Screened Poisson surface reconstruction (Kazhdan & Hoppe 2013, "Screened Poisson Surface
//! Reconstruction") of an oriented point cloud, the counterpart of COLMAP's `poisson_mesher` and Open3D's
//! `create_from_point_cloud_poisson`.
//!
//! The design, chosen for speed:
//! - **Grid.** The points' bounding cube (enlarged by [`PoissonOptions::scale`]) is divided into `2^d`
//!   cells per axis at levels `d = 4..=depth`; the indicator χ lives on the grid nodes with trilinear
//!   (degree-1 B-spline) interpolation. Levels up to 6 hold every node (the global inside/outside
//!   structure); each finer level holds only a band of nodes within [`PoissonOptions::band_cells`] cells
//!   of a cell that contains a sample, plus a border layer — an adaptive refinement near the samples,
//!   stored as x-runs per grid row (contiguous, no pointers). Around a sample whose neighbours are
//!   further apart than that (leave-one-out kernel density), the band widens by the spacing (at most
//!   16 cells), and every band holds the nodes the next finer level interpolates from.
//! - **Normal field.** Each sample splats its unit normal, weighted by the area it stands for (the inverse
//!   of the local sample density), trilinearly onto the nodes of its *splat level*: the finest level at
//!   which its neighbourhood holds about `samples_per_node` samples per cell, as PoissonRecon adapts its
//!   splatting depth. Finer levels see a sample's field interpolated from its splat level.
//! - **Screening.** Every sample adds `β χ(p)²` at every level, `β = point_weight · (area per sample) / h²`
//!   (PoissonRecon's `α · 2^d` scaling), pulling χ to 0 at the samples.
//! - **Solve.** Cascadic, coarse to fine: each level starts from the coarser solution interpolated; the
//!   dense levels run Jacobi-preconditioned conjugate gradients to [`PoissonOptions::tolerance`] (at
//!   most [`PoissonOptions::base_iterations`] steps), each band level keeps the coarser solution on its
//!   border (Dirichlet) and runs [`PoissonOptions::cg_iterations`] steps. Where cells hold several
//!   samples the screening term is summed per cell (one 8×8 block per cell instead of one rank-one
//!   term per sample).
//! - **Surface.** Marching cubes over the finest band's cells at the iso-value = mean of χ at the samples,
//!   one vertex per crossed grid edge (welded; edge-manifold; closed wherever the surface stays inside the
//!   band, which it does for a closed, well-sampled input). Surface that Poisson would put further than the
//!   band from every sample (fills of large holes in the sampling) is not extracted; the bands widen
//!   around sparse samples so that the surface between neighbours stays inside, and the finest level is
//!   capped where the samples are too sparse for the requested depth (see [`poisson`]).
//! - **Trimming.** Each vertex carries a density value, `K + log₄ c`, where `c` is the kernel density of
//!   samples at the vertex (trilinear splat of sample counts read back trilinearly) measured at level
//!   `K = max(depth − 2, base)`: the octree depth at which a cell around the vertex would hold about one
//!   sample (a cell at depth `k` holds `c · 4^(K−k)` samples of a surface). This is the "depth estimate"
//!   that PoissonRecon writes as the vertex `value` and that COLMAP's `trim` is compared to. With
//!   `trim > 0` every face with a vertex whose value is below `trim` is removed, then every connected
//!   piece smaller than [`PoissonOptions::trim_island_ratio`] of the rest (PoissonRecon's SurfaceTrimmer
//!   removes the same vertices and pieces, but also clips the faces that straddle the threshold, which
//!   this does not).

mod extract;
mod grid;
mod solve;

use crate::{MeshError, TriangleMesh};
use cairn_io::mesh::vertex_normals;
use grid::{BandSeeds, Level, row_key};
use rayon::prelude::*;
use solve::{CellScreening, NodeSamples, SampleStencil, System};
use std::time::Instant;

/// The coarsest level solved (or `depth`, if smaller).
const COARSEST_DEPTH: u32 = 4;

/// At most this many cells are added to a band around a sample whose neighbours are far apart.
const MAX_WIDEN_CELLS: u32 = 16;

/// Levels up to this one hold every node (the global inside/outside structure); finer ones hold bands.
const DENSE_DEPTH: u32 = 6;

/// Options of [`poisson`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoissonOptions {
    /// Octree depth: the finest grid has `2^depth` cells per axis over the bounding cube. Default 10,
    /// in `1..=13` (each extra level multiplies time and memory by about 4).
    pub depth: u32,
    /// Screening weight α (PoissonRecon's `--pointWeight`); 0 gives the unscreened Poisson problem.
    /// Default 4.
    pub point_weight: f64,
    /// Samples a cell should hold for a sample to splat its normal at that cell's level; larger values
    /// smooth noisy clouds. Default 1.5, in `[1, 10⁶]`.
    pub samples_per_node: f64,
    /// Faces with a vertex whose density value (an octree depth estimate, see the module docs) is below
    /// `trim` are removed; 0 keeps all. Default 10, COLMAP's `poisson_mesher` default. The value grows
    /// by 1 for each 4× more samples per area: 500 k points over a 3-unit scene give about 9 (Open3D's
    /// density gives 8.9 on the same cloud). A `trim` above [`PoissonReport::density_median`] − 0.5
    /// (half the typical density) would cut away the typical samples themselves, so the value applied is
    /// at most that
    /// ([`PoissonReport::trim_applied`]): a sparse cloud loses its thin regions, not its whole surface.
    pub trim: f64,
    /// With `trim > 0`, the pieces left whose area is below this fraction of the trimmed mesh's are
    /// removed too (PoissonRecon's SurfaceTrimmer `--aRatio`, whose default this is). Default 0.001, in
    /// `[0, 1]`.
    pub trim_island_ratio: f64,
    /// The bounding cube is the points' bounding box's largest side times `scale`. Default 1.1, as
    /// PoissonRecon.
    pub scale: f64,
    /// Conjugate-gradient steps at each level above the base. Default 15.
    pub cg_iterations: usize,
    /// At most this many conjugate-gradient steps at the base level. Default 400.
    pub base_iterations: usize,
    /// A level's solve stops once `‖r‖ ≤ tolerance · ‖b‖`. Default 1e-3 (tighter changes the surface by
    /// far less than its error).
    pub tolerance: f64,
    /// Each band level holds the cells within this many cells of a cell that holds a sample (and a
    /// border layer of nodes); the surface is extracted inside the finest band. Default 2, in `1..=8`.
    pub band_cells: u32,
    /// Worker threads; 0 = all.
    pub threads: usize,
}

impl Default for PoissonOptions {
    fn default() -> Self {
        Self {
            depth: 10,
            point_weight: 4.0,
            samples_per_node: 1.5,
            trim: 10.0,
            trim_island_ratio: 0.001,
            scale: 1.1,
            cg_iterations: 15,
            base_iterations: 400,
            tolerance: 1e-3,
            band_cells: 2,
            threads: 0,
        }
    }
}

impl PoissonOptions {
    pub fn validate(&self) -> Result<(), MeshError> {
        let bad = |field: &'static str, message: &str| {
            Err(MeshError::InvalidOption {
                field,
                message: message.to_string(),
            })
        };
        if !(1..=13).contains(&self.depth) {
            return bad("depth", "must be in 1..=13");
        }
        if !(self.point_weight.is_finite() && self.point_weight >= 0.0) {
            return bad("point_weight", "must be finite and >= 0");
        }
        if !(self.samples_per_node.is_finite() && (1.0..=1e6).contains(&self.samples_per_node)) {
            return bad("samples_per_node", "must be in [1, 1e6]");
        }
        if !(self.trim.is_finite() && self.trim >= 0.0) {
            return bad("trim", "must be finite and >= 0");
        }
        if !(self.trim_island_ratio.is_finite() && (0.0..=1.0).contains(&self.trim_island_ratio)) {
            return bad("trim_island_ratio", "must be in [0, 1]");
        }
        if !(self.scale.is_finite() && self.scale >= 1.0 && self.scale <= 100.0) {
            return bad("scale", "must be in [1, 100]");
        }
        if self.cg_iterations == 0 {
            return bad("cg_iterations", "must be at least 1");
        }
        if self.base_iterations == 0 {
            return bad("base_iterations", "must be at least 1");
        }
        if !(1..=8).contains(&self.band_cells) {
            return bad("band_cells", "must be in 1..=8");
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0 && self.tolerance < 1.0) {
            return bad("tolerance", "must be in [0, 1)");
        }
        Ok(())
    }
}

/// Seconds spent in each stage.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PoissonTimes {
    /// Normalising and sorting the samples, building the levels' node sets.
    pub octree_s: f64,
    /// Sample density, splat levels, per-level stencils and normal fields.
    pub setup_s: f64,
    pub solve_s: f64,
    pub extract_s: f64,
    /// Trimming, compaction, normals and colours.
    pub finish_s: f64,
    pub total_s: f64,
}

/// One level of the solve.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct LevelReport {
    pub depth: u32,
    pub nodes: usize,
    pub iterations: usize,
    /// `‖b − A x‖ / ‖b‖` after the level's solve.
    pub residual: f64,
    /// Stencils, normal field and right-hand side.
    pub setup_s: f64,
    pub solve_s: f64,
}

/// What [`poisson`] did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PoissonReport {
    /// The finest level used: `options.depth`, or less where the samples are too sparse for it (see
    /// [`poisson`]).
    pub depth: u32,
    /// Grid nodes over all levels.
    pub octree_nodes: usize,
    /// Nodes of the finest level.
    pub finest_nodes: usize,
    /// Conjugate-gradient steps over all levels.
    pub solve_iterations: usize,
    /// `‖b − A x‖ / ‖b‖` of the finest level after its solve.
    pub residual: f64,
    /// The indicator's iso-value (mean at the samples).
    pub iso_value: f64,
    /// The median density value (see the module docs) of the untrimmed mesh's vertices: where the
    /// samples are typical. A `trim` one below it removes regions with a quarter of the typical density.
    pub density_median: f64,
    /// The trim applied: [`PoissonOptions::trim`], lowered to `density_median − 0.5` where it was above.
    pub trim_applied: f64,
    /// Vertices and faces before trimming.
    pub untrimmed_vertices: usize,
    pub untrimmed_faces: usize,
    /// Samples used (all those given).
    pub samples: usize,
    /// Per level, coarse to fine.
    pub levels: Vec<LevelReport>,
    pub times_s: PoissonTimes,
}

/// Screened Poisson reconstruction of the surface through `positions` with outward `normals` (any
/// length but zero; they are normalised), optionally carrying `colors` to the vertices.
///
/// Returns a welded mesh with per-vertex normals (area-weighted, outward), colours (a trilinear,
/// weighted average of nearby samples' colours) when `colors` is given, and faces counter-clockwise seen
/// from outside (the side the normals point to). See the module docs for the method and `trim`.
///
/// The finest level is at most the depth at which the sparsest tenth of the samples are
/// `band_cells + 1` cells apart (`report.depth` says which was used): deeper, the bands around
/// neighbouring samples would not meet and the surface between them would have holes.
pub fn poisson(
    positions: &[[f64; 3]],
    normals: &[[f32; 3]],
    colors: Option<&[[u8; 3]]>,
    options: &PoissonOptions,
) -> Result<(TriangleMesh, PoissonReport), MeshError> {
    options.validate()?;
    if positions.len() != normals.len() {
        return Err(MeshError::InvalidInput(format!(
            "{} positions but {} normals",
            positions.len(),
            normals.len()
        )));
    }
    if let Some(c) = colors
        && c.len() != positions.len()
    {
        return Err(MeshError::InvalidInput(format!(
            "{} positions but {} colours",
            positions.len(),
            c.len()
        )));
    }
    if positions.len() < 4 {
        return Err(MeshError::InvalidInput(format!(
            "Poisson reconstruction needs at least 4 points, got {}",
            positions.len()
        )));
    }
    if let Some(i) = positions
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(MeshError::InvalidInput(format!(
            "point {i} has a non-finite position"
        )));
    }
    if let Some(i) = normals
        .iter()
        .position(|n| !n.iter().all(|v| v.is_finite()) || n.iter().all(|&v| v == 0.0))
    {
        return Err(MeshError::InvalidInput(format!(
            "point {i} has a zero or non-finite normal"
        )));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| MeshError::InvalidInput(format!("cannot start threads: {e}")))?;
    pool.install(|| reconstruct(positions, normals, colors, options))
}

fn reconstruct(
    positions: &[[f64; 3]],
    normals: &[[f32; 3]],
    colors: Option<&[[u8; 3]]>,
    options: &PoissonOptions,
) -> Result<(TriangleMesh, PoissonReport), MeshError> {
    let start = Instant::now();
    let mut times = PoissonTimes::default();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    if extent.is_nan() || extent <= 0.0 || !extent.is_finite() {
        return Err(MeshError::InvalidInput(
            "the points all lie at one position".to_string(),
        ));
    }
    let size = extent * options.scale;
    let origin: [f64; 3] = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]) - 0.5 * size);

    let depth = options.depth;
    let finest_res = 1u32 << depth;
    // Samples in the unit cube, sorted by their finest cell in row order so that the per-level work walks
    // the grid's memory in order.
    let to_unit = |p: &[f64; 3]| [0, 1, 2].map(|a| ((p[a] - origin[a]) / size).clamp(0.0, 1.0));
    let cell_of =
        |u: &[f64; 3], res: u32| -> [u32; 3] { u.map(|v| ((v * res as f64) as u32).min(res - 1)) };
    let mut order: Vec<(u64, u32, u32)> = positions
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let c = cell_of(&to_unit(p), finest_res);
            (row_key(c[1], c[2]), c[0], i as u32)
        })
        .collect();
    order.par_sort_unstable();
    let points: Vec<[f64; 3]> = order
        .par_iter()
        .map(|o| to_unit(&positions[o.2 as usize]))
        .collect();
    let unit_normals: Vec<[f32; 3]> = order
        .par_iter()
        .map(|o| {
            let n = normals[o.2 as usize];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            n.map(|v| v / len)
        })
        .collect();
    let num_samples = points.len();

    let base = depth.min(COARSEST_DEPTH);
    let dense_depth = depth.min(DENSE_DEPTH);
    let build_level = |d: u32| {
        if d <= dense_depth {
            Level::dense(d)
        } else {
            let res = 1u32 << d;
            let mut cells: Vec<(u64, u32)> = points
                .par_iter()
                .map(|u| {
                    let c = cell_of(u, res);
                    (row_key(c[1], c[2]), c[0])
                })
                .collect();
            cells.par_sort_unstable();
            cells.dedup();
            // Cell c has nodes c and c + 1; the band holds band_cells cells on each side plus a
            // border layer of fixed nodes.
            let band = options.band_cells;
            Level::band(d, cells, band + 1, band + 2)
        }
    };
    // Levels up to the kernel level K first: the density there decides how deep the bands can go.
    let mut kernel_depth = depth.saturating_sub(2).max(base);
    let mut levels: Vec<Level> = (base..=kernel_depth).map(build_level).collect();
    times.octree_s = start.elapsed().as_secs_f64();

    // Sample density at the kernel level K: per node and at the samples.
    let t_setup = Instant::now();
    let density_at = |level: &Level| {
        let stencil = SampleStencil::new(level, &points);
        let node_samples = NodeSamples::new(level.num_nodes, &stencil);
        let ones = vec![1.0f32; num_samples];
        let nodes = node_samples.gather(&ones, 1);
        let at_samples = stencil.interpolate(&nodes);
        // A sample's own share of the density at itself, to measure its neighbours alone.
        let own: Vec<f32> = stencil
            .weights
            .par_iter()
            .map(|w| w.iter().map(|v| v * v).sum())
            .collect();
        (nodes, at_samples, own)
    };
    let log4 = |v: f64| v.max(1e-12).ln() / 4f64.ln();
    // A band connects neighbouring samples only while they are at most about band_cells + 1 cells
    // apart; deeper, the surface between them would fall outside every band (holes). At depth d the
    // spacing is 2^(d − v) cells for a sample of density value v, so the finest level is capped where
    // the sparsest tenth of the samples are still connected.
    // The density is measured without each sample's own share: where the kernel is narrower than the
    // spacing, a sample would otherwise mostly see itself.
    let depth_cap = |kernel_depth: u32, at_samples: &[f32], own: &[f32]| {
        let mut values: Vec<f64> = at_samples
            .iter()
            .zip(own)
            .map(|(&c, &o)| kernel_depth as f64 + log4((c - o) as f64))
            .collect();
        let tenth = values.len() / 10;
        let (_, sparse_value, _) = values.select_nth_unstable_by(tenth, f64::total_cmp);
        let reach = ((options.band_cells + 1) as f64).log2();
        (*sparse_value + reach).floor().max(base as f64) as u32
    };
    let (mut kernel_density_nodes, mut sample_density, mut own) =
        density_at(&levels[levels.len() - 1]);
    let mut cap = depth_cap(kernel_depth, &sample_density, &own);
    if cap < kernel_depth {
        // Too sparse even for the kernel level: measure the density at the capped level instead.
        kernel_depth = cap;
        levels.truncate((cap - base + 1) as usize);
        (kernel_density_nodes, sample_density, own) = density_at(&levels[levels.len() - 1]);
        cap = depth_cap(kernel_depth, &sample_density, &own).max(kernel_depth);
    }
    let kernel_h = 1.0 / (1u64 << kernel_depth) as f64;
    // Per sample: the area it stands for (unit-cube units) and its splat level.
    let area: Vec<f64> = sample_density
        .par_iter()
        .map(|&c| kernel_h * kernel_h / (c as f64).max(1e-6))
        .collect();
    let splat_depth: Vec<u32> = sample_density
        .par_iter()
        .map(|&c| {
            let d = kernel_depth as f64 + log4(c as f64 / options.samples_per_node);
            (d.floor().max(base as f64) as u32).min(depth)
        })
        .collect();
    times.setup_s += t_setup.elapsed().as_secs_f64();

    let depth = depth.min(cap);
    // The band levels, finest first: around a sample whose neighbours are further apart than the band
    // reaches, the band widens by that spacing (so the surface between them stays inside), and each
    // level also holds every node that the next finer level interpolates from.
    let t_octree = Instant::now();
    let loo_values: Vec<f64> = sample_density
        .par_iter()
        .zip(&own)
        .map(|(&c, &o)| kernel_depth as f64 + log4((c - o) as f64))
        .collect();
    levels.truncate((dense_depth - base + 1) as usize);
    for d in base + levels.len() as u32..=dense_depth.min(depth) {
        levels.push(Level::dense(d));
    }
    let band = options.band_cells;
    let mut bands: Vec<Level> = Vec::new();
    for d in (dense_depth + 1..=depth).rev() {
        let res = 1u32 << d;
        let mut seeds: Vec<(u32, u64, u32)> = points
            .par_iter()
            .zip(&loo_values)
            .map(|(u, &v)| {
                let spacing = (d as f64 - v).exp2();
                let widen = if spacing <= (band + 1) as f64 {
                    0
                } else {
                    (spacing.ceil() as u32).min(MAX_WIDEN_CELLS)
                };
                let c = cell_of(u, res);
                (widen, row_key(c[1], c[2]), c[0])
            })
            .collect();
        seeds.par_sort_unstable();
        seeds.dedup();
        let mut groups: Vec<BandSeeds> = Vec::new();
        for chunk in seeds.chunk_by(|a, b| a.0 == b.0) {
            let widen = chunk[0].0;
            let cells = chunk.iter().map(|&(_, k, x)| (k, x, x + 1)).collect();
            // Cell c has nodes c and c + 1; the band holds band + widen cells on each side plus a
            // border layer of fixed nodes.
            groups.push((cells, band + widen + 1, band + widen + 2));
        }
        if let Some(finer) = bands.last() {
            groups.push((finer.coarse_cover(), 1, 1));
        }
        bands.push(Level::band_groups(d, groups));
    }
    levels.extend(bands.into_iter().rev());
    if kernel_depth > dense_depth {
        // The kernel level was rebuilt: its nodes are numbered anew.
        (kernel_density_nodes, _, _) = density_at(&levels[(kernel_depth - base) as usize]);
    }
    times.octree_s += t_octree.elapsed().as_secs_f64();
    let level_at = |d: u32| &levels[(d - base) as usize];
    let splat_depth: Vec<u32> = splat_depth.into_iter().map(|s| s.min(depth)).collect();

    let mut report = PoissonReport {
        depth,
        samples: num_samples,
        octree_nodes: levels.iter().map(|l| l.num_nodes).sum(),
        finest_nodes: level_at(depth).num_nodes,
        ..Default::default()
    };

    // Coarse-to-fine.
    let mut chi: Vec<f32> = Vec::new();
    // The normal field of the samples whose splat level is coarser than the current level.
    let mut frozen_field: Vec<f32> = Vec::new();
    let mut density_nodes: Vec<f32> = Vec::new();
    let mut color_nodes: Vec<f32> = Vec::new();
    let mut finest_stencil: Option<SampleStencil> = None;
    for d in base..=depth {
        let t_level = Instant::now();
        let level = level_at(d);
        let h = 1.0 / (1u64 << d) as f64;
        let stencil = SampleStencil::new(level, &points);
        let node_samples = NodeSamples::new(level.num_nodes, &stencil);
        // Per-sample normals times area / h³ (trilinear weights sum to 1, so the field integrates to the
        // sample's area), split into those splatted here or finer and those splatted exactly here.
        let mut here_or_finer = vec![0.0f32; num_samples * 3];
        let mut exactly_here = vec![0.0f32; num_samples * 3];
        here_or_finer
            .par_chunks_mut(3)
            .zip(exactly_here.par_chunks_mut(3))
            .enumerate()
            .for_each(|(i, (a, b))| {
                if splat_depth[i] < d {
                    return;
                }
                let s = (area[i] / (h * h * h)) as f32;
                for k in 0..3 {
                    a[k] = unit_normals[i][k] * s;
                    if splat_depth[i] == d {
                        b[k] = a[k];
                    }
                }
            });
        // Gathers that would only add zeros are skipped (at the finest levels most samples splat
        // coarser), and the finest level needs no field for a finer one.
        let any_direct = splat_depth.par_iter().any(|&s| s >= d);
        let any_exact = d < depth && splat_depth.par_iter().any(|&s| s == d);
        let zeros = || vec![0.0f32; level.num_nodes * 3];
        let direct = if any_direct {
            node_samples.gather(&here_or_finer, 3)
        } else {
            zeros()
        };
        let (field, next_frozen) = if d == base {
            let exact = if any_exact {
                node_samples.gather(&exactly_here, 3)
            } else {
                zeros()
            };
            (direct, exact)
        } else {
            let coarse = level_at(d - 1);
            let frozen = level.prolong_from(coarse, &frozen_field, 3);
            let next: Vec<f32> = if d == depth {
                Vec::new()
            } else if any_exact {
                let exact = node_samples.gather(&exactly_here, 3);
                frozen.par_iter().zip(&exact).map(|(a, b)| a + b).collect()
            } else {
                frozen.clone()
            };
            let field: Vec<f32> = if any_direct {
                frozen.par_iter().zip(&direct).map(|(a, b)| a + b).collect()
            } else {
                frozen
            };
            (field, next)
        };
        frozen_field = next_frozen;
        let beta: Vec<f32> = area
            .par_iter()
            .map(|&a| (options.point_weight * a / (h * h)) as f32)
            .collect();
        let mut x = if d == base {
            vec![0.0f32; level.num_nodes]
        } else {
            level.prolong_from(level_at(d - 1), &chi, 1)
        };
        // Summing per cell pays where cells hold several samples, so not in bands with more nodes than
        // samples.
        let cells = if 2 * num_samples > level.num_nodes {
            CellScreening::new(level.num_nodes, &stencil, &beta)
        } else {
            None
        };
        let system = System {
            level,
            stencil: &stencil,
            node_samples: &node_samples,
            beta: &beta,
            cells: cells.as_ref(),
        };
        let b = system.rhs(&field);
        times.setup_s += t_level.elapsed().as_secs_f64();
        let t_solve = Instant::now();
        let iterations = if d <= dense_depth {
            options.base_iterations
        } else {
            options.cg_iterations
        };
        let result = system.solve(&b, &mut x, iterations, options.tolerance);
        report.levels.push(LevelReport {
            depth: d,
            nodes: level.num_nodes,
            iterations: result.iterations,
            residual: result.relative_residual,
            setup_s: t_solve.duration_since(t_level).as_secs_f64(),
            solve_s: t_solve.elapsed().as_secs_f64(),
        });
        report.solve_iterations += result.iterations;
        report.residual = result.relative_residual;
        chi = x;
        times.solve_s += t_solve.elapsed().as_secs_f64();

        // Density and colours, from the kernel level down to the finest.
        let t_fields = Instant::now();
        if d == kernel_depth {
            density_nodes = kernel_density_nodes.clone();
        } else if d > kernel_depth {
            density_nodes = level.prolong_from(level_at(d - 1), &density_nodes, 1);
        }
        if let (Some(c), true) = (colors, d >= kernel_depth) {
            let rgbw: Vec<f32> = order
                .par_iter()
                .flat_map_iter(|o| {
                    let [r, g, b] = c[o.2 as usize];
                    [r as f32, g as f32, b as f32, 1.0]
                })
                .collect();
            let here = node_samples.gather(&rgbw, 4);
            color_nodes = if d == kernel_depth {
                here
            } else {
                // Where no sample is near at this level, the coarser level's colour shows through.
                let coarse = level.prolong_from(level_at(d - 1), &color_nodes, 4);
                here.par_iter()
                    .zip(&coarse)
                    .map(|(a, b)| a + 0.01 * b)
                    .collect()
            };
        }
        if d == depth {
            if colors.is_some() {
                fill_empty_colors(level, &mut color_nodes);
            }
            finest_stencil = Some(stencil);
        }
        times.setup_s += t_fields.elapsed().as_secs_f64();
    }

    let t_extract = Instant::now();
    let finest = level_at(depth);
    let Some(stencil) = finest_stencil else {
        return Err(MeshError::InvalidInput("no level was solved".to_string()));
    };
    let at_samples = stencil.interpolate(&chi);
    let iso = at_samples.iter().map(|&v| v as f64).sum::<f64>() / num_samples as f64;
    report.iso_value = iso;
    let value_nodes: Vec<f32> = density_nodes
        .par_iter()
        .map(|&c| (kernel_depth as f64 + log4(c as f64)) as f32)
        .collect();
    let mut raw = extract::extract(
        finest,
        &extract::NodeFields {
            chi: &chi,
            iso: iso as f32,
            value: &value_nodes,
            color: colors.map(|_| color_nodes.as_slice()),
        },
    );
    times.extract_s = t_extract.elapsed().as_secs_f64();

    let t_finish = Instant::now();
    raw.compact();
    report.untrimmed_faces = raw.faces.len();
    report.untrimmed_vertices = raw.positions.len();
    if !raw.values.is_empty() {
        let mut v = raw.values.clone();
        let mid = v.len() / 2;
        let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
        report.density_median = *m as f64;
    }
    report.trim_applied = options.trim.min(report.density_median - 0.5).max(0.0);
    if report.trim_applied > 0.0 {
        raw.trim(report.trim_applied as f32);
        if options.trim_island_ratio > 0.0 {
            raw.remove_small_pieces(options.trim_island_ratio);
        }
        raw.compact();
    }
    let world: Vec<[f64; 3]> = raw
        .positions
        .par_iter()
        .map(|u| [0, 1, 2].map(|a| origin[a] + size * u[a]))
        .collect();
    let normals_out = vertex_normals(&world, &raw.faces);
    let mesh = TriangleMesh {
        positions: world,
        normals: Some(normals_out),
        colors: raw.colors,
        faces: raw.faces,
    };
    times.finish_s = t_finish.elapsed().as_secs_f64();
    times.total_s = start.elapsed().as_secs_f64();
    report.times_s = times;
    Ok((mesh, report))
}

/// Gives nodes that no sample reached the mean colour of their neighbours (two sweeps), so that a
/// vertex between such nodes still gets a nearby sample's colour.
fn fill_empty_colors(level: &Level, rgbw: &mut [f32]) {
    for _ in 0..2 {
        let filled: Vec<[f32; 4]> = (0..level.num_nodes)
            .into_par_iter()
            .map(|n| {
                let own = [0, 1, 2, 3].map(|k| rgbw[n * 4 + k]);
                if own[3] > 0.0 {
                    return own;
                }
                let mut acc = [0.0f32; 4];
                for &m in &level.neighbors[n] {
                    if m == grid::NONE {
                        continue;
                    }
                    let m = m as usize;
                    let w = rgbw[m * 4 + 3];
                    if w > 0.0 {
                        // Normalised so each neighbour counts once, however many samples it saw.
                        for k in 0..4 {
                            acc[k] += rgbw[m * 4 + k] / w;
                        }
                    }
                }
                acc
            })
            .collect();
        for (dst, src) in rgbw.chunks_mut(4).zip(filled) {
            dst.copy_from_slice(&src);
        }
    }
}

#[cfg(test)]
mod tests;
