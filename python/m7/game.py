"""A game in this process: the code of ``m7 sim``."""

from __future__ import annotations

import json
import os
from typing import Any, Mapping

from . import _m7

__all__ = ["sim"]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def overrides(config: Mapping[str, Any] | None) -> list[str]:
    """``{"arena.seed": 3}`` → ``["arena.seed=3"]`` (``--set`` strings; values as TOML)."""
    return [f"{k}={_value(v)}" for k, v in (config or {}).items()]


def sim(
    seed: int | None = None,
    duration: float | None = None,
    perfect_info: bool = False,
    config: Mapping[str, Any] | None = None,
    log: str | os.PathLike | None = None,
    render: bool = False,
    config_dir: str | os.PathLike | None = None,
) -> dict:
    """Plays one game as ``m7 sim`` does and returns its summary (what ``--summary-json``
    writes: ``targets_over_green``, ``top_touches``, ``blocks``, ``violations``, ``crash``,
    ``stages``, ...).

    ``config`` overrides configuration values, ``{"file.key": value}`` (``--set``);
    ``render=False`` is ``--no-render`` (the truth-only game, seconds; rendered games run at
    about 0.35x real time on a CPU); ``log`` None keeps no log. A crash of the drone ends the
    game and is in the summary; a bad configuration raises :class:`m7.M7Error`. The GIL is
    released while the game runs.
    """
    text = _m7.sim(
        seed=seed,
        duration=duration,
        perfect_info=perfect_info,
        overrides=overrides(config),
        log=None if log is None else os.fspath(log),
        render=render,
        config_dir=None if config_dir is None else os.fspath(config_dir),
    )
    return json.loads(text)
