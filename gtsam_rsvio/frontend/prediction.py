"""Gyro-aided KLT initialisation: the camera rotation between two frames from raw gyro samples.

``R_Bprev_Bcur = prod_k Exp(omega_k dt_k)`` over the samples between ``t0`` and ``t1``
(piecewise-constant rate, sample k holding on ``[t_k, t_{k+1})``, the interval clipped to
``[t0, t1]``; the bias is subtracted when given), and ``R_Cprev_Ccur = R_B_C^T R_Bprev_Bcur R_B_C``.
Pass the frames' mid-row times for a rolling-shutter camera (``t_frame + (H-1)/2 line_delay``).
"""

from __future__ import annotations

import numpy as np

from gtsam_rsvio.sensors import ImuSamples


def _exp(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K


def gyro_rotation(imu: ImuSamples, t0_ns: int, t1_ns: int, R_B_C: np.ndarray | None = None,
                  bias_gyro_rad_s: np.ndarray | None = None) -> np.ndarray:
    """``R_Bprev_Bcur`` (or ``R_Cprev_Ccur`` when ``R_B_C`` is given) from ``t0_ns`` to ``t1_ns``."""
    if t1_ns < t0_ns:
        raise ValueError("t1_ns must not precede t0_ns")
    t = imu.t_ns
    i0 = max(int(np.searchsorted(t, t0_ns, side="right")) - 1, 0)
    i1 = int(np.searchsorted(t, t1_ns, side="left"))
    b = np.zeros(3) if bias_gyro_rad_s is None else np.asarray(bias_gyro_rad_s, float)
    R = np.eye(3)
    for k in range(i0, max(i1, i0 + 1)):
        a = max(int(t[k]), t0_ns)
        e = min(int(t[k + 1]) if k + 1 < len(t) else t1_ns, t1_ns)
        if e > a:
            R = R @ _exp((imu.gyro_rad_s[k] - b) * ((e - a) * 1e-9))
    if R_B_C is None:
        return R
    R_B_C = np.asarray(R_B_C, float)
    return R_B_C.T @ R @ R_B_C
