//! Two-view geometry of image pairs: configuration, inliers, relative pose and triangulation angle.

mod common;

use cairn_core::{Rigid3, Vector2};
use cairn_geometry::*;
use cairn_testkit::{PointLayout, SyntheticScene, gaussian_pair};
use common::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn scene(seed: u64, outliers: f64, points: PointLayout) -> SyntheticScene {
    SyntheticScene::generate(&scene_config(seed, 0.5, outliers, points)).expect("scene")
}

fn run(p: &Pair, scene: &SyntheticScene, calibrated: bool) -> TwoViewGeometry {
    let cam = &scene.cameras[0];
    let options = TwoViewOptions {
        ransac: RansacOptions {
            max_error_px: 2.0,
            seed: 9,
            ..Default::default()
        },
        ..Default::default()
    };
    two_view_geometry(&p.x1, &p.x2, calibrated.then_some((cam, cam)), &options).expect("two-view")
}

#[test]
fn general_scene_is_calibrated_with_pose_and_angle() {
    for (seed, outliers) in [(1, 0.0), (2, 0.3), (3, 0.6)] {
        let s = scene(seed, outliers, PointLayout::Volume);
        let p = pair_from_scene(&s, 0, 1);
        let g = run(&p, &s, true);
        assert_eq!(g.configuration, TwoViewConfiguration::Calibrated, "{g:?}");
        let (precision, recall) = precision_recall(&g.inlier_mask, &p.is_outlier);
        assert!(precision > 0.95 && recall > 0.95, "{precision} {recall}");
        let pose = g.cam2_from_cam1.expect("pose");
        let err = rotation_error_deg(&pose, &p.cam2_from_cam1);
        assert!(err < 0.5, "rotation error {err}°");
        // The true median angle of the inliers, from the true pose and noise-free points.
        let (t1, t2): (Vec<_>, Vec<_>) = (0..p.x1.len())
            .filter(|&i| !p.is_outlier[i])
            .map(|i| (p.x1n_true[i], p.x2n_true[i]))
            .unzip();
        let truth = median_triangulation_angle_deg(&p.cam2_from_cam1, &t1, &t2).expect("angle");
        let angle = g.median_tri_angle_deg.expect("angle");
        assert!(
            (angle - truth).abs() < 0.05 * truth,
            "median angle {angle}° vs {truth}°"
        );
        eprintln!(
            "seed {seed}: E {} F {} H {} inliers, rotation {err:.3}°, angle {angle:.2}° (true {truth:.2}°)",
            g.num_inliers_e, g.num_inliers_f, g.num_inliers_h
        );
    }
}

#[test]
fn without_cameras_the_pair_is_uncalibrated_or_planar_or_panoramic() {
    let s = scene(4, 0.3, PointLayout::Volume);
    let p = pair_from_scene(&s, 0, 1);
    let g = run(&p, &s, false);
    assert_eq!(g.configuration, TwoViewConfiguration::Uncalibrated);
    assert!(g.cam2_from_cam1.is_none() && g.e.is_none());
    let s = scene(5, 0.3, PointLayout::Plane);
    let p = pair_from_scene(&s, 0, 1);
    let g = run(&p, &s, false);
    assert_eq!(g.configuration, TwoViewConfiguration::PlanarOrPanoramic);
}

#[test]
fn planar_scene_is_planar() {
    for seed in [6, 7] {
        let s = scene(seed, 0.3, PointLayout::Plane);
        let p = pair_from_scene(&s, 0, 1);
        let g = run(&p, &s, true);
        assert_eq!(g.configuration, TwoViewConfiguration::Planar, "{g:?}");
        let (precision, recall) = precision_recall(&g.inlier_mask, &p.is_outlier);
        assert!(precision > 0.95 && recall > 0.95, "{precision} {recall}");
        if let Some(pose) = g.cam2_from_cam1 {
            eprintln!(
                "planar seed {seed}: rotation error {:.3}°",
                rotation_error_deg(&pose, &p.cam2_from_cam1)
            );
        }
    }
}

/// A second view from the same centre as image 0, turned by `angle_deg`: no parallax at all.
fn pure_rotation_pair(seed: u64, angle_deg: f64, outliers: f64) -> (Pair, SyntheticScene) {
    let s = scene(seed, 0.0, PointLayout::Volume);
    let im = &s.images[0];
    let cam = &s.cameras[0];
    let turn = cairn_core::rotation::quat_from_angle_axis(
        &(nalgebra::Vector3::new(0.3, 1.0, 0.1).normalize() * angle_deg.to_radians()),
    );
    let cam2_from_world = Rigid3::from_center(
        turn * im.cam_from_world.rotation,
        &im.cam_from_world.center(),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut p = make_pair(seed, 0.0, 0.0, PointLayout::Volume);
    p.x1.clear();
    p.x2.clear();
    p.is_outlier.clear();
    for kp in &im.keypoints {
        let x = s.points[kp.point3d_id.0 as usize];
        let Some(px) = cam.img_from_cam(&cam2_from_world.apply(&x)) else {
            continue;
        };
        if cam2_from_world.apply(&x).z <= 0.0 || !cam.contains(&px) {
            continue;
        }
        let (n1, n2) = gaussian_pair(&mut rng);
        let (n3, n4) = gaussian_pair(&mut rng);
        let outlier = rng.random::<f64>() < outliers;
        let x2 = if outlier {
            Vector2::new(rng.random::<f64>() * 640.0, rng.random::<f64>() * 480.0)
        } else {
            px + Vector2::new(n3, n4) * 0.5
        };
        p.x1.push(kp.xy + Vector2::new(n1, n2) * 0.5);
        p.x2.push(x2);
        p.is_outlier.push(outlier);
    }
    p.cam2_from_cam1 = cam2_from_world * im.cam_from_world.inverse();
    (p, s)
}

#[test]
fn pure_rotation_is_panoramic() {
    for (seed, outliers) in [(8, 0.0), (9, 0.3)] {
        let (p, s) = pure_rotation_pair(seed, 12.0, outliers);
        assert!(p.x1.len() > 100);
        let g = run(&p, &s, true);
        assert_eq!(g.configuration, TwoViewConfiguration::Panoramic, "{g:?}");
        let pose = g.cam2_from_cam1.expect("rotation");
        assert!(rotation_error_deg(&pose, &p.cam2_from_cam1) < 0.5);
        assert_eq!(pose.translation.norm(), 0.0);
        assert!(g.e.is_none_or(|e| e.iter().all(|v| v.is_finite())));
    }
}

#[test]
fn too_few_or_random_matches_are_degenerate() {
    let s = scene(10, 0.0, PointLayout::Volume);
    let mut p = pair_from_scene(&s, 0, 1);
    p.x1.truncate(10);
    p.x2.truncate(10);
    let g = run(&p, &s, true);
    assert_eq!(g.configuration, TwoViewConfiguration::Degenerate);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let random: Vec<_> = (0..200)
        .map(|_| Vector2::new(rng.random::<f64>() * 640.0, rng.random::<f64>() * 480.0))
        .collect();
    let random2: Vec<_> = (0..200)
        .map(|_| Vector2::new(rng.random::<f64>() * 640.0, rng.random::<f64>() * 480.0))
        .collect();
    let cam = &s.cameras[0];
    let g = two_view_geometry(
        &random,
        &random2,
        Some((cam, cam)),
        &TwoViewOptions {
            ransac: RansacOptions {
                max_error_px: 1.0,
                max_trials: 2000,
                ..Default::default()
            },
            min_num_inliers: 30,
            ..Default::default()
        },
    )
    .expect("runs");
    assert_eq!(g.configuration, TwoViewConfiguration::Degenerate, "{g:?}");
    assert!(matches!(
        two_view_geometry(&random, &random2[..5], None, &TwoViewOptions::default()),
        Err(GeometryError::LengthMismatch { .. })
    ));
}
