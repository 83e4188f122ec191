# Stubs of cairn._cairn's radiance-field functions (python/src/nerf.rs), to merge into cairn/_cairn.pyi.
# Users call them through cairn.nerf (python/cairn/nerf.py): train, render, evaluate.
import os
import pathlib
from typing import Any, Callable, Optional, Sequence, TypedDict, Union

import numpy as np

PathLike = Union[str, "os.PathLike[str]"]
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
