"""SO(3) primitives compiled with numba, for the spline kernels.

Conventions (``conventions.md``): right perturbation, ``R.retract(d) = R @ Exp(d)``;
``Jr(phi)`` is the right Jacobian, ``Exp(phi + dphi) ~= Exp(phi) Exp(Jr(phi) dphi)``;
``Jr_inv`` its inverse, ``Log(Exp(phi) Exp(d)) ~= phi + Jr_inv(phi) d``; the left Jacobian
is ``Jl(phi) = Jr(phi)^T``.

Closed forms (Barfoot, State Estimation for Robotics, sec. 7.1), theta = |phi|, W = phi^:

    Exp(phi)    = I + sin(theta)/theta W + (1 - cos(theta))/theta^2 W^2
    Jr(phi)     = I - (1 - cos(theta))/theta^2 W + (theta - sin(theta))/theta^3 W^2
    Jr_inv(phi) = I + 1/2 W + (1/theta^2 - (1 + cos(theta)) / (2 theta sin(theta))) W^2

Below ``SMALL`` rad the coefficients use their Taylor series (exact to double precision there),
so 1e-9 rad and 0 are handled without cancellation. The functions write into 3x3 output
arrays to avoid allocation in the kernels' inner loops; they are plain Python when numba
is disabled (``NUMBA_DISABLE_JIT=1``), which the tests use to cover them too.

The small helpers are ``forceinline=True``: numba compiles each once and marks it LLVM
``alwaysinline``, so LLVM inlines it into every caller. ``inline="always"`` (numba's own IR
inlining, used before) gives the same code but re-types the helper's IR at every call site:
the uniform spline kernel (now ``tests/uniform_kernel.py``) compiled in 6.3 s with it and 4.5 s with ``forceinline``, and evaluated as
fast (816 vs 805 ns per sample with Jacobians, N = 5000); with neither, LLVM does not inline them
and ``evaluate`` ran 22 % slower (997 ns) (issue 14, measured on this 2-core machine).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SMALL = 1e-4  # rad; Taylor terms below keep relative error < 1e-17 here


@njit(cache=True, forceinline=True)
def cross(a, b, out):
    """out = a x b (3-vectors)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, forceinline=True)
def copy3(src, out):
    """out[:] = src (3-vector) as a loop: an array assignment would compile numba's shape-check
    error message (its string formatting cost seconds of first-run compilation)."""
    for c in range(3):
        out[c] = src[c]


@njit(cache=True, forceinline=True)
def copy33(src, out):
    """out[:, :] = src (3x3) as a loop (see :func:`copy3`)."""
    for r in range(3):
        for c in range(3):
            out[r, c] = src[r, c]


@njit(cache=True, forceinline=True)
def hat(w, out):
    """out = w^ (skew-symmetric, w^ x = w x x)."""
    out[0, 0] = 0.0
    out[0, 1] = -w[2]
    out[0, 2] = w[1]
    out[1, 0] = w[2]
    out[1, 1] = 0.0
    out[1, 2] = -w[0]
    out[2, 0] = -w[1]
    out[2, 1] = w[0]
    out[2, 2] = 0.0


@njit(cache=True, forceinline=True)
def _quadratic_form(w, c0, c1, c2, out):
    """out = c0 I + c1 w^ + c2 w^ w^   (w^ w^ = w w^T - |w|^2 I)."""
    x, y, z = w[0], w[1], w[2]
    n2 = x * x + y * y + z * z
    out[0, 0] = c0 + c2 * (x * x - n2)
    out[1, 1] = c0 + c2 * (y * y - n2)
    out[2, 2] = c0 + c2 * (z * z - n2)
    out[0, 1] = -c1 * z + c2 * x * y
    out[1, 0] = c1 * z + c2 * x * y
    out[0, 2] = c1 * y + c2 * x * z
    out[2, 0] = -c1 * y + c2 * x * z
    out[1, 2] = -c1 * x + c2 * y * z
    out[2, 1] = c1 * x + c2 * y * z


@njit(cache=True)
def expmap(w, out):
    """out = Exp(w), w in rad (rotation vector)."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if t2 < SMALL * SMALL:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    _quadratic_form(w, 1.0, a, b, out)


@njit(cache=True)
def right_jacobian(w, out):
    """out = Jr(w)."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if t2 < SMALL * SMALL:
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        c = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    else:
        t = math.sqrt(t2)
        b = (1.0 - math.cos(t)) / t2
        c = (t - math.sin(t)) / (t2 * t)
    _quadratic_form(w, 1.0, -b, c, out)


@njit(cache=True)
def right_jacobian_inv(w, out):
    """out = Jr(w)^-1 (valid for |w| < pi)."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if t2 < SMALL * SMALL:
        c = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        t = math.sqrt(t2)
        c = 1.0 / t2 - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))
    _quadratic_form(w, 1.0, 0.5, c, out)


@njit(cache=True)
def logmap(R, out):
    """out = Log(R) in rad, |out| in [0, pi].

    Away from pi: theta = atan2(|s|, (tr - 1)/2) with s = vee(R - R^T)/2 = sin(theta) axis,
    which is accurate at small angles (no arccos). Near pi (cos < -0.9 and small sin) the axis
    comes from the symmetric part, R + R^T = 2 cos I + 2 (1 - cos) a a^T.
    """
    sx = 0.5 * (R[2, 1] - R[1, 2])
    sy = 0.5 * (R[0, 2] - R[2, 0])
    sz = 0.5 * (R[1, 0] - R[0, 1])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    s = math.sqrt(sx * sx + sy * sy + sz * sz)
    if c > -0.9 or s > 0.3:
        t = math.atan2(s, c)
        if s < SMALL:
            k = 1.0 + s * s / 6.0  # t / sin(t) for small t (c ~ 1 here)
        else:
            k = t / s
        out[0] = k * sx
        out[1] = k * sy
        out[2] = k * sz
        return
    # near pi: a a^T = (R + R^T - 2 c I) / (2 (1 - c)); take the largest diagonal for the axis
    t = math.atan2(s, c)
    d = 1.0 - c
    axx = (R[0, 0] - c) / d
    ayy = (R[1, 1] - c) / d
    azz = (R[2, 2] - c) / d
    if axx >= ayy and axx >= azz:
        ax = math.sqrt(max(axx, 0.0))
        ay = (R[0, 1] + R[1, 0]) / (2.0 * d * ax)
        az = (R[0, 2] + R[2, 0]) / (2.0 * d * ax)
    elif ayy >= azz:
        ay = math.sqrt(max(ayy, 0.0))
        ax = (R[0, 1] + R[1, 0]) / (2.0 * d * ay)
        az = (R[1, 2] + R[2, 1]) / (2.0 * d * ay)
    else:
        az = math.sqrt(max(azz, 0.0))
        ax = (R[0, 2] + R[2, 0]) / (2.0 * d * az)
        ay = (R[1, 2] + R[2, 1]) / (2.0 * d * az)
    # sign of the axis from the antisymmetric part (sin(t) > 0 for t in (0, pi))
    if ax * sx + ay * sy + az * sz < 0.0:
        ax, ay, az = -ax, -ay, -az
    out[0] = t * ax
    out[1] = t * ay
    out[2] = t * az


# ---- small helpers on 3x3 matrices (explicit loops: faster than BLAS calls at this size) ----

@njit(cache=True, forceinline=True)
def matmul(A, B, out):
    """out = A @ B (3x3); out must not alias A or B."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]


@njit(cache=True, forceinline=True)
def matTmul(A, B, out):
    """out = A^T @ B (3x3); out must not alias A or B."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[0, r] * B[0, c] + A[1, r] * B[1, c] + A[2, r] * B[2, c]


@njit(cache=True, forceinline=True)
def matmulT(A, B, out):
    """out = A @ B^T (3x3); out must not alias A or B."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[c, 0] + A[r, 1] * B[c, 1] + A[r, 2] * B[c, 2]


@njit(cache=True, forceinline=True)
def matTvec(A, x, out):
    """out = A^T x."""
    for r in range(3):
        out[r] = A[0, r] * x[0] + A[1, r] * x[1] + A[2, r] * x[2]


@njit(cache=True, forceinline=True)
def matvec(A, x, out):
    """out = A x."""
    for r in range(3):
        out[r] = A[r, 0] * x[0] + A[r, 1] * x[1] + A[r, 2] * x[2]


def exp_np(w: np.ndarray) -> np.ndarray:
    """Exp of one rotation vector, as a new 3x3 array (convenience for Python callers)."""
    out = np.empty((3, 3))
    expmap(np.ascontiguousarray(w, dtype=np.float64), out)
    return out


def log_np(R: np.ndarray) -> np.ndarray:
    """Log of one rotation matrix, as a new 3-vector (convenience for Python callers)."""
    out = np.empty(3)
    logmap(np.ascontiguousarray(R, dtype=np.float64), out)
    return out
