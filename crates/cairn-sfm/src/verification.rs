//! Geometric verification of an image pair, the one used everywhere: by the database stage of
//! `cairn-pipeline` (whose results the database stores) and by the mapper for pairs that reach it with
//! putative matches only (the course route, synthetic scenes). A pair verified once is never estimated
//! again: the stored [`PairGeometry`] reaches the mapper, which only derives a relative pose from it for
//! initial-pair candidates whose geometry has none (F estimated without trusted intrinsics), as COLMAP does.

use cairn_core::{Camera, ImageId, Rigid3};
use cairn_geometry::{
    TwoViewConfiguration, TwoViewOptions, essential_from_fundamental,
    median_triangulation_angle_deg, relative_pose_from_essential, two_view_geometry,
};
use nalgebra::{Matrix3, Vector2};

use crate::SfmError;

/// How many matches each model of a pair explained, when known (a database written by COLMAP does not
/// store them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InlierCounts {
    pub e: usize,
    pub f: usize,
    pub h: usize,
}

/// The verified geometry of an image pair `(a, b)`: its configuration, the inlier matches `(keypoint in a,
/// keypoint in b)`, the models that were estimated (F and H in pixels, `x_bᵀ F x_a = 0`, `x_b ~ H x_a`; E in
/// normalised coordinates), the relative pose `cam_b_from_cam_a` when the intrinsics were known, and the
/// median triangulation angle of the inliers.
#[derive(Clone, Debug, PartialEq)]
pub struct PairGeometry {
    pub configuration: TwoViewConfiguration,
    pub inlier_matches: Vec<(u32, u32)>,
    pub f: Option<Matrix3<f64>>,
    pub e: Option<Matrix3<f64>>,
    pub h: Option<Matrix3<f64>>,
    /// Unit translation (the scale of two views is free); zero for a panoramic pair.
    pub cam2_from_cam1: Option<Rigid3>,
    pub median_tri_angle_deg: Option<f64>,
    pub inlier_counts: Option<InlierCounts>,
}

impl PairGeometry {
    /// A pair without usable geometry (too few matches or inliers).
    pub fn degenerate() -> Self {
        Self {
            configuration: TwoViewConfiguration::Degenerate,
            inlier_matches: Vec::new(),
            f: None,
            e: None,
            h: None,
            cam2_from_cam1: None,
            median_tri_angle_deg: None,
            inlier_counts: None,
        }
    }

    pub fn num_inliers(&self) -> usize {
        self.inlier_matches.len()
    }

    pub fn is_degenerate(&self) -> bool {
        self.configuration == TwoViewConfiguration::Degenerate
    }
}

/// One pair's input: keypoint positions of both images (pixels, COLMAP's convention) and the matches.
#[derive(Clone, Copy, Debug)]
pub struct PairKeypoints<'a> {
    pub image_a: ImageId,
    pub image_b: ImageId,
    pub keypoints_a: &'a [Vector2<f64>],
    pub keypoints_b: &'a [Vector2<f64>],
    pub matches: &'a [(u32, u32)],
}

/// The positions of the matches in image a and in image b.
type MatchedPositions = (Vec<Vector2<f64>>, Vec<Vector2<f64>>);

impl PairKeypoints<'_> {
    /// The matched positions, or the first match whose keypoint index is out of range.
    fn positions(&self) -> Result<MatchedPositions, SfmError> {
        let mut x1 = Vec::with_capacity(self.matches.len());
        let mut x2 = Vec::with_capacity(self.matches.len());
        for &(ia, ib) in self.matches {
            for (image, index, keypoints) in [
                (self.image_a, ia, self.keypoints_a),
                (self.image_b, ib, self.keypoints_b),
            ] {
                if index as usize >= keypoints.len() {
                    return Err(SfmError::KeypointOutOfRange {
                        image,
                        index,
                        num_keypoints: keypoints.len(),
                        image_a: self.image_a,
                        image_b: self.image_b,
                    });
                }
            }
            x1.push(self.keypoints_a[ia as usize]);
            x2.push(self.keypoints_b[ib as usize]);
        }
        Ok((x1, x2))
    }
}

/// The RANSAC seed of a pair: derived from the run's seed and both image ids (in either order), so a
/// pair's result does not depend on which other pairs are verified or in which order.
pub fn pair_seed(seed: u64, a: ImageId, b: ImageId) -> u64 {
    let (lo, hi) = (a.0.min(b.0) as u64, a.0.max(b.0) as u64);
    // SplitMix64's finaliser over the packed ids: neighbouring pairs get unrelated seeds.
    let mut z = seed ^ (lo << 32 | hi).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Verifies one pair: E (when `cameras` are given: intrinsics to trust), F and H by RANSAC, COLMAP's
/// classification, the inlier matches and, with cameras, the relative pose and triangulation angle.
/// Returns the geometry and one inlier flag per match. Fewer matches than `options.min_num_inliers`
/// (or 8, the least the 8-point F needs) give a degenerate pair without trying. The RANSAC seed is
/// [`pair_seed`]`(seed, a, b)`.
pub fn verify_pair(
    pair: &PairKeypoints,
    cameras: Option<(&Camera, &Camera)>,
    options: &TwoViewOptions,
    seed: u64,
) -> Result<(PairGeometry, Vec<bool>), SfmError> {
    let (x1, x2) = pair.positions()?;
    let n = x1.len();
    if n < options.min_num_inliers.max(8) {
        return Ok((PairGeometry::degenerate(), vec![false; n]));
    }
    let mut options = options.clone();
    options.ransac.seed = pair_seed(seed, pair.image_a, pair.image_b);
    let g = two_view_geometry(&x1, &x2, cameras, &options)?;
    if g.configuration == TwoViewConfiguration::Degenerate {
        return Ok((PairGeometry::degenerate(), vec![false; n]));
    }
    let inlier_matches = pair
        .matches
        .iter()
        .zip(&g.inlier_mask)
        .filter_map(|(&m, &inlier)| inlier.then_some(m))
        .collect();
    let geometry = PairGeometry {
        configuration: g.configuration,
        inlier_matches,
        f: g.f,
        e: g.e,
        h: g.h.map(|h| h.h),
        cam2_from_cam1: g.cam2_from_cam1,
        median_tri_angle_deg: g.median_tri_angle_deg,
        inlier_counts: Some(InlierCounts {
            e: g.num_inliers_e,
            f: g.num_inliers_f,
            h: g.num_inliers_h,
        }),
    };
    Ok((geometry, g.inlier_mask))
}

/// The relative pose and median triangulation angle of a verified pair from its stored models and the
/// given cameras, without RANSAC: E itself, or E = K_bᵀ F K_a for an uncalibrated pair, decomposed with
/// the cheirality of the inliers (COLMAP's `EstimateTwoViewGeometryPose`). A pose that is already known
/// is kept and only the angle is computed. `None` for degenerate, panoramic or planar-or-panoramic pairs
/// and when no decomposition puts the inliers in front of both cameras.
pub fn pair_pose(
    geometry: &PairGeometry,
    keypoints_a: &[Vector2<f64>],
    keypoints_b: &[Vector2<f64>],
    cam_a: &Camera,
    cam_b: &Camera,
) -> Option<(Rigid3, f64)> {
    use TwoViewConfiguration as C;
    if !matches!(
        geometry.configuration,
        C::Calibrated | C::Uncalibrated | C::Planar
    ) {
        return None;
    }
    let (mut in1, mut in2) = (Vec::new(), Vec::new());
    for &(ia, ib) in &geometry.inlier_matches {
        let (pa, pb) = (keypoints_a.get(ia as usize)?, keypoints_b.get(ib as usize)?);
        in1.push(cam_a.cam_from_img(pa)?);
        in2.push(cam_b.cam_from_img(pb)?);
    }
    let pose = match geometry.cam2_from_cam1 {
        Some(pose) => pose,
        None => {
            let k = |cam: &Camera| {
                let f = cam.mean_focal_px();
                let pp = cam.principal_point();
                Matrix3::new(f, 0.0, pp.x, 0.0, f, pp.y, 0.0, 0.0, 1.0)
            };
            let e = match (geometry.configuration, geometry.e, geometry.f) {
                (C::Uncalibrated, _, Some(f)) | (_, None, Some(f)) => {
                    essential_from_fundamental(&f, &k(cam_a), &k(cam_b))?
                }
                (_, Some(e), _) => e,
                _ => return None,
            };
            relative_pose_from_essential(&e, &in1, &in2)?.cam2_from_cam1
        }
    };
    let angle = median_triangulation_angle_deg(&pose, &in1, &in2)?;
    Some((pose, angle))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_testkit::{CameraLayout, SceneConfig, SyntheticScene};

    /// Two views of a synthetic scene (0.5 px noise, 20 % outliers) and their putative matches.
    fn two_views() -> (SyntheticScene, Vec<(u32, u32)>) {
        let scene = SyntheticScene::generate(&SceneConfig {
            num_cameras: 2,
            num_points: 400,
            layout: CameraLayout::Random,
            noise_px: 0.5,
            outlier_fraction: 0.2,
            seed: 11,
            ..SceneConfig::default()
        })
        .unwrap();
        let matches = scene
            .correspondences()
            .iter()
            .map(|c| (c.point2d_idx_a, c.point2d_idx_b))
            .collect();
        (scene, matches)
    }

    fn xy(scene: &SyntheticScene, k: usize) -> Vec<Vector2<f64>> {
        scene.images[k].keypoints.iter().map(|p| p.xy).collect()
    }

    fn true_relative(scene: &SyntheticScene) -> Rigid3 {
        let (a, b) = (
            &scene.images[0].cam_from_world,
            &scene.images[1].cam_from_world,
        );
        let rotation = b.rotation * a.rotation.inverse();
        Rigid3::new(rotation, b.translation - rotation * a.translation)
    }

    #[test]
    fn pair_seed_is_symmetric_and_spreads() {
        let (a, b) = (ImageId(3), ImageId(9));
        assert_eq!(pair_seed(5, a, b), pair_seed(5, b, a));
        assert_ne!(pair_seed(5, a, b), pair_seed(6, a, b));
        assert_ne!(pair_seed(5, a, b), pair_seed(5, a, ImageId(10)));
    }

    #[test]
    fn verified_and_derived_poses_match_the_truth() {
        let (scene, matches) = two_views();
        let (ka, kb) = (xy(&scene, 0), xy(&scene, 1));
        let pair = PairKeypoints {
            image_a: scene.images[0].id,
            image_b: scene.images[1].id,
            keypoints_a: &ka,
            keypoints_b: &kb,
            matches: &matches,
        };
        let camera = &scene.cameras[0];
        let truth = true_relative(&scene);
        let angle = |p: &Rigid3| (p.rotation * truth.rotation.inverse()).angle().to_degrees();
        let direction = |p: &Rigid3| {
            p.translation
                .normalize()
                .dot(&truth.translation.normalize())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        };

        // With the intrinsics: E, calibrated, the pose.
        let options = TwoViewOptions::default();
        let (g, mask) = verify_pair(&pair, Some((camera, camera)), &options, 0).unwrap();
        assert_eq!(g.configuration, TwoViewConfiguration::Calibrated);
        assert_eq!(mask.iter().filter(|m| **m).count(), g.num_inliers());
        let pose = g.cam2_from_cam1.unwrap();
        assert!(
            angle(&pose) < 1.0 && direction(&pose) < 2.0,
            "{} {}",
            angle(&pose),
            direction(&pose)
        );
        assert!(g.inlier_counts.is_some() && g.median_tri_angle_deg.is_some());
        // The same seed gives the same result.
        assert_eq!(
            verify_pair(&pair, Some((camera, camera)), &options, 0)
                .unwrap()
                .0,
            g
        );

        // Without them: F only, no pose; the pose then comes from F and the cameras, without RANSAC.
        let (f_only, _) = verify_pair(&pair, None, &options, 0).unwrap();
        assert_eq!(f_only.configuration, TwoViewConfiguration::Uncalibrated);
        assert!(f_only.cam2_from_cam1.is_none() && f_only.e.is_none());
        let (pose, tri_angle_deg) = pair_pose(&f_only, &ka, &kb, camera, camera).unwrap();
        assert!(
            angle(&pose) < 1.5 && direction(&pose) < 3.0,
            "{} {}",
            angle(&pose),
            direction(&pose)
        );
        assert!(tri_angle_deg > 1.0, "{tri_angle_deg}");

        // Too few matches: degenerate, without trying.
        let few = PairKeypoints {
            matches: &matches[..7],
            ..pair
        };
        assert!(
            verify_pair(&few, None, &options, 0)
                .unwrap()
                .0
                .is_degenerate()
        );
        // An index beyond the keypoints is named.
        let bad = [(0u32, kb.len() as u32)];
        let e = verify_pair(
            &PairKeypoints {
                matches: &bad,
                ..pair
            },
            None,
            &options,
            0,
        );
        assert!(
            matches!(e, Err(SfmError::KeypointOutOfRange { .. })),
            "{e:?}"
        );
    }
}
