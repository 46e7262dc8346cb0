"""m7.camera against OpenCV's model (cv2.projectPoints / cv2.undistortPoints)."""

from __future__ import annotations

import numpy as np
import pytest

import m7

from conftest import ASSETS


def test_project_and_undistort_match_opencv():
    cv2 = pytest.importorskip("cv2")
    cam = m7.camera.Camera.from_rig("down", ASSETS)
    i = cam.intrinsics
    k = np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1.0]])
    d = np.array(i["distortion"])
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(-0.6, 0.6, 200), rng.uniform(-0.45, 0.45, 200), np.ones(200)])
    pts *= rng.uniform(0.5, 4.0, (200, 1))
    uv = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k, d)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6
    xy = cam.undistort(uv)
    assert np.abs(xy - pts[:, :2] / pts[:, 2:]).max() < 1e-9
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), k, d, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    assert np.abs(xy - ref.reshape(-1, 2)).max() < 1e-6


def test_the_rig_and_bad_input():
    cam = m7.camera.Camera.from_rig("down", ASSETS)
    p, r = cam.mount
    # The down camera looks along body -z: its optical axis (third column) is -z.
    assert np.allclose(r[:, 2], [0, 0, -1], atol=1e-9)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.isnan(cam.project([[0.0, 0.0, -1.0]])).all()
    pinhole = m7.camera.Camera(640, 480, 400.0, 400.0, 320.0, 240.0)
    assert np.allclose(pinhole.project([[0.5, -0.25, 2.0]]), [[420.0, 190.0]])
    with pytest.raises(KeyError, match="no camera `nose`"):
        m7.camera.Camera.from_rig("nose", ASSETS)
    with pytest.raises(ValueError, match="rows of 3"):
        cam.project([[1.0, 2.0]])
