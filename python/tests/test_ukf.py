"""m7.ukf.Tracker on a robot whose path is known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

import m7

from conftest import ASSETS


def test_a_driving_target_is_tracked_to_its_true_path():
    # A red target driving straight at the rules' 0.33 m/s, heading 30°, seen at 10 Hz with
    # 0.1 m noise for 8 s (before any 20 s reversal).
    rng = np.random.default_rng(3)
    speed, heading = 0.33, math.radians(30.0)
    start = np.array([6.0, 7.0])
    t = m7.ukf.Tracker(config_dir=ASSETS)
    dt = 0.1
    for k in range(81):
        if k:
            t.predict(dt)
        p = start + speed * k * dt * np.array([math.cos(heading), math.sin(heading)])
        z = p + rng.normal(0.0, 0.1, 2)
        t.update([("red", z[0], z[1], 0.1)], classes=["red", "green"])
    assert t.time == pytest.approx(8.0)
    est = [e for e in t.estimates() if e["class"] == "red"]
    assert len(est) == 1, est
    e = est[0]
    truth = start + speed * 8.0 * np.array([math.cos(heading), math.sin(heading)])
    err = np.hypot(*(e["mean"][:2] - truth))
    assert err < 0.1, f"position error {err:.3f} m"
    dh = (e["mean"][2] - heading + math.pi) % (2 * math.pi) - math.pi
    assert abs(dh) < math.radians(10), f"heading error {math.degrees(dh):.1f} deg"
    assert e["speed"] == pytest.approx(speed, abs=0.05)
    # Driving is its most probable mode (msgs::robot_mode: 0 = driving).
    assert int(np.argmax(e["mode_probabilities"])) == 0
    # Its covariance is honest: the truth inside the 3-sigma ellipse.
    d = e["mean"][:2] - truth
    assert d @ np.linalg.solve(e["cov"][:2, :2], d) < 11.8


def test_bad_detections_are_errors():
    t = m7.ukf.Tracker(config_dir=ASSETS)
    with pytest.raises(ValueError, match="class `blue`"):
        t.update([("blue", 1.0, 1.0, 0.1)])
    with pytest.raises(ValueError, match="not finite"):
        t.update([("red", float("nan"), 1.0, 0.1)])
    with pytest.raises(ValueError, match="dt"):
        t.predict(-1.0)
