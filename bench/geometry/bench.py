#!/usr/bin/env python3
"""OpenCV and PoseLib on the problems exported by Cairn's `bench_geometry`, judged with Cairn's results the
same way: median rotation error (H: median transfer error of the noise-free inlier points), mean inlier F1,
median time per call, and Cairn's time over each library's (below 1: Cairn is faster).

usage: bench.py PROBLEMS CAIRN_RESULTS [--reps N]
"""
import argparse
import math
import statistics
import subprocess
import time

import cv2
import numpy as np
import poselib

cv2.setNumThreads(1)  # one thread, like Cairn's single RANSAC call


def parse_problems(path):
    settings, problems, cur = None, [], None
    for line in open(path):
        t = line.split()
        if not t or t[0] == "#":
            continue
        if t[0] == "settings":
            settings = dict(max_error_px=float(t[1]), confidence=float(t[2]), width=int(t[3]), height=int(t[4]))
        elif t[0] == "problem":
            cur = dict(kind=t[1], id=int(t[2]), outliers=float(t[3]), rows=[])
            problems.append(cur)
        elif t[0] == "K":
            cur["K"] = [float(v) for v in t[1:5]]
        elif t[0] == "truth":
            v = [float(x) for x in t[1:]]
            cur["R"] = np.array(v[:9]).reshape(3, 3)
            cur["t"] = np.array(v[9:12])
        else:
            cur["rows"].append([float(v) for v in t])
    for p in problems:
        p["rows"] = np.array(p["rows"])
        fx, fy, cx, cy = p["K"]
        p["Kmat"] = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        p["truth_inlier"] = p["rows"][:, -1] == 0
    return settings, problems


def parse_cairn(path):
    out = {}
    for line in open(path):
        t = line.split()
        kind, pid, ms, model, mask = t[0], int(t[1]), float(t[2]), t[3], t[4] if len(t) > 4 else ""
        vals = None if model == "none" else np.array([float(v) for v in model.split(",")])
        out[pid] = dict(ms=ms, model=vals, mask=np.array([c == "1" for c in mask], dtype=bool))
    return out


def rot_err_deg(r, r_true):
    c = (np.trace(r @ r_true.T) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def f1(mask, truth):
    if mask is None or len(mask) != len(truth):
        return 0.0
    tp = np.sum(mask & truth)
    if tp == 0:
        return 0.0
    precision = tp / np.sum(mask)
    recall = tp / np.sum(truth)
    return 2 * precision * recall / (precision + recall)


def pose_from_fundamental(F, p, mask):
    """Rotation of an F by E = Kᵀ F K and OpenCV's cheirality on the method's inliers (same for all)."""
    if F is None or mask is None or mask.sum() < 5:
        return None
    K = p["Kmat"]
    E = K.T @ F @ K
    x1 = p["rows"][mask, 0:2].copy()
    x2 = p["rows"][mask, 2:4].copy()
    _, R, _, _ = cv2.recoverPose(E, x1, x2, K)
    return R


def transfer_err_px(H, p):
    if H is None:
        return float("inf")
    ok = p["truth_inlier"]
    x1 = p["rows"][ok, 4:6]
    x2 = p["rows"][ok, 6:8]
    h = np.hstack([x1, np.ones((len(x1), 1))]) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = h[:, :2] / h[:, 2:3]
    return float(np.median(np.linalg.norm(proj - x2, axis=1)))


def timed(fn, reps):
    """Median CPU time of the calling thread per call, in ms (as Cairn's side: on a shared machine the wall
    time mostly measures how often the process was descheduled; both libraries run in this thread)."""
    times, result = [], None
    for _ in range(reps):
        t0 = time.thread_time()
        result = fn()
        times.append(time.thread_time() - t0)
    return statistics.median(times) * 1e3, result


def run_opencv(p, s, reps):
    thr, conf = s["max_error_px"], s["confidence"]
    K = p["Kmat"]
    rows = p["rows"]
    if p["kind"] == "PNP":
        img = rows[:, 0:2].copy()
        obj = rows[:, 2:5].copy()

        def call():
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, K, None, iterationsCount=10000, reprojectionError=thr, confidence=conf
            )
            return ok, rvec, inl

        ms, (ok, rvec, inl) = timed(call, reps)
        mask = np.zeros(len(rows), dtype=bool)
        if inl is not None:
            mask[inl.ravel()] = True
        R = cv2.Rodrigues(rvec)[0] if ok else None
        return ms, R, mask
    x1 = rows[:, 0:2].copy()
    x2 = rows[:, 2:4].copy()
    if p["kind"] == "F":
        ms, (F, m) = timed(lambda: cv2.findFundamentalMat(x1, x2, cv2.FM_RANSAC, thr, conf, 10000), reps)
        mask = m.ravel().astype(bool) if m is not None else None
        F = F[:3] if F is not None and F.shape[0] >= 3 else None
        return ms, F, mask
    if p["kind"] == "H":
        ms, (H, m) = timed(lambda: cv2.findHomography(x1, x2, cv2.RANSAC, thr, maxIters=10000, confidence=conf), reps)
        return ms, H, (m.ravel().astype(bool) if m is not None else None)

    def call_e():
        E, m = cv2.findEssentialMat(x1, x2, K, cv2.RANSAC, conf, thr, 10000)
        if E is None or E.shape[0] < 3:
            return None, m
        E = E[:3]
        _, R, _, _ = cv2.recoverPose(E, x1, x2, K, mask=m.copy())
        return R, m

    ms, (R, m) = timed(call_e, reps)
    return ms, R, (m.ravel().astype(bool) if m is not None else None)


def run_poselib(p, s, reps):
    thr, conf = s["max_error_px"], s["confidence"]
    fx, fy, cx, cy = p["K"]
    cam = poselib.Camera("PINHOLE", [fx, fy, cx, cy], s["width"], s["height"])
    ransac = {
        "max_iterations": 10000,
        "min_iterations": 0,  # as Cairn (and OpenCV, which has no minimum)
        "success_prob": conf,
        "max_epipolar_error": thr,
        "max_reproj_error": thr,
        "seed": p["id"],
    }
    rows = p["rows"]
    if p["kind"] == "PNP":
        ms, (pose, info) = timed(
            lambda: poselib.estimate_absolute_pose(rows[:, 0:2], rows[:, 2:5], cam, ransac, {}), reps
        )
        return ms, pose.R, np.array(info["inliers"], dtype=bool)
    x1 = rows[:, 0:2]
    x2 = rows[:, 2:4]
    if p["kind"] == "F":
        ms, (F, info) = timed(lambda: poselib.estimate_fundamental(x1, x2, ransac, {}), reps)
        return ms, F, np.array(info["inliers"], dtype=bool)
    if p["kind"] == "H":
        ms, (H, info) = timed(lambda: poselib.estimate_homography(x1, x2, ransac, {}), reps)
        return ms, H, np.array(info["inliers"], dtype=bool)
    ms, (pose, info) = timed(lambda: poselib.estimate_relative_pose(x1, x2, cam, cam, ransac, {}), reps)
    return ms, pose.R, np.array(info["inliers"], dtype=bool)


def cairn_model(p, c):
    m = c["model"]
    if m is None:
        return None
    if p["kind"] in ("F", "H"):
        return m[:9].reshape(3, 3)
    return m[:9].reshape(3, 3)  # E and PnP: the rotation of the pose


def accuracy(p, model, mask):
    """Rotation error in degrees (F, E, PnP) or median transfer error in px (H)."""
    if p["kind"] == "H":
        return transfer_err_px(model, p)
    R = pose_from_fundamental(model, p, mask) if p["kind"] == "F" else model
    return 180.0 if R is None else rot_err_deg(np.asarray(R), p["R"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("problems")
    ap.add_argument("cairn", help="Cairn's results (with --bin: the prefix of the file each round writes)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--bin", help="Cairn's bench_geometry binary: run before each round's library calls")
    ap.add_argument("--rounds", type=int, default=1,
                    help="time everything this many times, interleaved; keep each problem's fastest round")
    a = ap.parse_args()
    settings, problems = parse_problems(a.problems)
    # On a shared machine the load changes over a run: Cairn (a few seconds for all problems) and the two
    # libraries (about a minute) are timed in alternating rounds, and each problem keeps its fastest round
    # for each library, the best estimate of its time without the other processes.
    cairn_rounds, lib_rounds = [], []
    for r in range(a.rounds):
        path = a.cairn
        if a.bin:
            path = f"{a.cairn}.{r}"
            subprocess.run([a.bin, "run", a.problems, path, str(a.reps)], check=True,
                           stderr=subprocess.DEVNULL)
        cairn_rounds.append(parse_cairn(path))
        lib_rounds.append({p["id"]: {"OpenCV": run_opencv(p, settings, a.reps),
                                     "PoseLib": run_poselib(p, settings, a.reps)} for p in problems})
    results = {}  # (kind, outliers, lib) -> list of (acc, f1, ms)
    for p in problems:
        c = cairn_rounds[0][p["id"]]
        entries = {"Cairn": (min(cr[p["id"]]["ms"] for cr in cairn_rounds), cairn_model(p, c), c["mask"])}
        for lib in ["OpenCV", "PoseLib"]:
            first = lib_rounds[0][p["id"]][lib]
            entries[lib] = (min(lr[p["id"]][lib][0] for lr in lib_rounds), first[1], first[2])
        for lib, (ms, model, mask) in entries.items():
            results.setdefault((p["kind"], p["outliers"], lib), []).append(
                (accuracy(p, model, mask), f1(mask, p["truth_inlier"]), ms)
            )
    names = {"F": "findFundamentalMat / F 8-pt", "E": "findEssentialMat / E 5-pt", "H": "findHomography / H 4-pt", "PNP": "solvePnPRansac / P3P"}
    print(f"threshold {settings['max_error_px']} px, confidence {settings['confidence']}, max 10000 trials, "
          f"min 0 trials, {len(problems)} problems, median of {a.reps} calls each, fastest of {a.rounds} rounds; OpenCV {cv2.__version__} (1 thread), PoseLib {poselib.__version__}")
    print(f"{'estimator':30} {'outl':>5} {'library':8} {'accuracy':>12} {'F1':>7} {'ms/call':>9} {'Cairn/lib':>10}")
    for kind in ["F", "E", "H", "PNP"]:
        for outl in sorted({k[1] for k in results if k[0] == kind}):
            base = statistics.median(r[2] for r in results[(kind, outl, "Cairn")])
            for lib in ["Cairn", "OpenCV", "PoseLib"]:
                rs = results[(kind, outl, lib)]
                acc = statistics.median(r[0] for r in rs)
                unit = "px" if kind == "H" else "deg"
                ms = statistics.median(r[2] for r in rs)
                print(f"{names[kind]:30} {outl * 100:4.0f}% {lib:8} {acc:9.4f} {unit:3}"
                      f" {statistics.mean(r[1] for r in rs):7.4f} {ms:9.3f} {base / ms:9.3f}")


if __name__ == "__main__":
    main()
