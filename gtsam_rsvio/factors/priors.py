"""Priors a VIO window needs: the gauge, the line delay and its bounds.

Gauge: visual-inertial odometry leaves the world position (3) and the yaw (1) unobservable
(roll and pitch are fixed by gravity), so the window fixes exactly those four directions of its
first control point: a C++ ``PriorFactorPoint3`` on ``p_k`` and a 1-row yaw prior on ``R_k``:

    r_yaw = e_z^T Log(R_k R_ref^T) / sigma      (rotation about world z, left/world tangent)
    d r_yaw / d delta = e_z^T Jr^-1(phi) R_ref   (phi = Log(R_k R_ref^T), right perturbation of
                                                  R_k: R_k Exp(d) R_ref^T = Exp(phi) Exp(R_ref d))

Line delay and time offset: a Gaussian prior (C++ ``PriorFactorDouble``) and soft bounds, a
1-row factor that is zero inside ``[lo, hi]`` and grows linearly outside, ``r = (td - hi)/sigma``
above, ``(lo - td)/sigma`` below (its Jacobian is +-1/sigma outside, 0 inside). Keep the bounds
inside the ``line_delay_range_s`` the visual factors were built for (``visual`` module). Their
arguments are in seconds (s/row); they are converted to the key's unit
(``keys.line_delay_unit_s``, ``keys.time_offset_unit_s``, :mod:`gtsam_rsvio.keys`) here.

Mean-row time: what a search of the offset from tracks and the gyro fixes, when it also has to
estimate the line delay, is the time of the mean observation row ``vbar``, not of the first row
(``estimator/initialization/time_offset.py``). With the online offset ``o`` (on top of the
calibrated one, which the search set for the line delay ``td0``) and the line delay ``td``,

    r = (o + vbar (td - td0)) / sigma,      d r / d o = u_o / sigma,  d r / d td = vbar u_td / sigma

(``u``: seconds per key unit), linear in both keys.
"""

from __future__ import annotations

import math
from functools import partial

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors.base import make_factor
from gtsam_rsvio.keys import KeyScheme, resolve
from gtsam_rsvio.trajectory.so3 import logmap, right_jacobian_inv


def _yaw_error(key, R_ref, this, values, H):
    R = values.atRot3(key).matrix()
    phi = np.empty(3)
    logmap(R @ R_ref.T, phi)
    if H is not None:
        Jinv = np.empty((3, 3))
        right_jacobian_inv(phi, Jinv)
        H[0] = (Jinv[2:3, :] @ R_ref).reshape(1, 3)
    return phi[2:3].copy()


def yaw_prior_factor(key: int, R_ref: np.ndarray, sigma_rad: float,
                     validate: bool | None = None) -> gtsam.CustomFactor:
    """Prior on the yaw (rotation about world z) of the Rot3 at ``key`` relative to ``R_ref``."""
    if not (sigma_rad > 0 and math.isfinite(sigma_rad)):
        raise ConfigError(f"yaw sigma must be positive, got {sigma_rad!r}")
    R_ref = np.ascontiguousarray(R_ref, dtype=np.float64).reshape(3, 3)
    return make_factor(gtsam.noiseModel.Isotropic.Sigma(1, sigma_rad), [key],
                       partial(_yaw_error, key, R_ref), [3], "yaw prior", validate)


def gauge_prior_factors(k: int, R_W_B: np.ndarray, p_W_B: np.ndarray, sigma_pos_m: float = 1e-3,
                        sigma_yaw_rad: float = 1e-3, validate: bool | None = None,
                        keys: KeyScheme | None = None) -> list:
    """Position and yaw priors on control point ``k`` (keys ``r<k>``, ``p<k>`` of ``keys``)."""
    ks = resolve(keys)
    return [
        gtsam.PriorFactorPoint3(ks.pos_key(k), np.asarray(p_W_B, dtype=np.float64),
                                gtsam.noiseModel.Isotropic.Sigma(3, sigma_pos_m)),
        yaw_prior_factor(ks.rot_key(k), R_W_B, sigma_yaw_rad, validate),
    ]


def _double_prior(key: int, mean: float, sigma: float, what: str) -> gtsam.PriorFactorDouble:
    if not (sigma > 0 and math.isfinite(sigma)):
        raise ConfigError(f"{what} prior sigma must be positive, got {sigma!r}")
    if not math.isfinite(mean):
        raise ConfigError(f"{what} prior mean must be finite, got {mean!r}")
    return gtsam.PriorFactorDouble(key, float(mean), gtsam.noiseModel.Isotropic.Sigma(1, float(sigma)))


def line_delay_prior_factor(mean_s: float, sigma_s: float, key: int | None = None,
                            keys: KeyScheme | None = None) -> gtsam.PriorFactorDouble:
    """Gaussian prior on the line delay: mean and sigma in s/row, converted to the key's unit."""
    ks = resolve(keys)
    u = ks.line_delay_unit_s
    return _double_prior(ks.line_delay_key() if key is None else key, mean_s / u, sigma_s / u, "line-delay")


def time_offset_prior_factor(mean_s: float, sigma_s: float, key: int | None = None,
                             keys: KeyScheme | None = None) -> gtsam.PriorFactorDouble:
    """Gaussian prior on the camera-IMU time offset: mean and sigma in s, converted to the key's unit."""
    ks = resolve(keys)
    u = ks.time_offset_unit_s
    return _double_prior(ks.time_offset_key() if key is None else key, mean_s / u, sigma_s / u, "time-offset")


def _mean_row_error(k_off, k_td, u_off, u_td, vbar, td0, this, values, H):
    e = values.atDouble(k_off) * u_off + vbar * (values.atDouble(k_td) * u_td - td0)
    if H is not None:
        H[0] = np.array([[u_off]])
        H[1] = np.array([[vbar * u_td]])
    return np.array([e])


def mean_row_time_prior_factor(mean_row_px: float, line_delay_ref_s: float, sigma_s: float,
                               keys: KeyScheme | None = None, validate: bool | None = None) -> gtsam.CustomFactor:
    """Prior on the mean row's time ``o + vbar (td - td0)`` around 0 (module docstring): the
    online offset and the line delay may trade along the row times the data leave free."""
    if not (sigma_s > 0 and math.isfinite(sigma_s)):
        raise ConfigError(f"mean-row time prior sigma must be positive, got {sigma_s!r}")
    if not (math.isfinite(mean_row_px) and mean_row_px >= 0 and math.isfinite(line_delay_ref_s)):
        raise ConfigError(f"mean row {mean_row_px!r} px and line delay {line_delay_ref_s!r} s must be finite")
    ks = resolve(keys)
    k_off, k_td = ks.time_offset_key(), ks.line_delay_key()
    return make_factor(gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_s)), [k_off, k_td],
                       partial(_mean_row_error, k_off, k_td, ks.time_offset_unit_s, ks.line_delay_unit_s,
                               float(mean_row_px), float(line_delay_ref_s)), [1, 1], "mean-row time prior", validate)


def _bounds_error(key, lo, hi, this, values, H):
    x = values.atDouble(key)
    if x > hi:
        e, j = x - hi, 1.0
    elif x < lo:
        e, j = lo - x, -1.0
    else:
        e, j = 0.0, 0.0
    if H is not None:
        H[0] = np.array([[j]])
    return np.array([e])


def bounds_factor(key: int, lo: float, hi: float, sigma: float,
                  validate: bool | None = None) -> gtsam.CustomFactor:
    """Soft bounds ``lo <= x <= hi`` on a double key: zero inside, linear outside (sigma units)."""
    if not (lo <= hi) or not (sigma > 0 and math.isfinite(sigma)):
        raise ConfigError(f"bounds need lo <= hi and sigma > 0, got {lo!r}, {hi!r}, {sigma!r}")
    return make_factor(gtsam.noiseModel.Isotropic.Sigma(1, sigma), [key],
                       partial(_bounds_error, key, float(lo), float(hi)), [1], "bounds", validate)


def line_delay_bounds_factor(lo_s: float = 0.0, hi_s: float = 1e-4, sigma_s: float = 1e-7,
                             key: int | None = None, validate: bool | None = None,
                             keys: KeyScheme | None = None) -> gtsam.CustomFactor:
    """Soft bounds on the line delay (s/row, converted to the key's unit); default [0, 100 us],
    0.1 us per sigma outside."""
    ks = resolve(keys)
    u = ks.line_delay_unit_s
    return bounds_factor(ks.line_delay_key() if key is None else key, lo_s / u, hi_s / u, sigma_s / u, validate)


def time_offset_bounds_factor(lo_s: float, hi_s: float, sigma_s: float = 1e-6, key: int | None = None,
                              validate: bool | None = None, keys: KeyScheme | None = None) -> gtsam.CustomFactor:
    """Soft bounds on the camera-IMU time offset (s, converted to the key's unit)."""
    ks = resolve(keys)
    u = ks.time_offset_unit_s
    return bounds_factor(ks.time_offset_key() if key is None else key, lo_s / u, hi_s / u, sigma_s / u, validate)
