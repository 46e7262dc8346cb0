"""Tests of ``python -m m7.campaign`` against ``m7 campaign`` (the CLI) on the same seeds.

    python3 -m pytest python/tests/test_campaign.py     # from the repository root

Four 60 s truth-only games through Ray (``--ray``, a local instance) and through the CLI must
give the same games and the same aggregate; two through the local process pool the same games
again. The CLI is ``M7_BIN``, else the newer of ``target/debug/m7`` and ``target/release/m7`` (the
tests build nothing and fail with a clear message where it is missing); Ray must be installed (``pip install ray``).
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

SEEDS = "1-4"
DURATION = "60"
# What a game's figures are compared on (its wall time is not).
GAME_KEYS = [
    "seed",
    "targets_over_green",
    "targets_lost",
    "top_touches",
    "blocks",
    "violations",
    "drone_crashed",
    "min_obstacle_clearance_m",
    "sim_seconds",
    "ended_early",
]


def _m7_binary() -> Path:
    from conftest import m7_binary

    return m7_binary()


def env() -> dict:
    from conftest import child_env

    return child_env()


def run(cmd, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=REPO, env=env(), capture_output=True, text=True, timeout=timeout)


def same_number(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is b
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)
    return a == b


@pytest.fixture(scope="module")
def cli(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    r = run([str(_m7_binary()), "campaign", "--seeds", SEEDS, "--duration", DURATION,
             "--summary-json", str(d / "summary.json"), "--csv", str(d / "games.csv")])
    assert r.returncode == 0, f"m7 campaign failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return json.loads((d / "summary.json").read_text()), (d / "games.csv").read_text()


@pytest.fixture(scope="module")
def ray_campaign(tmp_path_factory):
    try:
        import ray  # noqa: F401
    except ImportError:
        pytest.fail("Ray is not installed: pip install ray (python -m m7.campaign --ray needs it)")
    d = tmp_path_factory.mktemp("ray")
    r = run([sys.executable, "-m", "m7.campaign", "--seeds", SEEDS, "--duration", DURATION,
             "--ray", "--jobs", "2", "-o", str(d)])
    assert r.returncode == 0, f"python -m m7.campaign --ray failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return d, r


def test_ray_games_match_the_cli(cli, ray_campaign):
    want, _ = cli
    d, _ = ray_campaign
    got = json.loads((d / "summary.json").read_text())
    assert [g["seed"] for g in got["per_game"]] == [1, 2, 3, 4]
    assert len(want["per_game"]) == 4
    for g, w in zip(got["per_game"], want["per_game"]):
        assert set(g) == set(w)
        for k in GAME_KEYS:
            assert same_number(g[k], w[k]), f"seed {w['seed']} {k}: {g[k]!r} vs the CLI's {w[k]!r}"
        assert g["wall_seconds"] > 0


def test_ray_summary_matches_the_cli(cli, ray_campaign):
    want, _ = cli
    d, _ = ray_campaign
    got = json.loads((d / "summary.json").read_text())
    assert set(got) == set(want), set(got) ^ set(want)
    for k in want:
        if k in ("wall_seconds", "per_game"):
            continue
        if k == "herding_curve":
            assert len(got[k]) == len(want[k]) > 0
            for a, b in zip(got[k], want[k]):
                assert same_number(a["t_s"], b["t_s"])
                assert same_number(a["mean_targets_over_green"], b["mean_targets_over_green"])
            continue
        assert same_number(got[k], want[k]), f"{k}: {got[k]!r} vs the CLI's {want[k]!r}"
    # The figures themselves, not only their agreement.
    over = [g["targets_over_green"] for g in want["per_game"]]
    assert got["games"] == 4 and got["seeds"] == [1, 2, 3, 4]
    assert got["duration_s"] == 60.0
    assert math.isclose(got["mean_targets_over_green"], sum(over) / 4)
    assert got["failed_seeds"] == [] and got["skipped_seeds"] == []
    assert got["herding_curve"][-1]["t_s"] == 60.0


def test_ray_csv_matches_the_cli(cli, ray_campaign):
    _, want_text = cli
    d, _ = ray_campaign
    got_text = (d / "games.csv").read_text()
    want = list(csv.reader(want_text.splitlines()))
    got = list(csv.reader(got_text.splitlines()))
    assert got[0] == want[0]
    assert len(got) == len(want) == 5
    wall = want[0].index("wall_seconds")
    for g, w in zip(got[1:], want[1:]):
        assert g[:wall] + g[wall + 1:] == w[:wall] + w[wall + 1:], (g, w)
    png = (d / "campaign.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    try:
        import pyarrow.parquet as pq
    except ImportError:
        assert not (d / "games.parquet").exists()
    else:
        t = pq.read_table(d / "games.parquet").to_pylist()
        assert [r["seed"] for r in t] == [int(r[0]) for r in want[1:]]
        assert [r["top_touches"] for r in t] == [int(r[3]) for r in want[1:]]
    info = json.loads((d / "run_info.json").read_text())
    assert info["backend"] == "ray" and info["games"] == 4


def test_process_pool_games_match_the_cli(cli, tmp_path):
    """Without --ray (a local process pool), on two of the seeds."""
    want = {g["seed"]: g for g in cli[0]["per_game"]}
    r = run([sys.executable, "-m", "m7.campaign", "--seeds", "2,3", "--duration", DURATION,
             "--jobs", "2", "-q", "-o", str(tmp_path)])
    assert r.returncode == 0, r.stdout + r.stderr
    got = json.loads((tmp_path / "summary.json").read_text())
    assert [g["seed"] for g in got["per_game"]] == [2, 3]
    for g in got["per_game"]:
        for k in GAME_KEYS:
            assert same_number(g[k], want[g["seed"]][k]), (g["seed"], k)
    assert json.loads((tmp_path / "run_info.json").read_text())["backend"] == "processes"


def test_bad_options_exit_2(tmp_path):
    for args in (["--seeds", "5-2"], ["--seeds", "1,1"], ["--seeds", "x"],
                 ["--seeds", "1", "--set", "arena.seed=3"], ["--seeds", "1", "--set", "nokey"],
                 ["--seeds", "1", "--duration", "-5"], ["--seeds", "1", "--address", "x:1"],
                 ["--seeds", "1", "--set", "mission.no_such_key=3"]):
        r = run([sys.executable, "-m", "m7.campaign", *args, "-o", str(tmp_path / "o")], timeout=60)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr, (args, r.stderr)
        assert r.stderr.strip().startswith("m7.campaign: "), (args, r.stderr)


def test_seeds_parse_like_the_cli():
    from m7.campaign import CampaignError, describe_seeds, parse_seeds

    assert parse_seeds("1-5") == [1, 2, 3, 4, 5]
    assert parse_seeds("7") == [7]
    assert parse_seeds(" 1, 4 ,7") == [1, 4, 7]
    assert parse_seeds("3-3") == [3]
    assert parse_seeds("1-3,10") == [1, 2, 3, 10]
    assert parse_seeds("0-1") == [0, 1]
    for bad in ["5-2", "", "a", "1,,2", "-3", "1-", "1-2-3", "1.5", "2,2", "1-3,2", "0-5000000"]:
        with pytest.raises(CampaignError, match="--seeds"):
            parse_seeds(bad)
    with pytest.raises(CampaignError, match="backwards"):
        parse_seeds("5-2")
    assert describe_seeds([1, 2, 3, 7, 9, 10]) == "seeds 1-3, 7, 9, 10"
    assert describe_seeds([4]) == "seed 4"


def test_statistics_match_the_tables():
    from m7.campaign import Game, herding_curve, stats, t_quantile

    for df, t in [(1, 12.706), (2, 4.303), (3, 3.182), (4, 2.776), (9, 2.262), (19, 2.093),
                  (29, 2.045), (30, 2.042), (99, 1.984), (120, 1.980)]:
        assert abs(t_quantile(0.975, df) - t) < 5e-4, df
    for p in [0.6, 0.9, 0.975, 0.995]:
        assert math.isclose(t_quantile(p, 1.0), math.tan(math.pi * (p - 0.5)), rel_tol=1e-8)
        assert abs(t_quantile(p, 2.0) - (2 * p - 1) / math.sqrt(2 * p * (1 - p))) < 1e-9
    s = stats([2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0, 3.0, 7.0])
    sd = math.sqrt(40.0 / 9.0)
    assert s.n == 10 and abs(s.mean - 5.0) < 1e-12 and abs(s.sd - sd) < 1e-12
    assert abs(s.ci95 - 2.262157 * sd / math.sqrt(10)) < 1e-5
    assert (stats([3.0]).sd, stats([3.0]).ci95) == (None, None)
    assert stats([]).mean is None

    def g(seed, scored):
        s = {"seed": seed, "targets_over_green": len(scored or [])}
        if scored is not None:
            s["scored_at_s"] = scored
        return Game.from_summary(seed, s)

    games = [g(1, [5.0, 10.0, 24.0]), g(2, []), g(3, None), g(4, [35.0])]
    curve, n = herding_curve(games, 35.0)
    assert n == 3
    assert [c[0] for c in curve] == [0.0, 10.0, 20.0, 30.0, 35.0]
    assert [c[1] * 3 for c in curve] == [0.0, 2.0, 2.0, 3.0, 4.0]
    assert herding_curve(games[2:3], 30.0) == ([], 0)
