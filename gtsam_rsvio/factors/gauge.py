"""Gauge prior on the spline's pose at a time (position and yaw of T_W_B(t)).

VIO leaves the world position (3) and yaw (1) unobservable. :func:`gauge_prior_factors` fixes
them on one control point, which is exact for the batch problem, but in a sliding window with
preintegration marginalization (strategy 1) the IMU factors that tie that control point to its
neighbours are replaced by a constraint on the pose at the frame time, a combination of four
control points; the prior on the single control point then leaks through directions the
window no longer constrains (measured: the yaw information of the marginal prior fell from 1e8
to 2e3 rad^-2 within ten keyframes). Fixing the gauge on the pose at the first frame's time,
which the preintegration factor constrains directly, carries it through every marginalization.

Residual (4 rows), t fixed, pose from the spline (paper eq. 1-4):

    r = [ p_W_B(t) - p_ref ;  e_z^T Log(R_W_B(t) R_ref^T) ]
    d r_p / d p_k   = w_pos_k I
    d r_yaw / d delta_k = e_z^T Jr^-1(phi) R_ref dR/dR_k   (phi = Log(R R_ref^T); the right
                          tangent of R(t) maps to the world tangent through R_ref)

Keys: r_i..r_{i+3}, p_i..p_{i+3} supporting t.
"""

from __future__ import annotations

from functools import partial

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors.base import SplineLayout, make_factor
from gtsam_rsvio.keys import KeyScheme, resolve
from gtsam_rsvio.trajectory import kernels
from gtsam_rsvio.trajectory import kernels_nonuniform as kn
from gtsam_rsvio.trajectory.so3 import logmap, right_jacobian_inv


def _gauge_error(keys, u, Mc, dt, R_ref, p_ref, this, values, H):
    R4, p4 = kernels.segment_from_values(values, keys[:4], keys[4:])
    out = kn.evaluate_local(R4, p4, u, Mc, dt, H is not None, False)
    R, p, wpos, J_R = out[0][0], out[1][0], out[8][0], out[11][0]
    phi = np.empty(3)
    logmap(R @ R_ref.T, phi)
    e = np.concatenate([p - p_ref, phi[2:3]])
    if H is not None:
        Jinv = np.empty((3, 3))
        right_jacobian_inv(phi, Jinv)
        row = Jinv[2:3, :] @ R_ref
        for k in range(4):
            Hr = np.zeros((4, 3))
            Hr[3:4, :] = row @ J_R[k]
            H[k] = Hr
            Hp = np.zeros((4, 3))
            Hp[0:3, :] = wpos[k] * np.eye(3)
            H[4 + k] = Hp
    return e


def spline_gauge_prior_factor(layout: SplineLayout, t_s: float, R_ref: np.ndarray, p_ref: np.ndarray,
                              sigma_pos_m: float = 1e-4, sigma_yaw_rad: float = 1e-4,
                              validate: bool | None = None, keys: KeyScheme | None = None) -> gtsam.CustomFactor:
    """Prior on p_W_B(t_s) and the yaw of R_W_B(t_s) (module docstring); control points named
    by ``keys`` (default ``r<k>``/``p<k>``)."""
    if not (sigma_pos_m > 0 and sigma_yaw_rad > 0):
        raise ConfigError(f"gauge sigmas must be positive, got {sigma_pos_m!r}, {sigma_yaw_rad!r}")
    seg, u, Mc, dt = layout.basis_at(t_s)
    i = int(seg[0])
    if i < 0:
        raise ConfigError(f"gauge time {t_s} s is before the spline's first knot")
    ks = resolve(keys)
    keys = [ks.rot_key(i + k) for k in range(4)] + [ks.pos_key(i + k) for k in range(4)]
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_pos_m] * 3 + [sigma_yaw_rad]))
    fn = partial(_gauge_error, keys, np.ascontiguousarray(u), Mc, dt,
                 np.ascontiguousarray(R_ref, dtype=np.float64).reshape(3, 3),
                 np.asarray(p_ref, dtype=np.float64).reshape(3))
    return make_factor(noise, keys, fn, [3] * 8, "spline gauge prior", validate)
