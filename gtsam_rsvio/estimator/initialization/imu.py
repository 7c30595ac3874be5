"""IMU helpers of the initializer: samples between two frame times, gtsam preintegration.

Between frame times ``t_i`` and ``t_j`` (IMU clock, int64 ns) the samples are cut at both ends
by linear interpolation, and each sub-interval ``[t_n, t_n+1]`` is integrated with the mean of
its two end samples (midpoint rule):

    dt_n = t_n+1 - t_n,  a_n = (a(t_n) + a(t_n+1)) / 2,  w_n = (w(t_n) + w(t_n+1)) / 2.

gtsam holds each acc sample in the body frame at the START of its sub-interval, so ``a_n`` is
handed over as ``Exp(w_n dt_n / 2) a_n``: without this, 1 rad/s under 1 g at 200 Hz biases the
preintegration by about ``|w| |a| dt / 2 = 0.025 m/s^2`` (measured on the synthetic tests: the
gravity direction error drops from 9.5e-4 to 3.7e-5 rad).

gtsam's ``PreintegratedImuMeasurements`` then holds, in the body frame ``B_i``,
``deltaRij = R_W_Bi^T R_W_Bj``, ``deltaVij``, ``deltaPij`` with gravity removed, so that

    R_W_Bj = R_W_Bi dR_ij,
    v_W_j  = v_W_i + g_W dt + R_W_Bi dv_ij,
    p_W_j  = p_W_i + v_W_i dt + 1/2 g_W dt^2 + R_W_Bi dp_ij           (dt = t_j - t_i),

with ``g_W = (0, 0, -g)`` (``MakeSharedU``), the project's accelerometer convention.
"""

from __future__ import annotations

import gtsam
import numpy as np

from gtsam_rsvio.datasets.sequence import ImuNoise, ImuSamples
from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.timeutil import NS_PER_S


def imu_params(gravity_m_s2: float, noise: ImuNoise | None) -> gtsam.PreintegrationParams:
    """Preintegration parameters with ``g_W = (0,0,-g)`` and the sensor's noise densities
    (continuous-time; gtsam discretises them with the sample interval)."""
    p = gtsam.PreintegrationParams.MakeSharedU(float(gravity_m_s2))
    gyro = 1.7e-4 if noise is None else noise.gyroscope_noise_density
    acc = 2.0e-3 if noise is None else noise.accelerometer_noise_density
    p.setGyroscopeCovariance(gyro**2 * np.eye(3))
    p.setAccelerometerCovariance(acc**2 * np.eye(3))
    p.setIntegrationCovariance(1e-8 * np.eye(3))
    return p


def _interp(imu: ImuSamples, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
    i = int(np.searchsorted(imu.t_ns, t_ns, side="right"))
    if i <= 0 or i >= len(imu) + (1 if imu.t_ns[-1] == t_ns else 0):
        raise EstimationError(f"IMU samples do not cover time {t_ns} ns "
                              f"([{imu.t_ns[0]}, {imu.t_ns[-1]}] ns)")
    if i == len(imu):  # exactly the last sample
        return imu.acc_m_s2[-1].copy(), imu.gyro_rad_s[-1].copy()
    t0, t1 = int(imu.t_ns[i - 1]), int(imu.t_ns[i])
    w = (t_ns - t0) / (t1 - t0)
    return ((1 - w) * imu.acc_m_s2[i - 1] + w * imu.acc_m_s2[i],
            (1 - w) * imu.gyro_rad_s[i - 1] + w * imu.gyro_rad_s[i])


def segment(imu: ImuSamples, t_i_ns: int, t_j_ns: int, max_gap_s: float = 0.05):
    """Midpoint-rule sub-intervals between ``t_i`` and ``t_j``: ``dt_s`` (n,), ``acc`` and ``gyro`` (n,3).

    Raises :class:`EstimationError` when the samples do not cover the interval or leave a gap
    longer than ``max_gap_s``."""
    if t_j_ns <= t_i_ns:
        raise EstimationError(f"frame times not increasing: {t_i_ns} ns then {t_j_ns} ns")
    a_i, w_i = _interp(imu, t_i_ns)
    a_j, w_j = _interp(imu, t_j_ns)
    lo, hi = np.searchsorted(imu.t_ns, [t_i_ns, t_j_ns], side="right")
    t = np.concatenate([[t_i_ns], imu.t_ns[lo:hi][imu.t_ns[lo:hi] < t_j_ns], [t_j_ns]]).astype(np.int64)
    acc = np.vstack([a_i, imu.acc_m_s2[lo:hi][imu.t_ns[lo:hi] < t_j_ns], a_j])
    gyro = np.vstack([w_i, imu.gyro_rad_s[lo:hi][imu.t_ns[lo:hi] < t_j_ns], w_j])
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, acc, gyro = t[keep], acc[keep], gyro[keep]
    dt = np.diff(t).astype(np.float64) / NS_PER_S
    # gaps between the raw samples that bracket and fill the interval
    raw = imu.t_ns[max(lo - 1, 0):min(hi + 1, len(imu))]
    gap = float(np.diff(raw).max()) / NS_PER_S if raw.shape[0] > 1 else 0.0
    if gap > max_gap_s:
        raise EstimationError(f"IMU gap of {gap:.3f} s between frames at {t_i_ns} and {t_j_ns} ns")
    a_mid = 0.5 * (acc[1:] + acc[:-1])
    w_mid = 0.5 * (gyro[1:] + gyro[:-1])
    # gtsam applies each acc sample in the body frame at the START of its sub-interval; the
    # midpoint sample belongs to the frame Exp(w dt / 2) later: rotate it back (second order)
    return dt, _rotate(w_mid * (0.5 * dt)[:, None], a_mid), w_mid


def _rotate(phi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Exp(phi_n) x_n for rows n (Rodrigues)."""
    th = np.linalg.norm(phi, axis=1, keepdims=True)
    small = th < 1e-9
    k = np.where(small, 0.0, phi / np.where(small, 1.0, th))
    c, s = np.cos(th), np.sin(th)
    return x * c + np.cross(k, x) * s + k * np.sum(k * x, axis=1, keepdims=True) * (1 - c) + np.where(
        small, np.cross(phi, x), 0.0)


class Preintegrator:
    """Preintegration of every consecutive frame interval, re-done on demand for a new bias."""

    def __init__(self, imu: ImuSamples, t_imu_ns: np.ndarray, params: gtsam.PreintegrationParams):
        self.params = params
        self.segments = [segment(imu, int(a), int(b)) for a, b in zip(t_imu_ns[:-1], t_imu_ns[1:])]
        self.dt_s = np.diff(np.asarray(t_imu_ns, dtype=np.int64)).astype(np.float64) / NS_PER_S

    def integrate(self, bias: gtsam.imuBias.ConstantBias) -> list[gtsam.PreintegratedImuMeasurements]:
        out = []
        for dt, acc, gyro in self.segments:
            pim = gtsam.PreintegratedImuMeasurements(self.params, bias)
            for n in range(dt.shape[0]):
                pim.integrateMeasurement(acc[n], gyro[n], float(dt[n]))
            out.append(pim)
        return out


def rotation_bias_jacobian(pim: gtsam.PreintegratedImuMeasurements) -> np.ndarray:
    """d Log(dR_ij(b_hat)^T dR_ij(b_hat + db)) / d b_g (3x3), the right-tangent Jacobian of the
    preintegrated rotation with respect to the gyroscope bias (gtsam's ``delRdelBiasOmega``),
    read from ``predict``'s bias Jacobian at an identity state (columns [acc | gyro])."""
    H1 = np.zeros((9, 9), order="F")
    H2 = np.zeros((9, 6), order="F")
    pim.predict(gtsam.NavState(), pim.biasHat(), H1, H2)
    return H2[0:3, 3:6].copy()


def gyro_at(imu: ImuSamples, t_ns: int) -> np.ndarray:
    """Linearly interpolated gyroscope sample at ``t_ns`` (rad/s, body frame)."""
    return _interp(imu, int(t_ns))[1]
