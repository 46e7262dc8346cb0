#!/usr/bin/env python3
"""OpenCV's StereoBM on the rectified pairs of `m7 eval vision`, for m7's pole stage (issue 19).

The issue asks that m7's stereo be no slower than StereoBM with the same disparity range, with
pole recall at least as good. StereoBM has no pole stage, so this script gives m7 StereoBM's
disparity, and m7 turns it into points and clusters exactly as it does its own:

    M7_EVAL_PAIRS=D m7 eval vision --seed 1,2,3,4,5 --duration 30      # writes D/s*_t*_{left,right}.pgm
    python3 python/scripts/stereobm_poles.py D                         # writes D/s*_t*_bm.f32
    M7_EVAL_DISPARITY=D m7 eval vision --seed 1,2,3,4,5 --duration 30 --summary-json F
    # F: stereobm_obstacle_precision, _recall, _missed_inside_3m beside m7's own obstacle_*

StereoBM runs on m7's rectified images (no remap: the same pixels m7 matches). Its settings are
the speed bench's (python/bench_vision_opencv.py): m7's disparity count and block
(assets/vision.toml [stereo]), OpenCV's defaults otherwise, or --uniqueness and
--speckle-window if given. The output is little-endian float32 disparity [px] of the left
image, NaN where StereoBM gives none. OpenCV (opencv-python-headless) is a reference here,
never a dependency of m7.
"""

import argparse
import glob
import os
import sys

import numpy as np

try:
    import cv2
except ImportError:
    sys.exit("needs opencv-python-headless: pip install opencv-python-headless")

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="the M7_EVAL_PAIRS folder")
    try:
        import tomllib
        with open(os.path.join(ROOT, "assets", "vision.toml"), "rb") as f:
            st = tomllib.load(f)["stereo"]
    except (ImportError, OSError, KeyError):
        st = {"max_disparity": 80, "block": 11}
    ap.add_argument("--max-disparity", type=int, default=st["max_disparity"])
    ap.add_argument("--block", type=int, default=st["block"])
    ap.add_argument("--uniqueness", type=int, help="uniquenessRatio [%%] (OpenCV's default if absent)")
    ap.add_argument("--speckle-window", type=int, help="speckleWindowSize [px] (with range 1)")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    bm = cv2.StereoBM_create(numDisparities=a.max_disparity, blockSize=a.block)
    if a.uniqueness is not None:
        bm.setUniquenessRatio(a.uniqueness)
    if a.speckle_window is not None:
        bm.setSpeckleWindowSize(a.speckle_window)
        bm.setSpeckleRange(16)
    lefts = sorted(glob.glob(os.path.join(a.dir, "s*_t*_left.pgm")))
    if not lefts:
        sys.exit(f"no s*_t*_left.pgm in {a.dir}: run m7 eval vision with M7_EVAL_PAIRS={a.dir} first")
    for lp in lefts:
        rp = lp[: -len("_left.pgm")] + "_right.pgm"
        left = cv2.imread(lp, cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(rp, cv2.IMREAD_GRAYSCALE)
        if left is None or right is None or left.shape != right.shape:
            sys.exit(f"cannot read the pair {lp}, {rp}")
        d = bm.compute(left, right).astype(np.float32) / 16.0
        d[d <= 0.0] = np.nan
        out = lp[: -len("_left.pgm")] + "_bm.f32"
        d.astype("<f4").tofile(out)
    print(f"{len(lefts)} pairs: StereoBM numDisparities {a.max_disparity}, blockSize {a.block}, "
          f"uniquenessRatio {bm.getUniquenessRatio()}, speckleWindowSize {bm.getSpeckleWindowSize()}")


if __name__ == "__main__":
    main()
