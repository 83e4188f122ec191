//! Camera models and intrinsics, with COLMAP's model ids, names, parameter order and equations.
//!
//! Every model maps a point in the camera frame `(x, y, z)` (x right, y down, z forward) to a pixel in
//! three steps:
//!
//! 1. normalise: `(u, v) = (x / z, y / z)`, defined only for `z > 0`;
//! 2. distort: `(u_d, v_d) = D(u, v)`, the model's lens distortion (the identity for the pinhole models);
//! 3. apply K: `pixel = (f_x · u_d + c_x, f_y · v_d + c_y)`.
//!
//! The pixel is used as is, with no half-pixel shift: as in COLMAP, the corner of the image is `(0, 0)`,
//! the centre of the first pixel is `(0.5, 0.5)` and a principal point at `(width / 2, height / 2)` is the
//! centre of the image.
//!
//! [`CameraModel::cam_from_img`] inverts the three steps; the distortion is inverted iteratively (Newton's
//! method with the analytic Jacobian of the distortion, in one dimension for the radially symmetric models
//! and in two for the models with tangential terms). [`CameraModel::img_from_cam_with_jacobians`] gives
//! the projection together with its analytic derivatives with respect to the point and to the parameters,
//! for bundle adjustment.
//!
//! The hot functions (`img_from_cam`, `cam_from_img`, `img_from_cam_with_jacobians`) do not allocate and
//! are monomorphised per model: one `match` picks a specialised, inlined implementation.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Matrix2x3, Vector2, Vector3};

use crate::error::CoreError;
use crate::ids::CameraId;

/// COLMAP camera models with COLMAP's ids, names and parameter order.
///
/// In the equations `(u, v) = (x / z, y / z)` is the normalised point, `r² = u² + v²`, `(u_d, v_d)` the
/// distorted normalised point and the pixel is `(f_x · u_d + c_x, f_y · v_d + c_y)` (with `f_x = f_y = f`
/// for the single-focal models).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum CameraModel {
    /// `SIMPLE_PINHOLE` (id 0), params `f, cx, cy`: no distortion, `(u_d, v_d) = (u, v)`.
    SimplePinhole,
    /// `PINHOLE` (id 1), params `fx, fy, cx, cy`: no distortion, `(u_d, v_d) = (u, v)`.
    Pinhole,
    /// `SIMPLE_RADIAL` (id 2), params `f, cx, cy, k`: `(u_d, v_d) = (u, v) · (1 + k r²)`.
    SimpleRadial,
    /// `RADIAL` (id 3), params `f, cx, cy, k1, k2`: `(u_d, v_d) = (u, v) · (1 + k1 r² + k2 r⁴)`.
    Radial,
    /// `OPENCV` (id 4), params `fx, fy, cx, cy, k1, k2, p1, p2`: radial and tangential distortion,
    /// with `ρ = k1 r² + k2 r⁴`:
    /// `u_d = u (1 + ρ) + 2 p1 u v + p2 (r² + 2 u²)`,
    /// `v_d = v (1 + ρ) + 2 p2 u v + p1 (r² + 2 v²)`.
    OpenCv,
    /// `OPENCV_FISHEYE` (id 5), params `fx, fy, cx, cy, k1, k2, k3, k4`: the equidistant (Kannala–Brandt)
    /// model, `r = √(u² + v²)`, `θ = atan(r)`, `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)` and
    /// `(u_d, v_d) = (u, v) · θ_d / r` (the limit, `(u, v)`, at `r = 0`).
    OpenCvFisheye,
    /// `FULL_OPENCV` (id 6), params `fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6`: rational radial
    /// and tangential distortion, with
    /// `ρ = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)`:
    /// `u_d = u ρ + 2 p1 u v + p2 (r² + 2 u²)`,
    /// `v_d = v ρ + 2 p2 u v + p1 (r² + 2 v²)`.
    FullOpenCv,
}

const NAMES_SIMPLE_PINHOLE: &[&str] = &["f", "cx", "cy"];
const NAMES_PINHOLE: &[&str] = &["fx", "fy", "cx", "cy"];
const NAMES_SIMPLE_RADIAL: &[&str] = &["f", "cx", "cy", "k"];
const NAMES_RADIAL: &[&str] = &["f", "cx", "cy", "k1", "k2"];
const NAMES_OPENCV: &[&str] = &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"];
const NAMES_OPENCV_FISHEYE: &[&str] = &["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"];
const NAMES_FULL_OPENCV: &[&str] = &[
    "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
];

impl CameraModel {
    /// Every model, in COLMAP id order (`ALL[i].colmap_id() == i`).
    pub const ALL: [CameraModel; 7] = [
        CameraModel::SimplePinhole,
        CameraModel::Pinhole,
        CameraModel::SimpleRadial,
        CameraModel::Radial,
        CameraModel::OpenCv,
        CameraModel::OpenCvFisheye,
        CameraModel::FullOpenCv,
    ];

    /// COLMAP's model id (`model_id` in `cameras.bin`).
    pub fn colmap_id(self) -> i32 {
        match self {
            CameraModel::SimplePinhole => 0,
            CameraModel::Pinhole => 1,
            CameraModel::SimpleRadial => 2,
            CameraModel::Radial => 3,
            CameraModel::OpenCv => 4,
            CameraModel::OpenCvFisheye => 5,
            CameraModel::FullOpenCv => 6,
        }
    }

    /// The model with COLMAP id `id`; [`CoreError::UnknownCameraModelId`] for ids outside `0..=6`
    /// (COLMAP's other models are not supported).
    pub fn from_colmap_id(id: i64) -> Result<Self, CoreError> {
        usize::try_from(id)
            .ok()
            .and_then(|i| Self::ALL.get(i).copied())
            .ok_or(CoreError::UnknownCameraModelId(id))
    }

    /// COLMAP's model name, as in `cameras.txt` (`"SIMPLE_PINHOLE"`, `"OPENCV"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            CameraModel::SimplePinhole => "SIMPLE_PINHOLE",
            CameraModel::Pinhole => "PINHOLE",
            CameraModel::SimpleRadial => "SIMPLE_RADIAL",
            CameraModel::Radial => "RADIAL",
            CameraModel::OpenCv => "OPENCV",
            CameraModel::OpenCvFisheye => "OPENCV_FISHEYE",
            CameraModel::FullOpenCv => "FULL_OPENCV",
        }
    }

    /// The model with COLMAP name `name` (exact, upper case, as COLMAP writes it);
    /// [`CoreError::UnknownCameraModelName`] otherwise.
    pub fn from_name(name: &str) -> Result<Self, CoreError> {
        Self::ALL
            .iter()
            .copied()
            .find(|m| m.name() == name)
            .ok_or_else(|| CoreError::UnknownCameraModelName(name.to_owned()))
    }

    /// Number of parameters: 3, 4, 4, 5, 8, 8, 12 in id order.
    pub fn num_params(self) -> usize {
        self.param_name_list().len()
    }

    fn param_name_list(self) -> &'static [&'static str] {
        match self {
            CameraModel::SimplePinhole => NAMES_SIMPLE_PINHOLE,
            CameraModel::Pinhole => NAMES_PINHOLE,
            CameraModel::SimpleRadial => NAMES_SIMPLE_RADIAL,
            CameraModel::Radial => NAMES_RADIAL,
            CameraModel::OpenCv => NAMES_OPENCV,
            CameraModel::OpenCvFisheye => NAMES_OPENCV_FISHEYE,
            CameraModel::FullOpenCv => NAMES_FULL_OPENCV,
        }
    }

    /// COLMAP's parameter info string, e.g. `"fx, fy, cx, cy, k1, k2, p1, p2"` for `OPENCV`.
    pub fn param_names(self) -> &'static str {
        match self {
            CameraModel::SimplePinhole => "f, cx, cy",
            CameraModel::Pinhole => "fx, fy, cx, cy",
            CameraModel::SimpleRadial => "f, cx, cy, k",
            CameraModel::Radial => "f, cx, cy, k1, k2",
            CameraModel::OpenCv => "fx, fy, cx, cy, k1, k2, p1, p2",
            CameraModel::OpenCvFisheye => "fx, fy, cx, cy, k1, k2, k3, k4",
            CameraModel::FullOpenCv => "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6",
        }
    }

    /// Name of parameter `index` (`"fx"`, `"k1"`, ...); the empty string when `index >= num_params()`.
    pub fn param_name(self, index: usize) -> &'static str {
        self.param_name_list().get(index).copied().unwrap_or("")
    }

    /// Indices of the focal length(s) in the parameter vector: `[0]` or `[0, 1]`.
    pub fn focal_idxs(self) -> &'static [usize] {
        if self.single_focal() { &[0] } else { &[0, 1] }
    }

    /// Indices of the principal point `(cx, cy)`: `[1, 2]` or `[2, 3]`.
    pub fn principal_point_idxs(self) -> &'static [usize] {
        if self.single_focal() {
            &[1, 2]
        } else {
            &[2, 3]
        }
    }

    /// Indices of the distortion parameters (empty for the pinhole models).
    pub fn extra_idxs(self) -> &'static [usize] {
        match self {
            CameraModel::SimplePinhole | CameraModel::Pinhole => &[],
            CameraModel::SimpleRadial => &[3],
            CameraModel::Radial => &[3, 4],
            CameraModel::OpenCv | CameraModel::OpenCvFisheye => &[4, 5, 6, 7],
            CameraModel::FullOpenCv => &[4, 5, 6, 7, 8, 9, 10, 11],
        }
    }

    fn single_focal(self) -> bool {
        matches!(
            self,
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial
        )
    }

    /// Parameters for a given focal length with the principal point at the image centre
    /// `(width / 2, height / 2)` and zero distortion (COLMAP's `InitializeWithFocalLength`).
    pub fn default_params(self, focal_px: f64, width: u64, height: u64) -> Vec<f64> {
        let mut params = vec![0.0; self.num_params()];
        for &i in self.focal_idxs() {
            params[i] = focal_px;
        }
        let pp = self.principal_point_idxs();
        params[pp[0]] = width as f64 / 2.0;
        params[pp[1]] = height as f64 / 2.0;
        params
    }

    /// Checks the number of parameters ([`CoreError::WrongParamCount`]), that each is finite
    /// ([`CoreError::NonFiniteParam`], for the first that is not) and that the focal lengths are positive
    /// ([`CoreError::NonPositiveFocal`]). Other signs and magnitudes are not checked.
    pub fn validate_params(self, params: &[f64]) -> Result<(), CoreError> {
        if params.len() != self.num_params() {
            return Err(CoreError::WrongParamCount {
                model: self.name(),
                expected: self.num_params(),
                names: self.param_names(),
                got: params.len(),
            });
        }
        if let Some(index) = params.iter().position(|p| !p.is_finite()) {
            return Err(CoreError::NonFiniteParam {
                index,
                name: self.param_name(index),
                value: params[index],
            });
        }
        match self.focal_idxs().iter().find(|&&i| params[i] <= 0.0) {
            Some(&index) => Err(CoreError::NonPositiveFocal {
                index,
                name: self.param_name(index),
                value: params[index],
            }),
            None => Ok(()),
        }
    }

    /// Pixel of a point in the camera frame: normalise by z, distort, apply K.
    ///
    /// `None` when `z <= 0` or `z` is not finite (the point is behind or at the camera), or when the
    /// pixel is not finite.
    ///
    /// `params` must hold exactly [`num_params`](Self::num_params) values: debug builds panic otherwise
    /// (a programmer error); release builds return `None` for a shorter slice and ignore extra values.
    #[inline]
    pub fn img_from_cam(self, params: &[f64], point_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        debug_assert_eq!(
            params.len(),
            self.num_params(),
            "{} takes {} params",
            self,
            self.num_params()
        );
        match self {
            CameraModel::SimplePinhole => project::<NoDistortion, 0, 1>(params, point_in_cam),
            CameraModel::Pinhole => project::<NoDistortion, 0, 2>(params, point_in_cam),
            CameraModel::SimpleRadial => {
                project::<SimpleRadialDistortion, 1, 1>(params, point_in_cam)
            }
            CameraModel::Radial => project::<RadialDistortion, 2, 1>(params, point_in_cam),
            CameraModel::OpenCv => project::<OpenCvDistortion, 4, 2>(params, point_in_cam),
            CameraModel::OpenCvFisheye => project::<FisheyeDistortion, 4, 2>(params, point_in_cam),
            CameraModel::FullOpenCv => project::<FullOpenCvDistortion, 8, 2>(params, point_in_cam),
        }
    }

    /// Normalised image coordinates `(x / z, y / z)` of the points that project to `pixel`.
    ///
    /// Removes K, then inverts the distortion by Newton's method with its analytic Jacobian (in the
    /// radius for `SIMPLE_RADIAL` and `RADIAL`, in the angle θ for `OPENCV_FISHEYE`, in 2-D for `OPENCV`
    /// and `FULL_OPENCV`, starting from the distorted point as COLMAP's `IterativeUndistortion` does),
    /// until a step is below 1e-12 of the solution, at most 100 iterations.
    ///
    /// `None` if the iteration does not converge, meets a singular Jacobian, leaves the domain (a fisheye
    /// angle outside `[0, π/2)`), or anything is not finite.
    ///
    /// `params` must hold exactly [`num_params`](Self::num_params) values: debug builds panic otherwise
    /// (a programmer error); release builds return `None` for a shorter slice and ignore extra values.
    #[inline]
    pub fn cam_from_img(self, params: &[f64], pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        debug_assert_eq!(
            params.len(),
            self.num_params(),
            "{} takes {} params",
            self,
            self.num_params()
        );
        match self {
            CameraModel::SimplePinhole => unproject::<NoDistortion, 0, 1>(params, pixel),
            CameraModel::Pinhole => unproject::<NoDistortion, 0, 2>(params, pixel),
            CameraModel::SimpleRadial => unproject::<SimpleRadialDistortion, 1, 1>(params, pixel),
            CameraModel::Radial => unproject::<RadialDistortion, 2, 1>(params, pixel),
            CameraModel::OpenCv => unproject::<OpenCvDistortion, 4, 2>(params, pixel),
            CameraModel::OpenCvFisheye => unproject::<FisheyeDistortion, 4, 2>(params, pixel),
            CameraModel::FullOpenCv => unproject::<FullOpenCvDistortion, 8, 2>(params, pixel),
        }
    }

    /// [`img_from_cam`](Self::img_from_cam) with its analytic Jacobians.
    ///
    /// Returns the pixel and `d pixel / d point_in_cam` (2×3), and writes `d pixel / d params` row-major
    /// into `d_params`: `d_params[..n]` is `d x / d params` and `d_params[n..2n]` is `d y / d params`,
    /// with `n = num_params()`, parameters in the model's order. `None` (and `d_params` unspecified)
    /// when the projection is `None`.
    ///
    /// `params` must hold exactly `n` values and `d_params` exactly `2n`: debug builds panic otherwise (a
    /// programmer error); release builds return `None` for shorter slices and leave extra entries alone.
    #[inline]
    pub fn img_from_cam_with_jacobians(
        self,
        params: &[f64],
        point_in_cam: &Vector3<f64>,
        d_params: &mut [f64],
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        debug_assert_eq!(
            params.len(),
            self.num_params(),
            "{} takes {} params",
            self,
            self.num_params()
        );
        debug_assert_eq!(
            d_params.len(),
            2 * self.num_params(),
            "d_params of {} must hold 2 x {} values",
            self,
            self.num_params()
        );
        let (p, d) = (point_in_cam, d_params);
        match self {
            CameraModel::SimplePinhole => project_jac::<NoDistortion, 0, 1>(params, p, d),
            CameraModel::Pinhole => project_jac::<NoDistortion, 0, 2>(params, p, d),
            CameraModel::SimpleRadial => project_jac::<SimpleRadialDistortion, 1, 1>(params, p, d),
            CameraModel::Radial => project_jac::<RadialDistortion, 2, 1>(params, p, d),
            CameraModel::OpenCv => project_jac::<OpenCvDistortion, 4, 2>(params, p, d),
            CameraModel::OpenCvFisheye => project_jac::<FisheyeDistortion, 4, 2>(params, p, d),
            CameraModel::FullOpenCv => project_jac::<FullOpenCvDistortion, 8, 2>(params, p, d),
        }
    }
}

impl fmt::Display for CameraModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CameraModel {
    type Err = CoreError;

    /// Same as [`CameraModel::from_name`].
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::from_name(s)
    }
}

/// One set of intrinsics, as in COLMAP's cameras file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    pub id: CameraId,
    pub model: CameraModel,
    /// Image width in pixels.
    pub width: u64,
    /// Image height in pixels.
    pub height: u64,
    /// Parameters in the model's order ([`CameraModel::param_names`]).
    pub params: Vec<f64>,
}

impl Camera {
    /// A camera; [`CoreError::BadImageSize`] when the width or height is zero, and the errors of
    /// [`CameraModel::validate_params`].
    pub fn new(
        id: CameraId,
        model: CameraModel,
        width: u64,
        height: u64,
        params: Vec<f64>,
    ) -> Result<Self, CoreError> {
        if width == 0 || height == 0 {
            return Err(CoreError::BadImageSize { width, height });
        }
        model.validate_params(&params)?;
        Ok(Self {
            id,
            model,
            width,
            height,
            params,
        })
    }

    /// [`CameraModel::img_from_cam`] with this camera's parameters.
    #[inline]
    pub fn img_from_cam(&self, point_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.model.img_from_cam(&self.params, point_in_cam)
    }

    /// [`CameraModel::cam_from_img`] with this camera's parameters.
    #[inline]
    pub fn cam_from_img(&self, pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        self.model.cam_from_img(&self.params, pixel)
    }

    /// The focal length in pixels, the mean of `fx` and `fy` for the two-focal models.
    /// NaN if `params` is too short for the model.
    pub fn mean_focal_px(&self) -> f64 {
        let idxs = self.model.focal_idxs();
        let sum: f64 = idxs.iter().map(|&i| self.param_or_nan(i)).sum();
        sum / idxs.len() as f64
    }

    /// The principal point `(cx, cy)` in pixels. NaN if `params` is too short for the model.
    pub fn principal_point(&self) -> Vector2<f64> {
        let pp = self.model.principal_point_idxs();
        Vector2::new(self.param_or_nan(pp[0]), self.param_or_nan(pp[1]))
    }

    /// Whether `pixel` lies inside the image, `[0, width) × [0, height)`.
    pub fn contains(&self, pixel: &Vector2<f64>) -> bool {
        pixel.x >= 0.0
            && pixel.x < self.width as f64
            && pixel.y >= 0.0
            && pixel.y < self.height as f64
    }

    fn param_or_nan(&self, i: usize) -> f64 {
        self.params.get(i).copied().unwrap_or(f64::NAN)
    }
}

// ---------------------------------------------------------------------------------------------------------
// Implementation: one distortion type per model family, and generic project / unproject / Jacobian
// functions over (distortion, number of distortion params N, number of focal params F). The parameter
// vector is laid out as F focal lengths, cx, cy, then the N distortion parameters.

/// Newton iterations allowed when undistorting (as COLMAP).
const MAX_ITERS: usize = 100;
/// Newton stops once a step is below this fraction of the solution.
const REL_TOL: f64 = 1e-12;

/// A lens distortion `(u, v) -> (u_d, v_d)` on normalised coordinates, with `N` parameters.
trait Distortion<const N: usize> {
    /// The distorted point. With `J`, also writes `d (u_d, v_d) / d (u, v)` into `j` (`j[row][col]`,
    /// rows u_d, v_d); with `P`, also `d (u_d, v_d) / d k` into `dk` (`dk[row][param]`).
    fn distort<const J: bool, const P: bool>(
        k: &[f64; N],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        dk: &mut [[f64; N]; 2],
    ) -> (f64, f64);

    /// The point `(u, v)` with `distort(u, v) = (ud, vd)`; `(ud, vd)` is finite.
    fn undistort(k: &[f64; N], ud: f64, vd: f64) -> Option<(f64, f64)>;
}

/// Splits `params` into `(fx, fy, cx, cy, distortion)`; `None` when it is too short.
#[inline(always)]
fn split<const N: usize, const F: usize>(
    params: &[f64],
) -> Option<(f64, f64, f64, f64, &[f64; N])> {
    let k: &[f64; N] = params.get(F + 2..F + 2 + N)?.try_into().ok()?;
    if F == 1 {
        let [f, cx, cy, ..] = *params else {
            return None;
        };
        Some((f, f, cx, cy, k))
    } else {
        let [fx, fy, cx, cy, ..] = *params else {
            return None;
        };
        Some((fx, fy, cx, cy, k))
    }
}

/// Normalised point of a camera-frame point in front of the camera.
#[inline(always)]
fn normalise(p: &Vector3<f64>) -> Option<(f64, f64)> {
    let z = p.z;
    // `z > 0.0` is false for NaN.
    if z > 0.0 && z.is_finite() {
        Some((p.x / z, p.y / z))
    } else {
        None
    }
}

#[inline(always)]
fn project<D: Distortion<N>, const N: usize, const F: usize>(
    params: &[f64],
    p: &Vector3<f64>,
) -> Option<Vector2<f64>> {
    let (fx, fy, cx, cy, k) = split::<N, F>(params)?;
    let (u, v) = normalise(p)?;
    let mut j = [[0.0; 2]; 2];
    let mut dk = [[0.0; N]; 2];
    let (ud, vd) = D::distort::<false, false>(k, u, v, &mut j, &mut dk);
    let x = fx * ud + cx;
    let y = fy * vd + cy;
    (x.is_finite() && y.is_finite()).then(|| Vector2::new(x, y))
}

#[inline(always)]
fn unproject<D: Distortion<N>, const N: usize, const F: usize>(
    params: &[f64],
    pixel: &Vector2<f64>,
) -> Option<Vector2<f64>> {
    let (fx, fy, cx, cy, k) = split::<N, F>(params)?;
    let ud = (pixel.x - cx) / fx;
    let vd = (pixel.y - cy) / fy;
    if !(ud.is_finite() && vd.is_finite()) {
        return None;
    }
    let (u, v) = D::undistort(k, ud, vd)?;
    (u.is_finite() && v.is_finite()).then(|| Vector2::new(u, v))
}

#[inline(always)]
fn project_jac<D: Distortion<N>, const N: usize, const F: usize>(
    params: &[f64],
    p: &Vector3<f64>,
    d_params: &mut [f64],
) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
    let n = F + 2 + N;
    let (fx, fy, cx, cy, k) = split::<N, F>(params)?;
    let (row_x, row_y) = d_params.get_mut(..2 * n)?.split_at_mut_checked(n)?;
    let z = p.z;
    let (u, v) = normalise(p)?;
    let mut j = [[0.0; 2]; 2];
    let mut dk = [[0.0; N]; 2];
    let (ud, vd) = D::distort::<true, true>(k, u, v, &mut j, &mut dk);
    let x = fx * ud + cx;
    let y = fy * vd + cy;
    if !(x.is_finite() && y.is_finite()) {
        return None;
    }

    // d pixel / d params: K is linear in (f, cx, cy); the distortion rows are scaled by the focal.
    if F == 1 {
        row_x[..3].copy_from_slice(&[ud, 1.0, 0.0]);
        row_y[..3].copy_from_slice(&[vd, 0.0, 1.0]);
    } else {
        row_x[..4].copy_from_slice(&[ud, 0.0, 1.0, 0.0]);
        row_y[..4].copy_from_slice(&[0.0, vd, 0.0, 1.0]);
    }
    for (dst, src) in row_x[F + 2..].iter_mut().zip(&dk[0]) {
        *dst = fx * src;
    }
    for (dst, src) in row_y[F + 2..].iter_mut().zip(&dk[1]) {
        *dst = fy * src;
    }

    // d pixel / d point = diag(fx, fy) · J_distortion · d(u, v)/d(x, y, z), where
    // d(u, v)/d(x, y, z) = (1/z) [[1, 0, -u], [0, 1, -v]].
    let inv_z = 1.0 / z;
    let a00 = fx * j[0][0] * inv_z;
    let a01 = fx * j[0][1] * inv_z;
    let a10 = fy * j[1][0] * inv_z;
    let a11 = fy * j[1][1] * inv_z;
    let d_point = Matrix2x3::new(
        a00,
        a01,
        -(a00 * u + a01 * v),
        a10,
        a11,
        -(a10 * u + a11 * v),
    );
    Some((Vector2::new(x, y), d_point))
}

/// Solves `h(x) = target` by Newton from `x0`; `h` returns `(h(x), h'(x))`.
#[inline(always)]
fn newton_1d(x0: f64, target: f64, h: impl Fn(f64) -> (f64, f64)) -> Option<f64> {
    let mut x = x0;
    for _ in 0..MAX_ITERS {
        let (value, slope) = h(x);
        let step = (value - target) / slope;
        if !step.is_finite() {
            return None;
        }
        x -= step;
        if step.abs() <= REL_TOL * x.abs() {
            return Some(x);
        }
    }
    None
}

/// Inverts a radially symmetric distortion `(u, v) -> (u, v) · g(r) / r` given `h(r) = g(r)` and its
/// derivative: solves `h(r) = r_d` for the radius and rescales the distorted point.
#[inline(always)]
fn undistort_radially(ud: f64, vd: f64, h: impl Fn(f64) -> (f64, f64)) -> Option<(f64, f64)> {
    let rd = (ud * ud + vd * vd).sqrt();
    if rd == 0.0 {
        return Some((ud, vd));
    }
    let r = newton_1d(rd, rd, h)?;
    let s = r / rd;
    Some((ud * s, vd * s))
}

/// Inverts a 2-D distortion by Newton from the distorted point, with the analytic 2×2 Jacobian.
#[inline(always)]
fn undistort_2d<D: Distortion<N>, const N: usize>(
    k: &[f64; N],
    ud: f64,
    vd: f64,
) -> Option<(f64, f64)> {
    let (mut u, mut v) = (ud, vd);
    let mut j = [[0.0; 2]; 2];
    let mut dk = [[0.0; N]; 2];
    for _ in 0..MAX_ITERS {
        let (fu, fv) = D::distort::<true, false>(k, u, v, &mut j, &mut dk);
        let (ru, rv) = (fu - ud, fv - vd);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        let su = (j[1][1] * ru - j[0][1] * rv) / det;
        let sv = (j[0][0] * rv - j[1][0] * ru) / det;
        if !(su.is_finite() && sv.is_finite()) {
            return None;
        }
        u -= su;
        v -= sv;
        if su * su + sv * sv <= REL_TOL * REL_TOL * (u * u + v * v) {
            return Some((u, v));
        }
    }
    None
}

/// `SIMPLE_PINHOLE`, `PINHOLE`.
struct NoDistortion;

impl Distortion<0> for NoDistortion {
    #[inline(always)]
    fn distort<const J: bool, const P: bool>(
        _k: &[f64; 0],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        _dk: &mut [[f64; 0]; 2],
    ) -> (f64, f64) {
        if J {
            *j = [[1.0, 0.0], [0.0, 1.0]];
        }
        (u, v)
    }

    #[inline(always)]
    fn undistort(_k: &[f64; 0], ud: f64, vd: f64) -> Option<(f64, f64)> {
        Some((ud, vd))
    }
}

/// Writes the Jacobian `g I + 2 g' [u v]ᵀ[u v]` of `(u, v) · g(r²)`.
#[inline(always)]
fn radial_jacobian(j: &mut [[f64; 2]; 2], u: f64, v: f64, g: f64, dg_dr2: f64) {
    let c = 2.0 * dg_dr2;
    let cuv = c * u * v;
    *j = [[g + c * u * u, cuv], [cuv, g + c * v * v]];
}

/// `SIMPLE_RADIAL`: `(u, v) · (1 + k r²)`.
struct SimpleRadialDistortion;

impl Distortion<1> for SimpleRadialDistortion {
    #[inline(always)]
    fn distort<const J: bool, const P: bool>(
        k: &[f64; 1],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        dk: &mut [[f64; 1]; 2],
    ) -> (f64, f64) {
        let [k] = *k;
        let r2 = u * u + v * v;
        let g = 1.0 + k * r2;
        if J {
            radial_jacobian(j, u, v, g, k);
        }
        if P {
            *dk = [[u * r2], [v * r2]];
        }
        (u * g, v * g)
    }

    #[inline(always)]
    fn undistort(k: &[f64; 1], ud: f64, vd: f64) -> Option<(f64, f64)> {
        let [k] = *k;
        undistort_radially(ud, vd, |r| {
            let r2 = r * r;
            (r * (1.0 + k * r2), 1.0 + 3.0 * k * r2)
        })
    }
}

/// `RADIAL`: `(u, v) · (1 + k1 r² + k2 r⁴)`.
struct RadialDistortion;

impl Distortion<2> for RadialDistortion {
    #[inline(always)]
    fn distort<const J: bool, const P: bool>(
        k: &[f64; 2],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        dk: &mut [[f64; 2]; 2],
    ) -> (f64, f64) {
        let [k1, k2] = *k;
        let r2 = u * u + v * v;
        let r4 = r2 * r2;
        let g = 1.0 + k1 * r2 + k2 * r4;
        if J {
            radial_jacobian(j, u, v, g, k1 + 2.0 * k2 * r2);
        }
        if P {
            *dk = [[u * r2, u * r4], [v * r2, v * r4]];
        }
        (u * g, v * g)
    }

    #[inline(always)]
    fn undistort(k: &[f64; 2], ud: f64, vd: f64) -> Option<(f64, f64)> {
        let [k1, k2] = *k;
        undistort_radially(ud, vd, |r| {
            let r2 = r * r;
            let r4 = r2 * r2;
            (
                r * (1.0 + k1 * r2 + k2 * r4),
                1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r4,
            )
        })
    }
}

/// The tangential (decentering) terms shared by `OPENCV` and `FULL_OPENCV`, added to `(u, v) · g(r²)`:
/// returns the distorted point and writes the Jacobian when `J`.
#[inline(always)]
fn radial_tangential<const J: bool>(
    u: f64,
    v: f64,
    g: f64,
    dg_dr2: f64,
    p1: f64,
    p2: f64,
    j: &mut [[f64; 2]; 2],
) -> (f64, f64) {
    let uu = u * u;
    let uv = u * v;
    let vv = v * v;
    let r2 = uu + vv;
    if J {
        let c = 2.0 * dg_dr2;
        let off = c * uv + 2.0 * (p1 * u + p2 * v);
        *j = [
            [g + c * uu + 2.0 * p1 * v + 6.0 * p2 * u, off],
            [off, g + c * vv + 2.0 * p2 * u + 6.0 * p1 * v],
        ];
    }
    (
        u * g + 2.0 * p1 * uv + p2 * (r2 + 2.0 * uu),
        v * g + 2.0 * p2 * uv + p1 * (r2 + 2.0 * vv),
    )
}

/// `OPENCV`: `(u, v) · (1 + k1 r² + k2 r⁴)` plus the tangential terms.
struct OpenCvDistortion;

impl Distortion<4> for OpenCvDistortion {
    #[inline(always)]
    fn distort<const J: bool, const P: bool>(
        k: &[f64; 4],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        dk: &mut [[f64; 4]; 2],
    ) -> (f64, f64) {
        let [k1, k2, p1, p2] = *k;
        let r2 = u * u + v * v;
        let r4 = r2 * r2;
        let g = 1.0 + k1 * r2 + k2 * r4;
        if P {
            let tuv = 2.0 * u * v;
            *dk = [
                [u * r2, u * r4, tuv, r2 + 2.0 * u * u],
                [v * r2, v * r4, r2 + 2.0 * v * v, tuv],
            ];
        }
        radial_tangential::<J>(u, v, g, k1 + 2.0 * k2 * r2, p1, p2, j)
    }

    #[inline(always)]
    fn undistort(k: &[f64; 4], ud: f64, vd: f64) -> Option<(f64, f64)> {
        undistort_2d::<Self, 4>(k, ud, vd)
    }
}

/// `FULL_OPENCV`: `(u, v) · (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)` plus the
/// tangential terms. Parameter order `k1, k2, p1, p2, k3, k4, k5, k6`.
struct FullOpenCvDistortion;

impl Distortion<8> for FullOpenCvDistortion {
    #[inline(always)]
    fn distort<const J: bool, const P: bool>(
        k: &[f64; 8],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        dk: &mut [[f64; 8]; 2],
    ) -> (f64, f64) {
        let [k1, k2, p1, p2, k3, k4, k5, k6] = *k;
        let r2 = u * u + v * v;
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
        let inv_den = 1.0 / (1.0 + k4 * r2 + k5 * r4 + k6 * r6);
        let g = num * inv_den;
        let dg_dr2 = if J {
            let dnum = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4;
            let dden = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
            (dnum - g * dden) * inv_den
        } else {
            0.0
        };
        if P {
            // d g / d k1..k3 = r^(2i) / den, d g / d k4..k6 = -g r^(2i) / den.
            let (a2, a4, a6) = (r2 * inv_den, r4 * inv_den, r6 * inv_den);
            let (b2, b4, b6) = (-g * a2, -g * a4, -g * a6);
            let tuv = 2.0 * u * v;
            *dk = [
                [
                    u * a2,
                    u * a4,
                    tuv,
                    r2 + 2.0 * u * u,
                    u * a6,
                    u * b2,
                    u * b4,
                    u * b6,
                ],
                [
                    v * a2,
                    v * a4,
                    r2 + 2.0 * v * v,
                    tuv,
                    v * a6,
                    v * b2,
                    v * b4,
                    v * b6,
                ],
            ];
        }
        radial_tangential::<J>(u, v, g, dg_dr2, p1, p2, j)
    }

    #[inline(always)]
    fn undistort(k: &[f64; 8], ud: f64, vd: f64) -> Option<(f64, f64)> {
        undistort_2d::<Self, 8>(k, ud, vd)
    }
}

/// Below this radius the fisheye factors use their Taylor series (exact to rounding there).
const FISHEYE_SERIES_R: f64 = 1e-2;

/// `OPENCV_FISHEYE`: `(u, v) · θ_d / r`, `θ = atan r`, `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`.
///
/// Written as `(u, v) · s(r)` with `s = a(r) · p(θ)`, `a = atan(r) / r`, `p = 1 + k1 θ² + ...`, which
/// stays smooth at `r = 0` (`a → 1`).
struct FisheyeDistortion;

impl Distortion<4> for FisheyeDistortion {
    #[inline(always)]
    fn distort<const J: bool, const P: bool>(
        k: &[f64; 4],
        u: f64,
        v: f64,
        j: &mut [[f64; 2]; 2],
        dk: &mut [[f64; 4]; 2],
    ) -> (f64, f64) {
        let [k1, k2, k3, k4] = *k;
        let r2 = u * u + v * v;
        let r = r2.sqrt();
        // a = atan(r) / r and, for the Jacobian, b = a'(r) / r = (1 / (1 + r²) - a) / r².
        let (theta, a, b) = if r < FISHEYE_SERIES_R {
            let a = 1.0 + r2 * (-1.0 / 3.0 + r2 * (1.0 / 5.0 + r2 * (-1.0 / 7.0)));
            let b = -2.0 / 3.0 + r2 * (4.0 / 5.0 + r2 * (-6.0 / 7.0 + r2 * (8.0 / 9.0)));
            (a * r, a, b)
        } else {
            let theta = r.atan();
            let a = theta / r;
            let b = if J { (1.0 / (1.0 + r2) - a) / r2 } else { 0.0 };
            (theta, a, b)
        };
        let t2 = theta * theta;
        let poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
        let s = a * poly;
        if J {
            // d s / d r / r = b p + a (θ/r) p'(θ)/θ / (1 + r²), with p'(θ)/θ = 2k1 + 4k2 θ² + 6k3 θ⁴ + 8k4 θ⁶.
            let q = 2.0 * k1 + t2 * (4.0 * k2 + t2 * (6.0 * k3 + t2 * 8.0 * k4));
            let ds = b * poly + a * a * q / (1.0 + r2);
            radial_jacobian(j, u, v, s, 0.5 * ds);
        }
        if P {
            let c1 = a * t2;
            let c2 = c1 * t2;
            let c3 = c2 * t2;
            let c4 = c3 * t2;
            *dk = [
                [u * c1, u * c2, u * c3, u * c4],
                [v * c1, v * c2, v * c3, v * c4],
            ];
        }
        (u * s, v * s)
    }

    #[inline(always)]
    fn undistort(k: &[f64; 4], ud: f64, vd: f64) -> Option<(f64, f64)> {
        let [k1, k2, k3, k4] = *k;
        // Here r_d = θ_d: solve θ_d(θ) = r_d for θ, then r = tan θ.
        let rd = (ud * ud + vd * vd).sqrt();
        if rd == 0.0 {
            return Some((ud, vd));
        }
        let theta = newton_1d(rd, rd, |t| {
            let t2 = t * t;
            (
                t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))),
                1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4))),
            )
        })?;
        if !(0.0..std::f64::consts::FRAC_PI_2).contains(&theta) {
            return None;
        }
        let s = theta.tan() / rd;
        Some((ud * s, vd * s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn ids_and_names_round_trip() {
        for (i, m) in CameraModel::ALL.iter().copied().enumerate() {
            assert_eq!(m.colmap_id(), i as i32);
            assert_eq!(CameraModel::from_colmap_id(i as i64), Ok(m));
            assert_eq!(CameraModel::from_name(m.name()), Ok(m));
            assert_eq!(m.name().parse::<CameraModel>(), Ok(m));
            assert_eq!(m.to_string(), m.name());
        }
        let names: Vec<_> = CameraModel::ALL.iter().map(|m| m.name()).collect();
        assert_eq!(
            names,
            [
                "SIMPLE_PINHOLE",
                "PINHOLE",
                "SIMPLE_RADIAL",
                "RADIAL",
                "OPENCV",
                "OPENCV_FISHEYE",
                "FULL_OPENCV"
            ]
        );
        for bad in [-1, 7, 11, i64::MAX, i64::MIN] {
            assert_eq!(
                CameraModel::from_colmap_id(bad),
                Err(CoreError::UnknownCameraModelId(bad))
            );
        }
        for bad in ["", "pinhole", "FOV", "OPENCV "] {
            assert_eq!(
                CameraModel::from_name(bad),
                Err(CoreError::UnknownCameraModelName(bad.to_owned()))
            );
        }
    }

    #[test]
    fn param_counts_and_names() {
        let counts: Vec<_> = CameraModel::ALL.iter().map(|m| m.num_params()).collect();
        assert_eq!(counts, [3, 4, 4, 5, 8, 8, 12]);
        for m in CameraModel::ALL {
            let joined: Vec<_> = (0..m.num_params()).map(|i| m.param_name(i)).collect();
            assert_eq!(joined.join(", "), m.param_names());
            assert_eq!(m.param_name(m.num_params()), "");
        }
        assert_eq!(
            CameraModel::OpenCv.param_names(),
            "fx, fy, cx, cy, k1, k2, p1, p2"
        );
        assert_eq!(
            CameraModel::OpenCvFisheye.param_names(),
            "fx, fy, cx, cy, k1, k2, k3, k4"
        );
        assert_eq!(
            CameraModel::FullOpenCv.param_names(),
            "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6"
        );
        assert_eq!(CameraModel::SimpleRadial.param_name(3), "k");
        assert_eq!(CameraModel::FullOpenCv.param_name(8), "k3");
    }

    #[test]
    fn index_groups_partition_params() {
        for m in CameraModel::ALL {
            let mut all: Vec<usize> = m
                .focal_idxs()
                .iter()
                .chain(m.principal_point_idxs())
                .chain(m.extra_idxs())
                .copied()
                .collect();
            all.sort_unstable();
            assert_eq!(all, (0..m.num_params()).collect::<Vec<_>>(), "{m}");
            for &i in m.focal_idxs() {
                assert!(m.param_name(i).starts_with('f'));
            }
            let pp = m.principal_point_idxs();
            assert_eq!((m.param_name(pp[0]), m.param_name(pp[1])), ("cx", "cy"));
        }
        assert_eq!(CameraModel::SimplePinhole.focal_idxs(), &[0]);
        assert_eq!(CameraModel::Radial.principal_point_idxs(), &[1, 2]);
        assert_eq!(CameraModel::Radial.extra_idxs(), &[3, 4]);
        assert_eq!(CameraModel::Pinhole.extra_idxs(), &[] as &[usize]);
        assert_eq!(
            CameraModel::FullOpenCv.extra_idxs(),
            &[4, 5, 6, 7, 8, 9, 10, 11]
        );
    }

    #[test]
    fn default_params_centre_the_principal_point() {
        assert_eq!(
            CameraModel::SimplePinhole.default_params(500.0, 640, 481),
            vec![500.0, 320.0, 240.5]
        );
        assert_eq!(
            CameraModel::OpenCv.default_params(500.0, 640, 480),
            vec![500.0, 500.0, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0]
        );
        for m in CameraModel::ALL {
            let params = m.default_params(700.0, 1000, 800);
            assert_eq!(m.validate_params(&params), Ok(()));
            // A point on the optical axis lands on the image centre.
            let px = m
                .img_from_cam(&params, &Vector3::new(0.0, 0.0, 3.0))
                .unwrap();
            assert_eq!(px, Vector2::new(500.0, 400.0), "{m}");
            // Zero distortion: the pinhole projection.
            let px = m
                .img_from_cam(&params, &Vector3::new(0.2, -0.1, 2.0))
                .unwrap();
            if m != CameraModel::OpenCvFisheye {
                assert!(
                    close(px.x, 570.0, 1e-14) && close(px.y, 365.0, 1e-14),
                    "{m}: {px}"
                );
            }
        }
    }

    #[test]
    fn validate_errors() {
        let m = CameraModel::OpenCv;
        assert_eq!(
            m.validate_params(&[1.0, 2.0, 3.0]),
            Err(CoreError::WrongParamCount {
                model: "OPENCV",
                expected: 8,
                names: "fx, fy, cx, cy, k1, k2, p1, p2",
                got: 3
            })
        );
        let mut params = m.default_params(500.0, 640, 480);
        params[6] = f64::NAN;
        params[7] = f64::INFINITY;
        match m.validate_params(&params) {
            Err(CoreError::NonFiniteParam {
                index: 6,
                name: "p1",
                value,
            }) => assert!(value.is_nan()),
            other => panic!("unexpected {other:?}"),
        }
        params[6] = 0.0;
        assert_eq!(
            m.validate_params(&params),
            Err(CoreError::NonFiniteParam {
                index: 7,
                name: "p2",
                value: f64::INFINITY
            })
        );
    }

    #[test]
    fn camera_new_validates() {
        let params = CameraModel::Pinhole.default_params(400.0, 640, 480);
        assert_eq!(
            Camera::new(CameraId(1), CameraModel::Pinhole, 0, 480, params.clone()),
            Err(CoreError::BadImageSize {
                width: 0,
                height: 480
            })
        );
        assert_eq!(
            Camera::new(CameraId(1), CameraModel::Pinhole, 640, 0, params.clone()),
            Err(CoreError::BadImageSize {
                width: 640,
                height: 0
            })
        );
        assert!(matches!(
            Camera::new(
                CameraId(1),
                CameraModel::SimplePinhole,
                640,
                480,
                params.clone()
            ),
            Err(CoreError::WrongParamCount {
                got: 4,
                expected: 3,
                ..
            })
        ));
        let cam = Camera::new(
            CameraId(7),
            CameraModel::Pinhole,
            640,
            480,
            vec![400.0, 420.0, 321.0, 239.0],
        )
        .unwrap();
        assert_eq!(cam.mean_focal_px(), 410.0);
        assert_eq!(cam.principal_point(), Vector2::new(321.0, 239.0));
        let cam = Camera::new(
            CameraId(8),
            CameraModel::SimpleRadial,
            640,
            480,
            vec![500.0, 320.0, 240.0, 0.1],
        )
        .unwrap();
        assert_eq!(cam.mean_focal_px(), 500.0);
        assert_eq!(cam.principal_point(), Vector2::new(320.0, 240.0));
    }

    #[test]
    fn contains_is_half_open() {
        let cam = Camera::new(
            CameraId(1),
            CameraModel::SimplePinhole,
            640,
            480,
            vec![500.0, 320.0, 240.0],
        )
        .unwrap();
        assert!(cam.contains(&Vector2::new(0.0, 0.0)));
        assert!(cam.contains(&Vector2::new(0.5, 0.5)));
        assert!(cam.contains(&Vector2::new(639.999, 479.999)));
        assert!(!cam.contains(&Vector2::new(640.0, 10.0)));
        assert!(!cam.contains(&Vector2::new(10.0, 480.0)));
        assert!(!cam.contains(&Vector2::new(-1e-9, 10.0)));
        assert!(!cam.contains(&Vector2::new(f64::NAN, 10.0)));
    }

    #[test]
    fn reference_projections() {
        // Values worked out by hand from COLMAP's equations (dyadic inputs, so most are exact).
        // SIMPLE_PINHOLE: (1, 2, 4) -> (0.25, 0.5) -> (100 * 0.25 + 50, 100 * 0.5 + 40).
        let px = CameraModel::SimplePinhole
            .img_from_cam(&[100.0, 50.0, 40.0], &Vector3::new(1.0, 2.0, 4.0))
            .unwrap();
        assert_eq!(px, Vector2::new(75.0, 90.0));
        // PINHOLE.
        let px = CameraModel::Pinhole
            .img_from_cam(&[100.0, 200.0, 50.0, 40.0], &Vector3::new(1.0, 2.0, 4.0))
            .unwrap();
        assert_eq!(px, Vector2::new(75.0, 140.0));
        // SIMPLE_RADIAL k = 0.1: r² = 0.3125, factor 1.03125.
        let px = CameraModel::SimpleRadial
            .img_from_cam(&[100.0, 50.0, 40.0, 0.1], &Vector3::new(1.0, 2.0, 4.0))
            .unwrap();
        assert!(
            close(px.x, 75.78125, 1e-15) && close(px.y, 91.5625, 1e-15),
            "{px}"
        );
        // RADIAL k1 = 0.1, k2 = 0.05: factor 1 + 0.03125 + 0.05 * 0.09765625 = 1.0361328125.
        let px = CameraModel::Radial
            .img_from_cam(
                &[100.0, 50.0, 40.0, 0.1, 0.05],
                &Vector3::new(1.0, 2.0, 4.0),
            )
            .unwrap();
        assert!(
            close(px.x, 75.903320312_5, 1e-15) && close(px.y, 91.806640625, 1e-15),
            "{px}"
        );
        // OPENCV: u = 0.5, v = -0.25, r² = 0.3125, radial = 0.0322265625,
        // u_d = 0.51611328125 - 0.00025 + 0.001625, v_d = -0.258056640625 - 0.0005 + 0.0004375.
        let opencv = [200.0, 220.0, 320.0, 240.0, 0.1, 0.01, 0.001, 0.002];
        let px = CameraModel::OpenCv
            .img_from_cam(&opencv, &Vector3::new(1.0, -0.5, 2.0))
            .unwrap();
        assert!(
            close(px.x, 423.49765625, 1e-14) && close(px.y, 183.2137890625, 1e-14),
            "{px}"
        );
        // FULL_OPENCV with k3..k6 = 0 is OPENCV; with k4 = 0.1 the radial factor is divided by 1.03125.
        let mut full = [
            200.0, 220.0, 320.0, 240.0, 0.1, 0.01, 0.001, 0.002, 0.0, 0.0, 0.0, 0.0,
        ];
        let px = CameraModel::FullOpenCv
            .img_from_cam(&full, &Vector3::new(1.0, -0.5, 2.0))
            .unwrap();
        assert!(
            close(px.x, 423.49765625, 1e-14) && close(px.y, 183.2137890625, 1e-14),
            "{px}"
        );
        full[9] = 0.1;
        let g = 1.0322265625 / 1.03125;
        let ud = 0.5 * g - 0.00025 + 0.001625;
        let vd = -0.25 * g - 0.0005 + 0.0004375;
        let px = CameraModel::FullOpenCv
            .img_from_cam(&full, &Vector3::new(1.0, -0.5, 2.0))
            .unwrap();
        assert!(close(px.x, 200.0 * ud + 320.0, 1e-14) && close(px.y, 220.0 * vd + 240.0, 1e-14));
        // OPENCV_FISHEYE: (1, 0, 1) is 45° off axis, θ = π/4, θ_d = θ (1 + k1 θ²), r = 1.
        let theta = std::f64::consts::FRAC_PI_4;
        let px = CameraModel::OpenCvFisheye
            .img_from_cam(
                &[300.0, 310.0, 320.0, 240.0, 0.1, 0.0, 0.0, 0.0],
                &Vector3::new(1.0, 0.0, 1.0),
            )
            .unwrap();
        let thetad = theta * (1.0 + 0.1 * theta * theta);
        assert!(
            close(px.x, 300.0 * thetad + 320.0, 1e-14) && close(px.y, 240.0, 1e-14),
            "{px}"
        );
        // Undistorted fisheye: (0, 3, 3) is 45° below the axis, the pixel is fy · π/4 below centre.
        let px = CameraModel::OpenCvFisheye
            .img_from_cam(
                &CameraModel::OpenCvFisheye.default_params(300.0, 640, 480),
                &Vector3::new(0.0, 3.0, 3.0),
            )
            .unwrap();
        assert!(
            close(px.x, 320.0, 1e-14) && close(px.y, 240.0 + 300.0 * theta, 1e-14),
            "{px}"
        );
    }

    #[test]
    fn cam_from_img_inverts_reference_projections() {
        let opencv = [200.0, 220.0, 320.0, 240.0, 0.1, 0.01, 0.001, 0.002];
        let uv = CameraModel::OpenCv
            .cam_from_img(&opencv, &Vector2::new(423.49765625, 183.2137890625))
            .unwrap();
        assert!(close(uv.x, 0.5, 1e-13) && close(uv.y, -0.25, 1e-13), "{uv}");
        let uv = CameraModel::SimpleRadial
            .cam_from_img(&[100.0, 50.0, 40.0, 0.1], &Vector2::new(75.78125, 91.5625))
            .unwrap();
        assert!(close(uv.x, 0.25, 1e-13) && close(uv.y, 0.5, 1e-13), "{uv}");
        // The principal point is the optical axis for every model.
        for m in CameraModel::ALL {
            let mut params = m.default_params(500.0, 640, 480);
            for &i in m.extra_idxs() {
                params[i] = 0.01;
            }
            assert_eq!(
                m.cam_from_img(&params, &Vector2::new(320.0, 240.0)),
                Some(Vector2::new(0.0, 0.0)),
                "{m}"
            );
        }
    }

    #[test]
    fn fisheye_is_smooth_at_the_axis() {
        let m = CameraModel::OpenCvFisheye;
        let params = [300.0, 310.0, 320.0, 240.0, 0.05, -0.01, 0.002, -0.001];
        let mut d = [0.0; 16];
        // Either side of the series threshold, the projection and its Jacobian agree to rounding.
        for r in [
            0.0,
            1e-300,
            1e-12,
            1e-6,
            FISHEYE_SERIES_R * (1.0 - 1e-12),
            FISHEYE_SERIES_R,
            0.02,
        ] {
            let p = Vector3::new(r * 0.6, r * 0.8, 1.0);
            let (px, jp) = m.img_from_cam_with_jacobians(&params, &p, &mut d).unwrap();
            assert_eq!(Some(px), m.img_from_cam(&params, &p));
            // Near the axis the fisheye is the pinhole to first order.
            assert!(
                close(jp[(0, 0)], 300.0, 1e-3) && close(jp[(1, 1)], 310.0, 1e-3),
                "{jp}"
            );
            let uv = m.cam_from_img(&params, &px).unwrap();
            assert!(
                (uv.x - p.x).abs() <= 1e-15 && (uv.y - p.y).abs() <= 1e-15,
                "{uv}"
            );
        }
        let (a, b) = (
            FISHEYE_SERIES_R * (1.0 - 1e-13),
            FISHEYE_SERIES_R * (1.0 + 1e-13),
        );
        let ja = m
            .img_from_cam_with_jacobians(&params, &Vector3::new(a, 0.0, 1.0), &mut d)
            .unwrap()
            .1;
        let jb = m
            .img_from_cam_with_jacobians(&params, &Vector3::new(b, 0.0, 1.0), &mut d)
            .unwrap()
            .1;
        assert!((ja - jb).abs().max() < 1e-9, "{ja} vs {jb}");
    }

    #[test]
    fn behind_or_at_the_camera_is_none() {
        for m in CameraModel::ALL {
            let params = m.default_params(500.0, 640, 480);
            let mut d = vec![0.0; 2 * m.num_params()];
            for z in [0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let p = Vector3::new(0.1, 0.2, z);
                assert_eq!(m.img_from_cam(&params, &p), None, "{m} z={z}");
                assert_eq!(
                    m.img_from_cam_with_jacobians(&params, &p, &mut d),
                    None,
                    "{m} z={z}"
                );
            }
            assert_eq!(
                m.img_from_cam(&params, &Vector3::new(f64::NAN, 0.0, 1.0)),
                None
            );
            assert_eq!(m.cam_from_img(&params, &Vector2::new(f64::NAN, 0.0)), None);
        }
    }

    #[test]
    fn jacobian_layout() {
        // SIMPLE_RADIAL at (1, 2, 4): u = 0.25, v = 0.5, r² = 0.3125, u_d = 0.2578125, v_d = 0.515625.
        let mut d = [0.0; 8];
        let (px, jp) = CameraModel::SimpleRadial
            .img_from_cam_with_jacobians(
                &[100.0, 50.0, 40.0, 0.1],
                &Vector3::new(1.0, 2.0, 4.0),
                &mut d,
            )
            .unwrap();
        assert!(close(px.x, 75.78125, 1e-15));
        let expect = [
            0.2578125,
            1.0,
            0.0,
            100.0 * 0.25 * 0.3125,
            0.515625,
            0.0,
            1.0,
            100.0 * 0.5 * 0.3125,
        ];
        for (a, b) in d.iter().zip(expect) {
            assert!(close(*a, b, 1e-15), "{d:?}");
        }
        // d x / d X = f (1 + k r² + 2 k u²) / z.
        assert!(
            close(jp[(0, 0)], 100.0 * (1.03125 + 0.2 * 0.0625) / 4.0, 1e-15),
            "{jp}"
        );
        let mut d = [0.0; 8];
        CameraModel::Pinhole
            .img_from_cam_with_jacobians(
                &[100.0, 200.0, 50.0, 40.0],
                &Vector3::new(1.0, 2.0, 4.0),
                &mut d,
            )
            .unwrap();
        assert_eq!(d, [0.25, 0.0, 1.0, 0.0, 0.0, 0.5, 0.0, 1.0]);
    }

    #[test]
    fn short_slices_are_none_in_release() {
        if cfg!(debug_assertions) {
            return; // the debug assertions reject these calls on purpose
        }
        let p = Vector3::new(0.0, 0.0, 1.0);
        assert_eq!(CameraModel::OpenCv.img_from_cam(&[1.0, 1.0, 0.0], &p), None);
        assert_eq!(
            CameraModel::OpenCv.cam_from_img(&[1.0, 1.0, 0.0], &Vector2::zeros()),
            None
        );
        let mut d = [0.0; 3];
        let params = CameraModel::OpenCv.default_params(1.0, 2, 2);
        assert_eq!(
            CameraModel::OpenCv.img_from_cam_with_jacobians(&params, &p, &mut d),
            None
        );
    }
}
