"""Figures of one m7 run from its MCAP log.

Usage::

    python -m m7.report run.mcap -o DIR     # writes DIR/*.png, prints what it wrote or skipped
    python -m m7.report run.mcap -o DIR --reader mcap   # read with the pure-Python mcap reader
    python -m m7.report --help

From Python::

    import m7.report
    paths = m7.report.write_report("run.mcap", "DIR")   # or an open m7.Log instead of the path

The figures (matplotlib, Agg backend, no display needed):

``arena.png``
    Top view of the 20 m x 20 m field (world ENU, origin at the south-west corner; the green
    goal edge is y = size, the red edge y = 0, ``arena.toml``): the drone's path (``truth``, or
    the autopilot's ``vehicle_local_position`` in a log without truth), every robot's true path
    (``truth``) and the tracker's estimates (``tracks``), with where targets were scored, lost
    and touched (``events``).
``tracking_error.png``
    For every target: the distance from its true position to the nearest target track, and
    the heading error of that track, over game time (``truth`` + ``tracks``), split into
    samples the track had a detection for (in view) and predicted ones; the targets' 20 s
    reversals are marked, as in the seed paper's Figs 13-17.
``mode_probabilities.png``
    The associated track's firmware-mode probabilities (``RobotTrack.mode_probabilities``)
    over game time for the four targets tracked longest, the true mode as a strip above, and
    the 20 s reversals and the drone's top touches of that target marked.
``herding_timeline.png``
    The running totals of the ``events`` topic (targets over green, lost, top touches,
    blocks, violations, crashes) and every single event on a time line, with the mission's own
    account of its touches and blocks (``maneuver``).
``motor_forces.png``
    The simulator's actual thrust of the four motors (``truth`` ``drone.motor_thrust``)
    against each plan's peak and minimum motor force (``trajectory`` ``max_motor_force`` /
    ``min_motor_force``), the planner's force band (``mission.toml [traj] force_limits``) and
    the motors' own range (``vehicle.toml [airframe]``), both read from the log's
    configuration record. (The forces the trajectories' polynomials imply are not evaluated.)

A figure whose topics the log lacks (or carries no message on) is skipped with a printed
reason. A path that is missing or not an MCAP file ends the command with exit code 2 and one
line on stderr; a figure that fails for another reason is reported in one line, the others are
still drawn, and the exit code is 1.

The log is read through ``m7.Log`` (the Rust reader); ``--reader mcap`` reads it with a pure-Python
reader of the same interface instead (the ``mcap`` package and :mod:`m7.schema`), which is also
what ``auto`` falls back to where the extension is not built.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover - older Pythons: tomli where installed, else no config
    try:
        import tomli as tomllib  # type: ignore[no-redef]
    except ImportError:
        tomllib = None  # type: ignore[assignment]

__all__ = ["write_report", "open_log", "main", "ReportError", "FIGURES"]

MCAP_MAGIC = b"\x89MCAP0\r\n"

# msgs::robot_kind, robot_mode, event_kind, maneuver_kind
TARGET, OBSTACLE = 1, 2
MODE_NAMES = ["driving", "noise", "spin (timer)", "spin (bump)", "spin (touch)", "stopped", "left field"]
MODE_COLORS = ["#4c78a8", "#72b7b2", "#e45756", "#f58518", "#b279a2", "#9d9d9d", "#222222"]
LEFT_FIELD = 6
EV_SCORED, EV_LOST, EV_TOP_TOUCH, EV_BUMPER, EV_CRASH, EV_TIME_UP, EV_VIOLATION = range(1, 8)
MAN_TOP_TOUCH, MAN_BLOCK = 1, 2
NO_ROBOT = 0xFFFFFFFF

# The topics the figures read.
TOPICS = ["truth", "tracks", "events", "maneuver", "trajectory"]
# A track counts as "in view" when its last detection is at most this old [s].
IN_VIEW_S = 0.15
# The largest distance at which a target track is taken as that target's estimate [m].
ASSOCIATION_GATE_M = 2.0


class ReportError(Exception):
    """Input the report cannot read (missing file, not an MCAP log)."""


class _Skip(Exception):
    """A figure that this log cannot give (the reason is the message)."""


# ---------------------------------------------------------------------------------------------
# Reading the log


class _McapLog:
    """The part of ``m7.Log``'s interface the report uses, on the pure ``mcap`` reader."""

    def __init__(self, path: str | Path):
        from mcap.reader import make_reader

        from .schema import dtype

        self._dtype = dtype
        self.path = Path(path)
        self._file = open(self.path, "rb")
        self._reader = make_reader(self._file)
        try:
            summary = self._reader.get_summary()
        except Exception:  # noqa: BLE001 - a log cut short has no summary section
            summary = None
        self.complete = summary is not None
        self._channels: dict[str, Any] = {}
        self._schemas: dict[int, Any] = {}
        counts: dict[int, int] = {}
        if summary is not None:
            self._schemas = dict(summary.schemas)
            for ch in summary.channels.values():
                self._channels[ch.topic] = ch
            if summary.statistics is not None:
                counts = dict(summary.statistics.channel_message_counts)
        else:
            for sc, ch, _ in self._reader.iter_messages(log_time_order=False):
                self._channels.setdefault(ch.topic, ch)
                if sc is not None:
                    self._schemas[sc.id] = sc
                counts[ch.id] = counts.get(ch.id, 0) + 1
        self.topics = sorted(self._channels)
        self.channels = []
        for t in self.topics:
            ch = self._channels[t]
            sc = self._schemas.get(ch.schema_id)
            self.channels.append(
                {
                    "topic": t,
                    "schema_name": sc.name if sc else "",
                    "schema_encoding": sc.encoding if sc else "",
                    "message_encoding": ch.message_encoding,
                    "messages": counts.get(ch.id, 0),
                }
            )
        self.metadata: dict[str, str] = {}
        self.summary = None
        try:
            for m in self._reader.iter_metadata():
                if m.name == "m7.run":
                    self.metadata = dict(m.metadata)
                elif m.name == "m7.summary" and "json" in m.metadata:
                    try:
                        self.summary = json.loads(m.metadata["json"])
                    except ValueError:
                        self.summary = None
        except Exception:  # noqa: BLE001 - no metadata index in a cut log
            pass
        self._cache: dict[str, Any] = {}

    def __contains__(self, topic: str) -> bool:
        return topic in self._channels

    def _messages(self, topic: str):
        return self._reader.iter_messages(topics=[topic])

    def __getitem__(self, topic: str) -> np.ndarray:
        if topic not in self._channels:
            raise KeyError(topic)
        if topic not in self._cache:
            ch = self._channels[topic]
            sc = self._schemas.get(ch.schema_id)
            if sc is None or sc.encoding != "m7-reprc":
                raise ValueError(f"{topic} is not an m7 channel")
            dt = self._dtype(sc.data)
            blobs = [m.data for _, _, m in self._messages(topic)]
            self._cache[topic] = np.frombuffer(b"".join(blobs), dtype=dt).copy()
        return self._cache[topic]

    def log_times(self, topic: str) -> np.ndarray:
        return np.array([m.log_time for _, _, m in self._messages(topic)], dtype=np.uint64)

    def json(self, topic: str) -> list[dict]:
        return [json.loads(m.data) for _, _, m in self._messages(topic)]


def open_log(path: str | Path, reader: str = "auto"):
    """The log at ``path``: an ``m7.Log`` (``reader="m7"``), the pure-Python reader with the
    same interface (``"mcap"``), or ``"auto"``: ``m7.Log`` where the extension is built, else
    the pure reader.

    Raises :class:`ReportError` for a missing file or one that is not an MCAP log.
    """
    if reader not in ("auto", "m7", "mcap"):
        raise ValueError(f"reader must be auto, m7 or mcap, not {reader!r}")
    p = Path(path)
    if not p.exists():
        raise ReportError(f"{p}: no such file")
    if p.is_dir():
        raise ReportError(f"{p}: is a folder, not an MCAP log")
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as e:
        raise ReportError(f"{p}: cannot read: {e.strerror or e}") from None
    if head != MCAP_MAGIC:
        raise ReportError(f"{p}: not an MCAP file (no MCAP magic at its start)")
    Log: Any = _McapLog
    if reader != "mcap":
        try:
            import m7

            Log = m7.Log
        except (ImportError, AttributeError):
            if reader == "m7":
                raise ReportError("m7.Log is not available (the m7._m7 extension is not built)")
            Log = _McapLog
    try:
        log = Log(str(p))
        topics = list(log.topics)
    except Exception as e:  # noqa: BLE001 - any reader error is bad input here
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ReportError(f"{p}: cannot read the log: {msg}") from None
    if not topics:
        raise ReportError(f"{p}: no channels: an empty or damaged MCAP file, not an m7 log")
    return log


def _topic(log, topic: str) -> np.ndarray | None:
    """The messages of an m7 topic, or None where the log has none."""
    try:
        if topic not in log:
            return None
        a = log[topic]
    except (KeyError, ValueError, TypeError):
        return None
    if a is None or len(a) == 0:
        return None
    return a


def _need(log, topic: str, figure: str) -> np.ndarray:
    a = _topic(log, topic)
    if a is None:
        has = "no messages on" if _in(log, topic) else "no"
        raise _Skip(f"{figure}: the log has {has} '{topic}' topic")
    return a


def _in(log, topic: str) -> bool:
    try:
        return topic in log
    except Exception:  # noqa: BLE001
        return False


# ---------------------------------------------------------------------------------------------
# What every figure shares


class _Context:
    """The log, its configuration and the stamp -> game time map."""

    def __init__(self, log):
        self.log = log
        md = getattr(log, "metadata", None) or {}
        self.metadata = dict(md)
        try:
            self.config = tomllib.loads(self.metadata.get("config", "") or "") if tomllib else {}
        except (ValueError, TypeError):  # TOMLDecodeError is a ValueError
            self.config = {}
        self.summary = getattr(log, "summary", None) or {}
        self.size = float(self._cfg("arena", "size", default=20.0))
        # m7.Log reads every topic asked for in one pass over the file: ask for all at once.
        if callable(getattr(log, "read", None)):
            want = [t for t in TOPICS if _in(log, t)]
            if want:
                try:
                    log.read(want)
                except Exception:  # noqa: BLE001 - each topic is then read (and judged) alone
                    pass
        self.truth = _topic(log, "truth")
        # Game time = stamp - offset (the truth's game_time counts from the start signal).
        self.offset_s = 0.0
        if self.truth is not None:
            d = self.truth["header"]["stamp_ns"] / 1e9 - self.truth["game_time"].astype(float)
            self.offset_s = float(np.median(d))

    def _cfg(self, *keys, default=None):
        v: Any = self.config
        for k in keys:
            if not isinstance(v, dict) or k not in v:
                return default
            v = v[k]
        return v

    def t(self, stamp_ns) -> np.ndarray:
        """Game time [s] of stamps [ns]."""
        return np.asarray(stamp_ns, dtype=np.float64) / 1e9 - self.offset_s

    def title(self) -> str:
        seed = self.metadata.get("seed", self.summary.get("seed", "?"))
        parts = [f"seed {seed}"]
        if self.metadata.get("command"):
            parts.insert(0, f"m7 {self.metadata['command']}")
        if self.summary.get("perfect_info"):
            parts.append("perfect info")
        if "targets_over_green" in self.summary:
            parts.append(f"{self.summary['targets_over_green']} over green")
        return ", ".join(str(p) for p in parts)

    def reversals(self) -> np.ndarray:
        """Game times [s] of the targets' 20 s timer reversals (the timer phase wrapping)."""
        if self.truth is not None:
            r = self.truth["robots"]
            n = self.truth["robot_count"]
            t = self.t(self.truth["header"]["stamp_ns"])
            times = []
            for k in range(r.shape[1]):
                live = (k < n) & (r["kind"][:, k] == TARGET) & (r["mode"][:, k] != LEFT_FIELD)
                ph = r["timer_phase"][:, k]
                wrap = np.nonzero(live[1:] & live[:-1] & (np.diff(ph) < -10.0))[0] + 1
                times.extend(t[wrap].tolist())
            return _dedupe(np.array(sorted(times)), 1.0)
        tracks = _topic(self.log, "tracks")
        if tracks is not None:
            ph = tracks["timer_phase"].astype(float)
            wrap = np.nonzero(np.diff(ph) < -10.0)[0] + 1
            return self.t(tracks["header"]["stamp_ns"][wrap])
        return np.array([])


def _dedupe(times: np.ndarray, within: float) -> np.ndarray:
    out: list[float] = []
    for x in times:
        if not out or x - out[-1] > within:
            out.append(float(x))
    return np.array(out)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mark_reversals(ax, times, label=True):
    for i, x in enumerate(times):
        ax.axvline(x, color="#e45756", lw=0.7, ls="--", alpha=0.6,
                   label="20 s reversal" if (label and i == 0) else None)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------
# Associating tracks with the truth


class _Association:
    """For every tracks message and every robot of the truth: the nearest track of its kind."""

    def __init__(self, ctx: _Context, tracks: np.ndarray):
        truth = ctx.truth
        ts = truth["header"]["stamp_ns"].astype(np.int64)
        ks = tracks["header"]["stamp_ns"].astype(np.int64)
        i = np.clip(np.searchsorted(ts, ks), 0, len(ts) - 1)
        j = np.clip(i - 1, 0, len(ts) - 1)
        i = np.where(np.abs(ts[j] - ks) < np.abs(ts[i] - ks), j, i)
        keep = np.abs(ts[i] - ks) <= 50_000_000  # truth within 50 ms of the estimate
        self.t = ctx.t(ks[keep])
        self.stamp_ns = ks[keep]
        tr = tracks["tracks"][keep]  # (M, 14)
        rob = truth["robots"][i[keep]]  # (M, 14)
        M, K = tr.shape
        R = rob.shape[1]
        valid_tr = np.arange(K)[None, :] < tracks["count"][keep][:, None]
        valid_rob = (np.arange(R)[None, :] < truth["robot_count"][i[keep]][:, None]) & (
            rob["mode"] != LEFT_FIELD
        )
        tp = tr["position"].astype(np.float64)  # (M, K, 2)
        rp = rob["position"][..., :2].astype(np.float64)  # (M, R, 2)
        d = np.linalg.norm(rp[:, :, None, :] - tp[:, None, :, :], axis=-1)  # (M, R, K)
        same = rob["kind"][:, :, None] == tr["kind"][:, None, :]
        d = np.where(same & valid_tr[:, None, :] & valid_rob[:, :, None], d, np.inf)
        best = np.argmin(d, axis=2) if K else np.zeros((M, R), int)  # (M, R)
        dist = np.take_along_axis(d, best[..., None], axis=2)[..., 0] if K else np.full((M, R), np.inf)
        self.matched = np.isfinite(dist) & (dist <= ASSOCIATION_GATE_M)
        self.position_error = np.where(self.matched, dist, np.nan)
        chosen = np.take_along_axis(tr, best, axis=1)  # (M, R) RobotTrack
        self.heading_error = np.where(
            self.matched, _wrap(chosen["heading"].astype(float) - rob["heading"].astype(float)), np.nan
        )
        age = (ks[keep][:, None] - chosen["last_seen_ns"].astype(np.int64)) / 1e9
        self.in_view = self.matched & (chosen["last_seen_ns"] > 0) & (age <= IN_VIEW_S)
        self.mode_probabilities = np.where(
            self.matched[..., None], chosen["mode_probabilities"].astype(float), np.nan
        )  # (M, R, 7)
        self.track_position = np.where(self.matched[..., None], chosen["position"].astype(float), np.nan)
        self.robot_id = rob["id"][0] if M else np.arange(R)
        self.kind = rob["kind"][0] if M else np.zeros(R, int)
        self.true_mode = rob["mode"]
        self.truth_valid = valid_rob


# ---------------------------------------------------------------------------------------------
# The figures


def _fig_arena(ctx: _Context, out: Path) -> None:
    log = ctx.log
    truth = ctx.truth
    tracks = _topic(log, "tracks")
    vlp = _topic(log, "vehicle_local_position") if truth is None else None
    if truth is None and tracks is None and vlp is None:
        raise _Skip("arena.png: the log has none of 'truth', 'tracks', 'vehicle_local_position'")
    plt = _plt()
    S = ctx.size
    fig, ax = plt.subplots(figsize=(11.5, 8.5))
    ax.add_patch(plt.Rectangle((0, 0), S, S, fc="#f7f7f2", ec="none", zorder=0))
    for g in np.arange(0, S + 1e-9, float(ctx._cfg("arena", "grid_spacing", default=1.0))):
        ax.plot([g, g], [0, S], color="#dddddd", lw=0.5, zorder=1)
        ax.plot([0, S], [g, g], color="#dddddd", lw=0.5, zorder=1)
    ax.plot([0, S], [S, S], color="#2ca02c", lw=5, zorder=2, label=f"green edge (y = {S:g})")
    ax.plot([0, S], [0, 0], color="#d62728", lw=5, zorder=2, label="red edge (y = 0)")
    ax.plot([0, 0], [0, S], color="#444444", lw=2, zorder=2)
    ax.plot([S, S], [0, S], color="#444444", lw=2, zorder=2)
    what = []
    cmap = plt.get_cmap("tab10")
    if truth is not None:
        r = truth["robots"]
        n = truth["robot_count"]
        for k in range(r.shape[1]):
            live = (k < n) & (r["mode"][:, k] != LEFT_FIELD)
            if not live.any():
                continue
            p = r["position"][:, k, :2].astype(float).copy()
            p[~live] = np.nan
            kind = int(np.max(r["kind"][:, k]))
            rid = int(r["id"][0, k])
            if kind == OBSTACLE:
                ax.plot(p[:, 0], p[:, 1], color="#555555", lw=1.0, alpha=0.8, zorder=5,
                        label="obstacles (truth)" if rid == 10 or k == 10 else None)
            else:
                ax.plot(p[:, 0], p[:, 1], color=cmap(rid % 10), lw=1.4, zorder=5)
                first = np.nonzero(live)[0][0]
                ax.annotate(str(rid), p[first], fontsize=7, color=cmap(rid % 10), zorder=6)
                last = np.nonzero(live)[0][-1]
                ax.plot(*p[last], "o", ms=4, color=cmap(rid % 10), zorder=6)
        ax.plot([], [], color=cmap(0), lw=1.2, label="targets (truth, colour = robot id)")
        what.append("true robot paths")
    if tracks is not None:
        tr = tracks["tracks"]
        valid = np.arange(tr.shape[1])[None, :] < tracks["count"][:, None]
        for kind, color, label in ((TARGET, "#6a6adf", "target tracks"),
                                   (OBSTACLE, "#c08080", "obstacle tracks")):
            sel = valid & (tr["kind"] == kind)
            p = tr["position"][sel].astype(float)
            if len(p):
                ax.scatter(p[:, 0], p[:, 1], s=1.0, color=color, alpha=0.12, zorder=3,
                           rasterized=True)
                ax.scatter([], [], s=6, color=color, label=f"{label} (ukf)")
        what.append("tracks")
    drone = None
    if truth is not None:
        drone = truth["drone"]["position"].astype(float)
        src = "drone (truth)"
    elif vlp is not None:
        drone = vlp["position"].astype(float)
        src = "drone (autopilot estimate)"
    if drone is not None:
        ax.plot(drone[:, 0], drone[:, 1], color="#000000", lw=0.8, alpha=0.7, zorder=6, label=src)
        ax.plot(*drone[0, :2], "k^", ms=8, zorder=7, label="drone start")
        what.append("drone path")
    ev = _events(ctx)
    if ev is not None:
        for kind, marker, color, label in (
            (EV_SCORED, "*", "#2ca02c", "scored"),
            (EV_LOST, "X", "#d62728", "lost"),
            (EV_TOP_TOUCH, "v", "#9467bd", "top touch"),
            (EV_VIOLATION, "D", "#ff7f0e", "violation"),
            (EV_CRASH, "P", "#000000", "crash"),
        ):
            sel = ev["kind"] == kind
            if sel.any():
                ax.scatter(ev["x"][sel], ev["y"][sel], marker=marker, s=70, color=color,
                           edgecolor="k", lw=0.5, zorder=8, label=label)
    ax.set_xlim(-1, S + 1)
    ax.set_ylim(-1, S + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title(f"{ctx.title()}: top view ({', '.join(what)})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, markerscale=1.5)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _fig_tracking_error(ctx: _Context, out: Path) -> None:
    truth = _need(ctx.log, "truth", "tracking_error.png")
    tracks = _need(ctx.log, "tracks", "tracking_error.png")
    a = _Association(ctx, tracks)
    if len(a.t) == 0:
        raise _Skip("tracking_error.png: no 'tracks' message has a 'truth' message within 50 ms")
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(12, 7))
    targets = np.nonzero(a.kind == TARGET)[0]
    pe_in, he_in = [], []
    for k in targets:
        rid = int(a.robot_id[k])
        m_in = a.in_view[:, k]
        m_out = a.matched[:, k] & ~m_in
        c = cmap(rid % 10)
        ax1.plot(a.t[m_out], a.position_error[m_out, k], ".", ms=1.2, color=c, alpha=0.25)
        ax1.plot(a.t[m_in], a.position_error[m_in, k], ".", ms=2.5, color=c, label=f"target {rid}")
        ax2.plot(a.t[m_out], np.degrees(np.abs(a.heading_error[m_out, k])), ".", ms=1.2, color=c, alpha=0.25)
        ax2.plot(a.t[m_in], np.degrees(np.abs(a.heading_error[m_in, k])), ".", ms=2.5, color=c)
        pe_in.extend(a.position_error[m_in, k].tolist())
        he_in.extend(a.heading_error[m_in, k].tolist())
    rev = ctx.reversals()
    _mark_reversals(ax1, rev)
    _mark_reversals(ax2, rev, label=False)
    matched = a.matched[:, targets]
    cover = matched.sum() / max(1, a.truth_valid[:, targets].sum())
    rmse = math.sqrt(np.mean(np.square(pe_in))) if pe_in else float("nan")
    hrmse = math.degrees(math.sqrt(np.mean(np.square(he_in)))) if he_in else float("nan")
    ax1.set_ylabel("position error [m]")
    ax2.set_ylabel("|heading error| [deg]")
    ax2.set_xlabel("game time [s]")
    ax1.set_title(
        f"{ctx.title()}: tracking error of the targets (nearest target track within "
        f"{ASSOCIATION_GATE_M:g} m)\nbold: detected within {IN_VIEW_S:g} s (in view), faint: "
        f"predicted; in view RMSE {rmse:.3f} m, {hrmse:.1f} deg; a track within the gate "
        f"{100 * cover:.0f} % of the time"
    )
    ax1.legend(markerscale=4, fontsize=7, ncol=6, loc="upper right")
    ax1.set_ylim(bottom=0)
    ax2.set_ylim(0, 180)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


# The zoomed column of the mode figure [s] (drawn where the game is longer than 2.5 times it).
ZOOM_S = 60.0


def _best_window(t: np.ndarray, weight: np.ndarray, width: float) -> tuple[float, float]:
    """The ``width`` s window of ``t`` holding the most ``weight``."""
    c = np.r_[0.0, np.cumsum(weight.astype(float))]
    j = np.searchsorted(t, t + width, side="right")
    i = int(np.argmax(c[j] - c[: len(t)]))
    return float(t[i]), float(t[i]) + width


def _draw_modes(ax, a, k, rev, ev, rid, legend):
    p = a.mode_probabilities[:, k, :]
    p = np.where(np.isnan(p), 0.0, p)
    ax.stackplot(a.t, p.T, colors=MODE_COLORS, lw=0, alpha=0.9)
    # True mode: a strip above the probabilities.
    mode = a.true_mode[:, k].astype(int)
    for m in range(len(MODE_NAMES)):
        sel = (mode == m) & a.truth_valid[:, k]
        if sel.any():
            ax.scatter(a.t[sel], np.full(sel.sum(), 1.06), marker="s", s=4, color=MODE_COLORS[m],
                       lw=0)
    unmatched = ~a.matched[:, k]
    if unmatched.any():
        ax.fill_between(a.t, 0, 1, where=unmatched, color="white", alpha=0.8, step="mid",
                        label="no track within the gate" if legend else None)
    _mark_reversals(ax, rev, label=legend)
    if ev is not None:
        sel = (ev["kind"] == EV_TOP_TOUCH) & (ev["robot"] == rid)
        for i, x in enumerate(ev["t"][sel]):
            ax.axvline(x, color="#9467bd", lw=1.5, label="top touch" if (legend and i == 0) else None)
    ax.set_ylim(0, 1.1)


def _fig_mode_probabilities(ctx: _Context, out: Path) -> None:
    _need(ctx.log, "truth", "mode_probabilities.png")
    tracks = _need(ctx.log, "tracks", "mode_probabilities.png")
    a = _Association(ctx, tracks)
    targets = [k for k in np.nonzero(a.kind == TARGET)[0] if a.matched[:, k].any()]
    if not targets:
        raise _Skip("mode_probabilities.png: no target track came within the gate of a target")
    targets = sorted(targets, key=lambda k: -a.matched[:, k].sum())[:4]
    targets.sort(key=lambda k: int(a.robot_id[k]))
    plt = _plt()
    span = float(a.t[-1] - a.t[0]) if len(a.t) else 0.0
    zoom = span > 2.5 * ZOOM_S
    fig, axes = plt.subplots(
        len(targets), 2 if zoom else 1, figsize=(15 if zoom else 12, 2.3 * len(targets) + 1.0),
        squeeze=False, gridspec_kw={"width_ratios": [2, 1]} if zoom else None,
    )
    for row in range(1, len(targets)):
        axes[row, 0].sharex(axes[0, 0])  # the full games share their axis; each zoom has its own
    rev = ctx.reversals()
    ev = _events(ctx)
    for row, k in enumerate(targets):
        rid = int(a.robot_id[k])
        ax = axes[row, 0]
        _draw_modes(ax, a, k, rev, ev, rid, legend=True)
        ax.set_ylabel(f"target {rid}\nP(mode)")
        ax.legend(loc="lower right", fontsize=7)
        if zoom:
            z = axes[row, 1]
            _draw_modes(z, a, k, rev, ev, rid, legend=False)
            lo, hi = _best_window(a.t, a.in_view[:, k], ZOOM_S)
            z.set_xlim(lo, hi)
            z.set_title(f"target {rid}: {lo:.0f}-{hi:.0f} s (the {ZOOM_S:.0f} s most in view)",
                        fontsize=8)
            ax.axvspan(lo, hi, fc="none", ec="#000000", lw=1.2, ls=":")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in MODE_COLORS]
    fig.legend(handles, MODE_NAMES, loc="upper center", ncol=7, fontsize=8,
               bbox_to_anchor=(0.5, 0.955))
    for row in range(len(targets) - 1):
        axes[row, 0].tick_params(labelbottom=False)
    for ax in axes[-1, :]:
        ax.set_xlabel("game time [s]")
    fig.suptitle(f"{ctx.title()}: the tracker's mode probabilities of the nearest target track "
                 "(areas) and the true firmware mode (strip above)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _events(ctx: _Context) -> dict[str, np.ndarray] | None:
    """Every single game event (time, kind, robot, x, y) of the ``events`` topic."""
    e = _topic(ctx.log, "events")
    if e is None:
        return None
    cap = e["events"].shape[1]
    valid = np.arange(cap)[None, :] < np.minimum(e["count"], cap)[:, None]
    ev = e["events"][valid]
    return {
        "t": ctx.t(ev["stamp_ns"]),
        "kind": ev["kind"].astype(int),
        "robot": ev["robot_id"].astype(np.int64),
        "x": ev["position"][:, 0].astype(float),
        "y": ev["position"][:, 1].astype(float),
    }


def _fig_herding(ctx: _Context, out: Path) -> None:
    e = _topic(ctx.log, "events")
    man = _topic(ctx.log, "maneuver")
    if e is None and man is None:
        raise _Skip("herding_timeline.png: the log has no messages on 'events' or 'maneuver'")
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(12, 7),
                                   gridspec_kw={"height_ratios": [3, 2]})
    end = None
    if ctx.truth is not None:
        end = float(ctx.t(ctx.truth["header"]["stamp_ns"][-1]))
    rows: list[tuple[str, np.ndarray, str, str]] = []
    if e is not None:
        t = ctx.t(e["header"]["stamp_ns"])
        t_end = max(end if end is not None else t[-1], t[-1])
        for key, label, color in (
            ("score", "over green", "#2ca02c"),
            ("lost", "lost", "#d62728"),
            ("top_touches", "top touches", "#9467bd"),
            ("blocks", "blocks", "#1f77b4"),
            ("violations", "violations", "#ff7f0e"),
            ("crashes", "crashes", "#000000"),
        ):
            v = e[key].astype(float)
            if key in ("violations", "crashes") and not v.any():
                continue
            ax1.step(np.r_[0.0, t, t_end], np.r_[0.0, v, v[-1]], where="post", color=color,
                     lw=1.8, label=f"{label} ({int(v[-1])})")
        ev = _events(ctx)
        blocks = e["blocks"].astype(np.int64)
        block_t = t[np.nonzero(np.diff(np.r_[0, blocks]) > 0)[0]]
        for kind, label, color in ((EV_SCORED, "scored", "#2ca02c"), (EV_LOST, "lost", "#d62728"),
                                   (EV_TOP_TOUCH, "top touch", "#9467bd")):
            rows.append((label, ev["t"][ev["kind"] == kind], color, "|"))
        rows.append(("block", block_t, "#1f77b4", "|"))
        bump = ev["t"][ev["kind"] == EV_BUMPER]
        rows.append(("any bumper", bump, "#aec7e8", "|"))
        for kind, label, color in ((EV_VIOLATION, "violation", "#ff7f0e"), (EV_CRASH, "crash", "#000000")):
            rows.append((label, ev["t"][ev["kind"] == kind], color, "x"))
        for tt, rid in zip(ev["t"][ev["kind"] == EV_SCORED], ev["robot"][ev["kind"] == EV_SCORED]):
            ax1.annotate(f"#{rid}", (tt, 0), xytext=(0, 3), textcoords="offset points",
                         fontsize=7, color="#2ca02c", ha="center")
    else:
        ax1.text(0.5, 0.5, "no 'events' topic: the game's own totals are not in this log",
                 transform=ax1.transAxes, ha="center")
    if man is not None:
        mt = ctx.t(man["header"]["stamp_ns"])
        rows.append(("sensed touch (maneuver)", mt[man["kind"] == MAN_TOP_TOUCH], "#c5b0d5", "|"))
        rows.append(("sensed block (maneuver)", mt[man["kind"] == MAN_BLOCK], "#9edae5", "|"))
    for i, (label, times, color, marker) in enumerate(rows):
        ax2.scatter(times, np.full(len(times), i), marker=marker, s=120 if marker == "|" else 50,
                    color=color, lw=1.6)
    ax2.set_yticks(range(len(rows)))
    ax2.set_yticklabels([f"{r[0]} ({len(r[1])})" for r in rows], fontsize=8)
    ax2.set_ylim(-0.7, len(rows) - 0.3)
    ax2.invert_yaxis()
    ax2.grid(axis="x", alpha=0.3)
    rev = ctx.reversals()
    _mark_reversals(ax2, rev, label=False)
    ax1.set_ylabel("running total")
    ax1.grid(alpha=0.3)
    if e is not None:
        ax1.legend(loc="upper left", fontsize=8)
    ax2.set_xlabel("game time [s]")
    ax1.set_title(f"{ctx.title()}: herding timeline (running totals of 'events'; each event below,"
                  " dashed: 20 s reversals)")
    ax1.set_xlim(left=0)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _fig_motor_forces(ctx: _Context, out: Path) -> None:
    truth = _need(ctx.log, "truth", "motor_forces.png")
    traj = _topic(ctx.log, "trajectory")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(12, 5.5))
    t = ctx.t(truth["header"]["stamp_ns"])
    thrust = truth["drone"]["motor_thrust"].astype(float)
    for m in range(thrust.shape[1]):
        ax.plot(t, thrust[:, m], lw=0.6, alpha=0.8, label=f"motor {m + 1} (truth)")
    if traj is not None:
        start = ctx.t(traj["start_ns"])
        stop = start + traj["duration"].astype(float)
        nxt = np.r_[start[1:], np.inf]
        stop = np.minimum(stop, nxt)  # a plan holds until the next one replaces it
        ax.hlines(traj["max_motor_force"].astype(float), start, stop, color="#d62728", lw=1.6,
                  label="plan's peak force (trajectory.max_motor_force)")
        ax.hlines(traj["min_motor_force"].astype(float), start, stop, color="#1f77b4", lw=1.6,
                  label="plan's minimum force (trajectory.min_motor_force)")
    band = ctx._cfg("mission", "traj", "force_limits")
    if isinstance(band, list) and len(band) == 2:
        for i, y in enumerate(band):
            ax.axhline(y, color="#444444", ls="--", lw=1.0,
                       label=f"planner's force band {band[0]:g}..{band[1]:g} N" if i == 0 else None)
    lo = ctx._cfg("vehicle", "airframe", "motor_min_thrust")
    hi = ctx._cfg("vehicle", "airframe", "motor_max_thrust")
    if lo is not None and hi is not None:
        ax.axhline(lo, color="#999999", ls=":", lw=1.0, label=f"motor range {lo:g}..{hi:g} N")
        ax.axhline(hi, color="#999999", ls=":", lw=1.0)
    ax.set_xlabel("game time [s]")
    ax.set_ylabel("motor force [N]")
    ax.grid(alpha=0.3)
    note = "" if traj is not None else " (no 'trajectory' topic: no plan limits)"
    n = len(traj) if traj is not None else 0
    ax.set_title(
        f"{ctx.title()}: actual motor thrust from truth drone.motor_thrust vs each of the {n} plans' "
        f"max/min_motor_force{note}\n(the polynomials' own forces are not evaluated)", fontsize=10
    )
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ymax = max(float(np.nanmax(thrust)) if thrust.size else 0.0,
               float(band[1]) if isinstance(band, list) and len(band) == 2 else 0.0)
    ax.set_ylim(0, ymax * 1.25 + 1)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


FIGURES: list[tuple[str, Callable[[_Context, Path], None]]] = [
    ("arena.png", _fig_arena),
    ("tracking_error.png", _fig_tracking_error),
    ("mode_probabilities.png", _fig_mode_probabilities),
    ("herding_timeline.png", _fig_herding),
    ("motor_forces.png", _fig_motor_forces),
]


def write_report(log_or_path, out_dir, *, quiet: bool = False, reader: str = "auto") -> list[Path]:
    """Draws every figure the log can give into ``out_dir`` (created); returns their paths.

    ``log_or_path``: an ``m7.Log`` (or anything with its interface) or a path to an MCAP log
    (opened with :func:`open_log` and ``reader``).
    A figure whose topics are missing is skipped with a printed reason; one that fails for
    another reason is reported in one line and left out (``write_report.failures`` lists it).
    Raises :class:`ReportError` for a path that is missing or not an MCAP log.
    """
    log = open_log(log_or_path, reader) if isinstance(log_or_path, (str, Path)) else log_or_path
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctx = _Context(log)
    written: list[Path] = []
    failures: list[str] = []

    def say(msg: str) -> None:
        if not quiet:
            print(msg)

    for name, draw in FIGURES:
        path = out / name
        try:
            draw(ctx, path)
        except _Skip as s:
            say(f"skipped {s}")
            continue
        except Exception as e:  # noqa: BLE001 - one figure's bug must not cost the others
            first = str(e).splitlines()[0] if str(e) else ""
            failures.append(name)
            print(f"failed {name}: {type(e).__name__}: {first}", file=sys.stderr)
            try:
                _plt().close("all")
            except Exception:  # noqa: BLE001
                pass
            continue
        written.append(path)
        say(f"wrote {path}")
    write_report.failures = failures  # type: ignore[attr-defined]
    return written


write_report.failures = []  # type: ignore[attr-defined]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m m7.report",
        description="Draw the figures of one m7 run (PNG) from its MCAP log.",
    )
    ap.add_argument("log", help="the run's MCAP log (m7 sim --log F)")
    ap.add_argument("-o", "--out", metavar="DIR",
                    help="folder for the PNGs [default: <log without .mcap>-report]")
    ap.add_argument("-q", "--quiet", action="store_true", help="print only problems")
    ap.add_argument("--reader", choices=["auto", "m7", "mcap"], default="auto",
                    help="m7.Log (the Rust reader), the pure-Python mcap reader, or auto: m7.Log "
                    "where built [default: auto]")
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.log).with_suffix("").with_name(
        Path(args.log).stem + "-report")
    try:
        log = open_log(args.log, args.reader)
        paths = write_report(log, out, quiet=args.quiet)
    except ReportError as e:
        print(f"m7.report: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"m7.report: {out}: {e.strerror or e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{len(paths)} figure(s) in {out}")
    return 1 if write_report.failures else 0  # type: ignore[attr-defined]


if __name__ == "__main__":
    sys.exit(main())
