//! The model under construction, shared by both mappers: triangulation of tracks, continuation and
//! retriangulation, bundle adjustment (local, global and the final rounds) and filtering of
//! observations. The incremental mapper adds registration ([`crate::registration`]); the global mapper
//! sets every pose at once and then calls the same triangulation and refinement.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use cairn_core::{Camera, ImageId, Point3DId};
use cairn_geometry::{triangulate_dlt, triangulate_nonlinear, triangulation_angle_rad};
use cairn_optim::{IntrinsicsGroups, Loss, SolverOptions};
use cairn_scene::{Reconstruction, TrackElement};
use nalgebra::{Matrix3x4, Vector2, Vector3};
use tracing::info;

use crate::ba::{Adjustment, adjust};
use crate::input::{Node, Tracks};
use crate::summary::BaReport;
use crate::{MapperOptions, SfmError};

/// The mapper's working state.
pub(crate) struct ModelBuilder<'a> {
    pub opts: &'a MapperOptions,
    pub rec: Reconstruction,
    pub tracks: Tracks,
    pub colors: HashMap<ImageId, &'a [[u8; 3]]>,
    /// The initial pair: the first image's pose and one translation coordinate of the second fix the
    /// similarity that images alone cannot determine.
    pub gauge: Option<(ImageId, ImageId)>,
    pub num_local_ba: usize,
    pub num_global_ba: usize,
}

/// One view of a point: pose matrix, normalised coordinates, camera centre.
pub(crate) struct View {
    pub node: Node,
    pub pose: Matrix3x4<f64>,
    pub xn: Vector2<f64>,
    pub center: Vector3<f64>,
}

impl ModelBuilder<'_> {
    pub(crate) fn camera(&self, image: ImageId) -> Option<&Camera> {
        let im = self.rec.image(image)?;
        self.rec.camera(im.camera_id())
    }

    pub(crate) fn is_registered(&self, image: ImageId) -> bool {
        self.rec.image(image).is_some_and(|i| i.is_registered())
    }

    pub(crate) fn point_of_node(&self, node: Node) -> Option<Point3DId> {
        self.rec.image(node.0)?.point2d(node.1)?.point3d_id
    }

    pub(crate) fn point_of_track(&self, t: usize) -> Option<Point3DId> {
        self.tracks.tracks[t]
            .iter()
            .find_map(|&n| self.point_of_node(n))
    }

    /// The reprojection error (px) of `xyz` in keypoint `node`, `None` when behind the camera or unprojectable.
    pub(crate) fn error_px(&self, node: Node, xyz: &Vector3<f64>) -> Option<f64> {
        let image = self.rec.image(node.0)?;
        let camera = self.rec.camera(image.camera_id())?;
        let in_cam = image.cam_from_world.apply(xyz);
        if in_cam.z <= f64::EPSILON {
            return None;
        }
        let px = camera.img_from_cam(&in_cam)?;
        Some((px - image.point2d(node.1)?.xy).norm())
    }

    pub(crate) fn view(&self, node: Node) -> Option<View> {
        let image = self.rec.image(node.0)?;
        let camera = self.rec.camera(image.camera_id())?;
        let xn = camera.cam_from_img(&image.point2d(node.1)?.xy)?;
        Some(View {
            node,
            pose: image.cam_from_world.matrix(),
            xn,
            center: image.cam_from_world.center(),
        })
    }

    pub(crate) fn color(&self, node: Node) -> [u8; 3] {
        self.colors
            .get(&node.0)
            .and_then(|c| c.get(node.1 as usize))
            .copied()
            .unwrap_or([128, 128, 128])
    }

    /// Triangulates from `views`: DLT, then the non-linear refinement (kept only when it succeeds). Returns
    /// `(linear, refined)`.
    pub(crate) fn triangulate(views: &[View]) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let poses: Vec<Matrix3x4<f64>> = views.iter().map(|v| v.pose).collect();
        let xs: Vec<Vector2<f64>> = views.iter().map(|v| v.xn).collect();
        let linear = triangulate_dlt(&poses, &xs)?;
        let refined = triangulate_nonlinear(&poses, &xs, &linear, 10).unwrap_or(linear);
        Some((linear, refined))
    }

    pub(crate) fn max_angle_deg(centers: &[Vector3<f64>], xyz: &Vector3<f64>) -> f64 {
        let mut best: f64 = 0.0;
        for (i, a) in centers.iter().enumerate() {
            for b in &centers[i + 1..] {
                best = best.max(triangulation_angle_rad(a, b, xyz));
            }
        }
        best.to_degrees()
    }

    /// Triangulates `views` and keeps the ones within the error threshold and in front; re-triangulates
    /// once without the rejected ones. `None` when fewer than two views survive or the angle is too small.
    pub(crate) fn triangulate_checked(
        &self,
        mut views: Vec<View>,
    ) -> Option<(Vector3<f64>, Vec<View>)> {
        let max_err = self.opts.tri_max_reproj_error_px;
        for _ in 0..2 {
            if views.len() < 2 {
                return None;
            }
            let (_, xyz) = Self::triangulate(&views)?;
            let before = views.len();
            views.retain(|v| self.error_px(v.node, &xyz).is_some_and(|e| e <= max_err));
            if views.len() == before {
                let centers: Vec<Vector3<f64>> = views.iter().map(|v| v.center).collect();
                return (Self::max_angle_deg(&centers, &xyz) >= self.opts.tri_min_angle_deg)
                    .then_some((xyz, views));
            }
        }
        None
    }

    /// Adds the point of track `t` from its registered keypoints; whether it did.
    pub(crate) fn add_track_point(&mut self, t: usize) -> Result<bool, SfmError> {
        let views: Vec<View> = self.tracks.tracks[t]
            .iter()
            .filter(|n| self.is_registered(n.0) && self.point_of_node(**n).is_none())
            .filter_map(|&n| self.view(n))
            .collect();
        let Some((xyz, views)) = self.triangulate_checked(views) else {
            return Ok(false);
        };
        let color = self.color(views[0].node);
        let track: Vec<TrackElement> = views
            .iter()
            .map(|v| TrackElement::new(v.node.0, v.node.1))
            .collect();
        self.rec.add_point3d(xyz, color, track)?;
        Ok(true)
    }

    /// Adds the free registered keypoints of track `t` that its point reprojects into within the threshold.
    pub(crate) fn continue_track(&mut self, t: usize, point: Point3DId) -> Result<usize, SfmError> {
        let Some(xyz) = self.rec.point3d(point).map(|p| p.xyz) else {
            return Ok(0);
        };
        let nodes: Vec<Node> = self.tracks.tracks[t]
            .iter()
            .copied()
            .filter(|&n| self.is_registered(n.0) && self.point_of_node(n).is_none())
            .filter(|&n| {
                self.error_px(n, &xyz)
                    .is_some_and(|e| e <= self.opts.tri_max_reproj_error_px)
            })
            .collect();
        for &n in &nodes {
            self.rec
                .add_observation(point, TrackElement::new(n.0, n.1))?;
        }
        Ok(nodes.len())
    }

    /// Triangulates the tracks of `image`'s keypoints that have no point yet.
    pub(crate) fn triangulate_image(&mut self, image: ImageId) -> Result<usize, SfmError> {
        let Some(num_kp) = self.rec.image(image).map(|i| i.points2d().len()) else {
            return Ok(0);
        };
        let mut created = 0;
        for k in 0..num_kp as u32 {
            let Some(&t) = self.tracks.track_of.get(&(image, k)) else {
                continue;
            };
            if self.point_of_track(t).is_none() && self.add_track_point(t)? {
                created += 1;
            }
        }
        Ok(created)
    }

    /// Retriangulation over all tracks: new points where a track has none, and tracks continued into
    /// registered images whose keypoint the point reprojects into. Returns `(created, continued)`.
    pub(crate) fn retriangulate(&mut self) -> Result<(usize, usize), SfmError> {
        let (mut created, mut continued) = (0, 0);
        for t in 0..self.tracks.len() {
            match self.point_of_track(t) {
                Some(p) => continued += self.continue_track(t, p)?,
                None => created += usize::from(self.add_track_point(t)?),
            }
        }
        Ok((created, continued))
    }

    /// Bundle adjustment of `points` with the poses of `free` images refined and every other pose that
    /// sees them held constant; the intrinsics groups `refine` refined, the others held.
    pub(crate) fn bundle_adjust(
        &mut self,
        free: &BTreeSet<ImageId>,
        points: &[Point3DId],
        (max_iterations, function_tolerance): (usize, f64),
        fix_scale: bool,
        refine: IntrinsicsGroups,
    ) -> Result<Option<BaReport>, SfmError> {
        let loss = if self.opts.ba_loss_scale_px > 0.0 {
            Loss::Cauchy {
                scale_px: self.opts.ba_loss_scale_px,
            }
        } else {
            Loss::Trivial
        };
        let adjustment = Adjustment {
            free,
            points,
            gauge: self.gauge,
            fix_scale,
            refine,
            solver: SolverOptions {
                max_iterations,
                function_tolerance,
                loss,
                ..SolverOptions::default()
            },
        };
        adjust(&mut self.rec, &adjustment)
    }

    pub(crate) fn all_points(&self) -> Vec<Point3DId> {
        self.rec.points3d().map(|(id, _)| id).collect()
    }

    /// Global bundle adjustment to `function_tolerance`.
    pub(crate) fn global_ba(
        &mut self,
        function_tolerance: f64,
    ) -> Result<Option<BaReport>, SfmError> {
        let free: BTreeSet<ImageId> = self.rec.registered_images().map(|i| i.id()).collect();
        let points = self.all_points();
        self.num_global_ba += 1;
        // Two views cannot tell focal length from depth: intrinsics wait for a third image.
        let refine = if free.len() >= 3 {
            self.opts.refine_intrinsics
        } else {
            IntrinsicsGroups::NONE
        };
        self.bundle_adjust(
            &free,
            &points,
            (self.opts.global_ba_max_iterations, function_tolerance),
            true,
            refine,
        )
    }

    /// Global adjustment during the incremental phase: adjust, filter, retriangulate.
    pub(crate) fn global_round(&mut self) -> Result<(), SfmError> {
        self.global_ba(self.opts.global_ba_function_tolerance)?;
        self.filter(None)?;
        self.retriangulate()?;
        Ok(())
    }

    /// Local bundle adjustment around `image`: it and its best-connected registered neighbours are refined
    /// with the points they see; cameras outside that set hold the gauge.
    pub(crate) fn local_ba(&mut self, image: ImageId) -> Result<(), SfmError> {
        let mut shared: BTreeMap<ImageId, usize> = BTreeMap::new();
        let Some(im) = self.rec.image(image) else {
            return Ok(());
        };
        for p2d in im.points2d() {
            let Some(point) = p2d.point3d_id.and_then(|p| self.rec.point3d(p)) else {
                continue;
            };
            for el in point.track() {
                if el.image_id != image {
                    *shared.entry(el.image_id).or_default() += 1;
                }
            }
        }
        let mut neighbours: Vec<(ImageId, usize)> = shared.into_iter().collect();
        neighbours.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut free: BTreeSet<ImageId> = neighbours
            .iter()
            .take(self.opts.local_ba_num_images)
            .map(|n| n.0)
            .collect();
        free.insert(image);
        let mut points = BTreeSet::new();
        for &id in &free {
            if let Some(im) = self.rec.image(id) {
                points.extend(im.points2d().iter().filter_map(|p| p.point3d_id));
            }
        }
        let points: Vec<Point3DId> = points.into_iter().collect();
        let all_free = free.len() == self.rec.num_reg_images();
        self.num_local_ba += 1;
        self.bundle_adjust(
            &free,
            &points,
            (
                self.opts.local_ba_max_iterations,
                self.opts.local_ba_function_tolerance,
            ),
            all_free,
            IntrinsicsGroups::NONE,
        )?;
        self.filter(Some(&points))?;
        Ok(())
    }

    /// Removes observations above the error threshold (or behind their camera) and points whose rays are
    /// too close to parallel. Returns the number of observations removed.
    pub(crate) fn filter(&mut self, points: Option<&[Point3DId]>) -> Result<usize, SfmError> {
        let max_error_px = self.opts.filter_max_reproj_error_px;
        self.filter_with(points, max_error_px)
    }

    /// [`Self::filter`] with its own error threshold, in pixels.
    pub(crate) fn filter_with(
        &mut self,
        points: Option<&[Point3DId]>,
        max_error_px: f64,
    ) -> Result<usize, SfmError> {
        let points = match points {
            Some(p) => p.to_vec(),
            None => self.all_points(),
        };
        let mut removed = 0;
        for pid in points {
            let Some(point) = self.rec.point3d(pid) else {
                continue;
            };
            let xyz = point.xyz;
            let bad: Vec<TrackElement> = point
                .track()
                .iter()
                .copied()
                .filter(|el| {
                    self.error_px((el.image_id, el.point2d_idx), &xyz)
                        .is_none_or(|e| e > max_error_px)
                })
                .collect();
            for el in bad {
                if self.rec.point3d(pid).is_none() {
                    break;
                }
                removed += 1;
                self.rec.remove_observation(el.image_id, el.point2d_idx)?;
            }
            let Some(point) = self.rec.point3d(pid) else {
                continue;
            };
            let centers: Vec<Vector3<f64>> = point
                .track()
                .iter()
                .filter_map(|el| self.rec.image(el.image_id))
                .map(|i| i.cam_from_world.center())
                .collect();
            if Self::max_angle_deg(&centers, &point.xyz) < self.opts.filter_min_tri_angle_deg {
                removed += point.track().len();
                self.rec.delete_point3d(pid)?;
            }
        }
        Ok(removed)
    }

    /// The reprojection error of every observation, px.
    pub(crate) fn observation_errors(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.rec.num_observations());
        for (_, point) in self.rec.points3d() {
            for el in point.track() {
                if let Some(e) = self.error_px((el.image_id, el.point2d_idx), &point.xyz) {
                    out.push(e);
                }
            }
        }
        out
    }

    /// The final rounds of retriangulation, global bundle adjustment and filtering, until a round changes
    /// too few observations (or no fewer than the round before). Returns the last adjustment's report.
    pub(crate) fn final_rounds(
        &mut self,
        function_tolerance: f64,
    ) -> Result<Option<BaReport>, SfmError> {
        let mut last = None;
        if self.rec.num_reg_images() < 2 {
            return Ok(last);
        }
        let mut last_changed = usize::MAX;
        for round in 0..self.opts.final_ba_rounds {
            let (created, continued) = self.retriangulate()?;
            let ba = self.global_ba(function_tolerance)?;
            let removed = self.filter(None)?;
            info!(
                round,
                created,
                continued,
                removed,
                points = self.rec.num_points3d(),
                "global bundle adjustment"
            );
            last = ba;
            let changed = created + continued + removed;
            let observations = cairn_scene::ModelStats::of(&self.rec).observations;
            if (changed as f64) < self.opts.final_ba_min_change * observations as f64
                || changed >= last_changed
            {
                break;
            }
            last_changed = changed;
        }
        Ok(last)
    }
}
