//! The iso-surface of the finest level by marching cubes over the band's cells, welded through one vertex
//! per crossed grid edge; trimming by density.

use super::grid::{Level, NONE};
use crate::marching_cubes::{EDGE_CORNERS, crossing, emit_cell};
use rayon::prelude::*;

/// Vertices in the unit cube with their density value and colour, and faces.
pub(crate) struct RawMesh {
    pub positions: Vec<[f64; 3]>,
    pub values: Vec<f32>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub faces: Vec<[u32; 3]>,
}

/// Per-node fields the vertices interpolate.
pub(crate) struct NodeFields<'a> {
    pub chi: &'a [f32],
    pub iso: f32,
    /// Density value (an octree depth estimate) per node.
    pub value: &'a [f32],
    /// Colour sums and weight per node (r, g, b, w), if colours are carried.
    pub color: Option<&'a [f32]>,
}

const CENTRE_FLAG: u32 = 1 << 31;

fn color_of(acc: [f32; 4]) -> [u8; 3] {
    if acc[3] <= 0.0 {
        return [128; 3];
    }
    [0, 1, 2].map(|k| (acc[k] / acc[3]).round().clamp(0.0, 255.0) as u8)
}

pub(crate) fn extract(level: &Level, fields: &NodeFields) -> RawMesh {
    let chi = fields.chi;
    let iso = fields.iso;
    let inside = |n: usize| chi[n] > iso;
    let n_nodes = level.num_nodes;
    // Which of a node's +x, +y, +z edges are crossed.
    let masks: Vec<u8> = (0..n_nodes)
        .into_par_iter()
        .map(|n| {
            let nb = &level.neighbors[n];
            let mut mask = 0u8;
            for axis in 0..3 {
                let m = nb[2 * axis + 1];
                if m != NONE && inside(n) != inside(m as usize) {
                    mask |= 1 << axis;
                }
            }
            mask
        })
        .collect();
    let mut base = vec![0u32; n_nodes];
    let mut total = 0u32;
    for (b, m) in base.iter_mut().zip(&masks) {
        *b = total;
        total += m.count_ones();
    }
    let res = level.res as f64;
    let color = fields.color;
    let vertices: Vec<([f64; 3], f32, [u8; 3])> = (0..level.num_rows())
        .into_par_iter()
        .flat_map_iter(|r| {
            let key = level.row_keys[r];
            let (y, z) = ((key & 0xffff_ffff) as u32, (key >> 32) as u32);
            let mut out = Vec::new();
            for run in level.row_runs(r) {
                for x in run.x0..run.x1 {
                    let n = (run.base + (x - run.x0)) as usize;
                    let mask = masks[n];
                    if mask == 0 {
                        continue;
                    }
                    for axis in 0..3 {
                        if mask & (1 << axis) == 0 {
                            continue;
                        }
                        let m = level.neighbors[n][2 * axis + 1] as usize;
                        let t = crossing(chi[n], chi[m], iso);
                        let mut p = [x as f64, y as f64, z as f64];
                        p[axis] += t;
                        let p = p.map(|v| v / res);
                        let tf = t as f32;
                        let value = fields.value[n] * (1.0 - tf) + fields.value[m] * tf;
                        let rgb = match color {
                            Some(c) => {
                                let mut acc = [0.0f32; 4];
                                for (k, a) in acc.iter_mut().enumerate() {
                                    *a = c[n * 4 + k] * (1.0 - tf) + c[m * 4 + k] * tf;
                                }
                                color_of(acc)
                            }
                            None => [0; 3],
                        };
                        out.push((p, value, rgb));
                    }
                }
            }
            out
        })
        .collect();
    let mut positions: Vec<[f64; 3]> = Vec::with_capacity(vertices.len() + vertices.len() / 64);
    let mut values: Vec<f32> = Vec::with_capacity(positions.capacity());
    let mut colors: Vec<[u8; 3]> = Vec::with_capacity(positions.capacity());
    for (p, v, c) in vertices {
        positions.push(p);
        values.push(v);
        colors.push(c);
    }

    let vertex_of = |node: u32, axis: usize| -> u32 {
        let mask = masks[node as usize];
        base[node as usize] + (mask & ((1u8 << axis) - 1)).count_ones()
    };
    let rows: Vec<usize> = (0..level.num_rows()).collect();
    type Centre = ([f64; 3], f32, [u8; 3]);
    let chunks: Vec<(Vec<[u32; 3]>, Vec<Centre>)> = rows
        .par_chunks(64)
        .map(|rows| {
            let mut tris = Vec::new();
            let mut centres: Vec<Centre> = Vec::new();
            for &r in rows {
                for run in level.row_runs(r) {
                    for x in run.x0..run.x1.saturating_sub(1) {
                        let n000 = run.base + (x - run.x0);
                        let corners = level.cell_corners_from(n000);
                        if corners.contains(&NONE) {
                            continue;
                        }
                        let mut case = 0u8;
                        for (c, &n) in corners.iter().enumerate() {
                            if inside(n as usize) {
                                case |= 1 << c;
                            }
                        }
                        if case == 0 || case == 255 {
                            continue;
                        }
                        emit_cell(
                            case,
                            |e| {
                                let (c0, _) = EDGE_CORNERS[e as usize];
                                vertex_of(corners[c0 as usize], (e / 4) as usize)
                            },
                            |ring| {
                                let k = ring.len() as f64;
                                let mut p = [0.0f64; 3];
                                let mut v = 0.0f32;
                                let mut c = [0.0f64; 3];
                                for &i in ring {
                                    let i = i as usize;
                                    for a in 0..3 {
                                        p[a] += positions[i][a] / k;
                                        c[a] += colors[i][a] as f64 / k;
                                    }
                                    v += values[i] / k as f32;
                                }
                                centres.push((p, v, c.map(|x| x.round() as u8)));
                                CENTRE_FLAG | (centres.len() as u32 - 1)
                            },
                            &mut tris,
                        );
                    }
                }
            }
            (tris, centres)
        })
        .collect();
    let mut faces = Vec::new();
    for (tris, centres) in chunks {
        let first = positions.len() as u32;
        for (p, v, c) in centres {
            positions.push(p);
            values.push(v);
            colors.push(c);
        }
        faces.extend(tris.into_iter().map(|t| {
            t.map(|i| {
                if i & CENTRE_FLAG != 0 {
                    first + (i & !CENTRE_FLAG)
                } else {
                    i
                }
            })
        }));
    }
    RawMesh {
        positions,
        values,
        colors: color.map(|_| colors),
        faces,
    }
}

impl RawMesh {
    /// Drops the faces with a vertex whose value is below `threshold`.
    pub fn trim(&mut self, threshold: f32) {
        let values = &self.values;
        self.faces
            .retain(|f| f.iter().all(|&v| values[v as usize] >= threshold));
    }

    /// Drops the connected pieces (faces joined through shared vertices) whose area is below
    /// `ratio` times the whole mesh's area, as PoissonRecon's SurfaceTrimmer does with `--aRatio`.
    pub fn remove_small_pieces(&mut self, ratio: f64) {
        let n = self.positions.len();
        let mut parent: Vec<u32> = (0..n as u32).collect();
        fn root(parent: &mut [u32], mut v: u32) -> u32 {
            while parent[v as usize] != v {
                let up = parent[parent[v as usize] as usize];
                parent[v as usize] = up;
                v = up;
            }
            v
        }
        for f in &self.faces {
            let a = root(&mut parent, f[0]);
            for &v in &f[1..] {
                let b = root(&mut parent, v);
                if a != b {
                    parent[b as usize] = a;
                }
            }
        }
        let area = |f: &[u32; 3]| {
            let [a, b, c] = f.map(|v| self.positions[v as usize]);
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let x = [
                u[1] * w[2] - u[2] * w[1],
                u[2] * w[0] - u[0] * w[2],
                u[0] * w[1] - u[1] * w[0],
            ];
            0.5 * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
        };
        let mut piece_area = vec![0.0f64; n];
        let mut total = 0.0;
        let roots: Vec<u32> = self.faces.iter().map(|f| root(&mut parent, f[0])).collect();
        for (f, &r) in self.faces.iter().zip(&roots) {
            let a = area(f);
            piece_area[r as usize] += a;
            total += a;
        }
        let keep: Vec<bool> = roots
            .iter()
            .map(|&r| piece_area[r as usize] >= ratio * total)
            .collect();
        let mut k = keep.iter();
        self.faces.retain(|_| *k.next().unwrap_or(&true));
    }

    /// Drops the vertices no face uses.
    pub fn compact(&mut self) {
        let mut remap = vec![u32::MAX; self.positions.len()];
        for f in &self.faces {
            for &v in f {
                remap[v as usize] = 0;
            }
        }
        let mut next = 0u32;
        for r in remap.iter_mut() {
            if *r == 0 {
                *r = next;
                next += 1;
            }
        }
        let keep = |i: usize| remap[i] != u32::MAX;
        let mut write = 0;
        for read in 0..self.positions.len() {
            if keep(read) {
                self.positions[write] = self.positions[read];
                self.values[write] = self.values[read];
                if let Some(c) = self.colors.as_mut() {
                    c[write] = c[read];
                }
                write += 1;
            }
        }
        self.positions.truncate(write);
        self.values.truncate(write);
        if let Some(c) = self.colors.as_mut() {
            c.truncate(write);
        }
        for f in &mut self.faces {
            for v in f.iter_mut() {
                *v = remap[*v as usize];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_pieces_are_removed() {
        // A unit square (two triangles) and a far, tiny triangle.
        let mut mesh = RawMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
                [5.0, 5.0, 5.0],
                [5.01, 5.0, 5.0],
                [5.0, 5.01, 5.0],
            ],
            values: vec![0.0; 7],
            colors: None,
            faces: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]],
        };
        mesh.remove_small_pieces(0.001);
        assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3]]);
        mesh.compact();
        assert_eq!(mesh.positions.len(), 4);
    }
}
