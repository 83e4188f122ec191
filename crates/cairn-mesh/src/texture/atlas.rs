//! The atlas: patches filled outside their faces by dilation, packed on shelves into pages, and the
//! texture coordinates that point into them.

use std::collections::VecDeque;

use rayon::prelude::*;

use super::TextureOptions;
use super::labeling::NO_LABEL;
use super::patches::{MASK_COVERED, MASK_EMPTY, Patch};
use crate::{MeshError, TexturePage, TexturedMesh, TriangleMesh};

/// Side of the flat cell of a face that no view sees: its centre pixel and a ring, so that bilinear
/// sampling at the centre reads the cell's colour alone.
const CELL_PX: usize = 3;

pub(crate) struct AtlasStats {
    pub patches: usize,
    pub fill: f64,
}

pub(crate) fn build(
    mesh: &TriangleMesh,
    labels: &[u16],
    mut patches: Vec<Patch>,
    options: &TextureOptions,
) -> Result<(TexturedMesh, AtlasStats), MeshError> {
    let page = options.page_size_px as usize;
    patches.par_iter_mut().for_each(dilate);
    patches.extend(palettes(mesh, labels, page, options.none_color));

    // Shelf packing, tallest first (then widest; then the input order, so the layout is deterministic).
    let mut order: Vec<usize> = (0..patches.len()).collect();
    order.sort_by(|&a, &b| {
        (patches[b].height, patches[b].width, a).cmp(&(patches[a].height, patches[a].width, b))
    });
    let mut placement = vec![(0u32, 0usize, 0usize); patches.len()];
    // Per page: its shelves (y, height, next free x) and used extent.
    struct PageState {
        shelves: Vec<(usize, usize, usize)>,
        next_y: usize,
        used_w: usize,
    }
    let mut pages: Vec<PageState> = Vec::new();
    for &pi in &order {
        let (pw, ph) = (patches[pi].width, patches[pi].height);
        if pw > page || ph > page {
            return Err(MeshError::InvalidInput(format!(
                "a {pw}×{ph} patch does not fit a {page}-pixel page"
            )));
        }
        let mut placed = None;
        'pages: for (pg, state) in pages.iter_mut().enumerate() {
            for shelf in state.shelves.iter_mut() {
                if ph <= shelf.1 && shelf.2 + pw <= page {
                    placed = Some((pg, shelf.2, shelf.0));
                    shelf.2 += pw;
                    break 'pages;
                }
            }
            if state.next_y + ph <= page {
                state.shelves.push((state.next_y, ph, pw));
                placed = Some((pg, 0, state.next_y));
                state.next_y += ph;
                break 'pages;
            }
        }
        let (pg, x, y) = match placed {
            Some(p) => p,
            None => {
                pages.push(PageState {
                    shelves: vec![(0, ph, pw)],
                    next_y: ph,
                    used_w: 0,
                });
                (pages.len() - 1, 0, 0)
            }
        };
        pages[pg].used_w = pages[pg].used_w.max(x + pw);
        placement[pi] = (pg as u32, x, y);
    }

    // Pages trimmed to what they hold (rounded up to a multiple of 4 pixels).
    let dims: Vec<(usize, usize)> = pages
        .iter()
        .map(|s| {
            (
                s.used_w.div_ceil(4).max(1) * 4,
                s.next_y.div_ceil(4).max(1) * 4,
            )
        })
        .collect();
    let bg = options.none_color;
    let mut page_rgb: Vec<Vec<u8>> = dims
        .iter()
        .map(|&(w, h)| bg.iter().copied().cycle().take(w * h * 3).collect())
        .collect();
    for (pi, patch) in patches.iter().enumerate() {
        let (pg, x, y) = placement[pi];
        let (pw, _) = dims[pg as usize];
        let dst = &mut page_rgb[pg as usize];
        for r in 0..patch.height {
            let d0 = ((y + r) * pw + x) * 3;
            let s0 = r * patch.width * 3;
            for (d, s) in dst[d0..d0 + patch.width * 3]
                .iter_mut()
                .zip(&patch.rgb[s0..s0 + patch.width * 3])
            {
                *d = s.round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    // Texture coordinates, shared by the faces of a patch at a common vertex.
    let nf = mesh.faces.len();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut face_uvs = vec![[0u32; 3]; nf];
    let mut face_pages = vec![0u32; nf];
    let mut stamp = vec![u32::MAX; mesh.positions.len()];
    let mut vertex_uv = vec![0u32; mesh.positions.len()];
    let mut patch_px = 0usize;
    for (pi, patch) in patches.iter().enumerate() {
        let (pg, x, y) = placement[pi];
        let (pw, ph) = dims[pg as usize];
        patch_px += patch.width * patch.height;
        let flat = patch.label == NO_LABEL;
        for (k, &f) in patch.faces.iter().enumerate() {
            let face = mesh.faces[f as usize];
            face_pages[f as usize] = pg;
            for corner in 0..3 {
                let c = patch.corners[k][corner];
                let uv = [
                    (x as f32 + c[0]) / pw as f32,
                    1.0 - (y as f32 + c[1]) / ph as f32,
                ];
                let v = face[corner] as usize;
                // Flat cells are per face; photo patches share a vertex's coordinate.
                if !flat && stamp[v] == pi as u32 {
                    face_uvs[f as usize][corner] = vertex_uv[v];
                    continue;
                }
                let idx = uvs.len() as u32;
                uvs.push(uv);
                face_uvs[f as usize][corner] = idx;
                if !flat {
                    stamp[v] = pi as u32;
                    vertex_uv[v] = idx;
                }
            }
        }
    }
    let total_px: usize = dims.iter().map(|(w, h)| w * h).sum();
    let textured = TexturedMesh {
        positions: mesh.positions.clone(),
        faces: mesh.faces.clone(),
        uvs,
        face_uvs,
        face_pages,
        pages: page_rgb
            .into_iter()
            .zip(&dims)
            .map(|(rgb, &(w, h))| TexturePage {
                width: w as u32,
                height: h as u32,
                rgb,
            })
            .collect(),
    };
    let stats = AtlasStats {
        patches: patches.len(),
        fill: if total_px > 0 {
            patch_px as f64 / total_px as f64
        } else {
            0.0
        },
    };
    Ok((textured, stats))
}

/// Fills the pixels of a patch that no face needs (`MASK_EMPTY`) from their filled neighbours, nearest
/// first (breadth-first), so that filtering at a chart's border sees the chart's own colours.
fn dilate(patch: &mut Patch) {
    let (w, h) = (patch.width, patch.height);
    let mut filled: Vec<bool> = patch.mask.iter().map(|&m| m != MASK_EMPTY).collect();
    if filled.iter().all(|&f| f) || !filled.iter().any(|&f| f) {
        return;
    }
    let mut queue = VecDeque::new();
    let mut queued = filled.clone();
    let neighbours = |i: usize| {
        let (r, c) = (i / w, i % w);
        let mut out = [usize::MAX; 8];
        let mut n = 0;
        for dr in -1i64..=1 {
            for dc in -1i64..=1 {
                if dr == 0 && dc == 0 {
                    continue;
                }
                let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                if rr >= 0 && cc >= 0 && (rr as usize) < h && (cc as usize) < w {
                    out[n] = rr as usize * w + cc as usize;
                    n += 1;
                }
            }
        }
        out
    };
    for i in 0..w * h {
        if filled[i] {
            continue;
        }
        if neighbours(i).iter().any(|&j| j != usize::MAX && filled[j]) {
            queue.push_back(i);
            queued[i] = true;
        }
    }
    while let Some(i) = queue.pop_front() {
        let mut sum = [0f32; 3];
        let mut n = 0;
        for j in neighbours(i) {
            if j == usize::MAX {
                continue;
            }
            if filled[j] {
                for ch in 0..3 {
                    sum[ch] += patch.rgb[j * 3 + ch];
                }
                n += 1;
            } else if !queued[j] {
                queued[j] = true;
                queue.push_back(j);
            }
        }
        if n > 0 {
            for ch in 0..3 {
                patch.rgb[i * 3 + ch] = sum[ch] / n as f32;
            }
        }
        filled[i] = true;
    }
}

/// Patches of flat cells for the faces without a view: each face's cell holds its vertices' mean colour
/// (or `none_color`), and its three corners point at the cell's centre.
fn palettes(mesh: &TriangleMesh, labels: &[u16], page: usize, none_color: [u8; 3]) -> Vec<Patch> {
    let faces: Vec<u32> = (0..labels.len() as u32)
        .filter(|&f| labels[f as usize] == NO_LABEL)
        .collect();
    let per_row = (page / CELL_PX).max(1);
    let per_patch = per_row * (page / CELL_PX).max(1);
    faces
        .chunks(per_patch)
        .map(|chunk| {
            let cols = chunk.len().min(per_row);
            let rows = chunk.len().div_ceil(per_row);
            let (w, h) = (cols * CELL_PX, rows * CELL_PX);
            let mut rgb = vec![0f32; w * h * 3];
            let mut corners = Vec::with_capacity(chunk.len());
            for (k, &f) in chunk.iter().enumerate() {
                let colour = match &mesh.colors {
                    Some(c) => {
                        let face = mesh.faces[f as usize];
                        std::array::from_fn(|ch| {
                            face.iter().map(|&v| c[v as usize][ch] as f32).sum::<f32>() / 3.0
                        })
                    }
                    None => none_color.map(|v| v as f32),
                };
                let (cr, cc) = (k / per_row, k % per_row);
                for r in cr * CELL_PX..(cr + 1) * CELL_PX {
                    for c in cc * CELL_PX..(cc + 1) * CELL_PX {
                        rgb[(r * w + c) * 3..(r * w + c) * 3 + 3].copy_from_slice(&colour);
                    }
                }
                let centre = [
                    (cc * CELL_PX) as f32 + CELL_PX as f32 / 2.0,
                    (cr * CELL_PX) as f32 + CELL_PX as f32 / 2.0,
                ];
                corners.push([centre; 3]);
            }
            // Unused cells of the last row repeat the first cell's colour (never sampled).
            Patch {
                label: NO_LABEL,
                faces: chunk.to_vec(),
                corners,
                width: w,
                height: h,
                rgb,
                face_px: Vec::new(),
                mask: vec![MASK_COVERED; w * h],
            }
        })
        .collect()
}
