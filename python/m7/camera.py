"""The camera model of every perception stage (pinhole, OpenCV's radial-tangential
distortion), on arrays.

    cam = m7.camera.Camera.from_rig("down")          # cameras.toml + vehicle.toml's mount
    uv = cam.project(points_optical)                  # (N, 3) [m] -> (N, 2) [px]
    xy = cam.undistort(uv)                            # (N, 2) [px] -> (N, 2) normalised
"""

from __future__ import annotations

import os

import numpy as np

from . import _m7

__all__ = ["Camera"]


def _rows(a, n: int, what: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype="<f8")
    if a.ndim == 1:
        a = a.reshape(1, -1)
    if a.ndim != 2 or a.shape[1] != n:
        raise ValueError(f"{what}: expected rows of {n} numbers, got shape {a.shape}")
    return a


class Camera:
    """A camera: intrinsics and its mount on the body."""

    def __init__(self, width, height, fx, fy, cx, cy, distortion=(0, 0, 0, 0, 0), name="camera"):
        self._c = _m7.Camera(int(width), int(height), float(fx), float(fy), float(cx), float(cy),
                             [float(d) for d in distortion], name)

    @classmethod
    def from_rig(cls, name: str, config_dir: str | os.PathLike | None = None) -> "Camera":
        """The rig's camera ``name`` (``down``, ``front``, ..., ``stereo_left``) from
        ``cameras.toml`` and ``vehicle.toml`` in ``config_dir`` (default ``./assets``)."""
        self = cls.__new__(cls)
        self._c = _m7.Camera.from_rig(name, None if config_dir is None else os.fspath(config_dir))
        return self

    @property
    def intrinsics(self) -> dict:
        """width, height [px], fx, fy, cx, cy [px], distortion (k1, k2, p1, p2, k3)."""
        w, h, fx, fy, cx, cy, d = self._c.intrinsics()
        return {"width": w, "height": h, "fx": fx, "fy": fy, "cx": cx, "cy": cy, "distortion": list(d)}

    @property
    def mount(self) -> tuple[np.ndarray, np.ndarray]:
        """Optical centre in the body frame (FLU) [m] and the rotation optical → body (3×3)."""
        p, r = self._c.mount()
        return np.array(p), np.array(r).reshape(3, 3)

    def project(self, points) -> np.ndarray:
        """Points in the optical frame, (N, 3) [m] → pixels (N, 2) [px]; NaN behind it."""
        a = _rows(points, 3, "points")
        return np.frombuffer(self._c.project(a.tobytes()), dtype="<f8").reshape(-1, 2)

    def undistort(self, pixels) -> np.ndarray:
        """Pixels (N, 2) [px] → undistorted normalised coordinates (N, 2): the ray through
        each pixel is (x, y, 1) in the optical frame; NaN where the model does not invert."""
        a = _rows(pixels, 2, "pixels")
        return np.frombuffer(self._c.undistort(a.tobytes()), dtype="<f8").reshape(-1, 2)
