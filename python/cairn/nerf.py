"""Radiance fields: train on posed images, render novel views, score held-out views.

``train`` runs what ``cairn nerf train`` runs, with the same defaults; ``render`` and ``evaluate`` what
``cairn nerf render`` does, returning the images as NumPy arrays instead of writing PNG files. The work
runs natively without the GIL; Ctrl-C (or an exception raised by ``progress``) stops training between two
steps after the checkpoint is written, and the exception is raised once it has been::

    from cairn import nerf

    report = nerf.train("data/lego", "out/lego", time_budget_min=5, downscale=4)
    image = nerf.render(report["checkpoint"], (camera, cam_from_world))   # (H, W, 3) float32
    scores = nerf.evaluate(report["checkpoint"], "data/lego")              # held-out PSNR / SSIM

A camera is any form ``cairn.estimate_essential`` accepts (a 3x3 K, ``(model, width, height, params)``,
an object with ``.model``, ``.width``, ``.height``, ``.params``); a pose ``cam_from_world`` a (3, 4)
``[R | t]``, a ``(rotation_wxyz, translation)`` tuple, a dict with ``rotation`` and ``translation``, or an
object with ``.matrix()``.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np

from . import _cairn

PathLike = Union[str, "os.PathLike[str]"]
Progress = Callable[[str, int, int, Optional[str]], Any]

__all__ = ["train", "render", "evaluate"]


def train(
    data: PathLike,
    out: PathLike,
    model: str = "hash",
    time_budget_min: Optional[float] = None,
    steps: Optional[int] = None,
    seed: int = 0,
    progress: Optional[Progress] = None,
    resume: bool = False,
    **options: Any,
) -> "_cairn.TrainReport":
    """Trains a radiance field on the dataset in ``data`` (Blender ``transforms_*.json``, LLFF
    ``poses_bounds.npy`` or a COLMAP model with images; the format is detected, or ``format=``) into the
    folder ``out``: ``config.json``, ``checkpoint.bin``, ``val/step_N.png``, ``progress.csv``.

    ``model``: ``"hash"`` (Instant-NGP's hash grid, the default) or ``"vanilla"`` (NeRF's MLP).
    ``steps``: train up to this step (default 200 000, as ``cairn nerf train``); ``time_budget_min``: stop
    cleanly after this many minutes. ``resume``: continue from ``out/checkpoint.bin``. ``progress``:
    called as ``progress(stage, done, total, message)`` (``done`` is the step); an exception it raises
    stops training and is raised here once the checkpoint is written.

    Other options (the names of ``cairn nerf train``'s flags): ``format``, ``sampler`` (``"occupancy"`` /
    ``"hierarchical"``), ``preset`` (``"course"`` / ``"paper"``), ``downscale`` (1), ``holdout_every`` (8),
    ``batch_rays``, ``samples_per_step``, ``n_coarse``, ``n_fine``, ``shared_field``, ``lr``,
    ``lr_decay_steps``, ``near``, ``far``, ``cone_angle``, ``cascades``, ``fixed_background``,
    ``val_every``, ``ckpt_every``, ``precrop_steps``, ``snapshot_every_min``, ``workers``, ``threads``.

    Returns the report: ``steps`` (the last step trained), ``trained_seconds``, ``psnr`` (moving average of
    the batches, dB), ``validation_psnr`` (the last validation render's, or None), ``loss``,
    ``checkpoint`` (its path, a pathlib.Path), ``interrupted``, ``budget_reached``, ``resumed_from_step``, ``out``.
    """
    return _cairn.nerf_train(
        os.fspath(data),
        os.fspath(out),
        model=model,
        time_budget_min=time_budget_min,
        steps=steps,
        seed=seed,
        progress=progress,
        resume=resume,
        **options,
    )


def render(
    checkpoint: PathLike,
    cameras: Union[Sequence[tuple], tuple, PathLike, None] = None,
    *,
    data: Optional[PathLike] = None,
    progress: Optional[Progress] = None,
    **options: Any,
) -> Union[np.ndarray, list]:
    """Renders views of the field in ``checkpoint`` (a ``checkpoint.bin``) as (H, W, 3) float32 RGB arrays
    in [0, 1].

    ``cameras``: one ``(camera, cam_from_world)`` pair (returns one array), a sequence of pairs, or the
    path of a Blender-style transforms file (returns a list); or, instead, ``data``: a dataset folder whose
    held-out views are rendered (a Blender scene's ``transforms_test.json``, every ``holdout_every``-th
    image of LLFF/COLMAP data, as training held them out). Options: ``format``, ``holdout_every`` (8),
    ``downscale`` (default: the training one, for ``data`` and transforms files), ``n_coarse``,
    ``n_fine`` (samples per ray; default: the training ones), ``threads``.
    """
    if cameras is not None and isinstance(cameras, (str, os.PathLike)):
        cameras = os.fspath(cameras)
    return _cairn.nerf_render(
        os.fspath(checkpoint),
        cameras,
        data=None if data is None else os.fspath(data),
        progress=progress,
        **options,
    )


def evaluate(
    checkpoint: PathLike,
    data: Optional[PathLike] = None,
    *,
    cameras: Optional[PathLike] = None,
    progress: Optional[Progress] = None,
    **options: Any,
) -> "_cairn.EvaluateReport":
    """Renders the held-out views of ``data`` (or the views of the transforms file ``cameras``) that have
    an image and scores them against it, as ``cairn nerf render`` does.

    Returns ``mean_psnr`` (dB), ``mean_ssim``, ``frames`` (a list of ``{"name", "psnr", "ssim"}``) and
    ``render_seconds``. Options as for ``render``.
    """
    return _cairn.nerf_evaluate(
        os.fspath(checkpoint),
        None if data is None else os.fspath(data),
        cameras=None if cameras is None else os.fspath(cameras),
        progress=progress,
        **options,
    )
