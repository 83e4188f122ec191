//! The bundle-adjustment problem: parameter blocks (poses, intrinsics, points), reprojection residual
//! blocks that tie one of each to an observed pixel, and which blocks (or parts) are held constant.

use cairn_core::{CameraModel, Rigid3};
use nalgebra::{Vector2, Vector3};

use crate::OptimError;
use crate::loss::Loss;
use crate::residual::reprojection_residual;

/// Index of a pose block (in the order of [`BundleProblem::add_pose`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PoseId(pub u32);
/// Index of an intrinsics block.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct IntrinsicsId(pub u32);
/// Index of a point block.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PointId(pub u32);

/// Which groups of a camera's parameters are refined ([`CameraModel::focal_idxs`],
/// [`CameraModel::principal_point_idxs`], [`CameraModel::extra_idxs`]); the others are held constant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IntrinsicsGroups {
    pub focal: bool,
    pub principal_point: bool,
    pub extra: bool,
}

impl IntrinsicsGroups {
    /// COLMAP's default for bundle adjustment: focal and distortion refined, principal point fixed.
    pub const DEFAULT: Self = Self {
        focal: true,
        principal_point: false,
        extra: true,
    };
    pub const ALL: Self = Self {
        focal: true,
        principal_point: true,
        extra: true,
    };
    pub const NONE: Self = Self {
        focal: false,
        principal_point: false,
        extra: false,
    };

    /// The refined parameter indices of `model`, in increasing order.
    pub fn free_idxs(&self, model: CameraModel) -> Vec<usize> {
        let mut idxs = Vec::new();
        if self.focal {
            idxs.extend_from_slice(model.focal_idxs());
        }
        if self.principal_point {
            idxs.extend_from_slice(model.principal_point_idxs());
        }
        if self.extra {
            idxs.extend_from_slice(model.extra_idxs());
        }
        idxs.sort_unstable();
        idxs
    }
}

impl Default for IntrinsicsGroups {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[derive(Clone, Debug)]
pub(crate) struct PoseBlock {
    pub cam_from_world: Rigid3,
    /// Per local coordinate (δω then δt): held constant.
    pub constant: [bool; 6],
}

#[derive(Clone, Debug)]
pub(crate) struct IntrinsicsBlock {
    pub model: CameraModel,
    pub params: Vec<f64>,
    pub free: IntrinsicsGroups,
}

#[derive(Clone, Debug)]
pub(crate) struct PointBlock {
    pub xyz: Vector3<f64>,
    pub constant: bool,
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Observation {
    pub pose: u32,
    pub intrinsics: u32,
    pub point: u32,
    pub pixel: [f64; 2],
}

/// A bundle-adjustment problem: the cost is `½ Σ ρ(|img_from_cam(params, R X + t) − observed|²)` over
/// the observations.
///
/// Poses are `cam_from_world` ([`Rigid3`]); intrinsics are a [`CameraModel`] with its parameters in
/// COLMAP's order; points are in the world frame; observed pixels follow Cairn's pixel convention.
/// Blocks are refined unless held constant: a whole pose or some of its six local coordinates (for
/// example one translation coordinate, to fix the scale), groups of intrinsics ([`IntrinsicsGroups`]),
/// whole points.
#[derive(Clone, Debug, Default)]
pub struct BundleProblem {
    pub(crate) poses: Vec<PoseBlock>,
    pub(crate) intrinsics: Vec<IntrinsicsBlock>,
    pub(crate) points: Vec<PointBlock>,
    pub(crate) observations: Vec<Observation>,
    pub(crate) project_behind_camera: bool,
}

impl BundleProblem {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a refined pose; errors when it is not finite.
    pub fn add_pose(&mut self, cam_from_world: Rigid3) -> Result<PoseId, OptimError> {
        if !cam_from_world.is_finite() {
            return Err(OptimError::NonFiniteBlock {
                what: "pose",
                index: self.poses.len(),
            });
        }
        self.poses.push(PoseBlock {
            cam_from_world,
            constant: [false; 6],
        });
        Ok(PoseId(self.poses.len() as u32 - 1))
    }

    /// Adds intrinsics with [`IntrinsicsGroups::DEFAULT`] refined; errors on a wrong number of
    /// parameters or a non-finite one.
    pub fn add_intrinsics(
        &mut self,
        model: CameraModel,
        params: &[f64],
    ) -> Result<IntrinsicsId, OptimError> {
        model.validate_params(params)?;
        self.intrinsics.push(IntrinsicsBlock {
            model,
            params: params.to_vec(),
            free: IntrinsicsGroups::DEFAULT,
        });
        Ok(IntrinsicsId(self.intrinsics.len() as u32 - 1))
    }

    /// Adds a refined point; errors when it is not finite.
    pub fn add_point(&mut self, point_in_world: Vector3<f64>) -> Result<PointId, OptimError> {
        if !point_in_world.iter().all(|v| v.is_finite()) {
            return Err(OptimError::NonFiniteBlock {
                what: "point",
                index: self.points.len(),
            });
        }
        self.points.push(PointBlock {
            xyz: point_in_world,
            constant: false,
        });
        Ok(PointId(self.points.len() as u32 - 1))
    }

    /// Adds the residual block of `point` seen at `observed_px` by the camera with `pose` and
    /// `intrinsics`.
    pub fn add_observation(
        &mut self,
        pose: PoseId,
        intrinsics: IntrinsicsId,
        point: PointId,
        observed_px: Vector2<f64>,
    ) -> Result<(), OptimError> {
        self.check_pose(pose)?;
        self.check_intrinsics(intrinsics)?;
        self.check_point(point)?;
        if !(observed_px.x.is_finite() && observed_px.y.is_finite()) {
            return Err(OptimError::NonFinitePixel {
                pose: pose.0 as usize,
                point: point.0 as usize,
                x: observed_px.x,
                y: observed_px.y,
            });
        }
        self.observations.push(Observation {
            pose: pose.0,
            intrinsics: intrinsics.0,
            point: point.0,
            pixel: [observed_px.x, observed_px.y],
        });
        Ok(())
    }

    fn check_pose(&self, id: PoseId) -> Result<(), OptimError> {
        if (id.0 as usize) < self.poses.len() {
            Ok(())
        } else {
            Err(OptimError::UnknownPose(id.0 as usize))
        }
    }
    fn check_intrinsics(&self, id: IntrinsicsId) -> Result<(), OptimError> {
        if (id.0 as usize) < self.intrinsics.len() {
            Ok(())
        } else {
            Err(OptimError::UnknownIntrinsics(id.0 as usize))
        }
    }
    fn check_point(&self, id: PointId) -> Result<(), OptimError> {
        if (id.0 as usize) < self.points.len() {
            Ok(())
        } else {
            Err(OptimError::UnknownPoint(id.0 as usize))
        }
    }

    /// Holds the whole pose constant (or refines it again).
    pub fn set_pose_constant(&mut self, id: PoseId, constant: bool) -> Result<(), OptimError> {
        self.check_pose(id)?;
        self.poses[id.0 as usize].constant = [constant; 6];
        Ok(())
    }

    /// Holds translation coordinate `axis` (0 = x, 1 = y, 2 = z, in the camera frame of `t`) of the pose
    /// constant, the usual way to fix the scale of a reconstruction.
    pub fn set_translation_coordinate_constant(
        &mut self,
        id: PoseId,
        axis: usize,
        constant: bool,
    ) -> Result<(), OptimError> {
        self.check_pose(id)?;
        if axis > 2 {
            return Err(OptimError::BadOption {
                name: "axis",
                message: format!("translation axis {axis} is not 0, 1 or 2"),
            });
        }
        self.poses[id.0 as usize].constant[3 + axis] = constant;
        Ok(())
    }

    /// Chooses which intrinsics groups are refined ([`IntrinsicsGroups::NONE`] holds them constant).
    pub fn set_intrinsics_free(
        &mut self,
        id: IntrinsicsId,
        free: IntrinsicsGroups,
    ) -> Result<(), OptimError> {
        self.check_intrinsics(id)?;
        self.intrinsics[id.0 as usize].free = free;
        Ok(())
    }

    /// Whether a point behind a camera still gets a residual, projecting like its mirror image through
    /// the camera centre (the plain projective division `x / z, y / z`, as BAL files and Ceres's Snavely
    /// cost use it). Off by default: then such an observation has no residual (it adds nothing to the
    /// cost, and a step that moves more points behind their cameras is rejected).
    pub fn set_project_behind_camera(&mut self, project: bool) {
        self.project_behind_camera = project;
    }

    /// Holds the point constant (or refines it again).
    pub fn set_point_constant(&mut self, id: PointId, constant: bool) -> Result<(), OptimError> {
        self.check_point(id)?;
        self.points[id.0 as usize].constant = constant;
        Ok(())
    }

    pub fn num_poses(&self) -> usize {
        self.poses.len()
    }
    pub fn num_intrinsics(&self) -> usize {
        self.intrinsics.len()
    }
    pub fn num_points(&self) -> usize {
        self.points.len()
    }
    pub fn num_observations(&self) -> usize {
        self.observations.len()
    }

    /// The current pose (refined in place by [`crate::solve`]).
    pub fn pose(&self, id: PoseId) -> Option<Rigid3> {
        self.poses.get(id.0 as usize).map(|p| p.cam_from_world)
    }
    /// The current camera model and parameters.
    pub fn intrinsics(&self, id: IntrinsicsId) -> Option<(CameraModel, &[f64])> {
        self.intrinsics
            .get(id.0 as usize)
            .map(|c| (c.model, c.params.as_slice()))
    }
    /// The current point in the world.
    pub fn point(&self, id: PointId) -> Option<Vector3<f64>> {
        self.points.get(id.0 as usize).map(|p| p.xyz)
    }

    /// Replaces a pose (for example to start again from a perturbed one).
    pub fn set_pose(&mut self, id: PoseId, cam_from_world: Rigid3) -> Result<(), OptimError> {
        self.check_pose(id)?;
        self.poses[id.0 as usize].cam_from_world = cam_from_world;
        Ok(())
    }
    /// Replaces a point.
    pub fn set_point(
        &mut self,
        id: PointId,
        point_in_world: Vector3<f64>,
    ) -> Result<(), OptimError> {
        self.check_point(id)?;
        self.points[id.0 as usize].xyz = point_in_world;
        Ok(())
    }

    /// The cost `½ Σ ρ(|r|²)` at the current parameters, and how many observations have no projection
    /// (they add nothing to the cost).
    pub fn cost(&self, loss: &Loss) -> (f64, usize) {
        let mut cost = 0.0;
        let mut invalid = 0;
        for obs in &self.observations {
            let pose = &self.poses[obs.pose as usize].cam_from_world;
            let cam = &self.intrinsics[obs.intrinsics as usize];
            let rotation = pose.rotation.to_rotation_matrix().into_inner();
            match reprojection_residual(
                cam.model,
                &cam.params,
                &rotation,
                &pose.translation,
                &self.points[obs.point as usize].xyz,
                &Vector2::new(obs.pixel[0], obs.pixel[1]),
                self.project_behind_camera,
            ) {
                Some(r) => cost += 0.5 * loss.rho(r.norm_squared()),
                None => invalid += 1,
            }
        }
        (cost, invalid)
    }
}
