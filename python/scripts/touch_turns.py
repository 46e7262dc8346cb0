#!/usr/bin/env python3
"""How each top touch of a game went, from the simulator's truth in its log: how long the drone
stayed on the plate (from the `TOP_TOUCH` event until the drone had risen 4 cm above its height
then) and how far the robot turned for it (its touch spins from the event on, merged while they
follow each other within 0.8 s: 45° for one, 90° when the drone was still on the plate as the
first turn ended and the pressed switch turned it again). The README's double-turn figures of
issue 17 (8 % of the touches; the dwell 0.46 s median) come from it.

    m7 sim --no-render --seed 193 --log game.mcap
    python3 python/scripts/touch_turns.py game.mcap [more.mcap ...]
"""

from __future__ import annotations

import math
import sys

import numpy as np

import m7

TOP_TOUCH = 3  # `events` kind
SPIN_TOUCH = 4  # `robot_mode`
RISE = 0.04  # [m]
MERGE = 0.8  # [s]


def touches(path: str) -> list[tuple[float, float, float]]:
    """Per top touch: (time [s], dwell on the plate [s], the robot's turn for it [deg])."""
    log = m7.Log(path)
    truth = log["truth"]
    t = truth["header"]["stamp_ns"].astype(np.int64) * 1e-9
    z = truth["drone"]["position"][:, 2]
    robots, counts = truth["robots"], truth["robot_count"]
    events = [
        (e["stamp_ns"] * 1e-9, int(e["robot_id"]))
        for m in log["events"]
        for e in m["events"][: m["count"]]
        if e["kind"] == TOP_TOUCH
    ]
    out = []
    for te, rid in events:
        k = int(np.searchsorted(t, te))
        if k >= len(t):
            continue
        j = k
        while j < len(t) and z[j] < z[k] + RISE and t[j] < te + 5.0:
            j += 1
        dwell = t[min(j, len(t) - 1)] - te

        def state(i: int):
            rr = robots[i][: counts[i]]
            sel = rr[rr["id"] == rid]
            return (int(sel[0]["mode"]), float(sel[0]["heading"])) if len(sel) else None

        before = state(max(k - 1, 0))
        if before is None:
            continue
        heading = [before[1]]
        last_spin = te
        i = k
        while i < len(t) and t[i] < last_spin + MERGE:
            s = state(i)
            if s is None:
                break
            heading.append(s[1])
            if s[0] == SPIN_TOUCH:
                last_spin = t[i]
            elif s[0] not in (0, 1):  # another spin (a reversal, a bump): stop here
                break
            i += 1
        turn = abs(np.unwrap(np.array(heading))[-1] - heading[0])
        out.append((te, dwell, math.degrees(turn)))
    return out


def main(paths: list[str]) -> None:
    every = []
    for p in paths:
        rows = touches(p)
        every += rows
        d = np.array([r[1] for r in rows]) if rows else np.zeros(0)
        doubles = sum(1 for r in rows if r[2] > 67.5)
        print(
            f"{p}: {len(rows)} touches, dwell median {np.median(d) if len(d) else math.nan:.2f} s"
            f" (p90 {np.percentile(d, 90) if len(d) else math.nan:.2f}), {doubles} turned 90°"
            f" or more"
        )
    if len(paths) > 1 and every:
        d = np.array([r[1] for r in every])
        doubles = sum(1 for r in every if r[2] > 67.5)
        print(
            f"all: {len(every)} touches, dwell median {np.median(d):.2f} s, "
            f"{doubles} ({100.0 * doubles / len(every):.1f} %) turned 90° or more"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
