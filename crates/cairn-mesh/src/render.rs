//! A small CPU rasteriser for pinhole cameras: which face covers each pixel, at what depth and where on
//! the face ([`rasterize`]), and colour renders of vertex-coloured ([`render_vertex_colors`]) and textured
//! ([`render_textured`]) meshes.
//!
//! Texturing uses it for visibility (a z-buffer per view); report figures and the texture benchmark use the
//! renders. Conventions are Cairn's: `cam_from_world` poses, x right / y down / z forward, pixel centres at
//! `(col + 0.5, row + 0.5)`. Triangles are clipped against a near plane in front of the camera, so faces
//! that straddle the camera plane render their visible part. No face is culled by its winding: the depth
//! test alone decides, which is right for open meshes whose inside can be seen.
//!
//! Work is split into bands of rows; each band owns its rows of the buffers, so the bands run in parallel
//! (rayon) without locks.

use cairn_core::camera::{Camera, CameraModel};
use cairn_core::rigid::Rigid3;
use nalgebra::Vector3;
use rayon::prelude::*;

use crate::{MeshError, TexturedMesh, TriangleMesh};

/// The face index stored in [`FaceBuffer::face`] where no face covers the pixel.
pub const NO_FACE: u32 = u32::MAX;

/// Rows per band: enough triangles per band to amortise the binning, enough bands to keep the cores busy.
const BAND_ROWS: usize = 16;

/// What [`rasterize`] sees at each pixel, row-major, top row first.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaceBuffer {
    pub width: u32,
    pub height: u32,
    /// The nearest face covering the pixel centre, or [`NO_FACE`].
    pub face: Vec<u32>,
    /// Its depth (camera `z`, in world units) at the pixel centre; `f32::INFINITY` where no face is.
    pub depth: Vec<f32>,
    /// Perspective-correct barycentric weights of the face's corners 1 and 2 at the pixel centre (corner 0's
    /// weight is `1 - b1 - b2`); zero where no face is.
    pub barycentric: Vec<[f32; 2]>,
}

impl FaceBuffer {
    /// The index of pixel `(col, row)` in the buffers.
    #[inline]
    pub fn index(&self, col: u32, row: u32) -> usize {
        row as usize * self.width as usize + col as usize
    }
}

/// Pinhole intrinsics `(fx, fy, cx, cy)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// The intrinsics of a `PINHOLE` or `SIMPLE_PINHOLE` camera; other models are an error (texturing and
    /// rendering work on undistorted images).
    pub fn from_camera(camera: &Camera) -> Result<Self, MeshError> {
        let p = &camera.params;
        let (fx, fy, cx, cy) = match (camera.model, p.len()) {
            (CameraModel::Pinhole, 4) => (p[0], p[1], p[2], p[3]),
            (CameraModel::SimplePinhole, 3) => (p[0], p[0], p[1], p[2]),
            _ => {
                return Err(MeshError::InvalidInput(format!(
                    "camera {} is {} with {} parameters; rendering needs an undistorted PINHOLE camera",
                    camera.id.0,
                    camera.model.name(),
                    p.len()
                )));
            }
        };
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
            return Err(MeshError::InvalidInput(format!(
                "camera {} has bad pinhole parameters {p:?}",
                camera.id.0
            )));
        }
        Ok(Self { fx, fy, cx, cy })
    }

    #[inline]
    pub fn project(&self, p: &Vector3<f64>) -> [f64; 2] {
        [self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy]
    }
}

/// A triangle in screen space: pixel coordinates, inverse camera depth and the barycentric coordinates
/// (of corners 1 and 2) of its corners on the original face (not the identity when the face was clipped).
#[derive(Clone, Copy, Debug)]
struct ScreenTri {
    face: u32,
    xy: [[f64; 2]; 3],
    inv_z: [f64; 3],
    bary: [[f64; 2]; 3],
}

const CORNER_BARY: [[f64; 2]; 3] = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];

/// Renders `faces` over `positions` into a `width × height` view: per pixel the nearest face, its depth and
/// barycentric coordinates. `camera` must be `PINHOLE` (or `SIMPLE_PINHOLE`); its own size is not used, so
/// a view may be rendered at another size by scaling the camera first.
pub fn rasterize(
    positions: &[[f64; 3]],
    faces: &[[u32; 3]],
    camera: &Camera,
    cam_from_world: &Rigid3,
    width: u32,
    height: u32,
) -> Result<FaceBuffer, MeshError> {
    let pinhole = Pinhole::from_camera(camera)?;
    if let Some(i) = faces
        .iter()
        .position(|f| f.iter().any(|&v| v as usize >= positions.len()))
    {
        return Err(MeshError::InvalidInput(format!(
            "face {i} refers to vertex {:?} of {}",
            faces[i],
            positions.len()
        )));
    }
    if faces.len() >= NO_FACE as usize {
        return Err(MeshError::InvalidInput(format!(
            "{} faces: too many to index with u32",
            faces.len()
        )));
    }
    let (w, h) = (width as usize, height as usize);
    let mut buffer = FaceBuffer {
        width,
        height,
        face: vec![NO_FACE; w * h],
        depth: vec![f32::INFINITY; w * h],
        barycentric: vec![[0.0; 2]; w * h],
    };
    if w == 0 || h == 0 || faces.is_empty() {
        return Ok(buffer);
    }

    let points_in_cam: Vec<Vector3<f64>> = positions
        .par_iter()
        .map(|p| cam_from_world.apply(&Vector3::new(p[0], p[1], p[2])))
        .collect();
    // The near plane: a small fraction of the scene's depth range keeps clipped coordinates finite
    // without cutting into anything a camera can usefully see.
    let max_z = points_in_cam.iter().fold(0.0f64, |m, p| m.max(p.z));
    if max_z <= 0.0 {
        return Ok(buffer);
    }
    let near = max_z * 1e-6;

    // Faces with a corner behind the near plane are clipped into up to two screen triangles; the rest are
    // projected on the fly from `faces` (no per-face storage for the common case).
    let screen_of = |p: &Vector3<f64>| pinhole.project(p);
    let mut clipped: Vec<ScreenTri> = Vec::new();
    for (fi, f) in faces.iter().enumerate() {
        let z = [
            points_in_cam[f[0] as usize].z,
            points_in_cam[f[1] as usize].z,
            points_in_cam[f[2] as usize].z,
        ];
        if z.iter().all(|&z| z > near) || z.iter().all(|&z| z <= near) {
            continue;
        }
        clip_face(fi as u32, f, &points_in_cam, near, &screen_of, &mut clipped);
    }
    let num_faces = faces.len();
    let tri_of = |id: usize| -> Option<ScreenTri> {
        if id < num_faces {
            let f = faces[id];
            let p = [
                &points_in_cam[f[0] as usize],
                &points_in_cam[f[1] as usize],
                &points_in_cam[f[2] as usize],
            ];
            if !(p[0].z > near && p[1].z > near && p[2].z > near) {
                return None;
            }
            Some(ScreenTri {
                face: id as u32,
                xy: [screen_of(p[0]), screen_of(p[1]), screen_of(p[2])],
                inv_z: [1.0 / p[0].z, 1.0 / p[1].z, 1.0 / p[2].z],
                bary: CORNER_BARY,
            })
        } else {
            clipped.get(id - num_faces).copied()
        }
    };

    // Bin triangles by bands of rows (counting pass, then fill: one allocation).
    let num_bands = h.div_ceil(BAND_ROWS);
    let total = num_faces + clipped.len();
    let band_range = |t: &ScreenTri| -> Option<(usize, usize)> {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in &t.xy {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
        if !(x1 >= 0.0 && x0 <= w as f64 && y1 >= 0.0 && y0 <= h as f64) {
            return None;
        }
        let r0 = (y0 - 0.5).ceil().max(0.0) as usize;
        let r1 = ((y1 - 0.5).floor().min(h as f64 - 1.0)).max(-1.0);
        if r1 < r0 as f64 {
            return None;
        }
        Some((r0 / BAND_ROWS, r1 as usize / BAND_ROWS))
    };
    let ranges: Vec<Option<(u32, u32)>> = (0..total)
        .into_par_iter()
        .map(|id| {
            tri_of(id)
                .and_then(|t| band_range(&t))
                .map(|(a, b)| (a as u32, b as u32))
        })
        .collect();
    let mut band_start = vec![0usize; num_bands + 1];
    for (a, b) in ranges.iter().flatten() {
        for band in *a..=*b {
            band_start[band as usize + 1] += 1;
        }
    }
    for i in 0..num_bands {
        band_start[i + 1] += band_start[i];
    }
    let mut fill = band_start.clone();
    let mut band_tris = vec![0u32; band_start[num_bands]];
    for (id, r) in ranges.iter().enumerate() {
        if let Some((a, b)) = r {
            for band in *a..=*b {
                band_tris[fill[band as usize]] = id as u32;
                fill[band as usize] += 1;
            }
        }
    }
    drop(ranges);

    let band_pixels = BAND_ROWS * w;
    buffer
        .face
        .par_chunks_mut(band_pixels)
        .zip(buffer.depth.par_chunks_mut(band_pixels))
        .zip(buffer.barycentric.par_chunks_mut(band_pixels))
        .enumerate()
        .for_each(|(band, ((face_rows, depth_rows), bary_rows))| {
            let row0 = band * BAND_ROWS;
            let rows = face_rows.len() / w;
            for &id in &band_tris[band_start[band]..band_start[band + 1]] {
                if let Some(t) = tri_of(id as usize) {
                    raster_tri(&t, row0, rows, w, face_rows, depth_rows, bary_rows);
                }
            }
        });
    Ok(buffer)
}

/// Clips face `fi` against `z > near` (Sutherland–Hodgman on one plane) and fans the polygon into
/// screen triangles that remember their corners' barycentric coordinates on the face.
fn clip_face(
    fi: u32,
    f: &[u32; 3],
    points_in_cam: &[Vector3<f64>],
    near: f64,
    screen_of: &impl Fn(&Vector3<f64>) -> [f64; 2],
    out: &mut Vec<ScreenTri>,
) {
    let corner = |k: usize| (points_in_cam[f[k] as usize], CORNER_BARY[k]);
    let mut poly: [(Vector3<f64>, [f64; 2]); 4] = [(Vector3::zeros(), [0.0; 2]); 4];
    let mut n = 0;
    for k in 0..3 {
        let (p, b) = corner(k);
        let (q, c) = corner((k + 1) % 3);
        if p.z > near {
            poly[n] = (p, b);
            n += 1;
        }
        if (p.z > near) != (q.z > near) {
            let s = (near - p.z) / (q.z - p.z);
            let x = p + (q - p) * s;
            let bx = [b[0] + (c[0] - b[0]) * s, b[1] + (c[1] - b[1]) * s];
            poly[n] = (Vector3::new(x.x, x.y, near), bx);
            n += 1;
        }
    }
    for k in 1..n.saturating_sub(1) {
        let v = [poly[0], poly[k], poly[k + 1]];
        out.push(ScreenTri {
            face: fi,
            xy: [screen_of(&v[0].0), screen_of(&v[1].0), screen_of(&v[2].0)],
            inv_z: [1.0 / v[0].0.z, 1.0 / v[1].0.z, 1.0 / v[2].0.z],
            bary: [v[0].1, v[1].1, v[2].1],
        });
    }
}

/// Draws one screen triangle into the rows `row0 .. row0 + rows` (the band's slices), keeping the nearest.
#[allow(clippy::too_many_arguments)]
fn raster_tri(
    t: &ScreenTri,
    row0: usize,
    rows: usize,
    w: usize,
    face_rows: &mut [u32],
    depth_rows: &mut [f32],
    bary_rows: &mut [[f32; 2]],
) {
    let [a, b, c] = t.xy;
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    let inv_area = 1.0 / area;
    let x0 = a[0].min(b[0]).min(c[0]);
    let x1 = a[0].max(b[0]).max(c[0]);
    let y0 = a[1].min(b[1]).min(c[1]);
    let y1 = a[1].max(b[1]).max(c[1]);
    let c0 = ((x0 - 0.5).ceil().max(0.0)) as usize;
    let c1f = (x1 - 0.5).floor().min(w as f64 - 1.0);
    let r0f = (y0 - 0.5).ceil().max(row0 as f64);
    let r1f = (y1 - 0.5).floor().min((row0 + rows) as f64 - 1.0);
    if c1f < c0 as f64 || r1f < r0f {
        return;
    }
    let (c1, r0, r1) = (c1f as usize, r0f as usize, r1f as usize);
    // Edge functions, normalised by the signed area so that both windings give weights in [0, 1] inside.
    let edge = |p: [f64; 2], q: [f64; 2], x: f64, y: f64| {
        ((q[0] - p[0]) * (y - p[1]) - (q[1] - p[1]) * (x - p[0])) * inv_area
    };
    for row in r0..=r1 {
        let y = row as f64 + 0.5;
        let base = (row - row0) * w;
        for col in c0..=c1 {
            let x = col as f64 + 0.5;
            // Weights of corners a, b, c in screen space.
            let wa = edge(b, c, x, y);
            let wb = edge(c, a, x, y);
            let wc = 1.0 - wa - wb;
            if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                continue;
            }
            let inv_z = wa * t.inv_z[0] + wb * t.inv_z[1] + wc * t.inv_z[2];
            if inv_z <= 0.0 {
                continue;
            }
            let z = (1.0 / inv_z) as f32;
            let i = base + col;
            if z < depth_rows[i] {
                // Perspective-correct weights, then the face's own barycentrics through the clip corners.
                let pa = wa * t.inv_z[0] / inv_z;
                let pb = wb * t.inv_z[1] / inv_z;
                let pc = 1.0 - pa - pb;
                let b1 = pa * t.bary[0][0] + pb * t.bary[1][0] + pc * t.bary[2][0];
                let b2 = pa * t.bary[0][1] + pb * t.bary[1][1] + pc * t.bary[2][1];
                depth_rows[i] = z;
                face_rows[i] = t.face;
                bary_rows[i] = [b1 as f32, b2 as f32];
            }
        }
    }
}

/// Renders a vertex-coloured mesh (colours interpolated over each face); `background` where no face is.
/// An error if the mesh has no colours or is inconsistent.
pub fn render_vertex_colors(
    mesh: &TriangleMesh,
    camera: &Camera,
    cam_from_world: &Rigid3,
    width: u32,
    height: u32,
    background: [u8; 3],
) -> Result<Vec<u8>, MeshError> {
    mesh.check().map_err(MeshError::InvalidInput)?;
    let colors = mesh
        .colors
        .as_ref()
        .ok_or_else(|| MeshError::InvalidInput("the mesh has no vertex colours".into()))?;
    let fb = rasterize(
        &mesh.positions,
        &mesh.faces,
        camera,
        cam_from_world,
        width,
        height,
    )?;
    let mut rgb = vec![0u8; fb.face.len() * 3];
    rgb.par_chunks_mut(3)
        .zip(fb.face.par_iter().zip(fb.barycentric.par_iter()))
        .for_each(|(px, (&f, b))| {
            if f == NO_FACE {
                px.copy_from_slice(&background);
                return;
            }
            let face = mesh.faces[f as usize];
            let w = [1.0 - b[0] - b[1], b[0], b[1]];
            for ch in 0..3 {
                let v: f32 = (0..3)
                    .map(|k| w[k] * colors[face[k] as usize][ch] as f32)
                    .sum();
                px[ch] = v.round().clamp(0.0, 255.0) as u8;
            }
        });
    Ok(rgb)
}

/// Renders a textured mesh: texture coordinates interpolated over each face, the page sampled bilinearly
/// (OBJ's `v`: 0 at the page's bottom row); `background` where no face is.
pub fn render_textured(
    mesh: &TexturedMesh,
    camera: &Camera,
    cam_from_world: &Rigid3,
    width: u32,
    height: u32,
    background: [u8; 3],
) -> Result<Vec<u8>, MeshError> {
    mesh.check().map_err(MeshError::InvalidInput)?;
    let fb = rasterize(
        &mesh.positions,
        &mesh.faces,
        camera,
        cam_from_world,
        width,
        height,
    )?;
    let mut rgb = vec![0u8; fb.face.len() * 3];
    rgb.par_chunks_mut(3)
        .zip(fb.face.par_iter().zip(fb.barycentric.par_iter()))
        .for_each(|(px, (&f, b))| {
            if f == NO_FACE {
                px.copy_from_slice(&background);
                return;
            }
            let corners = mesh.face_uvs[f as usize];
            let page = &mesh.pages[mesh.face_pages[f as usize] as usize];
            let w = [1.0 - b[0] - b[1], b[0], b[1]];
            let mut uv = [0.0f32; 2];
            for k in 0..3 {
                let t = mesh.uvs[corners[k] as usize];
                uv[0] += w[k] * t[0];
                uv[1] += w[k] * t[1];
            }
            let c = sample_page_uv(page, uv);
            for ch in 0..3 {
                px[ch] = c[ch].round().clamp(0.0, 255.0) as u8;
            }
        });
    Ok(rgb)
}

/// Bilinear lookup of `page` at OBJ texture coordinates `uv` (clamped to the page's edge).
pub(crate) fn sample_page_uv(page: &crate::TexturePage, uv: [f32; 2]) -> [f32; 3] {
    let x = uv[0] * page.width as f32;
    let y = (1.0 - uv[1]) * page.height as f32;
    sample_bilinear(&page.rgb, page.width as usize, page.height as usize, x, y)
}

/// Bilinear lookup of an RGB image at pixel coordinates `(x, y)` (pixel centres at `+0.5`), clamped to the
/// image's edge.
#[inline]
pub(crate) fn sample_bilinear(rgb: &[u8], width: usize, height: usize, x: f32, y: f32) -> [f32; 3] {
    if width == 0 || height == 0 {
        return [0.0; 3];
    }
    let fx = (x - 0.5).clamp(0.0, (width - 1) as f32);
    let fy = (y - 0.5).clamp(0.0, (height - 1) as f32);
    let x0 = fx.floor() as usize;
    let y0 = fy.floor() as usize;
    let x1 = (x0 + 1).min(width - 1);
    let y1 = (y0 + 1).min(height - 1);
    let ax = fx - x0 as f32;
    let ay = fy - y0 as f32;
    let at = |xx: usize, yy: usize, ch: usize| rgb[(yy * width + xx) * 3 + ch] as f32;
    let mut out = [0.0f32; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        let top = at(x0, y0, ch) * (1.0 - ax) + at(x1, y0, ch) * ax;
        let bottom = at(x0, y1, ch) * (1.0 - ax) + at(x1, y1, ch) * ax;
        *o = top * (1.0 - ay) + bottom * ay;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_core::ids::CameraId;
    use nalgebra::UnitQuaternion;

    fn camera(w: u64, h: u64, f: f64) -> Camera {
        Camera::new(
            CameraId(1),
            CameraModel::Pinhole,
            w,
            h,
            vec![f, f, w as f64 / 2.0, h as f64 / 2.0],
        )
        .unwrap()
    }

    #[test]
    fn triangle_coverage_depth_and_barycentrics() {
        // A triangle at depth 2 whose corners project to known pixels.
        let cam = camera(100, 100, 100.0);
        let pose = Rigid3::identity();
        let z = 2.0;
        // Pixel (x, y) ↔ world ((x - 50) z / 100, (y - 50) z / 100, z).
        let at = |x: f64, y: f64| [(x - 50.0) * z / 100.0, (y - 50.0) * z / 100.0, z];
        let positions = vec![at(10.0, 10.0), at(90.0, 10.0), at(10.0, 90.0)];
        let fb = rasterize(&positions, &[[0, 1, 2]], &cam, &pose, 100, 100).unwrap();
        let covered = fb.face.iter().filter(|&&f| f == 0).count();
        // The right triangle of legs 80 px covers 3200 px² (give or take its diagonal's pixels).
        assert!((covered as i64 - 3200).abs() < 60, "covered {covered}");
        let i = fb.index(30, 20);
        assert_eq!(fb.face[i], 0);
        assert!((fb.depth[i] - 2.0).abs() < 1e-5);
        // Pixel centre (30.5, 20.5): b1 = (30.5 - 10) / 80, b2 = (20.5 - 10) / 80.
        assert!((fb.barycentric[i][0] - 20.5 / 80.0).abs() < 1e-5);
        assert!((fb.barycentric[i][1] - 10.5 / 80.0).abs() < 1e-5);
        assert_eq!(fb.face[fb.index(80, 80)], NO_FACE);
        assert_eq!(fb.depth[fb.index(80, 80)], f32::INFINITY);
    }

    fn cube() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for i in 0..8 {
            p.push([
                (i & 1) as f64 - 0.5,
                ((i >> 1) & 1) as f64 - 0.5,
                ((i >> 2) & 1) as f64 - 0.5,
            ]);
        }
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let mut f = Vec::new();
        for q in quads {
            f.push([q[0], q[1], q[2]]);
            f.push([q[0], q[2], q[3]]);
        }
        (p, f)
    }

    #[test]
    fn cube_occlusion_and_depth() {
        // A unit cube 3 in front of the camera: only the near face (z = -0.5) is visible, at depth 2.5.
        let cam = camera(200, 200, 200.0);
        let pose = Rigid3::new(UnitQuaternion::identity(), Vector3::new(0.0, 0.0, 3.0));
        let (p, f) = cube();
        let fb = rasterize(&p, &f, &cam, &pose, 200, 200).unwrap();
        let i = fb.index(100, 100);
        assert!((fb.depth[i] - 2.5).abs() < 1e-5);
        // Faces 0 and 1 are the z = -0.5 quad; every covered pixel shows them.
        for &face in &fb.face {
            assert!(face == NO_FACE || face < 2, "back face {face} visible");
        }
        // The near face spans ±0.5 at depth 2.5: 80 px wide, 6400 px².
        let covered = fb.face.iter().filter(|&&f| f != NO_FACE).count();
        assert!((covered as i64 - 6400).abs() < 200, "covered {covered}");
        // Same from a camera looking along the diagonal: three faces visible, never the three far ones.
        let centre = Vector3::new(2.0, 2.0, -2.0);
        let look = (-centre).normalize();
        let rot = UnitQuaternion::rotation_between(&look, &Vector3::z()).unwrap();
        let pose = Rigid3::from_center(rot, &centre);
        let fb = rasterize(&p, &f, &cam, &pose, 200, 200).unwrap();
        let mut seen = [false; 12];
        for &face in &fb.face {
            if face != NO_FACE {
                seen[face as usize] = true;
            }
        }
        // Far faces are z = +0.5 (2, 3), x = -0.5 (8, 9) and y = -0.5 (4, 5).
        for far in [2, 3, 4, 5, 8, 9] {
            assert!(!seen[far], "face {far} should be hidden");
        }
        for near in [0, 1, 6, 7, 10, 11] {
            assert!(seen[near], "face {near} should be seen");
        }
    }

    #[test]
    fn near_clipping_keeps_the_visible_part() {
        // A large floor triangle passing under and behind the camera renders its front part only.
        let cam = camera(100, 100, 50.0);
        let pose = Rigid3::identity();
        let positions = vec![[-10.0, 1.0, -5.0], [10.0, 1.0, -5.0], [0.0, 1.0, 20.0]];
        let fb = rasterize(&positions, &[[0, 1, 2]], &cam, &pose, 100, 100).unwrap();
        // The floor fills the lower half of the image (below the horizon at row 50) but not the upper half.
        assert!(fb.face[fb.index(50, 90)] == 0);
        assert!(fb.face[fb.index(50, 10)] == NO_FACE);
        // Depth on the floor at row r: y = 1 = (r + 0.5 - 50) z / 50.
        let i = fb.index(50, 75);
        let expected = 50.0 / 25.5;
        assert!(
            (fb.depth[i] as f64 - expected).abs() < 1e-3,
            "{}",
            fb.depth[i]
        );
    }

    #[test]
    fn bad_faces_are_an_error() {
        let cam = camera(10, 10, 10.0);
        let r = rasterize(
            &[[0.0, 0.0, 1.0]],
            &[[0, 1, 2]],
            &cam,
            &Rigid3::identity(),
            10,
            10,
        );
        assert!(matches!(r, Err(MeshError::InvalidInput(_))));
    }
}
