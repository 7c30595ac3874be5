"""Image mode: rolling-shutter rendering of the textured room, row by row.

Row v of a frame stamped ``t_f`` (IMU clock, after the time offset) is exposed at
``t_v = t_f + v * line_delay_true``; with exposure ``E > 0`` it integrates
``K = blur_samples`` poses at ``t_v + E ((k + 1/2) / K - 1/2)``, k = 0..K-1 (centred on t_v).
For pixel (u, v) the ray in the camera frame is the TRUE camera's undistorted bearing
``b = (x, y, 1)``, ``(x, y) = undistort(u, v)`` (fixed per camera, computed once); in the world
it is ``d = R_W_C(t) b`` from ``o = p_W_C(t)`` with ``T_W_C = T_W_B T_B_C``. The grey value is
the bilinear texture sample at the wall the ray hits (:mod:`~gtsam_rsvio.simulation.scene`),
averaged over the K sub-samples; Gaussian image noise is added and the result rounded to uint8
(counter-based noise, see :func:`_render_u8`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from gtsam_rsvio.camera.models import CameraModel
from gtsam_rsvio.simulation.scene import Room, shade_ray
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


@njit(cache=True, forceinline=True, fastmath=True)
def _pixel(bearings, R_W_C, p_W_C, v, u, lo, hi, tex, inv_texel, offsets):
    """Mean grey value over the K sub-sample poses of row v for pixel (u, v)."""
    bx, by, bz = bearings[v, u, 0], bearings[v, u, 1], bearings[v, u, 2]
    K = R_W_C.shape[1]
    acc = 0.0
    for k in range(K):
        R = R_W_C[v, k]
        dx = R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz
        dy = R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz
        dz = R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz
        acc += shade_ray(p_W_C[v, k, 0], p_W_C[v, k, 1], p_W_C[v, k, 2], dx, dy, dz,
                         lo, hi, tex, inv_texel, offsets)
    return acc / K


@njit(parallel=True, cache=True, fastmath=True)
def _render(bearings, R_W_C, p_W_C, lo, hi, tex, inv_texel, offsets):
    """bearings (H,W,3); R_W_C (H,K,3,3), p_W_C (H,K,3) per row and sub-sample -> (H,W) float32."""
    H, W = bearings.shape[0], bearings.shape[1]
    out = np.empty((H, W), np.float32)
    for v in prange(H):
        for u in range(W):
            out[v, u] = _pixel(bearings, R_W_C, p_W_C, v, u, lo, hi, tex, inv_texel, offsets)
    return out


@njit(cache=True, forceinline=True)
def _splitmix64(x):
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@njit(parallel=True, cache=True, fastmath=True)
def _render_u8(bearings, R_W_C, p_W_C, lo, hi, tex, inv_texel, offsets, noise_grey, key):
    """As :func:`_render`, plus Gaussian noise and rounding to uint8. The noise of pixel (u, v) is
    Box-Muller on the two 32-bit halves of ``splitmix64(key ^ (v W + u))``: a counter-based
    generator, so the image does not depend on how rows are split between threads."""
    H, W = bearings.shape[0], bearings.shape[1]
    out = np.empty((H, W), np.uint8)
    two_pi = 2.0 * np.pi
    for v in prange(H):
        for u in range(W):
            g = _pixel(bearings, R_W_C, p_W_C, v, u, lo, hi, tex, inv_texel, offsets)
            if noise_grey > 0.0:
                h = _splitmix64(key ^ np.uint64(v * W + u))
                u1 = (float(h >> np.uint64(40)) + 0.5) * (1.0 / 16777216.0)
                u2 = float(h & np.uint64(0xFFFFFF)) * (1.0 / 16777216.0)
                g += noise_grey * np.sqrt(-2.0 * np.log(u1)) * np.cos(two_pi * u2)
            g = np.floor(g + 0.5)
            out[v, u] = 0 if g < 0.0 else (255 if g > 255.0 else np.uint8(g))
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
                 n_sub: int = 8, noise_grey: float | None = None, noise_key: int = 0) -> np.ndarray:
    """The frame whose row 0 is exposed at ``t_frame_s``: float32 (H, W) noise-free when
    ``noise_grey`` is None, else uint8 with Gaussian noise of that sigma (seeded by ``noise_key``)."""
    H = bearings.shape[0]
    R_W_C, p_W_C = row_camera_poses(spline, np.asarray(T_B_C, float), t_frame_s, H, line_delay_s,
                                    exposure_s, n_sub)
    args = (bearings, np.ascontiguousarray(R_W_C), np.ascontiguousarray(p_W_C), room.lo_m, room.hi_m,
            room.texture, 1.0 / room.texel_m, np.ascontiguousarray(room.face_offsets_px, dtype=np.float64))
    if noise_grey is None:
        return _render(*args)
    return _render_u8(*args, float(noise_grey), np.uint64(noise_key & 0xFFFFFFFFFFFFFFFF))


def noise_key(seed: int, frame: int) -> int:
    """The per-frame key of the image noise: a hash of (seed, frame)."""
    return int(np.random.default_rng([seed, 2, frame]).integers(0, 2 ** 63))
