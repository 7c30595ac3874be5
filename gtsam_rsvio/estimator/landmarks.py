"""Landmarks of the window: observations per frame, anchor, inverse depth (paper sec. III-B).

A landmark is anchored at its first observation in the window; its inverse depth
``lam = 1 / z_C_a`` lives in the anchor camera at the anchor's row time. It enters the graph
once :func:`triangulate` finds a depth from the row poses of at least two frames
("landmarks are triangulated by the specific row poses of RS keyframes", sec. III-B).

Triangulation: for each observation n with camera pose ``T_W_C,n`` at its row time and
normalized bearing ``f_n = [x, y, 1]``, the 3-D point X satisfies ``[f_n]x R_C_W,n (X - c_n) = 0``;
stacking two independent rows per observation gives a linear least-squares problem in X
(solved in the anchor camera frame for conditioning). Accepted when every depth is within
``[min_depth_m, max_depth_m]`` and the largest angle between the rays is at least
``min_parallax_rad``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit


@dataclass
class Observation:
    t_frame_s: float       # image timestamp (first row), run-relative seconds
    xy: np.ndarray         # undistorted normalized coordinates (2,)
    row_px: float          # raw pixel row (fixes the observation time)
    uv: np.ndarray         # raw pixel (2,)


@dataclass
class Landmark:
    id: int
    obs: dict[int, Observation] = field(default_factory=dict)  # frame id -> observation
    in_graph: bool = False          # inverse depth key inserted, track factor present
    # world point (m) the landmark had when its anchor keyframe was marginalized: the depth a
    # re-anchored track starts from when its new observations have too little parallax to
    # triangulate (VINS-Mono shifts the depth to the new anchor the same way)
    p_W_hint: np.ndarray | None = None

    @property
    def anchor(self) -> int:
        return min(self.obs)

    def targets(self) -> list[int]:
        a = self.anchor
        return sorted(f for f in self.obs if f != a)


@dataclass(frozen=True)
class TriangulationConfig:
    min_depth_m: float = 0.1
    max_depth_m: float = 100.0
    min_parallax_rad: float = 0.02
    max_reproj_norm: float = 0.01   # normalized-plane residual bound after triangulation


def triangulate(R_W_C: np.ndarray, p_W_C: np.ndarray, xy: np.ndarray,
                config: TriangulationConfig = TriangulationConfig()) -> float | None:
    """Inverse depth in the first (anchor) camera, or None when not well constrained.

    ``R_W_C`` (N,3,3), ``p_W_C`` (N,3) camera poses at the observations' row times, ``xy`` (N,2).
    """
    lam = triangulate_many(R_W_C, p_W_C, xy, np.array([0, xy.shape[0]], dtype=np.int64), config)[0]
    return None if np.isnan(lam) else float(lam)


def triangulate_many(R_W_C: np.ndarray, p_W_C: np.ndarray, xy: np.ndarray, ptr: np.ndarray,
                     config: TriangulationConfig = TriangulationConfig()) -> np.ndarray:
    """:func:`triangulate` for many landmarks at once: landmark i has the observations
    ``ptr[i]:ptr[i+1]`` (anchor first); NaN where it is rejected."""
    return _triangulate_many(np.ascontiguousarray(R_W_C, dtype=np.float64),
                             np.ascontiguousarray(p_W_C, dtype=np.float64),
                             np.ascontiguousarray(xy, dtype=np.float64), np.asarray(ptr, dtype=np.int64),
                             config.min_depth_m, config.max_depth_m, config.min_parallax_rad,
                             config.max_reproj_norm)


def triangulate_on_spline(spline, T_B_C, t_s: np.ndarray, xy: np.ndarray, ptr: np.ndarray,
                          config: TriangulationConfig = TriangulationConfig()) -> np.ndarray:
    """:func:`triangulate_many` with the camera poses at the observation times ``t_s`` (IMU
    clock, row times) taken from ``spline`` and the extrinsic ``T_B_C`` (4x4)."""
    ev = spline.evaluate(np.asarray(t_s, dtype=np.float64))
    T = np.asarray(T_B_C, dtype=np.float64)
    return triangulate_many(ev.R_W_B @ T[:3, :3], ev.p_W_B + ev.R_W_B @ T[:3, 3], xy, ptr, config)


@njit(cache=True)
def _solve3(A, b, X):
    """X = A^-1 b for a 3x3 A by Cramer's rule (X_j = det(A with column j replaced by b) / det A);
    returns det A and leaves X unset when it is 0. Written out instead of np.linalg.det/solve:
    those compile LAPACK wrappers and numba's shape-check messages, 6-11 s of a first run."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if det == 0.0:
        return det
    # rows of the adjugate (the cofactor matrix transposed) times b
    X[0] = (c00 * b[0] + (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) * b[1]
            + (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) * b[2]) / det
    X[1] = (c01 * b[0] + (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) * b[1]
            + (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) * b[2]) / det
    X[2] = (c02 * b[0] + (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) * b[1]
            + (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * b[2]) / det
    return det


@njit(cache=True)
def _triangulate_many(R_W_C, p_W_C, xy, ptr, min_depth, max_depth, min_parallax, max_reproj):
    n_lm = ptr.shape[0] - 1
    out = np.full(n_lm, np.nan)
    for i in range(n_lm):
        a = ptr[i]
        n = ptr[i + 1] - a
        if n < 2:
            continue
        # everything in the anchor camera: R_a^T (R_n f_n) and centres R_a^T (c_n - c_a)
        Ra = R_W_C[a]
        R_rel = np.empty((n, 3, 3))
        c_rel = np.empty((n, 3))
        d = np.empty((n, 3))
        for k in range(n):
            Rk = R_W_C[a + k]
            for r in range(3):
                for c in range(3):
                    R_rel[k, r, c] = Ra[0, r] * Rk[0, c] + Ra[1, r] * Rk[1, c] + Ra[2, r] * Rk[2, c]
            for r in range(3):
                c_rel[k, r] = (Ra[0, r] * (p_W_C[a + k, 0] - p_W_C[a, 0]) + Ra[1, r] * (p_W_C[a + k, 1] - p_W_C[a, 1])
                               + Ra[2, r] * (p_W_C[a + k, 2] - p_W_C[a, 2]))
            f0, f1 = xy[a + k, 0], xy[a + k, 1]
            nrm = 0.0
            for r in range(3):
                d[k, r] = R_rel[k, r, 0] * f0 + R_rel[k, r, 1] * f1 + R_rel[k, r, 2]
                nrm += d[k, r] * d[k, r]
            nrm = math.sqrt(nrm)
            for r in range(3):
                d[k, r] /= nrm
        max_ang = 0.0
        for k in range(n):
            ca = min(1.0, max(-1.0, d[k, 0] * d[0, 0] + d[k, 1] * d[0, 1] + d[k, 2] * d[0, 2]))
            max_ang = max(max_ang, math.acos(ca))
        if max_ang < min_parallax:
            continue
        # (I - d d^T)(X - c) = 0 for each ray: normal equations of the midpoint method
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for k in range(n):
            for r in range(3):
                for c in range(3):
                    P = (1.0 if r == c else 0.0) - d[k, r] * d[k, c]
                    A[r, c] += P
                    b[r] += P * c_rel[k, c]
        X = np.empty(3)
        if abs(_solve3(A, b, X)) < 1e-12:
            continue
        ok = True
        z0 = 0.0
        for k in range(n):
            pc = np.empty(3)
            for r in range(3):  # R_rel^T (X - c)
                pc[r] = (R_rel[k, 0, r] * (X[0] - c_rel[k, 0]) + R_rel[k, 1, r] * (X[1] - c_rel[k, 1])
                         + R_rel[k, 2, r] * (X[2] - c_rel[k, 2]))
            if not (min_depth < pc[2] < max_depth):
                ok = False
                break
            if abs(pc[0] / pc[2] - xy[a + k, 0]) > max_reproj or abs(pc[1] / pc[2] - xy[a + k, 1]) > max_reproj:
                ok = False
                break
            if k == 0:
                z0 = pc[2]
        if ok:
            out[i] = 1.0 / z0
    return out
