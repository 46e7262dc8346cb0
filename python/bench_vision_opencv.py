#!/usr/bin/env python3
"""Side-by-side speed of m7's vision against OpenCV on the same rendered frames (issue 19).

OpenCV (opencv-python-headless from PyPI; a reference, never a dependency of m7) on one thread:
- plates: cvtColor RGB->HSV, inRange for the three colour bands (red below and above 0 deg,
  green), the two red masks OR-ed, connectedComponentsWithStats of the red and the green mask;
- stereo: remap of both eyes to the rectified pinhole (maps from initUndistortRectifyMap) and
  StereoBM with the same disparity range and block as m7's matcher.

m7: the criterion bench `cargo bench --bench vision` on the same fixtures (the stereo pair on
the widest matching kernel the CPU has, and on the narrower ones as `stereo_pair_avx2`,
`stereo_pair_portable`)
(benches/fixtures/vision/*.png), run between two OpenCV passes so that a change in the host's
speed shows up as a difference between the passes. Prints per-frame medians and the ratios, and
writes them as JSON with --json.

    python3 python/bench_vision_opencv.py [--json out.json] [--skip-cargo]
"""

import argparse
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
FIX = os.path.join(ROOT, "benches", "fixtures", "vision")
OBLIQUES = ["front", "left", "right", "back"]

# m7's default plate bands (crates/vision/src/plates.rs PlateConfig::default), in OpenCV's
# 8-bit HSV (H in 0..180, S and V in 0..255).
RED_LO = ((0, 115, 38), (12, 255, 255))
RED_HI = ((168, 115, 38), (180, 255, 255))
GREEN = ((48, 102, 38), (87, 255, 255))

# Stereo: assets/cameras.toml (both eyes), the disparity range and block of
# vision::stereo::StereoConfig::default.
K = np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])
D = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0])


def median_ns(fn, reps):
    fn()
    t = []
    for _ in range(reps):
        a = time.perf_counter_ns()
        fn()
        t.append(time.perf_counter_ns() - a)
    return float(np.median(t))


def opencv_pass(frames, pair, stereo_cfg, reps):
    out = {}
    for name, rgb in frames.items():
        def plates(rgb=rgb):
            hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
            r = cv2.bitwise_or(cv2.inRange(hsv, *RED_LO), cv2.inRange(hsv, *RED_HI))
            g = cv2.inRange(hsv, *GREEN)
            cv2.connectedComponentsWithStats(r, connectivity=8)
            cv2.connectedComponentsWithStats(g, connectivity=8)
        out["plates/" + name] = median_ns(plates, reps)
    if pair is not None:
        left, right = pair
        h, w = left.shape
        m1, m2 = cv2.initUndistortRectifyMap(K, D, None, K, (w, h), cv2.CV_16SC2)
        ndisp = int(np.ceil(stereo_cfg["max_disparity"] / 16.0) * 16)
        block = stereo_cfg["block"] | 1
        bm = cv2.StereoBM_create(numDisparities=ndisp, blockSize=max(block, 5))

        def stereo():
            l = cv2.remap(left, m1, m2, cv2.INTER_LINEAR)
            r = cv2.remap(right, m1, m2, cv2.INTER_LINEAR)
            bm.compute(l, r)
        out["stereo_pair"] = median_ns(stereo, max(reps // 4, 20))
    return out


def criterion_median(group_id):
    p = os.path.join(ROOT, "target", "criterion", "vision", group_id.replace("/", "_"), "new", "estimates.json")
    with open(p) as f:
        return json.load(f)["median"]["point_estimate"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--skip-cargo", action="store_true", help="use the last criterion results")
    # The matcher's own settings (assets/vision.toml [stereo]) unless given.
    try:
        import tomllib
        with open(os.path.join(ROOT, "assets", "vision.toml"), "rb") as f:
            st = tomllib.load(f)["stereo"]
    except (ImportError, OSError, KeyError):
        st = {"max_disparity": 80, "block": 9}
    ap.add_argument("--max-disparity", type=int, default=st["max_disparity"])
    ap.add_argument("--block", type=int, default=st["block"])
    a = ap.parse_args()
    cv2.setNumThreads(1)
    frames = {}
    for n in OBLIQUES:
        p = os.path.join(FIX, n + ".png")
        if not os.path.exists(p):
            sys.exit(f"{p} missing: run `cargo bench --bench vision` once to render the fixtures")
        frames[n] = cv2.cvtColor(cv2.imread(p, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    pair = None
    if os.path.exists(os.path.join(FIX, "stereo_left.png")):
        pair = tuple(cv2.imread(os.path.join(FIX, f"stereo_{s}.png"), cv2.IMREAD_GRAYSCALE) for s in ("left", "right"))
    scfg = {"max_disparity": a.max_disparity, "block": a.block}
    first = opencv_pass(frames, pair, scfg, a.reps)
    if not a.skip_cargo:
        subprocess.run(["cargo", "bench", "--bench", "vision", "--", "--noplot"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
    second = opencv_pass(frames, pair, scfg, a.reps)
    rows = {}
    for key in first:
        cv = (first[key] + second[key]) / 2.0
        m7_id = ("plates_segment/" + key.split("/")[1]) if key.startswith("plates/") else "stereo_pair"
        try:
            m7 = criterion_median(m7_id)
        except OSError:
            m7 = float("nan")
        rows[key] = {"opencv_ms": cv / 1e6, "opencv_pass_ms": [first[key] / 1e6, second[key] / 1e6],
                     "m7_ms": m7 / 1e6, "ratio_m7_over_opencv": m7 / cv}
        if key == "stereo_pair":
            # The same pair on the narrower matching kernels, where the CPU has them.
            for kernel in ("avx2", "portable"):
                try:
                    m7k = criterion_median(f"stereo_pair_{kernel}")
                except OSError:
                    continue
                rows[f"stereo_pair_{kernel}"] = {
                    "opencv_ms": cv / 1e6, "opencv_pass_ms": [first[key] / 1e6, second[key] / 1e6],
                    "m7_ms": m7k / 1e6, "ratio_m7_over_opencv": m7k / cv}
    print(f"{'what':<16}{'OpenCV ms':>12}{'(passes)':>18}{'m7 ms':>10}{'m7/OpenCV':>11}")
    for k, r in rows.items():
        p = r["opencv_pass_ms"]
        print(f"{k:<16}{r['opencv_ms']:>12.3f}{p[0]:>9.3f}{p[1]:>9.3f}{r['m7_ms']:>10.3f}{r['ratio_m7_over_opencv']:>11.3f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"opencv": cv2.__version__, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
