"""New control points predicted from the IMU (paper sec. III-D: "new control points ... are
initialized by the predicted poses from IMU measurements").

From the spline's state at a reference time t_r (the newest optimized frame), strapdown
integration of bias-corrected samples, zero-order hold between samples:

    R <- R Exp((w_m - b_g) h),   a_W = R (a_m - b_a) + g_W,
    p <- p + v h + a_W h^2 / 2,  v <- v + a_W h

(a_W with the rotation at the start of the step). Control point k is placed at the predicted
pose at knot time ``t_{k-1}``: the pose at u = 0 of segment i lies near control point i + 1
(``conventions.md``). Beyond the last IMU sample the state is extrapolated at constant velocity
and angular rate.
"""

from __future__ import annotations

import numpy as np

from gtsam_rsvio.trajectory.so3 import exp_np
from gtsam_rsvio.trajectory.spline import SplitSpline


def propagate(R0, p0, v0, t_from_s, t_to_s, imu_t_s, gyro, acc, b_g, b_a, g_W):
    """Integrate from ``t_from_s`` to ``t_to_s`` (``t_to_s >= t_from_s``); returns R, p, v.

    ``imu_t_s`` (N,) increasing with gyro/acc (N,3). The sample at or before each instant is held.
    """
    R = np.array(R0, dtype=np.float64)
    p = np.array(p0, dtype=np.float64)
    v = np.array(v0, dtype=np.float64)
    if t_to_s <= t_from_s or len(imu_t_s) == 0:
        return R, p, v
    k = max(int(np.searchsorted(imu_t_s, t_from_s, side="right")) - 1, 0)
    t = t_from_s
    w = gyro[k] - b_g
    while t < t_to_s:
        t_next = imu_t_s[k + 1] if k + 1 < len(imu_t_s) else np.inf
        t_step_end = min(t_next, t_to_s)
        h = t_step_end - t
        w = gyro[k] - b_g
        a_W = R @ (acc[k] - b_a) + g_W
        p = p + v * h + 0.5 * a_W * h * h
        v = v + a_W * h
        R = R @ exp_np(w * h)
        t = t_step_end
        if t >= t_next:
            k += 1
    return R, p, v


class ImuPredictor:
    """Predictor for :meth:`SplitSpline.extend_to` that integrates the IMU from a reference time."""

    def __init__(self, imu_t_s, gyro, acc, b_g, b_a, g_W, t_ref_s: float):
        self.imu_t_s = np.asarray(imu_t_s, dtype=np.float64)
        self.gyro = np.asarray(gyro, dtype=np.float64)
        self.acc = np.asarray(acc, dtype=np.float64)
        self.b_g = np.asarray(b_g, dtype=np.float64)
        self.b_a = np.asarray(b_a, dtype=np.float64)
        self.g_W = np.asarray(g_W, dtype=np.float64)
        self.t_ref_s = float(t_ref_s)
        self._state = None

    def __call__(self, spline: SplitSpline, k: int):
        if self._state is None:
            ev = spline.evaluate(self.t_ref_s)
            self._state = (self.t_ref_s, ev.R_W_B[0], ev.p_W_B[0], ev.v_W_B[0])
        t_target = float(spline.knot_time(k - 1))
        t0, R, p, v = self._state
        if t_target > t0:
            R, p, v = propagate(R, p, v, t0, t_target, self.imu_t_s, self.gyro, self.acc,
                                self.b_g, self.b_a, self.g_W)
            self._state = (t_target, R, p, v)
        return R, p
