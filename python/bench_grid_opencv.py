#!/usr/bin/env python3
"""Side-by-side speed of m7's grid line evidence against OpenCV on the same rendered frames
(issue 20).

OpenCV (opencv-python-headless from PyPI; a reference, never a dependency of m7) on one thread:
Canny (thresholds 50/150, aperture 3) and HoughLinesP (1 px, 1 deg, threshold 60, minimum
length 40 px, gap 10 px) on each `down` fixture (benches/fixtures/grid_loc/down_*.png).

m7: the criterion bench `cargo bench --bench grid_loc` on the same fixtures, run between two
OpenCV passes so that a change in the host's speed shows up as a difference between the passes.
Prints per-frame medians and the ratios of m7's line scan (`lines/*`) and of its whole locator
(`locate/*`: scan, lens, ICP) to OpenCV's Canny + HoughLinesP, and writes them as JSON with
--json.

    python3 python/bench_grid_opencv.py [--json out.json] [--skip-cargo]
"""

import argparse
import glob
import json
import os
import subprocess
import sys
import time

import numpy as np

try:
    import cv2
except ImportError:
    sys.exit("needs opencv-python-headless: pip install opencv-python-headless")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIX = os.path.join(ROOT, "benches", "fixtures", "grid_loc")


def median_ns(fn, reps):
    fn()
    t = []
    for _ in range(reps):
        a = time.perf_counter_ns()
        fn()
        t.append(time.perf_counter_ns() - a)
    return float(np.median(t))


def opencv_pass(frames, reps):
    out = {}
    for name, img in frames.items():
        def run(img=img):
            e = cv2.Canny(img, 50, 150, apertureSize=3)
            return cv2.HoughLinesP(e, 1, np.pi / 180, 60, minLineLength=40, maxLineGap=10)
        out[name] = median_ns(run, reps)
    return out


def criterion_median(group_id):
    p = os.path.join(ROOT, "target", "criterion", "grid_loc", group_id.replace("/", "_"), "new", "estimates.json")
    with open(p) as f:
        return json.load(f)["median"]["point_estimate"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--skip-cargo", action="store_true", help="use the last criterion results")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    files = sorted(glob.glob(os.path.join(FIX, "down_*.png")))
    if not files:
        sys.exit(f"no fixtures in {FIX}: run `cargo bench --bench grid_loc` once to render them")
    frames = {os.path.basename(p)[5:-4]: cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in files}
    lines = {}
    for n, f in frames.items():
        seg = cv2.HoughLinesP(cv2.Canny(f, 50, 150), 1, np.pi / 180, 60, minLineLength=40, maxLineGap=10)
        lines[n] = 0 if seg is None else len(seg)
    first = opencv_pass(frames, a.reps)
    if not a.skip_cargo:
        subprocess.run(["cargo", "bench", "--bench", "grid_loc", "--", "--noplot"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
    second = opencv_pass(frames, a.reps)
    rows = {}
    for name in frames:
        cv = (first[name] + second[name]) / 2.0
        r = {"opencv_ms": cv / 1e6, "opencv_pass_ms": [first[name] / 1e6, second[name] / 1e6],
             "opencv_segments": lines[name]}
        for what in ("lines", "locate"):
            try:
                m = criterion_median(f"{what}/{name}")
            except OSError:
                m = float("nan")
            r[f"m7_{what}_ms"] = m / 1e6
            r[f"ratio_{what}_over_opencv"] = m / cv
        rows[name] = r
    print(f"{'frame':<8}{'OpenCV ms':>11}{'(passes)':>18}{'m7 lines':>10}{'ratio':>8}{'m7 locate':>11}{'ratio':>8}")
    for k, r in rows.items():
        p = r["opencv_pass_ms"]
        print(f"{k:<8}{r['opencv_ms']:>11.3f}{p[0]:>9.3f}{p[1]:>9.3f}{r['m7_lines_ms']:>10.3f}"
              f"{r['ratio_lines_over_opencv']:>8.3f}{r['m7_locate_ms']:>11.3f}{r['ratio_locate_over_opencv']:>8.3f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"opencv": cv2.__version__, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
