#!/usr/bin/env python3
"""Where a game's drone time went: seconds in each mission phase (from `decision`), the
approach time split by height (below 1.5 m above home, climbing or descending through, at the
cruise height ± 0.3 m, above it), the number of approaches, and how many of them climbed to the cruise height.
The README's "drone time per maneuver" figures ([Mission and herding]) come from it.

    m7 sim --no-render --seed 1 --perfect-info --log game.mcap
    python3 python/scripts/time_budget.py game.mcap [more.mcap ...]
"""

from __future__ import annotations

import sys

import numpy as np

import m7

PHASES = [
    "idle",
    "takeoff",
    "search",
    "approach",
    "touch_descent",
    "climb",
    "block_descent",
    "block_wait",
    "land",
    "done",
    "stopped",
]
APPROACH = 3
# mission.toml [herding] cruise_height, above home [m].
CRUISE = 2.9


def budget(path: str) -> dict[str, float]:
    log = m7.Log(path)
    dec, pos = log["decision"], log["vehicle_local_position"]
    dt_ = dec["header"]["stamp_ns"].astype(np.int64)
    pt = pos["header"]["stamp_ns"].astype(np.int64)
    # The phase in force at every pose sample: the last decision at or before it.
    k = np.searchsorted(dt_, pt, side="right") - 1
    ok = k >= 0
    pt, z, k = pt[ok], pos["position"][ok, 2].astype(float), k[ok]
    phase = dec["phase"][k]
    step = np.diff(pt, append=pt[-1]) * 1e-9
    out = {name: float(step[phase == i].sum()) for i, name in enumerate(PHASES)}
    home = z[0]
    cruise = home + CRUISE
    a = phase == APPROACH
    h = z - home
    out["approach_low"] = float(step[a & (h < 1.5)].sum())
    out["approach_cruise"] = float(step[a & (np.abs(z - cruise) <= 0.3)].sum())
    out["approach_above"] = float(step[a & (z > cruise + 0.3)].sum())
    out["approach_between"] = (
        out["approach"] - out["approach_low"] - out["approach_cruise"] - out["approach_above"]
    )
    # Approaches: runs of the approach phase; high ones reached the cruise height.
    starts = np.flatnonzero(a & ~np.concatenate([[False], a[:-1]]))
    ends = np.flatnonzero(a & ~np.concatenate([a[1:], [False]]))
    out["approaches"] = float(len(starts))
    out["high_approaches"] = float(
        sum(np.any(z[s : e + 1] > cruise - 0.3) for s, e in zip(starts, ends))
    )
    return out


def main(paths: list[str]) -> None:
    rows = [budget(p) for p in paths]
    keys = list(rows[0])
    for key in keys:
        v = np.array([r[key] for r in rows])
        if v.max() == 0:
            continue
        each = "  ".join(f"{x:7.1f}" for x in v) if 1 < len(v) <= 6 else ""
        print(f"{key:>18}: {v.mean():8.1f}  {each}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
