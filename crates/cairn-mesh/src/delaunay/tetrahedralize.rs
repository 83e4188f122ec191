//! 3-D Delaunay tetrahedralisation by incremental Bowyer–Watson insertion.
//!
//! * The points are enclosed in a big bounding tetrahedron (its four vertices follow the input points
//!   in the vertex array), so that every insertion happens inside the triangulation: the result is the
//!   Delaunay tetrahedralisation of the points *and* those four vertices. Near the convex hull of the
//!   points it may differ from the points' own one; the mesher drops everything that touches the
//!   bounding vertices anyway.
//! * Orientation and in-sphere tests are Shewchuk's exact adaptive predicates (`robust`), so that
//!   co-planar and co-spherical inputs (grids) never give flat tetrahedra or broken cavities: the cavity
//!   of a point is the set of tetrahedra whose circumsphere contains it *strictly*, which is always
//!   star-shaped from the point, so every new tetrahedron is positively oriented.
//! * Points are located by a stochastic visibility walk from the last tetrahedron created, and are
//!   inserted in a BRIO order (random rounds of doubling size, each sorted along a Morton curve), so that
//!   consecutive points are close and walks are short.
//!
//! Tetrahedra are kept positively oriented (`orient3d(v0, v1, v2, v3) > 0` in `robust`'s sign
//! convention); face `i` of a tetrahedron is the one opposite its vertex `i`, and `neighbors[t][i]` is
//! the tetrahedron across it.

use robust::{Coord3D, insphere, orient3d};

/// No tetrahedron: the outside of the bounding tetrahedron, or a deleted slot.
pub(crate) const NO_TET: u32 = u32::MAX;

/// One tetrahedron: its vertices and, across face `i` (opposite vertex `i`), its neighbours. Kept
/// together (32 bytes) because every step of the insertion and of the walks reads both.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Cell {
    pub vertices: [u32; 4],
    pub neighbors: [u32; 4],
}

const DEAD_CELL: Cell = Cell {
    vertices: [NO_TET; 4],
    neighbors: [NO_TET; 4],
};

/// What a point's insertion did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Inserted {
    /// The point is a vertex; the number is a tetrahedron incident to it.
    New(u32),
    /// The point coincides with this earlier vertex.
    Duplicate(u32),
}

#[derive(Clone, Debug)]
pub(crate) struct Tetrahedralization {
    /// The input points, then the four bounding vertices.
    pub points: Vec<[f64; 3]>,
    /// Index of the first bounding vertex (= the number of input points).
    pub first_bounding_vertex: u32,
    /// The tetrahedra; a deleted one has `NO_TET` as its first vertex.
    pub cells: Vec<Cell>,
    free_slots: Vec<u32>,
    // Insertion scratch, allocated once.
    marks: Vec<u32>,
    stamp: u32,
    cavity: Vec<u32>,
    boundary: Vec<BoundaryFacet>,
    new_tets: Vec<u32>,
    edge_table: Vec<(u64, u32, u8)>,
    edge_table_used: Vec<usize>,
    walk_state: u64,
}

/// A facet between the cavity and the rest: the new tetrahedron it gives, and its outside neighbour.
#[derive(Clone, Copy, Debug)]
struct BoundaryFacet {
    /// The cavity tetrahedron's vertices with the new point in place of vertex `face`.
    vertices: [u32; 4],
    face: u8,
    /// The tetrahedron outside the cavity across this facet, and the facet's index in it.
    outside: u32,
    outside_face: u8,
}

#[inline]
fn coord(p: &[f64; 3]) -> Coord3D<f64> {
    Coord3D {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

#[inline]
pub(crate) fn orient(a: &[f64; 3], b: &[f64; 3], c: &[f64; 3], d: &[f64; 3]) -> f64 {
    orient3d(coord(a), coord(b), coord(c), coord(d))
}

/// The vertex indices (into a tetrahedron) of face `i`, ordered so that the triangle is
/// counter-clockwise seen from outside the tetrahedron (right-hand normal pointing away from vertex `i`).
pub(crate) const FACE_VERTICES: [[usize; 3]; 4] = [[1, 3, 2], [0, 2, 3], [0, 3, 1], [0, 1, 2]];

const EMPTY_KEY: u64 = u64::MAX;

impl Tetrahedralization {
    /// The bounding tetrahedron alone, around `points` and `also_inside` (e.g. camera centres, so that
    /// rays from them start inside the triangulation). The inputs must be finite.
    pub fn new(points: &[[f64; 3]], also_inside: &[[f64; 3]]) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points.iter().chain(also_inside) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let center = [
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        ];
        let radius = (0..3)
            .map(|k| hi[k] - lo[k])
            .fold(0.0f64, f64::max)
            .max(1e-9);
        // A regular tetrahedron with vertices (±1, ±1, ±1) (even sign count) has inradius 1/√3; the scale
        // puts its faces ~20 bounding-box sizes away, far enough for the hull to be little affected.
        let scale = 40.0 * radius;
        let corners = [
            [1.0, 1.0, 1.0],
            [1.0, -1.0, -1.0],
            [-1.0, 1.0, -1.0],
            [-1.0, -1.0, 1.0],
        ];
        let mut all = Vec::with_capacity(points.len() + 4);
        all.extend_from_slice(points);
        for c in corners {
            all.push([
                center[0] + scale * c[0],
                center[1] + scale * c[1],
                center[2] + scale * c[2],
            ]);
        }
        let b = points.len() as u32;
        let mut first = [b, b + 1, b + 2, b + 3];
        let o = orient(
            &all[b as usize],
            &all[b as usize + 1],
            &all[b as usize + 2],
            &all[b as usize + 3],
        );
        if o < 0.0 {
            first.swap(0, 1);
        }
        Tetrahedralization {
            points: all,
            first_bounding_vertex: b,
            cells: vec![Cell {
                vertices: first,
                neighbors: [NO_TET; 4],
            }],
            free_slots: Vec::new(),
            marks: vec![0],
            stamp: 0,
            cavity: Vec::new(),
            boundary: Vec::new(),
            new_tets: Vec::new(),
            edge_table: vec![(EMPTY_KEY, 0, 0); 256],
            edge_table_used: Vec::new(),
            walk_state: 0x2545_F491_4F6C_DD1D,
        }
    }

    /// Inserts the input points in their order (which should be spatially coherent); returns, per input
    /// point, the vertex that represents it (itself, or an earlier point at exactly the same position).
    pub fn insert_in_order(&mut self) -> Vec<u32> {
        let n = self.first_bounding_vertex;
        let mut vertex_of_point: Vec<u32> = (0..n).collect();
        let mut hint = 0u32;
        for p in 0..n {
            match self.insert(p, hint) {
                Inserted::New(t) => hint = t,
                Inserted::Duplicate(v) => vertex_of_point[p as usize] = v,
            }
        }
        vertex_of_point
    }

    /// Inserts every input point in BRIO order; returns, per input point, the vertex that represents it
    /// (itself, or an earlier point at exactly the same position).
    #[cfg(test)]
    pub fn insert_all(&mut self, seed: u64) -> Vec<u32> {
        let n = self.first_bounding_vertex as usize;
        let order = brio_order(&self.points[..n], seed);
        let mut vertex_of_point: Vec<u32> = (0..n as u32).collect();
        let mut hint = 0u32;
        for &p in &order {
            match self.insert(p, hint) {
                Inserted::New(t) => hint = t,
                Inserted::Duplicate(v) => vertex_of_point[p as usize] = v,
            }
        }
        vertex_of_point
    }

    #[inline]
    pub fn is_live(&self, t: usize) -> bool {
        self.cells[t].vertices[0] != NO_TET
    }

    #[inline]
    pub fn is_bounding_vertex(&self, v: u32) -> bool {
        v >= self.first_bounding_vertex
    }

    pub fn num_live(&self) -> usize {
        self.cells.len() - self.free_slots.len()
    }

    /// The tetrahedron containing `q` (closed), found by a visibility walk from `start`; `None` when
    /// `q` is outside the bounding tetrahedron. `random_state` (non-zero) picks the order in which faces
    /// are tried, which keeps the walk from cycling.
    pub fn locate(&self, q: &[f64; 3], start: u32, random_state: &mut u64) -> Option<u32> {
        let mut t = start;
        let mut previous = NO_TET;
        'walk: loop {
            let v = self.cells[t as usize].vertices;
            let offset = (next_random(random_state) & 3) as usize;
            for k in 0..4 {
                let i = (k + offset) & 3;
                let n = self.cells[t as usize].neighbors[i];
                // The face just crossed has `q` on this side.
                if previous != NO_TET && n == previous {
                    continue;
                }
                let mut corners = [
                    &self.points[v[0] as usize],
                    &self.points[v[1] as usize],
                    &self.points[v[2] as usize],
                    &self.points[v[3] as usize],
                ];
                corners[i] = q;
                if orient(corners[0], corners[1], corners[2], corners[3]) < 0.0 {
                    if n == NO_TET {
                        return None;
                    }
                    previous = t;
                    t = n;
                    continue 'walk;
                }
            }
            return Some(t);
        }
    }

    #[inline]
    fn in_sphere(&self, t: u32, q: &[f64; 3]) -> bool {
        let v = self.cells[t as usize].vertices;
        let p = &self.points;
        insphere(
            coord(&p[v[0] as usize]),
            coord(&p[v[1] as usize]),
            coord(&p[v[2] as usize]),
            coord(&p[v[3] as usize]),
            coord(q),
        ) > 0.0
    }

    /// Inserts vertex `vertex` (an index into `points`), locating it from `hint`.
    pub fn insert(&mut self, vertex: u32, hint: u32) -> Inserted {
        let q = self.points[vertex as usize];
        let start = if (hint as usize) < self.cells.len() && self.is_live(hint as usize) {
            hint
        } else {
            // Any live tetrahedron will do.
            (0..self.cells.len() as u32)
                .find(|&t| self.is_live(t as usize))
                .unwrap_or(0)
        };
        let mut random_state = self.walk_state;
        let located = self.locate(&q, start, &mut random_state);
        self.walk_state = random_state;
        let Some(t) = located else {
            // Cannot happen: the bounding tetrahedron encloses every input point.
            debug_assert!(false, "point outside the bounding tetrahedron");
            return Inserted::Duplicate(vertex);
        };
        for &v in &self.cells[t as usize].vertices {
            if self.points[v as usize] == q {
                return Inserted::Duplicate(v);
            }
        }

        // The cavity: tetrahedra whose circumsphere strictly contains q, grown from t.
        self.stamp = self.stamp.wrapping_add(2);
        if self.stamp == 0 {
            self.marks.iter_mut().for_each(|m| *m = 0);
            self.stamp = 2;
        }
        let in_cavity = self.stamp;
        let not_in_cavity = self.stamp + 1;
        self.cavity.clear();
        self.boundary.clear();
        self.marks[t as usize] = in_cavity;
        self.cavity.push(t);
        let mut k = 0;
        while k < self.cavity.len() {
            let c = self.cavity[k];
            k += 1;
            for i in 0..4 {
                let n = self.cells[c as usize].neighbors[i];
                if n != NO_TET {
                    let m = self.marks[n as usize];
                    if m == in_cavity {
                        continue;
                    }
                    if m != not_in_cavity {
                        if self.in_sphere(n, &q) {
                            self.marks[n as usize] = in_cavity;
                            self.cavity.push(n);
                            continue;
                        }
                        self.marks[n as usize] = not_in_cavity;
                    }
                }
                let mut vertices = self.cells[c as usize].vertices;
                vertices[i] = vertex;
                let outside_face = if n == NO_TET {
                    0
                } else {
                    self.cells[n as usize]
                        .neighbors
                        .iter()
                        .position(|&x| x == c)
                        .unwrap_or(0) as u8
                };
                self.boundary.push(BoundaryFacet {
                    vertices,
                    face: i as u8,
                    outside: n,
                    outside_face,
                });
            }
        }

        // Slots: the cavity's first, then free ones, then new ones.
        self.new_tets.clear();
        for j in 0..self.boundary.len() {
            let id = if j < self.cavity.len() {
                self.cavity[j]
            } else if let Some(id) = self.free_slots.pop() {
                id
            } else {
                self.cells.push(DEAD_CELL);
                self.marks.push(0);
                (self.cells.len() - 1) as u32
            };
            self.new_tets.push(id);
        }
        for j in self.boundary.len()..self.cavity.len() {
            let id = self.cavity[j];
            self.cells[id as usize] = DEAD_CELL;
            self.free_slots.push(id);
        }

        // The new tetrahedra and their links to the outside.
        if self.edge_table.len() < 8 * self.boundary.len() {
            let size = (8 * self.boundary.len()).next_power_of_two();
            self.edge_table = vec![(EMPTY_KEY, 0, 0); size];
        }
        let mask = self.edge_table.len() - 1;
        for j in 0..self.boundary.len() {
            let facet = self.boundary[j];
            let id = self.new_tets[j];
            let i = facet.face as usize;
            self.cells[id as usize].vertices = facet.vertices;
            let mut nb = [NO_TET; 4];
            nb[i] = facet.outside;
            self.cells[id as usize].neighbors = nb;
            if facet.outside != NO_TET {
                self.cells[facet.outside as usize].neighbors[facet.outside_face as usize] = id;
            }
            // The three faces through the new vertex pair up with the other new tetrahedra across the
            // edge of the boundary facet that they contain.
            for f in 0..4 {
                if f == i {
                    continue;
                }
                let mut edge = [0u32; 2];
                let mut e = 0;
                for (k, &v) in facet.vertices.iter().enumerate() {
                    if k != i && k != f {
                        edge[e] = v;
                        e += 1;
                    }
                }
                let key = (u64::from(edge[0].min(edge[1])) << 32) | u64::from(edge[0].max(edge[1]));
                let mut slot = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as usize & mask;
                loop {
                    let entry = self.edge_table[slot];
                    if entry.0 == EMPTY_KEY {
                        self.edge_table[slot] = (key, id, f as u8);
                        self.edge_table_used.push(slot);
                        break;
                    }
                    if entry.0 == key {
                        self.cells[id as usize].neighbors[f] = entry.1;
                        self.cells[entry.1 as usize].neighbors[entry.2 as usize] = id;
                        break;
                    }
                    slot = (slot + 1) & mask;
                }
            }
        }
        for &slot in &self.edge_table_used {
            self.edge_table[slot].0 = EMPTY_KEY;
        }
        self.edge_table_used.clear();
        Inserted::New(self.new_tets[0])
    }

    /// Renumbers the live tetrahedra along a Morton curve (by their lowest-ranked vertex in
    /// `vertex_rank`) and drops the deleted slots, so that tetrahedra close in space are close in
    /// memory for the ray walks and the max-flow, which are bound by memory latency.
    pub fn sort_tets(&mut self, vertex_rank: &[u32]) {
        let mut keys: Vec<(u32, u32)> = (0..self.cells.len())
            .filter(|&t| self.is_live(t))
            .map(|t| {
                let rank = self.cells[t]
                    .vertices
                    .iter()
                    .map(|&v| vertex_rank.get(v as usize).copied().unwrap_or(u32::MAX))
                    .min()
                    .unwrap_or(u32::MAX);
                (rank, t as u32)
            })
            .collect();
        keys.sort_unstable();
        let mut new_index = vec![NO_TET; self.cells.len()];
        for (k, &(_, t)) in keys.iter().enumerate() {
            new_index[t as usize] = k as u32;
        }
        let cells: Vec<Cell> = keys
            .iter()
            .map(|&(_, t)| {
                let cell = self.cells[t as usize];
                Cell {
                    vertices: cell.vertices,
                    neighbors: cell.neighbors.map(|n| {
                        if n == NO_TET {
                            NO_TET
                        } else {
                            new_index[n as usize]
                        }
                    }),
                }
            })
            .collect();
        self.marks = vec![0; cells.len()];
        self.stamp = 0;
        self.cells = cells;
        self.free_slots.clear();
    }

    /// Per vertex, one live tetrahedron incident to it (`NO_TET` for a vertex that was not inserted).
    pub fn vertex_tets(&self) -> Vec<u32> {
        let mut out = vec![NO_TET; self.points.len()];
        for (t, cell) in self.cells.iter().enumerate() {
            if cell.vertices[0] != NO_TET {
                for &x in &cell.vertices {
                    out[x as usize] = t as u32;
                }
            }
        }
        out
    }

    /// The index of `t`'s face in its neighbour across face `i`.
    #[inline]
    pub fn mirror_face(&self, t: u32, i: usize) -> usize {
        let n = self.cells[t as usize].neighbors[i] as usize;
        let nb = &self.cells[n].neighbors;
        if nb[0] == t {
            0
        } else if nb[1] == t {
            1
        } else if nb[2] == t {
            2
        } else {
            3
        }
    }
}

/// xorshift64: the walks only need to avoid cycling, not statistical quality.
#[inline]
pub(crate) fn next_random(state: &mut u64) -> u64 {
    let mut x = *state;
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    *state = x;
    x
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread_bits(v: u64) -> u64 {
    let mut x = v & 0x1F_FFFF;
    x = (x | (x << 32)) & 0x001F_0000_0000_FFFF;
    x = (x | (x << 16)) & 0x001F_0000_FF00_00FF;
    x = (x | (x << 8)) & 0x100F_00F0_0F00_F00F;
    x = (x | (x << 4)) & 0x10C3_0C30_C30C_30C3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// The points' indices sorted along a Morton curve (for memory locality of per-point work).
pub(crate) fn morton_order(points: &[[f64; 3]]) -> Vec<u32> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (0..3)
        .map(|k| hi[k] - lo[k])
        .fold(0.0f64, f64::max)
        .max(1e-300);
    let cells = ((1u64 << 21) - 1) as f64;
    let mut keys: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = |k: usize| (((p[k] - lo[k]) / extent * cells) as u64).min((1 << 21) - 1);
            (
                spread_bits(q(0)) | (spread_bits(q(1)) << 1) | (spread_bits(q(2)) << 2),
                i as u32,
            )
        })
        .collect();
    keys.sort_unstable();
    keys.into_iter().map(|(_, i)| i).collect()
}

/// Biased randomised insertion order (Amenta, Choi & Rote 2003): each point goes to the last round with
/// probability 1/2, to the one before with 1/4, ...; each round is sorted along a Morton curve, with
/// the direction alternating from round to round so that one round ends near where the next starts.
pub(crate) fn brio_order(points: &[[f64; 3]], seed: u64) -> Vec<u32> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (0..3)
        .map(|k| hi[k] - lo[k])
        .fold(0.0f64, f64::max)
        .max(1e-300);
    let cells = ((1u64 << 21) - 1) as f64;
    let rounds = (usize::BITS - n.leading_zeros()).max(1);
    // Sort key: round (high bits), then Morton code (63 bits would not fit with the round, so the code
    // keeps 19 bits per axis: 2^19 cells per side is finer than any cloud's useful spacing).
    let mut keys: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut h = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            h ^= h >> 31;
            // Round r = rounds - 1 - (number of trailing ones), capped at 0.
            let ones = h.trailing_ones();
            let round = (rounds as i64 - 1 - i64::from(ones)).max(0) as u64;
            let q = |k: usize| (((p[k] - lo[k]) / extent * cells) as u64).min((1 << 21) - 1) >> 2;
            let mut morton =
                spread_bits(q(0)) | (spread_bits(q(1)) << 1) | (spread_bits(q(2)) << 2);
            if round % 2 == 1 {
                morton = (1u64 << 57) - 1 - morton;
            }
            ((round << 57) | morton, i as u32)
        })
        .collect();
    keys.sort_unstable();
    keys.into_iter().map(|(_, i)| i).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    struct SplitMix(u64);
    impl SplitMix {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        fn uniform(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn volume(tri: &Tetrahedralization, t: usize) -> f64 {
        let v = tri.cells[t].vertices.map(|i| tri.points[i as usize]);
        let d = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let (a, b, c) = (d(v[1], v[0]), d(v[2], v[0]), d(v[3], v[0]));
        let det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
            + a[2] * (b[0] * c[1] - b[1] * c[0]);
        det.abs() / 6.0
    }

    /// Every structural invariant: orientation, neighbour symmetry with shared faces, Euler
    /// characteristic of a ball, volume of the bounding tetrahedron.
    fn check_structure(tri: &Tetrahedralization) {
        let live: Vec<usize> = (0..tri.cells.len()).filter(|&t| tri.is_live(t)).collect();
        assert_eq!(live.len(), tri.num_live());
        let mut faces = 0usize;
        let mut edges = std::collections::HashSet::new();
        let mut vertices = std::collections::HashSet::new();
        let mut total_volume = 0.0;
        for &t in &live {
            let v = tri.cells[t].vertices;
            let p = v.map(|i| &tri.points[i as usize]);
            assert!(
                orient(p[0], p[1], p[2], p[3]) > 0.0,
                "tetrahedron {t} is not positive"
            );
            total_volume += volume(tri, t);
            for i in 0..4 {
                vertices.insert(v[i]);
                for j in i + 1..4 {
                    edges.insert((v[i].min(v[j]), v[i].max(v[j])));
                }
                let n = tri.cells[t].neighbors[i];
                if n == NO_TET {
                    faces += 2; // counted once here, boundary faces are single
                    continue;
                }
                faces += 1;
                assert!(tri.is_live(n as usize));
                let k = tri.mirror_face(t as u32, i);
                assert_eq!(tri.cells[n as usize].neighbors[k], t as u32);
                let mut a: Vec<u32> = (0..4).filter(|&j| j != i).map(|j| v[j]).collect();
                let nv = tri.cells[n as usize].vertices;
                let mut b: Vec<u32> = (0..4).filter(|&j| j != k).map(|j| nv[j]).collect();
                a.sort_unstable();
                b.sort_unstable();
                assert_eq!(a, b, "tetrahedra {t} and {n} do not share their face");
            }
        }
        let faces = faces / 2;
        let euler = vertices.len() as i64 - edges.len() as i64 + faces as i64 - live.len() as i64;
        assert_eq!(euler, 1, "a triangulated ball has V - E + F - T = 1");
        let b = tri.first_bounding_vertex as usize;
        let bounding = Tetrahedralization {
            cells: vec![Cell {
                vertices: [b as u32, b as u32 + 1, b as u32 + 2, b as u32 + 3],
                neighbors: [NO_TET; 4],
            }],
            ..tri.clone()
        };
        let expected = volume(&bounding, 0);
        assert!(
            (total_volume - expected).abs() <= 1e-9 * expected,
            "the tetrahedra fill {total_volume}, the bounding tetrahedron {expected}"
        );
    }

    fn check_empty_spheres(tri: &Tetrahedralization, vertex_of_point: &[u32]) {
        for t in 0..tri.cells.len() {
            if !tri.is_live(t) {
                continue;
            }
            for (i, q) in tri.points.iter().enumerate() {
                if i < vertex_of_point.len() && vertex_of_point[i] != i as u32 {
                    continue;
                }
                assert!(
                    !tri.in_sphere(t as u32, q),
                    "point {i} is strictly inside the circumsphere of tetrahedron {t}"
                );
            }
        }
    }

    #[test]
    fn random_points_give_a_delaunay_tetrahedralization() {
        let mut rng = SplitMix(3);
        let points: Vec<[f64; 3]> = (0..400)
            .map(|_| {
                [
                    rng.uniform(),
                    rng.uniform() * 2.0 - 1.0,
                    rng.uniform() * 0.5,
                ]
            })
            .collect();
        let mut tri = Tetrahedralization::new(&points, &[]);
        let vertex_of_point = tri.insert_all(1);
        assert!(
            vertex_of_point
                .iter()
                .enumerate()
                .all(|(i, &v)| v == i as u32)
        );
        check_structure(&tri);
        check_empty_spheres(&tri, &vertex_of_point);
        // Random points: about 6.5 tetrahedra per point in the interior.
        let per_point = tri.num_live() as f64 / points.len() as f64;
        assert!(
            (5.0..8.0).contains(&per_point),
            "{per_point} tetrahedra per point"
        );
    }

    #[test]
    fn a_regular_grid_with_duplicates_is_handled_exactly() {
        // 8 × 8 × 8 grid: every cube's 8 corners are co-spherical and every face co-planar.
        let mut points = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..8 {
                    points.push([i as f64 * 0.25, j as f64 * 0.25, k as f64 * 0.25 + 3.0]);
                }
            }
        }
        // Exact duplicates are mapped to the first copy inserted.
        points.push(points[17]);
        points.push(points[300]);
        let mut tri = Tetrahedralization::new(&points, &[[10.0, 10.0, 10.0]]);
        let vertex_of_point = tri.insert_all(5);
        let duplicates = (0..points.len())
            .filter(|&i| vertex_of_point[i] != i as u32)
            .count();
        assert_eq!(duplicates, 2);
        assert_eq!(
            points[vertex_of_point[512] as usize], points[17],
            "a duplicate maps to a vertex at the same place"
        );
        check_structure(&tri);
        check_empty_spheres(&tri, &vertex_of_point);
        // The tetrahedra with input vertices only fill the grid's cube (the convex hull).
        let inner: f64 = (0..tri.cells.len())
            .filter(|&t| {
                tri.is_live(t)
                    && tri.cells[t]
                        .vertices
                        .iter()
                        .all(|&v| !tri.is_bounding_vertex(v))
            })
            .map(|t| volume(&tri, t))
            .sum();
        let cube = 1.75f64.powi(3);
        assert!(
            (inner - cube).abs() < 1e-9 * cube,
            "inner volume {inner}, cube {cube}"
        );
    }

    #[test]
    fn points_on_a_sphere_and_a_plane_are_handled_exactly() {
        // Co-spherical (all on one sphere) and co-planar points together.
        let mut points = Vec::new();
        for i in 0..20 {
            for j in 0..10 {
                let (theta, phi) = (i as f64 * 0.314, j as f64 * 0.314);
                points.push([theta.cos() * phi.sin(), theta.sin() * phi.sin(), phi.cos()]);
                points.push([i as f64 * 0.1, j as f64 * 0.1, 0.0]);
            }
        }
        let mut tri = Tetrahedralization::new(&points, &[]);
        let vertex_of_point = tri.insert_all(9);
        check_structure(&tri);
        check_empty_spheres(&tri, &vertex_of_point);
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// `cargo test -p cairn-mesh --release insertion_rate -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn insertion_rate() {
        let mut state = 0x1234_5678_9ABC_DEF1u64;
        let mut uniform = || (next_random(&mut state) >> 11) as f64 / (1u64 << 53) as f64;
        let points: Vec<[f64; 3]> = (0..300_000)
            .map(|_| [uniform(), uniform(), uniform()])
            .collect();
        let started = std::time::Instant::now();
        let order = brio_order(&points, 0);
        let ordered: Vec<[f64; 3]> = order.iter().map(|&i| points[i as usize]).collect();
        let mut tri = Tetrahedralization::new(&ordered, &[]);
        tri.insert_in_order();
        let seconds = started.elapsed().as_secs_f64();
        println!(
            "{} points in {seconds:.2} s: {:.0} points/s, {} tetrahedra",
            points.len(),
            points.len() as f64 / seconds,
            tri.num_live()
        );
    }
}
