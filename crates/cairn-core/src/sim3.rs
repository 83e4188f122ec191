//! Similarity transforms `b_from_a` and Umeyama's alignment of two point sets.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::ops::Mul;

use crate::Rigid3;
use crate::rotation::quat_from_matrix;

/// A similarity `b_from_a`: `x_b = scale · rotation · x_a + translation`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    pub fn new(scale: f64, rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self {
            scale,
            rotation,
            translation,
        }
    }

    pub fn identity() -> Self {
        Self::new(1.0, UnitQuaternion::identity(), Vector3::zeros())
    }

    #[inline]
    pub fn apply(&self, point_in_a: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * point_in_a) + self.translation
    }

    /// The similarity `a_from_b`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        let s_inv = 1.0 / self.scale;
        Self::new(s_inv, r_inv, -(s_inv * (r_inv * self.translation)))
    }

    /// A camera pose `cam_from_a` expressed in the frame `b` of this `b_from_a`: `cam_from_b`.
    ///
    /// The camera centre moves with the similarity and its orientation turns with it; the scale of the
    /// camera frame is unchanged (cameras are rigid).
    pub fn transform_pose(&self, cam_from_a: &Rigid3) -> Rigid3 {
        let rotation = cam_from_a.rotation * self.rotation.inverse();
        let center_in_b = self.apply(&cam_from_a.center());
        Rigid3::from_center(rotation, &center_in_b)
    }

    /// Umeyama (1991), "Least-squares estimation of transformation parameters between two point patterns":
    /// the similarity `dst_from_src` minimising `Σ ‖dst_i − (s R src_i + t)‖²`.
    ///
    /// Needs at least three points, not all on one line. Returns `None` when the sets differ in length,
    /// are too small, degenerate, or hold non-finite values.
    pub fn umeyama(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Sim3> {
        let n = src.len();
        if n < 3 || dst.len() != n {
            return None;
        }
        let inv_n = 1.0 / n as f64;
        let mean_src = src.iter().sum::<Vector3<f64>>() * inv_n;
        let mean_dst = dst.iter().sum::<Vector3<f64>>() * inv_n;
        let mut cov = Matrix3::zeros();
        let mut var_src = 0.0;
        for (s, d) in src.iter().zip(dst) {
            let sc = s - mean_src;
            let dc = d - mean_dst;
            cov += dc * sc.transpose();
            var_src += sc.norm_squared();
        }
        cov *= inv_n;
        var_src *= inv_n;
        if !var_src.is_finite() || var_src <= 0.0 || !cov.iter().all(|v| v.is_finite()) {
            return None;
        }
        let svd = cov.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        let sv = svd.singular_values;
        // The rank must be at least 2 for a unique rotation (points not collinear).
        let max_sv = sv.max();
        let mut sorted = [sv[0], sv[1], sv[2]];
        sorted.sort_by(|a, b| b.total_cmp(a));
        if sorted[1] <= 1e-12 * max_sv {
            return None;
        }
        let mut d = Matrix3::identity();
        if (u.determinant() * v_t.determinant()) < 0.0 {
            // Reflect the axis of the smallest singular value.
            let i_min = (0..3).min_by(|&a, &b| sv[a].total_cmp(&sv[b]))?;
            d[(i_min, i_min)] = -1.0;
        }
        let r = u * d * v_t;
        let trace_ds: f64 = (0..3).map(|i| d[(i, i)] * sv[i]).sum();
        let scale = trace_ds / var_src;
        let rotation = quat_from_matrix(&r);
        let translation = mean_dst - scale * (rotation * mean_src);
        let sim = Sim3::new(scale, rotation, translation);
        (scale.is_finite() && scale > 0.0 && translation.iter().all(|v| v.is_finite()))
            .then_some(sim)
    }

    /// The similarity `truth_from_estimate` fitted to whole camera poses: Umeyama on each camera's centre
    /// and the tips of its axes, `c + σ · axis`, with σ the RMS distance of that set's centres from their
    /// mean. Under an exact similarity of scale s the true σ is s times the estimated one and the true
    /// axes are the rotated estimated ones, so the tips correspond exactly. Unlike the centres alone, this
    /// fixes the rotation when the centres lie near a line (a walk past a façade), from the orientations.
    /// `None` for fewer than two poses, mismatched lengths, or coincident centres.
    pub fn align_poses(estimate: &[Rigid3], truth: &[Rigid3]) -> Option<Sim3> {
        if estimate.len() != truth.len() || estimate.len() < 2 {
            return None;
        }
        Sim3::umeyama(&frame_points(estimate)?, &frame_points(truth)?)
    }
}

/// Each pose's centre and its axis tips `c + σ · axis`; `None` when the centres all coincide (σ = 0).
fn frame_points(poses: &[Rigid3]) -> Option<Vec<Vector3<f64>>> {
    let centers: Vec<Vector3<f64>> = poses.iter().map(Rigid3::center).collect();
    let spread = rms_spread(&centers);
    if !(spread > 0.0 && spread.is_finite()) {
        return None;
    }
    let points = poses
        .iter()
        .zip(&centers)
        .flat_map(|(pose, c)| {
            let world_from_cam = pose.rotation.inverse();
            [
                *c,
                c + spread * (world_from_cam * Vector3::x()),
                c + spread * (world_from_cam * Vector3::y()),
                c + spread * (world_from_cam * Vector3::z()),
            ]
        })
        .collect();
    Some(points)
}

/// The standard deviations of `points` along their principal axes, largest first (zeros for none).
pub fn principal_spread(points: &[Vector3<f64>]) -> [f64; 3] {
    if points.is_empty() {
        return [0.0; 3];
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let cov = points
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let mut sd = cov.symmetric_eigenvalues().map(|v| v.max(0.0).sqrt());
    sd.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    [sd[0], sd[1], sd[2]]
}

/// The RMS distance of `points` from their mean (0 for none).
pub fn rms_spread(points: &[Vector3<f64>]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    (points
        .iter()
        .map(|p| (p - mean).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt()
}

/// `c_from_b * b_from_a = c_from_a`.
impl Mul for Sim3 {
    type Output = Sim3;
    fn mul(self, b_from_a: Sim3) -> Sim3 {
        Sim3::new(
            self.scale * b_from_a.scale,
            self.rotation * b_from_a.rotation,
            self.scale * (self.rotation * b_from_a.translation) + self.translation,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::quat_from_angle_axis;

    fn sample() -> Sim3 {
        Sim3::new(
            2.5,
            quat_from_angle_axis(&Vector3::new(0.4, 1.1, -0.3)),
            Vector3::new(-1.0, 4.0, 2.0),
        )
    }

    #[test]
    fn inverse_and_compose() {
        let a = sample();
        let p = Vector3::new(1.0, 2.0, 3.0);
        assert!((a.inverse().apply(&a.apply(&p)) - p).norm() < 1e-13);
        assert!(((a * a).apply(&p) - a.apply(&a.apply(&p))).norm() < 1e-12);
    }

    #[test]
    fn transform_pose_keeps_projections() {
        // A point and a camera moved by the same similarity give the same normalised image point.
        let b_from_a = sample();
        let cam_from_a = Rigid3::new(
            quat_from_angle_axis(&Vector3::new(0.1, -0.2, 0.05)),
            Vector3::new(0.3, 0.1, 5.0),
        );
        let p_a = Vector3::new(0.5, -0.4, 1.0);
        let cam_from_b = b_from_a.transform_pose(&cam_from_a);
        let x1 = cam_from_a.apply(&p_a);
        let x2 = cam_from_b.apply(&b_from_a.apply(&p_a));
        assert!((x1 / x1.z - x2 / x2.z).norm() < 1e-13);
        assert!((x2 - b_from_a.scale * x1).norm() < 1e-12);
    }

    #[test]
    fn umeyama_rejects_degenerate_sets() {
        let line: Vec<_> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert!(Sim3::umeyama(&line, &line).is_none());
        let few = [Vector3::zeros(), Vector3::x()];
        assert!(Sim3::umeyama(&few, &few).is_none());
        let pts = [Vector3::zeros(), Vector3::x(), Vector3::y()];
        assert!(Sim3::umeyama(&pts, &pts[..2]).is_none());
    }

    #[test]
    fn umeyama_of_a_planar_set() {
        let src = [
            Vector3::zeros(),
            Vector3::x(),
            Vector3::y(),
            Vector3::new(1.0, 1.0, 0.0),
        ];
        let sim = sample();
        let dst: Vec<_> = src.iter().map(|p| sim.apply(p)).collect();
        let est = Sim3::umeyama(&src, &dst).unwrap();
        assert!((est.scale - sim.scale).abs() < 1e-12);
        assert!(est.rotation.angle_to(&sim.rotation) < 1e-12);
        assert!((est.translation - sim.translation).norm() < 1e-12);
    }
}
