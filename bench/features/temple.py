#!/usr/bin/env python3
"""Exhaustive matching + geometric verification of the 47 templeRing images: Cairn vs COLMAP's
`match_exhaustive` (pycolmap 4.2.1, CPU) in the same run, then COLMAP's incremental mapper on the database
Cairn wrote (does COLMAP read it, and how many images does it register?).

Usage (from the repository root):  python3 bench/features/temple.py
"""
import os, re, subprocess, tempfile, time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# The build folder cargo uses (CARGO_TARGET_DIR when set).
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
IMAGES = ROOT.parent / "shared/data/middlebury-templeRing"


def main():
    import pycolmap
    out = Path(tempfile.mkdtemp(prefix="cairn-temple-"))
    subprocess.run(["cargo", "build", "-q", "-p", "cairn-pipeline", "--release", "--example", "colmap_db"],
                   cwd=ROOT, check=True)
    cairn_db = out / "cairn.db"
    r = subprocess.run([str(TARGET / "release/examples/colmap_db"), str(IMAGES), str(cairn_db)],
                       capture_output=True, text=True, check=True)
    print(r.stdout.strip())
    cairn_extract = float(re.search(r"features: .* ([0-9.]+) s \(", r.stdout).group(1))
    cairn_match = float(re.search(r"match \+ verify: ([0-9.]+) s", r.stdout).group(1))

    colmap_db = out / "colmap.db"
    eo = pycolmap.FeatureExtractionOptions()
    t = time.perf_counter()
    pycolmap.extract_features(str(colmap_db), str(IMAGES), extraction_options=eo, device=pycolmap.Device.cpu)
    colmap_extract = time.perf_counter() - t
    t = time.perf_counter()
    pycolmap.match_exhaustive(str(colmap_db), device=pycolmap.Device.cpu)
    colmap_match = time.perf_counter() - t
    db = pycolmap.Database.open(str(colmap_db)) if hasattr(pycolmap.Database, "open") else pycolmap.Database(str(colmap_db))
    print(f"colmap: extract {colmap_extract:.2f} s, match_exhaustive (match + verify) {colmap_match:.2f} s")
    print(f"extraction: Cairn {cairn_extract:.2f} s, COLMAP {colmap_extract:.2f} s, ratio {cairn_extract / colmap_extract:.2f}")
    print(f"match + verify: Cairn {cairn_match:.2f} s, COLMAP {colmap_match:.2f} s, ratio {cairn_match / colmap_match:.2f}")
    del db

    sparse = out / "sparse"
    sparse.mkdir()
    t = time.perf_counter()
    recs = pycolmap.incremental_mapping(str(cairn_db), str(IMAGES), str(sparse))
    best = max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None
    print(f"COLMAP mapper on Cairn's database: {len(recs)} model(s), "
          f"{best.num_reg_images() if best else 0}/47 images registered, "
          f"{best.num_points3D() if best else 0} points, mean reprojection error "
          f"{best.compute_mean_reprojection_error() if best else float('nan'):.3f} px, {time.perf_counter() - t:.1f} s")
    print(f"(files in {out})")


if __name__ == "__main__":
    main()
