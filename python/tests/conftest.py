"""Shared fixtures: the m7 binary (the CLI the bindings are compared with) and short logs."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ASSETS = ROOT / "assets"


def m7_binary() -> Path:
    """$M7_BIN, else the newer of target/debug/m7 and target/release/m7 (the README's test
    command builds the debug one just before it runs pytest)."""
    env = os.environ.get("M7_BIN")
    if env:
        return Path(env)
    found = [p for p in (ROOT / "target/debug/m7", ROOT / "target/release/m7") if p.exists()]
    if not found:
        pytest.fail("no m7 binary: run `cargo build` (or set M7_BIN) before the Python tests")
    return max(found, key=lambda p: p.stat().st_mtime)


def m7_package_root() -> str:
    """The folder holding the m7 package this process imports (the built or installed one):
    the commands the tests start must import the same."""
    try:
        import m7
    except ImportError as e:
        pytest.fail(f"the m7 package does not import ({e}): install it (pip install ./python) "
                    "or build it in place (maturin develop) first")
    return os.path.dirname(os.path.dirname(os.path.abspath(m7.__file__)))


def child_env() -> dict:
    """The environment of a `python -m m7....` the tests start: this process's m7 first."""
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([x for x in [m7_package_root(), e.get("PYTHONPATH")] if x])
    e["NO_COLOR"] = "1"
    e["MPLBACKEND"] = "Agg"
    e.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    return e


@pytest.fixture(scope="session")
def m7_bin() -> Path:
    return m7_binary()


def run_m7(*args, cwd=None) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [str(m7_binary()), *map(str, args)],
        cwd=cwd or ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if r.returncode != 0:
        raise AssertionError(f"m7 {' '.join(map(str, args))} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return r


@pytest.fixture(scope="session")
def game_log(tmp_path_factory) -> Path:
    """A 60 s truth-only game's log (default profile), written by the CLI."""
    d = tmp_path_factory.mktemp("game")
    log = d / "seed4.mcap"
    run_m7("sim", "--no-render", "--seed", 4, "--duration", 60, "--log", log,
           "--summary-json", d / "seed4.json", "--config-dir", ASSETS)
    return log


@pytest.fixture(scope="session")
def frames_log(tmp_path_factory) -> Path:
    """0.1 s of a rendered game in the replay profile: every camera's raw frames."""
    d = tmp_path_factory.mktemp("frames")
    log = d / "frames.mcap"
    run_m7("sim", "--duration", 0.1, "--set", 'mission.log_profile="replay"', "--log", log,
           "--config-dir", ASSETS)
    return log
