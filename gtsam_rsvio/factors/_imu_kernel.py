"""Compiled spline IMU residuals (paper eq. 10) with Jacobians, for all samples of one segment.

Per sample at time t (u its fraction in the segment, Mc and dt its segment's basis and
duration, ``KnotLayout.basis_at``), rows [gyro(3), acc(3)]:

    e_g = omega_B(t) - omega_meas + b_g
    e_a = y - a_meas + b_a,    y = R_W_B(t)^T (acc_W(t) - g_W)

Jacobians (right perturbations, ``kernels`` conventions):

    d e_g / d delta_k = d omega_B / d R_k                      (kernels J_omega)
    d e_a / d delta_k = [y]x dR/dR_k      (R Exp(th): Exp(th)^T y ~= y + y x th = y + [y]x th)
    d e_a / d p_k     = w_acc_k R^T
    d e / d bias      = [[0, I], [I, 0]]  (bias tangent [acc, gyro])
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gtsam_rsvio.trajectory import kernels_nonuniform as kn


@njit(cache=True)
def imu_segment(R4, p4, u, Mc, dt, gyro, acc, b_a, b_g, g_W, want_jac):
    """Returns (e (6m,), J_cp (8, 6m, 3) [4 rotation then 4 position blocks], J_b (6m, 6))."""
    m = u.shape[0]
    # bool(False): plain boolean, one specialization of evaluate_local (see _visual_kernel)
    out = kn.evaluate_local(R4, p4, u, Mc, dt, want_jac, bool(False))
    R, accW, omega, wacc, JR, Jw = out[0], out[3], out[5], out[10], out[11], out[12]
    e = np.empty(6 * m)
    J_cp = np.zeros((8, 6 * m, 3))
    J_b = np.zeros((6 * m, 6))
    y = np.empty(3)
    f = np.empty(3)
    for n in range(m):
        r0 = 6 * n
        for c in range(3):
            f[c] = accW[n, c] - g_W[c]
        for c in range(3):
            y[c] = R[n, 0, c] * f[0] + R[n, 1, c] * f[1] + R[n, 2, c] * f[2]
        for c in range(3):
            e[r0 + c] = omega[n, c] - gyro[n, c] + b_g[c]
            e[r0 + 3 + c] = y[c] - acc[n, c] + b_a[c]
        if not want_jac:
            continue
        for c in range(3):
            J_b[r0 + c, 3 + c] = 1.0
            J_b[r0 + 3 + c, c] = 1.0
        for k in range(4):
            for r in range(3):
                for c in range(3):
                    J_cp[k, r0 + r, c] = Jw[n, k, r, c]
                    J_cp[4 + k, r0 + 3 + r, c] = wacc[n, k] * R[n, c, r]
            # [y]x JR_k: column c is y x (column c of JR_k)
            for c in range(3):
                a0 = JR[n, k, 0, c]
                a1 = JR[n, k, 1, c]
                a2 = JR[n, k, 2, c]
                J_cp[k, r0 + 3, c] = y[1] * a2 - y[2] * a1
                J_cp[k, r0 + 4, c] = y[2] * a0 - y[0] * a2
                J_cp[k, r0 + 5, c] = y[0] * a1 - y[1] * a0
    return e, J_cp, J_b
