"""The target tracker of the ``ukf`` stage (unscented mixture filters per robot), stepped on
detections by hand.

    t = m7.ukf.Tracker()                       # mission.toml [tracking], arena.toml
    t.update([("red", 4.0, 5.0, 0.01)], classes=["red", "green"])
    t.predict(1 / 30)
    t.estimates()                              # list of dicts (id, class, mean, cov, ...)

This stepper gives the tracker no footprint (where the cameras looked): a track that is not
detected is not counted as missed, unlike in the stage, which computes it from the pose.
"""

from __future__ import annotations

import json
import os
from typing import Any, Iterable, Mapping

import numpy as np

from . import _m7
from .game import overrides

__all__ = ["Tracker"]


class Tracker:
    """An empty tracker at time ``t`` [s]."""

    def __init__(self, t: float = 0.0, config: Mapping[str, Any] | None = None,
                 config_dir: str | os.PathLike | None = None):
        self._t = _m7.Tracker(float(t), None if config_dir is None else os.fspath(config_dir),
                              overrides(config))

    @property
    def time(self) -> float:
        """The tracker's time [s]."""
        return self._t.time()

    def predict(self, dt: float) -> None:
        """Predicts every track ``dt`` [s] ahead."""
        self._t.predict(float(dt))

    def update(self, detections: Iterable, classes: Iterable[str] = ("red", "green", "obstacle")) -> None:
        """Fuses one perception cycle: ``(class, x, y, sigma)`` or ``(class, x, y, cov2x2)``
        per detection (world ENU [m]; class ``red``, ``green`` or ``obstacle``) and the
        ``classes`` the cycle looked for."""
        ds = []
        for d in detections:
            c, x, y, s = d
            cov = np.asarray(s, dtype=float)
            cov = np.eye(2) * float(cov) ** 2 if cov.ndim == 0 else cov.reshape(2, 2)
            ds.append((str(c), float(x), float(y), [float(v) for v in cov.ravel()]))
        self._t.update(ds, [str(c) for c in classes])

    def estimates(self) -> list[dict]:
        """The published tracks: id, class, status, mean (x, y [m], heading [rad]), cov
        (3×3), speed [m/s], mode_probabilities (msgs::robot_mode order), time_in_mode [s],
        last_seen [s], components."""
        out = json.loads(self._t.estimates_json())
        for e in out:
            e["mean"] = np.array(e["mean"])
            e["cov"] = np.array(e["cov"]).reshape(3, 3)
            e["mode_probabilities"] = np.array(e["mode_probabilities"])
        return out
