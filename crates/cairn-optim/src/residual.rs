//! The reprojection residual block: `r = img_from_cam(params, R X + t) − observed`, 2 residuals, with its
//! analytic Jacobians with respect to the pose (6: the rotation update on the manifold, then the
//! translation), the camera parameters (the model's `n`, in its order) and the point (3).
//!
//! The pose is `cam_from_world = (R, t)`. Its rotation is updated on the manifold by a left
//! multiplication, `R ← Exp(δω) R` with `δω` an angle-axis vector in radians, and its translation by
//! addition, `t ← t + δt`. With `y = R X` the rotated point, `∂(Exp(δω) y)/∂δω = −[y]×` at `δω = 0`.

use cairn_core::CameraModel;
use nalgebra::{Matrix2x3, Matrix3, Vector2, Vector3};

/// Largest number of camera parameters of any model (FULL_OPENCV).
pub const MAX_CAMERA_PARAMS: usize = 12;

/// The analytic Jacobians of one reprojection residual, row-major (row 0: x, row 1: y).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprojectionJacobians {
    /// `∂r / ∂(δω, δt)`, 2×6.
    pub pose: [[f64; 6]; 2],
    /// `∂r / ∂params`, 2×n in the first `n` columns (`n` = the model's number of parameters).
    pub params: [[f64; MAX_CAMERA_PARAMS]; 2],
    /// `∂r / ∂X`, 2×3.
    pub point: [[f64; 3]; 2],
}

/// The residual `img_from_cam(params, R X + t) − observed` in pixels; `None` where the camera model
/// has no projection (the point at or behind the camera, or a non-finite pixel). With `behind_too`, a
/// point behind the camera projects as its mirror image (see [`BundleProblem::set_project_behind_camera`](crate::BundleProblem::set_project_behind_camera)).
#[inline]
pub fn reprojection_residual(
    model: CameraModel,
    params: &[f64],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    point_in_world: &Vector3<f64>,
    observed_px: &Vector2<f64>,
    behind_too: bool,
) -> Option<Vector2<f64>> {
    let point_in_cam = rotation * point_in_world + translation;
    Some(project(model, params, &point_in_cam, behind_too)? - observed_px)
}

/// [`reprojection_residual`] with its Jacobians (see the module docs for the pose update).
#[inline]
pub fn reprojection_residual_and_jacobians(
    model: CameraModel,
    params: &[f64],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    point_in_world: &Vector3<f64>,
    observed_px: &Vector2<f64>,
    behind_too: bool,
) -> Option<(Vector2<f64>, ReprojectionJacobians)> {
    let n = model.num_params();
    let mut d_params = [0.0; 2 * MAX_CAMERA_PARAMS];
    let rotated = rotation * point_in_world;
    let point_in_cam = rotated + translation;
    let (pixel, d_point_in_cam) = project_with_jacobians(
        model,
        params,
        &point_in_cam,
        behind_too,
        &mut d_params[..2 * n],
    )?;
    let mut jac = ReprojectionJacobians {
        pose: [[0.0; 6]; 2],
        params: [[0.0; MAX_CAMERA_PARAMS]; 2],
        point: [[0.0; 3]; 2],
    };
    fill_pose_point(
        &d_point_in_cam,
        rotation,
        &rotated,
        &mut jac.pose,
        &mut jac.point,
    );
    jac.params[0][..n].copy_from_slice(&d_params[..n]);
    jac.params[1][..n].copy_from_slice(&d_params[n..2 * n]);
    Some((pixel - observed_px, jac))
}

/// The pixel of `point_in_cam`. With `behind_too`, a point behind the camera (`z < 0`) projects like its
/// mirror image `−point_in_cam`: every Cairn model depends on `(x / z, y / z)` alone, which the mirror
/// leaves unchanged, so this is the plain projective division of BAL and Ceres's Snavely cost, which do
/// not test the side of the camera.
#[inline(always)]
pub(crate) fn project(
    model: CameraModel,
    params: &[f64],
    point_in_cam: &Vector3<f64>,
    behind_too: bool,
) -> Option<Vector2<f64>> {
    if behind_too && point_in_cam.z < 0.0 {
        model.img_from_cam(params, &-point_in_cam)
    } else {
        model.img_from_cam(params, point_in_cam)
    }
}

/// [`project`] with `∂pixel/∂point_in_cam` (2×3) and `∂pixel/∂params` (into `d_params`, as
/// [`CameraModel::img_from_cam_with_jacobians`]).
#[inline(always)]
pub(crate) fn project_with_jacobians(
    model: CameraModel,
    params: &[f64],
    point_in_cam: &Vector3<f64>,
    behind_too: bool,
    d_params: &mut [f64],
) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
    if behind_too && point_in_cam.z < 0.0 {
        // pixel(X) = pixel_model(−X), so ∂pixel/∂X = −∂pixel_model/∂X at −X.
        let (px, d) = model.img_from_cam_with_jacobians(params, &-point_in_cam, d_params)?;
        Some((px, -d))
    } else {
        model.img_from_cam_with_jacobians(params, point_in_cam, d_params)
    }
}

/// `∂r/∂(δω, δt) = A [−[y]×, I]` and `∂r/∂X = A R`, with `A = ∂pixel/∂point_in_cam` and `y = R X`.
#[inline(always)]
pub(crate) fn fill_pose_point(
    a: &Matrix2x3<f64>,
    rotation: &Matrix3<f64>,
    rotated: &Vector3<f64>,
    pose: &mut [[f64; 6]; 2],
    point: &mut [[f64; 3]; 2],
) {
    let (yx, yy, yz) = (rotated.x, rotated.y, rotated.z);
    for row in 0..2 {
        let (a0, a1, a2) = (a[(row, 0)], a[(row, 1)], a[(row, 2)]);
        // Row of A times −[y]×, where [y]× = [[0, −yz, yy], [yz, 0, −yx], [−yy, yx, 0]].
        pose[row][0] = -(a1 * yz - a2 * yy);
        pose[row][1] = -(-a0 * yz + a2 * yx);
        pose[row][2] = -(a0 * yy - a1 * yx);
        pose[row][3] = a0;
        pose[row][4] = a1;
        pose[row][5] = a2;
        for (col, dst) in point[row].iter_mut().enumerate() {
            *dst = a0 * rotation[(0, col)] + a1 * rotation[(1, col)] + a2 * rotation[(2, col)];
        }
    }
}
