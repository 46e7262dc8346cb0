"""The ``vision`` stage's plate detector on frames given by hand.

    det = m7.vision.PlateDetector("front")          # vision.toml [plates], the rig's camera
    plates = det.detect(rgb, position, orientation)  # (H, W, 3) uint8; body pose, world ENU
    plates[0]["position"], plates[0]["color"]        # [m]; 1 red, 2 green (msgs::color)
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping

import numpy as np

from . import _m7
from .game import overrides

__all__ = ["PlateDetector"]


class PlateDetector:
    """The plate detector of the rig's colour camera ``camera`` (``front``, ``left``, ...)."""

    def __init__(self, camera: str, config: Mapping[str, Any] | None = None,
                 config_dir: str | os.PathLike | None = None):
        self._d = _m7.PlateDetector(camera, None if config_dir is None else os.fspath(config_dir),
                                    overrides(config))

    def detect(self, image, position, orientation) -> list[dict]:
        """The plates in ``image`` ((H, W, 3) uint8 RGB, the camera's size) seen with the body
        at ``position`` (world ENU [m]) and ``orientation`` (body FLU → ENU quaternion
        ``[x, y, z, w]``): dicts of color (1 red, 2 green), position (world ENU [m], on the
        plate plane), covariance (2×2 [m²]), pixel [px], pixels, visible, range [m], fitted,
        confidence."""
        img = np.ascontiguousarray(image, dtype=np.uint8)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got shape {img.shape}")
        h, w, c = img.shape
        out = json.loads(self._d.detect(img.tobytes(), w, h, c, [float(v) for v in position],
                                        [float(v) for v in orientation]))
        for p in out:
            p["position"] = np.array(p["position"])
            p["covariance"] = np.array(p["covariance"]).reshape(2, 2)
        return out
