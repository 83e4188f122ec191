//! Visibility-based meshing of a fused cloud, as COLMAP's `delaunay_mesher` and OpenMVS's
//! `ReconstructMesh` do it (Labatut, Pons & Keriven 2009, "Robust and efficient surface reconstruction
//! from range data"):
//!
//! 1. optionally thin the cloud ([`DelaunayOptions::min_point_distance`]);
//! 2. tetrahedralise the points (exact Delaunay, [`tetrahedralize`]);
//! 3. label every tetrahedron inside or outside by a minimum s-t cut of a graph whose weights come from
//!    the rays camera → point (free space in front of a seen point, matter just behind it) and from a
//!    surface-quality term ([`labatut`], [`crate::maxflow`]);
//! 4. the surface is the set of facets between inside and outside cells, oriented toward the outside;
//!    faces touching the bounding tetrahedron or with an overlong edge are dropped, and so are small
//!    connected pieces.
//!
//! Not done: Jancosek & Pajdla's weakly-supported surfaces, OpenMVS's image-space point merging (a 3-D
//! grid stands in for it), repair of non-manifold vertices or edges (the cut's surface is the
//! boundary of a set of cells, so every edge has an even number of faces, but an edge or vertex may
//! be shared by two sheets).

mod labatut;
mod tetrahedralize;

use std::collections::HashMap;
use std::time::Instant;

use crate::{MeshError, TriangleMesh};
use cairn_io::mesh::vertex_normals;
use labatut::GraphWeights;
use tetrahedralize::Tetrahedralization;

/// Options of [`delaunay_mesh`]. Defaults follow COLMAP's `DelaunayMeshing` options where they exist.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DelaunayOptions {
    /// Points closer than this (world units) to an already kept point are not inserted in the
    /// tetrahedralisation (their rays are still cast, to their own position). The cloud is visited in
    /// its order and a point is compared with the kept points of the 27 grid cells (of this size)
    /// around it, a simple 3-D stand-in for OpenMVS's merging of points that project within a few
    /// pixels. 0 keeps all points (exact duplicates are always merged). Default 0.
    pub min_point_distance: f64,
    /// A point seen in `n` images weighs `1 − exp(−n² / 2σ²)` in the graph (COLMAP's
    /// `visibility_sigma`): a larger σ lowers the influence of points seen in few images. Default 3.
    pub visibility_sigma: f64,
    /// The distance σ over which a facet's free-space weight fades out in front of a point, as a
    /// multiple of the 25th percentile of the Delaunay edge lengths (COLMAP's `distance_sigma_factor`).
    /// Larger: smoother surface, more tolerant of noise. Default 1.
    pub distance_sigma_factor: f64,
    /// Weight of Labatut's surface-quality term on every facet (COLMAP's `quality_regularization`),
    /// in units of the mean weight of one ray (unlike COLMAP, whose unit is a ray of weight 1): a
    /// facet whose circumspheres cut it at right angles costs this many average rays. Larger: smoother
    /// surface through fewer of the points. Default 1.
    pub quality_regularization: f64,
    /// Faces with an edge longer than this times the median edge length of the surface are dropped
    /// (COLMAP's `max_side_length_factor`); 0 keeps all. Default 25.
    pub max_side_length_factor: f64,
    /// Connected pieces of the surface (sharing edges) with fewer faces than this are dropped; 0 keeps
    /// all. Default 100 faces.
    pub min_component_faces: usize,
    /// Worker threads; 0 = rayon's global pool. Default 0.
    pub threads: usize,
    /// Seed of the insertion order (the output is the same for the same seed). Default 0.
    pub seed: u64,
}

impl Default for DelaunayOptions {
    fn default() -> Self {
        DelaunayOptions {
            min_point_distance: 0.0,
            visibility_sigma: 3.0,
            distance_sigma_factor: 1.0,
            quality_regularization: 1.0,
            max_side_length_factor: 25.0,
            min_component_faces: 100,
            threads: 0,
            seed: 0,
        }
    }
}

impl DelaunayOptions {
    pub fn validate(&self) -> Result<(), MeshError> {
        let check = |ok: bool, field: &'static str, message: &str| {
            if ok {
                Ok(())
            } else {
                Err(MeshError::InvalidOption {
                    field,
                    message: message.to_string(),
                })
            }
        };
        check(
            self.min_point_distance.is_finite() && self.min_point_distance >= 0.0,
            "min_point_distance",
            "must be finite and >= 0",
        )?;
        check(
            self.visibility_sigma.is_finite() && self.visibility_sigma > 0.0,
            "visibility_sigma",
            "must be finite and > 0",
        )?;
        check(
            self.distance_sigma_factor.is_finite() && self.distance_sigma_factor > 0.0,
            "distance_sigma_factor",
            "must be finite and > 0",
        )?;
        check(
            self.quality_regularization.is_finite() && self.quality_regularization >= 0.0,
            "quality_regularization",
            "must be finite and >= 0",
        )?;
        check(
            self.max_side_length_factor.is_finite() && self.max_side_length_factor >= 0.0,
            "max_side_length_factor",
            "must be finite and >= 0 (0 keeps all faces)",
        )?;
        Ok(())
    }
}

/// Seconds spent in each stage of [`delaunay_mesh`].
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DelaunayTimes {
    pub thinning_s: f64,
    pub tetrahedralization_s: f64,
    /// Walking the rays and summing their weights.
    pub visibility_s: f64,
    /// Building the graph (quality terms, edges).
    pub graph_s: f64,
    /// The max-flow.
    pub graph_cut_s: f64,
    /// Extracting, filtering and re-indexing the surface.
    pub surface_s: f64,
    pub total_s: f64,
}

/// What [`delaunay_mesh`] did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DelaunayReport {
    pub points_input: usize,
    /// Points merged into a neighbour by `min_point_distance` or because they coincide with one.
    pub points_merged: usize,
    /// Vertices of the tetrahedralisation (without the bounding ones).
    pub points_inserted: usize,
    pub tetrahedra: usize,
    /// Camera → point rays walked.
    pub rays: usize,
    /// The minimum cut's capacity.
    pub cut_capacity: f64,
    /// The distance σ of the free-space weights (world units).
    pub distance_sigma: f64,
    /// Faces dropped by `max_side_length_factor` and `min_component_faces`.
    pub faces_dropped_long: usize,
    pub faces_dropped_small_components: usize,
    pub faces: usize,
    pub vertices: usize,
    pub times_s: DelaunayTimes,
}

/// Meshes a fused cloud by Delaunay tetrahedralisation and a visibility graph cut.
///
/// `visibility[i]` lists indices into `camera_centers` of the images that saw point i (COLMAP's
/// `fused.ply.vis`). `colors`, when given, is as long as `positions` and colours the vertices. Faces are
/// counter-clockwise seen from free space (the side the cameras saw); the vertices are input points,
/// with area-weighted normals.
pub fn delaunay_mesh(
    positions: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    visibility: &[Vec<u32>],
    camera_centers: &[[f64; 3]],
    options: &DelaunayOptions,
) -> Result<(TriangleMesh, DelaunayReport), MeshError> {
    options.validate()?;
    check_input(positions, colors, visibility, camera_centers)?;
    if options.threads == 0 {
        run(positions, colors, visibility, camera_centers, options)
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(options.threads)
            .build()
            .map_err(|e| MeshError::InvalidOption {
                field: "threads",
                message: format!("cannot start the thread pool: {e}"),
            })?;
        pool.install(|| run(positions, colors, visibility, camera_centers, options))
    }
}

fn check_input(
    positions: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    visibility: &[Vec<u32>],
    camera_centers: &[[f64; 3]],
) -> Result<(), MeshError> {
    if positions.len() < 4 {
        return Err(MeshError::InvalidInput(format!(
            "{} points: a tetrahedralisation needs at least 4",
            positions.len()
        )));
    }
    if positions.len() >= (u32::MAX - 8) as usize {
        return Err(MeshError::InvalidInput(format!(
            "{} points: at most 2^32 - 9 are supported",
            positions.len()
        )));
    }
    if visibility.len() != positions.len() {
        return Err(MeshError::InvalidInput(format!(
            "{} points but {} visibility lists",
            positions.len(),
            visibility.len()
        )));
    }
    if let Some(colors) = colors
        && colors.len() != positions.len()
    {
        return Err(MeshError::InvalidInput(format!(
            "{} points but {} colours",
            positions.len(),
            colors.len()
        )));
    }
    if camera_centers.is_empty() {
        return Err(MeshError::InvalidInput(
            "no cameras: the graph cut needs the rays camera → point".to_string(),
        ));
    }
    if let Some(i) = positions
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(MeshError::InvalidInput(format!(
            "point {i} has a non-finite position"
        )));
    }
    if let Some(i) = camera_centers
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(MeshError::InvalidInput(format!(
            "camera {i} has a non-finite centre"
        )));
    }
    for (i, cameras) in visibility.iter().enumerate() {
        if let Some(&c) = cameras
            .iter()
            .find(|&&c| c as usize >= camera_centers.len())
        {
            return Err(MeshError::InvalidInput(format!(
                "point {i} is seen by camera {c}, but there are {} cameras",
                camera_centers.len()
            )));
        }
    }
    Ok(())
}

/// The indices of the points that are kept (a point closer than `distance` to an earlier kept one is
/// dropped) and, per point, the index in that list of the kept point that represents it.
fn thin(positions: &[[f64; 3]], distance: f64) -> (Vec<u32>, Vec<u32>) {
    let n = positions.len();
    if distance <= 0.0 {
        return ((0..n as u32).collect(), (0..n as u32).collect());
    }
    let mut representative = vec![0u32; n];
    let cell = |p: &[f64; 3]| {
        [
            (p[0] / distance).floor() as i64,
            (p[1] / distance).floor() as i64,
            (p[2] / distance).floor() as i64,
        ]
    };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    let mut kept = Vec::new();
    let distance_sq = distance * distance;
    for (i, p) in positions.iter().enumerate() {
        let c = cell(p);
        let mut found = None;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        for &k in list.iter() {
                            let q = &positions[k as usize];
                            let d = (p[0] - q[0]).powi(2)
                                + (p[1] - q[1]).powi(2)
                                + (p[2] - q[2]).powi(2);
                            if d < distance_sq {
                                found = Some(representative[k as usize]);
                                break 'search;
                            }
                        }
                    }
                }
            }
        }
        match found {
            Some(r) => representative[i] = r,
            None => {
                representative[i] = kept.len() as u32;
                kept.push(i as u32);
                grid.entry(c).or_default().push(i as u32);
            }
        }
    }
    (kept, representative)
}

fn run(
    positions: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    visibility: &[Vec<u32>],
    camera_centers: &[[f64; 3]],
    options: &DelaunayOptions,
) -> Result<(TriangleMesh, DelaunayReport), MeshError> {
    let total = Instant::now();
    let mut report = DelaunayReport {
        points_input: positions.len(),
        ..Default::default()
    };

    let started = Instant::now();
    let (thinned, thinned_representative) = thin(positions, options.min_point_distance);
    report.times_s.thinning_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    // The vertices are stored in insertion (BRIO) order, so that the points of neighbouring
    // tetrahedra are close in memory: the insertion is bound by memory latency.
    let thinned_positions: Vec<[f64; 3]> = thinned.iter().map(|&i| positions[i as usize]).collect();
    let order = tetrahedralize::brio_order(&thinned_positions, options.seed);
    let mut position_in_order = vec![0u32; thinned.len()];
    for (k, &j) in order.iter().enumerate() {
        position_in_order[j as usize] = k as u32;
    }
    let kept: Vec<u32> = order.iter().map(|&j| thinned[j as usize]).collect();
    let representative: Vec<u32> = thinned_representative
        .iter()
        .map(|&j| position_in_order[j as usize])
        .collect();
    drop(thinned_positions);
    let kept_positions: Vec<[f64; 3]> = kept.iter().map(|&i| positions[i as usize]).collect();
    let mut tri = Tetrahedralization::new(&kept_positions, camera_centers);
    let vertex_of_kept = tri.insert_in_order();
    let mut vertex_rank = vec![u32::MAX; kept_positions.len()];
    for (rank, &v) in tetrahedralize::morton_order(&kept_positions)
        .iter()
        .enumerate()
    {
        vertex_rank[v as usize] = rank as u32;
    }
    tri.sort_tets(&vertex_rank);
    report.times_s.tetrahedralization_s = started.elapsed().as_secs_f64();

    // Per input point, the vertex that represents it: itself, the copy inserted first, or the kept
    // point it was merged into.
    let point_vertex: Vec<u32> = representative
        .iter()
        .map(|&k| vertex_of_kept[k as usize])
        .collect();
    let distinct = vertex_of_kept
        .iter()
        .enumerate()
        .filter(|&(k, &v)| v == k as u32)
        .count();
    report.points_merged = positions.len() - distinct;
    report.points_inserted = positions.len() - report.points_merged;
    report.tetrahedra = tri.num_live();
    if report.points_inserted < 4 {
        return Err(MeshError::InvalidInput(format!(
            "{} distinct points: a tetrahedralisation needs at least 4",
            report.points_inserted
        )));
    }

    let distance_sigma = options.distance_sigma_factor * edge_length_percentile(&tri, 0.25);
    report.distance_sigma = distance_sigma;
    let cut = labatut::label_cells(
        &tri,
        &labatut::Rays {
            positions,
            vertex: &point_vertex,
            visibility,
            camera_centers,
        },
        GraphWeights {
            visibility_sigma: options.visibility_sigma,
            distance_sigma: distance_sigma.max(1e-300),
            quality_regularization: options.quality_regularization,
        },
    );
    report.rays = cut.rays;
    report.cut_capacity = cut.flow;
    report.times_s.visibility_s = cut.visibility_s;
    report.times_s.graph_s = cut.graph_s;
    report.times_s.graph_cut_s = cut.cut_s;

    let started = Instant::now();
    let mut faces = labatut::surface_facets(&tri, &cut.inside);
    drop(cut);
    if options.max_side_length_factor > 0.0 {
        let before = faces.len();
        drop_long_faces(&tri.points, &mut faces, options.max_side_length_factor);
        report.faces_dropped_long = before - faces.len();
    }
    if options.min_component_faces > 0 {
        let before = faces.len();
        drop_small_components(&mut faces, options.min_component_faces);
        report.faces_dropped_small_components = before - faces.len();
    }

    // Compact re-indexing: vertex index into `kept`, then into the original cloud.
    let mut new_index = vec![u32::MAX; kept.len()];
    let mut mesh_positions = Vec::new();
    let mut mesh_colors = colors.map(|_| Vec::new());
    for face in &mut faces {
        for v in face.iter_mut() {
            let slot = &mut new_index[*v as usize];
            if *slot == u32::MAX {
                *slot = mesh_positions.len() as u32;
                let original = kept[*v as usize] as usize;
                mesh_positions.push(positions[original]);
                if let (Some(out), Some(colors)) = (mesh_colors.as_mut(), colors) {
                    out.push(colors[original]);
                }
            }
            *v = *slot;
        }
    }
    let normals = vertex_normals(&mesh_positions, &faces);
    report.faces = faces.len();
    report.vertices = mesh_positions.len();
    report.times_s.surface_s = started.elapsed().as_secs_f64();
    report.times_s.total_s = total.elapsed().as_secs_f64();
    Ok((
        TriangleMesh {
            positions: mesh_positions,
            normals: Some(normals),
            colors: mesh_colors,
            faces,
        },
        report,
    ))
}

/// The `fraction` quantile of the lengths of the Delaunay edges between input points (each edge is
/// seen from several tetrahedra, which weights it by its number of tetrahedra: fine for a scale).
fn edge_length_percentile(tri: &Tetrahedralization, fraction: f64) -> f64 {
    let stride = (tri.cells.len() / 200_000).max(1);
    let mut lengths = Vec::new();
    for t in (0..tri.cells.len()).step_by(stride) {
        if !tri.is_live(t) {
            continue;
        }
        let v = tri.cells[t].vertices;
        for i in 0..4 {
            for j in i + 1..4 {
                if tri.is_bounding_vertex(v[i]) || tri.is_bounding_vertex(v[j]) {
                    continue;
                }
                let a = &tri.points[v[i] as usize];
                let b = &tri.points[v[j] as usize];
                lengths.push(
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt(),
                );
            }
        }
    }
    if lengths.is_empty() {
        return 1.0;
    }
    let k = ((lengths.len() - 1) as f64 * fraction) as usize;
    let (_, value, _) = lengths.select_nth_unstable_by(k, f64::total_cmp);
    *value
}

fn face_max_edge(points: &[[f64; 3]], f: &[u32; 3]) -> f64 {
    let d = |a: u32, b: u32| {
        let (p, q) = (&points[a as usize], &points[b as usize]);
        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
    };
    d(f[0], f[1]).max(d(f[1], f[2])).max(d(f[2], f[0])).sqrt()
}

/// Drops the faces with an edge longer than `factor` × the median edge length (over all face edges).
fn drop_long_faces(points: &[[f64; 3]], faces: &mut Vec<[u32; 3]>, factor: f64) {
    if faces.is_empty() {
        return;
    }
    let mut lengths: Vec<f64> = Vec::with_capacity(3 * faces.len());
    for f in faces.iter() {
        for k in 0..3 {
            let (p, q) = (&points[f[k] as usize], &points[f[(k + 1) % 3] as usize]);
            lengths.push(
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt(),
            );
        }
    }
    let mid = lengths.len() / 2;
    let (_, median, _) = lengths.select_nth_unstable_by(mid, f64::total_cmp);
    let limit = factor * *median;
    faces.retain(|f| face_max_edge(points, f) <= limit);
}

/// Drops the connected pieces (faces linked through shared edges) with fewer than `min_faces` faces.
fn drop_small_components(faces: &mut Vec<[u32; 3]>, min_faces: usize) {
    let n = faces.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let up = parent[parent[x as usize] as usize];
            parent[x as usize] = up;
            x = up;
        }
        x
    }
    let mut edges: Vec<(u64, u32)> = Vec::with_capacity(3 * n);
    for (i, f) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            edges.push(((u64::from(a.min(b)) << 32) | u64::from(a.max(b)), i as u32));
        }
    }
    edges.sort_unstable();
    for pair in edges.windows(2) {
        if pair[0].0 == pair[1].0 {
            let (a, b) = (find(&mut parent, pair[0].1), find(&mut parent, pair[1].1));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut size = vec![0usize; n];
    let roots: Vec<u32> = (0..n as u32).map(|i| find(&mut parent, i)).collect();
    for &r in &roots {
        size[r as usize] += 1;
    }
    let mut i = 0;
    faces.retain(|_| {
        let keep = size[roots[i] as usize] >= min_faces;
        i += 1;
        keep
    });
}

#[cfg(test)]
mod tests;
