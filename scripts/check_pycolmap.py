#!/usr/bin/env python3
"""Checks that pycolmap loads models written by Cairn with the statistics Cairn reports.

Runs `cairn demo --keypoints` (a synthetic scene) and `cairn model convert` of COLMAP's Unity Hall model, then loads
each written model (binary and text) with pycolmap and compares cameras, registered images, points,
observations and mean track length with `cairn model stats --json`. Needs `pip install pycolmap`.
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import pycolmap

ROOT = pathlib.Path(__file__).resolve().parent.parent
DATA = pathlib.Path(os.environ.get("CAIRN_DATA", ROOT.parent / "shared" / "data"))
if not DATA.is_absolute():
    DATA = ROOT / DATA


def cairn(*args):
    cmd = ["cargo", "run", "--quiet", "--release", "--", *map(str, args)]
    return subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout


def mean_error_projected_by_pycolmap(rec):
    """Mean over points of the mean reprojection error of their track, with pycolmap's own projection."""
    import numpy as np

    per_point = []
    for point in rec.points3D.values():
        errs = []
        for el in point.track.elements:
            image = rec.images[el.image_id]
            px = image.project_point(point.xyz)
            errs.append(np.inf if px is None else float(np.linalg.norm(px - image.points2D[el.point2D_idx].xy)))
        per_point.append(sum(errs) / len(errs))
    return sum(per_point) / len(per_point)


def check(model_dir):
    ours = json.loads(cairn("model", "stats", "--json", model_dir))
    rec = pycolmap.Reconstruction(str(model_dir))
    theirs = {
        "cameras": rec.num_cameras(),
        "registered_images": rec.num_reg_images(),
        "points": rec.num_points3D(),
        "observations": rec.compute_num_observations(),
        "mean_track_length": rec.compute_mean_track_length(),
    }
    # Recomputed by pycolmap from the poses, intrinsics and keypoints Cairn wrote: checks the camera model's
    # parameters and the pose convention, not just the counts.
    theirs["mean_reprojection_error_px"] = rec.compute_mean_reprojection_error()
    theirs["projected_by_pycolmap_px"] = mean_error_projected_by_pycolmap(rec)
    ok = True
    for key, value in theirs.items():
        mine = ours["mean_reprojection_error_px" if key == "projected_by_pycolmap_px" else key]
        tol = 1e-6 if key.endswith("_px") else 1e-9
        same = abs(mine - value) <= tol * max(1.0, abs(value))
        ok &= same
        print(f"  {key:28s} cairn {mine:<20.15g} pycolmap {value:<20.15g} {'ok' if same else 'DIFFERENT'}")
    for cam_id, cam in rec.cameras.items():
        print(f"  camera {cam_id}: {cam.model.name} {cam.width}x{cam.height} {list(cam.params)}")
    return ok


def main():
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        models = []
        for model in ["SIMPLE_RADIAL", "OPENCV", "OPENCV_FISHEYE", "FULL_OPENCV"]:
            out = tmp / f"demo-{model}"
            cairn("demo", "--keypoints", "--out", out, "--camera-model", model, "--cameras", "8", "--points", "500")
            models.append(out / "sparse" / "0")
        unity = DATA / "colmap-reference" / "unity-hall-colmap-3.8" / "bin"
        if unity.is_dir():
            for fmt in ["bin", "text"]:
                cairn("model", "convert", unity, tmp / f"unity-{fmt}", "--to", fmt)
                models.append(tmp / f"unity-{fmt}")
        elif os.environ.get("CAIRN_REQUIRE_DATA") == "1":
            sys.exit(f"missing dataset {unity}")
        for m in models:
            print(f"{m.relative_to(tmp)} (pycolmap {pycolmap.__version__}):")
            ok &= check(m)
    print("pycolmap agrees with Cairn" if ok else "pycolmap DISAGREES with Cairn")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
