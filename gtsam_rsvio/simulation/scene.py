"""The scene: a closed box room with textured walls, floor and ceiling, and ray casting into it.

Room ``[lo, hi]`` (world frame, metres). A ray ``o + s d`` from inside leaves the box at
``s* = min_axis s_axis``, ``s_axis = ((d > 0 ? hi : lo) - o) / d``; the face hit is the axis
(and sign) of that minimum. Each of the six faces carries the same square texture tile
(``texture_px`` texels of ``texel_m``, uint8, a power of two, wrapping), shifted by a per-face offset so faces differ.
Texture coordinates on a face: x faces use (y, z), y faces (x, z), z faces (x, y), as
``(col, row) = (a / texel + off_col, b / texel + off_row)``, sampled bilinearly.

Because the room is convex and the landmarks of feature mode lie inside it, nothing occludes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.simulation.profiles import ROOM_MAX_M, ROOM_MIN_M


@dataclass(frozen=True)
class Room:
    lo_m: np.ndarray
    hi_m: np.ndarray
    texture: np.ndarray        # (S, S) uint8 grey, S a power of two (the tile wraps)
    texel_m: float
    face_offsets_px: np.ndarray  # (6, 2) (col, row) offsets for faces -x, +x, -y, +y, -z, +z


def make_texture(size_px: int, seed: int) -> np.ndarray:
    """A grey texture with structure at all scales from 2 texels to ~1 m and many corners.

    Sum of Gaussian-blurred white noise at sigma 1.5, 4, 12, 40 texels (equal RMS weights), plus
    400 random axis-aligned rectangles (5 - 60 cm sides, random grey) blurred by 0.8 texels so
    edges are band-limited (no aliasing beyond that of a bilinear lookup); stretched to 10-245.
    """
    import cv2

    rng = np.random.default_rng(seed)
    tex = np.zeros((size_px, size_px), np.float32)
    for sigma in (1.5, 4.0, 12.0, 40.0):
        layer = cv2.GaussianBlur(rng.standard_normal((size_px, size_px)).astype(np.float32), (0, 0), sigma)
        tex += layer / (layer.std() + 1e-12)
    tex = tex / tex.std() * 30.0
    for _ in range(400):
        w, h = rng.integers(10, 120, size=2)
        c, r = rng.integers(0, size_px, size=2)
        cols = (c + np.arange(w)) % size_px
        rows = (r + np.arange(h)) % size_px
        tex[np.ix_(rows, cols)] = rng.uniform(-90.0, 90.0)
    tex = cv2.GaussianBlur(tex, (0, 0), 0.8)
    lo, hi = np.percentile(tex, [0.5, 99.5])
    return np.clip(np.rint(10.0 + (tex - lo) / (hi - lo) * 235.0), 0.0, 255.0).astype(np.uint8)


def make_room(seed: int = 0, texel_m: float = 0.005, texture_px: int = 2048, texture=None) -> Room:
    """The default room of the profiles, textured (``texture`` overrides the generated one)."""
    rng = np.random.default_rng(seed + 7919)
    if texture_px & (texture_px - 1):
        raise ConfigError(f"images.texture_px must be a power of two, got {texture_px}")
    tex = make_texture(texture_px, seed) if texture is None else np.ascontiguousarray(texture)
    if tex.ndim != 2 or tex.shape[0] != tex.shape[1] or tex.shape[0] & (tex.shape[0] - 1):
        raise ConfigError(f"a room texture must be square with a power-of-two side, got {tex.shape}")
    offsets = rng.uniform(0, tex.shape[0], size=(6, 2)) if texture is None else np.zeros((6, 2))
    return Room(ROOM_MIN_M.copy(), ROOM_MAX_M.copy(), tex, float(texel_m), offsets)


def ray_box_distance(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance along unit-or-not rays (N,3) from inside points o (N,3) or (3,) to the box wall."""
    d = np.where(np.abs(d) < 1e-15, 1e-15, d)
    s = np.where(d > 0, (hi - o) / d, (lo - o) / d)
    return s.min(axis=1)


@njit(cache=True, forceinline=True, fastmath=True)
def _bilinear(tex, col, row):
    """Bilinear lookup with wrap-around; the tile size is a power of two (mask instead of modulo)."""
    mask = tex.shape[0] - 1
    c0 = np.floor(col)
    r0 = np.floor(row)
    fc = col - c0
    fr = row - r0
    ci = int(c0) & mask
    ri = int(r0) & mask
    ci1 = (ci + 1) & mask
    ri1 = (ri + 1) & mask
    return ((1.0 - fr) * ((1.0 - fc) * tex[ri, ci] + fc * tex[ri, ci1])
            + fr * ((1.0 - fc) * tex[ri1, ci] + fc * tex[ri1, ci1]))


@njit(cache=True, forceinline=True, fastmath=True)
def shade_ray(ox, oy, oz, dx, dy, dz, lo, hi, tex, inv_texel, offsets):
    """Grey value of the wall the ray ``o + s d`` (from inside the room) hits (module docstring)."""
    sx = ((hi[0] if dx > 0 else lo[0]) - ox) / dx if dx != 0.0 else 1e300
    sy = ((hi[1] if dy > 0 else lo[1]) - oy) / dy if dy != 0.0 else 1e300
    sz = ((hi[2] if dz > 0 else lo[2]) - oz) / dz if dz != 0.0 else 1e300
    if sx <= sy and sx <= sz:
        face = 1 if dx > 0 else 0
        ca, cb = oy + sx * dy, oz + sx * dz
    elif sy <= sz:
        face = 3 if dy > 0 else 2
        ca, cb = ox + sy * dx, oz + sy * dz
    else:
        face = 5 if dz > 0 else 4
        ca, cb = ox + sz * dx, oy + sz * dy
    return _bilinear(tex, ca * inv_texel + offsets[face, 0], cb * inv_texel + offsets[face, 1])
