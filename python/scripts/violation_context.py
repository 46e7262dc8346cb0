#!/usr/bin/env python3
"""What led to each rules violation of a game (a `VIOLATION` event: the drone touched a target
other than by a top touch or a block): every 0.5 s over the last N seconds before it, the
drone's true position and velocity, the robot's true position, heading, firmware mode and
time in it, their horizontal distance, the mission phase with its action and target, and the
nearest target track's position and heading error and most likely mode. The README's violation
analysis of issue 17 ([Mission and herding], "not kept" rows) comes from it.

    m7 sim --no-render --seed 27 --log game.mcap
    python3 python/scripts/violation_context.py game.mcap [seconds=4]
"""

from __future__ import annotations

import math
import sys

import numpy as np

import m7
from time_budget import PHASES  # the mission phases' names, by `decision.phase`

TARGET, VIOLATION = 1, 7


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def at(stamps: np.ndarray, t: int) -> int:
    """The index of the last message at or before `t` (the first one if none is)."""
    return max(int(np.searchsorted(stamps, t, side="right")) - 1, 0)


def main(path: str, seconds: float) -> None:
    log = m7.Log(path)
    truth, dec, tracks = log["truth"], log["decision"], log["tracks"]
    tt = truth["header"]["stamp_ns"].astype(np.int64)
    dt = dec["header"]["stamp_ns"].astype(np.int64)
    kt = tracks["header"]["stamp_ns"].astype(np.int64)
    found = sorted(
        {
            (int(e["stamp_ns"]), int(e["robot_id"]))
            for m in log["events"]
            for e in m["events"][: m["count"]]
            if e["kind"] == VIOLATION
        }
    )
    if not found:
        print(f"{path}: no violations")
        return
    for stamp, rid in found:
        print(f"{path}: violation at {stamp * 1e-9:.2f} s, robot {rid}")
        for back in np.arange(-seconds, 0.51, 0.5):
            t = stamp + int(back * 1e9)
            m = truth[at(tt, t)]
            drone = m["drone"]
            robots = m["robots"][: m["robot_count"]]
            r = robots[robots["id"] == rid][0]
            d = dec[at(dt, t)]
            k = tracks[at(kt, t)]
            own = k["tracks"][: k["count"]]
            own = own[own["kind"] == TARGET]
            dist = math.hypot(*(drone["position"][:2] - r["position"][:2]))
            phase = PHASES[d["phase"]] if d["phase"] < len(PHASES) else str(d["phase"])
            line = (
                f"  {back:+.1f} s  drone ({drone['position'][0]:.2f}, {drone['position'][1]:.2f}, "
                f"{drone['position'][2]:.2f}) m at ({drone['velocity'][0]:.2f}, "
                f"{drone['velocity'][1]:.2f}, {drone['velocity'][2]:.2f}) m/s | robot "
                f"({r['position'][0]:.2f}, {r['position'][1]:.2f}) heading "
                f"{math.degrees(r['heading']):.0f} deg, mode {r['mode']} for "
                f"{r['time_in_mode']:.1f} s | {dist:.2f} m apart | {phase}, action "
                f"{d['action']}, target {d['target_id']}"
            )
            if len(own):
                e = np.hypot(*(own["position"] - r["position"][:2]).T)
                j = int(np.argmin(e))
                he = math.degrees(wrap(float(own["heading"][j] - r["heading"])))
                mode = int(np.argmax(own["mode_probabilities"][j]))
                line += (
                    f" | track {own['id'][j]}: {e[j]:.2f} m off, heading {he:+.0f} deg, mode {mode}"
                )
            print(line)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 4.0)
