#!/usr/bin/env python3
"""Global structure from motion against incremental, per dataset: Cairn's `cairn reconstruct --mapper global`
against its incremental mapper, and COLMAP 4.2.1's global mapper (pycolmap.global_mapping, GLOMAP) against
its incremental one, each pair on the same matches so that only mapping differs. Registered images, mapping
seconds, and where there is ground truth the relative-pose AUC and rotation errors from `cairn evaluate`.

Usage (from the repository root):  python3 bench/sfm/global.py [--no-colmap] [dataset ...]
  datasets: temple herzjesu castle unity (default: all; the table of bench/reconstruct/run.py, with the same
  intrinsics given and held fixed where the dataset has them). Needs `pip install pycolmap` (4.2.1).
  Cairn: `cairn reconstruct` as in bench/reconstruct/run.py, then its workspace copied twice and the same
  command run on each copy with `--mapper incremental` and `--mapper global` (the database's features,
  matches and verified pairs are re-used, so only mapping runs again, for both mappers alike); the
  "mapping" stage of report/summary.json is the mapping time.
  COLMAP: features and exhaustive matching once on CPU, the database copied, incremental_mapping on one copy
  and global_mapping on the other, each mapping call timed alone; the model with the most registered images
  is scored. --no-colmap leaves COLMAP out.
  Does not build: run `cargo build --release -p cairn` first. CAIRN_DATA overrides ../shared/data.
  Timings on a shared machine vary by about ±30 %: compare within a run (`uptime` is printed at the start
  and the end).
"""
import importlib.util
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

# The datasets, their intrinsics and ground truth, and the image subsets: bench/reconstruct/run.py's.
_spec = importlib.util.spec_from_file_location("bench_reconstruct_run", ROOT / "bench/reconstruct/run.py")
_run = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_run)
DATASETS = _run.DATASETS
image_folder = _run.image_folder


def evaluate(model_dir, gt):
    if gt is None:
        return None
    path, fmt = gt
    r = subprocess.run([str(CAIRN), "evaluate", "--model", str(model_dir), "--ground-truth", str(DATA / path),
                        "--format", fmt, "--json"], capture_output=True, text=True)
    if r.returncode != 0:
        print(f"cairn evaluate {model_dir} failed:\n{r.stderr}", flush=True)
        return None
    return json.loads(r.stdout)


def failed(seconds, why):
    return {"ok": False, "seconds": seconds, "mapping": float("nan"), "registered": 0, "eval": None, "why": why}


def run_cairn(name, images, work, mapper=None):
    """`cairn reconstruct` as bench/reconstruct/run.py's run_cairn; with `mapper`, in a copy of the
    incremental run's workspace (its database re-used) with `--mapper MAPPER`."""
    _, model, params, gt, _ = DATASETS[name]
    out = work / (f"cairn-{mapper}-{name}" if mapper else f"cairn-{name}")
    if mapper:
        # symlinks=True: `images` stays a link to the photos. The earlier run's models and report are
        # dropped so that nothing of it can be read as this run's.
        shutil.copytree(work / f"cairn-{name}", out, symlinks=True)
        for d in ("sparse", "report"):
            shutil.rmtree(out / d, ignore_errors=True)
    cmd = [str(CAIRN), "reconstruct", "--images", str(images), "--out", str(out), "--camera-model", model,
           "--single-camera"]
    if params:
        cmd += ["--camera-params", params]
    if mapper:
        cmd += ["--mapper", mapper]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "RUST_LOG": "warn"})
    seconds = time.perf_counter() - t
    if r.returncode != 0:
        print(f"[{name}] {' '.join(cmd)} failed (exit {r.returncode}):\n{r.stdout}{r.stderr}", flush=True)
        return failed(seconds, f"exit {r.returncode}")
    s = json.load(open(out / "report/summary.json"))
    stages = {st["name"]: st["seconds"] for st in s["stages"]}
    res = {"ok": True, "seconds": s["total_seconds"], "mapping": stages.get("mapping", float("nan")),
           "stages": stages, "registered": 0, "eval": None}
    if s["models"]:
        m = s["models"][0]
        res.update(registered=m["registered_images"], error_px=m["mean_reprojection_error_px"],
                   points=m["points"], eval=evaluate(out / "sparse/0", gt))
    return res


def colmap_best(recs, model_dir, gt, mapping, shared):
    """The model with the most registered images, written binary to `model_dir` and scored; "seconds" is
    features + matching (`shared`) + this mapping, as Cairn's total."""
    if not recs:
        return {"ok": True, "seconds": shared + mapping, "mapping": mapping, "registered": 0, "eval": None}
    _, best = max(recs.items(), key=lambda kv: kv[1].num_reg_images())
    model_dir.mkdir()
    best.write_binary(str(model_dir))
    return {"ok": True, "seconds": shared + mapping, "mapping": mapping,
            "registered": best.num_reg_images(), "error_px": best.compute_mean_reprojection_error(),
            "points": best.num_points3D(), "models": len(recs), "eval": evaluate(model_dir, gt)}


def run_colmap(name, images, work):
    """Features and exhaustive matching once (as bench/reconstruct/run.py's run_colmap), then incremental and
    global mapping each on its own copy of the database. Returns (incremental, global, stage seconds)."""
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
    prep = {"features": t1 - t0, "matching+verification": t2 - t1}
    # The global pipeline writes relative poses decomposed from the two-view geometries into its database:
    # each mapper gets its own copy.
    db_inc, db_glob = out / "database-incremental.db", out / "database-global.db"
    shutil.copy(db, db_inc)
    shutil.copy(db, db_glob)

    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = 0
    if params:
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
    sparse = out / "sparse-incremental"
    sparse.mkdir()
    t = time.perf_counter()
    try:
        recs = pycolmap.incremental_mapping(str(db_inc), str(images), str(sparse), options=opts)
        inc = colmap_best(recs, out / "best-incremental", gt, time.perf_counter() - t, t2 - t0)
    except Exception as e:  # noqa: BLE001 (a failed mapper is a failed row)
        print(f"[{name}] pycolmap.incremental_mapping failed: {e}", flush=True)
        inc = failed(t2 - t0 + time.perf_counter() - t, str(e))

    gopts = pycolmap.GlobalPipelineOptions()
    # The pipeline's seed is copied into its mapper's, which passes it on to rotation averaging, global
    # positioning and retriangulation (and turns off Ceres' parameter block ordering for determinism).
    gopts.random_seed = 0
    if params:
        # Every bundle adjustment of the global mapper (iterative BA, retriangulation's refinement, the
        # final one) takes mapper.bundle_adjustment; rotation averaging and global positioning leave the
        # intrinsics alone. The principal point is already fixed by default.
        ba = gopts.mapper.bundle_adjustment
        ba.refine_focal_length = False
        ba.refine_principal_point = False
        ba.refine_extra_params = False
    sparse = out / "sparse-global"
    sparse.mkdir()
    t = time.perf_counter()
    try:
        recs = pycolmap.global_mapping(str(db_glob), str(images), str(sparse), options=gopts)
        glob = colmap_best(recs, out / "best-global", gt, time.perf_counter() - t, t2 - t0)
    except Exception as e:  # noqa: BLE001
        print(f"[{name}] pycolmap.global_mapping failed: {e}", flush=True)
        glob = failed(t2 - t0 + time.perf_counter() - t, str(e))
    return inc, glob, prep


def detail(r, n):
    """One run in full, for the line printed as it goes."""
    if not r["ok"]:
        return f"FAILED ({r['why']}), {r['seconds']:.1f} s"
    s = f"{r['registered']}/{n}"
    if "error_px" in r:
        s += f", {r['error_px']:.3f} px, {r['points']} points"
    if r.get("eval"):
        a = r["eval"]["auc_pct"]
        s += f", AUC@1/3/5 = {a[0]:.1f} / {a[1]:.1f} / {a[2]:.1f}"
        s += f", rot med {r['eval']['rotation_error_median_deg']:.3f} deg"
    s += f", mapping {r['mapping']:.2f} s, total {r['seconds']:.1f} s"
    if r.get("stages"):
        s += "  stages " + json.dumps({k: round(v, 2) for k, v in r["stages"].items()})
    return s


def cell(r, n):
    if r is None:
        return "-"
    if not r["ok"]:
        return "failed"
    auc = f"{r['eval']['auc_pct'][0]:.1f}" if r.get("eval") else "-"
    return f"{r['registered']}/{n}, AUC@1 {auc}, mapping {r['mapping']:.2f} s"


def ratio(a, b):
    if a is None or b is None or not a["ok"] or not b["ok"] or not b["mapping"] > 0:
        return "-"
    return f"{a['mapping'] / b['mapping']:.2f}"


def uptime(when):
    r = subprocess.run(["uptime"], capture_output=True, text=True)
    print(f"uptime ({when}): {r.stdout.strip()}", flush=True)


def main():
    args = sys.argv[1:]
    colmap = True
    if "--no-colmap" in args:
        args.remove("--no-colmap")
        colmap = False
    names = args or list(DATASETS)
    unknown = [a for a in names if a not in DATASETS]
    if unknown:
        sys.exit(f"unknown dataset(s) {' '.join(unknown)}; known: {' '.join(DATASETS)}")
    if not CAIRN.exists():
        sys.exit(f"{CAIRN} not found: cargo build --release -p cairn")
    uptime("start")
    work = Path(tempfile.mkdtemp(prefix="cairn-sfm-global-"))
    rows = []
    for name in names:
        images = image_folder(name, work)
        n = sum(1 for p in images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        full = run_cairn(name, images, work)
        print(f"[{name}] cairn end to end   {detail(full, n)}", flush=True)
        # Both mappers on copies of that workspace: only mapping runs, and both read the database's
        # keypoints and the photos' colours alike (the first run had its colours from the features
        # stage, which a re-run skips).
        if full["ok"]:
            ci = run_cairn(name, images, work, "incremental")
            cg = run_cairn(name, images, work, "global")
        else:
            ci = cg = failed(0.0, "no workspace to copy")
        print(f"[{name}] cairn incremental  {detail(ci, n)}", flush=True)
        print(f"[{name}] cairn global       {detail(cg, n)}", flush=True)
        ki = kg = None
        if colmap:
            ki, kg, prep = run_colmap(name, images, work)
            prep = json.dumps({k: round(v, 2) for k, v in prep.items()})
            print(f"[{name}] colmap incremental {detail(ki, n)}  (shared {prep})", flush=True)
            print(f"[{name}] colmap global      {detail(kg, n)}", flush=True)
        rows.append((name, n, ki, kg, ci, cg))
    print()
    print("| data | images | COLMAP incremental | COLMAP global | Cairn incremental | Cairn global "
          "| Cairn global / Cairn incremental mapping time | Cairn global / COLMAP global mapping time |")
    print("|---|---|---|---|---|---|---|---|")
    for name, n, ki, kg, ci, cg in rows:
        print(f"| {name} | {n} | {cell(ki, n)} | {cell(kg, n)} | {cell(ci, n)} | {cell(cg, n)} "
              f"| {ratio(cg, ci)} | {ratio(cg, kg)} |")
    print(f"(outputs in {work})")
    uptime("end")


if __name__ == "__main__":
    main()
