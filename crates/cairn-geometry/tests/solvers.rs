//! Every minimal solver recovers the ground truth among its candidates on random non-degenerate samples of
//! noise-free synthetic scenes, and gives no candidate (never NaN, never a panic) on degenerate samples.

mod common;

use cairn_geometry::*;
use cairn_testkit::PointLayout;
use common::*;
use nalgebra::{Matrix3, Vector2};

fn gather(v: &[Vector2<f64>], idx: &[usize]) -> Vec<Vector2<f64>> {
    idx.iter().map(|&i| v[i]).collect()
}

fn true_fundamental(p: &Pair) -> Matrix3<f64> {
    let e = essential_from_pose(&p.cam2_from_cam1).expect("baseline");
    let kinv = p.k.try_inverse().expect("K");
    kinv.transpose() * e * kinv
}

#[test]
fn fundamental_8pt_recovers_truth() {
    let p = make_pair(1, 0.0, 0.0, PointLayout::Volume);
    let f_true = true_fundamental(&p);
    let mut state = 3;
    let mut models = Vec::new();
    for _ in 0..50 {
        let s = pick(p.x1.len(), 8, &mut state);
        models.clear();
        fundamental_8pt(
            &gather(&p.x1_true, &s),
            &gather(&p.x2_true, &s),
            &mut models,
        );
        assert_eq!(models.len(), 1);
        assert!(
            projective_distance(&models[0], &f_true) < 1e-6,
            "{}",
            projective_distance(&models[0], &f_true)
        );
        assert!(models[0].determinant().abs() < 1e-12);
    }
}

#[test]
fn fundamental_7pt_recovers_truth() {
    let p = make_pair(2, 0.0, 0.0, PointLayout::Volume);
    let f_true = true_fundamental(&p);
    let mut state = 5;
    let mut models = Vec::new();
    for _ in 0..50 {
        let s = pick(p.x1.len(), 7, &mut state);
        models.clear();
        fundamental_7pt(
            &gather(&p.x1_true, &s),
            &gather(&p.x2_true, &s),
            &mut models,
        );
        assert!(!models.is_empty() && models.len() <= 3);
        let best = models
            .iter()
            .map(|f| projective_distance(f, &f_true))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "{best}");
    }
}

#[test]
fn essential_5pt_recovers_truth() {
    let p = make_pair(3, 0.0, 0.0, PointLayout::Volume);
    let e_true = essential_from_pose(&p.cam2_from_cam1).expect("baseline");
    let mut state = 7;
    let mut models = Vec::new();
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let s = pick(p.x1.len(), 5, &mut state);
        models.clear();
        essential_5pt(
            &gather(&p.x1n_true, &s),
            &gather(&p.x2n_true, &s),
            &mut models,
        );
        assert!(models.len() <= 10);
        let best = models
            .iter()
            .map(|e| projective_distance(e, &e_true))
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(best);
        for e in &models {
            assert!(e.iter().all(|v| v.is_finite()));
        }
    }
    assert!(worst < 1e-6, "worst distance to the true E: {worst}");
}

#[test]
fn homography_4pt_recovers_truth() {
    let p = make_pair(4, 0.0, 0.0, PointLayout::Plane);
    assert!(p.x1.len() > 20);
    let mut h_all = Vec::new();
    homography_4pt(&p.x1_true, &p.x2_true, &mut h_all);
    let h_true = h_all[0].h;
    let mut state = 11;
    let mut models = Vec::new();
    for _ in 0..50 {
        let s = pick(p.x1.len(), 4, &mut state);
        models.clear();
        homography_4pt(
            &gather(&p.x1_true, &s),
            &gather(&p.x2_true, &s),
            &mut models,
        );
        assert_eq!(models.len(), 1);
        assert!(projective_distance(&models[0].h, &h_true) < 1e-6);
        for (a, b) in p.x1_true.iter().zip(&p.x2_true) {
            assert!(symmetric_transfer_error_sq(&models[0], a, b) < 1e-12);
        }
    }
}

#[test]
fn essential_from_fundamental_and_poses() {
    let p = make_pair(5, 0.0, 0.0, PointLayout::Volume);
    let f = true_fundamental(&p);
    let e = essential_from_fundamental(&f, &p.k, &p.k).expect("E");
    let e_true = essential_from_pose(&p.cam2_from_cam1).expect("E");
    assert!(projective_distance(&e, &e_true) < 1e-9);
    let pose = relative_pose_from_essential(&e, &p.x1n_true, &p.x2n_true).expect("pose");
    assert_eq!(pose.num_in_front, p.x1.len());
    assert!(rotation_error_deg(&pose.cam2_from_cam1, &p.cam2_from_cam1) < 1e-6);
    let t_true = p.cam2_from_cam1.translation.normalize();
    assert!((pose.cam2_from_cam1.translation - t_true).norm() < 1e-6);
}

#[test]
fn degenerate_samples_give_no_candidate() {
    let mut models = Vec::new();
    // Coplanar scene points: the 8-point null space is three-dimensional.
    let p = make_pair(6, 0.0, 0.0, PointLayout::Plane);
    fundamental_8pt(&p.x1_true[..8], &p.x2_true[..8], &mut models);
    assert!(models.is_empty(), "coplanar 8-point gave {models:?}");
    fundamental_7pt(&p.x1_true[..7], &p.x2_true[..7], &mut models);
    assert!(models.iter().all(|m| m.iter().all(|v| v.is_finite())));
    models.clear();
    // Repeated points and collinear points.
    let same = vec![Vector2::new(1.0, 2.0); 8];
    fundamental_8pt(&same, &same, &mut models);
    essential_5pt(&same[..5], &same[..5], &mut models);
    fundamental_7pt(&same[..7], &same[..7], &mut models);
    assert!(models.is_empty());
    let line: Vec<_> = (0..8)
        .map(|i| Vector2::new(i as f64, 2.0 * i as f64))
        .collect();
    let mut hs = Vec::new();
    homography_4pt(&line[..4], &line[..4], &mut hs);
    assert!(hs.is_empty());
    let nan = vec![Vector2::new(f64::NAN, 0.0); 8];
    fundamental_8pt(&nan, &nan, &mut models);
    essential_5pt(&nan[..5], &nan[..5], &mut models);
    homography_4pt(&nan[..4], &nan[..4], &mut hs);
    assert!(models.is_empty() && hs.is_empty());
}

fn pose_distance(a: &cairn_core::Rigid3, b: &cairn_core::Rigid3) -> (f64, f64) {
    (
        rotation_error_deg(a, b),
        (a.translation - b.translation).norm(),
    )
}

#[test]
fn p3p_recovers_truth() {
    let a = make_absolute(21, 0.0, 0.0);
    let mut state = 13;
    let mut models = Vec::new();
    for _ in 0..200 {
        let s = pick(a.xn.len(), 3, &mut state);
        let xn: Vec<_> = s.iter().map(|&i| a.xn_true[i]).collect();
        let pw: Vec<_> = s.iter().map(|&i| a.points_in_world[i]).collect();
        models.clear();
        p3p(&xn, &pw, &mut models);
        assert!(!models.is_empty() && models.len() <= 4);
        let best = models
            .iter()
            .map(|m| {
                let (r, t) = pose_distance(m, &a.cam_from_world);
                r + t
            })
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "best pose distance {best}");
    }
}

#[test]
fn pnp_dlt_and_refinement() {
    let a = make_absolute(22, 0.0, 0.0);
    let pose = pnp_dlt(&a.xn_true, &a.points_in_world).expect("pose");
    let (r, t) = pose_distance(&pose, &a.cam_from_world);
    assert!(r < 1e-6 && t < 1e-6, "{r} {t}");
    // With noise: the DLT is close, the refinement closer, and never worse in cost.
    let a = make_absolute(23, 0.5, 0.0);
    let dlt = pnp_dlt(&a.xn, &a.points_in_world).expect("pose");
    let refined = refine_pose(
        &a.xn,
        &a.points_in_world,
        None,
        &dlt,
        a.focal_px,
        &PoseRefineOptions::default(),
    )
    .expect("refine");
    assert!(refined.final_cost <= refined.initial_cost);
    let (r_dlt, _) = pose_distance(&dlt, &a.cam_from_world);
    let (r_ref, _) = pose_distance(&refined.cam_from_world, &a.cam_from_world);
    assert!(
        r_ref < 0.1,
        "refined rotation error {r_ref}° (DLT {r_dlt}°)"
    );
    // Mean reprojection error close to the noise level (0.5 px per coordinate → ~0.7 px).
    let rms = (refined.final_cost / a.xn.len() as f64).sqrt();
    assert!(rms < 1.0, "rms {rms}");
    // A robust loss from a perturbed start on data with outliers.
    let a = make_absolute(24, 0.5, 0.2);
    let start = cairn_core::Rigid3::new(
        cairn_core::rotation::quat_from_angle_axis(&nalgebra::Vector3::new(0.02, -0.01, 0.015))
            * a.cam_from_world.rotation,
        a.cam_from_world.translation + nalgebra::Vector3::new(0.05, -0.03, 0.02),
    );
    let options = PoseRefineOptions {
        loss: Loss::Cauchy { scale_px: 2.0 },
        ..PoseRefineOptions::default()
    };
    let refined = refine_pose(
        &a.xn,
        &a.points_in_world,
        None,
        &start,
        a.focal_px,
        &options,
    )
    .expect("refine");
    let (r, t) = pose_distance(&refined.cam_from_world, &a.cam_from_world);
    assert!(r < 0.2 && t < 0.02, "robust refinement: {r}° {t}");
}

#[test]
fn triangulation_linear_and_nonlinear() {
    let scene = cairn_testkit::SyntheticScene::generate(&cairn_testkit::SceneConfig {
        num_cameras: 5,
        noise_px: 0.5,
        seed: 31,
        ..Default::default()
    })
    .expect("scene");
    let cam = &scene.cameras[0];
    let poses: Vec<_> = scene
        .images
        .iter()
        .map(|im| im.cam_from_world.matrix())
        .collect();
    let mut checked = 0;
    for (pid, point) in scene.points.iter().enumerate() {
        let mut ps = Vec::new();
        let mut obs = Vec::new();
        let mut obs_true = Vec::new();
        for (im, pose) in scene.images.iter().zip(&poses) {
            if let Some(kp) = im.keypoints.iter().find(|k| k.point3d_id.0 as usize == pid) {
                ps.push(*pose);
                obs.push(cam.cam_from_img(&kp.xy).expect("unproject"));
                obs_true.push(cam.cam_from_img(&kp.xy_true).expect("unproject"));
            }
        }
        if ps.len() < 3 {
            continue;
        }
        let exact = triangulate_dlt(&ps, &obs_true).expect("point");
        assert!((exact - point).norm() < 1e-8);
        let dlt = triangulate_dlt(&ps, &obs).expect("point");
        let nl = triangulate_nonlinear(&ps, &obs, &dlt, 10).expect("point");
        let cost = |x: &nalgebra::Vector3<f64>| -> f64 {
            ps.iter()
                .zip(&obs)
                .map(|(p, o)| {
                    let q = p.fixed_view::<3, 3>(0, 0) * x + p.column(3);
                    (nalgebra::Vector2::new(q.x / q.z, q.y / q.z) - o).norm_squared()
                })
                .sum()
        };
        assert!(cost(&nl) <= cost(&dlt) + 1e-15);
        checked += 1;
    }
    assert!(checked > 50);
    // The angle: rays from (0,0,0) and (1,0,0) to (0.5, 0, 0.5) meet at 90°.
    let a = triangulation_angle_rad(
        &nalgebra::Vector3::zeros(),
        &nalgebra::Vector3::x(),
        &nalgebra::Vector3::new(0.5, 0.0, 0.5),
    );
    assert!((a.to_degrees() - 90.0).abs() < 1e-9);
    // Parallel rays from one centre: no point, no NaN.
    let p = nalgebra::Matrix3x4::identity();
    assert!(
        triangulate_dlt(
            &[p, p],
            &[
                nalgebra::Vector2::new(0.1, 0.2),
                nalgebra::Vector2::new(0.1, 0.2)
            ]
        )
        .is_none()
    );
}

#[test]
fn collinear_points_give_no_pose() {
    let line: Vec<_> = (0..8)
        .map(|i| nalgebra::Vector3::new(i as f64, 0.5 * i as f64, 5.0 + i as f64))
        .collect();
    let xn: Vec<_> = line
        .iter()
        .map(|p| nalgebra::Vector2::new(p.x / p.z, p.y / p.z))
        .collect();
    let mut models = Vec::new();
    p3p(&xn[..3], &line[..3], &mut models);
    assert!(models.is_empty());
    assert!(pnp_dlt(&xn, &line).is_none());
    let nan = vec![nalgebra::Vector2::new(f64::NAN, 1.0); 3];
    p3p(&nan, &line[..3], &mut models);
    assert!(models.is_empty());
}

#[test]
fn homography_refinement_never_increases_the_transfer_error() {
    let p = make_pair(41, 0.5, 0.0, PointLayout::Plane);
    let mut hs = Vec::new();
    homography_4pt(&p.x1, &p.x2, &mut hs);
    let dlt = hs[0];
    let all: Vec<usize> = (0..p.x1.len()).collect();
    let refined = refine_homography(&dlt, &p.x1, &p.x2, &all, 20).expect("refined");
    let cost =
        |h: &Homography, a: &[nalgebra::Vector2<f64>], b: &[nalgebra::Vector2<f64>]| -> f64 {
            a.iter()
                .zip(b)
                .map(|(x, y)| symmetric_transfer_error_sq(h, x, y))
                .sum()
        };
    // Never worse on the data it fits; still consistent with the noise-free points (within 1 px RMS).
    assert!(cost(&refined, &p.x1, &p.x2) <= cost(&dlt, &p.x1, &p.x2));
    assert!((cost(&refined, &p.x1_true, &p.x2_true) / p.x1.len() as f64).sqrt() < 1.0);
}
