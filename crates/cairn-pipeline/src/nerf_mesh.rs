//! A coloured mesh from a trained radiance field: the density sampled on a grid over the scene's box,
//! marching cubes at a density threshold, each vertex coloured by the field seen from outside along its
//! normal (`cairn nerf mesh`).

use std::path::Path;
use std::time::Instant;

use cairn_core::{Progress, Stage};
use cairn_io::mesh::TriangleMesh;
use cairn_mesh::marching_cubes::marching_cubes;
use cairn_mesh::topology::{Topology, topology};
use serde::Serialize;

use crate::PipelineError;
use crate::nerf::engine_for_rendering;

/// Options of [`nerf_mesh`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NerfMeshOptions {
    /// Grid points per axis. Default 256.
    pub resolution: usize,
    /// The density (per scene unit) that is the surface. Default 25: torch-ngp's and most NeRF mesh
    /// extractors' choice, where a few samples of the trained step length make a ray opaque.
    pub density_threshold: f32,
    /// Half-size of the box `[-b, b]³` sampled; `None`: the field's scene bound.
    pub bound: Option<f32>,
}

impl Default for NerfMeshOptions {
    fn default() -> Self {
        Self {
            resolution: 256,
            density_threshold: 25.0,
            bound: None,
        }
    }
}

impl NerfMeshOptions {
    pub fn validate(&self) -> Result<(), PipelineError> {
        if !(8..=2048).contains(&self.resolution) {
            return Err(PipelineError::InvalidOption {
                name: "resolution",
                reason: format!("{} is outside 8..=2048", self.resolution),
            });
        }
        if !(self.density_threshold.is_finite() && self.density_threshold > 0.0) {
            return Err(PipelineError::InvalidOption {
                name: "density_threshold",
                reason: "must be positive".into(),
            });
        }
        if self.bound.is_some_and(|b| !(b.is_finite() && b > 0.0)) {
            return Err(PipelineError::InvalidOption {
                name: "bound",
                reason: "must be positive".into(),
            });
        }
        Ok(())
    }
}

/// What [`nerf_mesh`] did.
#[derive(Clone, Debug, Serialize)]
pub struct NerfMeshReport {
    pub resolution: usize,
    pub bound: f32,
    pub density_threshold: f32,
    /// Share of grid points denser than the threshold.
    pub occupied_fraction: f64,
    pub vertices: usize,
    pub faces: usize,
    pub topology: Topology,
    pub seconds: f64,
}

impl std::fmt::Display for NerfMeshReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "nerf mesh: {}³ grid over [-{b}, {b}]³, density {} ({:.2} % inside): {} vertices, {} faces, {} components in {:.1} s",
            self.resolution,
            self.density_threshold,
            100.0 * self.occupied_fraction,
            self.vertices,
            self.faces,
            self.topology.components,
            self.seconds,
            b = self.bound,
        )
    }
}

/// The surface of the field in `checkpoint` (see the module docs). Reports [`Stage::Meshing`], one unit
/// per grid slice.
pub fn nerf_mesh(
    checkpoint: &Path,
    options: &NerfMeshOptions,
    progress: &dyn Progress,
) -> Result<(TriangleMesh, NerfMeshReport), PipelineError> {
    options.validate()?;
    let start = Instant::now();
    let (engine, _) = engine_for_rendering(checkpoint, None, None)?;
    let bound = options.bound.unwrap_or_else(|| engine.scene_bound());
    let n = options.resolution;
    let voxel = 2.0 * bound as f64 / (n - 1) as f64;
    let coord = |i: usize| (-(bound as f64) + i as f64 * voxel) as f32;
    let mut density = vec![0.0f32; n * n * n];
    let mut slice: Vec<[f32; 3]> = Vec::with_capacity(n * n);
    let up = vec![[0.0f32, 0.0, 1.0]; n * n];
    progress.begin(Stage::Meshing, n as u64);
    for z in 0..n {
        slice.clear();
        for y in 0..n {
            for x in 0..n {
                slice.push([coord(x), coord(y), coord(z)]);
            }
        }
        let (sigma, _) = engine.query(&slice, &up);
        density[z * n * n..(z + 1) * n * n].copy_from_slice(&sigma);
        progress.advance_to(z as u64 + 1);
    }
    progress.end();
    let inside = density
        .iter()
        .filter(|&&d| d > options.density_threshold)
        .count();
    let origin = [-(bound as f64); 3];
    let mut mesh = marching_cubes(
        &density,
        [n, n, n],
        origin,
        voxel,
        options.density_threshold,
    );
    // Marching cubes orients faces toward decreasing density: outward, away from the matter.
    let normals = mesh.vertex_normals();
    let positions: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.map(|v| v as f32)).collect();
    // Seen from outside: looking along the inward normal.
    let dirs: Vec<[f32; 3]> = normals
        .iter()
        .map(|n| {
            if n.iter().all(|&v| v == 0.0) {
                [0.0, 0.0, 1.0]
            } else {
                n.map(|v| -v)
            }
        })
        .collect();
    let (_, rgb) = engine.query(&positions, &dirs);
    mesh.colors = Some(
        rgb.iter()
            .map(|c| c.map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8))
            .collect(),
    );
    mesh.normals = Some(normals);
    let report = NerfMeshReport {
        resolution: n,
        bound,
        density_threshold: options.density_threshold,
        occupied_fraction: inside as f64 / density.len() as f64,
        vertices: mesh.num_vertices(),
        faces: mesh.num_faces(),
        topology: topology(&mesh.faces, mesh.num_vertices()),
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((mesh, report))
}

/// [`nerf_mesh`] written to `out` as a coloured PLY mesh; a field with no surface at the threshold is an
/// error ([`PipelineError::NoSurface`]) and writes nothing.
pub fn write_nerf_mesh(
    checkpoint: &Path,
    out: &Path,
    options: &NerfMeshOptions,
    progress: &dyn Progress,
) -> Result<NerfMeshReport, PipelineError> {
    let (mesh, report) = nerf_mesh(checkpoint, options, progress)?;
    if mesh.faces.is_empty() {
        return Err(PipelineError::NoSurface {
            report: report.to_string(),
        });
    }
    cairn_io::ply::write_mesh_ply(out, &mesh, cairn_io::ply::PlyOptions::default())?;
    Ok(report)
}
