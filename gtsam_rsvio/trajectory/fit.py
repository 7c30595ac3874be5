"""Least-squares fit of a :class:`SplitSpline` to a sampled trajectory.

Given samples ``(t_n, R_n, p_n)`` (and optionally body angular velocities ``omega_n``) the fit
minimises, over all control points,

    sum_n |Log(R_n^T R(t_n))|^2 / sigma_R^2 + |p(t_n) - p_n|^2 / sigma_p^2
          + |omega_B(t_n) - omega_n|^2 / sigma_w^2

with gtsam's Levenberg-Marquardt. Residuals of all samples in one segment share the same
eight keys (r_i..r_{i+3}, p_i..p_{i+3}) and are stacked into one CustomFactor (the stacking
lever of the facts note). The Jacobian of the rotation residual is Jr^-1(r) dR/dR_k.
Control points no sample touches are held by weak between-factors (identity, sigma 10 rad /
100 m) so the system is never singular; their effect on supported points is < 1e-6 relative.

Used by the simulator (smooth truth from sampled poses), the initializer and the tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np
from numba import njit

from gtsam_rsvio.errors import RsvioError
from gtsam_rsvio.keys import pos_key, rot_key
from gtsam_rsvio.trajectory import kernels
from gtsam_rsvio.trajectory import kernels_nonuniform as kn
from gtsam_rsvio.trajectory.so3 import logmap, matTmul, right_jacobian_inv
from gtsam_rsvio.trajectory.spline import SplitSpline


@dataclass(frozen=True)
class FitConfig:
    sigma_rot_rad: float = 1e-3
    sigma_pos_m: float = 1e-3
    sigma_omega_rad_s: float = 1e-2
    max_iterations: int = 50
    relative_error_tol: float = 1e-10


@njit(cache=True)
def _rot_residuals(R_meas, R_est):
    """r_n = Log(R_meas_n^T R_est_n) and Jr^-1(r_n)."""
    N = R_meas.shape[0]
    r = np.empty((N, 3))
    Jinv = np.empty((N, 3, 3))
    rel = np.empty((3, 3))
    for n in range(N):
        matTmul(R_meas[n], R_est[n], rel)
        logmap(rel, r[n])
        right_jacobian_inv(r[n], Jinv[n])
    return r, Jinv


def _segment_error(u, Mc, dt, R_meas, p_meas, w_meas, this, values, H):
    keys = this.keys()
    R4, p4 = kernels.segment_from_values(values, keys[:4], keys[4:])
    out = kn.evaluate_local(R4, p4, u, Mc, dt, H is not None, False)
    R, p, omega, wpos, J_R, J_w = out[0], out[1], out[5], out[8], out[11], out[12]
    m = u.shape[0]
    rows = 9 if w_meas is not None else 6
    r_rot, Jinv = _rot_residuals(R_meas, R)
    err = np.empty((m, rows))
    err[:, 0:3] = r_rot
    err[:, 3:6] = p - p_meas
    if w_meas is not None:
        err[:, 6:9] = omega - w_meas
    if H is not None:
        eye = np.eye(3)
        for k in range(4):
            Hr = np.zeros((m, rows, 3))
            Hr[:, 0:3, :] = Jinv @ J_R[:, k]
            if w_meas is not None:
                Hr[:, 6:9, :] = J_w[:, k]
            H[k] = Hr.reshape(m * rows, 3)
            Hp = np.zeros((m, rows, 3))
            Hp[:, 3:6, :] = wpos[:, k, None, None] * eye
            H[4 + k] = Hp.reshape(m * rows, 3)
    return err.reshape(-1)


def fit_spline(
    t_s: np.ndarray,
    R_W_B: np.ndarray,
    p_W_B: np.ndarray,
    dt_s: float,
    omega_B: np.ndarray | None = None,
    config: FitConfig = FitConfig(),
    t_origin_s: float | None = None,
) -> SplitSpline:
    """Fit a spline with knot spacing ``dt_s`` whose valid interval covers all sample times."""
    t = np.asarray(t_s, dtype=np.float64)
    R_meas = np.ascontiguousarray(R_W_B, dtype=np.float64).reshape(-1, 3, 3)
    p_meas = np.ascontiguousarray(p_W_B, dtype=np.float64).reshape(-1, 3)
    if t.ndim != 1 or len(t) < 2 or len(t) != len(R_meas) or len(t) != len(p_meas):
        raise RsvioError("fit_spline needs >= 2 samples with matching times, rotations, positions")
    if not np.all(np.diff(t) > 0):
        raise RsvioError("fit_spline needs strictly increasing sample times")
    if omega_B is not None:
        omega_B = np.ascontiguousarray(omega_B, dtype=np.float64).reshape(-1, 3)
    t_origin = t[0] if t_origin_s is None else float(t_origin_s)
    if t_origin > t[0]:
        raise RsvioError(f"spline origin {t_origin} s is after the first sample {t[0]} s")
    n = int(np.floor((t[-1] - t_origin) / dt_s)) + 4
    if t_origin + (n - 3) * dt_s <= t[-1]:   # the valid interval ends after the last sample, in time
        n += 1
    # initial control points: the pose at knot k-1 (the pose at u = 0 of segment i is near cp i+1)
    t_init = np.clip(t_origin + (np.arange(n) - 1) * dt_s, t[0], t[-1])
    nearest = np.clip(np.searchsorted(t, t_init), 0, len(t) - 1)
    spline = SplitSpline(dt_s, t_origin, R_meas[nearest], p_meas[nearest])

    seg, u = spline.segment(t)
    Mc, dt = spline.layout.basis(seg)
    graph = gtsam.NonlinearFactorGraph()
    sig = [config.sigma_rot_rad] * 3 + [config.sigma_pos_m] * 3
    if omega_B is not None:
        sig += [config.sigma_omega_rad_s] * 3
    for i in np.unique(seg):
        sel = seg == i
        m = int(sel.sum())
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.tile(sig, m))
        keys = [rot_key(int(i) + k) for k in range(4)] + [pos_key(int(i) + k) for k in range(4)]
        w_sel = None if omega_B is None else omega_B[sel]
        fn = partial(_segment_error, np.ascontiguousarray(u[sel]), np.ascontiguousarray(Mc[sel]),
                     np.ascontiguousarray(dt[sel]),
                     R_meas[sel].copy(), p_meas[sel].copy(), w_sel)
        graph.add(gtsam.CustomFactor(noise, keys, fn))
    weak_R = gtsam.noiseModel.Isotropic.Sigma(3, 10.0)
    weak_p = gtsam.noiseModel.Isotropic.Sigma(3, 100.0)
    for k in range(n - 1):
        graph.add(gtsam.BetweenFactorRot3(rot_key(k), rot_key(k + 1), gtsam.Rot3(), weak_R))
        graph.add(gtsam.BetweenFactorPoint3(pos_key(k), pos_key(k + 1), np.zeros(3), weak_p))
    values = gtsam.Values()
    spline.insert_into(values)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.max_iterations)
    params.setRelativeErrorTol(config.relative_error_tol)
    params.setAbsoluteErrorTol(0.0)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    spline.read_from(result)
    return spline
