"""m7.vision.PlateDetector on a frame drawn from the camera model: a plate where a known world
point projects comes back at that point."""

from __future__ import annotations

import numpy as np
import pytest

import m7

from conftest import ASSETS


def draw_plate(cam, body, centre, colour, radius=0.15):
    """A frame of `cam` with the plate disc at `centre` (world ENU, body attitude level, yaw
    0) filled in `colour` on grey."""
    cv2 = pytest.importorskip("cv2")
    i = cam.intrinsics
    img = np.full((i["height"], i["width"], 3), 90, np.uint8)
    mp, mr = cam.mount
    a = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    rim = np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a),
                           np.full_like(a, centre[2])])
    optical = (rim - body - mp) @ mr  # body = world axes here; optical = Rᵀ (p − t)
    uv = cam.project(optical)
    assert np.isfinite(uv).all()
    cv2.fillPoly(img, [np.round(uv * 16).astype(np.int32)], colour, lineType=cv2.LINE_AA, shift=4)
    return img


def test_a_drawn_plate_is_found_where_it_lies():
    body = np.array([5.0, 5.0, 2.0])
    level = [0.0, 0.0, 0.0, 1.0]
    det = m7.vision.PlateDetector("front", config_dir=ASSETS)
    cam = m7.camera.Camera.from_rig("front", ASSETS)
    for colour, code, centre in (((230, 20, 20), 1, [8.0, 5.3, 0.10]), ((20, 200, 40), 2, [7.0, 4.4, 0.10])):
        img = draw_plate(cam, body, np.array(centre), colour)
        plates = det.detect(img, body, level)
        assert len(plates) == 1, plates
        p = plates[0]
        assert p["color"] == code
        err = np.hypot(*(p["position"][:2] - centre[:2]))
        assert err < 0.02, f"{p['position']} vs {centre}: {err:.3f} m"
        assert p["range"] == pytest.approx(np.linalg.norm(np.array(centre) - body), abs=0.2)
        assert np.all(np.linalg.eigvalsh(p["covariance"]) > 0)
    # Nothing on a grey frame.
    assert det.detect(np.full_like(img, 90), body, level) == []


def test_bad_frames_are_errors():
    det = m7.vision.PlateDetector("front", config_dir=ASSETS)
    with pytest.raises(ValueError, match="calibration is 640x480"):
        det.detect(np.zeros((10, 10, 3), np.uint8), [0, 0, 2], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="RGB"):
        det.detect(np.zeros((10, 10), np.uint8), [0, 0, 2], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="pose"):
        det.detect(np.zeros((480, 640, 3), np.uint8), [0, 0, 2], [0, 0, 0, 0])
    with pytest.raises(KeyError, match="nose"):
        m7.vision.PlateDetector("nose", config_dir=ASSETS)
