//! Registration of one image into the incremental model: the initial pair, the choice of the next
//! image by its 2-D-3-D correspondences (COLMAP's visibility pyramid) and PnP.

use cairn_core::{ImageId, Point3DId, Rigid3};
use cairn_geometry::{
    AbsolutePoseEstimator, PoseRefineOptions, Ransac, RansacOptions, refine_pose,
};
use cairn_scene::TrackElement;
use tracing::debug;

use crate::SfmError;
use crate::builder::ModelBuilder;
use crate::mapper::InitialPairReport;

/// Cells of a 2^l × 2^l grid over the image at levels l = 1 … 6 that hold a 2-D-3-D correspondence;
/// a cell counts 2^l the first time it is hit, so fine levels reward spread (Schönberger and Frahm 2016).
struct VisibilityPyramid {
    /// One bit per cell, the levels one after another (4 + 16 + … + 4096 cells).
    occupied: [u64; VISIBILITY_WORDS],
    score: u64,
}

const VISIBILITY_LEVELS: u32 = 6;
const VISIBILITY_WORDS: usize = (((4usize << (2 * VISIBILITY_LEVELS)) - 4) / 3).div_ceil(64);

impl Default for VisibilityPyramid {
    fn default() -> Self {
        Self {
            occupied: [0; VISIBILITY_WORDS],
            score: 0,
        }
    }
}

impl VisibilityPyramid {
    /// Adds a point at normalised image coordinates (0 to 1).
    fn add(&mut self, u: f64, v: f64) {
        let mut first_cell = 0usize;
        for level in 1..=VISIBILITY_LEVELS {
            let side = 1usize << level;
            let cx = ((u.clamp(0.0, 1.0) * side as f64) as usize).min(side - 1);
            let cy = ((v.clamp(0.0, 1.0) * side as f64) as usize).min(side - 1);
            let bit = first_cell + cy * side + cx;
            let (word, mask) = (bit / 64, 1u64 << (bit % 64));
            if self.occupied[word] & mask == 0 {
                self.occupied[word] |= mask;
                self.score += side as u64;
            }
            first_cell += side * side;
        }
    }
}

impl ModelBuilder<'_> {
    /// Sets up the initial pair `a` (at the origin) and `b` (unit baseline), triangulates the tracks they
    /// share, adjusts and filters. Returns the figure's data and the number of points kept.
    pub(crate) fn init_pair(
        &mut self,
        a: ImageId,
        b: ImageId,
        cam2_from_cam1: Rigid3,
    ) -> Result<(InitialPairReport, usize), SfmError> {
        self.rec.set_pose(a, Rigid3::identity());
        self.rec.set_pose(b, cam2_from_cam1);
        self.rec.register_image(a)?;
        self.rec.register_image(b)?;
        self.gauge = Some((a, b));
        let mut report = InitialPairReport {
            image_a: a,
            image_b: b,
            cam_from_world_a: Rigid3::identity(),
            cam_from_world_b: cam2_from_cam1,
            points_linear: Vec::new(),
            points_nonlinear: Vec::new(),
        };
        for t in 0..self.tracks.len() {
            let track = &self.tracks.tracks[t];
            let (Some(&na), Some(&nb)) = (
                track.iter().find(|n| n.0 == a),
                track.iter().find(|n| n.0 == b),
            ) else {
                continue;
            };
            let (Some(va), Some(vb)) = (self.view(na), self.view(nb)) else {
                continue;
            };
            let views = [va, vb];
            let Some((linear, refined)) = Self::triangulate(&views) else {
                continue;
            };
            let ok = views.iter().all(|v| {
                self.error_px(v.node, &refined)
                    .is_some_and(|e| e <= self.opts.tri_max_reproj_error_px)
            }) && Self::max_angle_deg(&[views[0].center, views[1].center], &refined)
                >= self.opts.tri_min_angle_deg;
            if !ok {
                continue;
            }
            report.points_linear.push(linear);
            report.points_nonlinear.push(refined);
            let color = self.color(na);
            self.rec.add_point3d(
                refined,
                color,
                vec![TrackElement::new(na.0, na.1), TrackElement::new(nb.0, nb.1)],
            )?;
        }
        debug!(
            points = self.rec.num_points3d(),
            "initial pair triangulated"
        );
        // Tight: everything that follows grows from these two views.
        self.global_ba(self.opts.final_ba_function_tolerance)?;
        self.filter(None)?;
        Ok((report, self.rec.num_points3d()))
    }

    /// For every unregistered image, how many of its keypoints belong to a track with a point.
    pub(crate) fn count_2d3d(&self) -> Vec<(ImageId, usize, u64)> {
        // Which tracks have a point, from the points' observations: one pass over the model instead of a
        // search through the track of every keypoint of every unregistered image.
        let mut has_point = vec![false; self.tracks.len()];
        for (_, point) in self.rec.points3d() {
            if let Some(&t) = point
                .track()
                .iter()
                .find_map(|el| self.tracks.track_of.get(&(el.image_id, el.point2d_idx)))
            {
                has_point[t] = true;
            }
        }
        self.rec
            .images()
            .filter(|i| !i.is_registered())
            .map(|i| {
                let (w, h) = self.rec.camera(i.camera_id()).map_or((1.0, 1.0), |c| {
                    (c.width.max(1) as f64, c.height.max(1) as f64)
                });
                let mut pyramid = VisibilityPyramid::default();
                let mut n = 0;
                for (k, p) in i.points2d().iter().enumerate() {
                    let seen = self
                        .tracks
                        .track_of
                        .get(&(i.id(), k as u32))
                        .is_some_and(|&t| has_point[t]);
                    if seen {
                        n += 1;
                        pyramid.add(p.xy.x / w, p.xy.y / h);
                    }
                }
                (i.id(), n, pyramid.score)
            })
            .collect()
    }

    /// Registers `image` by PnP RANSAC and refinement on its 2-D-3-D correspondences, and adds the inlier
    /// observations. `Ok(Err(reason))` when it cannot be registered.
    pub(crate) fn register(&mut self, image: ImageId) -> Result<Result<usize, String>, SfmError> {
        let Some(camera) = self.camera(image).cloned() else {
            return Ok(Err("no camera".into()));
        };
        let Some(num_kp) = self.rec.image(image).map(|i| i.points2d().len()) else {
            return Ok(Err("unknown image".into()));
        };
        let mut xn = Vec::new();
        let mut xyz = Vec::new();
        let mut corr: Vec<(u32, Point3DId)> = Vec::new();
        for k in 0..num_kp as u32 {
            let Some(&t) = self.tracks.track_of.get(&(image, k)) else {
                continue;
            };
            let Some(p) = self.point_of_track(t) else {
                continue;
            };
            let (Some(v), Some(point)) = (self.view((image, k)), self.rec.point3d(p)) else {
                continue;
            };
            xn.push(v.xn);
            xyz.push(point.xyz);
            corr.push((k, p));
        }
        if corr.len() < self.opts.min_num_2d3d {
            return Ok(Err(format!(
                "only {} 2-D-3-D correspondences (at least {} needed)",
                corr.len(),
                self.opts.min_num_2d3d
            )));
        }
        let focal_px = camera.mean_focal_px();
        let mut ransac = Ransac::msac(RansacOptions {
            max_error_px: self.opts.abs_pose_max_error_px,
            seed: self.opts.seed.wrapping_add(7919 * image.0 as u64 + 1),
            ..RansacOptions::default()
        })?;
        let estimator = AbsolutePoseEstimator::new(&xn, &xyz, focal_px);
        let report = ransac.estimate(&estimator);
        let Some(pose) = report.model else {
            return Ok(Err(format!(
                "PnP RANSAC found no pose from {} correspondences",
                corr.len()
            )));
        };
        let inliers = report.inlier_indices();
        let refined = refine_pose(
            &xn,
            &xyz,
            Some(&inliers),
            &pose,
            focal_px,
            &PoseRefineOptions::default(),
        )
        .map_or(pose, |r| r.cam_from_world);
        let max_sq = self.opts.abs_pose_max_error_px.powi(2);
        let inliers: Vec<usize> = (0..xn.len())
            .filter(|&i| {
                cairn_geometry::reprojection_error_sq(&refined, &xyz[i], &xn[i], focal_px) <= max_sq
            })
            .collect();
        let ratio = inliers.len() as f64 / corr.len() as f64;
        if inliers.len() < self.opts.abs_pose_min_inliers
            || ratio < self.opts.abs_pose_min_inlier_ratio
        {
            return Ok(Err(format!(
                "PnP: {} inliers of {} correspondences (at least {} and {:.0} % needed)",
                inliers.len(),
                corr.len(),
                self.opts.abs_pose_min_inliers,
                100.0 * self.opts.abs_pose_min_inlier_ratio
            )));
        }
        self.rec.set_pose(image, refined);
        self.rec.register_image(image)?;
        for &i in &inliers {
            let (k, p) = corr[i];
            self.rec.add_observation(p, TrackElement::new(image, k))?;
        }
        Ok(Ok(inliers.len()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_points_score_higher_than_bunched_ones() {
        let mut spread = VisibilityPyramid::default();
        let mut bunched = VisibilityPyramid::default();
        for i in 0..16 {
            let (a, b) = ((i % 4) as f64 / 4.0 + 0.1, (i / 4) as f64 / 4.0 + 0.1);
            spread.add(a, b);
            bunched.add(0.01 * a, 0.01 * b);
        }
        assert!(
            spread.score > 2 * bunched.score,
            "{} vs {}",
            spread.score,
            bunched.score
        );
        // A repeated point adds nothing; a point at the far corner stays in range.
        let before = spread.score;
        spread.add(0.1, 0.1);
        assert_eq!(spread.score, before);
        spread.add(1.0, 1.0);
        assert!(spread.score > before);
        assert_eq!(VISIBILITY_WORDS, 86);
    }
}
