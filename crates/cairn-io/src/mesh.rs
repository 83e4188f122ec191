//! Triangle meshes in memory: [`TriangleMesh`] (per-vertex normals and colours, as Poisson and Delaunay
//! meshing write them) and [`TexturedMesh`] (per-corner texture coordinates into atlas pages, as texturing
//! writes it). Files: PLY (`ply`), OBJ + MTL + PNG pages and binary glTF (`obj`, `glb`).

/// Triangles over shared vertices, with optional per-vertex normals and colours (each `None` or as long
/// as `positions`). Faces are counter-clockwise seen from outside (the normal side).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub positions: Vec<[f64; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub faces: Vec<[u32; 3]>,
}

impl TriangleMesh {
    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    pub fn num_faces(&self) -> usize {
        self.faces.len()
    }

    /// Area-weighted vertex normals from the faces ([`vertex_normals`]).
    pub fn vertex_normals(&self) -> Vec<[f32; 3]> {
        vertex_normals(&self.positions, &self.faces)
    }

    /// Why the mesh is not consistent (attribute lengths, face indices, finite positions), if it is not.
    pub fn check(&self) -> Result<(), String> {
        let n = self.positions.len();
        if self.normals.as_ref().is_some_and(|v| v.len() != n) {
            return Err(format!("{n} vertices but a different number of normals"));
        }
        if self.colors.as_ref().is_some_and(|v| v.len() != n) {
            return Err(format!("{n} vertices but a different number of colours"));
        }
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(format!("vertex {i} has a non-finite position"));
        }
        check_faces(&self.faces, n, "vertex")
    }
}

/// One texture page: RGB, row-major, top row first, `width × height × 3` bytes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TexturePage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// A mesh whose faces sample texture pages. Texture coordinates follow OBJ and glTF's range `[0, 1]²`
/// with `u` to the right; `v` is OBJ's (0 at the page's bottom row); the glTF writer flips it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TexturedMesh {
    pub positions: Vec<[f64; 3]>,
    pub faces: Vec<[u32; 3]>,
    /// Texture coordinates, indexed by `face_uvs`.
    pub uvs: Vec<[f32; 2]>,
    /// Per face, its three corners' indices into `uvs`.
    pub face_uvs: Vec<[u32; 3]>,
    /// Per face, the page it samples (an index into `pages`).
    pub face_pages: Vec<u32>,
    pub pages: Vec<TexturePage>,
}

impl TexturedMesh {
    /// Why the mesh is not consistent, if it is not.
    pub fn check(&self) -> Result<(), String> {
        let n = self.positions.len();
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(format!("vertex {i} has a non-finite position"));
        }
        check_faces(&self.faces, n, "vertex")?;
        if self.face_uvs.len() != self.faces.len() || self.face_pages.len() != self.faces.len() {
            return Err(format!(
                "{} faces but {} texture-coordinate triples and {} page indices",
                self.faces.len(),
                self.face_uvs.len(),
                self.face_pages.len()
            ));
        }
        check_faces(&self.face_uvs, self.uvs.len(), "texture coordinate")?;
        if let Some(f) = self
            .face_pages
            .iter()
            .position(|&p| p as usize >= self.pages.len())
        {
            return Err(format!(
                "face {f} samples page {} of {}",
                self.face_pages[f],
                self.pages.len()
            ));
        }
        if let Some(p) = self
            .pages
            .iter()
            .position(|p| p.rgb.len() != p.width as usize * p.height as usize * 3)
        {
            return Err(format!("page {p} holds the wrong number of bytes"));
        }
        Ok(())
    }
}

/// Area-weighted unit vertex normals of `faces` (counter-clockwise seen from the normal's side; zero for a
/// vertex in no face).
pub fn vertex_normals(positions: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut sum = vec![[0.0f64; 3]; positions.len()];
    for f in faces {
        let [a, b, c] = f.map(|v| positions[v as usize]);
        let (u, w) = (
            [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
            [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
        );
        // The cross product's length is twice the area: summing it weights by area.
        let n = [
            u[1] * w[2] - u[2] * w[1],
            u[2] * w[0] - u[0] * w[2],
            u[0] * w[1] - u[1] * w[0],
        ];
        for &v in f {
            for k in 0..3 {
                sum[v as usize][k] += n[k];
            }
        }
    }
    sum.iter()
        .map(|n| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                n.map(|v| (v / len) as f32)
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

fn check_faces(faces: &[[u32; 3]], n: usize, what: &str) -> Result<(), String> {
    match faces
        .iter()
        .position(|f| f.iter().any(|&v| v as usize >= n))
    {
        Some(i) => Err(format!("face {i} refers to {what} {:?} of {n}", faces[i])),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_of_a_square_point_up() {
        let mesh = TriangleMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
                [5.0; 3],
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            ..TriangleMesh::default()
        };
        let n = mesh.vertex_normals();
        assert!(n[..4].iter().all(|n| *n == [0.0, 0.0, 1.0]), "{n:?}");
        assert_eq!(n[4], [0.0; 3]);
        assert!(mesh.check().is_ok());
    }
}
