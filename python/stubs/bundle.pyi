# Stubs of cairn._cairn's bundle adjustment (python/src/bundle.rs), to merge into cairn/_cairn.pyi.
import os
from typing import Any, Optional, TypedDict, Union

import numpy as np
import numpy.typing as npt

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
