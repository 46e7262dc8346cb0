#!/usr/bin/env python3
"""Reads the CSV of `m7 eval tracking --csv F` and prints, per seed, the heading error of the
targets in view by time since each came back into view and the targets' bump spins in the
truth. With --plot PNG (needs matplotlib), plots the position and heading error of every target
in view over time for the first seed, like the seed paper's Figs 13-17.

    cargo run --release -- eval tracking --seed 1 --csv track.csv
    python3 python/tracking_report.py track.csv [--plot errors.png]
"""
import csv
import math
import sys
from collections import defaultdict

BANDS = [(0, 1), (1, 2), (2, 3), (3, 5), (5, math.inf)]


def rms(v):
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else float("nan")


def main(argv):
    if len(argv) < 2:
        print(__doc__)
        return 2
    with open(argv[1]) as f:
        rows = list(csv.DictReader(f))
    by_seed = defaultdict(list)
    for r in rows:
        by_seed[r["seed"]].append(r)
    for seed, rs in sorted(by_seed.items(), key=lambda x: int(x[0])):
        entered, last_in, last_mode = {}, {}, {}
        heading = defaultdict(list)
        bumps = 0
        for r in rs:
            k, t = r["robot"], float(r["t"])
            if int(k) >= 10:
                continue
            if r["mode"] == "3" and last_mode.get(k) != "3":
                bumps += 1
            last_mode[k] = r["mode"]
            if r["in_view"] != "1":
                continue
            if k not in last_in or t - last_in[k] > 0.05:
                entered[k] = t
            last_in[k] = t
            he = float(r["heading_error"])
            if not math.isnan(he):
                since = t - entered[k]
                for band in BANDS:
                    if band[0] <= since < band[1]:
                        heading[band].append(he)
        print(f"seed {seed}: {bumps} bump spins of targets in the truth")
        for band in BANDS:
            v = heading[band]
            label = f"{band[0]}-{band[1]} s" if band[1] != math.inf else f">= {band[0]} s"
            print(f"  heading RMSE {label} after coming into view: "
                  f"{math.degrees(rms(v)):.1f} deg ({len(v)} samples)")
    if "--plot" in argv:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        out = argv[argv.index("--plot") + 1]
        seed = sorted(by_seed, key=int)[0]
        series = defaultdict(lambda: ([], [], []))
        for r in by_seed[seed]:
            if int(r["robot"]) >= 10 or r["in_view"] != "1":
                continue
            s = series[r["robot"]]
            s[0].append(float(r["t"]))
            s[1].append(float(r["position_error"]))
            s[2].append(math.degrees(abs(float(r["heading_error"]))))
        fig, (a, b) = plt.subplots(2, 1, sharex=True, figsize=(10, 6))
        for k, (t, pe, he) in sorted(series.items(), key=lambda x: int(x[0])):
            a.plot(t, pe, ".", ms=1, label=f"target {k}")
            b.plot(t, he, ".", ms=1)
        a.set_ylabel("position error [m]")
        b.set_ylabel("|heading error| [deg]")
        b.set_xlabel("game time [s]")
        a.set_title(f"seed {seed}: targets in view")
        a.legend(markerscale=8, fontsize=6, ncol=5)
        fig.savefig(out, dpi=120)
        print(f"plot: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
