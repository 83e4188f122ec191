#!/usr/bin/env python3
"""COLMAP model IO: Cairn against pycolmap on the same model, same machine, same run.

Usage: python3 bench/model_io.py [MODEL_DIR] [REPEATS]
Default model: COLMAP's templeRing reconstruction in ../shared/data (47 images, 7597 points).
Installs pycolmap with pip if it is missing. Prints median seconds per operation and Cairn/pycolmap.
"""
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
DATA = pathlib.Path(os.environ.get("CAIRN_DATA", ROOT.parent / "shared" / "data"))
if not DATA.is_absolute():
    DATA = ROOT / DATA

try:
    import pycolmap
except ImportError:
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "pycolmap"], check=True)
    import pycolmap


def median_secs(repeats, f):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main():
    model = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else DATA / "colmap-reference/templeRing-pycolmap-4.2.1/bin"
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 15
    subprocess.run(["cargo", "build", "--quiet", "--release", "-p", "cairn-io", "--example", "model_io_bench"], cwd=ROOT, check=True)
    out = subprocess.run([str(ROOT / "target/release/examples/model_io_bench"), str(model), str(repeats)], check=True, capture_output=True, text=True).stdout
    ours = json.loads(out)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        rec = pycolmap.Reconstruction(str(model))
        (tmp / "t").mkdir()
        rec.write_text(str(tmp / "t"))
        (tmp / "b").mkdir()
        (tmp / "t2").mkdir()
        theirs = {
            "read_bin": median_secs(repeats, lambda: pycolmap.Reconstruction(str(model))),
            "write_bin": median_secs(repeats, lambda: rec.write_binary(str(tmp / "b"))),
            "read_text": median_secs(repeats, lambda: pycolmap.Reconstruction(str(tmp / "t"))),
            "write_text": median_secs(repeats, lambda: rec.write_text(str(tmp / "t2"))),
        }
    print(f"model {model} ({rec.num_reg_images()} images, {rec.num_points3D()} points), median of {repeats}, "
          f"pycolmap {pycolmap.__version__}, {platform.node()} {os.cpu_count()} cores")
    print(f"{'operation':12s} {'cairn ms':>10s} {'pycolmap ms':>12s} {'ratio':>7s}")
    for k in ["read_bin", "write_bin", "read_text", "write_text"]:
        print(f"{k:12s} {ours[k] * 1e3:10.2f} {theirs[k] * 1e3:12.2f} {ours[k] / theirs[k]:7.2f}")


if __name__ == "__main__":
    main()
