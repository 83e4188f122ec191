#!/usr/bin/env python3
"""Reading a COLMAP model and its points as an array from Python: Cairn's package against pycolmap's, same
model, same machine, same run.

Usage: python3 bench/python/read_model.py [MODEL_DIR] [REPEATS]
Default model: COLMAP 4.2.1's templeRing reconstruction in ../shared/data (47 images, 7597 points, binary).
Needs `pip install ./python` and pycolmap. Prints the median seconds of each operation and Cairn/pycolmap.
"""

import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import time

import numpy as np
import pycolmap

import cairn

ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = pathlib.Path(os.environ.get("CAIRN_DATA", ROOT.parent / "shared" / "data"))
if not DATA.is_absolute():
    DATA = ROOT / DATA


def median_secs(repeats, f):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main():
    model = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else DATA / "colmap-reference/templeRing-pycolmap-4.2.1/bin"
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 21

    def cairn_read():
        return cairn.Reconstruction(model)

    def pycolmap_read():
        return pycolmap.Reconstruction(str(model))

    def cairn_points(rec):
        return rec.points_xyz()

    def pycolmap_points(rec):
        return np.array([p.xyz for p in rec.points3D.values()])

    ours, theirs = cairn_read(), pycolmap_read()
    assert np.allclose(np.sort(cairn_points(ours), axis=0), np.sort(pycolmap_points(theirs), axis=0))
    rows = [
        ("read", median_secs(repeats, cairn_read), median_secs(repeats, pycolmap_read)),
        ("points3D as an (N, 3) array", median_secs(repeats, lambda: cairn_points(ours)), median_secs(repeats, lambda: pycolmap_points(theirs))),
        ("read + points3D array", median_secs(repeats, lambda: cairn_points(cairn_read())), median_secs(repeats, lambda: pycolmap_points(pycolmap_read()))),
    ]
    load = os.getloadavg()
    print(f"model {model} ({ours.num_images()} images, {ours.num_points3D()} points), {repeats} repeats, "
          f"load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, {platform.processor() or platform.machine()}, "
          f"pycolmap {pycolmap.__version__}")
    print(f"{'operation':32} {'cairn s':>10} {'pycolmap s':>11} {'ratio':>7}")
    for name, a, b in rows:
        print(f"{name:32} {a:10.5f} {b:11.5f} {a / b:7.3f}")
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(json.dumps({"commit": commit, "rows": [{"op": n, "cairn_s": a, "pycolmap_s": b, "ratio": a / b} for n, a, b in rows]}))


if __name__ == "__main__":
    main()
