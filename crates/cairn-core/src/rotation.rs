//! Rotations: unit quaternions (w, x, y, z), angle-axis vectors and matrices.
//!
//! Cairn stores rotations as nalgebra's [`UnitQuaternion`]; these functions are the only place where the
//! (w, x, y, z) order of files and APIs meets nalgebra's storage, and where angle-axis vectors (the rotation
//! axis scaled by the angle in radians, as in BAL files and Ceres) are converted.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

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

/// The rotation of an orthonormal matrix, by Shepperd's method (1978): the quaternion component of
/// largest magnitude is taken from the diagonal and the others from off-diagonal sums, so it is exact at
/// every angle, half turns included. A matrix slightly off orthonormal gives the normalised result.
pub fn quat_from_matrix(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let trace = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let (w, x, y, z) = if trace >= m[(0, 0)].max(m[(1, 1)]).max(m[(2, 2)]) {
        let w = 0.5 * (1.0 + trace).max(0.0).sqrt();
        let k = 0.25 / w;
        (
            w,
            (m[(2, 1)] - m[(1, 2)]) * k,
            (m[(0, 2)] - m[(2, 0)]) * k,
            (m[(1, 0)] - m[(0, 1)]) * k,
        )
    } else if m[(0, 0)] >= m[(1, 1)] && m[(0, 0)] >= m[(2, 2)] {
        let x = 0.5 * (1.0 + m[(0, 0)] - m[(1, 1)] - m[(2, 2)]).max(0.0).sqrt();
        let k = 0.25 / x;
        (
            (m[(2, 1)] - m[(1, 2)]) * k,
            x,
            (m[(0, 1)] + m[(1, 0)]) * k,
            (m[(0, 2)] + m[(2, 0)]) * k,
        )
    } else if m[(1, 1)] >= m[(2, 2)] {
        let y = 0.5 * (1.0 - m[(0, 0)] + m[(1, 1)] - m[(2, 2)]).max(0.0).sqrt();
        let k = 0.25 / y;
        (
            (m[(0, 2)] - m[(2, 0)]) * k,
            (m[(0, 1)] + m[(1, 0)]) * k,
            y,
            (m[(1, 2)] + m[(2, 1)]) * k,
        )
    } else {
        let z = 0.5 * (1.0 - m[(0, 0)] - m[(1, 1)] + m[(2, 2)]).max(0.0).sqrt();
        let k = 0.25 / z;
        (
            (m[(1, 0)] - m[(0, 1)]) * k,
            (m[(0, 2)] + m[(2, 0)]) * k,
            (m[(1, 2)] + m[(2, 1)]) * k,
            z,
        )
    };
    UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z))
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
    fn half_turns_from_matrices() {
        // Half turns about the axes and an oblique axis: the trace is -1 and the angle exactly π.
        let oblique = Vector3::new(1.0, -2.0, 0.5).normalize();
        for axis in [Vector3::x(), Vector3::y(), Vector3::z(), oblique, -oblique] {
            let q = quat_from_angle_axis(&(axis * std::f64::consts::PI));
            let back = quat_from_matrix(&matrix_from_quat(&q));
            assert!(back.angle_to(&q) < 1e-12, "{axis:?}");
        }
        // And angles just below π, where one off-diagonal branch takes over from another.
        for angle in [3.0, 3.1, std::f64::consts::PI - 1e-6, 1.0, 0.0, 1e-9] {
            let q = quat_from_angle_axis(&(oblique * angle));
            assert!(
                quat_from_matrix(&matrix_from_quat(&q)).angle_to(&q) < 1e-12,
                "{angle}"
            );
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
