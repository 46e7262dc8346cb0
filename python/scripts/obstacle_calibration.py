#!/usr/bin/env python3
"""How honest the obstacle tracks' uncertainty is in recorded games: each second, the
obstacle tracks are matched to the simulator's obstacles (the assignment with the least summed
angle error on their circle about the field's centre), and the error along the circle is
divided by the track's angle sigma (the heading variance of the `tracks` message). Printed by
time since the track's last detection: the median |error|/sigma (a Gaussian's is 0.67), its
p95, the share within 2 sigma (the arc `mdp::plausible_arc` keeps clear of), and the error in
metres. The recalibration in `crates/ukf/src/obstacle.rs` comes from it.

    m7 sim --no-render --seed 3 --log g3.mcap   (and seeds 5, 8)
    python3 python/scripts/obstacle_calibration.py g3.mcap g5.mcap g8.mcap
"""

from __future__ import annotations

import itertools
import math
import sys

import numpy as np

import m7

OBSTACLE = 2
BUCKETS = [(0, 2), (2, 10), (10, 30), (30, 60), (60, 120), (120, 600)]


def angle(p, centre: float) -> float:
    return math.atan2(p[1] - centre, p[0] - centre)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def samples(path: str, centre: float, radius: float) -> list[tuple[float, float, float]]:
    log = m7.Log(path)
    truth, tracks = log["truth"], log["tracks"]
    tt = truth["header"]["stamp_ns"].astype(np.int64)
    kt = tracks["header"]["stamp_ns"].astype(np.int64)
    rows = []
    for t in range(int(tt[0]) + 5_000_000_000, int(tt[-1]), 1_000_000_000):
        tr = truth[min(np.searchsorted(tt, t), len(truth) - 1)]
        robots = tr["robots"][: tr["robot_count"]]
        poles = robots[robots["kind"] == OBSTACLE]["position"][:, :2]
        m = tracks[min(np.searchsorted(kt, t), len(tracks) - 1)]
        own = m["tracks"][: m["count"]]
        ot = own[own["kind"] == OBSTACLE]
        if len(ot) < len(poles):
            continue
        a_t = [angle(p, centre) for p in ot["position"]]
        a_p = [angle(p, centre) for p in poles]
        best = min(
            itertools.permutations(range(len(ot)), len(poles)),
            key=lambda perm: sum(abs(wrap(a_p[i] - a_t[j])) for i, j in enumerate(perm)),
        )
        for i, j in enumerate(best):
            d = wrap(a_p[i] - a_t[j])
            sigma = math.sqrt(max(float(ot["covariance"][j][8]), 1e-12))
            seen = int(ot["last_seen_ns"][j])
            age = (t - seen) * 1e-9 if seen else t * 1e-9
            rows.append((age, d / sigma, d * radius))
    return rows


def main(paths: list[str], centre: float = 10.0, radius: float = 5.0) -> None:
    rows = np.array([r for p in paths for r in samples(p, centre, radius)])
    if len(rows) == 0:
        sys.exit("no obstacle tracks matched in these logs")
    for lo, hi in BUCKETS:
        s = rows[(rows[:, 0] >= lo) & (rows[:, 0] < hi)]
        if len(s) == 0:
            continue
        z, e = np.abs(s[:, 1]), np.abs(s[:, 2])
        print(
            "unseen %3d-%3d s: n %5d  |err|/sigma median %.2f p95 %.2f  within 2 sigma %.3f"
            "  |err| median %.2f m p95 %.2f m"
            % (lo, hi, len(s), np.median(z), np.percentile(z, 95), np.mean(z < 2),
               np.median(e), np.percentile(e, 95))
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
