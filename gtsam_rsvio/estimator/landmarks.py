"""Landmarks of the window: observations per frame, anchor, inverse depth (paper sec. III-B).

A landmark is anchored at its first observation in the window; its inverse depth
``lam = 1 / z_C_a`` lives in the anchor camera at the anchor's row time. It enters the graph
once :func:`triangulate` finds a depth from the row poses of at least two frames
("landmarks are triangulated by the specific row poses of RS keyframes", sec. III-B).

Triangulation, the one of the package (the initializer's SfM and the diagnosis call it too): for
each observation n with camera pose ``T_W_C,n`` at its row time and unit bearing
``d_n = R_W_C,n [x, y, 1] / |.|``, the point X is the midpoint of the rays, the least-squares
solution of ``(I - d_n d_n^T)(X - c_n) = 0`` over all n (solved in the first camera's frame for
conditioning). :func:`triangulate_many` gives the anchor's inverse depth and accepts it when every
depth is within ``[min_depth_m, max_depth_m]``, every reprojection within ``max_reproj_norm`` and
the largest angle between the rays at least ``min_parallax_rad``; :func:`triangulate_points` gives
world points with no acceptance test, refined by Gauss-Newton on the reprojection error.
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


SINGULAR_DET = 1e-12        # determinant of the midpoint's normal equations (sum of ray projectors,
                            # dimensionless) below which the rays are taken as parallel
GN_ITERATIONS = 5           # Gauss-Newton steps of :func:`triangulate_points`
GN_START_DEPTH_M = (0.2, 50.0)  # its start on the first ray: the midpoint's depth, clipped to this
GN_MIN_DEPTH_M = 1e-3       # observations nearer than this (in front of the camera) skip a step
GN_DAMPING = 1e-6           # damping of its normal equations, a fraction of their trace ...
GN_DAMPING_FLOOR = 1e-12    # ... plus this (1 / normalized-plane units squared)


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


def camera_poses(R_W_B: np.ndarray, p_W_B: np.ndarray, T_B_C) -> tuple[np.ndarray, np.ndarray]:
    """``(R_W_C (N,3,3), p_W_C (N,3))``: body poses ``R_W_B`` (N,3,3), ``p_W_B`` (N,3) composed
    with the extrinsic ``T_B_C`` (4x4, camera to body)."""
    T = np.asarray(T_B_C, dtype=np.float64)
    return R_W_B @ T[:3, :3], p_W_B + R_W_B @ T[:3, 3]


def camera_poses_on_spline(spline, T_B_C, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`camera_poses` at the times ``t_s`` (IMU clock, s): the body pose of ``spline``
    composed with the extrinsic ``T_B_C`` (4x4)."""
    ev = spline.evaluate(np.asarray(t_s, dtype=np.float64))
    return camera_poses(ev.R_W_B, ev.p_W_B, T_B_C)


def triangulate_on_spline(spline, T_B_C, t_s: np.ndarray, xy: np.ndarray, ptr: np.ndarray,
                          config: TriangulationConfig = TriangulationConfig()) -> np.ndarray:
    """:func:`triangulate_many` with the camera poses at the observation times ``t_s`` (IMU
    clock, row times) from :func:`camera_poses_on_spline`."""
    R_W_C, p_W_C = camera_poses_on_spline(spline, T_B_C, t_s)
    return triangulate_many(R_W_C, p_W_C, xy, ptr, config)


def triangulate_points(R_W_C: np.ndarray, p_W_C: np.ndarray, xy: np.ndarray, ptr: np.ndarray,
                       use: np.ndarray | None = None, gauss_newton_iterations: int = GN_ITERATIONS) -> np.ndarray:
    """World points (L,3) of many landmarks, with no acceptance test: landmark i has the
    observations ``ptr[i]:ptr[i+1]`` of which those with ``use`` (N,) bool (default all) count.

    The midpoint of their rays (the triangulation of :func:`triangulate_many`, in the camera of
    the first used observation), then ``gauss_newton_iterations`` Gauss-Newton steps on the
    normalized-plane reprojection error (:func:`_refine_point`) started on the first ray at the
    midpoint's depth clipped to ``GN_START_DEPTH_M`` (at its far end when the rays are parallel:
    a low-parallax point stays where it reprojects best, whatever its depth). With 0 iterations
    the midpoint itself. NaN rows: fewer than two rays used, or (0 iterations) parallel rays.
    """
    N = np.asarray(xy).shape[0]
    use = np.ones(N, dtype=np.bool_) if use is None else np.asarray(use, dtype=np.bool_)
    R_W_C = np.asarray(R_W_C, dtype=np.float64)
    p_W_C = np.asarray(p_W_C, dtype=np.float64)
    # rows not used may hold NaN (a time outside the spline): never read, but kept finite
    R_W_C = np.ascontiguousarray(np.where(use[:, None, None], R_W_C, 0.0))
    p_W_C = np.ascontiguousarray(np.where(use[:, None], p_W_C, 0.0))
    return _points_W(R_W_C, p_W_C, np.ascontiguousarray(xy, dtype=np.float64),
                     np.ascontiguousarray(ptr, dtype=np.int64), np.ascontiguousarray(use),
                     int(gauss_newton_iterations), GN_START_DEPTH_M[0], GN_START_DEPTH_M[1])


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
def _anchor_rays(R_W_C, p_W_C, xy, obs):
    """The rays of observations ``obs`` in the camera of the first, ``obs[0]``: rotations
    ``R_rel = R_a^T R_n``, centres ``c_rel = R_a^T (c_n - c_a)`` and unit directions
    ``d = R_rel [x, y, 1] / |.|``."""
    n = obs.shape[0]
    a = obs[0]
    Ra = R_W_C[a]
    R_rel = np.empty((n, 3, 3))
    c_rel = np.empty((n, 3))
    d = np.empty((n, 3))
    for k in range(n):
        o = obs[k]
        Rk = R_W_C[o]
        for r in range(3):
            for c in range(3):
                R_rel[k, r, c] = Ra[0, r] * Rk[0, c] + Ra[1, r] * Rk[1, c] + Ra[2, r] * Rk[2, c]
        for r in range(3):
            c_rel[k, r] = (Ra[0, r] * (p_W_C[o, 0] - p_W_C[a, 0]) + Ra[1, r] * (p_W_C[o, 1] - p_W_C[a, 1])
                           + Ra[2, r] * (p_W_C[o, 2] - p_W_C[a, 2]))
        f0, f1 = xy[o, 0], xy[o, 1]
        nrm = 0.0
        for r in range(3):
            d[k, r] = R_rel[k, r, 0] * f0 + R_rel[k, r, 1] * f1 + R_rel[k, r, 2]
            nrm += d[k, r] * d[k, r]
        nrm = math.sqrt(nrm)
        for r in range(3):
            d[k, r] /= nrm
    return R_rel, c_rel, d


@njit(cache=True)
def _midpoint(c_rel, d, X):
    """The point X closest to all rays (module docstring): the normal equations of
    ``(I - d d^T)(X - c) = 0`` summed over the rays, solved by :func:`_solve3`; returns their
    determinant (X unset when it is below ``SINGULAR_DET``)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for k in range(d.shape[0]):
        for r in range(3):
            for c in range(3):
                P = (1.0 if r == c else 0.0) - d[k, r] * d[k, c]
                A[r, c] += P
                b[r] += P * c_rel[k, c]
    return _solve3(A, b, X)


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
        R_rel, c_rel, d = _anchor_rays(R_W_C, p_W_C, xy, np.arange(a, a + n))
        max_ang = 0.0
        for k in range(n):
            ca = min(1.0, max(-1.0, d[k, 0] * d[0, 0] + d[k, 1] * d[0, 1] + d[k, 2] * d[0, 2]))
            max_ang = max(max_ang, math.acos(ca))
        if max_ang < min_parallax:
            continue
        X = np.empty(3)
        if abs(_midpoint(c_rel, d, X)) < SINGULAR_DET:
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


@njit(cache=True)
def _points_W(R_W_C, p_W_C, xy, ptr, use, iterations, start_min, start_max):
    """:func:`triangulate_points` (its docstring); NaN rows where fewer than two rays are used."""
    n_lm = ptr.shape[0] - 1
    out = np.full((n_lm, 3), np.nan)
    X = np.empty(3)
    for i in range(n_lm):
        n = 0
        for o in range(ptr[i], ptr[i + 1]):
            n += use[o]
        if n < 2:
            continue
        obs = np.empty(n, dtype=np.int64)
        k = 0
        for o in range(ptr[i], ptr[i + 1]):
            if use[o]:
                obs[k] = o
                k += 1
        _, c_rel, d = _anchor_rays(R_W_C, p_W_C, xy, obs)
        det = _midpoint(c_rel, d, X)
        if iterations == 0:
            if abs(det) < SINGULAR_DET:
                continue
        else:  # start on the first ray, at the midpoint's depth along it, clipped
            depth = start_max
            if abs(det) >= SINGULAR_DET:
                depth = min(start_max, max(start_min, X[0] * d[0, 0] + X[1] * d[0, 1] + X[2] * d[0, 2]))
            for r in range(3):
                X[r] = depth * d[0, r]
        a = obs[0]
        Ra = R_W_C[a]
        for r in range(3):  # anchor camera -> world
            out[i, r] = Ra[r, 0] * X[0] + Ra[r, 1] * X[1] + Ra[r, 2] * X[2] + p_W_C[a, r]
        if iterations > 0:
            _refine_point(R_W_C, p_W_C, xy, obs, iterations, out[i])
    return out


@njit(cache=True)
def _refine_point(R_W_C, p_W_C, xy, obs, iterations, X):
    """Gauss-Newton on ``sum_n |pi(R_W_C,n^T (X - c_n)) - xy_n|^2`` (normalized plane) over the
    world point X, in place; observations at depths below ``GN_MIN_DEPTH_M`` are left out of a
    step, and the normal equations are damped by ``GN_DAMPING`` times their trace."""
    A = np.empty((3, 3))
    g = np.empty(3)
    step = np.empty(3)
    pc = np.empty(3)
    for _ in range(iterations):
        A[:] = 0.0
        g[:] = 0.0
        for o in obs:
            R = R_W_C[o]
            for r in range(3):  # R^T (X - c)
                pc[r] = (R[0, r] * (X[0] - p_W_C[o, 0]) + R[1, r] * (X[1] - p_W_C[o, 1])
                         + R[2, r] * (X[2] - p_W_C[o, 2]))
            z = pc[2]
            if not z > GN_MIN_DEPTH_M:
                continue
            e0 = pc[0] / z - xy[o, 0]
            e1 = pc[1] / z - xy[o, 1]
            # d e / d X = D R^T, D = [[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]]
            for c in range(3):
                J0 = (R[c, 0] - pc[0] / z * R[c, 2]) / z
                J1 = (R[c, 1] - pc[1] / z * R[c, 2]) / z
                g[c] += J0 * e0 + J1 * e1
                for q in range(c + 1):
                    Jq0 = (R[q, 0] - pc[0] / z * R[q, 2]) / z
                    Jq1 = (R[q, 1] - pc[1] / z * R[q, 2]) / z
                    A[c, q] += J0 * Jq0 + J1 * Jq1
        for c in range(3):
            for q in range(c):
                A[q, c] = A[c, q]
        lam = GN_DAMPING * (A[0, 0] + A[1, 1] + A[2, 2]) + GN_DAMPING_FLOOR
        for c in range(3):
            A[c, c] += lam
        if _solve3(A, g, step) == 0.0:
            return
        for c in range(3):
            X[c] -= step[c]
