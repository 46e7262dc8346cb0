"""python/scripts/time_budget.py on a short perfect-information game: its phase seconds add up
to the game's pose stream, and its approach seconds agree with the decisions' own stamps."""

from __future__ import annotations

import importlib.util

import numpy as np

import m7

from conftest import ASSETS, ROOT


def load_script():
    spec = importlib.util.spec_from_file_location(
        "time_budget", ROOT / "python/scripts/time_budget.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_phases_add_up_and_match_the_decisions(tmp_path):
    tb = load_script()
    log = tmp_path / "game.mcap"
    m7.sim(seed=3, duration=90, perfect_info=True, log=str(log), config_dir=ASSETS)
    b = tb.budget(str(log))
    total = sum(b[p] for p in tb.PHASES)
    pos = m7.Log(str(log))["vehicle_local_position"]["header"]["stamp_ns"]
    dec = m7.Log(str(log))["decision"]
    span = (int(pos[-1]) - max(int(pos[0]), int(dec["header"]["stamp_ns"][0]))) * 1e-9
    assert abs(total - span) < 0.1, (total, span)
    assert b["takeoff"] > 0 and b["approaches"] >= 1 and b["approach"] > 10, b
    parts = b["approach_low"] + b["approach_cruise"] + b["approach_above"] + b["approach_between"]
    assert abs(parts - b["approach"]) < 1e-6, b
    # The same from the decisions alone: each one's phase holds until the next.
    t = dec["header"]["stamp_ns"].astype(np.int64)
    held = np.diff(t, append=int(pos[-1])) * 1e-9
    from_decisions = float(held[dec["phase"] == tb.APPROACH].sum())
    assert abs(from_decisions - b["approach"]) < 0.5, (from_decisions, b["approach"])
