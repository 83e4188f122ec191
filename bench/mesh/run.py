#!/usr/bin/env python3
"""Surfaces from dense clouds: Cairn's Poisson and Delaunay meshes against Open3D's Poisson and COLMAP's poisson_mesher
on the same cloud at the same depth, scored against the true surface, and Cairn's meshing + texturing time on a real scene.

- demo scenes (`cairn demo --seed S`: rendered photos with known geometry -> reconstruct -> dense -> mesh -> texture):
  each mesh is sampled uniformly (one point per (0.1 % of the extent)^2), mapped onto the truth by the demo's Sim(3)
  (report/demo.json), kept inside the scored region (radius 5 around the scene's centre, as the demo scores its cloud)
  and compared with truth/surface.ply (the rendered surface's samples there): Chamfer distance (mean of both ways'
  nearest-neighbour distances, each capped at 5 % of the extent) and precision / recall / F1 at 1 % of the extent.
  The anchors run on the workspace's dense/0/fused.ply: Open3D (`open3d-cpu`, pip) `create_from_point_cloud_poisson`
  at Cairn's default depth, its low-density vertices removed at the same trim as COLMAP's (density quantile, see
  o3d_poisson), and COLMAP 3.8's `poisson_mesher` (Debian's) with `--PoissonMeshing.depth` set to the same depth.
  Each tool's time is the wall time of one command that reads the cloud and writes the mesh.
  The texture: the demo textures its Poisson mesh from 3 photos in 4 and renders it into the 4th (PSNR over the
  pixels the mesh covers), against the same mesh's vertex colours rendered the same way.
- real scenes given with --workspace NAME=DIR (a workspace `cairn dense` wrote): `cairn mesh` (Poisson and Delaunay) and
  `cairn texture --hold-out-every 4` timed, with the held-out PSNR.

Usage (from the repository root, after `cargo build --release`):
  python3 bench/mesh/run.py [--cairn BIN] [--seeds 1 2 3] [--work DIR] [--workspace castle=/tmp/castle ...]
Timings are /usr/bin/time -v (wall, max RSS) with `uptime` before each: the machine is shared, compare within a run.
"""
import argparse
import json
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def timed(cmd, log):
    """Runs cmd under /usr/bin/time -v; returns (rc, wall s, max RSS MiB, uptime before)."""
    up = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"$ {' '.join(map(str, cmd))}\n  uptime before: {up}", flush=True)
    tv = log.with_suffix(".time")
    with open(log, "w") as f:
        rc = subprocess.run(["/usr/bin/time", "-v", "-o", str(tv)] + [str(c) for c in cmd], stdout=f,
                            stderr=subprocess.STDOUT).returncode
    t = tv.read_text() if tv.exists() else ""
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", t)
    wall = int(wall[1] or 0) * 3600 + int(wall[2]) * 60 + float(wall[3]) if wall else float("nan")
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", t)
    rss = int(rss[1]) / 1024 if rss else float("nan")
    print(f"  rc {rc}, wall {wall:.1f} s, max RSS {rss:.0f} MiB (log {log})", flush=True)
    if rc != 0:
        print(log.read_text()[-3000:], file=sys.stderr)
    return rc, wall, rss, up


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
             "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
             "double": "f8", "float64": "f8"}


def read_ply(path):
    """(vertices (N,3) float64, faces (M,3) int64 or None) of a binary little-endian or ASCII PLY."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    fmt = next(l.split()[1] for l in header if l.startswith("format"))
    elements = []
    for line in header:
        t = line.split()
        if t[:1] == ["element"]:
            elements.append([t[1], int(t[2]), []])
        elif t[:1] == ["property"]:
            elements[-1][2].append(("list", t[2], t[3], t[4]) if t[1] == "list" else (t[1], t[2]))
    body = data[end:]
    verts = faces = None
    if fmt == "ascii":
        lines = body.decode().split("\n")
        pos = 0
        for name, count, props in elements:
            rows = lines[pos:pos + count]
            pos += count
            if name == "vertex":
                names = [p[1] for p in props]
                arr = np.array([[float(v) for v in r.split()] for r in rows]).reshape(count, -1)
                verts = arr[:, [names.index(a) for a in "xyz"]]
            elif name == "face":
                faces = np.array([[int(v) for v in r.split()[1:4]] for r in rows], dtype=np.int64).reshape(-1, 3)
        return verts, faces
    off = 0
    for name, count, props in elements:
        if all(p[0] != "list" for p in props):
            dt = np.dtype([(p[1], "<" + PLY_TYPES[p[0]]) for p in props])
            arr = np.frombuffer(body, dtype=dt, count=count, offset=off)
            off += dt.itemsize * count
            if name == "vertex":
                verts = np.stack([arr[a].astype(np.float64) for a in "xyz"], axis=1)
            continue
        # A face element: assume triangles (count byte 3) when the list is the only property, as all these tools write.
        assert len(props) == 1 and props[0][0] == "list", props
        ct, it = "<" + PLY_TYPES[props[0][1]], "<" + PLY_TYPES[props[0][2]]
        dt = np.dtype([("n", ct), ("v", it, (3,))])
        arr = np.frombuffer(body, dtype=dt, count=count, offset=off)
        assert (arr["n"] == 3).all(), "non-triangle faces"
        off += dt.itemsize * count
        faces = arr["v"].astype(np.int64)
    return verts, faces


def sample_mesh(v, f, spacing, seed=0):
    """Uniform samples over the faces, about one per spacing^2."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = np.maximum(1, np.round(area / spacing ** 2)).astype(np.int64)
    rng = np.random.default_rng(seed)
    idx = np.repeat(np.arange(len(f)), n)
    u, w = rng.random(len(idx)), rng.random(len(idx))
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    return a[idx] + (b[idx] - a[idx]) * u[:, None] + (c[idx] - a[idx]) * w[:, None]


def score(samples, truth, extent):
    from scipy.spatial import cKDTree
    cap, tau = 0.05 * extent, 0.01 * extent
    d_acc = np.minimum(cKDTree(truth).query(samples, workers=-1)[0], cap) if len(samples) else np.array([cap])
    d_com = np.minimum(cKDTree(samples).query(truth, workers=-1)[0], cap) if len(samples) else np.full(len(truth), cap)
    p, r = float((d_acc <= tau).mean()), float((d_com <= tau).mean())
    return {"chamfer_pct": 100 * 0.5 * (d_acc.mean() + d_com.mean()) / extent, "precision": p, "recall": r,
            "f1": 2 * p * r / (p + r) if p + r else 0.0}


def edge_manifold(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum()), int((counts > 2).sum())


O3D_SCRIPT = """
import sys, numpy as np, open3d as o3d
src, dst, depth, trim_quantile = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
pcd = o3d.io.read_point_cloud(src)
mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
dens = np.asarray(dens)
if trim_quantile > 0:
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, trim_quantile))
o3d.io.write_triangle_mesh(dst, mesh)
"""


def demo_scene(seed, args):
    work = args.work / f"demo{seed}"
    rc, wall, rss, up = timed([args.cairn, "demo", "--out", work, "--seed", seed, "-q"], args.work / f"demo{seed}.log")
    if rc != 0:
        return None
    report = json.loads((work / "report/demo.json").read_text())
    d = report["dense"]
    s = d["surfaces"]
    extent = d["extent"]
    m = np.array(s["truth_from_estimate_4x4"])
    truth, _ = read_ply(work / "truth/surface.ply")
    dense = work / "dense/0"
    row = {"seed": seed, "points": d["report"]["num_points"], "extent": extent, "uptime": up, "meshes": {}}
    # The same cloud through each tool, each timed as one command that reads the cloud and writes the mesh.
    pdepth = args.depth
    runs = {
        "cairn poisson": [args.cairn, "mesh", "--workspace", work, "--method", "poisson", "--no-mesh-figures", "-q",
                          "--poisson-depth", pdepth],
        "cairn delaunay": [args.cairn, "mesh", "--workspace", work, "--method", "delaunay", "--no-mesh-figures", "-q"],
        "open3d poisson": [sys.executable, "-c", O3D_SCRIPT, dense / "fused.ply", work / "o3d-poisson.ply", pdepth,
                           args.o3d_trim_quantile],
        "colmap poisson_mesher": ["colmap", "poisson_mesher", "--input_path", dense / "fused.ply", "--output_path",
                                  work / "colmap-poisson.ply", "--PoissonMeshing.depth", pdepth],
    }
    outputs = {"cairn poisson": dense / "meshed-poisson.ply", "cairn delaunay": dense / "meshed-delaunay.ply",
               "open3d poisson": work / "o3d-poisson.ply", "colmap poisson_mesher": work / "colmap-poisson.ply"}
    for name, cmd in runs.items():
        rc, wall, rss, up = timed(cmd, work / (name.replace(" ", "_") + ".log"))
        if rc != 0:
            row["meshes"][name] = {"error": rc}
            continue
        v, f = read_ply(outputs[name])
        vt = v @ m[:3, :3].T + m[:3, 3]
        smp = sample_mesh(vt, f, 1e-3 * extent)
        smp = smp[smp[:, 0] ** 2 + smp[:, 1] ** 2 <= 25.0]
        boundary, nonmanifold = edge_manifold(f)
        row["meshes"][name] = {"wall_s": wall, "rss_mib": rss, "faces": len(f), "boundary_edges": boundary,
                               "non_manifold_edges": nonmanifold, **score(smp, truth, extent)}
    row["texture"] = s["texture"]["held_out"]
    row["demo_mesh_scores"] = {x["method"]: {"chamfer_pct": 100 * x["chamfer"]["chamfer"] / extent,
                                             "f1": x["scores"][1]["f1"]} for x in s["meshes"]}
    return row


def real_scene(name, ws, args):
    row = {"scene": name, "workspace": str(ws)}
    log = args.work / name
    log.mkdir(parents=True, exist_ok=True)
    for method in ["delaunay", "poisson"]:
        rc, wall, rss, up = timed([args.cairn, "mesh", "--workspace", ws, "--method", method, "-q"], log / f"mesh-{method}.log")
        rep = json.loads((Path(ws) / f"report/mesh-{method}.json").read_text()) if rc == 0 else {}
        row[f"mesh {method}"] = {"wall_s": wall, "rss_mib": rss, "uptime": up, "faces": rep.get("faces"),
                                 "points": rep.get("input_points"), "topology": rep.get("topology")}
        rc, wall, rss, up = timed([args.cairn, "texture", "--workspace", ws, "--mesh", method, "--hold-out-every", 4, "-q"],
                                  log / f"texture-{method}.log")
        rep = json.loads((Path(ws) / "report/texture.json").read_text()) if rc == 0 else {}
        row[f"texture {method}"] = {"wall_s": wall, "rss_mib": rss, "uptime": up, "held_out": rep.get("held_out"),
                                    "pages": rep.get("texture", {}).get("pages")}
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cairn", type=Path, default=ROOT / "target/release/cairn")
    ap.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 3])
    ap.add_argument("--depth", type=int, default=10, help="octree depth for all three Poisson tools (Cairn's default)")
    ap.add_argument("--o3d-trim-quantile", type=float, default=0.0,
                    help="Open3D: drop vertices below this density quantile (0: keep all, Open3D's default)")
    ap.add_argument("--workspace", action="append", default=[], help="NAME=DIR of a real scene's dense workspace")
    ap.add_argument("--work", type=Path, default=Path("/tmp/cairn-mesh-bench"))
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    results = {"demo": [], "real": []}
    for seed in args.seeds:
        r = demo_scene(seed, args)
        if r:
            results["demo"].append(r)
            print(json.dumps(r, indent=1), flush=True)
    for spec in args.workspace:
        name, ws = spec.split("=", 1)
        r = real_scene(name, Path(ws), args)
        results["real"].append(r)
        print(json.dumps(r, indent=1), flush=True)
    (args.work / "results.json").write_text(json.dumps(results, indent=1))
    for r in results["demo"]:
        print(f"\ndemo seed {r['seed']} ({r['points']} points):")
        print(f"| mesh | wall s | faces | Chamfer % extent | F1 @1 % | boundary / non-manifold edges |")
        print("|---|---|---|---|---|---|")
        for name, m in r["meshes"].items():
            if "error" in m:
                print(f"| {name} | failed ({m['error']}) |")
                continue
            print(f"| {name} | {m['wall_s']:.1f} | {m['faces']} | {m['chamfer_pct']:.3f} | {100 * m['f1']:.1f} | "
                  f"{m['boundary_edges']} / {m['non_manifold_edges']} |")
        t = r["texture"]
        if t:
            print(f"texture held-out PSNR {t['psnr_textured_db']:.2f} dB vs vertex colours {t['psnr_vertex_colors_db']:.2f} dB")
    print(f"\nresults: {args.work / 'results.json'}")


if __name__ == "__main__":
    main()
