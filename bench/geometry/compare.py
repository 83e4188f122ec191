#!/usr/bin/env python3
"""Per-problem accuracy of Cairn against PoseLib (or OpenCV) (no timing): for each chosen estimator and outlier level,
each problem's error for both, which of the two is closer, and the median and mean over the problems.

usage: compare.py PROBLEMS CAIRN_RESULTS [--kinds F,H] [--lib PoseLib|OpenCV] [--per-problem]
"""
import argparse
import statistics

import bench


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("problems")
    ap.add_argument("cairn")
    ap.add_argument("--kinds", default="F,E,H,PNP")
    ap.add_argument("--per-problem", action="store_true")
    ap.add_argument("--lib", choices=["PoseLib", "OpenCV"], default="PoseLib")
    a = ap.parse_args()
    settings, problems = bench.parse_problems(a.problems)
    cairn = bench.parse_cairn(a.cairn)
    kinds = a.kinds.split(",")
    rows = {}
    for p in problems:
        if p["kind"] not in kinds:
            continue
        c = cairn[p["id"]]
        ca = bench.accuracy(p, bench.cairn_model(p, c), c["mask"])
        run = bench.run_poselib if a.lib == "PoseLib" else bench.run_opencv
        _, model, mask = run(p, settings, 1)
        pa = bench.accuracy(p, model, mask)
        rows.setdefault((p["kind"], p["outliers"]), []).append((p["id"], ca, pa))
    unit = {"H": "px"}
    for (kind, outl), rs in rows.items():
        if a.per_problem:
            for pid, ca, pa in rs:
                print(f"  {kind} {outl * 100:3.0f}% problem {pid:4d}: Cairn {ca:.4f} {a.lib} {pa:.4f}"
                      f" diff {ca - pa:+.4f}")
        # Equal to 1e-5 (deg or px) counts as a tie: the same optimum reached by two different solvers.
        ties = sum(abs(ca - pa) <= 1e-5 for _, ca, pa in rs)
        wins = sum(ca < pa - 1e-5 for _, ca, pa in rs)
        d = [ca - pa for _, ca, pa in rs]
        print(f"{kind:3} {outl * 100:3.0f}% n={len(rs)} median Cairn {statistics.median(r[1] for r in rs):.4f}"
              f" {a.lib} {statistics.median(r[2] for r in rs):.4f} {unit.get(kind, 'deg')}; mean Cairn "
              f"{statistics.mean(r[1] for r in rs):.4f} {a.lib} {statistics.mean(r[2] for r in rs):.4f};"
              f" Cairn closer on {wins}, {a.lib} on {len(rs) - wins - ties}, tied {ties}; mean diff {statistics.mean(d):+.5f}"
              f" (se {statistics.stdev(d) / len(d) ** 0.5:.5f})")


if __name__ == "__main__":
    main()
