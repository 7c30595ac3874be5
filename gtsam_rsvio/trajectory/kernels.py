"""The split cubic B-spline's maths, its uniform basis ``MC`` and the helpers its kernels share.

The spline is evaluated by :func:`gtsam_rsvio.trajectory.kernels_nonuniform.evaluate` on every
layout, uniform or not (issue 19): each sample brings its segment's basis. The uniform kernel
that computed the Jacobians below by backward products is kept as the tests' oracle
(``tests/uniform_kernel.py``). The recursion and the Jacobians:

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
    logmap,
    matTmul,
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
