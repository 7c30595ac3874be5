"""The uniform-knot spline kernel the project evaluated with until issue 19 (commit 383508e's
``gtsam_rsvio/trajectory/kernels.py`` ``_basis`` / ``evaluate`` / ``evaluate_local``), moved here
unchanged as the tests' oracle: ``kernels_nonuniform`` on uniform knots must give its outputs
to 1e-12 (``test_nonuniform_spline.py``). Its maths (backward Jacobian products, the constant
basis ``kernels.MC``) is in ``gtsam_rsvio/trajectory/kernels.py``'s module docstring.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gtsam_rsvio.trajectory.kernels import MC
from gtsam_rsvio.trajectory.kernels import pair_deltas
from gtsam_rsvio.trajectory.so3 import (
    copy3,
    copy33,
    cross,
    expmap,
    hat,
    matmul,
    matTmul,
    matTvec,
    right_jacobian,
)


@njit(cache=True)
def _basis(u, inv_dt, lam, dlam, ddlam, dddlam):
    """Cumulative basis lambda_j and its time derivatives at u (writes 4-vectors)."""
    u2 = u * u
    u3 = u2 * u
    for j in range(4):
        lam[j] = MC[j, 0] + MC[j, 1] * u + MC[j, 2] * u2 + MC[j, 3] * u3
        dlam[j] = (MC[j, 1] + 2.0 * MC[j, 2] * u + 3.0 * MC[j, 3] * u2) * inv_dt
        ddlam[j] = (2.0 * MC[j, 2] + 6.0 * MC[j, 3] * u) * inv_dt * inv_dt
        dddlam[j] = 6.0 * MC[j, 3] * inv_dt * inv_dt * inv_dt


@njit(cache=True)
def evaluate(R_cp, p_cp, D, Q, idx, u, dt, want_jac, want_alpha):
    """Evaluate the spline at N times given by segment ``idx`` and fraction ``u``.

    Inputs: R_cp (n,3,3), p_cp (n,3), D/Q from :func:`pair_deltas`, idx (N,) int64, u (N,).
    Returns a tuple of arrays (N leading):
      R (3,3), p, v, acc, jerk, omega, alpha, alpha_dot (3,), wpos/wvel/wacc (4,) position weights,
      J_R, J_omega, J_alpha (4,3,3) Jacobians w.r.t. rotation control points idx..idx+3.
    Jacobian arrays are zero-filled when ``want_jac`` is False; alpha terms when ``want_alpha`` is False.
    """
    N = idx.shape[0]
    inv_dt = 1.0 / dt
    R = np.empty((N, 3, 3))
    p = np.empty((N, 3))
    v = np.empty((N, 3))
    acc = np.empty((N, 3))
    jerk = np.empty((N, 3))
    omega = np.empty((N, 3))
    alpha = np.zeros((N, 3))
    alpha_dot = np.zeros((N, 3))
    wpos = np.empty((N, 4))
    wvel = np.empty((N, 4))
    wacc = np.empty((N, 4))
    J_R = np.zeros((N, 4, 3, 3))
    J_w = np.zeros((N, 4, 3, 3))
    J_a = np.zeros((N, 4, 3, 3))

    lam = np.empty(4)
    dlam = np.empty(4)
    ddlam = np.empty(4)
    dddlam = np.empty(4)
    A = np.empty((4, 3, 3))       # A[1..3]
    Jr = np.empty((4, 3, 3))      # Jr(lambda_j d_j)
    P = np.empty((4, 3, 3))       # P[j] = A_{j+1} .. A_3
    X = np.empty((4, 3))          # x_j
    Y = np.empty((4, 3))          # y_j
    tmp = np.empty((3, 3))
    tmp2 = np.empty((3, 3))
    Gw = np.empty((3, 3))
    Ga = np.empty((3, 3))
    M = np.empty((3, 3))
    H = np.empty((3, 3))
    lw = np.empty(3)
    w = np.empty(3)
    a = np.empty(3)
    q = np.empty(3)
    v3 = np.empty(3)
    v4 = np.empty(3)
    ed = np.empty(3)

    for n in range(N):
        i = idx[n]
        _basis(u[n], inv_dt, lam, dlam, ddlam, dddlam)

        # --- positions: p = sum_k B_k p_{i+k}
        for k in range(4):
            nxt_l = lam[k + 1] if k < 3 else 0.0
            nxt_d = dlam[k + 1] if k < 3 else 0.0
            nxt_dd = ddlam[k + 1] if k < 3 else 0.0
            nxt_ddd = dddlam[k + 1] if k < 3 else 0.0
            wpos[n, k] = lam[k] - nxt_l
            wvel[n, k] = dlam[k] - nxt_d
            wacc[n, k] = ddlam[k] - nxt_dd
            wjerk = dddlam[k] - nxt_ddd
            for c in range(3):
                if k == 0:
                    p[n, c] = 0.0
                    v[n, c] = 0.0
                    acc[n, c] = 0.0
                    jerk[n, c] = 0.0
                pc = p_cp[i + k, c]
                p[n, c] += wpos[n, k] * pc
                v[n, c] += wvel[n, k] * pc
                acc[n, c] += wacc[n, k] * pc
                jerk[n, c] += wjerk * pc

        # --- rotation and its rates, stage by stage
        for c in range(3):
            w[c] = 0.0
            a[c] = 0.0
            q[c] = 0.0
        copy33(R_cp[i], R[n])
        for j in range(1, 4):
            dj = D[i + j - 1]
            for c in range(3):
                lw[c] = lam[j] * dj[c]
            expmap(lw, A[j])
            if want_jac:
                right_jacobian(lw, Jr[j])
            matmul(R[n], A[j], tmp)
            copy33(tmp, R[n])
            matTvec(A[j], w, X[j])
            for c in range(3):
                ed[c] = dlam[j] * dj[c]
            if want_alpha:
                matTvec(A[j], a, Y[j])
                # q_j = A^T q + 2 y x e + lam''' d + lam'' x x d + (x x e) x e
                matTvec(A[j], q, v3)
                copy3(v3, q)
                cross(Y[j], ed, v3)
                for c in range(3):
                    q[c] += 2.0 * v3[c] + dddlam[j] * dj[c]
                cross(X[j], dj, v3)
                for c in range(3):
                    q[c] += ddlam[j] * v3[c]
                cross(X[j], ed, v3)
                cross(v3, ed, v4)
                for c in range(3):
                    q[c] += v4[c]
                # a_j = y + lam'' d + x x e
                cross(X[j], ed, v3)
                for c in range(3):
                    a[c] = Y[j][c] + ddlam[j] * dj[c] + v3[c]
            for c in range(3):
                w[c] = X[j][c] + ed[c]
        copy3(w, omega[n])
        if want_alpha:
            copy3(a, alpha[n])
            copy3(q, alpha_dot[n])
        if not want_jac:
            continue

        # --- Jacobians w.r.t. d_j, then chained to the control points
        for r in range(3):
            for c in range(3):
                P[3, r, c] = 1.0 if r == c else 0.0
        copy33(A[3], P[2])
        matmul(A[2], A[3], P[1])
        # direct dependence of R(t) on R_i: (A1 A2 A3)^T
        matmul(A[1], P[1], tmp)
        for r in range(3):
            for c in range(3):
                J_R[n, 0, r, c] = tmp[c, r]
        for j in range(1, 4):
            dj = D[i + j - 1]
            Qj = Q[i + j - 1]
            # dR/dd_j = P_j^T lam_j Jr_j
            matTmul(P[j], Jr[j], M)
            for r in range(3):
                for c in range(3):
                    M[r, c] *= lam[j]
            # dw_j/dd_j and da_j/dd_j
            hat(X[j], H)
            matmul(H, Jr[j], tmp)                     # x^ Jr
            for r in range(3):
                for c in range(3):
                    Gw[r, c] = lam[j] * tmp[r, c] + (dlam[j] if r == c else 0.0)
            if want_alpha:
                hat(dj, tmp2)
                matmul(tmp2, tmp, Ga)                 # d^ x^ Jr
                hat(Y[j], tmp2)
                matmul(tmp2, Jr[j], tmp)              # y^ Jr
                for r in range(3):
                    for c in range(3):
                        Ga[r, c] = (lam[j] * tmp[r, c] + (ddlam[j] if r == c else 0.0)
                                    + dlam[j] * (H[r, c] - lam[j] * Ga[r, c]))
            # later stages m > j
            for m in range(j + 1, 4):
                if want_alpha:
                    matTmul(A[m], Gw, tmp)            # A_m^T dw
                    hat(D[i + m - 1], tmp2)
                    matmul(tmp2, tmp, H)              # d_m^ A_m^T dw
                    matTmul(A[m], Ga, tmp2)
                    for r in range(3):
                        for c in range(3):
                            Ga[r, c] = tmp2[r, c] - dlam[m] * H[r, c]
                    copy33(tmp, Gw)
                else:
                    matTmul(A[m], Gw, tmp)
                    copy33(tmp, Gw)
            # chain: + G Q_j on control point i+j, - G Q_j^T on control point i+j-1
            for r in range(3):
                for c in range(3):
                    sR = 0.0
                    sRt = 0.0
                    sw = 0.0
                    swt = 0.0
                    sa = 0.0
                    sat = 0.0
                    for k in range(3):
                        sR += M[r, k] * Qj[k, c]
                        sRt += M[r, k] * Qj[c, k]
                        sw += Gw[r, k] * Qj[k, c]
                        swt += Gw[r, k] * Qj[c, k]
                        if want_alpha:
                            sa += Ga[r, k] * Qj[k, c]
                            sat += Ga[r, k] * Qj[c, k]
                    J_R[n, j, r, c] += sR
                    J_R[n, j - 1, r, c] -= sRt
                    J_w[n, j, r, c] += sw
                    J_w[n, j - 1, r, c] -= swt
                    if want_alpha:
                        J_a[n, j, r, c] += sa
                        J_a[n, j - 1, r, c] -= sat
    return R, p, v, acc, jerk, omega, alpha, alpha_dot, wpos, wvel, wacc, J_R, J_w, J_a


@njit(cache=True)
def evaluate_local(R4, p4, u, dt, want_jac, want_alpha):
    """Evaluate one segment's four control points (R4 (4,3,3), p4 (4,3)) at fractions ``u``.

    This is the entry point for factors, which read exactly four control points per time
    from gtsam Values; it fuses :func:`pair_deltas` and :func:`evaluate` in one compiled call.
    """
    D, Q = pair_deltas(R4)
    idx = np.zeros(u.shape[0], dtype=np.int64)
    return evaluate(R4, p4, D, Q, idx, u, dt, want_jac, want_alpha)
