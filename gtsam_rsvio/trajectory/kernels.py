"""Compiled evaluation of the split cubic B-spline and its analytic derivatives.

Maths (paper eq. 1-3; Sommer et al., CVPR 2020, re-derived here for RIGHT perturbations).

Segment i, u in [0, 1), cumulative basis lambda_j(u) = (Mc [1, u, u^2, u^3])_j, j = 1..3,
with lambda' = d lambda / dt (= d lambda/du / dt), lambda'' and lambda''' likewise.

    d_j  = Log(R_{i+j-1}^T R_{i+j})          A_j = Exp(lambda_j d_j)
    R(t) = R_i A_1 A_2 A_3                    P_j = A_{j+1} ... A_3  (P_3 = I)

Body angular velocity, acceleration and its rate, stage by stage (w_0 = a_0 = q_0 = 0):

    x_j = A_j^T w_{j-1},  y_j = A_j^T a_{j-1},  e_j = lambda'_j d_j
    w_j = x_j + e_j
    a_j = y_j + lambda''_j d_j + x_j x e_j
    q_j = A_j^T q_{j-1} + 2 y_j x e_j + lambda'''_j d_j + lambda''_j x_j x d_j + (x_j x e_j) x e_j

omega_B = w_3, alpha_B = d omega_B/dt = a_3, d alpha_B/dt = q_3.

Jacobians with respect to d_j (right tangent of R(t), plain for vectors):

    dR/dd_j      = P_j^T lambda_j Jr(lambda_j d_j)
    dw_j/dd_j    = x_j^ lambda_j Jr_j + lambda'_j I
    da_j/dd_j    = y_j^ lambda_j Jr_j + lambda''_j I + lambda'_j (x_j^ - d_j^ x_j^ lambda_j Jr_j)
    (using d(A_j^T z)/dd_j = (A_j^T z)^ lambda_j Jr_j), then through the later stages m > j:
    da <- A_m^T da - lambda'_m d_m^ A_m^T dw,   dw <- A_m^T dw.

Chain to the control points (right perturbation R_k <- R_k Exp(delta_k)):

    dd_j/dR_{i+j} = Jr^-1(d_j),  dd_j/dR_{i+j-1} = -Jl^-1(d_j) = -Jr^-1(d_j)^T,
    and R(t) also depends on R_i directly: dR/dR_i += (A_1 A_2 A_3)^T.

Positions: p(t) = sum_k B_k(u) p_{i+k} with B_0 = 1 - lambda_1, B_k = lambda_k - lambda_{k+1},
B_3 = lambda_3, so dp/dp_{i+k} = B_k I; v, acc_W and jerk use the time derivatives of B.
Time derivatives of the pose are the rates themselves: d/dt of R (right tangent) is omega_B,
of p is v, of v is acc_W, of acc_W is jerk, of omega_B is alpha_B, of alpha_B is q_3.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gtsam_rsvio.trajectory.so3 import (
    copy3,
    copy33,
    cross,
    expmap,
    hat,
    logmap,
    matmul,
    matTmul,
    matTvec,
    right_jacobian,
    right_jacobian_inv,
)

# 6 * Mc: cumulative basis matrix of the uniform cubic B-spline (conventions.md).
MC = np.array(
    [[6.0, 0.0, 0.0, 0.0], [5.0, 3.0, -3.0, 1.0], [1.0, 3.0, 3.0, -2.0], [0.0, 0.0, 0.0, 1.0]]
) / 6.0


@njit(cache=True)
def pair_deltas(R_cp):
    """d_k = Log(R_k^T R_{k+1}) and Jr^-1(d_k) for all consecutive control points."""
    n = R_cp.shape[0]
    D = np.empty((max(n - 1, 0), 3))
    Q = np.empty((max(n - 1, 0), 3, 3))
    rel = np.empty((3, 3))
    for k in range(n - 1):
        matTmul(R_cp[k], R_cp[k + 1], rel)
        logmap(rel, D[k])
        right_jacobian_inv(D[k], Q[k])
    return D, Q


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


def segment_from_values(values, rot_keys, pos_keys) -> tuple[np.ndarray, np.ndarray]:
    """The control points ``rot_keys`` / ``pos_keys`` from gtsam ``values`` (four for one segment,
    or a window's run): R (n,3,3), p (n,3), both C-contiguous float64, the one layout
    :func:`evaluate_local` and :func:`evaluate` are compiled for (a ``np.stack`` of gtsam's
    column-major matrices is neither C nor F and compiled a second specialization of them:
    seconds of first-run compilation)."""
    n = len(rot_keys)
    R4 = np.empty((n, 3, 3))
    p4 = np.empty((n, 3))
    for k in range(n):
        R4[k] = values.atRot3(rot_keys[k]).matrix()
        p4[k] = values.atPoint3(pos_keys[k])
    return R4, p4
