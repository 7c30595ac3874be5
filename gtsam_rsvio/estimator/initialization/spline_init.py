"""The initial SplitSpline of the continuous-time window, from the initialization's states.

Samples ``(t, R_W_B, p_W_B)`` are the window frames' poses (IMU clock, seconds relative to the
run's ``t0_ns``) and, with ``propagate=True``, IMU-propagated poses between them, so that the
spline follows the motion measured between frames instead of interpolating it. Between frames
k and k+1 the gtsam preintegration from state ``(R_k, p_k, v_k)`` with the initial bias gives
``(R_pred(t), p_pred(t))``; its end-point error at ``t_k+1`` is spread linearly over the interval
(w = (t - t_k) / (t_k+1 - t_k)):

    p(t) = p_pred(t) + w (p_k+1 - p_pred(t_k+1)),
    R(t) = R_pred(t) Exp(w Log(R_pred(t_k+1)^T R_k+1)),

so every frame pose is met. The bias-corrected gyroscope ``omega_B = omega_meas - b_g`` at
the same times joins the fit. :func:`gtsam_rsvio.trajectory.fit.fit_spline` then fits the spline
(knot spacing ``dt_s``) whose origin is the first frame's time.
"""

from __future__ import annotations

import gtsam
import numpy as np

from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.estimator.initialization.imu import imu_params, segment
from gtsam_rsvio.estimator.initialization.types import InitResult
from gtsam_rsvio.timeutil import NS_PER_S, to_rel_s
from gtsam_rsvio.trajectory.fit import FitConfig, fit_spline
from gtsam_rsvio.trajectory.spline import SplitSpline


def propagated_samples(result: InitResult, imu: ImuSamples, sample_period_s: float = 0.01):
    """(t_imu_ns (N,), R_W_B (N,3,3), p_W_B (N,3), omega_B (N,3)) at the frames and between them."""
    off_ns = int(round(result.time_offset_s * NS_PER_S))
    t_f = result.t_ns.astype(np.int64) + off_ns
    bias = gtsam.imuBias.ConstantBias(result.bias_acc_m_s2, result.bias_gyro_rad_s)
    params = imu_params(result.gravity_m_s2, None)
    ts, Rs, ps, ws = [], [], [], []
    for k in range(len(t_f) - 1):
        dt, acc, gyro = segment(imu, int(t_f[k]), int(t_f[k + 1]))
        x0 = gtsam.NavState(gtsam.Rot3(result.R_W_B[k]), result.p_W_B[k], result.v_W_B[k])
        pim = gtsam.PreintegratedImuMeasurements(params, bias)
        t_rel = np.concatenate([[0.0], np.cumsum(dt)])
        pred = [x0]
        for n in range(dt.shape[0]):
            pim.integrateMeasurement(acc[n], gyro[n], float(dt[n]))
            pred.append(pim.predict(x0, bias))
        T = t_rel[-1]
        e_p = result.p_W_B[k + 1] - pred[-1].position()
        e_R = gtsam.Rot3.Logmap(pred[-1].attitude().between(gtsam.Rot3(result.R_W_B[k + 1])))
        # keep samples at most every sample_period_s, always the interval start
        last = -np.inf
        for n in range(len(pred) - 1):
            if t_rel[n] - last < sample_period_s - 1e-9 and n > 0:
                continue
            last = t_rel[n]
            w = t_rel[n] / T
            ts.append(int(t_f[k]) + int(round(t_rel[n] * NS_PER_S)))
            Rs.append((pred[n].attitude() * gtsam.Rot3.Expmap(w * e_R)).matrix())
            ps.append(pred[n].position() + w * e_p)
            ws.append(gyro[min(n, len(gyro) - 1)] - result.bias_gyro_rad_s)
    ts.append(int(t_f[-1]))
    Rs.append(result.R_W_B[-1])
    ps.append(result.p_W_B[-1])
    ws.append(ws[-1] if ws else np.zeros(3))
    return np.array(ts, dtype=np.int64), np.stack(Rs), np.stack(ps), np.stack(ws)


def initial_spline(result: InitResult, t0_ns: int, dt_s: float = 0.05, imu: ImuSamples | None = None,
                   propagate: bool = True, sample_period_s: float = 0.01,
                   fit_config: FitConfig = FitConfig(), lead_knots: int = 0) -> SplitSpline:
    """Spline ``T_W_B(t)`` (t in seconds since ``t0_ns``, IMU clock) through the initial states,
    valid from the first frame's time (``lead_knots`` knots earlier if asked, e.g. for rows at a
    negative time offset) through the last frame's time (the caller extends it with
    :meth:`SplitSpline.extend_to`). ``propagate`` needs ``imu``."""
    off_ns = int(round(result.time_offset_s * NS_PER_S))
    if propagate:
        if imu is None:
            raise ValueError("initial_spline(propagate=True) needs the IMU samples")
        t_ns, R, p, w = propagated_samples(result, imu, sample_period_s)
    else:
        t_ns, R, p, w = result.t_ns.astype(np.int64) + off_ns, result.R_W_B, result.p_W_B, None
    t_s = to_rel_s(t_ns, t0_ns)
    if lead_knots < 0:
        raise ValueError(f"lead_knots must be >= 0, got {lead_knots}")
    return fit_spline(t_s, R, p, dt_s, omega_B=w, config=fit_config,
                      t_origin_s=float(t_s[0]) - lead_knots * dt_s)
