"""m7.traj.plan against `m7 traj --json --csv`."""

from __future__ import annotations

import json

import numpy as np
import pytest

import m7

from conftest import ASSETS, run_m7

WAYPOINTS = [[2.0, 2.0, 0.5], [8.0, 5.0, 2.5], [12.0, 12.0, 2.5, 90.0]]
KEEP_OUT = [[6.0, 2.6, 0.4]]


def test_the_same_plan_as_the_cli(tmp_path):
    csv = tmp_path / "t.csv"
    wp = "; ".join(",".join(repr(x) for x in w) for w in WAYPOINTS)
    ko = "; ".join(",".join(repr(x) for x in k) for k in KEEP_OUT)
    out = run_m7("traj", "--waypoints", wp, "--keep-out", ko, "--json", "--csv", csv,
                 "--csv-step", 0.02, "--config-dir", ASSETS)
    cli = json.loads(out.stdout)
    r = m7.traj.plan(WAYPOINTS, keep_out=KEEP_OUT, step=0.02, config_dir=ASSETS)
    for k in ("segments", "duration_s", "segment_durations_s", "solves", "peak_motor_force_n",
              "min_motor_force_n", "force_limits_n", "verified_samples"):
        assert r[k] == cli[k], k
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    s = r["samples"]
    assert s["t"].shape == (len(table),)
    assert np.allclose(s["t"], table[:, 0], atol=1e-6)
    assert np.allclose(s["position"], table[:, 1:4], atol=1e-6)
    assert np.allclose(s["motor_forces"], table[:, 26:30], atol=1e-6)
    # The plan's own claims hold on its samples: it ends at the last waypoint, every motor
    # stays within the limits, and the path keeps out of the pole's column.
    assert np.allclose(s["position"][-1], WAYPOINTS[-1][:3], atol=1e-6)
    lo, hi = r["force_limits_n"]
    assert s["motor_forces"].min() >= lo - 1e-6 and s["motor_forces"].max() <= hi + 1e-6
    d = np.hypot(s["position"][:, 0] - 6.0, s["position"][:, 1] - 2.6)
    assert d.min() >= 0.4 + 0.3


def test_bad_problems_raise_with_the_reason():
    with pytest.raises(ValueError, match="waypoints"):
        m7.traj.plan([[1, 2]], config_dir=ASSETS)
    with pytest.raises(m7.M7Error):
        m7.traj.plan([[1, 1, 1], [1, 1, 1]], force_limits=[5.0, 4.0], config_dir=ASSETS)


def test_a_horizontal_limit_holds_on_the_samples():
    # The same problem within 3 m/s² of horizontal specific thrust: slower, and on the samples
    # |a_xy + k v_xy| <= 3 with k = linear_drag / mass from vehicle.toml (0.35 N s/m, 4.5 kg).
    free = m7.traj.plan(WAYPOINTS, step=0.01, config_dir=ASSETS)
    r = m7.traj.plan(WAYPOINTS, max_accel_xy=3.0, step=0.01, config_dir=ASSETS)
    assert r["duration_s"] > free["duration_s"]
    assert free["peak_horizontal_accel_mps2"] > 3.3
    s = r["samples"]
    k = 0.35 / 4.5
    h = np.hypot(*(s["acceleration"][:, :2] + k * s["velocity"][:, :2]).T)
    assert h.max() <= 3.0 + 1e-6 and h.max() > 2.8
    assert abs(r["peak_horizontal_accel_mps2"] - h.max()) < 0.01
