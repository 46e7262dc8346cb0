#!/usr/bin/env python3
"""The VIO's `odometry` and the autopilot's `vehicle_local_position` against the simulator's
truth in a rendered game's log: horizontal error RMS, median, p99, max [m]; the grid fixes
fused; the episodes of fast rotation (|gyro| > 1.5 rad/s) with the error before and after.
The README's closed-loop figures ([Visual-inertial odometry]) come from it.

    m7 sim --seed 1 --duration 300 --log est.mcap
    python3 python/scripts/vio_error.py est.mcap
"""

from __future__ import annotations

import sys

import numpy as np

import m7


def errors(log: m7.Log, topic: str) -> np.ndarray:
    est = log[topic]
    tr = log["truth"]
    tt = tr["header"]["stamp_ns"]
    i = np.searchsorted(tt, est["header"]["stamp_ns"]).clip(0, len(tt) - 1)
    ok = np.isfinite(est["position"]).all(axis=1)
    return np.linalg.norm(est["position"][ok, :2] - tr["drone"]["position"][i[ok], :2], axis=1)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    try:
        log = m7.Log(argv[1])
    except (OSError, m7.M7Error) as e:
        print(f"vio_error: {e}")
        return 2
    for topic in ("odometry", "vehicle_local_position"):
        if topic not in log:
            print(f"{topic}: not in the log")
            continue
        e = errors(log, topic)
        if not len(e):
            print(f"{topic}: no finite estimate")
            continue
        print(f"{topic:24s} n {len(e):6d}  rms {np.sqrt(np.mean(e**2)):.3f} m  median {np.median(e):.4f} m"
              f"  p99 {np.percentile(e, 99):.3f} m  max {e.max():.3f} m")
    if "grid_fix" in log:
        g = log["grid_fix"]
        print(f"grid_fix: {int((g['valid'] == 1).sum())} valid of {len(g)}; reasons "
              f"{ {int(k): int(v) for k, v in zip(*np.unique(g['reason'], return_counts=True))} }")
    if "imu" in log and "odometry" in log:
        imu = log["imu"]
        ti = imu["header"]["stamp_ns"] * 1e-9
        fast = ti[np.linalg.norm(imu["gyro"], axis=1) > 1.5]
        od = log["odometry"]
        to = od["header"]["stamp_ns"] * 1e-9
        e = errors(log, "odometry")
        episodes: list[list[float]] = []
        for t in fast:
            if not episodes or t - episodes[-1][1] > 0.5:
                episodes.append([t, t])
            else:
                episodes[-1][1] = t
        for a, b in episodes:
            i0 = min(np.searchsorted(to, a - 0.3), len(e) - 1)
            i1 = min(np.searchsorted(to, b + 0.5), len(e) - 1)
            print(f"fast rotation {a:7.2f}-{b:7.2f} s: odometry error {e[i0]:.3f} -> {e[i1]:.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
