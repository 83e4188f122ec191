#!/usr/bin/env python3
"""Photos to a sparse model, end to end (features + matching + verification + mapping): Cairn's
`cairn reconstruct` against COLMAP 4.2.1 (pycolmap, CPU) on the same images in one run, with the same
intrinsics given and held fixed where the dataset has them. Both models are scored by `cairn evaluate`
against the ground truth (Sim(3) on the camera centres, rotation errors, relative-pose AUC).

Usage (from the repository root):  python3 bench/reconstruct/run.py [--baseline BIN] [--no-colmap] [dataset ...]
  datasets: temple herzjesu castle unity (default: all). Needs `pip install pycolmap` (4.2.1).
  --baseline BIN also runs another build of `cairn` (an earlier commit's) on the same images in the same run,
  for before/after figures; --no-colmap leaves COLMAP out.
  CAIRN_DATA overrides ../shared/data. Timings on a shared machine vary by about ±30 %: compare within a run.
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# COLMAP logs every image and registration through glog: warnings and errors only.
os.environ.setdefault("GLOG_minloglevel", "1")

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("CAIRN_DATA", ROOT.parent / "shared/data"))
CAIRN = ROOT / "target/release/cairn"

# name: (image folder, camera model, params or None, ground truth (path, format) or None, image subset)
DATASETS = {
    "temple": ("middlebury-templeRing", "PINHOLE", "1520.4,1525.9,302.32,246.87",
               ("middlebury-templeRing/templeR_par.txt", "middlebury"), None),
    "herzjesu": ("strecha-herzjesu-P8/images", "PINHOLE", "2759.48,2764.16,1520.69,1006.81",
                 ("strecha-herzjesu-P8/gt_dense_cameras", "strecha"), None),
    "castle": ("sceaux-castle/images", "SIMPLE_RADIAL", None, None, None),
    "unity": ("unity-hall", "PINHOLE",
              "531.122155322710,531.541737503901,407.192550839899,313.308715048366", None,
              [f"{i}.png" for i in range(1, 6)]),
}


def image_folder(name, work):
    folder, _, _, _, subset = DATASETS[name]
    src = DATA / folder
    if subset is None:
        return src
    dst = work / f"{name}-images"
    dst.mkdir(exist_ok=True)
    for f in subset:
        shutil.copy(src / f, dst / f)
    return dst


def evaluate(model_dir, gt):
    if gt is None:
        return None
    path, fmt = gt
    r = subprocess.run([str(CAIRN), "evaluate", "--model", str(model_dir), "--ground-truth", str(DATA / path),
                        "--format", fmt, "--json"], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def run_cairn(name, images, work, binary=CAIRN, tag="cairn"):
    _, model, params, gt, _ = DATASETS[name]
    out = work / f"{tag}-{name}"
    cmd = [str(binary), "reconstruct", "--images", str(images), "--out", str(out), "--camera-model", model,
           "--single-camera"]
    if params:
        cmd += ["--camera-params", params]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "RUST_LOG": "warn"})
    seconds = time.perf_counter() - t
    if r.returncode != 0:
        print(r.stdout, r.stderr)
        return {"seconds": seconds, "registered": 0, "error_px": float("nan"), "eval": None}
    s = json.load(open(out / "report/summary.json"))
    m = s["models"][0]
    return {"seconds": seconds, "registered": m["registered_images"], "error_px": m["mean_reprojection_error_px"],
            "points": m["points"], "stages": {st["name"]: st["seconds"] for st in s["stages"]},
            "eval": evaluate(out / "sparse/0", gt)}


def run_colmap(name, images, work):
    import pycolmap
    _, model, params, gt, _ = DATASETS[name]
    out = work / f"colmap-{name}"
    out.mkdir()
    db = out / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = model
    if params:
        reader.camera_params = params
    t0 = time.perf_counter()
    pycolmap.extract_features(str(db), str(images), camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              device=pycolmap.Device.cpu)
    t1 = time.perf_counter()
    pycolmap.match_exhaustive(str(db), device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = 0
    if params:
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
    sparse = out / "sparse"
    sparse.mkdir()
    recs = pycolmap.incremental_mapping(str(db), str(images), str(sparse), options=opts)
    t3 = time.perf_counter()
    if not recs:
        return {"seconds": t3 - t0, "registered": 0, "error_px": float("nan"), "eval": None}
    best_id, best = max(recs.items(), key=lambda kv: kv[1].num_reg_images())
    model_dir = out / "best"
    model_dir.mkdir()
    best.write_binary(str(model_dir))
    return {"seconds": t3 - t0, "registered": best.num_reg_images(), "error_px": best.compute_mean_reprojection_error(),
            "points": best.num_points3D(),
            "stages": {"features": t1 - t0, "matching+verification": t2 - t1, "mapping": t3 - t2},
            "eval": evaluate(model_dir, gt)}


def fmt(r, n):
    s = f"{r['registered']}/{n}, {r['error_px']:.3f} px"
    if r.get("eval"):
        a = r["eval"]["auc_pct"]
        s += f", AUC@1/3/5 = {a[0]:.1f} / {a[1]:.1f} / {a[2]:.1f}"
        s += f", rot med {r['eval']['rotation_error_median_deg']:.3f} deg"
    return s + f", {r['seconds']:.1f} s"


def stages(r):
    return json.dumps({k: round(v, 2) for k, v in r.get("stages", {}).items()})


def main():
    args = sys.argv[1:]
    baseline, colmap = None, True
    if "--baseline" in args:
        i = args.index("--baseline")
        baseline = Path(args[i + 1]).resolve()
        del args[i:i + 2]
    if "--no-colmap" in args:
        args.remove("--no-colmap")
        colmap = False
    names = args or list(DATASETS)
    subprocess.run(["cargo", "build", "-q", "--release", "-p", "cairn"], cwd=ROOT, check=True)
    work = Path(tempfile.mkdtemp(prefix="cairn-reconstruct-"))
    rows = []
    for name in names:
        images = image_folder(name, work)
        n = sum(1 for p in images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        b = None
        if baseline:
            b = run_cairn(name, images, work, baseline, "baseline")
            print(f"[{name}] baseline {fmt(b, n)}  stages {stages(b)}", flush=True)
        c = run_cairn(name, images, work)
        print(f"[{name}] cairn  {fmt(c, n)}  stages {stages(c)}", flush=True)
        k = None
        if colmap:
            k = run_colmap(name, images, work)
            print(f"[{name}] colmap {fmt(k, n)}  stages {stages(k)}", flush=True)
        rows.append((name, n, c, k, b))
    print()
    print("| data | COLMAP 4.2.1 | baseline | Cairn | Cairn / COLMAP time | Cairn / baseline time |")
    print("|---|---|---|---|---|---|")
    for name, n, c, k, b in rows:
        ratio = lambda x: f"{c['seconds'] / x['seconds']:.2f}" if x else "-"
        print(f"| {name} | {fmt(k, n) if k else '-'} | {fmt(b, n) if b else '-'} | {fmt(c, n)} | {ratio(k)} | {ratio(b)} |")
    print(f"(outputs in {work})")


if __name__ == "__main__":
    main()
