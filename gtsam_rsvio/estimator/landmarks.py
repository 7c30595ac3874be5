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

from dataclasses import dataclass, field

import numpy as np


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
    n = xy.shape[0]
    if n < 2:
        return None
    f = np.concatenate([xy, np.ones((n, 1))], axis=1)
    # express everything in the anchor camera: R_a^T (R_n f_n) and centres R_a^T (c_n - c_a)
    Ra, ca = R_W_C[0], p_W_C[0]
    R_rel = np.einsum("ji,njk->nik", Ra, R_W_C)           # R_Ca_Cn
    c_rel = (p_W_C - ca) @ Ra                               # c_n in anchor frame
    d = np.einsum("nij,nj->ni", R_rel, f)                  # ray directions in anchor frame
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cosang = np.clip(d @ d[0], -1.0, 1.0)
    if np.arccos(cosang).max() < config.min_parallax_rad:
        return None
    # (I - d d^T)(X - c) = 0 for each ray: normal equations of the midpoint method
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for k in range(n):
        P = np.eye(3) - np.outer(d[k], d[k])
        A += P
        b += P @ c_rel[k]
    try:
        X = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return None
    # depths along each camera's z axis
    z = np.einsum("nji,nj->ni", R_rel, X - c_rel)[:, 2]
    if not (np.all(z > config.min_depth_m) and np.all(z < config.max_depth_m)):
        return None
    pc = np.einsum("nji,nj->ni", R_rel, X - c_rel)
    res = pc[:, :2] / pc[:, 2:3] - xy
    if np.abs(res).max() > config.max_reproj_norm:
        return None
    return float(1.0 / z[0])
