//! Charts (connected faces with the same view) and their patches: the chart's bounding box in its photo
//! plus padding, copied pixel for pixel (patches sit at integer offsets in the photo, so no resampling is
//! needed), with a per-pixel map of the face that covers it.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::labeling::{NO_FACE, NO_LABEL};
use super::{PreparedView, TextureOptions};
use crate::TriangleMesh;

/// Pixel states in [`Patch::mask`].
pub(crate) const MASK_EMPTY: u8 = 0;
/// The centre lies on a face of the patch.
pub(crate) const MASK_COVERED: u8 = 2;

/// A rectangle of texture for some faces, in its own pixel frame (origin at its top-left corner).
pub(crate) struct Patch {
    /// The view it is copied from, or [`NO_LABEL`] for a palette of flat cells.
    pub label: u16,
    pub faces: Vec<u32>,
    /// Per face (as `faces`), its corners in the patch's pixel frame.
    pub corners: Vec<[[f32; 2]; 3]>,
    pub width: usize,
    pub height: usize,
    /// RGB, `width × height × 3`, grey levels as f32 (corrections are added before quantising).
    pub rgb: Vec<f32>,
    /// Per pixel, the index in `faces` of the face covering its centre, or `u32::MAX`.
    pub face_px: Vec<u32>,
    pub mask: Vec<u8>,
}

/// Connected components of faces with the same (real) label; faces without a label are in no chart.
pub(crate) fn charts(labels: &[u16], adjacency: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let n = labels.len();
    let mut seen = vec![false; n];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..n {
        if seen[start] || labels[start] == NO_LABEL {
            continue;
        }
        let l = labels[start];
        let mut chart = Vec::new();
        seen[start] = true;
        stack.push(start as u32);
        while let Some(f) = stack.pop() {
            chart.push(f);
            for &g in &adjacency[f as usize] {
                if g != NO_FACE && !seen[g as usize] && labels[g as usize] == l {
                    seen[g as usize] = true;
                    stack.push(g);
                }
            }
        }
        chart.sort_unstable();
        out.push(chart);
    }
    out
}

#[inline]
pub(crate) fn project(view: &PreparedView, p: &[f64; 3]) -> [f64; 2] {
    let q = view
        .view
        .cam_from_world
        .apply(&Vector3::new(p[0], p[1], p[2]));
    view.pinhole.project(&q)
}

/// The patches of every chart (cut where a chart would not fit a page). Faces whose own projection does
/// not fit a page are returned in the second list (they get a flat colour).
pub(crate) fn build_patches(
    mesh: &TriangleMesh,
    views: &[PreparedView],
    labels: &[u16],
    charts: &[Vec<u32>],
    options: &TextureOptions,
) -> (Vec<Patch>, Vec<u32>) {
    let pad = options.padding_px as f64;
    // The largest chart extent that fits a page with its padding (and a pixel of rounding).
    let max_extent = options.page_size_px as f64 - 2.0 * pad - 2.0;
    let results: Vec<(Vec<Patch>, Vec<u32>)> = charts
        .par_iter()
        .map(|chart| {
            let label = labels[chart[0] as usize];
            let view = &views[label as usize];
            let corners: Vec<[[f64; 2]; 3]> = chart
                .iter()
                .map(|&f| {
                    let face = mesh.faces[f as usize];
                    [
                        project(view, &mesh.positions[face[0] as usize]),
                        project(view, &mesh.positions[face[1] as usize]),
                        project(view, &mesh.positions[face[2] as usize]),
                    ]
                })
                .collect();
            let mut pieces = Vec::new();
            let mut oversized = Vec::new();
            let mut stack: Vec<Vec<usize>> = vec![(0..chart.len()).collect()];
            while let Some(members) = stack.pop() {
                let (x0, y0, x1, y1) = bbox(members.iter().map(|&i| &corners[i]));
                let (ex, ey) = (x1 - x0, y1 - y0);
                if ex <= max_extent && ey <= max_extent {
                    pieces.push(members);
                    continue;
                }
                if members.len() == 1 {
                    oversized.push(chart[members[0]]);
                    continue;
                }
                // Cut at the median centroid along the longer side.
                let axis = if ex >= ey { 0 } else { 1 };
                let key = |i: usize| corners[i].iter().map(|c| c[axis]).sum::<f64>();
                let mut m = members;
                let mid = m.len() / 2;
                m.select_nth_unstable_by(mid, |&a, &b| key(a).total_cmp(&key(b)));
                let right = m.split_off(mid);
                stack.push(m);
                stack.push(right);
            }
            let patches = pieces
                .into_iter()
                .map(|mut members| {
                    members.sort_unstable();
                    make_patch(view, label, chart, &corners, &members, pad)
                })
                .collect();
            (patches, oversized)
        })
        .collect();
    let mut patches = Vec::new();
    let mut oversized = Vec::new();
    for (p, o) in results {
        patches.extend(p);
        oversized.extend(o);
    }
    (patches, oversized)
}

fn bbox<'a>(corners: impl Iterator<Item = &'a [[f64; 2]; 3]>) -> (f64, f64, f64, f64) {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for c in corners {
        for p in c {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
    }
    (x0, y0, x1, y1)
}

/// Copies the patch of `members` (indices into `chart` and `corners`) from the view's photo.
fn make_patch(
    view: &PreparedView,
    label: u16,
    chart: &[u32],
    corners: &[[[f64; 2]; 3]],
    members: &[usize],
    pad: f64,
) -> Patch {
    let (bx0, by0, bx1, by1) = bbox(members.iter().map(|&i| &corners[i]));
    let x0 = (bx0 - pad).floor() as i64;
    let y0 = (by0 - pad).floor() as i64;
    let x1 = (bx1 + pad).ceil() as i64;
    let y1 = (by1 + pad).ceil() as i64;
    let width = (x1 - x0).max(1) as usize;
    let height = (y1 - y0).max(1) as usize;
    let (vw, vh) = (view.width as i64, view.height as i64);
    let photo = view.view.rgb;
    let mut rgb = vec![0f32; width * height * 3];
    for r in 0..height {
        let sy = (y0 + r as i64).clamp(0, vh - 1) as usize;
        for c in 0..width {
            let sx = (x0 + c as i64).clamp(0, vw - 1) as usize;
            let s = (sy * view.width + sx) * 3;
            let d = (r * width + c) * 3;
            for ch in 0..3 {
                rgb[d + ch] = photo[s + ch] as f32;
            }
        }
    }
    let local: Vec<[[f32; 2]; 3]> = members
        .iter()
        .map(|&i| {
            let c = corners[i];
            [
                [(c[0][0] - x0 as f64) as f32, (c[0][1] - y0 as f64) as f32],
                [(c[1][0] - x0 as f64) as f32, (c[1][1] - y0 as f64) as f32],
                [(c[2][0] - x0 as f64) as f32, (c[2][1] - y0 as f64) as f32],
            ]
        })
        .collect();
    let mut face_px = vec![u32::MAX; width * height];
    for (k, tri) in local.iter().enumerate() {
        raster_local(tri, width, height, |i| face_px[i] = k as u32);
    }
    // Faces too small to hold a pixel centre still own the pixels under their corners and centroid.
    for (k, tri) in local.iter().enumerate() {
        let cx = (tri[0][0] + tri[1][0] + tri[2][0]) / 3.0;
        let cy = (tri[0][1] + tri[1][1] + tri[2][1]) / 3.0;
        for p in [[cx, cy], tri[0], tri[1], tri[2]] {
            let c = (p[0].max(0.0) as usize).min(width - 1);
            let r = (p[1].max(0.0) as usize).min(height - 1);
            if face_px[r * width + c] == u32::MAX {
                face_px[r * width + c] = k as u32;
            }
        }
    }
    // Only covered pixels keep the photo: its other pixels may show the background or an occluder at a
    // silhouette, which bilinear sampling at the chart's border would blend in; dilation refills them.
    let mask = face_px
        .iter()
        .map(|&k| {
            if k == u32::MAX {
                MASK_EMPTY
            } else {
                MASK_COVERED
            }
        })
        .collect();
    Patch {
        label,
        faces: members.iter().map(|&i| chart[i]).collect(),
        corners: local,
        width,
        height,
        rgb,
        face_px,
        mask,
    }
}

/// Calls `set(pixel index)` for the pixels whose centre lies in the triangle `tri` (either winding).
pub(crate) fn raster_local(
    tri: &[[f32; 2]; 3],
    width: usize,
    height: usize,
    mut set: impl FnMut(usize),
) {
    let [a, b, c] = *tri;
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    let inv = 1.0 / area;
    let xs = [a[0], b[0], c[0]];
    let ys = [a[1], b[1], c[1]];
    let c0 = (xs.iter().fold(f32::MAX, |m, &v| m.min(v)) - 0.5)
        .ceil()
        .max(0.0) as usize;
    let c1 = (xs.iter().fold(f32::MIN, |m, &v| m.max(v)) - 0.5).floor();
    let r0 = (ys.iter().fold(f32::MAX, |m, &v| m.min(v)) - 0.5)
        .ceil()
        .max(0.0) as usize;
    let r1 = (ys.iter().fold(f32::MIN, |m, &v| m.max(v)) - 0.5).floor();
    if c1 < 0.0 || r1 < 0.0 {
        return;
    }
    let c1 = (c1 as usize).min(width.saturating_sub(1));
    let r1 = (r1 as usize).min(height.saturating_sub(1));
    for r in r0..=r1 {
        let y = r as f32 + 0.5;
        for col in c0..=c1 {
            let x = col as f32 + 0.5;
            let wa = ((b[0] - x) * (c[1] - y) - (b[1] - y) * (c[0] - x)) * inv;
            let wb = ((c[0] - x) * (a[1] - y) - (c[1] - y) * (a[0] - x)) * inv;
            let wc = 1.0 - wa - wb;
            if wa >= 0.0 && wb >= 0.0 && wc >= 0.0 {
                set(r * width + col);
            }
        }
    }
}

/// Barycentric weights of `(x, y)` in `tri` (unclamped).
#[inline]
pub(crate) fn barycentric(tri: &[[f32; 2]; 3], x: f32, y: f32) -> [f32; 3] {
    let [a, b, c] = *tri;
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area == 0.0 || !area.is_finite() {
        return [1.0 / 3.0; 3];
    }
    let inv = 1.0 / area;
    let wa = ((b[0] - x) * (c[1] - y) - (b[1] - y) * (c[0] - x)) * inv;
    let wb = ((c[0] - x) * (a[1] - y) - (c[1] - y) * (a[0] - x)) * inv;
    [wa, wb, 1.0 - wa - wb]
}
