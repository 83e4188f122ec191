//! Fusion of depth maps into one cloud (as COLMAP's `stereo_fusion` and Gipuma's `fusibile`): each pixel
//! of each map, in turn, becomes a point when enough other maps see the same surface there: their depth at
//! its projection agrees within a relative error, the reprojection of their pixel back into the reference
//! lands within a few pixels, and their normals agree. The point is the mean of the agreeing pixels'
//! points, and those pixels are not used again.

use cairn_core::Rigid3;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::image::bilinear_rgb;
use crate::{Intrinsics, MvsError};

/// How pixels are gathered into points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum FusionMethod {
    /// Each point is one reference pixel and the one pixel of each of its source images that agrees with
    /// it (Gipuma's `fusibile`, ACMM): many points, each from a few pixels.
    Neighbors,
    /// COLMAP's `stereo_fusion`: from each unused pixel, a depth-first walk through the overlapping
    /// images (up to `max_traversal_depth` steps) gathers every pixel that agrees with the first one;
    /// the point is their per-coordinate median. Fewer points, each from more pixels: what COLMAP's own
    /// fusion makes of the same maps.
    Traversal,
}

/// Options of [`fuse`]; the consistency bounds are COLMAP's (2 px, 1 %, 10°).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FusionOptions {
    /// Default [`FusionMethod::Neighbors`].
    pub method: FusionMethod,
    /// [`FusionMethod::Traversal`]: the longest walk from the first pixel. Default 100 (COLMAP's).
    pub max_traversal_depth: usize,
    /// A point needs this many images (the reference included). Default 3.
    pub min_num_views: usize,
    /// Largest reprojection error back into the reference. Default 2 px.
    pub max_reproj_error_px: f64,
    /// Largest relative depth difference. Default 0.01.
    pub max_depth_error: f64,
    /// Largest angle between normals. Default 10°.
    pub max_normal_error_deg: f64,
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            method: FusionMethod::Neighbors,
            max_traversal_depth: 100,
            min_num_views: 3,
            max_reproj_error_px: 2.0,
            max_depth_error: 0.01,
            max_normal_error_deg: 10.0,
        }
    }
}

impl FusionOptions {
    pub fn validate(&self) -> Result<(), MvsError> {
        let bad = |field, message: &str| {
            Err(MvsError::InvalidOption {
                field,
                message: message.into(),
            })
        };
        if self.min_num_views == 0 {
            return bad("min_num_views", "must be at least 1");
        }
        if !(self.max_reproj_error_px.is_finite() && self.max_reproj_error_px > 0.0) {
            return bad("max_reproj_error_px", "must be positive");
        }
        if !(self.max_depth_error.is_finite() && self.max_depth_error > 0.0) {
            return bad("max_depth_error", "must be positive");
        }
        if !(self.max_normal_error_deg > 0.0 && self.max_normal_error_deg <= 180.0) {
            return bad("max_normal_error_deg", "must be in (0, 180]");
        }
        Ok(())
    }
}

/// One image's maps as fusion reads them (all at the same size).
#[derive(Clone, Copy, Debug)]
pub struct FusionImage<'a> {
    pub width: usize,
    pub height: usize,
    pub intrinsics: Intrinsics,
    pub cam_from_world: Rigid3,
    /// z-depths, 0 for none.
    pub depth: &'a [f32],
    /// Three planes of camera-frame normals.
    pub normals: &'a [f32],
    /// The undistorted photo, RGB, `width × height × 3`.
    pub rgb: &'a [u8],
    /// The images whose maps are checked for this one's pixels (its stereo sources).
    pub neighbors: &'a [usize],
}

/// The fused cloud: positions, normals, colours and, per point, the images that saw it (indices into the
/// images given to [`fuse`], ascending).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FusedCloud {
    pub positions: Vec<[f64; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub colors: Vec<[u8; 3]>,
    pub visibility: Vec<Vec<u32>>,
}

/// A pixel (its index) and the `(image, pixel)`s that agree with it.
type Candidate = (usize, Vec<(usize, usize)>);

/// An image prepared once: world-frame projection and back-projection.
struct Prepared {
    k: Matrix3<f64>,
    k_inv: Matrix3<f64>,
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl Prepared {
    fn new(image: &FusionImage) -> Self {
        let i = &image.intrinsics;
        // Array coordinates: pixel (col, row)'s centre at (col, row).
        let k = Matrix3::new(i.fx, 0.0, i.cx - 0.5, 0.0, i.fy, i.cy - 0.5, 0.0, 0.0, 1.0);
        Self {
            k,
            k_inv: k.try_inverse().expect("positive focal lengths"),
            r: image
                .cam_from_world
                .rotation
                .to_rotation_matrix()
                .into_inner(),
            t: image.cam_from_world.translation,
        }
    }
    fn point(&self, x: usize, y: usize, depth: f64) -> Vector3<f64> {
        let cam = self.k_inv * Vector3::new(x as f64, y as f64, 1.0) * depth;
        self.r.transpose() * (cam - self.t)
    }
    /// The point's array coordinates and depth in this camera.
    fn project(&self, world: &Vector3<f64>) -> Option<(f64, f64, f64)> {
        let cam = self.r * world + self.t;
        (cam.z > 0.0).then(|| {
            let p = self.k * (cam / cam.z);
            (p.x, p.y, cam.z)
        })
    }
}

/// Fuses the maps of `images` (see the module docs). Deterministic: images in order, pixels row by row.
pub fn fuse(images: &[FusionImage], options: &FusionOptions) -> Result<FusedCloud, MvsError> {
    options.validate()?;
    for (i, im) in images.iter().enumerate() {
        let n = im.width * im.height;
        if im.depth.len() != n || im.normals.len() != 3 * n || im.rgb.len() != 3 * n {
            return Err(MvsError::Map {
                what: "depth, normal or colour image",
                name: format!("#{i}"),
                message: format!("not all of {}x{}", im.width, im.height),
            });
        }
        if im.neighbors.iter().any(|&j| j >= images.len()) {
            return Err(MvsError::InvalidOption {
                field: "neighbors",
                message: format!("image #{i} names an image that is not given"),
            });
        }
    }
    let prepared: Vec<Prepared> = images.iter().map(Prepared::new).collect();
    let cos_max = options.max_normal_error_deg.to_radians().cos();
    let mut used: Vec<Vec<bool>> = images
        .iter()
        .map(|im| vec![false; im.width * im.height])
        .collect();
    let normal_world = |image: usize, idx: usize| -> Vector3<f64> {
        let im = &images[image];
        let n = im.width * im.height;
        let nc = Vector3::new(
            im.normals[idx] as f64,
            im.normals[n + idx] as f64,
            im.normals[2 * n + idx] as f64,
        );
        prepared[image].r.transpose() * nc
    };
    if options.method == FusionMethod::Traversal {
        return Ok(fuse_traversal(images, &prepared, options, &normal_world));
    }
    let mut cloud = FusedCloud::default();
    for (ref_idx, im) in images.iter().enumerate() {
        let p_ref = &prepared[ref_idx];
        // The consistent pixels of each of this image's pixels, found in parallel against the state of
        // `used` before this image; claims are then made in pixel order, skipping pixels taken meanwhile.
        let used_before = &used;
        let found: Vec<Vec<Candidate>> = (0..im.height)
            .into_par_iter()
            .map(|y| {
                let mut row = Vec::new();
                for x in 0..im.width {
                    let idx = y * im.width + x;
                    let depth = im.depth[idx];
                    if depth <= 0.0 || used_before[ref_idx][idx] {
                        continue;
                    }
                    let world = p_ref.point(x, y, depth as f64);
                    let n_ref = normal_world(ref_idx, idx);
                    let mut agree = Vec::new();
                    for &j in im.neighbors {
                        let other = &images[j];
                        let p_j = &prepared[j];
                        let Some((u, v, z)) = p_j.project(&world) else {
                            continue;
                        };
                        let (qx, qy) = (u.round(), v.round());
                        if !(qx >= 0.0 && qy >= 0.0) {
                            continue;
                        }
                        let (qx, qy) = (qx as usize, qy as usize);
                        if qx >= other.width || qy >= other.height {
                            continue;
                        }
                        let q = qy * other.width + qx;
                        let d_j = other.depth[q] as f64;
                        if d_j <= 0.0 || used_before[j][q] {
                            continue;
                        }
                        if (z - d_j).abs() > options.max_depth_error * d_j {
                            continue;
                        }
                        let back = p_j.point(qx, qy, d_j);
                        let Some((bu, bv, _)) = p_ref.project(&back) else {
                            continue;
                        };
                        let err = ((bu - x as f64).powi(2) + (bv - y as f64).powi(2)).sqrt();
                        if err > options.max_reproj_error_px {
                            continue;
                        }
                        if n_ref.dot(&normal_world(j, q)) < cos_max {
                            continue;
                        }
                        agree.push((j, q));
                    }
                    if agree.len() + 1 >= options.min_num_views {
                        row.push((idx, agree));
                    }
                }
                row
            })
            .collect();
        for (idx, agree) in found.into_iter().flatten() {
            if used[ref_idx][idx] {
                continue;
            }
            let members: Vec<(usize, usize)> = std::iter::once((ref_idx, idx))
                .chain(agree.into_iter().filter(|&(j, q)| !used[j][q]))
                .collect();
            if members.len() < options.min_num_views {
                continue;
            }
            let mut sum = Vector3::zeros();
            let mut normal = Vector3::zeros();
            let mut color = [0.0f64; 3];
            let mut seen: Vec<u32> = Vec::with_capacity(members.len());
            for &(j, q) in &members {
                used[j][q] = true;
                let other = &images[j];
                let (qx, qy) = (q % other.width, q / other.width);
                sum += prepared[j].point(qx, qy, other.depth[q] as f64);
                normal += normal_world(j, q);
                let c = bilinear_rgb(other.rgb, other.width, other.height, qx as f64, qy as f64);
                for k in 0..3 {
                    color[k] += c[k] as f64;
                }
                seen.push(j as u32);
            }
            let count = members.len() as f64;
            let p = sum / count;
            let n = normal.normalize();
            seen.sort_unstable();
            seen.dedup();
            cloud.positions.push([p.x, p.y, p.z]);
            cloud.normals.push([n.x as f32, n.y as f32, n.z as f32]);
            cloud
                .colors
                .push(color.map(|c| (c / count).round().clamp(0.0, 255.0) as u8));
            cloud.visibility.push(seen);
        }
    }
    Ok(cloud)
}

/// [`FusionMethod::Traversal`] (see there), in image and pixel order. As in COLMAP, the pixels a walk
/// visits are used up even when their point is rejected for too few views.
fn fuse_traversal(
    images: &[FusionImage],
    prepared: &[Prepared],
    options: &FusionOptions,
    normal_world: &dyn Fn(usize, usize) -> Vector3<f64>,
) -> FusedCloud {
    let cos_max = options.max_normal_error_deg.to_radians().cos();
    let mut used: Vec<Vec<bool>> = images
        .iter()
        .map(|im| vec![false; im.width * im.height])
        .collect();
    let mut cloud = FusedCloud::default();
    let mut stack: Vec<(usize, usize, usize)> = Vec::new();
    let mut members: Vec<(usize, usize)> = Vec::new();
    let mut coords: [Vec<f64>; 3] = Default::default();
    for (ref_idx, im) in images.iter().enumerate() {
        for idx in 0..im.width * im.height {
            if used[ref_idx][idx] || im.depth[idx] <= 0.0 {
                continue;
            }
            let (x, y) = (idx % im.width, idx / im.width);
            let ref_point = prepared[ref_idx].point(x, y, im.depth[idx] as f64);
            let ref_normal = normal_world(ref_idx, idx);
            members.clear();
            stack.clear();
            stack.push((ref_idx, idx, 0));
            while let Some((j, q, step)) = stack.pop() {
                let other = &images[j];
                let d_j = other.depth[q] as f64;
                if used[j][q] || d_j <= 0.0 {
                    continue;
                }
                let (qx, qy) = (q % other.width, q / other.width);
                if step > 0 {
                    let Some((u, v, z)) = prepared[j].project(&ref_point) else {
                        continue;
                    };
                    let reproj = ((u - qx as f64).powi(2) + (v - qy as f64).powi(2)).sqrt();
                    if (z - d_j).abs() > options.max_depth_error * d_j
                        || reproj > options.max_reproj_error_px
                        || ref_normal.dot(&normal_world(j, q)) < cos_max
                    {
                        continue;
                    }
                }
                used[j][q] = true;
                members.push((j, q));
                if step >= options.max_traversal_depth {
                    continue;
                }
                let point = prepared[j].point(qx, qy, d_j);
                for &k in other.neighbors {
                    let Some((u, v, _)) = prepared[k].project(&point) else {
                        continue;
                    };
                    let (u, v) = (u.round(), v.round());
                    let next = &images[k];
                    if u >= 0.0
                        && v >= 0.0
                        && (u as usize) < next.width
                        && (v as usize) < next.height
                    {
                        let p = v as usize * next.width + u as usize;
                        if !used[k][p] {
                            stack.push((k, p, step + 1));
                        }
                    }
                }
            }
            let mut seen: Vec<u32> = members.iter().map(|&(j, _)| j as u32).collect();
            seen.sort_unstable();
            seen.dedup();
            if seen.len() < options.min_num_views {
                continue;
            }
            for c in &mut coords {
                c.clear();
            }
            let mut normal = Vector3::zeros();
            let mut color = [0.0f64; 3];
            for &(j, q) in &members {
                let other = &images[j];
                let p = prepared[j].point(q % other.width, q / other.width, other.depth[q] as f64);
                for k in 0..3 {
                    coords[k].push(p[k]);
                    color[k] += other.rgb[3 * q + k] as f64;
                }
                normal += normal_world(j, q);
            }
            let median = |v: &mut Vec<f64>| {
                v.sort_unstable_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let n = normal.normalize();
            let count = members.len() as f64;
            cloud.positions.push([
                median(&mut coords[0]),
                median(&mut coords[1]),
                median(&mut coords[2]),
            ]);
            cloud.normals.push([n.x as f32, n.y as f32, n.z as f32]);
            cloud
                .colors
                .push(color.map(|c| (c / count).round().clamp(0.0, 255.0) as u8));
            cloud.visibility.push(seen);
        }
    }
    cloud
}
