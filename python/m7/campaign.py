"""A campaign of truth-only m7 games, one game per Ray task (or per process of a local pool).

Usage::

    python -m m7.campaign --seeds 1-20 -o DIR                   # a local process pool
    python -m m7.campaign --seeds 1-100 --ray -o DIR            # a local Ray instance
    python -m m7.campaign --seeds 1-100 --ray --address ray://head:10001 -o DIR   # a cluster
    python -m m7.campaign --seeds 1,4,7 --perfect-info --duration 120 \\
        --set mission.herding.cruise_height=3.0 -o DIR

Every game is ``m7.sim(seed=..., duration=..., perfect_info=..., config={...})``: the game
``m7 sim --no-render`` plays, in the worker's process, with its summary returned. The games'
summaries are aggregated exactly as ``m7 campaign`` (``bins/m7/campaign.rs``) aggregates them:

``DIR/summary.json``
    The same keys and numbers as ``m7 campaign --summary-json`` for the same seeds (mean
    targets over green with its 95 % confidence interval from Student's t, sd, mean lost,
    touches and blocks, total violations, crashes, games ended early, the closest approach to an
    obstacle, failed and skipped seeds, the herding curve every 10 s of game time, per_game);
    ``wall_seconds`` is this campaign's.
``DIR/games.csv``
    One row per game, the columns of ``m7 campaign --csv`` (``DIR/games.parquet`` as well where
    pyarrow is importable).
``DIR/campaign.png``
    Targets over green per game with the mean and its interval, and the herding curve.
``DIR/run_info.json``
    How the campaign ran: backend (ray or processes), workers, Ray address, wall time, the
    games' mean wall time.

Options: ``--seeds`` as ``m7 campaign`` (``A-B`` inclusive, a comma list ``1,4,7`` whose items
may be ranges, or one seed; no seed twice). ``--jobs N`` games at a time (default: the CPU
count; with ``--ray`` the CPUs the local Ray instance gets). ``--ray`` runs each game as a Ray
task, on a fresh local Ray instance unless ``--address`` names a cluster (whose nodes need the
``m7`` package; ``--config-dir`` must then name a folder that exists on them). ``--set
FILE.KEY=VALUE`` (repeatable) overrides a configuration value in every game, as ``m7 sim
--set``; ``arena.seed`` is refused (the campaign chooses the seeds).

Before the games, a 0.05 s game with the same options checks the configuration in this
process (a bad ``--set`` or ``--config-dir`` exits 2 at once, as ``m7 campaign`` does).
A game counts when ``m7.sim`` returned its summary (a crash of the drone ends the game, and its
summary says so); a seed whose game raised is listed in ``failures`` and the command exits 1
after writing its outputs. Bad options exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Any, Iterable

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover - older Pythons: tomli where installed
    try:
        import tomli as tomllib  # type: ignore[no-redef]
    except ImportError:
        tomllib = None  # type: ignore[assignment]

__all__ = [
    "parse_seeds",
    "describe_seeds",
    "t_quantile",
    "stats",
    "Game",
    "Failure",
    "Report",
    "herding_curve",
    "run_campaign",
    "main",
]

# The herding curve's step [s] (campaign.rs CURVE_STEP_S).
CURVE_STEP_S = 10.0
CSV_COLUMNS = [
    "seed",
    "targets_over_green",
    "targets_lost",
    "top_touches",
    "blocks",
    "violations",
    "drone_crashed",
    "min_obstacle_clearance_m",
    "sim_seconds",
    "wall_seconds",
    "ended_early",
]


class CampaignError(Exception):
    """Bad options (the message is the one line the command prints)."""


# ---------------------------------------------------------------------------------------------
# Seeds


def parse_seeds(s: str) -> list[int]:
    """``A-B`` (inclusive), ``1,4,7`` (each part a number or a range) or ``N``; no seed twice."""
    s = s.strip()
    if not s:
        raise CampaignError("--seeds is empty: give A-B, a comma list like 1,4,7, or one seed")

    def num(p: str) -> int:
        p = p.strip()
        if not p.isdigit() or not p.isascii():
            raise CampaignError(f"--seeds {s}: `{p}` is not a seed (a whole number ≥ 0)")
        v = int(p)
        if v >= 2**64:
            raise CampaignError(f"--seeds {s}: `{p}` is not a seed (a whole number ≥ 0)")
        return v

    seeds: list[int] = []
    for part in s.split(","):
        part = part.strip()
        if not part:
            raise CampaignError(f"--seeds {s}: an empty item in the comma list")
        if "-" in part:
            a_text, b_text = part.split("-", 1)
            a, b = num(a_text), num(b_text)
            if a > b:
                raise CampaignError(f"--seeds {s}: the range {a}-{b} runs backwards")
            if b - a >= 1_000_000:
                raise CampaignError(f"--seeds {s}: the range {a}-{b} has more than a million seeds")
            seeds.extend(range(a, b + 1))
        else:
            seeds.append(num(part))
    seen: set[int] = set()
    for x in seeds:
        if x in seen:
            raise CampaignError(f"--seeds {s}: seed {x} is listed twice")
        seen.add(x)
    return seeds


def describe_seeds(seeds: list[int]) -> str:
    """``seeds 1-3, 7, 9, 10`` (consecutive runs of three or more shortened)."""
    parts = []
    i = 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        if j > i + 1:
            parts.append(f"{seeds[i]}-{seeds[j]}")
        elif j == i + 1:
            parts.append(f"{seeds[i]}, {seeds[j]}")
        else:
            parts.append(str(seeds[i]))
        i = j + 1
    if not parts:
        return "none"
    return f"seed{'' if len(seeds) == 1 else 's'} {', '.join(parts)}"


# ---------------------------------------------------------------------------------------------
# Statistics: a port of campaign.rs (the same operations in the same order, so the same bits)

_LANCZOS = [
    0.9999999999998099,
    676.5203681218851,
    -1259.1392167224028,
    771.3234287776531,
    -176.6150291621406,
    12.507343278686905,
    -0.13857109526572012,
    9.984369578019572e-6,
    1.5056327351493116e-7,
]


def _ln_gamma(x: float) -> float:
    if x < 0.5:
        return math.log(math.pi / math.sin(math.pi * x)) - _ln_gamma(1.0 - x)
    x = x - 1.0
    a = _LANCZOS[0]
    t = x + 7.0 + 0.5
    for i in range(1, 9):
        a += _LANCZOS[i] / (x + float(i))
    return 0.5 * math.log(2.0 * math.pi) + (x + 0.5) * math.log(t) - t + math.log(a)


def _beta_cf(a: float, b: float, x: float) -> float:
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    if abs(d) < tiny:
        d = tiny
    d = 1.0 / d
    h = d
    for mi in range(1, 301):
        m = float(mi)
        m2 = 2.0 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        if abs(d) < tiny:
            d = tiny
        c = 1.0 + aa / c
        if abs(c) < tiny:
            c = tiny
        d = 1.0 / d
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        if abs(d) < tiny:
            d = tiny
        c = 1.0 + aa / c
        if abs(c) < tiny:
            c = tiny
        d = 1.0 / d
        de = d * c
        h *= de
        if abs(de - 1.0) < 1e-15:
            break
    return h


def _inc_beta(a: float, b: float, x: float) -> float:
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(
        _ln_gamma(a + b) - _ln_gamma(a) - _ln_gamma(b) + a * math.log(x) + b * math.log(1.0 - x)
    )
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _beta_cf(a, b, x) / a
    return 1.0 - front * _beta_cf(b, a, 1.0 - x) / b


def _t_cdf(t: float, df: float) -> float:
    tail = 0.5 * _inc_beta(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0.0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile of Student's t with ``df`` > 0 degrees of freedom (bisection)."""
    if not (0.0 < p < 1.0 and df > 0.0):
        raise ValueError(f"t_quantile({p}, {df})")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    hi = 1.0
    while _t_cdf(hi, df) < p and hi < 1e12:
        hi *= 2.0
    lo = 0.0
    while hi - lo > 1e-12 * max(hi, 1.0):
        mid = 0.5 * (lo + hi)
        if _t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass
class Stats:
    n: int
    mean: float | None
    sd: float | None
    ci95: float | None


def stats(xs: list[float]) -> Stats:
    """Mean, sample sd and the half-width of the 95 % interval of the mean (None: undefined)."""
    n = len(xs)
    if n == 0:
        return Stats(0, None, None, None)
    total = 0.0
    for x in xs:
        total += x
    mean = total / n
    if n == 1:
        return Stats(1, mean, None, None)
    ss = 0.0
    for x in xs:
        ss += (x - mean) * (x - mean)
    sd = math.sqrt(ss / (n - 1))
    return Stats(n, mean, sd, t_quantile(0.975, float(n - 1)) * sd / math.sqrt(float(n)))


def _mean(xs: Iterable[float]) -> float | None:
    s, n = 0.0, 0
    for x in xs:
        s += x
        n += 1
    return s / n if n else None


# ---------------------------------------------------------------------------------------------
# Games and the report


def _count(v: Any) -> int:
    """A count: a number, or the length of a list, or the sum of an object's counts."""
    if isinstance(v, bool):
        return 0
    if isinstance(v, int):
        return v if v >= 0 else 0
    if isinstance(v, float):
        return 0 if not math.isfinite(v) else int(round(max(v, 0.0)))
    if isinstance(v, list):
        return len(v)
    if isinstance(v, dict):
        return sum(_count(x) for x in v.values())
    return 0


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


@dataclass
class Game:
    """One game's figures, read from its summary (a missing or null key reads as 0/false/none)."""

    seed: int
    targets_over_green: int
    targets_lost: int
    top_touches: int
    blocks: int
    violations: int
    drone_crashed: bool
    min_obstacle_clearance_m: float | None
    scored_at_s: list[float] | None
    sim_seconds: float
    wall_seconds: float
    interrupted: bool
    failed_stage: Any = None

    @classmethod
    def from_summary(cls, seed: int, s: dict) -> "Game":
        clearance = _num(s.get("min_obstacle_clearance_m"))
        if clearance is not None and not math.isfinite(clearance):
            clearance = None
        scored = s.get("scored_at_s")
        return cls(
            seed=seed,
            targets_over_green=_count(s.get("targets_over_green")),
            targets_lost=_count(s.get("targets_lost")),
            top_touches=_count(s.get("top_touches")),
            blocks=_count(s.get("blocks")),
            violations=_count(s.get("violations")),
            drone_crashed=s.get("drone_crashed") is True,
            min_obstacle_clearance_m=clearance,
            scored_at_s=[float(x) for x in scored if _num(x) is not None]
            if isinstance(scored, list)
            else None,
            sim_seconds=_num(s.get("sim_seconds")) or 0.0,
            wall_seconds=_num(s.get("wall_seconds")) or 0.0,
            interrupted=s.get("interrupted") is True,
            failed_stage=s.get("failed_stage"),
        )

    def ended_early(self, duration: float) -> bool:
        """Ended more than 1 s short of ``duration``, by a signal or by a stage's failure."""
        return self.sim_seconds < duration - 1.0 or self.interrupted or self.failed_stage is not None

    def to_json(self, duration: float) -> dict:
        return {
            "seed": self.seed,
            "targets_over_green": self.targets_over_green,
            "targets_lost": self.targets_lost,
            "top_touches": self.top_touches,
            "blocks": self.blocks,
            "violations": self.violations,
            "drone_crashed": self.drone_crashed,
            "min_obstacle_clearance_m": self.min_obstacle_clearance_m,
            "sim_seconds": self.sim_seconds,
            "wall_seconds": self.wall_seconds,
            "ended_early": self.ended_early(duration),
        }


@dataclass
class Failure:
    """A seed whose game gave no summary."""

    seed: int
    why: str
    tail: str = ""


def herding_curve(games: list[Game], duration: float) -> tuple[list[tuple[float, float]], int]:
    """Mean targets over green at t = 0, 10, 20, ... s and at ``duration``, over the games whose
    summary has ``scored_at_s`` (their count is the second value)."""
    with_ = [g.scored_at_s for g in games if g.scored_at_s is not None]
    if not with_ or math.isnan(duration) or duration < 0.0:
        return [], 0
    times = []
    k = 0
    while k * CURVE_STEP_S <= duration + 1e-9:
        times.append(k * CURVE_STEP_S)
        k += 1
    if not times or duration - times[-1] > 1e-9:
        times.append(duration)
    n = float(len(with_))
    curve = []
    for t in times:
        over = sum(sum(1 for x in s if x <= t + 1e-9) for s in with_)
        curve.append((t, over / n))
    return curve, len(with_)


def _rust_float(x: float) -> str:
    """``x`` as Rust's ``{}`` prints an f64 (shortest round trip, no exponent, 60.0 as 60)."""
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    text = format(Decimal(repr(x)), "f")
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    if text in ("-0",):
        return "-0"
    return text


@dataclass
class Report:
    """The campaign's figures (``campaign.rs`` ``Report``)."""

    seeds: list[int]
    games: list[Game]
    failures: list[Failure]
    duration: float
    perfect_info: bool
    wall_seconds: float
    interrupted: bool = False
    skipped: list[int] = field(default_factory=list)

    def __post_init__(self):
        self.over_green = stats([float(g.targets_over_green) for g in self.games])
        self.herding_curve, self.herding_games = herding_curve(self.games, self.duration)

    def failed_seeds(self) -> list[int]:
        return [f.seed for f in self.failures]

    def _mean_of(self, key: str) -> float | None:
        return _mean(float(getattr(g, key)) for g in self.games)

    def crashes(self) -> int:
        return sum(1 for g in self.games if g.drone_crashed)

    def total_violations(self) -> int:
        return sum(g.violations for g in self.games)

    def ended_early(self) -> int:
        return sum(1 for g in self.games if g.ended_early(self.duration))

    def min_clearance(self) -> float | None:
        cs = [g.min_obstacle_clearance_m for g in self.games if g.min_obstacle_clearance_m is not None]
        return min(cs) if cs else None

    def to_json(self) -> dict:
        return {
            "games": len(self.games),
            "seeds": self.seeds,
            "perfect_info": self.perfect_info,
            "duration_s": self.duration,
            "mean_targets_over_green": self.over_green.mean,
            "ci95_targets_over_green": self.over_green.ci95,
            "sd_targets_over_green": self.over_green.sd,
            "mean_targets_lost": self._mean_of("targets_lost"),
            "mean_top_touches": self._mean_of("top_touches"),
            "mean_blocks": self._mean_of("blocks"),
            "total_violations": self.total_violations(),
            "crashes": self.crashes(),
            "runs_ended_early": self.ended_early(),
            "min_obstacle_clearance_m": self.min_clearance(),
            "failed_seeds": self.failed_seeds(),
            "failures": [
                {"seed": f.seed, "why": f.why, "output_tail": f.tail} for f in self.failures
            ],
            "interrupted": self.interrupted,
            "skipped_seeds": self.skipped,
            "wall_seconds": self.wall_seconds,
            "herding_games": self.herding_games,
            "herding_curve": [
                {"t_s": t, "mean_targets_over_green": m} for t, m in self.herding_curve
            ],
            "per_game": [g.to_json(self.duration) for g in self.games],
        }

    def rows(self) -> list[dict]:
        """The CSV's rows as values (None for an empty cell)."""
        return [
            {
                "seed": g.seed,
                "targets_over_green": g.targets_over_green,
                "targets_lost": g.targets_lost,
                "top_touches": g.top_touches,
                "blocks": g.blocks,
                "violations": g.violations,
                "drone_crashed": g.drone_crashed,
                "min_obstacle_clearance_m": g.min_obstacle_clearance_m,
                "sim_seconds": g.sim_seconds,
                "wall_seconds": g.wall_seconds,
                "ended_early": g.ended_early(self.duration),
            }
            for g in self.games
        ]

    def csv(self) -> str:
        """One row per game, formatted as ``m7 campaign --csv`` formats it."""
        out = io.StringIO()
        out.write(",".join(CSV_COLUMNS) + "\n")
        for r in self.rows():
            cells = []
            for c in CSV_COLUMNS:
                v = r[c]
                if v is None:
                    cells.append("")
                elif isinstance(v, bool):
                    cells.append("true" if v else "false")
                elif isinstance(v, float):
                    cells.append(_rust_float(v))
                else:
                    cells.append(str(v))
            out.write(",".join(cells) + "\n")
        return out.getvalue()

    def human(self) -> str:
        def opt(x, digits):
            return "-" if x is None else f"{x:.{digits}f}"

        lines = [
            f"games: {len(self.games)} of {len(self.seeds)}"
            f"{', perfect info' if self.perfect_info else ''}"
            f"{', interrupted' if self.interrupted else ''}"
        ]
        st = self.over_green
        if st.mean is not None and st.ci95 is not None and st.sd is not None:
            m, c = st.mean, st.ci95
            lines.append(
                f"targets over green: {m:.2f} ± {c:.2f} a game (95 % CI {m - c:.2f}..{m + c:.2f};"
                f" sd {st.sd:.2f})"
            )
        elif st.mean is not None:
            lines.append(f"targets over green: {st.mean:.2f} (one game: no confidence interval)")
        else:
            lines.append("targets over green: - (no games)")
        lines.append(
            f"targets lost {opt(self._mean_of('targets_lost'), 2)}, top touches "
            f"{opt(self._mean_of('top_touches'), 1)}, blocks {opt(self._mean_of('blocks'), 1)} a game"
        )
        mc = self.min_clearance()
        lines.append(
            f"crashes: {self.crashes()}, violations: {self.total_violations()}, ended early: "
            f"{self.ended_early()}, min obstacle clearance: {'-' if mc is None else f'{mc:.2f} m'}"
        )
        if self.failures:
            lines.append(f"no summary from {describe_seeds(self.failed_seeds())}")
        if self.skipped:
            lines.append(f"not played: {describe_seeds(self.skipped)}")
        lines.append(f"wall time: {self.wall_seconds:.1f} s")
        return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Configuration


def _parse_value(s: str) -> Any:
    """A ``--set`` value as the m7 CLI reads it: TOML, else the text as a string."""
    if tomllib is None:  # pragma: no cover - no TOML parser: JSON's subset of TOML values
        try:
            return json.loads(s)
        except ValueError:
            return s
    try:
        return tomllib.loads(f"v = {s}")["v"]
    except (ValueError, KeyError):  # TOMLDecodeError is a ValueError
        return s


def parse_overrides(specs: list[str]) -> dict[str, Any]:
    """``["file.key=value", ...]`` -> ``{"file.key": value}`` (the ``config`` of ``m7.sim``)."""
    out: dict[str, Any] = {}
    for spec in specs:
        if "=" not in spec:
            raise CampaignError(
                f"--set {spec}: expected FILE.KEY=VALUE, for example --set mission.duration=120"
            )
        key, value = spec.split("=", 1)
        key = key.strip()
        if "." not in key or not key.split(".", 1)[1]:
            raise CampaignError(
                f"--set {spec}: name a key inside a file, for example --set mission.duration=120"
            )
        if key.startswith("arena.seed"):
            raise CampaignError(f"--set {spec}: a campaign chooses each game's seed; use --seeds")
        out[key] = _parse_value(value.strip())
    return out


def _default_config_dir() -> Path | None:
    """Where ``m7 sim`` looks without ``--config-dir``: ``./assets``, else its source tree's
    (None: leave that to the Rust side)."""
    local = Path("assets")
    if (local / "mission.toml").is_file():
        return local.resolve()
    return None


def _config_duration(config_dir: Path | None, overrides: dict[str, Any]) -> float | None:
    """``mission.duration`` as the games will see it (an override wins)."""
    if "mission.duration" in overrides:
        v = _num(overrides["mission.duration"])
        return v
    dirs = [config_dir] if config_dir is not None else []
    dirs.append(Path(__file__).resolve().parents[2] / "assets")
    for d in dirs:
        p = Path(d) / "mission.toml"
        if p.is_file():
            try:
                text = p.read_text()
                if tomllib is not None:
                    v = tomllib.loads(text).get("duration")
                else:  # pragma: no cover - the top-level key, before any [table]
                    m = re.search(r"^duration\s*=\s*([0-9.eE+-]+)", text.split("\n[", 1)[0], re.M)
                    v = float(m.group(1)) if m else None
            except (OSError, ValueError):
                continue
            if _num(v) is not None:
                return float(v)
    return None


# ---------------------------------------------------------------------------------------------
# Running the games


def _play(seed: int, spec: dict) -> tuple[int, str, Any]:
    """One game in this process: ``("game", summary)`` or ``("failed", why)``; never raises."""
    try:
        import m7

        summary = m7.sim(
            seed=seed,
            duration=spec.get("duration"),
            perfect_info=spec.get("perfect_info", False),
            config=spec.get("config") or None,
            config_dir=spec.get("config_dir"),
            render=False,
        )
    except Exception as e:  # noqa: BLE001 - a failed game is an outcome, not the campaign's end
        text = str(e).strip() or type(e).__name__
        return seed, "failed", f"m7.sim raised {type(e).__name__}: {text}"
    if isinstance(summary, str):
        try:
            summary = json.loads(summary)
        except ValueError as e:
            return seed, "failed", f"its summary is not JSON: {e}"
    if not isinstance(summary, dict):
        return seed, "failed", "its summary is not a JSON object"
    return seed, "game", summary


def _preflight(seed: int, spec: dict) -> None:
    """Fails (CampaignError) where the games' configuration is bad, as ``m7 campaign`` does
    before any game starts: a 0.05 s game with the same options, in this process."""
    try:
        import m7

        sim = m7.sim
    except (ImportError, AttributeError):
        return  # the driver of a cluster need not have m7; the games will say
    try:
        sim(seed=seed, duration=0.05, perfect_info=spec.get("perfect_info", False),
            config=spec.get("config") or None, config_dir=spec.get("config_dir"), render=False)
    except Exception as e:  # noqa: BLE001 - M7Error, ValueError: the message is the point
        text = " ".join(str(e).split()) or type(e).__name__
        raise CampaignError(f"the games' configuration: {text}") from None


def _worker_function():
    """``_play`` from the importable module (not ``__main__``), so pools and Ray can pickle it."""
    return importlib.import_module("m7.campaign")._play


def _run_pool(seeds, spec, jobs, on_done, stop_flag):
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    import multiprocessing as mp

    play = _worker_function()
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as ex:
        pending = {}
        it = iter(seeds)
        try:
            for s in it:
                pending[ex.submit(play, s, spec)] = s
                if len(pending) >= jobs * 2:
                    break
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    seed = pending.pop(f)
                    try:
                        on_done(*f.result())
                    except Exception as e:  # noqa: BLE001 - a worker that died
                        on_done(seed, "failed", f"the worker process failed: {type(e).__name__}: {e}")
                    nxt = next(it, None)
                    if nxt is not None:
                        pending[ex.submit(play, nxt, spec)] = nxt
        except KeyboardInterrupt:
            stop_flag.append(True)
            for f in pending:
                f.cancel()
            print("interrupt: no new games start; waiting for the running ones", file=sys.stderr)
            for f, seed in list(pending.items()):
                if f.cancelled():
                    continue
                try:
                    on_done(*f.result())
                except Exception:  # noqa: BLE001
                    pass


def _run_ray(seeds, spec, jobs, address, on_done, stop_flag):
    try:
        import ray
    except ImportError:
        raise CampaignError("--ray: Ray is not installed (pip install ray)") from None
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": True, "logging_level": "warning"}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=jobs, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_worker_function())
        refs = {remote.remote(s, spec): s for s in seeds}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for r in done:
                    seed = refs.pop(r)
                    try:
                        on_done(*ray.get(r))
                    except Exception as e:  # noqa: BLE001 - a task whose worker died
                        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
                        on_done(seed, "failed", f"the Ray task failed: {type(e).__name__}: {first}")
        except KeyboardInterrupt:
            stop_flag.append(True)
            print("interrupt: cancelling the games not yet finished", file=sys.stderr)
            for r in refs:
                ray.cancel(r, force=True)
    finally:
        if started:
            ray.shutdown()


def run_campaign(
    seeds: list[int],
    *,
    duration: float | None = None,
    perfect_info: bool = False,
    overrides: dict[str, Any] | None = None,
    config_dir: str | Path | None = None,
    jobs: int | None = None,
    use_ray: bool = False,
    address: str | None = None,
    progress: bool = True,
) -> tuple[Report, dict]:
    """Plays every seed (each game one ``m7.sim`` call) and aggregates them; returns the report
    and a dict saying how it ran."""
    wall0 = time.monotonic()
    overrides = dict(overrides or {})
    if any(k.startswith("arena.seed") for k in overrides):
        raise CampaignError("--set arena.seed: a campaign chooses each game's seed; use --seeds")
    if duration is not None and not (math.isfinite(duration) and duration > 0.0):
        raise CampaignError(f"--duration must be a positive number of seconds, not {duration}")
    if jobs is not None and jobs < 1:
        raise CampaignError("--jobs must be at least 1")
    if config_dir is None and not address:
        config_dir = _default_config_dir()
    elif config_dir is not None and not address:
        config_dir = Path(config_dir).resolve()  # the workers' folder may not be this one
    if config_dir is not None and not address and not (Path(config_dir) / "mission.toml").is_file():
        raise CampaignError(f"--config-dir {config_dir}: no mission.toml there")
    game_duration = duration if duration is not None else _config_duration(
        Path(config_dir) if config_dir is not None else None, overrides
    )
    if game_duration is None:
        raise CampaignError("cannot tell the games' duration: give --duration")
    n_jobs = min(jobs or os.cpu_count() or 1, max(1, len(seeds)))
    spec = {
        "duration": duration,
        "perfect_info": perfect_info,
        "config": overrides,
        "config_dir": str(config_dir) if config_dir is not None else None,
    }
    if seeds and not address:
        _preflight(seeds[0], spec)
    outcomes: dict[int, tuple[str, Any]] = {}
    over_sum = [0.0, 0]
    stop_flag: list[bool] = []

    def on_done(seed: int, kind: str, value: Any) -> None:
        outcomes[seed] = (kind, value)
        if kind == "game":
            over_sum[0] += _count(value.get("targets_over_green"))
            over_sum[1] += 1
        if progress:
            if kind == "game":
                what = (f"{_count(value.get('targets_over_green'))} over green, "
                        f"{_num(value.get('wall_seconds')) or 0.0:.1f} s wall")
            else:
                what = f"no summary: {value}"
            mean = f"{over_sum[0] / over_sum[1]:.2f}" if over_sum[1] else "-"
            print(f"[{len(outcomes)}/{len(seeds)}] seed {seed}: {what} (mean over green {mean}, "
                  f"{time.monotonic() - wall0:.0f} s)", file=sys.stderr, flush=True)

    backend = "ray" if use_ray else "processes"
    if progress:
        print(
            f"campaign: {len(seeds)} games ({describe_seeds(seeds)}), {backend}"
            f"{' at ' + address if address else ''}, {n_jobs if not address else 'cluster'} at a "
            f"time, {game_duration:g} s each{', perfect info' if perfect_info else ''}",
            file=sys.stderr,
        )
    if use_ray:
        _run_ray(seeds, spec, n_jobs, address, on_done, stop_flag)
    else:
        if address:
            raise CampaignError("--address needs --ray")
        _run_pool(seeds, spec, n_jobs, on_done, stop_flag)
    games, failures, skipped = [], [], []
    for s in seeds:
        o = outcomes.get(s)
        if o is None:
            skipped.append(s)
        elif o[0] == "game":
            games.append(Game.from_summary(s, o[1]))
        else:
            failures.append(Failure(s, o[1]))
    wall = time.monotonic() - wall0
    report = Report(
        seeds=list(seeds),
        games=games,
        failures=failures,
        duration=float(game_duration),
        perfect_info=perfect_info,
        wall_seconds=wall,
        interrupted=bool(stop_flag),
        skipped=skipped,
    )
    walls = [g.wall_seconds for g in games]
    info = {
        "backend": backend,
        "address": address,
        "workers": None if address else n_jobs,
        "cpus_here": os.cpu_count(),
        "games": len(games),
        "wall_seconds": wall,
        "wall_seconds_per_game": wall / len(seeds) if seeds else None,
        "mean_game_wall_seconds": (sum(walls) / len(walls)) if walls else None,
        "config_dir": spec["config_dir"],
        "overrides": overrides,
        "duration_s": float(game_duration),
    }
    return report, info


# ---------------------------------------------------------------------------------------------
# Outputs


def write_outputs(report: Report, info: dict, out_dir: str | Path) -> list[Path]:
    """summary.json, games.csv (and games.parquet with pyarrow), campaign.png, run_info.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    p = out / "summary.json"
    p.write_text(json.dumps(report.to_json(), indent=2, sort_keys=True) + "\n")
    paths.append(p)
    p = out / "games.csv"
    p.write_text(report.csv())
    paths.append(p)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pa = None
    if pa is not None:
        rows = report.rows()
        types = {
            "seed": pa.uint64(),
            "drone_crashed": pa.bool_(),
            "ended_early": pa.bool_(),
            "min_obstacle_clearance_m": pa.float64(),
            "sim_seconds": pa.float64(),
            "wall_seconds": pa.float64(),
        }
        table = pa.table(
            {c: pa.array([r[c] for r in rows], type=types.get(c, pa.int64())) for c in CSV_COLUMNS}
        )
        p = out / "games.parquet"
        pq.write_table(table, p)
        paths.append(p)
    p = out / "campaign.png"
    _plot(report, p)
    paths.append(p)
    p = out / "run_info.json"
    p.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    paths.append(p)
    return paths


def _plot(r: Report, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(14, 5.6))
    seeds = [g.seed for g in r.games]
    over = [g.targets_over_green for g in r.games]
    x = range(len(seeds))
    a.bar(x, over, color="#4c78a8", width=0.8, label="targets over green")
    crashed = [i for i, g in enumerate(r.games) if g.drone_crashed]
    if crashed:
        a.scatter(crashed, [-0.25] * len(crashed), marker="x", color="#d62728", s=30, lw=1.5,
                  clip_on=False, zorder=5, label=f"drone crashed ({len(crashed)})")
    st = r.over_green
    if st.mean is not None:
        a.axhline(st.mean, color="k", lw=1.5, label=f"mean {st.mean:.2f}")
        if st.ci95 is not None:
            a.axhspan(st.mean - st.ci95, st.mean + st.ci95, color="k", alpha=0.12,
                      label=f"95 % CI ± {st.ci95:.2f}")
    if len(seeds) <= 40:
        a.set_xticks(list(x))
        a.set_xticklabels([str(s) for s in seeds], fontsize=7, rotation=90 if len(seeds) > 20 else 0)
    else:
        step = max(1, len(seeds) // 20)
        a.set_xticks(list(x)[::step])
        a.set_xticklabels([str(s) for s in seeds][::step], fontsize=7, rotation=90)
    a.set_xlabel("seed")
    a.set_ylabel("targets over green")
    a.set_ylim(-0.5, max([10] + over) + 0.5)
    a.set_title(f"targets over green per game ({len(r.games)} games"
                f"{', perfect info' if r.perfect_info else ''})")
    a.legend(loc="upper right", fontsize=8)
    if r.herding_curve:
        ts = [c[0] for c in r.herding_curve]
        ms = [c[1] for c in r.herding_curve]
        b.plot(ts, ms, color="#1e5ac8", lw=2, marker="o" if len(ts) <= 30 else None, ms=3)
    else:
        b.text(0.5, 0.5, "no scored_at_s in the games' summaries", transform=b.transAxes, ha="center")
    b.set_xlim(0, max(r.duration, 1.0))
    b.set_ylim(0, max(1.0, max([c[1] for c in r.herding_curve], default=0.0) * 1.15))
    b.set_xlabel("game time [s]")
    b.set_ylabel("mean targets over green")
    b.set_title(f"herding curve ({r.herding_games} games)")
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# The command


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m m7.campaign",
        description="Play one truth-only m7 game per seed (m7.sim), in a process pool or as Ray "
        "tasks, and aggregate them as `m7 campaign` does.",
    )
    ap.add_argument("--seeds", required=True, help="A-B (inclusive), a comma list (1,4,7) or one seed")
    ap.add_argument("--ray", action="store_true", help="one Ray task per game")
    ap.add_argument("--address", help="with --ray: the Ray cluster to use [default: a local instance]")
    ap.add_argument("--jobs", type=int, help="games at a time [default: the number of CPUs]")
    ap.add_argument("--perfect-info", action="store_true", help="the planner gets the truth as tracks")
    ap.add_argument("--duration", type=float, metavar="SECONDS",
                    help="game length [default: mission.toml's duration]")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="FILE.KEY=VALUE",
                    help="override a config value in every game (repeatable)")
    ap.add_argument("--config-dir", help="folder with the TOML files [default: ./assets]")
    ap.add_argument("-o", "--out", required=True, metavar="DIR",
                    help="writes summary.json, games.csv, campaign.png here")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        if args.address and not args.ray:
            raise CampaignError("--address needs --ray")
        overrides = parse_overrides(args.overrides)
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise CampaignError(f"-o {out}: is a file, not a folder")
        out.mkdir(parents=True, exist_ok=True)
        report, info = run_campaign(
            seeds,
            duration=args.duration,
            perfect_info=args.perfect_info,
            overrides=overrides,
            config_dir=args.config_dir,
            jobs=args.jobs,
            use_ray=args.ray,
            address=args.address,
            progress=not args.quiet,
        )
    except CampaignError as e:
        print(f"m7.campaign: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"m7.campaign: {e}", file=sys.stderr)
        return 2
    paths = write_outputs(report, info, out)
    print(report.human(), end="")
    print(f"outputs: {', '.join(str(p) for p in paths)}")
    if report.failures:
        print(f"m7.campaign: {len(report.failures)} of {len(seeds)} games gave no summary "
              f"({describe_seeds(report.failed_seeds())})", file=sys.stderr)
        for f in report.failures:
            print(f"  seed {f.seed}: {f.why}", file=sys.stderr)
        return 1
    if report.interrupted:
        print(f"m7.campaign: stopped after {len(report.games)} of {len(seeds)} games", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
