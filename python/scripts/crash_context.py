#!/usr/bin/env python3
"""What the stack knew before a crash: for each of the last N seconds of a game that ended in
a crash, the drone's true position, height and yaw, the obstacle it hit (the nearest at the
crash), that obstacle's true position and mode, and the nearest obstacle track's error, age
(since its last detection) and 1-sigma; plus the mission phase. The README's crash analysis of
the detector level comes from it.

    m7 sim --no-render --seed 7 --log game.mcap
    python3 python/scripts/crash_context.py game.mcap [seconds=6]
"""

from __future__ import annotations

import math
import sys

import numpy as np

import m7

OBSTACLE, CRASH = 2, 5


def yaw_of(q) -> float:
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def main(path: str, seconds: float) -> None:
    log = m7.Log(path)
    truth, tracks = log["truth"], log["tracks"]
    crash = None
    for e in log["events"]:
        for k in range(e["count"]):
            ev = e["events"][k]
            if ev["kind"] == CRASH:
                crash = ev
    tt = truth["header"]["stamp_ns"].astype(np.int64)
    if crash is None:
        # Fall back to the end of the truth (a crash ends the game).
        t_end = int(tt[-1])
        print("no crash event in the log; the last %.1f s before its end" % seconds)
    else:
        t_end = int(crash["stamp_ns"])
        print("crash at %.2f s, robot %d" % (t_end * 1e-9, crash["robot_id"]))
    last = truth[min(np.searchsorted(tt, t_end), len(truth) - 1)]
    robots = last["robots"][: last["robot_count"]]
    obs = robots[robots["kind"] == OBSTACLE]
    dp = last["drone"]["position"]
    hit = obs[np.argmin(np.hypot(*(obs["position"][:, :2] - dp[:2]).T))]
    print("obstacle %d, pole %.2f m" % (hit["id"], hit["pole_height"]))
    kt = tracks["header"]["stamp_ns"].astype(np.int64)
    for s in np.arange(seconds, -0.01, -0.5):
        t = t_end - int(s * 1e9)
        tr = truth[min(np.searchsorted(tt, t), len(truth) - 1)]
        d = tr["drone"]
        o = [r for r in tr["robots"][: tr["robot_count"]] if r["id"] == hit["id"]][0]
        dist = math.hypot(*(o["position"][:2] - d["position"][:2]))
        row = "t-%.1f  drone (%.2f %.2f %.2f) yaw %4.0f deg  obstacle (%.2f %.2f) mode %d dist %.2f m" % (
            s, *d["position"], math.degrees(yaw_of(d["orientation"])), *o["position"][:2], o["mode"], dist)
        bearing = math.degrees(math.atan2(o["position"][1] - d["position"][1], o["position"][0] - d["position"][0]))
        row += " bearing %4.0f" % bearing
        k = min(np.searchsorted(kt, t), len(tracks) - 1)
        m = tracks[k]
        own = m["tracks"][: m["count"]]
        ot = own[own["kind"] == OBSTACLE]
        if len(ot):
            e = np.hypot(*(ot["position"] - o["position"][:2]).T)
            j = int(np.argmin(e))
            age = (t - int(ot["last_seen_ns"][j])) * 1e-9 if ot["last_seen_ns"][j] else math.inf
            c = ot["covariance"][j]
            sig = math.sqrt(max(c[0], c[4]))
            row += "  track err %.2f m age %.1f s sigma %.2f m" % (e[j], age, sig)
        else:
            row += "  no obstacle track"
        print(row)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 6.0)
