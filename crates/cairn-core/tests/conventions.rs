//! The conventions of the crate docs, checked: poses, camera axes, pixels, quaternions.

use cairn_core::rotation::{quat_from_angle_axis, quat_from_wxyz, quat_to_wxyz};
use cairn_core::{Camera, CameraId, CameraModel, Rigid3, Vector2, Vector3};

fn camera() -> Camera {
    let params = CameraModel::Pinhole.default_params(500.0, 640, 480);
    Camera::new(CameraId(1), CameraModel::Pinhole, 640, 480, params).unwrap()
}

#[test]
fn pose_is_cam_from_world() {
    let rotation = quat_from_angle_axis(&Vector3::new(0.2, -0.5, 0.1));
    let center = Vector3::new(3.0, -1.0, 2.0);
    let cam_from_world = Rigid3::from_center(rotation, &center);
    // x_cam = R x_world + t, and the centre is -Rᵀ t.
    let p = Vector3::new(0.4, 0.9, -1.2);
    let x_cam = rotation.to_rotation_matrix() * p + cam_from_world.translation;
    assert!((cam_from_world.apply(&p) - x_cam).norm() < 1e-14);
    assert!((cam_from_world.center() - center).norm() < 1e-14);
    assert!((-(rotation.inverse() * cam_from_world.translation) - center).norm() < 1e-14);
    // A point straight ahead of the camera projects to the principal point and is in front (z > 0).
    let ahead = center + 5.0 * cam_from_world.viewing_direction();
    let in_cam = cam_from_world.apply(&ahead);
    assert!(in_cam.z > 0.0);
    let px = camera().img_from_cam(&in_cam).unwrap();
    assert!((px - camera().principal_point()).norm() < 1e-9);
}

#[test]
fn camera_axes_are_x_right_y_down_z_forward() {
    let cam = camera();
    let c = cam.principal_point();
    let right = cam.img_from_cam(&Vector3::new(0.1, 0.0, 1.0)).unwrap();
    let down = cam.img_from_cam(&Vector3::new(0.0, 0.1, 1.0)).unwrap();
    assert!(right.x > c.x && (right.y - c.y).abs() < 1e-12);
    assert!(down.y > c.y && (down.x - c.x).abs() < 1e-12);
    assert!(
        cam.img_from_cam(&Vector3::new(0.0, 0.0, -1.0)).is_none(),
        "behind the camera"
    );
}

#[test]
fn pixel_centres_are_at_half_integers() {
    let cam = camera();
    // The default principal point is the image centre, (w/2, h/2) with the corner at (0, 0).
    assert_eq!(cam.principal_point(), Vector2::new(320.0, 240.0));
    assert!(
        cam.contains(&Vector2::new(0.5, 0.5)),
        "the first pixel's centre"
    );
    assert!(cam.contains(&Vector2::new(0.0, 0.0)));
    assert!(
        !cam.contains(&Vector2::new(640.0, 100.0)) && !cam.contains(&Vector2::new(100.0, 480.0))
    );
    // The ray through the centre of pixel (col 0, row 0).
    let ray = cam.cam_from_img(&Vector2::new(0.5, 0.5)).unwrap();
    assert!((ray - Vector2::new((0.5 - 320.0) / 500.0, (0.5 - 240.0) / 500.0)).norm() < 1e-15);
}

#[test]
fn quaternions_are_w_first() {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let q = quat_from_angle_axis(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
    let wxyz = quat_to_wxyz(&q);
    assert!(
        (wxyz[0] - h).abs() < 1e-15
            && wxyz[1].abs() < 1e-15
            && wxyz[2].abs() < 1e-15
            && (wxyz[3] - h).abs() < 1e-15
    );
    let back = quat_from_wxyz([h, 0.0, 0.0, h]).unwrap();
    assert!((back * Vector3::x() - Vector3::y()).norm() < 1e-15);
}
