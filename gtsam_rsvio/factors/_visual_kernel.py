"""Compiled reprojection of one landmark track (paper eq. 6, 7, 9) with all Jacobians.

Notation (frames in names, right perturbations as gtsam, ``conventions.md``):

    t_n      = t_frame_n + off + row_n * td                     (mode RS; GS drops row_n * td)
    R_n, p_n = R_W_B(t_n), p_W_B(t_n) from the spline; omega_n = omega_B(t_n), v_n = v_W_B(t_n)
    p_C_a    = f_a / lam                (f_a = [x_a, y_a, 1], the anchor's normalized bearing)
    p_B_a    = R_B_C p_C_a + p_B_C
    p_W      = R_a p_B_a + p_a
    p_B_b    = R_b^T (p_W - p_b)
    p_C_b    = R_B_C^T (p_B_b - p_B_C),   xy_b = p_C_b[:2] / p_C_b[2]

Jacobians (Jpi = d xy / d p_C_b, G = Jpi R_B_C^T, Gw = G R_b^T):

    d xy / d theta_b = G [p_B_b]x          (theta_b: right tangent of R_b)
    d xy / d p_b     = -Gw
    d xy / d theta_a = -Gw R_a [p_B_a]x
    d xy / d p_a     = Gw
    d xy / d lam     = -Gw R_a R_B_C f_a / lam^2
    d xy / d t_a     = Gw (R_a (omega_a x p_B_a) + v_a)        (dR/dt = R omega^, eq. 8)
    d xy / d t_b     = G (p_B_b x omega_b - R_b^T v_b)
    d xy / d td      = row_a d xy/d t_a + row_b d xy/d t_b       (eq. 7 and 9)
    d xy / d off     = d xy/d t_a + d xy/d t_b

and theta_n = sum_k dR/dR_k delta_k, p_n = sum_k w_pos_k p_k over the four supporting control
points (``kernels_nonuniform.evaluate``). Blocks of control points shared by anchor and target add up.

Mode CV (constant velocity, RS-VINS-Mono style): the pose at t_frame (+ off = 0) is moved to
the row with the frame's velocity, tau = row * td_known:

    R_row = R Exp(omega tau),  p_row = p + v tau
    d theta_row / d delta_k = Exp(-omega tau) dR/dR_k + tau Jr(omega tau) d omega/dR_k
    d p_row / d p_k = (w_pos_k + tau w_vel_k) I

Times are placed on segments by the knots of a :class:`~gtsam_rsvio.trajectory.knots.KnotTable`
(``kernels_nonuniform.locate``), each with its segment's basis: uniform or not, one code path.
Control points are passed as a contiguous range starting at global index ``g0``; entries whose
``compact`` index is -1 are not keys of the factor (gap fillers) and must never be used: a time
whose support touches one makes the kernel return its index in ``status``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gtsam_rsvio.trajectory import kernels
from gtsam_rsvio.trajectory import kernels_nonuniform as kn
from gtsam_rsvio.trajectory.so3 import copy33, expmap, matmul, matTmul, right_jacobian

MODE_RS = 0
MODE_GS = 1
MODE_CV = 2


@njit(cache=True)
def row_times(t_frame, rows, td, off, mode):
    n = t_frame.shape[0]
    t = np.empty(n)
    for i in range(n):
        t[i] = t_frame[i] + off
        if mode == MODE_RS:
            t[i] += rows[i] * td
    return t


@njit(cache=True)
def world_to_camera(R_W_B, p_W_B, p_W, R_BC, p_BC, d, p_B, p_C):
    """``p_B = R_W_B^T (p_W - p_W_B)``, ``p_C = R_B_C^T (p_B - p_B_C)`` into ``p_B``, ``p_C``
    (``d`` scratch (3,)): a world point in the camera of body pose ``(R_W_B, p_W_B)``."""
    for c in range(3):
        d[c] = p_W[c] - p_W_B[c]
    for r in range(3):
        p_B[r] = R_W_B[0, r] * d[0] + R_W_B[1, r] * d[1] + R_W_B[2, r] * d[2]
    for r in range(3):
        p_C[r] = (R_BC[0, r] * (p_B[0] - p_BC[0]) + R_BC[1, r] * (p_B[1] - p_BC[1])
                  + R_BC[2, r] * (p_B[2] - p_BC[2]))


@njit(cache=True)
def project_points(R_W_B, p_W_B, p_W, R_BC, p_BC):
    """``(xy (N,2), z (N,))``: world points ``p_W`` (N,3) on the normalized plane of the camera
    at body poses ``R_W_B`` (N,3,3), ``p_W_B`` (N,3), and their depths ``z = p_C[2]`` (xy NaN
    where z is 0): the projection :func:`project_track` applies to its targets, for callers
    that hold world points and poses (the diagnosis)."""
    n = p_W.shape[0]
    xy = np.empty((n, 2))
    z = np.empty(n)
    d = np.empty(3)
    p_B = np.empty(3)
    p_C = np.empty(3)
    for i in range(n):
        world_to_camera(R_W_B[i], p_W_B[i], p_W[i], R_BC, p_BC, d, p_B, p_C)
        z[i] = p_C[2]
        if p_C[2] == 0.0:
            xy[i, 0] = xy[i, 1] = np.nan
            continue
        iz = 1.0 / p_C[2]
        xy[i, 0] = p_C[0] * iz
        xy[i, 1] = p_C[1] * iz
    return xy, z


@njit(cache=True)
def project_track(R_cp, p_cp, compact, n_keys, g0, knots, first_knot, Mc_tab, dt_tab, t_frame, rows, td, off,
                  mode, td_known, f_a, lam, R_BC, p_BC, want_jac, meas, finish, whiten, sigma, kind, kk):
    """Project a landmark anchored at time 0 into targets 1..M.

    ``compact[r]`` is the key position of range entry r (-1: not a key), ``n_keys`` their number.
    Returns (status, xy (M,2), J_cp (2 n_keys, 2M, 3) [rotation blocks, then position blocks, in
    key order], J_col (2M,3) with columns d/d lam, d/d td, d/d off, e). With ``finish`` the
    residual ``xy - meas`` is formed here and, with ``whiten``, whitened and robustified as
    :func:`robust_rows` (Jacobians transformed in place), as e (2M,); otherwise e is empty and
    the caller finishes (pixel residuals need the camera model). ``status`` is -1, or the index of the first time whose support is not valid.
    """
    n_t = t_frame.shape[0]
    M = n_t - 1
    Kr = R_cp.shape[0]
    xy = np.zeros((M, 2))
    nk = n_keys
    J_cp = np.zeros((2 * nk, 2 * M, 3))  # rotation keys 0..nk-1, position keys nk..2nk-1
    e = np.zeros(0)
    J_col = np.zeros((2 * M, 3))  # columns: lam, td, off

    t = row_times(t_frame, rows, td, off, mode)
    idx = np.empty(n_t, dtype=np.int64)
    u = np.empty(n_t)
    Mc = np.empty((n_t, 4, 4))
    dt = np.empty(n_t)
    for n in range(n_t):
        seg, u[n], row = kn.locate(knots, first_knot, dt_tab, t[n])
        loc = seg - g0
        ok = row >= 0 and loc >= 0 and loc + 3 < Kr
        if ok:
            for k in range(4):
                if compact[loc + k] < 0:
                    ok = False
        if not ok:
            return n, xy, J_cp, J_col, e
        idx[n] = loc
        for r in range(4):   # element loops: an array assignment compiles numba's generic copy (seconds)
            for c in range(4):
                Mc[n, r, c] = Mc_tab[row, r, c]
        dt[n] = dt_tab[row]

    D, Q = kernels.pair_deltas(R_cp)
    # bool(False): a plain boolean, not Literal[bool](False), so numba reuses the one compiled
    # specialization of evaluate (the one Python calls) instead of compiling another
    out = kn.evaluate(R_cp, p_cp, D, Q, idx, u, Mc, dt, want_jac, bool(False))
    R, p, v, omega = out[0], out[1], out[2], out[5]
    wpos, wvel, JR, Jw = out[8], out[9], out[11], out[12]

    if mode == MODE_CV:
        E = np.empty((3, 3))
        Jr = np.empty((3, 3))
        tmp = np.empty((3, 3))
        wt = np.empty(3)
        for n in range(n_t):
            tau = rows[n] * td_known
            for c in range(3):
                wt[c] = omega[n, c] * tau
            expmap(wt, E)
            matmul(R[n], E, tmp)
            copy33(tmp, R[n])
            for c in range(3):
                p[n, c] += v[n, c] * tau
            if want_jac:
                right_jacobian(wt, Jr)
                for k in range(4):
                    matTmul(E, JR[n, k], tmp)
                    for r in range(3):
                        for c in range(3):
                            acc = tmp[r, c]
                            for q in range(3):
                                acc += tau * Jr[r, q] * Jw[n, k, q, c]
                            JR[n, k, r, c] = acc
                    wpos[n, k] += tau * wvel[n, k]

    # anchor point in body and world
    Ra = R[0]
    pa = p[0]
    pCa = np.empty(3)
    pBa = np.empty(3)
    for c in range(3):
        pCa[c] = f_a[c] / lam
    for r in range(3):
        pBa[r] = R_BC[r, 0] * pCa[0] + R_BC[r, 1] * pCa[1] + R_BC[r, 2] * pCa[2] + p_BC[r]
    pW = np.empty(3)
    for r in range(3):
        pW[r] = Ra[r, 0] * pBa[0] + Ra[r, 1] * pBa[1] + Ra[r, 2] * pBa[2] + pa[r]

    # anchor-side helpers: Ra [pBa]x, dpW/dta, Ra R_BC f_a
    RaHat = np.empty((3, 3))  # Ra [pBa]x : column c = Ra (pBa x e_c)
    for r in range(3):
        RaHat[r, 0] = Ra[r, 1] * pBa[2] - Ra[r, 2] * pBa[1]
        RaHat[r, 1] = Ra[r, 2] * pBa[0] - Ra[r, 0] * pBa[2]
        RaHat[r, 2] = Ra[r, 0] * pBa[1] - Ra[r, 1] * pBa[0]
    wxp = np.empty(3)
    wa = omega[0]
    wxp[0] = wa[1] * pBa[2] - wa[2] * pBa[1]
    wxp[1] = wa[2] * pBa[0] - wa[0] * pBa[2]
    wxp[2] = wa[0] * pBa[1] - wa[1] * pBa[0]
    dpW_dta = np.empty(3)
    for r in range(3):
        dpW_dta[r] = Ra[r, 0] * wxp[0] + Ra[r, 1] * wxp[1] + Ra[r, 2] * wxp[2] + v[0, r]
    dpW_dlam = np.empty(3)
    for r in range(3):
        s = 0.0
        for c in range(3):
            s += Ra[r, c] * (pBa[c] - p_BC[c])
        dpW_dlam[r] = -s / lam

    d = np.empty(3)
    pBb = np.empty(3)
    pCb = np.empty(3)
    G = np.empty((2, 3))
    Gw = np.empty((2, 3))
    Hb = np.empty((2, 3))
    Ha = np.empty((2, 3))
    rb = np.empty(3)
    loc_a = idx[0]
    for m in range(M):
        n = m + 1
        Rb = R[n]
        world_to_camera(Rb, p[n], pW, R_BC, p_BC, d, pBb, pCb)
        iz = 1.0 / pCb[2]
        x = pCb[0] * iz
        y = pCb[1] * iz
        xy[m, 0] = x
        xy[m, 1] = y
        if not want_jac:
            continue
        # G = Jpi R_BC^T, Jpi = iz [[1, 0, -x], [0, 1, -y]]
        for c in range(3):
            G[0, c] = iz * (R_BC[c, 0] - x * R_BC[c, 2])
            G[1, c] = iz * (R_BC[c, 1] - y * R_BC[c, 2])
        # Gw = G Rb^T
        for r in range(2):
            for c in range(3):
                Gw[r, c] = G[r, 0] * Rb[c, 0] + G[r, 1] * Rb[c, 1] + G[r, 2] * Rb[c, 2]
        # Hb = G [pBb]x ; Ha = -Gw Ra [pBa]x
        for r in range(2):
            Hb[r, 0] = G[r, 1] * pBb[2] - G[r, 2] * pBb[1]   # row r of G [pBb]x = G[r] x pBb
            Hb[r, 1] = G[r, 2] * pBb[0] - G[r, 0] * pBb[2]
            Hb[r, 2] = G[r, 0] * pBb[1] - G[r, 1] * pBb[0]
            for c in range(3):
                Ha[r, c] = -(Gw[r, 0] * RaHat[0, c] + Gw[r, 1] * RaHat[1, c] + Gw[r, 2] * RaHat[2, c])
        loc_b = idx[n]
        r0 = 2 * m
        for k in range(4):
            ka = compact[loc_a + k]
            kb = compact[loc_b + k]
            for r in range(2):
                for c in range(3):
                    sa = 0.0
                    sb = 0.0
                    for q in range(3):
                        sa += Ha[r, q] * JR[0, k, q, c]
                        sb += Hb[r, q] * JR[n, k, q, c]
                    J_cp[ka, r0 + r, c] += sa
                    J_cp[kb, r0 + r, c] += sb
                    J_cp[nk + ka, r0 + r, c] += wpos[0, k] * Gw[r, c]
                    J_cp[nk + kb, r0 + r, c] -= wpos[n, k] * Gw[r, c]
        # time derivatives: d xy/d tb = G (pBb x omega_b - Rb^T v_b)
        wb = omega[n]
        rb[0] = pBb[1] * wb[2] - pBb[2] * wb[1]
        rb[1] = pBb[2] * wb[0] - pBb[0] * wb[2]
        rb[2] = pBb[0] * wb[1] - pBb[1] * wb[0]
        for c in range(3):
            rb[c] -= Rb[0, c] * v[n, 0] + Rb[1, c] * v[n, 1] + Rb[2, c] * v[n, 2]
        for r in range(2):
            dta = Gw[r, 0] * dpW_dta[0] + Gw[r, 1] * dpW_dta[1] + Gw[r, 2] * dpW_dta[2]
            dtb = G[r, 0] * rb[0] + G[r, 1] * rb[1] + G[r, 2] * rb[2]
            J_col[r0 + r, 0] = Gw[r, 0] * dpW_dlam[0] + Gw[r, 1] * dpW_dlam[1] + Gw[r, 2] * dpW_dlam[2]
            J_col[r0 + r, 2] = dta + dtb
            J_col[r0 + r, 1] = rows[0] * dta + rows[n] * dtb
    if finish:
        res = xy - meas
        if whiten:
            e = robust_rows(res, sigma, kind, kk, J_cp, J_col, want_jac)
        else:
            e = res.reshape(2 * M)
    return -1, xy, J_cp, J_col, e


@njit(cache=True)
def robust_rows(res, sigma, kind, k, jacs_3d, jacs_col, linearizing):
    """Whiten and robustify each 2-row observation exactly as gtsam's Robust noise model does
    for one 2-row factor; returns the new residual and transforms the Jacobians in place.

    ``res`` (M,2) raw residual, r = res / sigma each observation's whitened residual, rho the
    loss and w = rho'(|r|)/|r| the IRLS weight (Huber: rho = x^2/2 up to k, k|x| - k^2/2 beyond,
    w = min(1, k/|x|); Cauchy: rho = k^2/2 log(1 + x^2/k^2), w = 1/(1 + x^2/k^2)).

    - ``linearizing`` (called with Jacobians): e = sqrt(w) r and J <- sqrt(w) J / sigma, the
      system gtsam's ``Robust::WhitenSystem`` builds (b = -sqrt(w) r, A = sqrt(w) A).
    - otherwise (error evaluation): e = sqrt(2 rho(|r|)) r/|r|, so 0.5 |e|^2 = rho, the cost
      gtsam's robust ``error()`` reports.

    A gtsam CustomFactor calls its callback without Jacobians for ``error()`` and with them for
    ``linearize()``, so a stacked factor reproduces per-observation robust factors in both.
    kind 0: none (whitening only), 1: Huber(k), 2: Cauchy(k).
    ``jacs_3d`` (K,2M,3) stacks, ``jacs_col`` (2M,c) columns.
    """
    M = res.shape[0]
    e = np.empty(2 * M)
    S = np.zeros((2, 2))
    for m in range(M):
        r0 = res[m, 0] / sigma
        r1 = res[m, 1] / sigma
        nr = math.sqrt(r0 * r0 + r1 * r1)
        w = 1.0
        rho = 0.5 * nr * nr
        if kind == 1 and nr > k:
            w = k / nr
            rho = k * nr - 0.5 * k * k
        elif kind == 2:
            w = 1.0 / (1.0 + nr * nr / (k * k))
            rho = 0.5 * k * k * math.log1p(nr * nr / (k * k))
        if linearizing:
            a = math.sqrt(w)
        elif nr > 0.0:
            a = math.sqrt(2.0 * rho) / nr
        else:
            a = 1.0
        e[2 * m] = a * r0
        e[2 * m + 1] = a * r1
        if linearizing:
            S[0, 0] = a / sigma
            S[1, 1] = a / sigma
            apply_2x2(S, m, jacs_3d, jacs_col)
    return e


@njit(cache=True)
def apply_2x2(S, m, jacs_3d, jacs_col):
    """Left-multiply the row pair (2m, 2m+1) of every Jacobian by S (2x2), in place."""
    r0 = 2 * m
    for kk in range(jacs_3d.shape[0]):
        for c in range(jacs_3d.shape[2]):
            x0 = jacs_3d[kk, r0, c]
            x1 = jacs_3d[kk, r0 + 1, c]
            jacs_3d[kk, r0, c] = S[0, 0] * x0 + S[0, 1] * x1
            jacs_3d[kk, r0 + 1, c] = S[1, 0] * x0 + S[1, 1] * x1
    for c in range(jacs_col.shape[1]):
        x0 = jacs_col[r0, c]
        x1 = jacs_col[r0 + 1, c]
        jacs_col[r0, c] = S[0, 0] * x0 + S[0, 1] * x1
        jacs_col[r0 + 1, c] = S[1, 0] * x0 + S[1, 1] * x1


@njit(cache=True)
def apply_pixel(Jd, jacs_3d, jacs_col):
    """Chain d uv / d xy (M,2,2) into every Jacobian, in place."""
    for m in range(Jd.shape[0]):
        apply_2x2(Jd[m], m, jacs_3d, jacs_col)
