//! RANSAC with every estimator on synthetic scenes (0.5 px noise, fixed seeds): the relative rotation within
//! 0.5° and the inliers with precision and recall above 95 % at 0, 30 and 60 % outliers.

mod common;

use cairn_geometry::*;
use cairn_testkit::PointLayout;
use common::*;

const OUTLIER_RATIOS: [f64; 3] = [0.0, 0.3, 0.6];
const SEEDS: [u64; 3] = [101, 202, 303];

fn options(max_error_px: f64, seed: u64) -> RansacOptions {
    RansacOptions {
        max_error_px,
        seed,
        ..RansacOptions::default()
    }
}

fn check(
    name: &str,
    ratio: f64,
    seed: u64,
    rot_err_deg: f64,
    report_mask: &[bool],
    is_outlier: &[bool],
    trials: usize,
) {
    let (precision, recall) = precision_recall(report_mask, is_outlier);
    let actual = is_outlier.iter().filter(|o| **o).count() as f64 / is_outlier.len() as f64;
    eprintln!(
        "{name}: outliers {:.0}% (actual {:.1}%, n = {}), seed {seed}: rotation {rot_err_deg:.3}°, precision {precision:.3}, recall {recall:.3}, trials {trials}",
        ratio * 100.0,
        actual * 100.0,
        is_outlier.len()
    );
    assert!(rot_err_deg < 0.5, "{name}: rotation error {rot_err_deg}°");
    assert!(precision > 0.95, "{name}: precision {precision}");
    assert!(recall > 0.95, "{name}: recall {recall}");
}

#[test]
fn fundamental_ransac_8pt_and_7pt() {
    for method in [FundamentalMethod::EightPoint, FundamentalMethod::SevenPoint] {
        for ratio in OUTLIER_RATIOS {
            for seed in SEEDS {
                let p = make_pair(seed, 0.5, ratio, PointLayout::Volume);
                let report = Ransac::msac(options(2.0, seed))
                    .expect("options")
                    .estimate(&FundamentalEstimator::new(&p.x1, &p.x2, method));
                let f = report.model.expect("a model");
                let e = essential_from_fundamental(&f, &p.k, &p.k).expect("E");
                let (in1, in2): (Vec<_>, Vec<_>) = report
                    .inlier_indices()
                    .iter()
                    .map(|&i| (p.x1n[i], p.x2n[i]))
                    .unzip();
                let pose = relative_pose_from_essential(&e, &in1, &in2).expect("pose");
                let err = rotation_error_deg(&pose.cam2_from_cam1, &p.cam2_from_cam1);
                check(
                    &format!("F {method:?}"),
                    ratio,
                    seed,
                    err,
                    &report.inlier_mask,
                    &p.is_outlier,
                    report.num_trials,
                );
            }
        }
    }
}

#[test]
fn essential_ransac_5pt() {
    for ratio in OUTLIER_RATIOS {
        for seed in SEEDS {
            let p = make_pair(seed, 0.5, ratio, PointLayout::Volume);
            let report = Ransac::msac(options(2.0, seed))
                .expect("options")
                .estimate(&EssentialEstimator::new(&p.x1n, &p.x2n, p.focal_px));
            let e = report.model.expect("a model");
            let (in1, in2): (Vec<_>, Vec<_>) = report
                .inlier_indices()
                .iter()
                .map(|&i| (p.x1n[i], p.x2n[i]))
                .unzip();
            let pose = relative_pose_from_essential(&e, &in1, &in2).expect("pose");
            let err = rotation_error_deg(&pose.cam2_from_cam1, &p.cam2_from_cam1);
            check(
                "E 5-point",
                ratio,
                seed,
                err,
                &report.inlier_mask,
                &p.is_outlier,
                report.num_trials,
            );
        }
    }
}

#[test]
fn homography_ransac() {
    for ratio in OUTLIER_RATIOS {
        for seed in SEEDS {
            let p = make_pair(seed, 0.5, ratio, PointLayout::Plane);
            let report = Ransac::msac(options(4.0, seed))
                .expect("options")
                .estimate(&HomographyEstimator::new(&p.x1, &p.x2));
            let h = report.model.expect("a model");
            // H carries no rotation by itself: judge it by its transfer error on the noise-free inliers.
            let max_err = p
                .x1_true
                .iter()
                .zip(&p.x2_true)
                .map(|(a, b)| symmetric_transfer_error_sq(&h, a, b).sqrt())
                .fold(0.0, f64::max);
            assert!(
                max_err < 2.0,
                "H transfer error on true points {max_err} px"
            );
            check(
                "H 4-point",
                ratio,
                seed,
                0.0,
                &report.inlier_mask,
                &p.is_outlier,
                report.num_trials,
            );
        }
    }
}

#[test]
fn absolute_pose_ransac_p3p() {
    for ratio in OUTLIER_RATIOS {
        for seed in SEEDS {
            let a = make_absolute(seed, 0.5, ratio);
            let report = Ransac::msac(options(2.0, seed)).expect("options").estimate(
                &AbsolutePoseEstimator::new(&a.xn, &a.points_in_world, a.focal_px),
            );
            let pose = report.model.expect("a model");
            let err = rotation_error_deg(&pose, &a.cam_from_world);
            check(
                "PnP (P3P)",
                ratio,
                seed,
                err,
                &report.inlier_mask,
                &a.is_outlier,
                report.num_trials,
            );
        }
    }
}

#[test]
fn same_seed_same_report_and_no_data_no_model() {
    let p = make_pair(7, 0.5, 0.3, PointLayout::Volume);
    let run = |seed| {
        Ransac::msac(options(2.0, seed))
            .expect("options")
            .estimate(&EssentialEstimator::new(&p.x1n, &p.x2n, p.focal_px))
    };
    assert_eq!(run(5), run(5));
    let empty: Vec<nalgebra::Vector2<f64>> = Vec::new();
    let report = Ransac::msac(RansacOptions::default())
        .expect("options")
        .estimate(&FundamentalEstimator::new(
            &empty,
            &empty,
            FundamentalMethod::EightPoint,
        ));
    assert!(report.model.is_none() && report.num_trials == 0);
    // Pure noise: a model may or may not be found, but never NaN and never a panic.
    let noise: Vec<_> = (0..50)
        .map(|i| nalgebra::Vector2::new((i * 37 % 640) as f64, (i * 91 % 480) as f64))
        .collect();
    let noise2: Vec<_> = (0..50)
        .map(|i| nalgebra::Vector2::new((i * 53 % 640) as f64, (i * 17 % 480) as f64))
        .collect();
    let report = Ransac::msac(options(1.0, 1))
        .expect("options")
        .estimate(&HomographyEstimator::new(&noise, &noise2));
    if let Some(h) = report.model {
        assert!(h.h.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn options_are_validated() {
    for bad in [
        RansacOptions {
            max_error_px: 0.0,
            ..Default::default()
        },
        RansacOptions {
            max_error_px: f64::NAN,
            ..Default::default()
        },
        RansacOptions {
            confidence: 1.0,
            ..Default::default()
        },
        RansacOptions {
            min_trials: 20,
            max_trials: 10,
            ..Default::default()
        },
        RansacOptions {
            max_trials: 0,
            min_trials: 0,
            ..Default::default()
        },
        RansacOptions {
            min_inlier_ratio: 1.5,
            ..Default::default()
        },
    ] {
        assert!(matches!(
            Ransac::msac(bad),
            Err(GeometryError::InvalidOption { .. })
        ));
    }
    assert_eq!(required_trials(1.0, 8, 0.99), 1);
    assert_eq!(required_trials(0.0, 8, 0.99), usize::MAX);
    // 50 % inliers, s = 4, p = 0.99: log(0.01) / log(1 - 1/16) = 71.4.
    assert_eq!(required_trials(0.5, 4, 0.99), 72);
}
