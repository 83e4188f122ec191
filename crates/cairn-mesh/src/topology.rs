//! How a triangle mesh is connected: the checks a user runs in MeshLab before trusting a mesh.

use serde::Serialize;

/// Edge and component counts of a triangle mesh.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Topology {
    /// Distinct undirected edges.
    pub edges: usize,
    /// Edges with one face: the mesh's holes and borders (0 for a closed mesh).
    pub boundary_edges: usize,
    /// Edges with more than two faces (0 for an edge-manifold mesh).
    pub non_manifold_edges: usize,
    /// Edges whose two faces traverse them the same way: the faces disagree on which side is out.
    pub misoriented_edges: usize,
    /// Connected components (faces sharing an edge are connected).
    pub components: usize,
}

impl Topology {
    /// Closed, edge-manifold and consistently oriented: what a watertight surface is.
    pub fn is_watertight(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0 && self.misoriented_edges == 0
    }
}

/// The topology of `faces` over `num_vertices` vertices (faces with an index out of range are ignored).
pub fn topology(faces: &[[u32; 3]], num_vertices: usize) -> Topology {
    // Each directed half-edge as (low, high, face, forward); sorting groups an edge's faces together.
    let mut half: Vec<(u32, u32, u32, bool)> = Vec::with_capacity(faces.len() * 3);
    for (fi, f) in faces.iter().enumerate() {
        if f.iter().any(|&v| v as usize >= num_vertices) {
            continue;
        }
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if a != b {
                half.push((a.min(b), a.max(b), fi as u32, a < b));
            }
        }
    }
    half.sort_unstable();
    let mut parent: Vec<u32> = (0..faces.len() as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    let mut t = Topology::default();
    let mut i = 0;
    while i < half.len() {
        let mut j = i + 1;
        while j < half.len() && half[j].0 == half[i].0 && half[j].1 == half[i].1 {
            j += 1;
        }
        t.edges += 1;
        match j - i {
            1 => t.boundary_edges += 1,
            2 => {
                if half[i].3 == half[i + 1].3 {
                    t.misoriented_edges += 1;
                }
            }
            _ => t.non_manifold_edges += 1,
        }
        for k in i + 1..j {
            let (a, b) = (find(&mut parent, half[i].2), find(&mut parent, half[k].2));
            if a != b {
                parent[a as usize] = b;
            }
        }
        i = j;
    }
    t.components = (0..faces.len() as u32)
        .filter(|&f| {
            faces[f as usize]
                .iter()
                .all(|&v| (v as usize) < num_vertices)
                && find(&mut parent, f) == f
        })
        .count();
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    const TETRA: [[u32; 3]; 4] = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];

    #[test]
    fn a_tetrahedron_is_watertight() {
        let t = topology(&TETRA, 4);
        assert_eq!(t.edges, 6);
        assert!(t.is_watertight(), "{t:?}");
        assert_eq!(t.components, 1);
    }

    #[test]
    fn holes_flips_and_fins_are_counted() {
        // A missing face leaves three boundary edges.
        let t = topology(&TETRA[..3], 4);
        assert_eq!((t.boundary_edges, t.non_manifold_edges), (3, 0));
        // A flipped face disagrees with its three neighbours.
        let mut flipped = TETRA;
        flipped[0] = [0, 1, 2];
        assert_eq!(topology(&flipped, 4).misoriented_edges, 3);
        // A fin: a third face on edge (0, 1).
        let mut fin = TETRA.to_vec();
        fin.push([0, 1, 4]);
        let t = topology(&fin, 5);
        assert_eq!(t.non_manifold_edges, 1);
        assert_eq!(t.components, 1);
        // Two separate tetrahedra.
        let mut two = TETRA.to_vec();
        two.extend(TETRA.iter().map(|f| f.map(|v| v + 4)));
        assert_eq!(topology(&two, 8).components, 2);
    }
}
