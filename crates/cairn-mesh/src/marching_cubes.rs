//! Marching cubes: the case table (generated here, at first use, from the cube's geometry) and a
//! dense-grid extractor.
//!
//! Conventions shared by every extractor in this crate:
//! - a corner is *inside* when its value is strictly greater than the iso-value (NaN counts as outside);
//! - triangles are counter-clockwise seen from outside, so their normals point toward decreasing value
//!   (for an indicator or a density, away from the solid);
//! - a cube face with two inside corners on one diagonal and two outside corners on the other (an
//!   ambiguous face) is cut so that the inside corners are separated. The rule depends on the face's four
//!   corners only, so the two cells that share a face cut it the same way and the surface has no cracks;
//! - every polygon of a case is triangulated without creating an edge that a neighbouring cell could also
//!   create (a fan whose diagonals do not both end on one cube face, or else a fan around a new centre
//!   vertex), so a closed iso-surface gives a mesh in which every edge is in exactly two triangles.

use crate::TriangleMesh;
use cairn_io::mesh::vertex_normals;
use std::sync::OnceLock;

/// Cube corners are numbered by their bits: x = bit 0, y = bit 1, z = bit 2.
/// Edge `e` runs along axis `e / 4` from corner `EDGE_CORNERS[e].0` (the lower one) to `.1`.
pub(crate) const EDGE_CORNERS: [(u8, u8); 12] = {
    let mut table = [(0u8, 0u8); 12];
    let mut e = 0;
    while e < 12 {
        let axis = e / 4;
        let j = (e % 4) as u8;
        let c0 = match axis {
            0 => ((j & 1) << 1) | ((j >> 1) << 2),
            1 => (j & 1) | ((j >> 1) << 2),
            _ => j,
        };
        table[e] = (c0, c0 | (1 << axis));
        e += 1;
    }
    table
};

/// How one polygon of a case becomes triangles.
#[derive(Clone, Debug)]
pub(crate) enum Triangulation {
    /// A fan from the polygon's vertex `start`.
    Fan(u8),
    /// A fan around a new vertex at the mean of the polygon's vertices.
    Centre,
}

/// One closed polygon of a case: the cube edges its vertices lie on, in order (counter-clockwise seen
/// from outside the surface).
#[derive(Clone, Debug)]
pub(crate) struct Polygon {
    pub edges: Vec<u8>,
    pub triangulation: Triangulation,
}

/// Per case (bit `c` set = corner `c` inside), its polygons.
pub(crate) fn case_table() -> &'static [Vec<Polygon>] {
    static TABLE: OnceLock<Vec<Vec<Polygon>>> = OnceLock::new();
    TABLE.get_or_init(|| (0..256).map(|case| case_polygons(case as u8)).collect())
}

/// The edge joining two corners.
fn edge_between(a: u8, b: u8) -> u8 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    EDGE_CORNERS
        .iter()
        .position(|&(c0, c1)| c0 == lo && c1 == hi)
        .unwrap_or(0) as u8
}

/// The six faces, each as four corners counter-clockwise seen from outside the cube.
fn faces() -> [[u8; 4]; 6] {
    let mut out = [[0u8; 4]; 6];
    for axis in 0..3 {
        let u = (axis + 1) % 3;
        let v = (axis + 2) % 3;
        for side in 0..2u8 {
            // (u, v) counter-clockwise seen from +axis, since u × v = axis for cyclic axes.
            let cycle = [(0, 0), (1, 0), (1, 1), (0, 1)];
            let mut corners = cycle.map(|(cu, cv)| (side << axis) | (cu << u) | (cv << v));
            if side == 0 {
                corners.reverse();
            }
            out[axis * 2 + side as usize] = corners;
        }
    }
    out
}

fn case_polygons(case: u8) -> Vec<Polygon> {
    let inside = |c: u8| case & (1 << c) != 0;
    let faces = faces();
    // Which faces each edge lies on, to know whether a diagonal could be shared with a neighbour.
    let mut edge_faces = [[0usize; 2]; 12];
    let mut edge_face_count = [0usize; 12];
    for (f, corners) in faces.iter().enumerate() {
        for k in 0..4 {
            let e = edge_between(corners[k], corners[(k + 1) % 4]) as usize;
            edge_faces[e][edge_face_count[e]] = f;
            edge_face_count[e] += 1;
        }
    }
    let share_face = |a: u8, b: u8| {
        edge_faces[a as usize]
            .iter()
            .any(|f| edge_faces[b as usize].contains(f))
    };
    // Directed segments on each face, from the edge where the boundary walk enters the inside to the
    // next edge where it leaves: this cuts every inside corner off separately on an ambiguous face.
    let mut next = [u8::MAX; 12];
    for corners in &faces {
        let edges: Vec<u8> = (0..4)
            .map(|k| edge_between(corners[k], corners[(k + 1) % 4]))
            .collect();
        for k in 0..4 {
            let enters = !inside(corners[k]) && inside(corners[(k + 1) % 4]);
            if !enters {
                continue;
            }
            for step in 1..4 {
                let j = (k + step) % 4;
                if inside(corners[j]) && !inside(corners[(j + 1) % 4]) {
                    next[edges[k] as usize] = edges[j];
                    break;
                }
            }
        }
    }
    let mut used = [false; 12];
    let mut polygons = Vec::new();
    for start in 0..12u8 {
        if used[start as usize] || next[start as usize] == u8::MAX {
            continue;
        }
        let mut edges = Vec::new();
        let mut e = start;
        while !used[e as usize] {
            used[e as usize] = true;
            edges.push(e);
            e = next[e as usize];
        }
        let n = edges.len();
        let triangulation = if n == 3 {
            Triangulation::Fan(0)
        } else {
            (0..n)
                .find(|&s| (2..n - 1).all(|k| !share_face(edges[s], edges[(s + k) % n])))
                .map(|s| Triangulation::Fan(s as u8))
                .unwrap_or(Triangulation::Centre)
        };
        polygons.push(Polygon {
            edges,
            triangulation,
        });
    }
    polygons
}

/// Writes the triangles of one cell. `vertex_of_edge` gives the mesh vertex on a cube edge; `centre`
/// makes the centre vertex of a polygon (given its vertices) and returns its index.
#[inline]
pub(crate) fn emit_cell(
    case: u8,
    vertex_of_edge: impl Fn(u8) -> u32,
    mut centre: impl FnMut(&[u32]) -> u32,
    triangles: &mut Vec<[u32; 3]>,
) {
    for polygon in &case_table()[case as usize] {
        let mut ring = [0u32; 12];
        let n = polygon.edges.len();
        for (slot, &e) in ring.iter_mut().zip(&polygon.edges) {
            *slot = vertex_of_edge(e);
        }
        match polygon.triangulation {
            Triangulation::Fan(start) => {
                let s = start as usize;
                for k in 1..n - 1 {
                    triangles.push([ring[s], ring[(s + k) % n], ring[(s + k + 1) % n]]);
                }
            }
            Triangulation::Centre => {
                let c = centre(&ring[..n]);
                for k in 0..n {
                    triangles.push([c, ring[k], ring[(k + 1) % n]]);
                }
            }
        }
    }
}

/// The iso-surface `value = iso` of a dense grid.
///
/// `values` holds `dims[0] × dims[1] × dims[2]` samples, x fastest; sample `(i, j, k)` sits at
/// `origin + voxel_size · (i, j, k)`. Vertices are welded (one per crossed grid edge, placed by linear
/// interpolation), faces are counter-clockwise seen from the low-value side, so face and vertex normals
/// point toward decreasing value (out of a density's solid). Values above `iso` are inside; NaN is outside.
/// The mesh is closed where the surface does not reach the grid's border. Vertex normals are the
/// area-weighted face normals; no colours.
pub fn marching_cubes(
    values: &[f32],
    dims: [usize; 3],
    origin: [f64; 3],
    voxel_size: f64,
    iso: f32,
) -> TriangleMesh {
    let [nx, ny, nz] = dims;
    if nx < 2 || ny < 2 || nz < 2 || values.len() != nx * ny * nz {
        return TriangleMesh::default();
    }
    let inside = |v: f32| v > iso;
    let slice = nx * ny;
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    // Vertex ids of the edges leaving each node of two consecutive z-slices (x, y, z edges).
    let mut ids_low = vec![[u32::MAX; 3]; slice];
    let mut ids_high = vec![[u32::MAX; 3]; slice];
    let make_slice = |k: usize, ids: &mut [[u32; 3]], positions: &mut Vec<[f64; 3]>| {
        for j in 0..ny {
            for i in 0..nx {
                let n = i + nx * (j + ny * k);
                let v0 = values[n];
                let mut slot = [u32::MAX; 3];
                for (axis, s) in slot.iter_mut().enumerate() {
                    let (ok, m) = match axis {
                        0 => (i + 1 < nx, n + 1),
                        1 => (j + 1 < ny, n + nx),
                        _ => (k + 1 < nz, n + slice),
                    };
                    if !ok {
                        continue;
                    }
                    let v1 = values[m];
                    if inside(v0) == inside(v1) {
                        continue;
                    }
                    let t = crossing(v0, v1, iso);
                    let mut p = [
                        origin[0] + voxel_size * i as f64,
                        origin[1] + voxel_size * j as f64,
                        origin[2] + voxel_size * k as f64,
                    ];
                    p[axis] += voxel_size * t;
                    *s = positions.len() as u32;
                    positions.push(p);
                }
                ids[i + nx * j] = slot;
            }
        }
    };
    make_slice(0, &mut ids_low, &mut positions);
    for k in 0..nz - 1 {
        make_slice(k + 1, &mut ids_high, &mut positions);
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let mut case = 0u8;
                for c in 0..8 {
                    let (di, dj, dk) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                    if inside(values[(i + di) + nx * ((j + dj) + ny * (k + dk))]) {
                        case |= 1 << c;
                    }
                }
                if case == 0 || case == 255 {
                    continue;
                }
                let vertex_of_edge = |e: u8| {
                    let (c0, _) = EDGE_CORNERS[e as usize];
                    let axis = (e / 4) as usize;
                    let (di, dj, dk) = (
                        (c0 & 1) as usize,
                        ((c0 >> 1) & 1) as usize,
                        ((c0 >> 2) & 1) as usize,
                    );
                    let ids = if dk == 0 { &ids_low } else { &ids_high };
                    ids[(i + di) + nx * (j + dj)][axis]
                };
                emit_cell(
                    case,
                    vertex_of_edge,
                    |ring| {
                        let mut c = [0.0; 3];
                        for &v in ring {
                            let p = positions[v as usize];
                            for a in 0..3 {
                                c[a] += p[a] / ring.len() as f64;
                            }
                        }
                        positions.push(c);
                        positions.len() as u32 - 1
                    },
                    &mut faces,
                );
            }
        }
        std::mem::swap(&mut ids_low, &mut ids_high);
    }
    let normals = vertex_normals(&positions, &faces);
    TriangleMesh {
        positions,
        normals: Some(normals),
        colors: None,
        faces,
    }
}

/// Where along an edge from value `v0` to `v1` the iso-value is crossed, in [0, 1].
#[inline]
pub(crate) fn crossing(v0: f32, v1: f32, iso: f32) -> f64 {
    let d = v1 as f64 - v0 as f64;
    if !d.is_finite() || d.abs() < 1e-30 {
        return 0.5;
    }
    ((iso as f64 - v0 as f64) / d).clamp(0.0, 1.0)
}

/// Test helpers shared with the Poisson tests.
#[cfg(test)]
pub(crate) mod check {
    use std::collections::HashMap;

    /// The number of edges that are not in exactly two faces, and of edges used twice in the same
    /// direction (inconsistent orientation).
    pub fn edge_defects(faces: &[[u32; 3]]) -> (usize, usize) {
        let mut count: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
        for f in faces {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                let e = count.entry(key).or_insert((0, 0));
                if a < b {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        let not_two = count.values().filter(|(p, q)| p + q != 2).count();
        let misoriented = count.values().filter(|(p, q)| *p > 1 || *q > 1).count();
        (not_two, misoriented)
    }
}

#[cfg(test)]
mod tests {
    use super::check::edge_defects;
    use super::*;

    #[test]
    fn every_case_closes_its_polygons() {
        for (case, polygons) in case_table().iter().enumerate() {
            let crossed: usize = EDGE_CORNERS
                .iter()
                .filter(|&&(a, b)| ((case >> a) & 1) != ((case >> b) & 1))
                .count();
            let used: usize = polygons.iter().map(|p| p.edges.len()).sum();
            assert_eq!(crossed, used, "case {case}");
            assert!(polygons.iter().all(|p| p.edges.len() >= 3));
        }
    }

    fn sphere_grid(n: usize, centre: [f64; 3], radius: f64) -> (Vec<f32>, f64) {
        let voxel = 1.0 / (n - 1) as f64;
        let mut values = Vec::with_capacity(n * n * n);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let p = [i as f64 * voxel, j as f64 * voxel, k as f64 * voxel];
                    let d = ((p[0] - centre[0]).powi(2)
                        + (p[1] - centre[1]).powi(2)
                        + (p[2] - centre[2]).powi(2))
                    .sqrt();
                    // Inside (high) at the centre, like a density.
                    values.push((radius - d) as f32);
                }
            }
        }
        (values, voxel)
    }

    #[test]
    fn sphere_field_gives_a_closed_outward_sphere() {
        let n = 48;
        let centre = [0.48, 0.51, 0.5];
        let radius = 0.31;
        let (values, voxel) = sphere_grid(n, centre, radius);
        let mesh = marching_cubes(&values, [n, n, n], [0.0; 3], voxel, 0.0);
        assert!(mesh.check().is_ok());
        assert!(mesh.num_faces() > 1000);
        let (not_two, misoriented) = edge_defects(&mesh.faces);
        assert_eq!((not_two, misoriented), (0, 0));
        let mut max_err: f64 = 0.0;
        for p in &mesh.positions {
            let d = ((p[0] - centre[0]).powi(2)
                + (p[1] - centre[1]).powi(2)
                + (p[2] - centre[2]).powi(2))
            .sqrt();
            max_err = max_err.max((d - radius).abs());
        }
        // Linear interpolation of an exact distance is within a small fraction of a voxel.
        assert!(max_err < 0.1 * voxel, "max error {max_err}");
        let normals = mesh.normals.as_ref().unwrap();
        for (p, nrm) in mesh.positions.iter().zip(normals) {
            let r = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            let dot = r[0] * nrm[0] as f64 + r[1] * nrm[1] as f64 + r[2] * nrm[2] as f64;
            assert!(dot > 0.0, "inward normal at {p:?}");
        }
    }

    #[test]
    fn noisy_field_still_gives_an_edge_manifold_mesh() {
        // A random field exercises every ambiguous case; the mesh must stay edge-manifold and oriented
        // wherever it does not touch the border.
        let n = 20;
        let mut state = 12345u64;
        let mut values = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let border =
                        i == 0 || j == 0 || k == 0 || i == n - 1 || j == n - 1 || k == n - 1;
                    let v = if border {
                        -1.0
                    } else {
                        ((state >> 33) as f32 / (1u64 << 31) as f32) - 0.5
                    };
                    values.push(v);
                }
            }
        }
        let mesh = marching_cubes(&values, [n, n, n], [0.0; 3], 1.0, 0.0);
        assert!(mesh.num_faces() > 1000);
        assert_eq!(edge_defects(&mesh.faces), (0, 0));
    }

    #[test]
    fn degenerate_grids_give_an_empty_mesh() {
        assert_eq!(
            marching_cubes(&[1.0; 8], [2, 2, 3], [0.0; 3], 1.0, 0.0).num_faces(),
            0
        );
        assert_eq!(
            marching_cubes(&[1.0; 4], [1, 2, 2], [0.0; 3], 1.0, 0.0).num_faces(),
            0
        );
    }
}
