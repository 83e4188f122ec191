"""Shared fixtures: the real datasets beside the repository (``$CAIRN_DATA``, default ``../shared/data``).

As for the Rust tests, a missing dataset skips its tests, except when ``CAIRN_REQUIRE_DATA=1`` (CI), where
it fails them.
"""

import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def data_root() -> pathlib.Path:
    root = pathlib.Path(os.environ.get("CAIRN_DATA", REPO.parent / "shared" / "data"))
    return root if root.is_absolute() else REPO / root


def dataset(name: str) -> pathlib.Path:
    path = data_root() / name
    if not path.exists():
        message = f"dataset {name} not found under {data_root()}"
        if os.environ.get("CAIRN_REQUIRE_DATA") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture
def temple_model() -> pathlib.Path:
    """COLMAP 4.2.1's templeRing model (47 images, 7597 points), binary."""
    return dataset("colmap-reference/templeRing-pycolmap-4.2.1/bin")


@pytest.fixture
def temple_images() -> pathlib.Path:
    return dataset("middlebury-templeRing")


@pytest.fixture
def unity_hall() -> pathlib.Path:
    return dataset("unity-hall")


# templeRing's intrinsics (Middlebury's K; every photo shares it).
TEMPLE_K = [1520.4, 1525.9, 302.32, 246.87]
