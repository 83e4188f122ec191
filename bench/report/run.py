#!/usr/bin/env python3
"""The HTML report's size and speed in a real browser: for each workspace, `cairn report` (the page's size, the time to
write it) and the page in headless Chromium with software GL (`scripts/check_report.py --bench`: time to the first full
frame after the page starts loading, and the frame time while turning the view, all points and the moving prefix).

Workspaces are given as NAME=DIR (a folder Cairn wrote), or made here with --make:
  templering  `cairn reconstruct` on middlebury-templeRing (47 photos, the sparse model)
  castle      `cairn reconstruct --dense` on sceaux-castle (11 photos of 3072x2304, the dense cloud)
Usage (from the repository root, after `cargo build --release`):
  python3 bench/report/run.py [--cairn BIN] [--work DIR] [--make templering castle] [--workspace NAME=DIR ...]
The machine is shared: `uptime` is printed with each figure.
"""
import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("CAIRN_DATA", ROOT.parent / "shared" / "data"))
MAKE = {
    "templering": lambda bin, out: [bin, "reconstruct", "--images", DATA / "middlebury-templeRing", "--out", out],
    "castle": lambda bin, out: [bin, "reconstruct", "--images", DATA / "sceaux-castle" / "images", "--out", out, "--dense"],
}


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def run(cmd):
    print("$", " ".join(map(str, cmd)), flush=True)
    t = time.time()
    subprocess.run(list(map(str, cmd)), check=True)
    return time.time() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cairn", default=str(ROOT / "target" / "release" / "cairn"))
    ap.add_argument("--work", default="/tmp/report-bench")
    ap.add_argument("--make", nargs="*", default=[], choices=sorted(MAKE))
    ap.add_argument("--workspace", action="append", default=[], help="NAME=DIR")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    spaces = [tuple(w.split("=", 1)) for w in a.workspace]
    for name in a.make:
        out = work / name
        if not (out / "report" / "summary.json").is_file() or (name == "castle" and not (out / "dense/0/fused.ply").is_file()):
            run(MAKE[name](a.cairn, out))
        spaces.append((name, str(out)))
    rows = []
    for name, d in spaces:
        load = uptime()
        write_s = run([a.cairn, "--quiet", "report", d])
        page = Path(d) / "report" / "index.html"
        bench = work / f"{name}-browser.json"
        shot = work / f"{name}-screenshot.png"
        run([sys.executable, ROOT / "scripts" / "check_report.py", page, "--bench", bench, "--screenshot", shot])
        b = json.loads(bench.read_text())
        rows.append(dict(name=name, mb=page.stat().st_size / 1e6, write_s=write_s, load=load, **b))
    print()
    print("| workspace | points | cameras | page MB | write s | first frame ms | frame ms (all points) | frame ms (moving) | uptime |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['points']:,} | {r['cameras']} | {r['mb']:.2f} | {r['write_s']:.1f} | "
              f"{r['first_frame_ms']:.0f} | {r['frame_ms_full']:.0f} | {r['frame_ms_interactive']:.0f} | {r['load'].split('load average:')[-1].strip()} |")


if __name__ == "__main__":
    main()
