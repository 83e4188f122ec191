//! Rigid transforms `b_from_a`: a rotation then a translation.

use nalgebra::{Matrix3x4, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::ops::Mul;

/// A rigid transform `b_from_a`: `x_b = rotation · x_a + translation`.
///
/// An image's pose is `cam_from_world`; compose as `cam_from_world = cam_from_rig * rig_from_world`
/// (read right to left, like matrices).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Rigid3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Rigid3 {
    pub fn new(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    pub fn identity() -> Self {
        Self::new(UnitQuaternion::identity(), Vector3::zeros())
    }

    /// The pose `cam_from_world` of a camera with the orientation `cam_from_world_rotation` whose centre is
    /// at `center_in_world`.
    pub fn from_center(
        cam_from_world_rotation: UnitQuaternion<f64>,
        center_in_world: &Vector3<f64>,
    ) -> Self {
        Self::new(
            cam_from_world_rotation,
            -(cam_from_world_rotation * center_in_world),
        )
    }

    /// The transform `a_from_b`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self::new(r_inv, -(r_inv * self.translation))
    }

    /// `x_b` of a point `x_a`.
    #[inline]
    pub fn apply(&self, point_in_a: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point_in_a + self.translation
    }

    /// For `cam_from_world`: the camera centre in the world, `-Rᵀ t`.
    pub fn center(&self) -> Vector3<f64> {
        -(self.rotation.inverse() * self.translation)
    }

    /// For `cam_from_world`: the camera's viewing direction (its +z axis) in the world.
    pub fn viewing_direction(&self) -> Vector3<f64> {
        self.rotation.inverse() * Vector3::z()
    }

    /// The 3×4 matrix `[R | t]`.
    pub fn matrix(&self) -> Matrix3x4<f64> {
        let mut m = Matrix3x4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.to_rotation_matrix().matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    pub fn is_finite(&self) -> bool {
        self.rotation.coords.iter().all(|v| v.is_finite())
            && self.translation.iter().all(|v| v.is_finite())
    }
}

/// `c_from_b * b_from_a = c_from_a`.
impl Mul for Rigid3 {
    type Output = Rigid3;
    fn mul(self, b_from_a: Rigid3) -> Rigid3 {
        Rigid3::new(
            self.rotation * b_from_a.rotation,
            self.rotation * b_from_a.translation + self.translation,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::quat_from_angle_axis;

    fn sample() -> Rigid3 {
        Rigid3::new(
            quat_from_angle_axis(&Vector3::new(0.3, -0.2, 0.9)),
            Vector3::new(1.0, -2.0, 0.5),
        )
    }

    #[test]
    fn center_maps_to_origin() {
        let cam_from_world = sample();
        let c = cam_from_world.center();
        assert!(cam_from_world.apply(&c).norm() < 1e-14);
        let again = Rigid3::from_center(cam_from_world.rotation, &c);
        assert!((again.translation - cam_from_world.translation).norm() < 1e-14);
    }

    #[test]
    fn inverse_and_compose() {
        let a = sample();
        let b = Rigid3::new(
            quat_from_angle_axis(&Vector3::new(-1.0, 0.1, 0.2)),
            Vector3::new(0.0, 3.0, -1.0),
        );
        let p = Vector3::new(0.7, 0.1, -4.0);
        assert!(((a * a.inverse()).apply(&p) - p).norm() < 1e-14);
        assert!(((b * a).apply(&p) - b.apply(&a.apply(&p))).norm() < 1e-14);
        let m = (b * a).matrix();
        let hom = m * nalgebra::Vector4::new(p.x, p.y, p.z, 1.0);
        assert!((hom - b.apply(&a.apply(&p))).norm() < 1e-13);
    }

    #[test]
    fn viewing_direction_is_optical_axis() {
        let cam_from_world = sample();
        let ahead = cam_from_world.center() + 2.0 * cam_from_world.viewing_direction();
        let in_cam = cam_from_world.apply(&ahead);
        assert!((in_cam - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-14);
    }
}
