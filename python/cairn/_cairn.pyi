"""Type stubs of the native module ``cairn._cairn`` (the package ``cairn`` re-exports it)."""

import os
import pathlib
from typing import Any, Callable, Mapping, Optional, Sequence, TypedDict, Union

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike, NDArray

__version__: str

_Path = Union[str, os.PathLike[str]]
PathLike = _Path
_Progress = Optional[Callable[[str, int, int, Optional[str]], None]]

class CairnError(RuntimeError):
    """A Cairn stage failed or refused its input; the message names the file, record or option."""

class Rotation3:
    """A 3-D rotation, a unit quaternion stored (w, x, y, z)."""

    def __init__(self, quat_wxyz: Optional[Sequence[float]] = None, *, matrix: Optional[ArrayLike] = None) -> None: ...
    @staticmethod
    def from_angle_axis(angle_axis: ArrayLike) -> Rotation3: ...
    @property
    def quat_wxyz(self) -> NDArray[np.float64]: ...
    def matrix(self) -> NDArray[np.float64]: ...
    def angle_axis(self) -> NDArray[np.float64]: ...
    def angle_to_deg(self, other: Rotation3) -> float: ...
    def inverse(self) -> Rotation3: ...
    def __mul__(self, other: Union[Rotation3, ArrayLike]) -> Any: ...

class Rigid3:
    """A rigid transform ``b_from_a``: ``x_b = rotation * x_a + translation``."""

    def __init__(self, rotation: Union[Rotation3, ArrayLike, None] = None, translation: Optional[ArrayLike] = None) -> None: ...
    @staticmethod
    def from_matrix(matrix: ArrayLike) -> Rigid3: ...
    rotation: Rotation3
    translation: NDArray[np.float64]
    def matrix(self) -> NDArray[np.float64]: ...
    def inverse(self) -> Rigid3: ...
    def __mul__(self, other: Union[Rigid3, ArrayLike]) -> Any: ...

class Camera:
    """A camera in COLMAP's models and parameter order; one from ``Reconstruction.cameras`` is the model's."""

    def __init__(self, model: str, width: int, height: int, params: Sequence[float], camera_id: int = 1) -> None: ...
    @staticmethod
    def create(model: str, focal_length: float, width: int, height: int, camera_id: int = 1) -> Camera: ...
    @property
    def camera_id(self) -> int: ...
    @property
    def model(self) -> str: ...
    @property
    def model_id(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    params: NDArray[np.float64]
    @property
    def params_info(self) -> str: ...
    @property
    def focal_length(self) -> float: ...
    @property
    def principal_point(self) -> NDArray[np.float64]: ...
    def calibration_matrix(self) -> NDArray[np.float64]: ...
    def img_from_cam(self, points: ArrayLike) -> NDArray[np.float64]: ...
    def cam_from_img(self, pixels: ArrayLike) -> NDArray[np.float64]: ...

class Image:
    """An image of a model (a handle: setting ``cam_from_world`` changes the model)."""

    @property
    def image_id(self) -> int: ...
    @property
    def name(self) -> str: ...
    @property
    def camera_id(self) -> int: ...
    @property
    def camera(self) -> Camera: ...
    cam_from_world: Rigid3
    @property
    def registered(self) -> bool: ...
    @property
    def has_pose(self) -> bool: ...
    @property
    def points2D(self) -> NDArray[np.float64]: ...
    @property
    def point3D_ids(self) -> NDArray[np.int64]: ...
    @property
    def num_points2D(self) -> int: ...
    @property
    def num_points3D(self) -> int: ...
    def projection_center(self) -> NDArray[np.float64]: ...
    def viewing_direction(self) -> NDArray[np.float64]: ...
    def project(self, points: ArrayLike) -> NDArray[np.float64]: ...

class Point3D:
    """A 3-D point of a model (a handle: setting ``xyz`` or ``color`` changes the model)."""

    @property
    def point3D_id(self) -> int: ...
    xyz: NDArray[np.float64]
    color: NDArray[np.uint8]
    @property
    def error(self) -> float: ...
    @property
    def track(self) -> list[tuple[int, int]]: ...
    @property
    def track_length(self) -> int: ...

class ModelMap(Mapping[int, Any]):
    """A live read-only mapping from id to handle (``Reconstruction.cameras``, ``.images``, ``.points3D``)."""

    def __getitem__(self, id: int) -> Any: ...
    def __len__(self) -> int: ...
    def __iter__(self) -> Any: ...

class Reconstruction:
    """Cameras, images and 3-D points in COLMAP's text and binary formats."""

    def __init__(self, path: Optional[_Path] = None) -> None: ...
    def read(self, path: _Path) -> None: ...
    def read_text(self, path: _Path) -> None: ...
    def read_binary(self, path: _Path) -> None: ...
    def write(self, path: _Path, text: bool = False) -> None: ...
    def write_text(self, path: _Path) -> None: ...
    def write_binary(self, path: _Path) -> None: ...
    def export_ply(self, path: _Path) -> None: ...
    @property
    def cameras(self) -> Mapping[int, Camera]: ...
    @property
    def images(self) -> Mapping[int, Image]: ...
    @property
    def points3D(self) -> Mapping[int, Point3D]: ...
    def find_image_with_name(self, name: str) -> Optional[Image]: ...
    def reg_image_ids(self) -> list[int]: ...
    def num_cameras(self) -> int: ...
    def num_images(self) -> int: ...
    def num_reg_images(self) -> int: ...
    def num_points3D(self) -> int: ...
    def num_observations(self) -> int: ...
    def compute_mean_track_length(self) -> float: ...
    def compute_mean_observations_per_reg_image(self) -> float: ...
    def compute_mean_reprojection_error(self) -> float: ...
    def update_reprojection_errors(self) -> float: ...
    def stats(self) -> dict[str, float]: ...
    def summary(self) -> str: ...
    def add_camera(self, camera: Any) -> None: ...
    def add_image(self, name: str, camera_id: int, cam_from_world: Optional[Rigid3] = None, points2D: Optional[ArrayLike] = None, image_id: Optional[int] = None) -> int: ...
    def add_point3D(self, xyz: ArrayLike, track: Sequence[tuple[int, int]], color: Sequence[int] = ...) -> int: ...
    def delete_point3D(self, point3D_id: int) -> None: ...
    def register_image(self, image_id: int) -> None: ...
    def deregister_image(self, image_id: int) -> None: ...
    def points_xyz(self) -> NDArray[np.float64]:
        """(N, 3) view of the points' positions in the model's memory (writable, no copy)."""
    def points_color(self) -> NDArray[np.uint8]: ...
    def points_error(self) -> NDArray[np.float64]: ...
    def point_ids(self) -> NDArray[np.uint64]: ...
    def points_track_length(self) -> NDArray[np.int64]: ...
    def projection_centers(self) -> NDArray[np.float64]: ...

class Database:
    """A COLMAP database opened for reading (a missing file is a ``FileNotFoundError``)."""

    def __init__(self, path: _Path) -> None: ...
    @property
    def path(self) -> pathlib.Path: ...
    def cameras(self) -> list[tuple[int, Camera]]: ...
    def images(self) -> list[tuple[int, str, int]]: ...
    def read_keypoints(self, image_id: int) -> NDArray[np.float32]: ...
    def read_descriptors(self, image_id: int) -> NDArray[np.uint8]: ...
    def read_matches(self, image_id1: int, image_id2: int) -> NDArray[np.uint32]: ...
    def match_pairs(self) -> list[tuple[int, int, int]]: ...
    def two_view_geometry_pairs(self) -> list[tuple[int, int, int]]: ...
    def read_two_view_geometry(self, image_id1: int, image_id2: int) -> Optional[dict[str, Any]]: ...

class ReconstructOptions:
    """Options of ``reconstruct`` (defaults: ``cairn reconstruct``'s); keyword arguments set fields."""

    camera_model: Optional[str]
    camera_params: Optional[list[float]]
    single_camera: bool
    matcher: str
    overlap: int
    max_image_size: int
    max_num_features: int
    edge_threshold: float
    num_octaves: int
    max_models: int
    mapper: str
    threads: Optional[int]
    seed: int
    def __init__(self, **kwargs: Any) -> None: ...
    def validate(self) -> None: ...
    def to_dict(self) -> dict[str, Any]: ...

class DenseOptions:
    """Options of ``dense`` (defaults: ``cairn dense``'s)."""

    model: int
    max_image_size: int
    figures: bool
    threads: Optional[int]
    seed: int
    def __init__(self, **kwargs: Any) -> None: ...
    def validate(self) -> None: ...
    def to_dict(self) -> dict[str, Any]: ...

def extract_features(images_dir: _Path, database: _Path, options: Optional[ReconstructOptions] = None, progress: _Progress = None) -> dict[str, Any]: ...
def match_exhaustive(database: _Path, progress: _Progress = None) -> dict[str, Any]: ...
def match_sequential(database: _Path, overlap: int = 10, progress: _Progress = None) -> dict[str, Any]: ...
def verify(database: _Path, seed: int = 0, progress: _Progress = None) -> dict[str, Any]: ...
def reconstruct_native(images_dir: _Path, out: _Path, options: Optional[ReconstructOptions] = None, progress: _Progress = None) -> tuple[str, list[Reconstruction]]: ...
def dense_native(workspace: _Path, images_dir: Optional[_Path] = None, options: Optional[DenseOptions] = None, progress: _Progress = None) -> tuple[str, NDArray[np.float64], NDArray[np.uint8], NDArray[np.float32]]: ...
def evaluate_native(model: Union[Reconstruction, _Path], ground_truth: _Path, format: str, align: str = "centers") -> str: ...
def course_native(matches_dir: _Path, out: _Path, calibration: Optional[_Path] = None, num_images: Optional[int] = None, figures: bool = False, progress: _Progress = None) -> tuple[str, Reconstruction]: ...

def bundle_adjust(reconstruction: Reconstruction, *, max_iterations: int = 100, function_tolerance: float = 1e-6, loss: str = "trivial", loss_scale_px: float = 1.0, refine_focal_length: bool = True, refine_principal_point: bool = False, refine_extra_params: bool = True, fix_poses: bool = False, threads: Optional[int] = None) -> dict[str, Any]:
    """Bundle adjustment of the whole model in place (COLMAP's ``bundle_adjuster``)."""

# ---- geometry ----
# Stubs of cairn._cairn's estimators (python/src/geometry.rs), to merge into cairn/_cairn.pyi.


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

# ---- bundle ----
# Stubs of cairn._cairn's bundle adjustment (python/src/bundle.rs), to merge into cairn/_cairn.pyi.


class BalProblem:
    """A BAL problem in Cairn's conventions (cam_from_world, x right, y down, z forward; pixels relative
    to the principal point, y down)."""

    @property
    def num_cameras(self) -> int: ...
    @property
    def num_points(self) -> int: ...
    @property
    def num_observations(self) -> int: ...
    @property
    def cameras(self) -> np.ndarray:
        """(num_cameras, 9) float64: angle-axis of cam_from_world (3), translation (3), f, k1, k2."""
    @cameras.setter
    def cameras(self, value: npt.ArrayLike) -> None: ...
    @property
    def points(self) -> np.ndarray:
        """(num_points, 3) float64 world points."""
    @points.setter
    def points(self, value: npt.ArrayLike) -> None: ...
    @property
    def observations(self) -> np.ndarray:
        """(num_observations, 4) float64 rows: camera index, point index, x, y (y down)."""
    @property
    def camera_indices(self) -> np.ndarray:
        """(num_observations,) int64."""
    @property
    def point_indices(self) -> np.ndarray:
        """(num_observations,) int64."""
    def cost(self) -> float:
        """1/2 sum |r|^2 in px^2 over the observations in front of their camera."""
    def num_points_behind(self) -> int: ...
    def copy(self) -> "BalProblem": ...
    def __copy__(self) -> "BalProblem": ...
    def __deepcopy__(self, memo: Any) -> "BalProblem": ...

class BundleSummary(TypedDict):
    initial_cost: float
    final_cost: float
    num_iterations: int
    num_successful_steps: int
    num_unsuccessful_steps: int
    termination: str
    message: str
    usable: bool
    linear_solver: str
    num_residual_blocks: int
    num_invalid_observations: int
    num_camera_parameters: int
    num_point_parameters: int
    num_threads: int
    total_time_s: float
    iterations: list  # one dict per iteration: iteration, cost, cost_change, gradient_max_norm, ...
    report: str

def read_bal(path: Union[str, "os.PathLike[str]"]) -> BalProblem:
    """Reads a BAL problem file."""

def write_bal(path: Union[str, "os.PathLike[str]"], problem: BalProblem) -> None:
    """Writes a BAL problem file (atomically)."""

def bundle_adjust_bal(
    problem: BalProblem,
    *,
    linear_solver: str = "auto",
    loss: str = "none",
    max_iterations: int = 100,
    num_threads: int = 0,
    function_tolerance: Optional[float] = None,
    gradient_tolerance: Optional[float] = None,
    parameter_tolerance: Optional[float] = None,
) -> BundleSummary:
    """Refines problem in place by Levenberg-Marquardt (Schur complement), as `cairn ba`."""

# ---- nerf ----
# Stubs of cairn._cairn's radiance-field functions (python/src/nerf.rs), to merge into cairn/_cairn.pyi.
# Users call them through cairn.nerf (python/cairn/nerf.py): train, render, evaluate.


Progress = Callable[[str, int, int, Optional[str]], Any]

class TrainReport(TypedDict):
    steps: int
    trained_seconds: float
    budget_reached: bool
    interrupted: bool
    loss: float
    psnr: float
    validation_psnr: Optional[float]
    checkpoint: pathlib.Path
    out: pathlib.Path
    resumed_from_step: Optional[int]

class FrameScore(TypedDict):
    name: str
    psnr: float
    ssim: float

class EvaluateReport(TypedDict):
    mean_psnr: float
    mean_ssim: float
    frames: list[FrameScore]
    render_seconds: float

def nerf_train(
    data: PathLike,
    out: PathLike,
    *,
    model: str = "hash",
    format: Optional[str] = None,
    sampler: Optional[str] = None,
    preset: str = "course",
    steps: Optional[int] = None,
    time_budget_min: Optional[float] = None,
    resume: bool = False,
    seed: int = 0,
    downscale: int = 1,
    holdout_every: int = 8,
    batch_rays: Optional[int] = None,
    samples_per_step: Optional[int] = None,
    n_coarse: Optional[int] = None,
    n_fine: Optional[int] = None,
    shared_field: bool = False,
    lr: Optional[float] = None,
    lr_decay_steps: Optional[int] = None,
    near: Optional[float] = None,
    far: Optional[float] = None,
    cone_angle: Optional[float] = None,
    cascades: Optional[int] = None,
    fixed_background: bool = False,
    val_every: Optional[int] = None,
    ckpt_every: Optional[int] = None,
    precrop_steps: int = 0,
    snapshot_every_min: float = 0.0,
    workers: Optional[int] = None,
    threads: Optional[int] = None,
    progress: Optional[Progress] = None,
) -> TrainReport:
    """Trains a radiance field on the dataset in data into out, as `cairn nerf train`."""

def nerf_render(
    checkpoint: PathLike,
    cameras: Union[tuple, Sequence[tuple], PathLike, None] = None,
    *,
    data: Optional[PathLike] = None,
    format: Optional[str] = None,
    holdout_every: int = 8,
    downscale: Optional[int] = None,
    n_coarse: Optional[int] = None,
    n_fine: Optional[int] = None,
    threads: Optional[int] = None,
    progress: Optional[Progress] = None,
) -> Union[np.ndarray, list[np.ndarray]]:
    """Renders (H, W, 3) float32 images of a trained field: one (camera, cam_from_world) pair gives one
    array; pairs, a transforms file or a dataset's held-out views (data) give a list."""

def nerf_evaluate(
    checkpoint: PathLike,
    data: Optional[PathLike] = None,
    *,
    cameras: Optional[PathLike] = None,
    format: Optional[str] = None,
    holdout_every: int = 8,
    downscale: Optional[int] = None,
    n_coarse: Optional[int] = None,
    n_fine: Optional[int] = None,
    threads: Optional[int] = None,
    progress: Optional[Progress] = None,
) -> EvaluateReport:
    """Renders and scores (PSNR, SSIM) the held-out views of data that have an image."""
