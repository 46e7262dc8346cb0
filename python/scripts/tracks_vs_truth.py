#!/usr/bin/env python3
"""How well a game's `tracks` knew the targets and obstacles, against the simulator's truth:
targets on the field, target tracks, tracks seen in the last 2 s, the share of targets with a
track within 0.5 m and 1.5 m (sampled at 1 Hz); the share of obstacle-time with an obstacle
track within 0.5, 1 and 2 m (5 Hz). The README's "tracks seen in the last 2 s" figures of the
detector level ([Mission and herding]) come from it.

    m7 sim --no-render --seed 1 --log game.mcap
    python3 python/scripts/tracks_vs_truth.py game.mcap
"""

from __future__ import annotations

import sys

import numpy as np

import m7

TARGET, OBSTACLE, LEFT_FIELD = 1, 2, 6


def main(path: str) -> None:
    log = m7.Log(path)
    tracks, truth = log["tracks"], log["truth"]
    tt = truth["header"]["stamp_ns"]
    rows, obstacle_d = [], []
    for k in range(0, len(tracks), 10):
        m = tracks[k]
        t = m["header"]["stamp_ns"]
        tr = truth[min(np.searchsorted(tt, t), len(truth) - 1)]
        robots = tr["robots"][: tr["robot_count"]]
        own = m["tracks"][: m["count"]]
        for o in robots[robots["kind"] == OBSTACLE]:
            obs = own[own["kind"] == OBSTACLE]
            d = np.hypot(*(obs["position"] - o["position"][:2]).T) if len(obs) else [np.inf]
            obstacle_d.append(np.min(d))
        if k % 50:
            continue
        targets = robots[(robots["kind"] == TARGET) & (robots["mode"] != LEFT_FIELD)]
        tg = own[own["kind"] == TARGET]
        fresh = np.sum((t - tg["last_seen_ns"].astype(np.int64)) * 1e-9 < 2.0)
        errs = np.array(
            [
                np.min(np.hypot(*(tg["position"] - r["position"][:2]).T)) if len(tg) else np.inf
                for r in targets
            ]
        )
        rows.append(
            (
                len(targets),
                len(tg),
                fresh,
                np.mean(errs < 0.5) if len(errs) else np.nan,
                np.mean(errs < 1.5) if len(errs) else np.nan,
            )
        )
    r = np.nanmean(np.array(rows, dtype=float), axis=0)
    print(
        "targets %.1f  tracks %.1f  seen in the last 2 s %.1f  "
        "targets with a track within 0.5 m %.2f, 1.5 m %.2f" % tuple(r)
    )
    d = np.array(obstacle_d)
    print(
        "obstacle-time with an obstacle track within 0.5 m %.2f, 1 m %.2f, 2 m %.2f"
        % (np.mean(d < 0.5), np.mean(d < 1.0), np.mean(d < 2.0))
    )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: tracks_vs_truth.py LOG.mcap")
    main(sys.argv[1])
