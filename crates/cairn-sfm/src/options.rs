//! The mapper's options: plain fields with documented defaults and a [`MapperOptions::validate`].

use cairn_geometry::TwoViewOptions;
use cairn_optim::IntrinsicsGroups;

use crate::SfmError;

/// Which mapper builds the model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MapperKind {
    /// One image after another from an initial pair (COLMAP's incremental mapper).
    #[default]
    Incremental,
    /// Every rotation at once from the view graph, then every position and point at once (GLOMAP, COLMAP 4's
    /// `global_mapper`), then global bundle adjustment.
    Global,
}

impl MapperKind {
    pub const ALL: [MapperKind; 2] = [MapperKind::Incremental, MapperKind::Global];

    pub fn name(self) -> &'static str {
        match self {
            MapperKind::Incremental => "incremental",
            MapperKind::Global => "global",
        }
    }
}

impl std::fmt::Display for MapperKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for MapperKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        MapperKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown mapper {s:?} (incremental or global)"))
    }
}

/// The global mapper's own options ([`MapperKind::Global`]); triangulation, bundle adjustment and
/// filtering take the shared fields of [`MapperOptions`].
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalOptions {
    /// A pair enters the view graph with at least this many inliers. Default 30 (GLOMAP's).
    pub min_pair_inliers: usize,
    /// A pair that closes triangles of the view graph is kept when at least one of them has its three
    /// relative rotations compose to within this angle of the identity, in degrees. Default 5.
    pub max_triplet_error_deg: f64,
    /// After rotation averaging, a pair whose relative rotation disagrees with the averaged rotations by
    /// more than this is dropped and the rotations averaged again, in degrees. Default 10 (GLOMAP's).
    pub max_rotation_error_deg: f64,
    /// Iterations of the robust rotation averaging (L1, then Geman-McClure IRLS). Default 100.
    pub rotation_max_iterations: usize,
    /// Scale of the Geman-McClure loss of rotation averaging, in degrees. Default 5.
    pub rotation_loss_scale_deg: f64,
    /// Global positioning uses at most this many tracks per image (the longest first). Default 1000.
    pub positioning_max_tracks_per_image: usize,
    /// Levenberg-Marquardt iterations of global positioning. Default 100.
    pub positioning_max_iterations: usize,
    /// Scale of the Huber loss of global positioning on the direction residual (unitless, about the sine
    /// of the angle between a ray and its point). Default 0.1 (GLOMAP's).
    pub positioning_loss_scale: f64,
    /// After positioning, an observation whose ray is further than this from its point stays out of the
    /// model, and a positioning whose median observation is further did not converge: nothing is
    /// registered then. In degrees. Default 3.
    pub positioning_max_angle_deg: f64,
}

impl Default for GlobalOptions {
    fn default() -> Self {
        Self {
            min_pair_inliers: 30,
            max_triplet_error_deg: 5.0,
            max_rotation_error_deg: 10.0,
            rotation_max_iterations: 100,
            rotation_loss_scale_deg: 5.0,
            positioning_max_tracks_per_image: 1000,
            positioning_max_iterations: 100,
            positioning_loss_scale: 0.1,
            positioning_max_angle_deg: 3.0,
        }
    }
}

impl GlobalOptions {
    pub fn validate(&self) -> Result<(), SfmError> {
        let bad = |field, value: String, reason| {
            Err(SfmError::InvalidOption {
                field,
                value,
                reason,
            })
        };
        for (field, v) in [
            ("global.max_triplet_error_deg", self.max_triplet_error_deg),
            ("global.max_rotation_error_deg", self.max_rotation_error_deg),
            (
                "global.rotation_loss_scale_deg",
                self.rotation_loss_scale_deg,
            ),
            ("global.positioning_loss_scale", self.positioning_loss_scale),
            (
                "global.positioning_max_angle_deg",
                self.positioning_max_angle_deg,
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v.to_string(), "must be finite and positive");
            }
        }
        for (field, v) in [
            ("global.min_pair_inliers", self.min_pair_inliers),
            (
                "global.rotation_max_iterations",
                self.rotation_max_iterations,
            ),
            (
                "global.positioning_max_tracks_per_image",
                self.positioning_max_tracks_per_image,
            ),
            (
                "global.positioning_max_iterations",
                self.positioning_max_iterations,
            ),
        ] {
            if v == 0 {
                return bad(field, v.to_string(), "must be at least 1");
            }
        }
        Ok(())
    }
}

/// Options of [`crate::Mapper`]. Thresholds in pixels, angles in degrees. Defaults follow COLMAP's
/// incremental mapper where the course data do not ask for something else.
#[derive(Clone, Debug, PartialEq)]
pub struct MapperOptions {
    /// Incremental or global. Default incremental.
    pub kind: MapperKind,
    /// The global mapper's own options.
    pub global: GlobalOptions,
    /// Geometric verification of every pair (E, F and H by RANSAC; 4 px by default).
    pub two_view: TwoViewOptions,
    /// A verified pair with fewer inliers than this adds nothing to the tracks. Default 15.
    pub min_pair_inliers: usize,
    /// The initial pair needs at least this many inliers. Default 50.
    pub init_min_inliers: usize,
    /// … and a median triangulation angle of at least this, in degrees. Default 2.
    pub init_min_tri_angle_deg: f64,
    /// … and a homography that explains at most this fraction of its E/F inliers (not a plane or a pure
    /// rotation). Default 0.8.
    pub init_max_h_inlier_ratio: f64,
    /// At most this many candidate initial pairs are reconstructed; the one whose two-view model keeps
    /// the most points is kept. Default 5.
    pub init_num_candidates: usize,
    /// The initial pair is accepted when at least this many points survive its bundle adjustment. Default 30.
    pub init_min_points: usize,
    /// An image is registered only when it sees at least this many triangulated tracks. Default 12.
    pub min_num_2d3d: usize,
    /// PnP RANSAC inlier threshold, in pixels. Default 4.
    pub abs_pose_max_error_px: f64,
    /// A registration needs this many PnP inliers… Default 12.
    pub abs_pose_min_inliers: usize,
    /// … and this fraction of its 2-D-3-D correspondences. Default 0.25.
    pub abs_pose_min_inlier_ratio: f64,
    /// How often an image may fail to register (it is retried once more tracks are triangulated). Default 2.
    pub max_registration_attempts: usize,
    /// A new point needs two rays at least this far apart, in degrees. Default 1.5.
    pub tri_min_angle_deg: f64,
    /// … and every observation within this reprojection error, in pixels. Default 4.
    pub tri_max_reproj_error_px: f64,
    /// After bundle adjustment an observation above this error is removed, in pixels. Default 4.
    pub filter_max_reproj_error_px: f64,
    /// After bundle adjustment a point whose widest ray angle is below this is removed, in degrees. Default 1.5.
    pub filter_min_tri_angle_deg: f64,
    /// Local bundle adjustment refines the new image and this many of its best-connected neighbours. Default 6.
    pub local_ba_num_images: usize,
    pub local_ba_max_iterations: usize,
    /// Local bundle adjustment stops when a step changes the cost by less than this fraction: the next
    /// images and the global adjustments refine further, so a loose tolerance only saves time. Default 1e-4.
    pub local_ba_function_tolerance: f64,
    pub global_ba_max_iterations: usize,
    /// The same for the global bundle adjustments while images are being added. Default 1e-4: the
    /// final rounds converge the model anyway, and on templeRing the looser stop cut the time of these
    /// adjustments by two thirds with the same poses.
    pub global_ba_function_tolerance: f64,
    /// The same for the final global bundle adjustments and that of the initial pair. Default 1e-6.
    pub final_ba_function_tolerance: f64,
    /// A global bundle adjustment runs whenever the model has grown by this factor since the last one. Default 1.5.
    pub global_ba_growth_ratio: f64,
    /// At most this many rounds of retriangulation, global bundle adjustment and filtering at the end.
    /// Default 3.
    pub final_ba_rounds: usize,
    /// The final rounds stop once a round changes (creates, continues or removes) fewer than this
    /// fraction of the observations (COLMAP's `ba_global_max_refinement_change`), or no fewer than the
    /// round before it (the same observations re-added and removed again). Default 0.0005.
    pub final_ba_min_change: f64,
    /// Scale of the robust (Cauchy) loss of bundle adjustment, in pixels; 0 for plain least squares.
    /// Default 1.
    pub ba_loss_scale_px: f64,
    /// The intrinsics refined by global bundle adjustment (local bundle adjustment holds them): none when
    /// the calibration is known (the course, given `--camera-params`), COLMAP's focal and distortion
    /// otherwise. Default none.
    pub refine_intrinsics: IntrinsicsGroups,
    /// The seed from which every RANSAC seed is derived.
    pub seed: u64,
}

impl Default for MapperOptions {
    fn default() -> Self {
        Self {
            kind: MapperKind::Incremental,
            global: GlobalOptions::default(),
            two_view: TwoViewOptions::default(),
            min_pair_inliers: 15,
            init_min_inliers: 50,
            init_min_tri_angle_deg: 2.0,
            init_max_h_inlier_ratio: 0.8,
            init_num_candidates: 5,
            init_min_points: 30,
            min_num_2d3d: 12,
            abs_pose_max_error_px: 4.0,
            abs_pose_min_inliers: 12,
            abs_pose_min_inlier_ratio: 0.25,
            max_registration_attempts: 2,
            tri_min_angle_deg: 1.5,
            tri_max_reproj_error_px: 4.0,
            filter_max_reproj_error_px: 4.0,
            filter_min_tri_angle_deg: 1.5,
            local_ba_num_images: 6,
            local_ba_max_iterations: 25,
            local_ba_function_tolerance: 1e-4,
            global_ba_max_iterations: 100,
            global_ba_function_tolerance: 1e-4,
            final_ba_function_tolerance: 1e-6,
            global_ba_growth_ratio: 1.5,
            final_ba_rounds: 3,
            final_ba_min_change: 0.0005,
            ba_loss_scale_px: 1.0,
            refine_intrinsics: IntrinsicsGroups::NONE,
            seed: 0,
        }
    }
}

impl MapperOptions {
    /// Checks every field; [`SfmError::InvalidOption`] names the first one out of range.
    pub fn validate(&self) -> Result<(), SfmError> {
        self.two_view.validate()?;
        self.global.validate()?;
        let bad = |field, value: String, reason| {
            Err(SfmError::InvalidOption {
                field,
                value,
                reason,
            })
        };
        let positive = [
            ("init_min_tri_angle_deg", self.init_min_tri_angle_deg),
            (
                "local_ba_function_tolerance",
                self.local_ba_function_tolerance,
            ),
            (
                "global_ba_function_tolerance",
                self.global_ba_function_tolerance,
            ),
            (
                "final_ba_function_tolerance",
                self.final_ba_function_tolerance,
            ),
            ("abs_pose_max_error_px", self.abs_pose_max_error_px),
            ("tri_max_reproj_error_px", self.tri_max_reproj_error_px),
            (
                "filter_max_reproj_error_px",
                self.filter_max_reproj_error_px,
            ),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v.to_string(), "must be finite and positive");
            }
        }
        let non_negative = [
            ("tri_min_angle_deg", self.tri_min_angle_deg),
            ("filter_min_tri_angle_deg", self.filter_min_tri_angle_deg),
            ("ba_loss_scale_px", self.ba_loss_scale_px),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, v.to_string(), "must be finite and non-negative");
            }
        }
        for (field, v) in [
            ("init_max_h_inlier_ratio", self.init_max_h_inlier_ratio),
            ("abs_pose_min_inlier_ratio", self.abs_pose_min_inlier_ratio),
            ("final_ba_min_change", self.final_ba_min_change),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, v.to_string(), "must be in [0, 1]");
            }
        }
        if !(self.global_ba_growth_ratio.is_finite() && self.global_ba_growth_ratio > 1.0) {
            return bad(
                "global_ba_growth_ratio",
                self.global_ba_growth_ratio.to_string(),
                "must be finite and above 1",
            );
        }
        for (field, v) in [
            ("init_num_candidates", self.init_num_candidates),
            ("min_num_2d3d", self.min_num_2d3d),
            ("abs_pose_min_inliers", self.abs_pose_min_inliers),
            ("max_registration_attempts", self.max_registration_attempts),
            ("init_min_points", self.init_min_points),
        ] {
            if v == 0 {
                return bad(field, v.to_string(), "must be at least 1");
            }
        }
        if self.abs_pose_min_inliers < 4 {
            return bad(
                "abs_pose_min_inliers",
                self.abs_pose_min_inliers.to_string(),
                "P3P needs at least 4 (3 plus one to check)",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        assert!(MapperOptions::default().validate().is_ok());
        let o = MapperOptions {
            tri_max_reproj_error_px: -1.0,
            ..Default::default()
        };
        match o.validate() {
            Err(SfmError::InvalidOption { field, .. }) => {
                assert_eq!(field, "tri_max_reproj_error_px")
            }
            other => panic!("{other:?}"),
        }
    }
}
