"""Compiled evaluation of the split cubic B-spline on non-uniform knots, with its Jacobians.

The spline kernel of every layout (issue 19). Its outputs and conventions are those of the
uniform kernel the project used before (its maths in :mod:`gtsam_rsvio.trajectory.kernels`,
its code kept as the tests' oracle in ``tests/uniform_kernel.py``) (RIGHT perturbations, ``R_k <- R_k Exp(delta_k)``, ``p_k <- p_k + delta_k``); only the basis
differs: each sample brings its segment's cumulative basis matrix Mc (4x4) and duration dt
(:mod:`gtsam_rsvio.trajectory.knots`), lambda = Mc [1, u, u^2, u^3], d lambda/dt =
(d lambda/du) / dt. The rotation rates are the uniform kernel's stage recursion (its module
docstring; it holds for any lambda), with A_j = Exp(lambda_j d_j), x_j = A_j^T w_{j-1},
y_j = A_j^T a_{j-1}, e_j = lambda'_j d_j, and written with z_j = x_j x d_j as

    w_j = x_j + lambda'_j d_j,     a_j = y_j + lambda''_j d_j + lambda'_j z_j,
    q_j = A_j^T q_{j-1} + lambda'''_j d_j + (2 lambda'_j y_j + lambda''_j x_j + lambda'_j^2 z_j) x d_j

(the uniform kernel's 2 y x e + lambda'' x x d + (x x e) x e, collected into one cross product).

Jacobians are computed in forward mode instead of the uniform kernel's backward products: for
each d_k (k = 1..3) a block (G_R, G_w, G_a) = (dR/dd_k, domega_B/dd_k, dalpha_B/dd_k) of 3x3
matrices (R in its right tangent) is carried through the stages. Stage j maps a block already
present (k < j, d_j does not move) by

    G_R <- A_j^T G_R,   G_x = A_j^T G_w,   G_w <- G_x,   G_a <- A_j^T G_a - lambda'_j d_j^ G_x,

and starts the block of d_j, with g = lambda_j Jr(lambda_j d_j) and G_x = x_j^ g, as

    G_R = g,   G_w = G_x + lambda'_j I,   G_a = y_j^ g + lambda''_j I + lambda'_j x_j^ - lambda'_j d_j^ G_x:

the uniform kernel's dR/dd_j, dw/dd_j, da/dd_j and its later-stage propagation, applied in the
other order. The chain to the rotation control points is the uniform one: dd_j/dR_{i+j} =
Jr^-1(d_j) = Q_j, dd_j/dR_{i+j-1} = -Q_j^T, and dR/dR_i = (A_1 A_2 A_3)^T = R(t)^T R_i.

Compile time: the stage and the block update are small functions called in loops, each so3
helper appearing at one or two call sites (numba's IR inlining re-types a helper at every call
site). Measured cold (empty NUMBA_CACHE_DIR, this 2-core machine under load ~1.5), with its
callees: 4.3 s against 6.3 s for the uniform kernel with so3's helpers ``inline="always"``,
3.7 s against 3.3 s with them ``forceinline``. Per sample: 1.0 us with Jacobians and alpha
(the uniform kernel 0.8 us), 0.3 us without either (the same as it). In a whole run the
difference did not show (12 s of fast-1 / medium-1: 15.4 / 12.9 s before, 15.6 / 12.3 s after).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gtsam_rsvio.trajectory.kernels import pair_deltas
from gtsam_rsvio.trajectory.so3 import (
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
def _basis(Mc, dt, u, lam):
    """lam[0..3, j] = lambda_j and its first three time derivatives at fraction u."""
    inv = 1.0 / dt
    u2 = u * u
    for j in range(4):
        c0, c1, c2, c3 = Mc[j, 0], Mc[j, 1], Mc[j, 2], Mc[j, 3]
        lam[0, j] = c0 + c1 * u + c2 * u2 + c3 * u2 * u
        lam[1, j] = (c1 + 2.0 * c2 * u + 3.0 * c3 * u2) * inv
        lam[2, j] = (2.0 * c2 + 6.0 * c3 * u) * inv * inv
        lam[3, j] = 6.0 * c3 * inv * inv * inv


@njit(cache=True)
def _stage(A, d, l1, l2, l3, rates, st, s, want_alpha):
    """One rotation stage: ``rates`` (3,3) rows w, a, q <- stage j's from stage j-1's.

    Writes ``st`` (4,3) rows x_j = A^T w, y_j = A^T a, A^T q, z_j = x_j x d_j, which
    :func:`_push` reuses. With e = l1 d (l1, l2, l3: the first three time derivatives of
    lambda_j): w = x + l1 d, a = y + l2 d + l1 z, q = A^T q + l3 d + (2 l1 y + l2 x + l1^2 z) x d
    (= the uniform kernel's 2 y x e + lambda'' x x d + (x x e) x e). ``s`` (4,3) scratch.
    """
    nq = 3 if want_alpha else 1
    for k in range(nq):
        matTvec(A, rates[k], st[k])
    x, y, z = st[0], st[1], st[3]
    cross(x, d, z)
    for c in range(3):
        rates[0, c] = x[c] + l1 * d[c]
    if want_alpha:
        for c in range(3):
            rates[1, c] = y[c] + l2 * d[c] + l1 * z[c]
            s[0, c] = 2.0 * l1 * y[c] + l2 * x[c] + l1 * l1 * z[c]
        cross(s[0], d, s[1])
        for c in range(3):
            rates[2, c] = st[2, c] + l3 * d[c] + s[1, c]


@njit(cache=True)
def _push(A, G, H, l0, l1, l2, new, blk, S, want_alpha):
    """Stage j's map of d_k's Jacobian block ``blk`` (3,3,3): G_R, G_w, G_a (module docstring). ``new``: k = j, the block starts here (its input is
    zero); else k < j, d_j unperturbed. ``G`` = Jr(lambda_j d_j), ``H`` (3,3,3) = x_j^, y_j^,
    d_j^; l0, l1, l2 = lambda_j and its first two time derivatives; S (3,3,3) scratch."""
    nq = 3 if want_alpha else 2
    if not new:
        for q in range(nq):
            matTmul(A, blk[q], S[q])
        for q in range(nq):
            copy33(S[q], blk[q])                # dR, dw = dx, da = A^T da (+ below)
        dX = blk[1]
    else:
        g = blk[0]
        for r in range(3):
            for c in range(3):
                g[r, c] = l0 * G[r, c]          # dR = lambda Jr
        for q in range(nq - 1):
            matmul(H[q], g, S[q])               # x^ g, y^ g
        for r in range(3):
            for c in range(3):
                blk[1, r, c] = S[0, r, c] + (l1 if r == c else 0.0)
                if want_alpha:                  # y^ g + lambda'' I + lambda' x^
                    blk[2, r, c] = S[1, r, c] + (l2 if r == c else 0.0) + l1 * H[0, r, c]
        dX = S[0]
    if want_alpha:
        matmul(H[2], dX, S[2])                  # dx x e = -l1 d^ dx
        for r in range(3):
            for c in range(3):
                blk[2, r, c] -= l1 * S[2, r, c]


@njit(cache=True)
def evaluate(R_cp, p_cp, D, Q, idx, u, Mc, dt, want_jac, want_alpha):
    """Evaluate the spline at N times given by segment ``idx``, fraction ``u`` and the segment's
    cumulative basis ``Mc`` (N,4,4) and duration ``dt`` (N,) seconds (:meth:`KnotLayout.basis`).

    Inputs (R_cp (n,3,3), p_cp (n,3), D/Q from
    :func:`kernels.pair_deltas`, idx (N,) int64 local to R_cp, u (N,)), C-contiguous float64.
    Returns the same tuple: R, p, v, acc, jerk, omega, alpha, alpha_dot, wpos, wvel, wacc,
    J_R, J_omega, J_alpha (4,3,3 each, w.r.t. rotation control points idx..idx+3); Jacobians
    are zero when ``want_jac`` is False, the alpha terms when ``want_alpha`` is False.
    """
    N = idx.shape[0]
    R = np.empty((N, 3, 3))
    P = np.zeros((4, N, 3))                 # p, v, acc, jerk
    omega = np.empty((N, 3))
    alpha = np.zeros((N, 3))
    alpha_dot = np.zeros((N, 3))
    W = np.empty((4, N, 4))                 # weights of p, v, acc (returned) and jerk
    J = np.zeros((3, N, 4, 3, 3))           # J_R, J_omega, J_alpha

    lam = np.empty((4, 4))                  # lam[order, j]
    A = np.empty((3, 3))
    G = np.empty((3, 3))
    tmp = np.empty((3, 3))
    lw = np.empty(3)
    rates = np.empty((3, 3))                # w, a, q
    st = np.empty((4, 3))                   # x, y, A^T q, z of the current stage
    s = np.empty((4, 3))
    S = np.empty((3, 3, 3))
    H = np.empty((3, 3, 3))                 # x_j^, y_j^, d_j^
    T = np.empty((3, 3, 3, 3))              # T[k-1]: G_R, G_w, G_a of d_k
    nq = 3 if want_alpha else 2

    for n in range(N):
        i = idx[n]
        _basis(Mc[n], dt[n], u[n], lam)

        # --- positions: P[o] = sum_k B_k^(o) p_{i+k}, B_k = lambda_k - lambda_{k+1}
        for k in range(4):
            for o in range(4):
                b = lam[o, k] - (lam[o, k + 1] if k < 3 else 0.0)
                W[o, n, k] = b
                for c in range(3):
                    P[o, n, c] += b * p_cp[i + k, c]

        # --- rotation, rates and (forward-mode) tangents, stage by stage
        copy33(R_cp[i], R[n])
        for r in range(3):
            for c in range(3):
                rates[r, c] = 0.0
        for j in range(1, 4):
            dj = D[i + j - 1]
            for c in range(3):
                lw[c] = lam[0, j] * dj[c]
            expmap(lw, A)
            matmul(R[n], A, tmp)
            copy33(tmp, R[n])
            _stage(A, dj, lam[1, j], lam[2, j], lam[3, j], rates, st, s, want_alpha)
            if want_jac:
                right_jacobian(lw, G)
                for q in range(3):
                    hat(st[q] if q < 2 else dj, H[q])
                for k in range(j):
                    _push(A, G, H, lam[0, j], lam[1, j], lam[2, j], k == j - 1, T[k], S, want_alpha)
        for c in range(3):
            omega[n, c] = rates[0, c]
            if want_alpha:
                alpha[n, c] = rates[1, c]
                alpha_dot[n, c] = rates[2, c]
        if not want_jac:
            continue

        # --- chain to the control points: dR/dR_i = (A_1 A_2 A_3)^T = R(t)^T R_i, then for
        # each d_j + G Q_j on control point i+j and - G Q_j^T on i+j-1 (G = T[j-1, q])
        matTmul(R[n], R_cp[i], J[0, n, 0])
        for q in range(nq):
            for j in range(1, 4):
                Qj = Q[i + j - 1]
                Gq = T[j - 1, q]
                for r in range(3):
                    for c in range(3):
                        h_f = 0.0
                        h_t = 0.0
                        for m in range(3):
                            h_f += Gq[r, m] * Qj[m, c]
                            h_t += Gq[r, m] * Qj[c, m]
                        J[q, n, j, r, c] += h_f
                        J[q, n, j - 1, r, c] -= h_t
    return (R, P[0], P[1], P[2], P[3], omega, alpha, alpha_dot, W[0], W[1], W[2], J[0], J[1], J[2])


@njit(cache=True)
def evaluate_local(R4, p4, u, Mc, dt, want_jac, want_alpha):
    """One segment's four control points (R4 (4,3,3), p4 (4,3)) at fractions ``u`` with each
    sample's basis ``Mc`` (N,4,4) and duration ``dt`` (N,): :func:`evaluate` fused with
    :func:`kernels.pair_deltas`, the entry point of factors that read four control points."""
    D, Q = pair_deltas(R4)
    idx = np.zeros(u.shape[0], dtype=np.int64)
    return evaluate(R4, p4, D, Q, idx, u, Mc, dt, want_jac, want_alpha)


@njit(cache=True)
def locate(knots, first_knot, dt, t):
    """(global segment i, fraction u, table row s) of time ``t`` in a :class:`KnotTable`
    (``knots`` (K,) = knots ``first_knot ..``, ``dt`` (K-5,) the segment durations): the
    segment with ``knots[s+2] <= t < knots[s+3]`` (binary search). ``s = -1`` (and i, u
    meaningless) when t is outside ``[knots[2], knots[K-3])`` or not finite."""
    K = knots.shape[0]
    if not (t >= knots[2] and t < knots[K - 3]):
        return np.int64(first_knot), 0.0, np.int64(-1)
    lo = 2
    hi = K - 3          # knots[lo] <= t < knots[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if knots[mid] <= t:
            lo = mid
        else:
            hi = mid
    s = lo - 2
    return np.int64(lo + first_knot), (t - knots[lo]) / dt[s], np.int64(s)

