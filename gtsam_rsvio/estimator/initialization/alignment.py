"""Visual-inertial alignment (VINS-Mono, Qin et al. T-RO 2018, sec. V-B), in the SfM frame c0.

Inputs per window frame k: the camera pose ``T_c0_Ck`` up to scale (``R_c0_Ck``, ``pbar_c0_Ck``
in SfM units) and the extrinsic ``T_B_C``. Body rotations are ``R_c0_Bk = R_c0_Ck R_B_C^T`` and
metric body positions ``p_c0_Bk = s pbar_c0_Ck + R_c0_Ck p_C_B`` with ``p_C_B = -R_B_C^T p_B_C``.

1. Gyroscope bias. For consecutive frames i, j = i+1 the preintegrated rotation at the current
   bias b is corrected to first order, ``dR_ij(b + db) = dR_ij(b) Exp(J_ij db)`` (J_ij from
   :func:`imu.rotation_bias_jacobian`); minimise over db

       sum_ij | Log(dR_ij(b)^T R_c0_Bi^T R_c0_Bj) - J_ij db |^2,

   a 3-unknown linear least-squares problem, re-preintegrated and re-solved
   ``gyro_bias_iterations`` times. VINS-Mono solves it unweighted and without a prior; here
   it is the maximum a posteriori estimate under the prior ``b ~ N(0, s_p^2 I)`` (the bias a
   gyroscope can have, ``InitConfig.gyro_bias_prior_sigma_rad_s``), the residuals weighted by
   their own variance ``s_r^2 = |r|^2 / (3(K-1) - 3)`` measured at the least-squares solution
   (floored at ``MIN_ROTATION_SIGMA_RAD``):

       db = argmin |A db - r|^2 / s_r^2 + |b + db|^2 / s_p^2.

   Why: under fast rotation a global-shutter SfM of rolling-shutter images misstates each
   relative rotation by the readout times the change of the angular rate (independent
   sequence, 1.4x speed, 14.4 ms readout, 3 rad/s: 10-30 mrad per 40 ms pair, 0.2 rad/s of
   bias error, truth 0.014). With s_r = 13 mrad and ten pairs the data hold the bias only to
   ``s_r / (dt sqrt(K-1)) = 0.1 rad/s``; the prior then keeps the estimate within the range a
   sensor has, while slow motion (s_r near the visual noise, data std ~1e-3 rad/s) leaves the
   data in charge. The posterior std is returned with the bias; it treats the pairs' residuals
   as independent, so it overstates the spread when the errors are per frame (they telescope).
   The prior's weight comes from the residual left after the least squares: errors common to
   all pairs (a steady angular acceleration under the rolling shutter) bias the estimate
   without raising ``s_r``, and there the prior holds less; the refinement's chi-square gate
   (:mod:`.initializer`) is the backstop.
2. Linear alignment. Unknowns ``x = [v_c0_B0 .. v_c0_BK-1, g_c0, s]`` (world velocities in c0,
   gravity vector in c0, metric scale); with the preintegrated ``dp_ij``, ``dv_ij`` (body frame
   i, gravity removed) and ``dt = t_j - t_i`` each interval gives six linear rows

       s (pbar_j - pbar_i) - v_i dt - 1/2 g_c0 dt^2 = R_c0_Bi dp_ij - (R_c0_Cj - R_c0_Ci) p_C_B
       v_j - v_i - g_c0 dt                          = R_c0_Bi dv_ij,

   solved in the least-squares sense (unweighted, as VINS-Mono). Checks: ``s > 0``,
   ``| |g_c0| / g - 1 | < gravity_tolerance_rel`` and, after step 3, a relative standard
   deviation of s below ``max_scale_rel_std``, from ``(A^T A)^-1 |r|^2 / (rows - unknowns)``
   (default 0.3. On EuRoC V1_01 at take-off a window with 0.43 came out 24 % off in scale
   after refinement; with 0.3 the first accepted window, 0.4 s later, is 5 % off).
3. Gravity refinement on the sphere |g| = g: ``g_c0 = g n + B w`` with n the current
   direction and B (3x2) an orthonormal basis of its tangent plane; the rows above with
   ``g_c0`` substituted are linear in ``[v, w, s]``; after each solve ``n <- normalize(g n + B w)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np

from gtsam_rsvio.estimator.initialization.imu import Preintegrator, rotation_bias_jacobian

log = logging.getLogger(__name__)


@dataclass
class Alignment:
    """Result in c0: ``v_c0_B`` (K,3) m/s, ``g_c0`` (3,) m/s^2 with |g_c0| = g, ``scale`` m per
    SfM unit, ``bias_gyro_rad_s`` (3,), the preintegrations at that bias, diagnostics."""

    v_c0_B: np.ndarray
    g_c0: np.ndarray
    scale: float
    bias_gyro_rad_s: np.ndarray
    pims: list
    diagnostics: dict


#: Floor of the rotation residual's sigma (rad): the visual noise of a pair's rotation.
MIN_ROTATION_SIGMA_RAD = 1e-4


def solve_gyro_bias(R_c0_B: np.ndarray, pre: Preintegrator, prior_sigma_rad_s: float | None,
                    iterations: int) -> tuple[np.ndarray, list, float, np.ndarray]:
    """Step 1; returns the bias, the preintegrations at it, the RMS rotation residual (rad) and
    the bias's posterior std (rad/s per axis). ``prior_sigma_rad_s`` None: no prior (VINS-Mono's
    least squares; the std is then that of the data alone)."""

    done: dict = {}     # both fits start at b = 0: its preintegration is made once

    def rows(bg):
        key = bg.tobytes()
        if key not in done:
            pims = pre.integrate(gtsam.imuBias.ConstantBias(np.zeros(3), bg))
            A = np.vstack([rotation_bias_jacobian(p) for p in pims])
            r = np.concatenate([gtsam.Rot3.Logmap(p.deltaRij().between(gtsam.Rot3(R_c0_B[i].T @ R_c0_B[i + 1])))
                                for i, p in enumerate(pims)])
            done[key] = (A, r, pims)
        return done[key]

    # the residual level, from the least-squares fit (the data alone)
    bg_ls = np.zeros(3)
    for _ in range(iterations):
        A, r, _ = rows(bg_ls)
        bg_ls = bg_ls + np.linalg.lstsq(A, r, rcond=None)[0]
    A, r, _ = rows(bg_ls)
    dof = max(r.size - 3, 1)
    sigma_r = max(float(np.sqrt(r @ r / dof)), MIN_ROTATION_SIGMA_RAD)
    w_p = 0.0 if prior_sigma_rad_s is None else (sigma_r / prior_sigma_rad_s) ** 2
    bg = np.zeros(3)
    for _ in range(iterations):
        A, r, _ = rows(bg)
        bg = bg + np.linalg.solve(A.T @ A + w_p * np.eye(3), A.T @ r - w_p * bg)
    A, r, pims = rows(bg)
    std = np.sqrt(np.diag(np.linalg.inv(A.T @ A + w_p * np.eye(3)))) * sigma_r
    return bg, pims, float(np.sqrt(np.mean(np.square(r)))), std


def _rows(R_c0_C, pbar_c0_C, R_c0_B, p_C_B, pims, dt):
    """A (6(K-1), 3K+4) and b of step 2, unknowns [v_0..v_K-1, g(3), s]."""
    K = R_c0_C.shape[0]
    A = np.zeros((6 * (K - 1), 3 * K + 4))
    b = np.zeros(6 * (K - 1))
    I = np.eye(3)
    for i, pim in enumerate(pims):
        j, r, T = i + 1, 6 * i, dt[i]
        A[r:r + 3, 3 * K + 3] = pbar_c0_C[j] - pbar_c0_C[i]
        A[r:r + 3, 3 * i:3 * i + 3] = -T * I
        A[r:r + 3, 3 * K:3 * K + 3] = -0.5 * T * T * I
        b[r:r + 3] = R_c0_B[i] @ pim.deltaPij() - (R_c0_C[j] - R_c0_C[i]) @ p_C_B
        A[r + 3:r + 6, 3 * j:3 * j + 3] = I
        A[r + 3:r + 6, 3 * i:3 * i + 3] = -I
        A[r + 3:r + 6, 3 * K:3 * K + 3] = -T * I
        b[r + 3:r + 6] = R_c0_B[i] @ pim.deltaVij()
    return A, b


def tangent_basis(n: np.ndarray) -> np.ndarray:
    """(3,2) orthonormal basis of the plane orthogonal to the unit vector n."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = a - n * (n @ a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(n, b1)], axis=1)


def align(R_c0_C: np.ndarray, pbar_c0_C: np.ndarray, T_B_C: np.ndarray, pre: Preintegrator,
          gravity_m_s2: float, gyro_iterations: int, refine_iterations: int,
          gravity_tolerance_rel: float, max_scale_rel_std: float = 0.3,
          gyro_bias_prior_sigma_rad_s: float | None = None) -> Alignment | str:
    """Steps 1-3 of the module docstring; a string says why the alignment failed."""
    R_B_C, p_B_C = T_B_C[:3, :3], T_B_C[:3, 3]
    R_c0_B = R_c0_C @ R_B_C.T
    p_C_B = -R_B_C.T @ p_B_C
    bg, pims, rot_rms, bg_std = solve_gyro_bias(R_c0_B, pre, gyro_bias_prior_sigma_rad_s, gyro_iterations)
    K = R_c0_C.shape[0]
    A, b = _rows(R_c0_C, pbar_c0_C, R_c0_B, p_C_B, pims, pre.dt_s)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    g_lin, s_lin = x[3 * K:3 * K + 3], float(x[3 * K + 3])
    diag = {"gyro_rotation_rms_rad": rot_rms, "gyro_bias_std_rad_s": bg_std.tolist(),
            "g_linear_norm": float(np.linalg.norm(g_lin)),
            "scale_linear": s_lin}
    log.debug("linear alignment: |g| %.3f, scale %.4f", diag["g_linear_norm"], s_lin)
    if not np.isfinite(x).all():
        return "linear alignment: non-finite solution"
    if abs(np.linalg.norm(g_lin) / gravity_m_s2 - 1.0) > gravity_tolerance_rel:
        return f"linear alignment: |g| = {np.linalg.norm(g_lin):.3f} m/s^2, expected {gravity_m_s2}"
    n = g_lin / np.linalg.norm(g_lin)
    for _ in range(refine_iterations):
        Bt = tangent_basis(n)
        g0 = gravity_m_s2 * n
        # columns of g (3K..3K+3) become B w; the known part g0 moves to the right-hand side
        Ag = A[:, 3 * K:3 * K + 3]
        A2 = np.hstack([A[:, :3 * K], Ag @ Bt, A[:, 3 * K + 3:]])
        b2 = b - Ag @ g0
        y, *_ = np.linalg.lstsq(A2, b2, rcond=None)
        w = y[3 * K:3 * K + 2]
        g = g0 + Bt @ w
        n = g / np.linalg.norm(g)
    g_c0 = gravity_m_s2 * n
    Bt = tangent_basis(n)
    Ag = A[:, 3 * K:3 * K + 3]
    A2 = np.hstack([A[:, :3 * K], Ag @ Bt, A[:, 3 * K + 3:]])
    y, *_ = np.linalg.lstsq(A2, b - Ag @ g_c0, rcond=None)
    s = float(y[-1])
    v = y[:3 * K].reshape(K, 3)
    res = A2 @ y - (b - Ag @ g_c0)
    # scale uncertainty of the unweighted least squares, residual variance as the row variance
    dof = max(A2.shape[0] - A2.shape[1], 1)
    try:
        cov = np.linalg.inv(A2.T @ A2) * float(res @ res) / dof
        diag["scale_rel_std"] = float(np.sqrt(max(cov[-1, -1], 0.0)) / abs(s)) if s != 0 else float("inf")
    except np.linalg.LinAlgError:
        diag["scale_rel_std"] = float("inf")
    diag.update({"scale": s, "alignment_residual_rms": float(np.sqrt(np.mean(res**2))),
                 "gravity_refine_angle_rad": float(np.arccos(np.clip(n @ g_lin / np.linalg.norm(g_lin), -1, 1)))})
    if not s > 0:
        return f"alignment: scale {s:.4g} is not positive"
    if diag["scale_rel_std"] > max_scale_rel_std:
        return (f"alignment: scale {s:.4g} too uncertain (relative std {diag['scale_rel_std']:.2f} "
                f"> {max_scale_rel_std}): too little acceleration in the window")
    return Alignment(v, g_c0, s, bg, pims, diag)
