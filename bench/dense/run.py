#!/usr/bin/env python3
"""Photos to a dense cloud: `cairn reconstruct` (known K, held fixed) then `cairn dense` at its defaults, per scene, and
checks of what the dense stage wrote in COLMAP's layout (OUT/dense/0):

- sparse truth: each observation of a 3-D point seen in >= 3 images, against the geometric depth map at that pixel;
  the share whose map value is within 1 % of the point's depth in that camera (the goal is >= 95 %), and the share with any value;
- the fused cloud (points, per-stage times of report/dense.json) and a view of it from the first image's camera
  (z-buffer, 2 px splats) in WORK/scene/cloud_view.png;
- with --colmap, COLMAP 3.8 (Debian's, installed with apt-get if missing) reads the workspace: `stereo_fusion` on Cairn's
  depth/normal maps (its point count against Cairn's) and `poisson_mesher` on Cairn's fused.ply.

Usage (from the repository root):
  python3 bench/dense/run.py [--cairn BIN] [--data DIR] [--scenes templeRing castle ...] [--work DIR]
                             [--dense-max-image-size N] [--colmap]
Timings are /usr/bin/time -v (wall, max RSS) with `uptime` before each: the machine is shared, compare within a run.
"""
import argparse
import json
import os
import re
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
# scene: (image folder, where K is: a 3x3 K.txt or Middlebury's par file)
SCENES = {
    "herzjesu-P8": ("strecha-herzjesu-P8/images", "strecha-herzjesu-P8/images/K.txt"),
    "entry-P10": ("strecha-entry-P10/images", "strecha-entry-P10/images/K.txt"),
    "castle": ("sceaux-castle/images", "sceaux-castle/images/K.txt"),
    "templeRing": ("middlebury-templeRing", "middlebury-templeRing/templeR_par.txt"),
}


def pinhole_params(path):
    """fx,fy,cx,cy from a 3x3 K.txt, or from the first camera of a Middlebury par file (K is shared)."""
    text = path.read_text().split()
    k = [float(v) for v in (text[2:11] if path.name.endswith("_par.txt") else text[:9])]
    return f"{k[0]},{k[4]},{k[2]},{k[5]}"


def timed(cmd, log):
    """Runs cmd under /usr/bin/time -v; returns (rc, wall s, max RSS MiB, uptime before)."""
    up = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"$ {' '.join(map(str, cmd))}\n  uptime before: {up}", flush=True)
    tv = log.with_suffix(".time")
    with open(log, "w") as f:
        rc = subprocess.run(["/usr/bin/time", "-v", "-o", str(tv)] + [str(c) for c in cmd], stdout=f,
                            stderr=subprocess.STDOUT).returncode
    t = tv.read_text() if tv.exists() else ""  # empty when time itself was killed
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", t)
    wall = int(wall[1] or 0) * 3600 + int(wall[2]) * 60 + float(wall[3]) if wall else float("nan")
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", t)
    rss = int(rss[1]) / 1024 if rss else float("nan")
    rc = rc or (0 if wall == wall else -1)
    print(f"  rc {rc}, wall {wall:.1f} s, max RSS {rss:.0f} MiB (log {log})", flush=True)
    if rc != 0:
        print("  " + "\n  ".join(log.read_text().splitlines()[-15:]))
    return rc, wall, rss, up


def read_array(path):
    """COLMAP's dense array: `width&height&channels&` then little-endian f32, row-major (one plane per channel)."""
    data = path.read_bytes()
    parts = data.split(b"&", 3)
    w, h, c = (int(p) for p in parts[:3])
    a = np.frombuffer(parts[3], dtype="<f4", count=w * h * c)
    return a.reshape(c, h, w)[0] if c == 1 else a.reshape(c, h, w)


def read_ply(path):
    """A binary little-endian PLY's vertex (and face count): a structured array named by the header's properties."""
    with open(path, "rb") as f:
        header = []
        while (line := f.readline().decode("ascii").strip()) != "end_header":
            header.append(line)
        body = f.read()
    assert "format binary_little_endian 1.0" in header, header[:3]
    types = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1", "int": "<i4", "uint": "<u4"}
    counts, props, elem = {}, [], None
    for w in map(str.split, header):
        if w[0] == "element":
            elem, counts[w[1]] = w[1], int(w[2])
        elif w[0] == "property" and elem == "vertex":
            props.append((w[-1], types[w[1]]))
    n, faces = counts.get("vertex", 0), counts.get("face", 0)
    return np.frombuffer(body, dtype=np.dtype(props), count=n), faces


def cameras(rec):
    """image name -> (image, 3x4 cam_from_world, camera), in name order."""
    out = {}
    for img in sorted(rec.images.values(), key=lambda i: i.name):
        pose = img.cam_from_world() if callable(img.cam_from_world) else img.cam_from_world
        out[img.name] = (img, pose.matrix(), rec.cameras[img.camera_id])
    return out


def sparse_truth(dense, rec, kind="geometric"):
    """Share of observations (points with a track of >= 3 images) whose depth map holds a value within 1 % of the point's
    depth, and the share with any value; also the worst image's share."""
    by_id = {img.image_id: (img, m, cam) for img, m, cam in cameras(rec).values()}
    obs = {}  # image id -> list of (x, y, z)
    for p in rec.points3D.values():
        elems = p.track.elements
        if len({e.image_id for e in elems}) < 3:
            continue
        for e in elems:
            img, m, _ = by_id[e.image_id]
            x, y = img.points2D[e.point2D_idx].xy
            obs.setdefault(e.image_id, []).append((x, y, m[2, :3] @ p.xyz + m[2, 3]))
    total = within = valued = 0
    worst = (1.0, "-")
    for iid, o in obs.items():
        img, _, cam = by_id[iid]
        depth = read_array(dense / "stereo/depth_maps" / f"{img.name}.{kind}.bin")
        o = np.array(o)
        sx, sy = depth.shape[1] / cam.width, depth.shape[0] / cam.height  # 1 unless the maps were shrunk further
        col = np.clip(np.rint(o[:, 0] * sx - 0.5).astype(int), 0, depth.shape[1] - 1)
        row = np.clip(np.rint(o[:, 1] * sy - 0.5).astype(int), 0, depth.shape[0] - 1)
        d, z = depth[row, col], o[:, 2]
        ok = (d > 0) & (np.abs(d - z) <= 0.01 * z)
        total, within, valued = total + len(z), within + ok.sum(), valued + (d > 0).sum()
        worst = min(worst, (ok.mean(), img.name))
    return within / max(total, 1), valued / max(total, 1), total, worst


def write_png(path, rgb):
    """An 8-bit RGB PNG with the standard library alone (no Pillow here)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\0" + rgb[r].tobytes() for r in range(h))
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def cloud_view(ply, rec, png, splat=2):
    """fused.ply seen from the first image's camera: nearest point wins, splat x splat pixels, grey background."""
    v, _ = read_ply(ply)
    name, (_, m, cam) = next(iter(cameras(rec).items()))
    xyz = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64) @ m[:, :3].T + m[:, 3]
    fx, fy, cx, cy = cam.params[:4]
    keep = xyz[:, 2] > 1e-9
    xyz, rgb = xyz[keep], np.stack([v["red"], v["green"], v["blue"]], 1)[keep]
    u, w = fx * xyz[:, 0] / xyz[:, 2] + cx, fy * xyz[:, 1] / xyz[:, 2] + cy
    W, H = cam.width, cam.height
    zbuf, img = np.full(H * W, np.inf), np.full((H * W, 3), 64, np.uint8)
    order = np.argsort(-xyz[:, 2])  # far to near: later (nearer) writes win
    for dy in range(splat):
        for dx in range(splat):
            c, r = np.floor(u - 0.5).astype(int) + dx, np.floor(w - 0.5).astype(int) + dy
            ok = (c >= 0) & (c < W) & (r >= 0) & (r < H)
            idx, o = (r * W + c)[order][ok[order]], order[ok[order]]
            nearer = xyz[o, 2] < zbuf[idx]
            idx, o = idx[nearer], o[nearer]
            zbuf[idx], img[idx] = xyz[o, 2], rgb[o]
    write_png(png, img.reshape(H, W, 3))
    return name, int(np.isfinite(zbuf).sum())


def colmap(dense, work, cairn_points):
    """COLMAP 3.8 reads the workspace: stereo_fusion on the maps, poisson_mesher on Cairn's fused.ply."""
    def run(tool, tag, args):
        rc, wall, rss, up = timed(["colmap", tool] + args + ["--output_path", work / f"{tag}.ply"], work / f"{tag}.log")
        r = {"rc": rc, "wall_s": wall, "max_rss_mib": rss, "uptime": up}
        if rc:
            return {**r, "error": errors(work / f"{tag}.log")}
        v, faces = read_ply(work / f"{tag}.ply")
        return {**r, "points": len(v), "faces": faces, "log": re.findall(r"Value Range: .*", (work / f"{tag}.log").read_text())}
    fusion = ["--workspace_path", dense, "--workspace_format", "COLMAP", "--input_type", "geometric"]
    # COLMAP's defaults, then its min_num_pixels set to Cairn's min_num_views (3): COLMAP's 5 is the main option apart.
    out = {"fusion": run("stereo_fusion", "colmap_fused", fusion),
           "fusion_min3": run("stereo_fusion", "colmap_fused_min3", fusion + ["--StereoFusion.min_num_pixels", "3"])}
    for f in (out["fusion"], out["fusion_min3"]):
        if "points" in f:
            f["ratio"] = f["points"] / max(cairn_points, 1)
            f["within_20pct"] = abs(f["ratio"] - 1) <= 0.2
    # Poisson at COLMAP's defaults; when its trim (10) removes every vertex (the density values of a thin cloud stay
    # below it: the log's "Value Range"), once more with trim 5 to show the surface it built from Cairn's points.
    out["poisson"] = run("poisson_mesher", "meshed-poisson", ["--input_path", dense / "fused.ply"])
    if out["poisson"].get("points") == 0:
        out["poisson_trim5"] = run("poisson_mesher", "meshed-poisson-trim5",
                                   ["--input_path", dense / "fused.ply", "--PoissonMeshing.trim", "5"])
    return out


def errors(log):
    """glog's warning/error/fatal lines (W/E/F) and the last lines of a failed COLMAP run."""
    lines = log.read_text(errors="replace").splitlines()
    return [l for l in lines if re.match(r"[WEF]\d{4} ", l)][-10:] + lines[-5:]


def run_cairn(name, work, images, kfile, args, r):
    """`cairn reconstruct` (K given, fixed) then `cairn dense` at the defaults, timed; returns the first failing rc or 0."""
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    cmd = [args.cairn, "-q", "reconstruct", "--images", images, "--out", work, "--camera-model", "PINHOLE",
           "--camera-params", pinhole_params(args.data / kfile), "--single-camera"]
    rc, r["reconstruct_s"], r["reconstruct_rss_mib"], r["reconstruct_uptime"] = timed(cmd, args.work / f"{name}-reconstruct.log")
    if rc:
        return rc
    cmd = [args.cairn, "-q", "dense", "--workspace", work]
    if args.dense_max_image_size is not None:
        cmd += ["--dense-max-image-size", args.dense_max_image_size]
    rc, r["dense_s"], r["dense_rss_mib"], r["dense_uptime"] = timed(cmd, args.work / f"{name}-dense.log")
    return rc


def run_scene(name, args):
    folder, kfile = SCENES[name]
    work, images = args.work / name, args.data / folder
    n = sum(1 for p in images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    r = {"scene": name, "images": n}
    if not args.reuse and run_cairn(name, work, images, kfile, args, r):
        return r
    import pycolmap
    dense = work / "dense/0"
    rec = pycolmap.Reconstruction(str(dense / "sparse"))
    r["registered"] = rec.num_reg_images()
    report = json.loads((work / "report/dense.json").read_text())
    r["report"] = report
    first = next(iter(cameras(rec).values()))[0]
    r["map_size"] = "x".join(map(str, read_array(dense / "stereo/depth_maps" / f"{first.name}.geometric.bin").shape[::-1]))
    r["fused"] = len(read_ply(dense / "fused.ply")[0])
    r["within"], r["valued"], r["observations"], r["worst"] = sparse_truth(dense, rec)
    r["photometric_within"] = sparse_truth(dense, rec, "photometric")[0]
    r["view_image"], r["view_pixels"] = cloud_view(dense / "fused.ply", rec, work / "cloud_view.png")
    print(f"[{name}] {r['registered']}/{n} registered, maps {r['map_size']}, fused {r['fused']}, sparse truth: "
          f"{100 * r['within']:.1f} % within 1 % (photometric {100 * r['photometric_within']:.1f} %), "
          f"{100 * r['valued']:.1f} % with a value, of {r['observations']} observations; worst image "
          f"{r['worst'][1]} {100 * r['worst'][0]:.1f} %; view {work / 'cloud_view.png'} ({r['view_pixels']} px)", flush=True)
    if args.colmap:
        r["colmap"] = colmap(dense, work, r["fused"])
        print(f"[{name}] colmap: {json.dumps(r['colmap'])}", flush=True)
    return r


def stage_times(report):
    return ", ".join(f"{s['stage']} {s['seconds']:.1f}" for s in report.get("stages", []))


def table(rows):
    pct = lambda r, k: f"{100 * r[k]:.1f} %" if k in r else "-"
    num = lambda r, k, f="{:.0f}": f.format(r[k]) if k in r else "-"
    out = ["| scene | images | depth-map size | fused points | dense wall s | max RSS MiB | sparse truth within 1 % "
           "| with a value | dense stages (s) | COLMAP fusion points (/ Cairn's): defaults; min_num_pixels 3 | COLMAP Poisson V / F |", "|" + "---|" * 11]
    for r in rows:
        c = r.get("colmap", {})
        p = c.get("poisson_trim5", c.get("poisson", {}))
        fus = lambda f: f"{f['points']} ({f['ratio']:.2f})" if "points" in f else ("error" if f else "-")
        cf = f"{fus(c.get('fusion', {}))}; {fus(c.get('fusion_min3', {}))}" if c else "-"
        cp = f"{p['points']} / {p['faces']}" if "points" in p else ("error" if p else "-")
        cp += " (trim 5; 0 / 0 at trim 10)" if "poisson_trim5" in c else ""
        out.append(f"| {r['scene']} | {r.get('registered', 0)}/{r['images']} | {r.get('map_size', '-')} | {num(r, 'fused')} "
                   f"| {num(r, 'dense_s', '{:.1f}')} | {num(r, 'dense_rss_mib')} | {pct(r, 'within')} | {pct(r, 'valued')} "
                   f"| {stage_times(r.get('report', {}))} | {cf} | {cp} |")
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cairn", type=Path, default=ROOT / "target/release/cairn")
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("CAIRN_DATA", ROOT.parent / "shared/data")))
    ap.add_argument("--scenes", nargs="+", choices=list(SCENES), default=list(SCENES))
    ap.add_argument("--work", type=Path, default=Path("/tmp/cairn-dense-bench"))
    ap.add_argument("--dense-max-image-size", type=int)
    ap.add_argument("--reuse", action="store_true", help="checks only, on the workspaces an earlier run left in --work")
    ap.add_argument("--colmap", action="store_true", help="COLMAP 3.8 reads the dense workspace (apt-get install colmap)")
    args = ap.parse_args()
    args.cairn, args.data = args.cairn.resolve(), (ROOT / args.data if not args.data.is_absolute() else args.data)
    args.work.mkdir(parents=True, exist_ok=True)
    if args.colmap:
        if not shutil.which("colmap"):
            subprocess.run(["apt-get", "install", "-y", "colmap"], check=True, env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
        print(subprocess.run(["colmap", "-h"], capture_output=True, text=True).stdout.splitlines()[0], flush=True)
    rows = [run_scene(name, args) for name in args.scenes]
    (args.work / "results.json").write_text(json.dumps(rows, indent=1, default=str))
    text = table(rows)
    print("\n" + text)
    (args.work / "results.md").write_text(text + "\n")
    print(f"(outputs in {args.work})")


if __name__ == "__main__":
    main()
