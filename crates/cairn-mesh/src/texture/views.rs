//! Which views see each face, and how well: the candidates and data costs of the labelling.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::{DataTerm, PreparedView, TextureOptions};
use crate::render::{NO_FACE, rasterize};
use crate::{MeshError, TriangleMesh};

/// A face's candidate views in compressed rows: face `f`'s candidates are `offsets[f] .. offsets[f + 1]`.
pub(crate) struct Candidates {
    pub offsets: Vec<u32>,
    pub views: Vec<u16>,
    /// Data cost in [0, 1]: `1 - quality / best quality of the face`.
    pub cost: Vec<f32>,
}

impl Candidates {
    #[inline]
    pub fn range(&self, face: usize) -> std::ops::Range<usize> {
        self.offsets[face] as usize..self.offsets[face + 1] as usize
    }
}

/// Relative depth slack of the occlusion test: a point passes when the z-buffer at its pixel is no nearer
/// than this fraction of its depth (plus the face's own depth extent, since the pixel centre is not the
/// point).
const DEPTH_SLACK: f64 = 0.01;

/// The point in world coordinates (f64) of vertex `i`.
#[inline]
fn vertex(mesh: &TriangleMesh, i: u32) -> Vector3<f64> {
    let p = mesh.positions[i as usize];
    Vector3::new(p[0], p[1], p[2])
}

/// The candidates of every face over every view (views processed in parallel).
pub(crate) fn candidates(
    mesh: &TriangleMesh,
    views: &[PreparedView],
    options: &TextureOptions,
) -> Result<Candidates, MeshError> {
    let num_faces = mesh.faces.len();
    let per_view: Vec<Vec<(u32, f32)>> = views
        .par_iter()
        .map(|v| view_qualities(mesh, v, options))
        .collect::<Result<_, _>>()?;

    let mut offsets = vec![0u32; num_faces + 1];
    for list in &per_view {
        for &(f, _) in list {
            offsets[f as usize + 1] += 1;
        }
    }
    for f in 0..num_faces {
        offsets[f + 1] += offsets[f];
    }
    let total = offsets[num_faces] as usize;
    let mut fill: Vec<u32> = offsets[..num_faces].to_vec();
    let mut view_ids = vec![0u16; total];
    let mut quality = vec![0f32; total];
    // Views in order, so each face's candidates are sorted by view (deterministic).
    for (vi, list) in per_view.iter().enumerate() {
        for &(f, q) in list {
            let slot = fill[f as usize] as usize;
            view_ids[slot] = vi as u16;
            quality[slot] = q;
            fill[f as usize] += 1;
        }
    }
    drop(per_view);
    let mut cost = quality;
    // Normalise per face: the best view costs 0, a view half as good 0.5.
    let mut out = Candidates {
        offsets,
        views: view_ids,
        cost: Vec::new(),
    };
    for f in 0..num_faces {
        let r = out.range(f);
        let best = cost[r.clone()].iter().fold(0f32, |m, &q| m.max(q));
        for c in &mut cost[r] {
            *c = if best > 0.0 { 1.0 - *c / best } else { 0.0 };
        }
    }
    out.cost = cost;
    Ok(out)
}

/// The faces `view` sees and their quality there.
fn view_qualities(
    mesh: &TriangleMesh,
    view: &PreparedView,
    options: &TextureOptions,
) -> Result<Vec<(u32, f32)>, MeshError> {
    let (w, h) = (view.width, view.height);
    let pose = &view.view.cam_from_world;
    let fb = rasterize(
        &mesh.positions,
        &mesh.faces,
        view.view.camera,
        pose,
        w as u32,
        h as u32,
    )?;
    let num_faces = mesh.faces.len();

    // Gradient magnitude integral: sum and count of Sobel magnitudes over each face's pixels.
    let mut grad_sum = Vec::new();
    let mut grad_count = Vec::new();
    let mut luminance = Vec::new();
    if options.data_term == DataTerm::GradientMagnitude {
        luminance = view
            .view
            .rgb
            .par_chunks(3)
            .map(|c| 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32)
            .collect::<Vec<f32>>();
        grad_sum = vec![0f32; num_faces];
        grad_count = vec![0u32; num_faces];
        for row in 0..h {
            for col in 0..w {
                let f = fb.face[row * w + col];
                if f == NO_FACE {
                    continue;
                }
                grad_sum[f as usize] += sobel(&luminance, w, h, col, row);
                grad_count[f as usize] += 1;
            }
        }
    }

    let center = pose.center();
    let pinhole = view.pinhole;
    let (wf, hf) = (w as f64, h as f64);
    let depth_at = |x: f64, y: f64| -> f64 {
        let c = (x.max(0.0) as usize).min(w - 1);
        let r = (y.max(0.0) as usize).min(h - 1);
        fb.depth[r * w + c] as f64
    };
    let min_cos = options.min_view_cos;
    let visible: Vec<(u32, f32)> = (0..num_faces)
        .into_par_iter()
        .filter_map(|fi| {
            let f = mesh.faces[fi];
            let p = [vertex(mesh, f[0]), vertex(mesh, f[1]), vertex(mesh, f[2])];
            let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
            let centroid = (p[0] + p[1] + p[2]) / 3.0;
            let to_cam = center - centroid;
            let (nn, dn) = (normal.norm(), to_cam.norm());
            if nn == 0.0 || dn == 0.0 || normal.dot(&to_cam) < min_cos * nn * dn {
                return None;
            }
            let q = [pose.apply(&p[0]), pose.apply(&p[1]), pose.apply(&p[2])];
            if q.iter().any(|q| q.z <= 0.0) {
                return None;
            }
            let s = [
                pinhole.project(&q[0]),
                pinhole.project(&q[1]),
                pinhole.project(&q[2]),
            ];
            if s.iter()
                .any(|s| !(s[0] >= 0.5 && s[0] <= wf - 0.5 && s[1] >= 0.5 && s[1] <= hf - 0.5))
            {
                return None;
            }
            // Occlusion: the centroid and the corners pulled a fifth toward it must not be behind the
            // z-buffer.
            let zc = pose.apply(&centroid).z;
            let extent = q.iter().map(|q| q.z).fold(f64::MIN, f64::max)
                - q.iter().map(|q| q.z).fold(f64::MAX, f64::min);
            let sc = pinhole.project(&pose.apply(&centroid));
            let mut points = [(sc, zc); 4];
            for k in 0..3 {
                let pk = p[k] * 0.8 + centroid * 0.2;
                let qk = pose.apply(&pk);
                points[k + 1] = (pinhole.project(&qk), qk.z);
            }
            for (sp, z) in points {
                if depth_at(sp[0], sp[1]) < z * (1.0 - DEPTH_SLACK) - extent {
                    return None;
                }
            }
            let area = 0.5
                * ((s[1][0] - s[0][0]) * (s[2][1] - s[0][1])
                    - (s[1][1] - s[0][1]) * (s[2][0] - s[0][0]))
                    .abs();
            let quality = match options.data_term {
                DataTerm::Area => area,
                DataTerm::GradientMagnitude => {
                    let g = if grad_count[fi] > 0 {
                        grad_sum[fi] as f64 / grad_count[fi] as f64
                    } else {
                        let c = (sc[0] as usize).min(w - 1);
                        let r = (sc[1] as usize).min(h - 1);
                        sobel(&luminance, w, h, c, r) as f64
                    };
                    area * (g + 1.0)
                }
            };
            Some((fi as u32, quality.max(1e-12) as f32))
        })
        .collect();
    Ok(visible)
}

/// Sobel gradient magnitude of `lum` at `(col, row)`, in grey levels per pixel (edges clamped).
#[inline]
fn sobel(lum: &[f32], w: usize, h: usize, col: usize, row: usize) -> f32 {
    let c0 = col.saturating_sub(1);
    let c2 = (col + 1).min(w - 1);
    let r0 = row.saturating_sub(1);
    let r2 = (row + 1).min(h - 1);
    let at = |c: usize, r: usize| lum[r * w + c];
    let gx = (at(c2, r0) + 2.0 * at(c2, row) + at(c2, r2))
        - (at(c0, r0) + 2.0 * at(c0, row) + at(c0, r2));
    let gy = (at(c0, r2) + 2.0 * at(col, r2) + at(c2, r2))
        - (at(c0, r0) + 2.0 * at(col, r0) + at(c2, r0));
    (gx * gx + gy * gy).sqrt() / 8.0
}
