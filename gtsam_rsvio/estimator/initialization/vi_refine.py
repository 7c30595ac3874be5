"""Visual-inertial bundle adjustment of the aligned window (standard gtsam factors).

Variables: ``X_k = T_W_Bk`` (Pose3), ``V_k = v_W_Bk`` (Vector3), one bias ``B`` (constant over
the short window), points ``P_j = p_W`` (Point3). Factors:

- ``ImuFactor(X_i, V_i, X_j, V_j, B)`` with the gtsam preintegration of each frame interval
  (noise from the sensor densities);
- ``GenericProjectionFactorCal3_S2(xy, X_k, P_j, Cal3_S2 identity, body_P_sensor = T_B_C)`` on
  normalized coordinates, global shutter as the rest of the initialization, Huber, sigma
  ``sqrt(visual_sigma_px^2 + s_rs,k^2) / f`` with ``s_rs,k`` the rolling-shutter image motion of
  frame k that the global-shutter model leaves unexplained (:func:`rs_sigma_px`);
- a prior on the bias (acc 0 +- ``acc_bias_prior_sigma``, gyro 0 +- ``gyro_bias_prior_sigma``:
  the range a sensor's bias has; the alignment's gyro bias is the starting value, not the
  prior's mean, since it came from the same images) and, for the 4-DOF gauge, a prior on ``X_0`` that is tight in
  position and in yaw and loose (0.3 rad) in tilt: its rotation covariance, in the right tangent
  of ``R_W_B0``, is ``s_t^2 I + (s_y^2 - s_t^2) z_B z_B^T`` with ``z_B = R_W_B0^T e_z``.

The accelerometer bias is reported only when its marginal standard deviation (gtsam
``Marginals``) is below ``acc_bias_max_std_m_s2``; otherwise it is unobservable in this window and
reported as zero.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from gtsam_rsvio.estimator.initialization.config import InitConfig

log = logging.getLogger(__name__)
_CAL = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
X = lambda k: gtsam.symbol("x", k)  # noqa: E731
V = lambda k: gtsam.symbol("v", k)  # noqa: E731
P = lambda j: gtsam.symbol("q", j)  # noqa: E731
BIAS = gtsam.symbol("b", 0)


def refine(R_W_B, p_W_B, v_W_B, bias_gyro, points_W, xy, seen, pims, T_B_C, focal_px,
           config: InitConfig, rs_sigma_px: np.ndarray | None = None) -> dict:
    """Returns ``R_W_B, p_W_B, v_W_B, points_W, bias_acc, bias_gyro, acc_std, rmse_px``."""
    K = R_W_B.shape[0]
    graph = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    for k in range(K):
        vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R_W_B[k]), p_W_B[k]))
        vals.insert(V(k), np.asarray(v_W_B[k], dtype=float))
    b0 = gtsam.imuBias.ConstantBias(np.zeros(3), np.asarray(bias_gyro, dtype=float))
    vals.insert(BIAS, b0)
    for i, pim in enumerate(pims):
        graph.add(gtsam.ImuFactor(X(i), V(i), X(i + 1), V(i + 1), BIAS, pim))
    graph.add(gtsam.PriorFactorConstantBias(BIAS, gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(np.array(
        [config.acc_bias_prior_sigma_m_s2] * 3 + [config.gyro_bias_prior_sigma_rad_s] * 3))))
    zB = R_W_B[0].T @ np.array([0.0, 0.0, 1.0])
    s_t, s_y = 0.3, 1e-4
    cov = np.zeros((6, 6))
    cov[:3, :3] = s_t**2 * np.eye(3) + (s_y**2 - s_t**2) * np.outer(zB, zB)
    cov[3:, 3:] = 1e-8 * np.eye(3)
    graph.add(gtsam.PriorFactorPose3(X(0), vals.atPose3(X(0)), gtsam.noiseModel.Gaussian.Covariance(cov)))
    sig_px = np.hypot(config.visual_sigma_px, np.zeros(K) if rs_sigma_px is None else rs_sigma_px)
    noises = [gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(config.huber_k),
                                             gtsam.noiseModel.Isotropic.Sigma(2, s / focal_px)) for s in sig_px]
    body_P_cam = gtsam.Pose3(T_B_C)
    have = np.nonzero(np.isfinite(points_W).all(axis=1))[0]
    for j in have:
        vals.insert(P(int(j)), gtsam.Point3(points_W[j]))
        for k in np.nonzero(seen[j])[0]:
            graph.add(gtsam.GenericProjectionFactorCal3_S2(xy[j, k], noises[k], X(int(k)), P(int(j)), _CAL, body_P_cam))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.ba_max_iterations)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, vals, params)
    res = opt.optimize()
    out = {
        "R_W_B": np.stack([res.atPose3(X(k)).rotation().matrix() for k in range(K)]),
        "p_W_B": np.stack([res.atPose3(X(k)).translation() for k in range(K)]),
        "v_W_B": np.stack([res.atVector(V(k)) for k in range(K)]),
        "points_W": points_W.copy(),
        "error_before": float(graph.error(vals)), "error_after": float(graph.error(res)),
    }
    for j in have:
        out["points_W"][j] = res.atPoint3(P(int(j)))
    bias = res.atConstantBias(BIAS)
    out["bias_acc"], out["bias_gyro"] = bias.accelerometer(), bias.gyroscope()
    try:
        cov_b = gtsam.Marginals(graph, res).marginalCovariance(BIAS)
        out["acc_std"] = np.sqrt(np.diag(cov_b)[:3])
    except RuntimeError as e:  # indeterminate system: nothing is observable
        log.info("bias marginal not computable (%s): acc bias treated as unobservable",
                 str(e).strip().splitlines()[0])
        out["acc_std"] = np.full(3, np.inf)
    return out


def rs_sigma_px(omega_B: np.ndarray, v_W: np.ndarray, depth_m: float, line_delay_s: float,
                height_px: int, focal_px: float) -> np.ndarray:
    """Per-frame std (px) of the rolling-shutter image motion a global-shutter model ignores.

    Over the readout ``T = height * line_delay`` the camera turns by ``|omega| T`` and moves by
    ``|v| T``; a row's displacement relative to the frame's mean pose is spread uniformly over
    that range, std ``1 / sqrt(12)`` of it: ``s_rs = f T sqrt(|omega|^2 + (|v| / depth)^2) / sqrt(12)``.
    With the default bound of 35 us per row, 480 rows and f = 458 px this is 2.3 px at 1 rad/s.
    ``omega_B`` (K,3) rad/s, ``v_W`` (K,3) m/s, ``depth_m`` a typical (median) scene depth."""
    T = height_px * line_delay_s
    rate = np.sqrt(np.sum(omega_B**2, axis=1) + np.sum(v_W**2, axis=1) / max(depth_m, 1e-3) ** 2)
    return focal_px * T * rate / np.sqrt(12.0)
