#!/usr/bin/env python3
"""Checks the 3-D viewer of a Cairn HTML report in headless Chromium.

Usage: python3 scripts/check_report.py REPORT_HTML [--screenshot PNG] [--bench JSON] [--min-cloud-fraction F]

Opens the report from a file:// URL, fails on any console error or warning of the page (Chromium's own
GPU/driver chatter excepted) and on any uncaught exception, waits for window.cairnViewer.ready, checks that
the canvas shows something besides the background, really clicks a camera frustum and checks that the side
panel shows that camera with its photo. With --bench, measures frame times through cairnViewer.measureFrameTime.

Needs `pip install playwright` and a Chromium: Debian's /usr/bin/chromium (or $CHROMIUM), never a downloaded one.
"""
import argparse
import base64
import json
import os
import pathlib
import sys

from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import sync_playwright

CHROMIUM_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--no-first-run", "--disable-sync"]
# Chromium's own messages about the GPU or driver, not caused by a mistake in the page.
IGNORED = ("GL Driver Message", "GPU stall due to ReadPixels", "Automatic fallback to software WebGL")

# Decodes the PNG screenshot in the page itself (no Python imaging dependency) and counts the pixels that
# differ from the background, taken as the most common colour of the four corners.
COUNT_JS = """async (b64) => {
  const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const bmp = await createImageBitmap(new Blob([bytes], {type: 'image/png'}));
  const c = document.createElement('canvas');
  c.width = bmp.width; c.height = bmp.height;
  const g = c.getContext('2d', {willReadFrequently: true});
  g.drawImage(bmp, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data, w = c.width, h = c.height;
  const at = (x, y) => { const i = 4 * (y * w + x); return [d[i], d[i + 1], d[i + 2]]; };
  const corners = [at(3, 3), at(w - 4, 3), at(3, h - 4), at(w - 4, h - 4)].map((p) => p.join(','));
  const votes = {};
  for (const k of corners) votes[k] = (votes[k] || 0) + 1;
  const bg = Object.keys(votes).sort((a, b) => votes[b] - votes[a])[0].split(',').map(Number);
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.max(Math.abs(d[i] - bg[0]), Math.abs(d[i + 1] - bg[1]), Math.abs(d[i + 2] - bg[2])) > 8) n++;
  }
  return {fraction: n / (w * h), width: w, height: h, background: bg};
}"""

# Candidate camera centres that are inside the canvas and not under an overlay.
CANDIDATES_JS = """() => {
  const canvas = document.querySelector('#cairn-viewer canvas.cv-canvas');
  const r = canvas.getBoundingClientRect(), m = 16;
  return window.cairnViewer.cameraScreenPositions().filter((p) =>
    p.x > r.left + m && p.x < r.right - m && p.y > r.top + m && p.y < r.bottom - m &&
    document.elementFromPoint(p.x, p.y) === canvas);
}"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=pathlib.Path)
    ap.add_argument("--screenshot", type=pathlib.Path, help="write a PNG of the viewer after selecting a camera")
    ap.add_argument("--bench", type=pathlib.Path, help="write frame timings as JSON")
    ap.add_argument("--min-cloud-fraction", type=float, default=0.005,
                    help="least fraction of canvas pixels that must differ from the background")
    args = ap.parse_args()
    if not args.report.is_file():
        print(f"FAIL: {args.report} is not a file")
        return 1

    failures, problems = [], []  # problems: console errors/warnings and uncaught exceptions

    def on_console(msg):
        if msg.type not in ("error", "warning"):
            return
        if any(s in msg.text for s in IGNORED):
            return
        problems.append(f"console {msg.type}: {msg.text}")

    summary = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=os.environ.get("CHROMIUM", "/usr/bin/chromium"), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", on_console)
            page.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))
            run_checks(page, args, failures, summary)
        except PlaywrightError as e:
            failures.append(f"{type(e).__name__}: {str(e).splitlines()[0]}")
        finally:
            browser.close()

    failures = problems + failures
    if failures:
        for f in failures:
            print("FAIL:", f)
        return 1
    print("OK: " + ", ".join(f"{k} {v}" for k, v in summary.items()))
    return 0


def run_checks(page, args, failures, summary):
    page.goto(args.report.resolve().as_uri(), wait_until="load", timeout=120_000)
    # Ready, or given up with a message in the viewer box (no data, no WebGL): either ends the wait.
    try:
        page.wait_for_function("""() => (window.cairnViewer && window.cairnViewer.ready === true) ||
            document.querySelector('#cairn-viewer .cv-fail')""", timeout=60_000)
    except PlaywrightError:
        failures.append("the viewer did not become ready within 60 s (window.cairnViewer.ready stayed false)")
        return
    if not page.evaluate("() => window.cairnViewer.ready === true"):
        failures.append("the viewer gave up: " + page.locator("#cairn-viewer .cv-fail").first.inner_text())
        return
    first_ms = page.evaluate("() => window.cairnViewer.firstFrameMs")
    summary["first frame"] = f"{first_ms:.0f} ms"

    # Something besides background must be drawn (the status/hint overlays are hidden for the shot).
    canvas = page.locator("#cairn-viewer canvas.cv-canvas").first
    canvas.scroll_into_view_if_needed()
    png = canvas.screenshot(style="#cairn-viewer .cv-status, #cairn-viewer .cv-hint { visibility: hidden !important; }")
    count = page.evaluate(COUNT_JS, base64.b64encode(png).decode())
    summary["drawn pixels"] = f"{100 * count['fraction']:.1f}%"
    if count["fraction"] < args.min_cloud_fraction:
        failures.append(f"only {100 * count['fraction']:.2f}% of the {count['width']}x{count['height']} canvas differs "
                        f"from the background {count['background']} (need {100 * args.min_cloud_fraction:.2f}%)")

    meta = page.evaluate("() => JSON.parse(document.getElementById('cairn-data').textContent)")
    cams = meta.get("cameras") or []
    points = sum(c.get("count", 0) for c in meta.get("clouds") or [])
    summary["points"] = f"{points:,}"
    summary["cameras"] = len(cams)

    if cams:
        check_click(page, cams, failures, summary)
    else:
        summary["click"] = "skipped (no cameras)"

    if args.screenshot:
        page.locator("#cairn-viewer").screenshot(path=str(args.screenshot))

    if args.bench:
        full = page.evaluate("() => window.cairnViewer.measureFrameTime(20, true)")
        interactive = page.evaluate("() => window.cairnViewer.measureFrameTime(20, false)")
        bench = {"first_frame_ms": round(first_ms, 1), "frame_ms_full": round(full, 2),
                 "frame_ms_interactive": round(interactive, 2), "points": points, "cameras": len(cams)}
        args.bench.write_text(json.dumps(bench, indent=2) + "\n")
        print(json.dumps(bench))


def check_click(page, cams, failures, summary):
    candidates = page.evaluate(CANDIDATES_JS)
    if not candidates:
        failures.append("no camera centre is visible inside the canvas to click")
        return

    # Click the camera farthest from every other one on screen, so the pick is unambiguous.
    def separation(c):
        return min(((c["x"] - o["x"]) ** 2 + (c["y"] - o["y"]) ** 2 for o in candidates if o is not c), default=1e9)
    target = max(candidates, key=separation)
    idx, name = target["index"], target["name"]
    page.mouse.click(target["x"], target["y"])
    try:
        page.wait_for_function("(i) => window.cairnViewer.selected === i", arg=idx, timeout=5_000)
    except PlaywrightError:
        got = page.evaluate("() => window.cairnViewer.selected")
        failures.append(f"clicking camera {idx} ({name}) at ({target['x']:.0f}, {target['y']:.0f}) selected {got}")
        return
    panel = page.locator("#cairn-viewer .cv-panel").inner_text()
    if name not in panel:
        failures.append(f"the side panel does not show the selected camera's name {name!r}")
    if cams[idx].get("thumb"):
        try:
            page.wait_for_function("""() => { const im = document.querySelector('#cairn-viewer .cv-panel img');
                return im && im.complete && im.naturalWidth > 0; }""", timeout=10_000)
        except PlaywrightError:
            failures.append(f"the photo of camera {idx} ({name}) did not load in the side panel")
            return
        summary["click"] = f"camera {idx} ({name}) selected, photo loaded"
    else:
        summary["click"] = f"camera {idx} ({name}) selected, no photo in the report"


if __name__ == "__main__":
    sys.exit(main())
