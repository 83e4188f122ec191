#!/usr/bin/env python3
"""Checks that pycolmap loads models written by Cairn with the statistics Cairn reports.

Runs `cairn demo` (a synthetic scene) and `cairn model convert` of COLMAP's Unity Hall model, then loads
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
    ok = True
    for key, value in theirs.items():
        same = abs(ours[key] - value) <= 1e-9 * max(1.0, abs(value))
        ok &= same
        print(f"  {key:20s} cairn {ours[key]:<14} pycolmap {value:<14} {'ok' if same else 'DIFFERENT'}")
    return ok


def main():
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        cairn("demo", "--out", tmp / "demo")
        models = [tmp / "demo" / "sparse" / "0"]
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
