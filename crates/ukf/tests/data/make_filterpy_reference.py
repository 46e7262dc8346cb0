"""Reference vectors for crates/ukf/tests/filterpy.rs, from filterpy's UnscentedKalmanFilter
with MerweScaledSigmaPoints (pip install filterpy==1.4.5 numpy scipy).

The problem: a robot [x, y, heading, speed] turning at 0.3 rad/s with its heading crossing +-pi,
seen as range and bearing from a beacon placed so that the bearing also crosses +-pi. Angles
are averaged as directions and their residuals wrapped to [-pi, pi), as the Rust filter does.

    python3 crates/ukf/tests/data/make_filterpy_reference.py > crates/ukf/tests/data/filterpy_reference.json
"""
import json
import math
import sys

import numpy as np
import filterpy
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

DT = 0.5
BEACON = np.array([5.0, 0.1])


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def fx(x, dt):
    px, py, h, v = x
    return np.array([px + v * math.cos(h) * dt, py + v * math.sin(h) * dt, h + 0.3 * dt, v])


def hx(x):
    dx, dy = x[0] - BEACON[0], x[1] - BEACON[1]
    return np.array([math.hypot(dx, dy), math.atan2(dy, dx)])


def circular_mean(sigmas, wm, angles):
    m = np.dot(wm, sigmas)
    for a in angles:
        m[a] = math.atan2(np.dot(wm, np.sin(sigmas[:, a])), np.dot(wm, np.cos(sigmas[:, a])))
    return m


def residual(angles):
    def f(a, b):
        d = np.subtract(a, b)
        for i in angles:
            d[i] = wrap(d[i])
        return d
    return f


points = MerweScaledSigmaPoints(4, alpha=0.3, beta=2.0, kappa=-1.0)
ukf = UnscentedKalmanFilter(
    dim_x=4, dim_z=2, dt=DT, hx=hx, fx=fx, points=points,
    x_mean_fn=lambda s, w: circular_mean(s, w, [2]),
    z_mean_fn=lambda s, w: circular_mean(s, w, [1]),
    residual_x=residual([2]), residual_z=residual([1]),
)
ukf.x = np.array([1.0, 0.05, 2.9, 1.2])
ukf.P = np.array([
    [0.30, 0.02, 0.01, 0.00],
    [0.02, 0.25, 0.00, 0.01],
    [0.01, 0.00, 0.10, 0.00],
    [0.00, 0.01, 0.00, 0.05],
])
ukf.Q = np.diag([0.01, 0.01, 0.004, 0.002])
ukf.R = np.diag([0.04, 0.0025])
measurements = [[4.05, -3.12], [3.95, 3.09], [3.80, 3.02]]

out = {
    "filterpy": filterpy.__version__,
    "alpha": 0.3, "beta": 2.0, "kappa": -1.0, "dt": DT, "beacon": BEACON.tolist(),
    "x0": ukf.x.tolist(), "P0": ukf.P.tolist(), "Q": ukf.Q.tolist(), "R": ukf.R.tolist(),
    "Wm": points.Wm.tolist(), "Wc": points.Wc.tolist(),
    "sigmas0": points.sigma_points(ukf.x, ukf.P).tolist(),
    "steps": [],
}
for z in measurements:
    ukf.predict()
    step = {"x_prior": ukf.x.tolist(), "P_prior": ukf.P.tolist(), "sigmas_f": ukf.sigmas_f.tolist()}
    ukf.update(np.array(z))
    ukf.x[2] = wrap(ukf.x[2])
    step.update({"z": z, "zp": ukf.zp.tolist() if hasattr(ukf, "zp") else None,
                 "S": ukf.S.tolist(), "K": ukf.K.tolist(),
                 "x_post": ukf.x.tolist(), "P_post": ukf.P.tolist()})
    out["steps"].append(step)
json.dump(out, sys.stdout, indent=1)
sys.stdout.write("\n")
