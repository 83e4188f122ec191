//! Property tests of the rotation algebra and Umeyama's alignment.

use cairn_core::rotation::{
    angle_axis_from_quat, matrix_from_quat, quat_from_angle_axis, quat_from_matrix, quat_from_wxyz,
    quat_to_wxyz,
};
use cairn_core::{Rigid3, Sim3, Vector3};
use proptest::prelude::*;

fn vec3(range: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

/// Angle-axis vectors with angles below π (where the vector is unique).
fn angle_axis() -> impl Strategy<Value = Vector3<f64>> {
    vec3(1.0).prop_filter_map("zero axis", |v| {
        let n = v.norm();
        (n > 1e-6 && n < 1.0).then(|| v * (std::f64::consts::PI * 0.999))
    })
}

proptest! {
    #[test]
    fn angle_axis_round_trip(aa in angle_axis()) {
        let back = angle_axis_from_quat(&quat_from_angle_axis(&aa));
        prop_assert!((back - aa).norm() < 1e-10, "{aa:?} -> {back:?}");
    }

    #[test]
    fn quaternion_matrix_angle_axis_agree(aa in angle_axis(), p in vec3(10.0)) {
        let q = quat_from_angle_axis(&aa);
        let m = matrix_from_quat(&q);
        // The same rotation three ways: quaternion, matrix, Rodrigues' formula.
        let theta = aa.norm();
        let k = aa / theta;
        let rodrigues = p * theta.cos() + k.cross(&p) * theta.sin() + k * k.dot(&p) * (1.0 - theta.cos());
        prop_assert!((q * p - m * p).norm() < 1e-12 * (1.0 + p.norm()));
        prop_assert!((q * p - rodrigues).norm() < 1e-12 * (1.0 + p.norm()));
        let q2 = quat_from_matrix(&m);
        prop_assert!(q2.angle_to(&q) < 1e-12);
        let q3 = quat_from_wxyz(quat_to_wxyz(&q)).unwrap();
        prop_assert!(q3.angle_to(&q) < 1e-15);
    }

    #[test]
    fn matrix_round_trip_at_every_angle(axis in vec3(1.0), angle in 0.0..=std::f64::consts::PI) {
        prop_assume!(axis.norm() > 1e-3);
        // Half turns included: the angle range is closed at π.
        let q = quat_from_angle_axis(&(axis.normalize() * angle));
        let back = quat_from_matrix(&matrix_from_quat(&q));
        prop_assert!(back.angle_to(&q) < 1e-11, "{angle}: {}", back.angle_to(&q));
    }

    #[test]
    fn umeyama_recovers_half_turns(axis in vec3(1.0), pts in proptest::collection::vec(vec3(5.0), 4..20)) {
        prop_assume!(axis.norm() > 1e-3);
        let centroid = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        prop_assume!(pts.iter().map(|p| (p - centroid).norm()).fold(0.0, f64::max) > 0.5);
        let truth = Sim3::new(1.5, quat_from_angle_axis(&(axis.normalize() * std::f64::consts::PI)), Vector3::new(1.0, 2.0, 3.0));
        let dst: Vec<_> = pts.iter().map(|p| truth.apply(p)).collect();
        let est = Sim3::umeyama(&pts, &dst).expect("alignment");
        prop_assert!(est.rotation.angle_to(&truth.rotation) < 1e-8);
    }

    #[test]
    fn composition_matches_matrices(a in angle_axis(), b in angle_axis(), ta in vec3(5.0), tb in vec3(5.0), p in vec3(5.0)) {
        let x = Rigid3::new(quat_from_angle_axis(&a), ta);
        let y = Rigid3::new(quat_from_angle_axis(&b), tb);
        let m = matrix_from_quat(&x.rotation) * matrix_from_quat(&y.rotation);
        let composed = x * y;
        prop_assert!((matrix_from_quat(&composed.rotation) - m).norm() < 1e-12);
        prop_assert!((composed.apply(&p) - x.apply(&y.apply(&p))).norm() < 1e-11);
        prop_assert!((composed.inverse().apply(&composed.apply(&p)) - p).norm() < 1e-11);
    }

    #[test]
    fn umeyama_recovers_a_random_similarity(
        aa in angle_axis(), t in vec3(10.0), log_scale in -3.0f64..3.0,
        pts in proptest::collection::vec(vec3(5.0), 4..40),
    ) {
        let truth = Sim3::new(log_scale.exp(), quat_from_angle_axis(&aa), t);
        let dst: Vec<_> = pts.iter().map(|p| truth.apply(p)).collect();
        // Skip nearly collinear draws: the similarity is not unique there.
        let centroid = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let spread = pts.iter().map(|p| (p - centroid).norm()).fold(0.0, f64::max);
        prop_assume!(spread > 0.5);
        let est = Sim3::umeyama(&pts, &dst).expect("alignment");
        prop_assert!((est.scale / truth.scale - 1.0).abs() < 1e-9);
        prop_assert!(est.rotation.angle_to(&truth.rotation) < 1e-9);
        prop_assert!((est.translation - truth.translation).norm() < 1e-8 * (1.0 + t.norm()));
        for (p, d) in pts.iter().zip(&dst) {
            prop_assert!((est.apply(p) - d).norm() < 1e-8 * (1.0 + d.norm()));
        }
    }
}
