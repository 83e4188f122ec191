"""Cairn: 3-D reconstruction on the CPU — structure from motion, multi-view stereo, meshes, radiance fields.

The model classes mirror pycolmap (``Reconstruction``, ``Camera``, ``Image``, ``Point3D``, ``Rigid3``) and
read and write COLMAP's text and binary models; bulk data comes as NumPy arrays, the points as views of the
model's own memory. The stages (``extract_features``, ``match_exhaustive``, ``verify``, ``reconstruct``,
``dense``, ``evaluate``) write COLMAP workspaces as the ``cairn`` command does. Errors are exceptions with
the message the command prints: ``ValueError`` for a bad option (naming it), ``FileNotFoundError``,
``KeyboardInterrupt`` when Ctrl-C stopped the work, and ``CairnError`` for everything else.
"""

from ._cairn import (  # noqa: F401
    CairnError,
    Camera,
    Database,
    DenseOptions,
    Image,
    Point3D,
    Reconstruction,
    ReconstructOptions,
    Rigid3,
    Rotation3,
    BalProblem,
    __version__,
    bundle_adjust,
    bundle_adjust_bal,
    estimate_absolute_pose,
    estimate_essential,
    estimate_fundamental,
    estimate_homography,
    read_bal,
    triangulate,
    write_bal,
    extract_features,
    match_exhaustive,
    match_sequential,
    verify,
)
import collections.abc as _abc

from . import _cairn, nerf  # noqa: F401

# The model's id -> handle views behave as read-only mappings (isinstance, ``dict(m)``, ``m.items()``).
_abc.Mapping.register(_cairn.ModelMap)
from ._report import Report  # noqa: F401
from .pipeline import CourseResult, DenseResult, ReconstructResult, course, dense, evaluate, reconstruct  # noqa: F401
