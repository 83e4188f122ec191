# Stubs of cairn._cairn's estimators (python/src/geometry.rs), to merge into cairn/_cairn.pyi.
from typing import Any, Optional, Sequence, TypedDict, Union

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike
# A camera: a 3x3 K (PINHOLE), a (model, width, height, params) tuple or dict with those keys, or any
# object with .model (str or an object with .name), .width, .height and .params (cairn.Camera,
# pycolmap.Camera).
CameraLike = Any
# A pose b_from_a: a (3, 4) [R | t] or (4, 4) matrix, a (rotation, translation) tuple (rotation (4,) wxyz or
# (3, 3)), a dict with "rotation" or "rotation_matrix" and "translation", or an object with .matrix().
PoseLike = Any

class Pose(TypedDict):
    rotation: np.ndarray  # (4,) float64, w x y z
    rotation_matrix: np.ndarray  # (3, 3) float64
    translation: np.ndarray  # (3,) float64

class RansacResult(TypedDict):
    success: bool
    inlier_mask: np.ndarray  # (N,) bool
    num_inliers: int
    inlier_ratio: float
    num_trials: int
    num_lo_improvements: int
    score: float  # MSAC score, px^2, inf without a model

class FundamentalResult(RansacResult):
    F: Optional[np.ndarray]  # (3, 3), x2^T F x1 = 0, unit Frobenius norm

class HomographyResult(RansacResult):
    H: Optional[np.ndarray]  # (3, 3), x2 ~ H x1, unit Frobenius norm

class EssentialResult(RansacResult):
    E: Optional[np.ndarray]  # (3, 3), normalised coordinates
    cam2_from_cam1: Optional[Pose]  # unit translation
    num_in_front: int

class AbsolutePoseResult(RansacResult):
    cam_from_world: Optional[Pose]

class TriangulationResult(TypedDict):
    points3D: np.ndarray  # (N, 3) float64, NaN where not triangulated
    valid: np.ndarray  # (N,) bool: triangulated, finite, in front of every view

def estimate_fundamental(
    points1: ArrayLike,
    points2: ArrayLike,
    *,
    max_error_px: float = 4.0,
    confidence: float = 0.9999,
    min_trials: int = 0,
    max_trials: int = 10000,
    seed: int = 0,
    method: str = "8pt",
) -> FundamentalResult:
    """The fundamental matrix of pixel matches (N, 2) <-> (N, 2) by MSAC with local optimisation; an
    inlier has a Sampson error of at most max_error_px. method: "8pt" or "7pt"."""

def estimate_homography(
    points1: ArrayLike,
    points2: ArrayLike,
    *,
    max_error_px: float = 4.0,
    confidence: float = 0.9999,
    min_trials: int = 0,
    max_trials: int = 10000,
    seed: int = 0,
) -> HomographyResult:
    """The homography x2 ~ H x1 of pixel matches by MSAC; an inlier has a symmetric transfer error (mean
    of both directions) of at most max_error_px."""

def estimate_essential(
    points1: ArrayLike,
    points2: ArrayLike,
    camera1: CameraLike,
    camera2: Optional[CameraLike] = None,
    *,
    max_error_px: float = 4.0,
    confidence: float = 0.9999,
    min_trials: int = 0,
    max_trials: int = 10000,
    seed: int = 0,
) -> EssentialResult:
    """The essential matrix of pixel matches seen by calibrated cameras (camera2 defaults to camera1) by
    MSAC over the 5-point solver, and the relative pose cam2_from_cam1 by cheirality on the inliers."""

def estimate_absolute_pose(
    points2D: ArrayLike,
    points3D: ArrayLike,
    camera: CameraLike,
    *,
    max_error_px: float = 4.0,
    confidence: float = 0.9999,
    min_trials: int = 0,
    max_trials: int = 10000,
    seed: int = 0,
    refine: bool = True,
) -> AbsolutePoseResult:
    """The pose cam_from_world from 2D (pixels, (N, 2)) - 3D ((N, 3)) correspondences by MSAC over P3P,
    refined on the inliers when refine."""

def triangulate(
    cams_from_world: Union[Sequence[PoseLike], ArrayLike],
    points2D: ArrayLike,
    cameras: Union[CameraLike, Sequence[CameraLike], None] = None,
    *,
    refine: bool = True,
) -> TriangulationResult:
    """Triangulates N points seen in V >= 2 views (points2D (V, N, 2): pixels with cameras, normalised
    coordinates without) by the DLT, then Gauss-Newton when refine."""
