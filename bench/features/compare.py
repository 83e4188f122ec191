#!/usr/bin/env python3
"""Cairn vs COLMAP (pycolmap, CPU SIFT) vs OpenCV SIFT on the Oxford affine sequences, in one run.

For img1 -> img2..img6 of graf, boat and bikes: the putative matches (mutual nearest neighbour, Lowe ratio
0.8 on the L2 distance of unit descriptors, the same numpy matcher for all three) within 3 px of the
ground-truth homography, and the SIFT time per image (decoding excluded). Also the repeatability: the share
of img1 keypoints mapped inside imgN that have an imgN keypoint within 2 px.

Timing on a shared machine: the three run one after the other on each image (OpenCV, COLMAP, Cairn), so a
change of load hits all three alike. OpenCV: the fastest of 3 calls; Cairn: the fastest of 3 timed runs after
one untimed run in its process (`oxford --one`); COLMAP: one call (it is 5-20x slower, and is timed only for
reference).

Usage (from the repository root):  python3 bench/features/compare.py [--seqs graf boat bikes]
It creates bench/features/.venv (with the system site packages, for pycolmap) and installs the pinned
OpenCV from PyPI into it on first use, builds Cairn's example, then prints the tables and time ratios.
"""
import argparse, json, os, subprocess, sys, tempfile, time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# The build folder cargo uses (CARGO_TARGET_DIR when set).
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
VENV = ROOT / "bench/features/.venv"
OPENCV = "opencv-python-headless==4.12.0.88"


def ensure_venv():
    py = VENV / "bin/python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(VENV)], check=True)
    if subprocess.run([str(py), "-c", "import cv2"], capture_output=True).returncode != 0:
        subprocess.run([str(py), "-m", "pip", "install", "-q", OPENCV], check=True)
    return py


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seqs", nargs="+", default=["graf", "boat", "bikes"])
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data/oxford-affine"))
    ap.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--dump", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if not a.inner:
        py = ensure_venv()
        dump = tempfile.mkdtemp(prefix="cairn-features-bench-")
        subprocess.run(["cargo", "build", "-q", "-p", "cairn-features", "--release", "--example", "oxford"],
                       cwd=ROOT, check=True)
        os.execv(str(py), [str(py), __file__, "--inner", "--dump", dump, "--data", a.data, "--seqs", *a.seqs])
    run(a)


def match(d1, d2, ratio=0.8):
    import numpy as np
    d1 = d1.astype(np.float32); d2 = d2.astype(np.float32)
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), 1e-12)
    d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), 1e-12)
    s = d1 @ d2.T
    dist = np.sqrt(np.maximum(2.0 - 2.0 * s, 0.0))
    part = np.partition(dist, 1, axis=1)
    j = dist.argmin(axis=1)
    ok = part[:, 0] < ratio * part[:, 1]
    i_back = dist.argmin(axis=0)
    partc = np.partition(dist, 1, axis=0)
    okc = partc[0] < ratio * partc[1]
    i = np.arange(len(d1))
    keep = ok & (i_back[j] == i) & okc[j]
    return i[keep], j[keep]


def project(h, xy):
    import numpy as np
    p = np.c_[xy, np.ones(len(xy))] @ h.T
    return p[:, :2] / p[:, 2:3]


def run(a):
    import numpy as np
    import cv2
    import pycolmap
    dump = Path(a.dump)
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = 1
    colmap = pycolmap.Sift(opts, device=pycolmap.Device.cpu)
    cv = cv2.SIFT_create()
    rows = []
    for seq in a.seqs:
        d = Path(a.data) / seq
        ext = "ppm" if (d / "img1.ppm").exists() else "pgm"
        feats = {"cairn": [], "colmap": [], "opencv": []}
        times = {"cairn": [], "colmap": [], "opencv": []}
        for n in range(1, 7):
            grey = cv2.imread(str(d / f"img{n}.{ext}"), cv2.IMREAD_GRAYSCALE)
            best = float("inf")
            for _ in range(3):
                t = time.perf_counter(); kp, desc = cv.detectAndCompute(grey, None); best = min(best, 1e3 * (time.perf_counter() - t))
            times["opencv"].append(best)
            feats["opencv"].append((np.array([k.pt for k in kp], np.float64).reshape(-1, 2), desc))
            g = np.ascontiguousarray(grey.astype(np.float32) / 255.0)
            t = time.perf_counter(); kc, dc = colmap.extract(g); times["colmap"].append(1e3 * (time.perf_counter() - t))
            feats["colmap"].append((kc[:, :2].astype(np.float64) - 0.5, dc))
            prefix = dump / f"{seq}_img{n}"
            subprocess.run([str(TARGET / "release/examples/oxford"), "--one", str(d / f"img{n}.{ext}"), str(prefix)],
                           cwd=ROOT, check=True)
            kx = np.fromfile(dump / f"{seq}_img{n}.kp", np.float32).reshape(-1, 2).astype(np.float64) - 0.5
            dx = np.fromfile(dump / f"{seq}_img{n}.desc", np.uint8).reshape(-1, 128)
            feats["cairn"].append((kx, dx))
            times["cairn"].append(float((dump / f"{seq}_img{n}.ms").read_text()))
        for name in feats:
            counts, reps = [], []
            k1, d1 = feats[name][0]
            for n in range(2, 7):
                h = np.loadtxt(d / f"H1to{n}p")
                kn, dn = feats[name][n - 1]
                i, j = match(d1, dn)
                err = np.linalg.norm(project(h, k1[i]) - kn[j], axis=1)
                counts.append(int((err <= 3.0).sum()))
                # Repeatability (position only).
                p = project(h, k1)
                shape = cv2.imread(str(d / f"img{n}.{ext}"), cv2.IMREAD_GRAYSCALE).shape
                inside = (p[:, 0] > 0) & (p[:, 1] > 0) & (p[:, 0] < shape[1] - 1) & (p[:, 1] < shape[0] - 1)
                pin = p[inside]
                if len(pin) and len(kn):
                    dmin = np.concatenate([
                        np.sqrt(((pin[c:c + 1000, None, :] - kn[None, :, :]) ** 2).sum(-1)).min(1)
                        for c in range(0, len(pin), 1000)])
                    reps.append(float((dmin <= 2.0).mean()))
                else:
                    reps.append(0.0)
            rows.append((seq, name, counts, reps, float(np.median(times[name])),
                         [len(f[0]) for f in feats[name]]))
    print(f"{'seq':6} {'method':7} {'correct matches 1->2..6':34} {'repeatability 1->2..6':36} {'ms/img':>7}  keypoints")
    for seq, name, counts, reps, ms, nk in rows:
        print(f"{seq:6} {name:7} {' '.join(f'{c:5d}' for c in counts):34} "
              f"{' '.join(f'{r:.2f}' for r in reps):36} {ms:7.0f}  {nk}")
    print()
    print("Cairn / anchor (correct matches per pair; time per image):")
    for seq in a.seqs:
        r = {name: (c, ms) for s, name, c, _, ms, _ in rows if s == seq}
        for anchor in ("colmap", "opencv"):
            ratios = " ".join(f"{x / max(y, 1):.2f}" for x, y in zip(r["cairn"][0], r[anchor][0]))
            print(f"  {seq:6} vs {anchor:7} matches {ratios}   time {r['cairn'][1] / r[anchor][1]:.2f}x")


if __name__ == "__main__":
    main()
