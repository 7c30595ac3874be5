"""Inertial factors on the spline: raw IMU (paper eq. 10), bias random walk (eq. 11) and
preintegration (eq. 12).

Frames and models (``conventions.md``): the spline is T_W_B(t) on the IMU clock; gravity
``g_W = (0, 0, -g)``; ``a_meas = R_W_B^T (acc_W - g_W) + b_a + n_a``,
``omega_meas = omega_B + b_g + n_g``; bias tangent ``[acc(3), gyro(3)]`` (gtsam ConstantBias).

Noise (:class:`ImuNoise`, continuous-time densities as in Kalibr / EuRoC sensor files):

- raw samples (eq. 10): white noise of density sigma_c sampled at rate 1/dt_imu has per-sample
  standard deviation ``sigma_d = sigma_c / sqrt(dt_imu)`` (the variance of the average of the
  continuous noise over one sample period is sigma_c^2 / dt_imu). This is the
  discretisation Kalibr documents for its noise densities.
- bias random walk (eq. 11): a Wiener process of density sigma_w drifts by
  ``N(0, sigma_w^2 T)`` over an interval T; the factor uses exactly that covariance. It is the
  exact discrete law of the continuous model and is what gtsam's CombinedImuFactor and
  VINS-Mono accumulate. The original Ctrl-VIO implementation used a much tighter weighting
  (issue 4); a tighter prior over-stiffens the biases between frames (T = 50 ms here), which
  hides real drift, so we keep the law that follows from the sensor's own random-walk density.
- preintegration (eq. 12): gtsam's own propagated covariance ``preintMeasCov`` (9x9, order
  [rot, pos, vel]) from the same densities.
"""

from __future__ import annotations

from functools import partial
from typing import Sequence

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.sensors import ImuNoise  # noqa: F401 (re-exported: factors.ImuNoise)
from gtsam_rsvio.factors import _imu_kernel as ik
from gtsam_rsvio.factors.base import FactorSupportError, SplineLayout, make_factor
from gtsam_rsvio.keys import KeyScheme, resolve
from gtsam_rsvio.trajectory import kernels
from gtsam_rsvio.trajectory import kernels_nonuniform as kn

G_DEFAULT = 9.81


# ---- spline IMU factor (eq. 10) -------------------------------------------------------------

def _segment_state(rot_keys, pos_keys, bias_key, values):
    """The four control points (R (4,3,3), p (4,3)) and the bias of one IMU factor."""
    R4, p4 = kernels.segment_from_values(values, rot_keys, pos_keys)
    return R4, p4, values.atConstantBias(bias_key)


def _imu_error(rot_keys, pos_keys, bias_key, u, Mc, dt, gyro, acc, g_W, this, values, H):
    R4, p4, b = _segment_state(rot_keys, pos_keys, bias_key, values)
    e, J_cp, J_b = ik.imu_segment(R4, p4, u, Mc, dt, gyro, acc, b.accelerometer(), b.gyroscope(),
                                  g_W, H is not None)
    if H is not None:
        for k in range(8):
            H[k] = J_cp[k]
        H[8] = J_b
    return e


def _imu_error_intrinsics(rot_keys, pos_keys, bias_key, k_key, u, Mc, dt, gyro, acc, g_W, this, values, H):
    """Raw IMU residuals with sensor matrices: e_g = (I + E_g) omega_B - omega_meas + b_g,
    e_a = (I + E_a) y - a_meas + b_a, the key ``k_key`` holding [E_g, E_a] row-major (18,)."""
    R4, p4, b = _segment_state(rot_keys, pos_keys, bias_key, values)
    x = np.asarray(values.atVector(k_key), dtype=np.float64)
    M_g = np.eye(3) + x[:9].reshape(3, 3)
    M_a = np.eye(3) + x[9:].reshape(3, 3)
    m = u.shape[0]
    z = np.zeros((m, 3))
    # the kernel with zero measurements and bias gives the model's [omega_B, y] and d/d cp
    e0, J_cp, _ = ik.imu_segment(R4, p4, u, Mc, dt, z, z, np.zeros(3), np.zeros(3), g_W, H is not None)
    wy = e0.reshape(m, 2, 3)
    e = np.empty((m, 2, 3))
    e[:, 0] = wy[:, 0] @ M_g.T - gyro + b.gyroscope()
    e[:, 1] = wy[:, 1] @ M_a.T - acc + b.accelerometer()
    if H is not None:
        for k in range(8):
            J = J_cp[k].reshape(m, 2, 3, 3)
            J[:, 0] = np.einsum("ij,njc->nic", M_g, J[:, 0])
            J[:, 1] = np.einsum("ij,njc->nic", M_a, J[:, 1])
            H[k] = J.reshape(6 * m, 3)
        J_b = np.zeros((m, 2, 3, 6))
        J_b[:, 0, :, 3:] = np.eye(3)
        J_b[:, 1, :, :3] = np.eye(3)
        H[8] = J_b.reshape(6 * m, 6)
        # d e_g[i] / d E_g[i, j] = omega_j; d e_a[i] / d E_a[i, j] = y_j
        J_k = np.zeros((m, 2, 3, 18))
        for i in range(3):
            J_k[:, 0, i, 3 * i:3 * i + 3] = wy[:, 0]
            J_k[:, 1, i, 9 + 3 * i:9 + 3 * i + 3] = wy[:, 1]
        H[9] = J_k.reshape(6 * m, 18)
    return e.reshape(6 * m)


def spline_imu_factor(layout: SplineLayout, t_s, gyro, acc, bias_key: int, noise: ImuNoise,
                      g: float = G_DEFAULT, validate: bool | None = None,
                      intrinsics_key: int | None = None, keys: KeyScheme | None = None) -> gtsam.CustomFactor:
    """Raw IMU residuals (eq. 10) of samples that all lie in one spline segment, stacked.

    Keys: r_i..r_{i+3} (Rot3), p_i..p_{i+3} (Point3) of ``keys`` (a
    :class:`~gtsam_rsvio.keys.KeyScheme`, default ``r<k>``/``p<k>``), ``bias_key`` (ConstantBias). Rows per
    sample: [omega_B(t) - omega_meas + b_g (3), R^T (acc_W - g_W) - a_meas + b_a (3)], noise
    ``Diagonal([sigma_g_d]*3 + [sigma_a_d]*3)`` per sample (``sigma_d = sigma_c / sqrt(dt)``).
    ``t_s`` (m,) IMU-clock seconds, ``gyro`` (m,3) rad/s, ``acc`` (m,3) m/s^2.

    With ``intrinsics_key`` (a gtsam Vector of 18: E_g then E_a, 3x3 row-major) the model has
    sensor matrices, ``omega_meas = (I + E_g) omega_B + b_g``, ``a_meas = (I + E_a) y + b_a``
    (scale errors on the diagonals, axis misalignment off them), for calibration and for the
    diagnosis of IMU intrinsics; its Jacobian block is (6m, 18).
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    gyro = np.ascontiguousarray(gyro, dtype=np.float64).reshape(-1, 3)
    acc = np.ascontiguousarray(acc, dtype=np.float64).reshape(-1, 3)
    if not (t.ndim == 1 and len(t) >= 1 and gyro.shape == (len(t), 3) and acc.shape == (len(t), 3)):
        raise ConfigError(f"IMU samples need t (m,), gyro (m,3), acc (m,3); got {t.shape}, {gyro.shape}, {acc.shape}")
    if not (np.isfinite(t).all() and np.isfinite(gyro).all() and np.isfinite(acc).all()):
        raise ConfigError("IMU samples contain NaN or inf")
    seg, u, Mc, dt = layout.basis_at(t)
    if (seg != seg[0]).any() or seg[0] < 0:
        raise FactorSupportError(f"IMU samples span segments {sorted(set(seg.tolist()))}; build one factor per segment "
                                 "(spline_imu_factors does the grouping)")
    i = int(seg[0])
    ks = resolve(keys)
    rot_keys = [ks.rot_key(i + k) for k in range(4)]
    pos_keys = [ks.pos_key(i + k) for k in range(4)]
    sig = np.tile([noise.gyro_sigma_discrete] * 3 + [noise.acc_sigma_discrete] * 3, len(t))
    model = gtsam.noiseModel.Diagonal.Sigmas(sig)
    if intrinsics_key is not None:
        fn = partial(_imu_error_intrinsics, rot_keys, pos_keys, bias_key, intrinsics_key, np.ascontiguousarray(u),
                     Mc, dt, gyro, acc, np.array([0.0, 0.0, -g]))
        return make_factor(model, rot_keys + pos_keys + [bias_key, intrinsics_key], fn, [3] * 8 + [6, 18],
                           "spline IMU with intrinsics", validate)
    fn = partial(_imu_error, rot_keys, pos_keys, bias_key, np.ascontiguousarray(u), Mc, dt,
                 gyro, acc, np.array([0.0, 0.0, -g]))
    return make_factor(model, rot_keys + pos_keys + [bias_key], fn, [3] * 8 + [6], "spline IMU", validate)


def spline_imu_factors(layout: SplineLayout, t_s, gyro, acc, frame_times_s: Sequence[float],
                       bias_keys: Sequence[int], noise: ImuNoise, g: float = G_DEFAULT,
                       validate: bool | None = None, intrinsics_key: int | None = None,
                       keys: KeyScheme | None = None) -> list[gtsam.CustomFactor]:
    """Group IMU samples by (spline segment, bias) and build one :func:`spline_imu_factor` each.

    Sample t uses ``bias_keys[k]`` for ``frame_times_s[k] <= t < frame_times_s[k+1]`` (paper:
    the samples in [t_k, t_{k+1}) share b_k); samples at or after the last frame time use the
    last bias; samples before ``frame_times_s[0]`` are not used.
    """
    t = np.asarray(t_s, dtype=np.float64)
    gyro = np.asarray(gyro, dtype=np.float64).reshape(-1, 3)
    acc = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
    ft = np.asarray(frame_times_s, dtype=np.float64)
    if len(ft) != len(bias_keys) or len(ft) == 0 or not (np.diff(ft) > 0).all():
        raise ConfigError("frame_times_s must be increasing and match bias_keys")
    keep = t >= ft[0]
    t, gyro, acc = t[keep], gyro[keep], acc[keep]
    which = np.searchsorted(ft, t, side="right") - 1
    seg, _ = layout.segment(t)
    factors = []
    groups = seg * (len(ft) + 1) + which
    for gkey in np.unique(groups):
        sel = groups == gkey
        factors.append(spline_imu_factor(layout, t[sel], gyro[sel], acc[sel],
                                         bias_keys[int(which[sel][0])], noise, g, validate, intrinsics_key,
                                         keys))
    return factors


# ---- bias random walk (eq. 11) ----------------------------------------------------------------

def bias_random_walk_factor(bias_key_i: int, bias_key_j: int, interval_s: float,
                            noise: ImuNoise) -> gtsam.BetweenFactorConstantBias:
    """r_b = b_j - b_i (eq. 11) ~ N(0, diag(sigma_w^2 T)), tangent order [acc, gyro] (C++ factor)."""
    model = gtsam.noiseModel.Diagonal.Sigmas(noise.bias_walk_sigmas(interval_s))
    return gtsam.BetweenFactorConstantBias(bias_key_i, bias_key_j, gtsam.imuBias.ConstantBias(), model)


# ---- preintegration on the spline (eq. 12) -----------------------------------------------------

def preintegrate(t_i_s: float, t_j_s: float, t_s, gyro, acc, noise: ImuNoise,
                 bias_hat: gtsam.imuBias.ConstantBias | None = None, g: float = G_DEFAULT,
                 integration_sigma: float = 1e-4) -> gtsam.PreintegratedImuMeasurements:
    """gtsam preintegration of the samples between t_i and t_j.

    Each piece [a, b] of [t_i, t_j] between consecutive samples n, n+1 is integrated with the
    measurement linearly interpolated to the piece's midpoint (second order in the sample period:
    a zero-order hold, sample n held over [t_n, t_{n+1}), lags the signal by half a period and
    left, on the simulator's noise-free medium-1 motion, 1.2 mrad / 1.7 mm / 6 mm/s over 0.6 s,
    about 10 sigma of the preintegrated noise). Before the first or after the last sample the
    nearest sample is held. Densities go to gtsam as continuous covariances (it discretises them
    itself)."""
    t = np.asarray(t_s, dtype=np.float64)
    gyro = np.asarray(gyro, dtype=np.float64).reshape(-1, 3)
    acc = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
    if not t_j_s > t_i_s:
        raise ConfigError(f"preintegration needs t_j > t_i, got {t_i_s}, {t_j_s}")
    half = 0.5 / noise.rate_hz
    if len(t) == 0 or t[0] > t_i_s + half or t[-1] < t_j_s - 3 * half:
        raise ConfigError(f"IMU samples [{t[0] if len(t) else None}, {t[-1] if len(t) else None}] "
                          f"do not cover [{t_i_s}, {t_j_s}]")
    p = gtsam.PreintegrationParams.MakeSharedU(g)
    p.setGyroscopeCovariance(np.eye(3) * noise.gyroscope_noise_density ** 2)
    p.setAccelerometerCovariance(np.eye(3) * noise.accelerometer_noise_density ** 2)
    p.setIntegrationCovariance(np.eye(3) * integration_sigma ** 2)
    pim = gtsam.PreintegratedImuMeasurements(p, bias_hat or gtsam.imuBias.ConstantBias())
    n0 = max(int(np.searchsorted(t, t_i_s, side="right")) - 1, 0)
    for n in range(n0, len(t)):
        a = t_i_s if n == n0 else max(t[n], t_i_s)  # the first sample also covers [t_i, t_0)
        b = min(t[n + 1] if n + 1 < len(t) else t_j_s, t_j_s)
        if b <= a:
            if t[n] >= t_j_s:
                break
            continue
        if n + 1 < len(t):
            w = min(max((0.5 * (a + b) - t[n]) / (t[n + 1] - t[n]), 0.0), 1.0)
            acc_m = (1.0 - w) * acc[n] + w * acc[n + 1]
            gyro_m = (1.0 - w) * gyro[n] + w * gyro[n + 1]
        else:
            acc_m, gyro_m = acc[n], gyro[n]
        pim.integrateMeasurement(acc_m, gyro_m, b - a)
    return pim


def _preint_error(d, this, values, H):
    for key, j in zip(d["rot_keys"], d["slot_of"]):
        d["R_buf"][j] = values.atRot3(key).matrix()
    for key, j in zip(d["pos_keys"], d["slot_of"]):
        d["p_buf"][j] = values.atPoint3(key)
    want = H is not None
    Dd, Q = kernels.pair_deltas(d["R_buf"])
    out = kn.evaluate(d["R_buf"], d["p_buf"], Dd, Q, d["idx"], d["u"], d["Mc"], d["dt"], want, False)
    R, p, v, wpos, wvel, JR = out[0], out[1], out[2], out[8], out[9], out[11]
    pose_i = gtsam.Pose3(gtsam.Rot3(R[0]), p[0])
    pose_j = gtsam.Pose3(gtsam.Rot3(R[1]), p[1])
    bias = values.atConstantBias(d["bias_key"])
    if not want:
        return d["imu"].evaluateError(pose_i, v[0], pose_j, v[1], bias)
    Hs = [np.zeros((9, 6), order="F"), np.zeros((9, 3), order="F"), np.zeros((9, 6), order="F"),
          np.zeros((9, 3), order="F"), np.zeros((9, 6), order="F")]
    e = d["imu"].evaluateError(pose_i, v[0], pose_j, v[1], bias, *Hs)
    Kr = d["R_buf"].shape[0]
    J = np.zeros((2 * Kr, 9, 3))
    for n, (Hp, Hv) in enumerate(((Hs[0], Hs[1]), (Hs[2], Hs[3]))):
        # Pose3 tangent [omega, v_body]: position moves by R v_body, so d/dp_W = H[:, 3:] R^T
        Hrot = Hp[:, :3]
        Hpos = Hp[:, 3:] @ R[n].T
        i0 = d["idx"][n]
        for k in range(4):
            J[i0 + k] += Hrot @ JR[n, k]
            J[Kr + i0 + k] += wpos[n, k] * Hpos + wvel[n, k] * Hv
    nr = len(d["rot_keys"])
    for s, j in enumerate(d["slot_of"]):
        H[s] = J[j]
        H[nr + s] = J[Kr + j]
    H[2 * nr] = np.ascontiguousarray(Hs[4])
    return e


def spline_preintegration_factor(layout: SplineLayout, t_i_s: float, t_j_s: float,
                                 pim: gtsam.PreintegratedImuMeasurements, bias_key: int,
                                 validate: bool | None = None, keys: KeyScheme | None = None) -> gtsam.CustomFactor:
    """IMU preintegration between two frame times against the spline (eq. 12).

    The residual is gtsam's ImuFactor error (order [rot, pos, vel], with first-order bias
    correction about ``pim.biasHat()``) evaluated at the spline's T_W_B and v_W_B at t_i and
    t_j (IMU clock). Keys: the rotation then position control points supporting t_i and t_j
    (union, up to 8 + 8; named by ``keys``, default ``r<k>``/``p<k>``), then ``bias_key`` (b_i). Noise: ``pim.preintMeasCov()``.
    Jacobians: gtsam's Pose3/velocity/bias blocks chained through the spline
    (d theta(t)/d delta_k, p(t) = sum w_pos_k p_k, v(t) = sum w_vel_k p_k).
    """
    seg, u, Mc, dt = layout.basis_at([t_i_s, t_j_s])
    if (seg < 0).any():
        raise FactorSupportError(f"times {t_i_s}, {t_j_s} are before the spline's first knot")
    cps = sorted(set(range(int(seg[0]), int(seg[0]) + 4)) | set(range(int(seg[1]), int(seg[1]) + 4)))
    g0 = cps[0]
    Kr = cps[-1] - g0 + 1
    slot_of = np.array([k - g0 for k in cps], dtype=np.int64)
    ks = resolve(keys)
    d = dict(
        rot_keys=[ks.rot_key(k) for k in cps], pos_keys=[ks.pos_key(k) for k in cps], slot_of=slot_of,
        R_buf=np.tile(np.eye(3), (Kr, 1, 1)), p_buf=np.zeros((Kr, 3)), idx=(seg - g0).astype(np.int64),
        u=np.ascontiguousarray(u), Mc=Mc, dt=dt, bias_key=bias_key,
        # key numbers of this internal ImuFactor are never used: it only evaluates errors
        imu=gtsam.ImuFactor(0, 1, 2, 3, 4, pim),
    )
    model = gtsam.noiseModel.Gaussian.Covariance(pim.preintMeasCov())
    keys = d["rot_keys"] + d["pos_keys"] + [bias_key]
    return make_factor(model, keys, partial(_preint_error, d), [3] * (2 * len(cps)) + [6],
                       "spline preintegration", validate)
