"""Image mode: rolling-shutter rendering of the textured room, row by row.

Row v of a frame stamped ``t_f`` (IMU clock, after the time offset) is exposed at
``t_v = t_f + v * line_delay_true``; with exposure ``E > 0`` it integrates
``K = blur_samples`` poses at ``t_v + E ((k + 1/2) / K - 1/2)``, k = 0..K-1 (centred on t_v).
For pixel (u, v) the ray in the camera frame is the TRUE camera's undistorted bearing
``b = (x, y, 1)``, ``(x, y) = undistort(u, v)`` (fixed per camera, computed once); in the world
it is ``d = R_W_C(t) b`` from ``o = p_W_C(t)`` with ``T_W_C = T_W_B T_B_C``. The grey value is
the bilinear texture sample at the wall the ray hits (:mod:`~gtsam_rsvio.simulation.scene`),
averaged over the K sub-samples; Gaussian image noise is added and the result rounded to uint8.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from gtsam_rsvio.camera.models import CameraModel
from gtsam_rsvio.simulation.scene import Room, shade_rays
from gtsam_rsvio.trajectory.spline import SplitSpline


def pixel_bearings(camera: CameraModel) -> np.ndarray:
    """(H, W, 3) bearings (x, y, 1) of every pixel centre (u = column, v = row) of ``camera``.

    Pixels whose undistortion does not converge (far outside the valid field of view of a strong
    distortion) get the bearing of the nearest converged pixel in their row (they are rare at the
    image corners and never observed in feature mode)."""
    H, W = camera.height, camera.width
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    xy = camera.undistort(np.stack([uu.ravel(), vv.ravel()], axis=1)).reshape(H, W, 2)
    bad = ~np.isfinite(xy).all(axis=2)
    if bad.any():
        for r in np.nonzero(bad.any(axis=1))[0]:
            good = np.nonzero(~bad[r])[0]
            idx = good[np.clip(np.searchsorted(good, np.arange(W)), 0, len(good) - 1)]
            xy[r] = xy[r, idx]
    b = np.ones((H, W, 3))
    b[:, :, :2] = xy
    return b


@njit(parallel=True, cache=True)
def _render(bearings, R_W_C, p_W_C, lo, hi, tex, inv_texel, offsets):
    """bearings (H,W,3); R_W_C (H,K,3,3), p_W_C (H,K,3) per row and sub-sample -> (H,W) float."""
    H, W = bearings.shape[0], bearings.shape[1]
    K = R_W_C.shape[1]
    out = np.empty((H, W), np.float32)
    for v in prange(H):
        d = np.empty(3)
        for u in range(W):
            acc = 0.0
            for k in range(K):
                R = R_W_C[v, k]
                b = bearings[v, u]
                for i in range(3):
                    d[i] = R[i, 0] * b[0] + R[i, 1] * b[1] + R[i, 2] * b[2]
                acc += shade_rays(p_W_C[v, k], d, lo, hi, tex, inv_texel, offsets)
            out[v, u] = acc / K
    return out


def row_camera_poses(spline: SplitSpline, T_B_C: np.ndarray, t_frame_s: float, n_rows: int,
                     line_delay_s: float, exposure_s: float = 0.0, n_sub: int = 1):
    """``R_W_C`` (H,K,3,3) and ``p_W_C`` (H,K,3) at each row's exposure sub-times."""
    K = n_sub if exposure_s > 0 else 1
    frac = ((np.arange(K) + 0.5) / K - 0.5) if K > 1 else np.zeros(1)
    t = t_frame_s + np.arange(n_rows)[:, None] * line_delay_s + exposure_s * frac[None, :]
    ev = spline.evaluate(t.ravel())
    R_W_C = ev.R_W_B @ T_B_C[:3, :3]
    p_W_C = ev.p_W_B + ev.R_W_B @ T_B_C[:3, 3]
    return R_W_C.reshape(n_rows, K, 3, 3), p_W_C.reshape(n_rows, K, 3)


def render_frame(room: Room, bearings: np.ndarray, spline: SplitSpline, T_B_C: np.ndarray,
                 t_frame_s: float, line_delay_s: float, exposure_s: float = 0.0,
                 n_sub: int = 8) -> np.ndarray:
    """The noise-free float32 (H, W) image of the frame whose row 0 is exposed at ``t_frame_s``."""
    H = bearings.shape[0]
    R_W_C, p_W_C = row_camera_poses(spline, np.asarray(T_B_C, float), t_frame_s, H, line_delay_s,
                                    exposure_s, n_sub)
    return _render(bearings, np.ascontiguousarray(R_W_C), np.ascontiguousarray(p_W_C),
                   room.lo_m, room.hi_m, room.texture, 1.0 / room.texel_m,
                   np.ascontiguousarray(room.face_offsets_px, dtype=np.float64))


def to_uint8(img: np.ndarray, noise_grey: float, rng: np.random.Generator) -> np.ndarray:
    if noise_grey > 0:
        img = img + rng.standard_normal(img.shape).astype(np.float32) * np.float32(noise_grey)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
