//! Rotations: unit quaternions (w, x, y, z), angle-axis vectors and matrices.
//!
//! Cairn stores rotations as nalgebra's [`UnitQuaternion`]; these functions are the only place where the
//! (w, x, y, z) order of files and APIs meets nalgebra's storage, and where angle-axis vectors (the rotation
//! axis scaled by the angle in radians, as in BAL files and Ceres) are converted.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::CoreError;

/// The unit quaternion of (w, x, y, z), normalised.
/// Errors when a value is not finite or the norm is zero.
pub fn quat_from_wxyz(wxyz: [f64; 4]) -> Result<UnitQuaternion<f64>, CoreError> {
    let [w, x, y, z] = wxyz;
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if !wxyz.iter().all(|v| v.is_finite()) || !norm.is_finite() || norm <= 0.0 {
        return Err(CoreError::BadQuaternion(wxyz));
    }
    // A quaternion that is already unit to rounding is kept bit for bit, so that models read and written
    // back are byte-identical.
    if (norm - 1.0).abs() < 1e-12 {
        return Ok(UnitQuaternion::new_unchecked(q));
    }
    Ok(UnitQuaternion::new_unchecked(q / norm))
}

/// The (w, x, y, z) coefficients of a unit quaternion.
pub fn quat_to_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The rotation of an angle-axis vector (axis × angle in radians). Exact near zero.
pub fn quat_from_angle_axis(angle_axis: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = angle_axis.norm();
    let half = 0.5 * theta;
    // sin(θ/2)/θ has a removable singularity at 0; its Taylor series is exact to f64 below 1e-4.
    let k = if theta < 1e-4 {
        0.5 - theta * theta / 48.0
    } else {
        half.sin() / theta
    };
    UnitQuaternion::new_unchecked(Quaternion::new(
        half.cos(),
        k * angle_axis.x,
        k * angle_axis.y,
        k * angle_axis.z,
    ))
}

/// The angle-axis vector of a rotation, with the angle in [0, π].
pub fn angle_axis_from_quat(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    // q and -q are the same rotation; pick w >= 0 so that the angle is at most π.
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    if s < 1e-8 {
        // θ / s = 2 atan(s / w) / s = (2 / w) (1 - s² / (3 w²) + …); w ≈ 1 here.
        return v * (2.0 / w);
    }
    let theta = 2.0 * s.atan2(w);
    v * (theta / s)
}

/// The rotation of an orthonormal matrix (the nearest rotation when it is slightly off).
pub fn quat_from_matrix(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(m))
}

/// The rotation matrix of a unit quaternion.
pub fn matrix_from_quat(q: &UnitQuaternion<f64>) -> Matrix3<f64> {
    q.to_rotation_matrix().into_inner()
}

/// The angle between two rotations, in degrees.
pub fn angle_between_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b).to_degrees()
}

/// The skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wxyz_order_is_kept() {
        let q = quat_from_wxyz([1.0, 2.0, 3.0, 4.0]).unwrap();
        let n = 30f64.sqrt();
        let wxyz = quat_to_wxyz(&q);
        for (got, want) in wxyz.iter().zip([1.0 / n, 2.0 / n, 3.0 / n, 4.0 / n]) {
            assert!((got - want).abs() < 1e-15);
        }
    }

    #[test]
    fn bad_quaternions_are_rejected() {
        assert!(quat_from_wxyz([0.0; 4]).is_err());
        assert!(quat_from_wxyz([f64::NAN, 0.0, 0.0, 1.0]).is_err());
        assert!(quat_from_wxyz([f64::INFINITY, 0.0, 0.0, 1.0]).is_err());
    }

    #[test]
    fn quarter_turn_about_z() {
        // A +90° turn about z maps x to y.
        let q = quat_from_angle_axis(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let y = q * Vector3::x();
        assert!((y - Vector3::y()).norm() < 1e-15);
        let wxyz = quat_to_wxyz(&q);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((wxyz[0] - h).abs() < 1e-15 && (wxyz[3] - h).abs() < 1e-15);
    }

    #[test]
    fn small_angles_are_exact() {
        for s in [0.0, 1e-12, 1e-9, 1e-6, 1e-5] {
            let aa = Vector3::new(s, -2.0 * s, 0.5 * s);
            let back = angle_axis_from_quat(&quat_from_angle_axis(&aa));
            assert!((back - aa).norm() <= 1e-15 + 1e-12 * aa.norm(), "{s}");
        }
    }

    #[test]
    fn angle_near_pi() {
        let aa = Vector3::new(0.0, (std::f64::consts::PI - 1e-9).sqrt(), 0.0);
        let aa = aa * aa.norm();
        let back = angle_axis_from_quat(&quat_from_angle_axis(&aa));
        assert!((back - aa).norm() < 1e-8);
    }
}
