"""m7.sim (in-process) against the CLI's summary of the same game."""

from __future__ import annotations

import json

import pytest

import m7

from conftest import ASSETS, run_m7

# Keys that describe the run, not the game.
RUN_KEYS = {"wall_seconds", "realtime_factor", "instance", "log_path", "stages"}


def test_the_same_game_as_the_cli(tmp_path):
    run_m7("sim", "--no-render", "--seed", 2, "--duration", 90, "--log", tmp_path / "cli.mcap",
           "--summary-json", tmp_path / "cli.json", "--config-dir", ASSETS)
    cli = json.loads((tmp_path / "cli.json").read_text())
    py = m7.sim(seed=2, duration=90, config_dir=ASSETS)
    assert py["sim_seconds"] == pytest.approx(90.0)
    assert py["log_path"] is None
    for k in cli:
        if k not in RUN_KEYS:
            assert py[k] == cli[k], k
    # Stage by stage, the same messages flowed.
    assert [(s["name"], s["published"]) for s in py["stages"]] == [
        (s["name"], s["published"]) for s in cli["stages"]
    ]


def test_overrides_logs_and_errors(tmp_path):
    log = tmp_path / "g.mcap"
    s = m7.sim(seed=5, duration=20, config={"arena.launch_corner": "north_east"}, log=log, config_dir=ASSETS)
    assert s["log_path"] == str(log) and log.exists()
    assert m7.Log(log).metadata["config"].count('launch_corner = "north_east"') == 1
    # The drone started in the north-east corner's square.
    p = m7.Log(log)["truth"]["drone"]["position"][0]
    assert p[0] > 18 and p[1] > 18
    with pytest.raises(m7.M7Error, match="has no key `nonsense`"):
        m7.sim(config={"arena.nonsense": 1}, config_dir=ASSETS)
    with pytest.raises(ValueError, match="duration"):
        m7.sim(duration=-1.0)
