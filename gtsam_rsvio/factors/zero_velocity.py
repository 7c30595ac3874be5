"""Zero-velocity prior on the spline: the device at rest at a time.

At rest a monocular camera sees no parallax. New tracks cannot be triangulated, and the inverse
depths in the window can go towards 0 (points at infinity), where the image no longer ties the
translation. What is left to hold the position is the accelerometer integrated twice. On real
EuRoC V1_01 (a multicopter on the ground for its first 5 s, its rotors shaking the IMU at
0.2-1.2 m/s^2) this drifted: with knots 0.03 or 0.04 s the window reached 0.45 m/s after 3 s
at rest and diverged (APE 13-89 m over 30 s, at f97f4df; with this prior 3.4-3.7 cm). When the IMU and the images both say
"at rest" (:func:`~gtsam_rsvio.estimator.initialization.static.at_rest`, the test the static
initialization uses), this factor states it.

Residual (3 rows), t fixed, the velocity of the position spline (paper eq. 1-4):

    r = v_W_B(t) = sum_k w_vel_k(u) p_k,     d r / d p_k = w_vel_k(u) I,

with ``w_vel_k`` the cumulative basis' derivative weights of the four position control points
supporting t (``kernels_nonuniform.evaluate``'s ``w_vel``: the derivative of ``p(t) = sum_k w_pos_k p_k``,
1/dt per unit of u). The rotation spline is not involved: the gyro measures the rotation rate
at rest directly.

Keys: p_i..p_{i+3} supporting t.
"""

from __future__ import annotations

from functools import partial

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors.base import SplineLayout, make_factor
from gtsam_rsvio.keys import KeyScheme, resolve
from gtsam_rsvio.trajectory import kernels_nonuniform as kn


def _velocity_weights(u: np.ndarray, Mc: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """``w_vel`` (4,) of the four position control points at fraction ``u`` (rotations do not
    enter the position spline: identity rotations are passed)."""
    R4 = np.broadcast_to(np.eye(3), (4, 3, 3)).copy()
    out = kn.evaluate_local(R4, np.zeros((4, 3)), u, Mc, dt_s, True, False)
    return np.asarray(out[9][0], dtype=np.float64)


def _zero_velocity_error(pos_keys, w_vel, this, values, H):
    p4 = np.stack([np.asarray(values.atPoint3(k), dtype=np.float64) for k in pos_keys])
    e = w_vel @ p4
    if H is not None:
        for k in range(4):
            H[k] = w_vel[k] * np.eye(3)
    return e


def spline_zero_velocity_factor(layout: SplineLayout, t_s: float, sigma_m_s: float,
                                validate: bool | None = None, keys: KeyScheme | None = None) -> gtsam.CustomFactor:
    """Prior ``v_W_B(t_s) = 0`` with ``sigma_m_s`` (m/s) per axis (module docstring); the four
    position control points supporting ``t_s`` named by ``keys``."""
    if not (sigma_m_s > 0 and np.isfinite(sigma_m_s)):
        raise ConfigError(f"zero-velocity sigma must be positive and finite, got {sigma_m_s!r}")
    i, u, Mc, dt = layout.basis_at(float(t_s))
    if i[0] < 0:
        raise ConfigError(f"time {t_s!r} s is before the first knot (negative control-point index)")
    ks = resolve(keys)
    pos_keys = [ks.pos_key(int(i[0]) + k) for k in range(4)]
    fn = partial(_zero_velocity_error, pos_keys, _velocity_weights(np.ascontiguousarray(u), Mc, dt))
    return make_factor(gtsam.noiseModel.Isotropic.Sigma(3, float(sigma_m_s)), pos_keys, fn, [3] * 4,
                       "spline zero velocity", validate)
