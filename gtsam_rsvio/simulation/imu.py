"""IMU synthesis from the truth spline.

At the sample times ``t_k = k / rate`` (exact int64 ns, ``k = 0 .. N-1``), with ``f_B = R_W_B^T
(acc_W - g_W)`` the specific force, ``g_W = (0, 0, -g)``:

    omega_meas_k = M_g omega_B(t_k) + G f_B(t_k) + b_g,k + n_g,k + c_g,k
    a_meas_k     = M_a f_B(t_k)                + b_a,k + n_a,k + c_a,k

(``M``, ``G``, ``c``: the effects of :class:`~gtsam_rsvio.simulation.config.EffectsConfig`,
identity / zero by default).

Discretisation of the continuous densities (``sigma_c`` in units/sqrt(Hz), step ``dt = 1/rate``):

- white noise: ``n_k ~ N(0, sigma_d^2 I)``, ``sigma_d = sigma_c sqrt(rate)`` (the average of
  white noise of PSD ``sigma_c^2`` over one sample period has variance ``sigma_c^2 / dt``);
- bias random walk: ``b_{k+1} = b_k + sigma_rw sqrt(dt) w_k``, ``w_k ~ N(0, I)``
  (the integral of white noise of PSD ``sigma_rw^2`` over dt has variance ``sigma_rw^2 dt``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from gtsam_rsvio.simulation.config import EffectsConfig, ImuConfig
from gtsam_rsvio.timeutil import NS_PER_S, to_rel_s
from gtsam_rsvio.trajectory.spline import SplitSpline


@dataclass(frozen=True)
class ImuTruth:
    """Per-sample truth beside the measurements (all (N,3) unless noted)."""

    t_ns: np.ndarray
    omega_B: np.ndarray
    f_B: np.ndarray            # specific force, m/s^2
    bias_gyro_rad_s: np.ndarray
    bias_acc_m_s2: np.ndarray
    M_gyro: np.ndarray         # (3,3)
    M_acc: np.ndarray          # (3,3)
    G_gyro: np.ndarray         # (3,3) rad/s per m/s^2


def imu_times_ns(t0_ns: int, duration_s: float, rate_hz: float) -> np.ndarray:
    """Sample stamps ``t0 + rint(k * 1e9 / rate)`` covering [0, duration) s."""
    n = int(np.floor(duration_s * rate_hz)) + 1
    k = np.arange(n, dtype=np.int64)
    t = np.int64(t0_ns) + np.rint(k * (NS_PER_S / rate_hz)).astype(np.int64)
    return t[to_rel_s(t, t0_ns) < duration_s]


def misalignment_matrix(a_rad: float) -> np.ndarray:
    """``I + L``, L strictly lower triangular: L[1,0] = a, L[2,0] = -a, L[2,1] = a."""
    M = np.eye(3)
    M[1, 0], M[2, 0], M[2, 1] = a_rad, -a_rad, a_rad
    return M


def sensor_matrices(effects: EffectsConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M_g, M_a, G): the gyro and accel scale/misalignment matrices and the g-sensitivity."""
    L = misalignment_matrix(effects.imu_misalignment)
    M_g = np.diag(np.full(3, 1.0 + effects.imu_scale + effects.gyro_scale)) @ L
    M_a = np.diag(np.full(3, 1.0 + effects.imu_scale + effects.acc_scale)) @ L
    G = effects.gyro_g_sensitivity * np.eye(3)
    return M_g, M_a, G


@njit(cache=True)
def _ar2(white, a1, a2):
    """y_k = a1 y_{k-1} + a2 y_{k-2} + w_k, per column."""
    y = np.zeros_like(white)
    for k in range(white.shape[0]):
        for j in range(white.shape[1]):
            y1 = y[k - 1, j] if k >= 1 else 0.0
            y2 = y[k - 2, j] if k >= 2 else 0.0
            y[k, j] = a1 * y1 + a2 * y2 + white[k, j]
    return y


def colored_noise(rng: np.random.Generator, n: int, rate_hz: float, center_hz: float, q: float,
                  rms: float) -> np.ndarray:
    """(n,3) resonant AR(2) noise: poles ``r exp(+-i theta)``, ``theta = 2 pi f0 / rate``,
    ``r = exp(-pi f0 / (Q rate))``, its PSD peaking at ``f0`` with width ~ ``f0 / Q``; each column
    scaled to sample RMS ``rms`` (a burn-in of 10 / (1 - r) samples removes the start transient)."""
    if rms == 0.0 or n == 0:
        return np.zeros((n, 3))
    f0 = min(center_hz, 0.45 * rate_hz)
    theta = 2.0 * np.pi * f0 / rate_hz
    r = np.exp(-np.pi * f0 / (q * rate_hz))
    burn = int(10.0 / (1.0 - r)) + 1
    y = _ar2(rng.standard_normal((n + burn, 3)), 2.0 * r * np.cos(theta), -r * r)[burn:]
    return y / np.sqrt(np.mean(y ** 2, axis=0)) * rms


def synthesize_imu(spline: SplitSpline, t_ns: np.ndarray, t0_ns: int, imu: ImuConfig,
                   effects: EffectsConfig, gravity_m_s2: float, rng: np.random.Generator):
    """Measurements ``(gyro_rad_s, acc_m_s2)`` (N,3) and the :class:`ImuTruth` at stamps ``t_ns``.

    Random numbers are drawn in a fixed order (white gyro, white accel, gyro walk, accel walk,
    coloured gyro, coloured accel) from ``rng`` so a seed fixes the output.
    """
    t = to_rel_s(t_ns, t0_ns)
    ev = spline.evaluate(t)
    g_W = np.array([0.0, 0.0, -gravity_m_s2])
    f_B = np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - g_W)
    omega_B = ev.omega_B
    n = len(t)
    dt = 1.0 / imu.rate_hz
    sq_rate = np.sqrt(imu.rate_hz)
    white_g = rng.standard_normal((n, 3)) * imu.gyroscope_noise_density * sq_rate
    white_a = rng.standard_normal((n, 3)) * imu.accelerometer_noise_density * sq_rate
    walk_g = rng.standard_normal((n, 3)) * imu.gyroscope_random_walk * np.sqrt(dt)
    walk_a = rng.standard_normal((n, 3)) * imu.accelerometer_random_walk * np.sqrt(dt)
    if not imu.noise:
        white_g[:] = white_a[:] = walk_g[:] = walk_a[:] = 0.0
    walk_g[0] = walk_a[0] = 0.0
    b_g = np.asarray(imu.bias_gyro_init_rad_s, dtype=float) + np.cumsum(walk_g, axis=0)
    b_a = np.asarray(imu.bias_acc_init_m_s2, dtype=float) + np.cumsum(walk_a, axis=0)
    c_rms_a = effects.colored_imu_noise
    c_rms_g = c_rms_a * imu.gyroscope_noise_density / imu.accelerometer_noise_density
    c_g = colored_noise(rng, n, imu.rate_hz, effects.colored_imu_noise_center_hz, effects.colored_imu_noise_q, c_rms_g)
    c_a = colored_noise(rng, n, imu.rate_hz, effects.colored_imu_noise_center_hz, effects.colored_imu_noise_q, c_rms_a)
    M_g, M_a, G = sensor_matrices(effects)
    gyro = omega_B @ M_g.T + f_B @ G.T + b_g + white_g + c_g
    acc = f_B @ M_a.T + b_a + white_a + c_a
    truth = ImuTruth(np.asarray(t_ns), omega_B, f_B, b_g, b_a, M_g, M_a, G)
    return gyro, acc, truth
