"""gtsam keys, exactly as ``conventions.md`` names them. Keys are never built from float times.

| char | what                                | value type                  |
|------|-------------------------------------|-----------------------------|
| r    | rotation control point k            | Rot3                        |
| p    | position control point k            | Point3                      |
| b    | IMU bias of window frame k          | imuBias.ConstantBias        |
| l    | inverse depth of landmark id j      | double                      |
| d    | line delay (index 0)                | double, seconds per row     |
| o    | camera-IMU time offset (index 0)    | double, seconds             |
| k    | IMU sensor matrices (index 0)       | Vector(18): E_g, E_a        |

(``k`` extends the conventions' table: the IMU intrinsics of ``factors.spline_imu_factor``.)
"""

from __future__ import annotations

import gtsam


def _check_index(index: int) -> int:
    if isinstance(index, float) or int(index) != index or index < 0:
        raise TypeError(f"a key index must be a non-negative integer, got {index!r}")
    return int(index)


def rot_key(k: int) -> int:
    """Key of rotation control point ``k`` (Rot3)."""
    return gtsam.symbol("r", _check_index(k))


def pos_key(k: int) -> int:
    """Key of position control point ``k`` (Point3)."""
    return gtsam.symbol("p", _check_index(k))


def bias_key(k: int) -> int:
    """Key of the IMU bias of window frame ``k`` (imuBias.ConstantBias)."""
    return gtsam.symbol("b", _check_index(k))


def inv_depth_key(j: int) -> int:
    """Key of the inverse depth of landmark ``j`` (double, 1/m)."""
    return gtsam.symbol("l", _check_index(j))


def line_delay_key() -> int:
    """Key of the line delay (double, seconds per row)."""
    return gtsam.symbol("d", 0)


def time_offset_key() -> int:
    """Key of the camera-IMU time offset ``t_imu = t_cam + offset`` (double, seconds)."""
    return gtsam.symbol("o", 0)


def imu_intrinsics_key() -> int:
    """Key of the IMU sensor matrices [E_g, E_a] (gtsam Vector of 18, row-major 3x3 each)."""
    return gtsam.symbol("k", 0)


def key_name(key: int) -> str:
    """Readable name such as ``r12`` for logs and errors."""
    sym = gtsam.Symbol(key)
    return f"{chr(sym.chr())}{sym.index()}"
