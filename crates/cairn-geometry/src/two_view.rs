//! The two-view geometry of an image pair, as COLMAP estimates it (`EstimateCalibratedTwoViewGeometry`):
//! E (when the cameras are known) and F and H by RANSAC, a configuration chosen from their inlier counts,
//! the inlier matches, the relative pose and the median triangulation angle. This is what geometric
//! verification and the choice of the initial pair use.

use nalgebra::{Matrix3, Matrix3x4, Vector2};

use cairn_core::{Camera, Rigid3};

use crate::GeometryError;
use crate::essential::{
    EssentialEstimator, essential_from_fundamental, relative_pose_from_essential,
};
use crate::fundamental::{FundamentalEstimator, FundamentalMethod};
use crate::homography::{Homography, HomographyEstimator};
use crate::linalg::sorted_svd3;
use crate::ransac::{Ransac, RansacOptions};
use crate::triangulation::{depth, triangulate_two_view, triangulation_angle_rad};

/// What kind of pair this is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TwoViewConfiguration {
    /// Too few inliers for any model.
    Degenerate,
    /// Known cameras and an essential matrix that explains (almost) as many matches as F: a general scene
    /// seen with a baseline.
    Calibrated,
    /// F explains clearly more matches than E (wrong or unknown intrinsics).
    Uncalibrated,
    /// H explains (almost) all matches and the scene is a plane seen with a baseline.
    Planar,
    /// H explains (almost) all matches and is a rotation: the camera turned without moving (no parallax).
    Panoramic,
    /// H explains (almost) all matches, but without intrinsics plane and rotation cannot be told apart.
    PlanarOrPanoramic,
}

/// Options of [`two_view_geometry`]; defaults follow COLMAP's `TwoViewGeometryOptions`.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewOptions {
    /// The RANSAC options shared by the E, F and H estimations (threshold in pixels: default 4 px).
    pub ransac: RansacOptions,
    /// A model needs at least this many inliers. Default 15.
    pub min_num_inliers: usize,
    /// Calibrated when `inliers(E) / inliers(F)` exceeds this. Default 0.95.
    pub min_e_f_inlier_ratio: f64,
    /// Planar or panoramic when `inliers(H) / inliers(E or F)` exceeds this. Default 0.8.
    pub max_h_inlier_ratio: f64,
    /// Panoramic when the calibrated homography `K2⁻¹ H K1`, scaled to a unit middle singular value, has
    /// `σ1 - σ3` below this (a rotation has all three equal; a plane at distance `d` seen with baseline `b`
    /// spreads them by about `b / d`). Default 0.03.
    pub max_panoramic_spread: f64,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        Self {
            ransac: RansacOptions::default(),
            min_num_inliers: 15,
            min_e_f_inlier_ratio: 0.95,
            max_h_inlier_ratio: 0.8,
            max_panoramic_spread: 0.03,
        }
    }
}

impl TwoViewOptions {
    pub fn validate(&self) -> Result<(), GeometryError> {
        self.ransac.validate()?;
        let invalid = |field, value: f64, reason| GeometryError::InvalidOption {
            field,
            value: value.to_string(),
            reason,
        };
        if !(0.0..=1.0).contains(&self.min_e_f_inlier_ratio) {
            return Err(invalid(
                "min_e_f_inlier_ratio",
                self.min_e_f_inlier_ratio,
                "must be in [0, 1]",
            ));
        }
        if !(0.0..=1.0).contains(&self.max_h_inlier_ratio) {
            return Err(invalid(
                "max_h_inlier_ratio",
                self.max_h_inlier_ratio,
                "must be in [0, 1]",
            ));
        }
        if !(self.max_panoramic_spread.is_finite() && self.max_panoramic_spread >= 0.0) {
            return Err(invalid(
                "max_panoramic_spread",
                self.max_panoramic_spread,
                "must be finite and non-negative",
            ));
        }
        Ok(())
    }
}

/// The geometry of an image pair.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewGeometry {
    pub configuration: TwoViewConfiguration,
    /// One flag per match: an inlier of the model the configuration rests on (E, F or H).
    pub inlier_mask: Vec<bool>,
    pub num_inliers: usize,
    /// The estimated models (`None` when not estimated or not found). F and H are in pixels, E in
    /// normalised coordinates.
    pub e: Option<Matrix3<f64>>,
    pub f: Option<Matrix3<f64>>,
    pub h: Option<Homography>,
    pub num_inliers_e: usize,
    pub num_inliers_f: usize,
    pub num_inliers_h: usize,
    /// `cam2_from_cam1` (unit translation; zero for a panoramic pair), when the cameras are known.
    pub cam2_from_cam1: Option<Rigid3>,
    /// The median triangulation angle of the inliers in front of both cameras, in degrees.
    pub median_tri_angle_deg: Option<f64>,
}

/// Estimates the geometry of the matches `x1[i] ↔ x2[i]` (pixels). With `cameras` (of image 1 and 2), E is
/// estimated too, the pair can be calibrated, planar or panoramic, and the relative pose is reported;
/// without, only F and H (uncalibrated or planar-or-panoramic). Each RANSAC draws from its own seed derived
/// from `options.ransac.seed`.
pub fn two_view_geometry(
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    cameras: Option<(&Camera, &Camera)>,
    options: &TwoViewOptions,
) -> Result<TwoViewGeometry, GeometryError> {
    options.validate()?;
    if x1.len() != x2.len() {
        return Err(GeometryError::LengthMismatch {
            what: "x2",
            got: x2.len(),
            expected: x1.len(),
        });
    }
    let n = x1.len();
    let ransac_with_seed = |offset: u64| {
        Ransac::msac(RansacOptions {
            seed: options.ransac.seed.wrapping_add(offset),
            ..options.ransac.clone()
        })
    };
    let f_report = ransac_with_seed(1)?.estimate(&FundamentalEstimator::new(
        x1,
        x2,
        FundamentalMethod::EightPoint,
    ));
    let h_report = ransac_with_seed(2)?.estimate(&HomographyEstimator::new(x1, x2));
    let mut geometry = TwoViewGeometry {
        configuration: TwoViewConfiguration::Degenerate,
        inlier_mask: vec![false; n],
        num_inliers: 0,
        e: None,
        f: f_report.model,
        h: h_report.model,
        num_inliers_e: 0,
        num_inliers_f: f_report.num_inliers,
        num_inliers_h: h_report.num_inliers,
        cam2_from_cam1: None,
        median_tri_angle_deg: None,
    };
    let min = options.min_num_inliers;
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let (nf, nh) = (geometry.num_inliers_f, geometry.num_inliers_h);

    let Some((cam1, cam2)) = cameras else {
        let (config, mask) = if nf >= min {
            if ratio(nh, nf) > options.max_h_inlier_ratio {
                (
                    TwoViewConfiguration::PlanarOrPanoramic,
                    &h_report.inlier_mask,
                )
            } else {
                (TwoViewConfiguration::Uncalibrated, &f_report.inlier_mask)
            }
        } else if nh >= min {
            (
                TwoViewConfiguration::PlanarOrPanoramic,
                &h_report.inlier_mask,
            )
        } else {
            return Ok(geometry);
        };
        geometry.configuration = config;
        geometry.inlier_mask = mask.clone();
        geometry.num_inliers = geometry.inlier_mask.iter().filter(|b| **b).count();
        return Ok(geometry);
    };

    let unproject =
        |cam: &Camera, pts: &[Vector2<f64>]| -> Result<Vec<Vector2<f64>>, GeometryError> {
            pts.iter()
                .enumerate()
                .map(|(index, p)| {
                    cam.cam_from_img(p).ok_or(GeometryError::Unprojectable {
                        index,
                        x: p.x,
                        y: p.y,
                    })
                })
                .collect()
        };
    let x1n = unproject(cam1, x1)?;
    let x2n = unproject(cam2, x2)?;
    let px_per_unit = 0.5 * (cam1.mean_focal_px() + cam2.mean_focal_px());
    let e_report = ransac_with_seed(3)?.estimate(&EssentialEstimator::new(&x1n, &x2n, px_per_unit));
    geometry.e = e_report.model;
    geometry.num_inliers_e = e_report.num_inliers;
    let ne = e_report.num_inliers;

    let (config, mask) = if ratio(ne, nf) > options.min_e_f_inlier_ratio && ne >= min {
        if ratio(nh, ne) > options.max_h_inlier_ratio {
            let mask = if nh > ne {
                &h_report.inlier_mask
            } else {
                &e_report.inlier_mask
            };
            (TwoViewConfiguration::PlanarOrPanoramic, mask)
        } else {
            (TwoViewConfiguration::Calibrated, &e_report.inlier_mask)
        }
    } else if nf >= min {
        if ratio(nh, nf) > options.max_h_inlier_ratio {
            (
                TwoViewConfiguration::PlanarOrPanoramic,
                &h_report.inlier_mask,
            )
        } else {
            (TwoViewConfiguration::Uncalibrated, &f_report.inlier_mask)
        }
    } else if nh >= min {
        (
            TwoViewConfiguration::PlanarOrPanoramic,
            &h_report.inlier_mask,
        )
    } else {
        return Ok(geometry);
    };
    geometry.configuration = config;
    geometry.inlier_mask = mask.clone();
    geometry.num_inliers = geometry.inlier_mask.iter().filter(|b| **b).count();

    let k = |cam: &Camera| {
        let f = cam.mean_focal_px();
        let pp = cam.principal_point();
        Matrix3::new(f, 0.0, pp.x, 0.0, f, pp.y, 0.0, 0.0, 1.0)
    };
    let (k1, k2) = (k(cam1), k(cam2));
    if config == TwoViewConfiguration::PlanarOrPanoramic {
        // The calibrated homography of a pure rotation is a rotation (up to scale).
        let rotation = geometry
            .h
            .and_then(|h| Some(k2.try_inverse()? * h.h * k1))
            .and_then(|hc| {
                let (u, s, v) = sorted_svd3(&hc)?;
                let spread = (s[0] - s[2]) / s[1];
                let mut r = u * v.transpose();
                if r.determinant() < 0.0 {
                    r = -r;
                }
                (spread < options.max_panoramic_spread).then_some(r)
            });
        if let Some(r) = rotation {
            geometry.configuration = TwoViewConfiguration::Panoramic;
            geometry.cam2_from_cam1 = Some(Rigid3::new(
                cairn_core::rotation::quat_from_matrix(&r),
                nalgebra::Vector3::zeros(),
            ));
            geometry.median_tri_angle_deg = Some(0.0);
            return Ok(geometry);
        }
        geometry.configuration = TwoViewConfiguration::Planar;
    }

    // The pose rests on E: the 5-point E is valid for planar scenes too; in the uncalibrated case E comes
    // from F and the intrinsics.
    let e = match config {
        TwoViewConfiguration::Uncalibrated => geometry
            .f
            .and_then(|f| essential_from_fundamental(&f, &k1, &k2)),
        _ => geometry.e,
    };
    let Some(e) = e else {
        return Ok(geometry);
    };
    let (in1, in2): (Vec<_>, Vec<_>) = (0..n)
        .filter(|&i| geometry.inlier_mask[i])
        .map(|i| (x1n[i], x2n[i]))
        .unzip();
    let Some(pose) = relative_pose_from_essential(&e, &in1, &in2) else {
        return Ok(geometry);
    };
    geometry.cam2_from_cam1 = Some(pose.cam2_from_cam1);
    geometry.median_tri_angle_deg =
        median_triangulation_angle_deg(&pose.cam2_from_cam1, &in1, &in2);
    Ok(geometry)
}

/// The median angle (degrees) between the rays of the matches that triangulate in front of both cameras.
pub fn median_triangulation_angle_deg(
    cam2_from_cam1: &Rigid3,
    x1n: &[Vector2<f64>],
    x2n: &[Vector2<f64>],
) -> Option<f64> {
    let p1 = Matrix3x4::identity();
    let p2 = cam2_from_cam1.matrix();
    let c1 = nalgebra::Vector3::zeros();
    let c2 = cam2_from_cam1.center();
    let mut angles: Vec<f64> = x1n
        .iter()
        .zip(x2n)
        .filter_map(|(a, b)| {
            let x = triangulate_two_view(&p1, &p2, a, b)?;
            (x.z > 0.0 && depth(&p2, &x) > 0.0).then(|| triangulation_angle_rad(&c1, &c2, &x))
        })
        .collect();
    if angles.is_empty() {
        return None;
    }
    let mid = angles.len() / 2;
    let (_, m, _) = angles.select_nth_unstable_by(mid, f64::total_cmp);
    Some(m.to_degrees())
}
