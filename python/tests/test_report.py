"""Tests of ``python -m m7.report`` on a real (short, truth-only) game's log.

    python3 -m pytest python/tests/test_report.py     # from the repository root

The log is made by the m7 binary (``M7_BIN``, else the newer of ``target/debug/m7`` and
``target/release/m7``, see conftest.py); the tests build nothing and fail with a clear message
where the binary is missing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]

FIGURES = [
    "arena.png",
    "tracking_error.png",
    "mode_probabilities.png",
    "herding_timeline.png",
    "motor_forces.png",
]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _m7_binary() -> Path:
    from conftest import m7_binary

    return m7_binary()


def env() -> dict:
    from conftest import child_env

    return child_env()


def report(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "m7.report", *args],
        cwd=REPO,
        env=env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def game(tmp_path_factory):
    """A 60 s truth-only game: (its MCAP log, its summary path)."""
    d = tmp_path_factory.mktemp("game")
    log, summary = d / "s1.mcap", d / "s1.json"
    r = subprocess.run(
        [str(_m7_binary()), "sim", "--no-render", "--seed", "1", "--duration", "60",
         "--log", str(log), "--summary-json", str(summary)],
        cwd=REPO, env=env(), capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0 and log.is_file() and summary.is_file(), (
        f"m7 sim failed (rc {r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    )
    return log, summary


@pytest.fixture(scope="module")
def figures(game, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    r = report(str(game[0]), "-o", str(out))
    return out, r


def test_every_figure_is_a_real_png(figures):
    import matplotlib.image as mpimg

    out, r = figures
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    for name in FIGURES:
        p = out / name
        assert p.is_file(), f"{name} not written; output:\n{r.stdout}\n{r.stderr}"
        assert f"wrote {p}" in r.stdout
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > 10_000, f"{name}: only {len(data)} bytes"
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 500, (name, img.shape)
        rgb = img[..., :3]
        # Drawn, not blank: many pixels away from white, and several distinct colours.
        not_white = np.mean(np.any(rgb < 0.9, axis=-1))
        assert not_white > 0.02, f"{name}: {not_white:.3f} of the pixels drawn"
        assert rgb.std() > 0.05, f"{name}: pixel sd {rgb.std():.3f}"
        colours = np.unique((rgb[::4, ::4] * 15).round().reshape(-1, 3), axis=0)
        assert len(colours) >= 8, f"{name}: {len(colours)} colours"
    assert "5 figure(s)" in r.stdout


def test_events_agree_with_the_summary(game):
    """The herding timeline's events (the events topic unpacked) give the game's summary."""
    import json

    import m7.report as rep

    summary = json.loads(game[1].read_text())
    log = rep.open_log(game[0])
    ctx = rep._Context(log)
    ev = rep._events(ctx)
    assert ev is not None
    assert int(np.sum(ev["kind"] == rep.EV_SCORED)) == summary["targets_over_green"]
    assert int(np.sum(ev["kind"] == rep.EV_LOST)) == summary["targets_lost"]
    assert int(np.sum(ev["kind"] == rep.EV_TOP_TOUCH)) == summary["top_touches"]
    assert int(np.sum(ev["kind"] == rep.EV_CRASH)) == (1 if summary["drone_crashed"] else 0)
    scored = np.sort(ev["t"][ev["kind"] == rep.EV_SCORED])
    assert np.allclose(scored, sorted(summary["scored_at_s"]), atol=1e-6)
    e = log["events"]
    assert int(e["blocks"][-1]) == summary["blocks"]
    # Game time of the truth starts at 0 and ends where the game ended.
    t = ctx.t(ctx.truth["header"]["stamp_ns"])
    assert abs(t[0]) < 0.05
    assert abs(t[-1] - summary["sim_seconds"]) < 0.05


def test_readers_agree(game):
    """m7.Log and the pure-Python reader give the same arrays and metadata."""
    import m7.report as rep

    a = rep.open_log(game[0], "m7")
    b = rep.open_log(game[0], "mcap")
    assert a.metadata == b.metadata
    assert a.summary == b.summary
    # m7.Log lists the channels that carry messages; the mcap summary lists every channel.
    assert set(a.topics) == {c["topic"] for c in b.channels if c["messages"] > 0}
    counts = {c["topic"]: c["messages"] for c in a.channels}
    assert counts == {c["topic"]: c["messages"] for c in b.channels if c["messages"] > 0}
    for topic in ("truth", "tracks", "events", "trajectory", "maneuver"):
        x, y = a[topic], b[topic]
        assert x.dtype == y.dtype, topic
        assert len(x) == len(y) > 0, topic
        assert x.tobytes() == y.tobytes(), topic
    assert a["truth"]["drone"]["position"].shape[1:] == (3,)
    assert a["truth"]["robots"].shape[1:] == (14,)


class _Only:
    """A log that shows only some of its topics (as if the others had not been recorded)."""

    def __init__(self, log, keep):
        self._log, self._keep = log, set(keep)
        self.metadata, self.summary = log.metadata, log.summary

    def __contains__(self, t):
        return t in self._keep and t in self._log

    def __getitem__(self, t):
        if t not in self._keep:
            raise KeyError(t)
        return self._log[t]


@pytest.mark.parametrize(
    "keep, drawn",
    [
        ((), []),
        (("events",), ["herding_timeline.png"]),
        (("truth",), ["arena.png", "motor_forces.png"]),
        (("tracks", "vehicle_local_position"), ["arena.png"]),
        (("truth", "tracks"), ["arena.png", "tracking_error.png", "mode_probabilities.png",
                               "motor_forces.png"]),
    ],
)
def test_missing_topics_skip_their_figures(game, tmp_path, capsys, keep, drawn):
    import m7.report as rep

    log = rep.open_log(game[0])
    paths = rep.write_report(_Only(log, keep), tmp_path)
    assert [p.name for p in paths] == drawn
    assert rep.write_report.failures == []
    out = capsys.readouterr()
    for name in FIGURES:
        assert (tmp_path / name).exists() == (name in drawn), name
        if name not in drawn:
            assert f"skipped {name}:" in out.out, out.out
    assert "Traceback" not in out.out + out.err


def test_bad_input_exits_2(tmp_path):
    cases = {
        "missing": tmp_path / "no-such.mcap",
        "not mcap": tmp_path / "text.mcap",
        "bad mcap": tmp_path / "garbage.mcap",
        "folder": tmp_path,
    }
    cases["not mcap"].write_text("this is not a log\n" * 10)
    cases["bad mcap"].write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    for what, p in cases.items():
        r = report(str(p), "-o", str(tmp_path / "out"), timeout=60)
        assert r.returncode == 2, f"{what}: rc {r.returncode}\n{r.stdout}\n{r.stderr}"
        lines = [l for l in r.stderr.splitlines() if l.strip()]
        assert len(lines) == 1 and lines[0].startswith("m7.report: "), f"{what}: {r.stderr}"
        assert "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()
