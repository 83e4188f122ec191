"""Cairn: 3-D reconstruction on the CPU (structure from motion, multi-view stereo, meshes, radiance fields).

The native module ``cairn._cairn`` holds the work; this package re-exports it with the options classes.
"""

from ._cairn import *  # noqa: F401,F403
from ._cairn import __version__, CairnError  # noqa: F401
