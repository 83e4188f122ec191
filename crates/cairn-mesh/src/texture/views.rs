//! Which views see each face, and how well: the candidates and data costs of the labelling.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::{DataTerm, PreparedView, TextureOptions};
use crate::render::{NO_FACE, rasterize, sample_bilinear};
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

/// The candidates of every face over every view (views processed in parallel).
pub(crate) fn candidates(
    mesh: &TriangleMesh,
    views: &[PreparedView],
    options: &TextureOptions,
) -> Result<Candidates, MeshError> {
    let num_faces = mesh.faces.len();
    let per_view: Vec<Vec<Seen>> = views
        .par_iter()
        .map(|v| view_qualities(mesh, v, options))
        .collect::<Result<_, _>>()?;

    let mut offsets = vec![0u32; num_faces + 1];
    for list in &per_view {
        for seen in list {
            offsets[seen.face as usize + 1] += 1;
        }
    }
    for f in 0..num_faces {
        offsets[f + 1] += offsets[f];
    }
    let total = offsets[num_faces] as usize;
    let mut fill: Vec<u32> = offsets[..num_faces].to_vec();
    let mut view_ids = vec![0u16; total];
    let mut quality = vec![0f32; total];
    let mut colour = vec![[0f32; 3]; if options.photo_consistency { total } else { 0 }];
    // Views in order, so each face's candidates are sorted by view (deterministic).
    for (vi, list) in per_view.iter().enumerate() {
        for seen in list {
            let f = seen.face as usize;
            let slot = fill[f] as usize;
            view_ids[slot] = vi as u16;
            quality[slot] = seen.quality;
            if options.photo_consistency {
                colour[slot] = seen.colour;
            }
            fill[f] += 1;
        }
    }
    drop(per_view);
    if options.photo_consistency {
        (offsets, view_ids, quality) =
            remove_inconsistent_views(&offsets, &view_ids, &quality, &colour);
    }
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

/// Colour distance (RGB, grey levels) of the photo-consistency kernel: views of a face whose mean colour is
/// further than `2 σ` from the face's dominant colour are dropped.
const CONSISTENCY_SIGMA: f32 = 25.0;

/// Drops, for every face seen by at least three views, the views whose mean colour of the face lies far
/// from the dominant colour (mean-shift with a Gaussian kernel from the per-channel median): moving
/// occluders such as pedestrians, seen by a minority of views, are not painted on the surface.
fn remove_inconsistent_views(
    offsets: &[u32],
    views: &[u16],
    quality: &[f32],
    colour: &[[f32; 3]],
) -> (Vec<u32>, Vec<u16>, Vec<f32>) {
    let num_faces = offsets.len() - 1;
    let keep: Vec<bool> = (0..num_faces)
        .into_par_iter()
        .flat_map_iter(|f| {
            let r = offsets[f] as usize..offsets[f + 1] as usize;
            let c = &colour[r.clone()];
            let mut keep = vec![true; c.len()];
            if c.len() >= 3 {
                let mut mode: [f32; 3] = std::array::from_fn(|ch| {
                    let mut v: Vec<f32> = c.iter().map(|x| x[ch]).collect();
                    v.sort_by(f32::total_cmp);
                    v[v.len() / 2]
                });
                let d2 = |a: &[f32; 3], b: &[f32; 3]| {
                    (0..3)
                        .map(|ch| (a[ch] - b[ch]) * (a[ch] - b[ch]))
                        .sum::<f32>()
                };
                let two_s2 = 2.0 * CONSISTENCY_SIGMA * CONSISTENCY_SIGMA;
                for _ in 0..10 {
                    let mut acc = [0f32; 3];
                    let mut wsum = 0f32;
                    for x in c {
                        let w = (-d2(x, &mode) / two_s2).exp();
                        wsum += w;
                        for ch in 0..3 {
                            acc[ch] += w * x[ch];
                        }
                    }
                    if wsum <= 1e-12 {
                        break;
                    }
                    mode = acc.map(|a| a / wsum);
                }
                let limit = 4.0 * CONSISTENCY_SIGMA * CONSISTENCY_SIGMA;
                for (k, x) in c.iter().enumerate() {
                    keep[k] = d2(x, &mode) <= limit;
                }
                if !keep.iter().any(|&k| k) {
                    keep.fill(true);
                }
            }
            keep
        })
        .collect();
    let mut new_offsets = vec![0u32; num_faces + 1];
    let mut new_views = Vec::with_capacity(views.len());
    let mut new_quality = Vec::with_capacity(views.len());
    for f in 0..num_faces {
        for e in offsets[f] as usize..offsets[f + 1] as usize {
            if keep[e] {
                new_views.push(views[e]);
                new_quality.push(quality[e]);
            }
        }
        new_offsets[f + 1] = new_views.len() as u32;
    }
    (new_offsets, new_views, new_quality)
}

/// A face seen by a view: its quality there and its mean colour (when photo-consistency needs it).
struct Seen {
    face: u32,
    quality: f32,
    colour: [f32; 3],
}

/// The faces `view` sees and their quality there.
fn view_qualities(
    mesh: &TriangleMesh,
    view: &PreparedView,
    options: &TextureOptions,
) -> Result<Vec<Seen>, MeshError> {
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
    // Mean colour of each face's pixels, for the photo-consistency check.
    let mut colour_sum = Vec::new();
    let mut colour_count = Vec::new();
    if options.photo_consistency {
        colour_sum = vec![[0f32; 3]; num_faces];
        colour_count = vec![0u32; num_faces];
        let rgb = view.view.rgb;
        for (i, &f) in fb.face.iter().enumerate() {
            if f == NO_FACE {
                continue;
            }
            for ch in 0..3 {
                colour_sum[f as usize][ch] += rgb[i * 3 + ch] as f32;
            }
            colour_count[f as usize] += 1;
        }
    }

    let pinhole = view.pinhole;
    // Every vertex in camera coordinates, once: the per-face tests below are affine combinations of them.
    let rotation = pose.rotation.to_rotation_matrix().into_inner();
    let translation = pose.translation;
    let points_in_cam: Vec<Vector3<f64>> = mesh
        .positions
        .par_iter()
        .map(|p| rotation * Vector3::new(p[0], p[1], p[2]) + translation)
        .collect();
    let (wf, hf) = (w as f64, h as f64);
    let depth_at = |x: f64, y: f64| -> f64 {
        let c = (x.max(0.0) as usize).min(w - 1);
        let r = (y.max(0.0) as usize).min(h - 1);
        fb.depth[r * w + c] as f64
    };
    let min_cos = options.min_view_cos;
    let visible: Vec<Seen> = (0..num_faces)
        .into_par_iter()
        .filter_map(|fi| {
            let f = mesh.faces[fi];
            let q = [
                points_in_cam[f[0] as usize],
                points_in_cam[f[1] as usize],
                points_in_cam[f[2] as usize],
            ];
            if q.iter().any(|q| q.z <= 0.0) {
                return None;
            }
            // Facing: the camera sits at the origin of this frame.
            let normal = (q[1] - q[0]).cross(&(q[2] - q[0]));
            let centroid = (q[0] + q[1] + q[2]) / 3.0;
            let (nn, dn) = (normal.norm(), centroid.norm());
            if nn == 0.0 || dn == 0.0 || -normal.dot(&centroid) < min_cos * nn * dn {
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
            let extent = q.iter().map(|q| q.z).fold(f64::MIN, f64::max)
                - q.iter().map(|q| q.z).fold(f64::MAX, f64::min);
            let sc = pinhole.project(&centroid);
            let mut points = [(sc, centroid.z); 4];
            for k in 0..3 {
                let qk = q[k] * 0.8 + centroid * 0.2;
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
            let colour = if !options.photo_consistency {
                [0.0; 3]
            } else if colour_count[fi] > 0 {
                colour_sum[fi].map(|c| c / colour_count[fi] as f32)
            } else {
                sample_bilinear(view.view.rgb, w, h, sc[0] as f32, sc[1] as f32)
            };
            Some(Seen {
                face: fi as u32,
                quality: quality.max(1e-12) as f32,
                colour,
            })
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
