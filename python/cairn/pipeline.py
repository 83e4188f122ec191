"""The pipeline's stages as functions: photos to models, dense clouds, and evaluation against ground truth.

Each stage writes a COLMAP workspace exactly as the ``cairn`` command does (so that a rerun reuses what it
holds), runs without the GIL, reports progress to ``progress(stage, done, total, message)`` when given, and
stops cleanly on Ctrl-C (``KeyboardInterrupt``), keeping the work finished so far.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Optional, Union

import numpy as np

from . import _cairn
from ._cairn import DenseOptions, ReconstructOptions, Reconstruction
from ._report import Report

PathLike = Union[str, "os.PathLike[str]"]
ProgressCallback = Callable[[str, int, int, Optional[str]], None]


@dataclass
class ReconstructResult:
    """What ``reconstruct`` made: the models (largest first) and the run's report (``report/summary.json``)."""

    reconstructions: list[Reconstruction]
    report: Report


def reconstruct(
    images_dir: PathLike,
    out: PathLike,
    options: Optional[ReconstructOptions] = None,
    progress: Optional[ProgressCallback] = None,
) -> ReconstructResult:
    """Photos in ``images_dir`` to COLMAP models in the workspace ``out`` (``database.db``, ``sparse/K``,
    ``report/``), as ``cairn reconstruct --images IMAGES_DIR --out OUT``."""
    text, models = _cairn.reconstruct_native(os.fspath(images_dir), os.fspath(out), options, progress)
    return ReconstructResult(reconstructions=list(models), report=Report.from_json(text))


@dataclass
class DenseResult:
    """The fused dense cloud (also ``dense/K/fused.ply``) and the stage's report (``report/dense.json``)."""

    points: np.ndarray
    colors: np.ndarray
    normals: np.ndarray
    report: Report


def dense(
    workspace: PathLike,
    options: Optional[DenseOptions] = None,
    images_dir: Optional[PathLike] = None,
    progress: Optional[ProgressCallback] = None,
) -> DenseResult:
    """Multi-view stereo on a ``reconstruct`` workspace: undistortion, PatchMatch depth and normal maps and
    their fusion, in COLMAP's dense layout ``dense/K``, as ``cairn dense --workspace WORKSPACE``."""
    text, points, colors, normals = _cairn.dense_native(
        os.fspath(workspace), None if images_dir is None else os.fspath(images_dir), options, progress
    )
    return DenseResult(points=points, colors=colors, normals=normals, report=Report.from_json(text))


def evaluate(
    model: Union[Reconstruction, PathLike],
    ground_truth: PathLike,
    format: str,
    align: str = "centers",
) -> Report:
    """A model (a ``Reconstruction`` or a model folder) against ground-truth cameras (``format``:
    "middlebury", "strecha" or "colmap"): rotation and centre errors and the AUC of relative pose errors
    at 1, 2, 5 and 10 degrees (``auc_pct``), as ``cairn evaluate``."""
    if not isinstance(model, Reconstruction):
        model = os.fspath(model)
    return Report.from_json(_cairn.evaluate_native(model, os.fspath(ground_truth), format, align))


@dataclass
class CourseResult:
    """The course route's model and the mapper's summary (``report/summary.json``)."""

    reconstruction: Reconstruction
    report: Report


def course(
    matches_dir: PathLike,
    out: PathLike,
    calibration: Optional[PathLike] = None,
    num_images: Optional[int] = None,
    figures: bool = False,
    progress: Optional[ProgressCallback] = None,
) -> CourseResult:
    """The course route: calibrated images with precomputed matches (``matching1.txt``, ...; K in
    ``calibration``, by default ``MATCHES_DIR/calibration.txt``) mapped into the workspace ``out``, as
    ``cairn sfm``."""
    text, model = _cairn.course_native(
        os.fspath(matches_dir),
        os.fspath(out),
        None if calibration is None else os.fspath(calibration),
        num_images,
        figures,
        progress,
    )
    return CourseResult(reconstruction=model, report=Report.from_json(text))
