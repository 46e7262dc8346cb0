"""The minimum-time trajectory planner (``m7 traj``, the ``traj`` stage's) on arrays.

    r = m7.traj.plan([[2, 2, 0.5], [8, 5, 2.5], [12, 12, 2.5]])
    r["duration_s"], r["peak_motor_force_n"]
    r["samples"]["t"], r["samples"]["position"]   # (N,), (N, 3)
    r["samples"]["motor_forces"]                  # (N, 4) [N], the flatness feed-forward
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping, Sequence

import numpy as np

from . import _m7
from .game import overrides

__all__ = ["plan"]

# Column groups of the sampled trajectory (m7 traj --csv's columns).
_GROUPS = {
    "t": (0, 1),
    "position": (1, 4),
    "velocity": (4, 7),
    "acceleration": (7, 10),
    "jerk": (10, 13),
    "snap": (13, 16),
    "yaw": (16, 17),
    "yaw_rate": (17, 18),
    "attitude": (18, 22),
    "body_rate": (22, 25),
    "thrust": (25, 26),
    "motor_forces": (26, 30),
}


def _f(x: float) -> str:
    return repr(float(x))


def _rows(a, width: Sequence[int], what: str) -> str:
    """Rows (each of one of the `width` lengths; they may differ) → "x,y,z; x,y,z"."""
    rows = [np.asarray(r, dtype=float).ravel() for r in a]
    for r in rows:
        if r.size not in width:
            raise ValueError(
                f"{what}: expected rows of {' or '.join(map(str, width))} numbers, got one of {r.size}"
            )
    return "; ".join(",".join(_f(x) for x in r) for r in rows)


def _vec(v, n: int, what: str) -> str | None:
    if v is None:
        return None
    v = np.asarray(v, dtype=float).ravel()
    if v.size != n:
        raise ValueError(f"{what}: expected {n} numbers, got {v.size}")
    return ",".join(_f(x) for x in v)


def plan(
    waypoints,
    start_velocity=None,
    end_velocity=None,
    free_end: bool = False,
    altitude=None,
    unbounded: bool = False,
    keep_out=None,
    margin: float = 0.3,
    force_limits=None,
    max_accel_xy: float | None = None,
    initial_time: float | None = None,
    step: float = 0.01,
    config: Mapping[str, Any] | None = None,
    config_dir: str | os.PathLike | None = None,
) -> dict:
    """Plans a minimum-time trajectory through ``waypoints`` (rows of x, y, z [, yaw] world
    ENU [m], yaw [deg]; the first is the start) as ``m7 traj`` does, on ``vehicle.toml``'s
    vehicle: every motor within its thrust limits. Returns ``m7 traj --json``'s keys
    (``duration_s``, ``segment_durations_s``, ``peak_motor_force_n``, ``min_motor_force_n``,
    ``force_limits_n``, ``solves``, ...) and ``samples``: a dict of arrays every ``step``
    seconds (``t`` [s], ``position``/``velocity``/... world ENU, ``yaw`` [rad], ``attitude``
    (w, x, y, z), ``body_rate`` [rad/s], ``thrust`` [N], ``motor_forces`` [N]).

    ``keep_out``: rows of x, y, radius [m] (obstacle poles); ``altitude``: (floor, ceiling)
    [m]; ``force_limits``: (min, max) [N]; ``max_accel_xy``: the largest horizontal specific
    thrust, |horizontal acceleration + drag per mass × horizontal velocity| [m/s²] (the
    result's ``peak_horizontal_accel_mps2``; default: only the force band limits it). A problem the planner cannot solve raises
    :class:`m7.M7Error` with its reason.
    """
    summary, data, columns = _m7.traj_plan(
        waypoints=_rows(waypoints, (3, 4), "waypoints"),
        start_velocity=_vec(start_velocity, 3, "start_velocity"),
        end_velocity=_vec(end_velocity, 3, "end_velocity"),
        free_end=free_end,
        altitude=_vec(altitude, 2, "altitude"),
        unbounded=unbounded,
        keep_out=None if keep_out is None else _rows(keep_out, (3,), "keep_out"),
        margin=float(margin),
        force_limits=_vec(force_limits, 2, "force_limits"),
        max_accel_xy=None if max_accel_xy is None else float(max_accel_xy),
        initial_time=initial_time,
        step=float(step),
        config_dir=None if config_dir is None else os.fspath(config_dir),
        overrides=overrides(config),
    )
    r = json.loads(summary)
    ncol = len(columns.split(","))
    table = np.frombuffer(data, dtype="<f8").reshape(-1, ncol)
    s = {}
    for k, (a, b) in _GROUPS.items():
        s[k] = table[:, a] if b - a == 1 else table[:, a:b]
    r["samples"] = s
    r["columns"] = columns.split(",")
    return r
