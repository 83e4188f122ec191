//! Every analytic Jacobian of the reprojection residual against central differences, through every
//! camera model, for points in front of the camera and (mirrored) behind it.

use cairn_core::CameraModel;
use cairn_core::rotation::quat_from_angle_axis;
use cairn_optim::residual::{reprojection_residual, reprojection_residual_and_jacobians};
use nalgebra::{Matrix3, Vector2, Vector3};

/// Distortion small enough to keep every model invertible in the field of view, non-zero everywhere.
fn params(model: CameraModel) -> Vec<f64> {
    let mut p = model.default_params(520.0, 640, 480);
    if model.focal_idxs().len() == 2 {
        p[1] = 540.0;
    }
    for (k, &i) in model.extra_idxs().iter().enumerate() {
        p[i] = 0.02 / (1.0 + k as f64) * if k % 2 == 0 { 1.0 } else { -1.0 };
    }
    p
}

fn check(model: CameraModel, behind: bool) {
    let params = params(model);
    let aa = Vector3::new(0.2, -0.3, 0.1);
    let q = quat_from_angle_axis(&aa);
    let rot: Matrix3<f64> = q.to_rotation_matrix().into_inner();
    let t = Vector3::new(0.1, -0.2, if behind { -3.0 } else { 3.0 });
    let x = rot.transpose() * (Vector3::new(0.3, -0.2, if behind { -1.5 } else { 1.5 }) - t);
    let observed = Vector2::new(300.0, 250.0);
    let (r, jac) =
        reprojection_residual_and_jacobians(model, &params, &rot, &t, &x, &observed, behind)
            .unwrap_or_else(|| panic!("{model}: no projection"));
    let res = |rot: &Matrix3<f64>, t: &Vector3<f64>, p: &[f64], x: &Vector3<f64>| {
        reprojection_residual(model, p, rot, t, x, &observed, behind).unwrap()
    };
    assert!((res(&rot, &t, &params, &x) - r).norm() < 1e-12);
    let tol =
        |analytic: f64, numeric: f64| (analytic - numeric).abs() <= 1e-6 * (1.0 + numeric.abs());
    // Pose: rotation on the manifold (Exp(δω) R), then translation.
    for c in 0..6 {
        let h = 1e-6;
        let mut plus = Vector3::zeros();
        plus[c % 3] = h;
        let (rp, rm) = if c < 3 {
            let rp = quat_from_angle_axis(&plus)
                .to_rotation_matrix()
                .into_inner()
                * rot;
            let rm = quat_from_angle_axis(&-plus)
                .to_rotation_matrix()
                .into_inner()
                * rot;
            (res(&rp, &t, &params, &x), res(&rm, &t, &params, &x))
        } else {
            (
                res(&rot, &(t + plus), &params, &x),
                res(&rot, &(t - plus), &params, &x),
            )
        };
        let num = (rp - rm) / (2.0 * h);
        for row in 0..2 {
            assert!(
                tol(jac.pose[row][c], num[row]),
                "{model} behind={behind} pose col {c} row {row}: {} vs {}",
                jac.pose[row][c],
                num[row]
            );
        }
    }
    // Camera parameters.
    for c in 0..params.len() {
        let h = 1e-5 * params[c].abs().max(1.0);
        let mut pp = params.clone();
        let mut pm = params.clone();
        pp[c] += h;
        pm[c] -= h;
        let num = (res(&rot, &t, &pp, &x) - res(&rot, &t, &pm, &x)) / (2.0 * h);
        for row in 0..2 {
            assert!(
                tol(jac.params[row][c], num[row]),
                "{model} behind={behind} param {} row {row}: {} vs {}",
                model.param_name(c),
                jac.params[row][c],
                num[row]
            );
        }
    }
    // Point.
    for c in 0..3 {
        let h = 1e-6;
        let mut d = Vector3::zeros();
        d[c] = h;
        let num = (res(&rot, &t, &params, &(x + d)) - res(&rot, &t, &params, &(x - d))) / (2.0 * h);
        for row in 0..2 {
            assert!(
                tol(jac.point[row][c], num[row]),
                "{model} behind={behind} point col {c} row {row}: {} vs {}",
                jac.point[row][c],
                num[row]
            );
        }
    }
}

#[test]
fn every_model_in_front() {
    for model in CameraModel::ALL {
        check(model, false);
    }
}

#[test]
fn every_model_mirrored_behind() {
    for model in CameraModel::ALL {
        check(model, true);
    }
}

#[test]
fn behind_is_none_unless_mirrored() {
    let model = CameraModel::SimpleRadial;
    let p = model.default_params(500.0, 640, 480);
    let (rot, t) = (Matrix3::identity(), Vector3::zeros());
    let x = Vector3::new(0.1, 0.2, -2.0);
    let obs = Vector2::new(0.0, 0.0);
    assert!(reprojection_residual(model, &p, &rot, &t, &x, &obs, false).is_none());
    let mirrored = reprojection_residual(model, &p, &rot, &t, &x, &obs, true).unwrap();
    let front = reprojection_residual(model, &p, &rot, &t, &-x, &obs, false).unwrap();
    assert_eq!(mirrored, front);
}
