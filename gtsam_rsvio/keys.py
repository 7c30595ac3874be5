"""gtsam keys, exactly as ``conventions.md`` names them, and :class:`KeyScheme` for graphs that
hold more than one spline or keys of their own. Keys are never built from float times.

| char | what                                | value type                                  |
|------|-------------------------------------|---------------------------------------------|
| r    | rotation control point k            | Rot3                                        |
| p    | position control point k            | Point3                                      |
| b    | IMU bias of window frame k          | imuBias.ConstantBias                        |
| l    | inverse depth of landmark id j      | double, 1/m                                 |
| d    | line delay (index 0)                | double, ``line_delay_unit_s`` s/row per unit |
| o    | camera-IMU time offset (index 0)    | double, ``time_offset_unit_s`` s per unit    |
| k    | IMU sensor matrices (index 0)       | Vector(18): E_g, E_a                        |

(``k`` extends the conventions' table: the IMU intrinsics of ``factors.spline_imu_factor``.)

Key scheme. Every factor builder of :mod:`gtsam_rsvio.factors` takes ``keys=`` (a
:class:`KeyScheme`, default :data:`DEFAULT_KEYS`, the table above) and names the control points,
and the line delay / time offset it defaults to, through it. Two splines in one graph use two
schemes with different characters (``KeyScheme(rot="R", pos="P", bias="B", inv_depth="L")``,
sharing the camera's ``d0`` if they share a camera); a user's own ``r``/``p`` keys stay clear of a
scheme that uses other characters. A scheme is plain data; any object with the same methods
(``rot_key``, ``pos_key``, ..., ``line_delay_unit_s``) works in its place, e.g. a subclass that
maps indices into a block of ``gtsam.Symbol`` indices.

Units of the scalar time keys (issue 15). A line delay in s/row puts ~1e12 on its Hessian
diagonal (rows ~500, residuals whitened by ~1e-3), so trust regions and iSAM2's relinearization
thresholds never see it move. A key may instead hold the line delay in units of
``line_delay_unit_s`` (:data:`LINE_DELAY_KEY_UNIT_S` = 1e-6: microseconds per row) and the time
offset in units of ``time_offset_unit_s`` (:data:`TIME_OFFSET_KEY_UNIT_S` = 1e-3: milliseconds);
the factors convert inside (``td_s = x * line_delay_unit_s``, Jacobian column times the unit), so
those Hessian entries are O(1). Every public function that takes or returns a time takes or
returns it in seconds (``_s``) and converts at this boundary: :meth:`KeyScheme.line_delay_value`
(s/row -> key value), :meth:`KeyScheme.line_delay_s` (key value -> s/row) and the same for the
time offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam

from gtsam_rsvio.errors import ConfigError

LINE_DELAY_KEY_UNIT_S = 1e-6   # s/row per unit of a scaled line-delay key: it holds us/row
TIME_OFFSET_KEY_UNIT_S = 1e-3  # s per unit of a scaled time-offset key: it holds ms


def _check_index(index: int) -> int:
    if isinstance(index, float) or int(index) != index or index < 0:
        raise TypeError(f"a key index must be a non-negative integer, got {index!r}")
    return int(index)


@dataclass(frozen=True)
class KeyScheme:
    """Which gtsam key holds each variable of one spline problem, and the unit of the scalar
    time keys (module docstring). Characters must be single, distinct characters."""

    rot: str = "r"
    pos: str = "p"
    bias: str = "b"
    inv_depth: str = "l"
    line_delay: str = "d"
    time_offset: str = "o"
    imu_intrinsics: str = "k"
    scalar_index: int = 0                       # index of the d / o / k keys
    line_delay_unit_s: float = LINE_DELAY_KEY_UNIT_S
    time_offset_unit_s: float = TIME_OFFSET_KEY_UNIT_S

    def __post_init__(self):
        chars = (self.rot, self.pos, self.bias, self.inv_depth, self.line_delay, self.time_offset,
                 self.imu_intrinsics)
        for c in chars:
            if not (isinstance(c, str) and len(c) == 1):
                raise ConfigError(f"KeyScheme characters must be single characters, got {c!r}")
        if len(set(chars)) != len(chars):
            raise ConfigError(f"KeyScheme characters must be distinct, got {chars}")
        _check_index(self.scalar_index)
        for name in ("line_delay_unit_s", "time_offset_unit_s"):
            u = getattr(self, name)
            if not (isinstance(u, (int, float)) and u > 0 and u < float("inf")):
                raise ConfigError(f"KeyScheme.{name} must be positive and finite, got {u!r}")

    # ---- keys -------------------------------------------------------------------------------
    def rot_key(self, k: int) -> int:
        """Key of rotation control point ``k`` (Rot3)."""
        return gtsam.symbol(self.rot, _check_index(k))

    def pos_key(self, k: int) -> int:
        """Key of position control point ``k`` (Point3)."""
        return gtsam.symbol(self.pos, _check_index(k))

    def bias_key(self, k: int) -> int:
        """Key of the IMU bias of frame ``k`` (imuBias.ConstantBias)."""
        return gtsam.symbol(self.bias, _check_index(k))

    def inv_depth_key(self, j: int) -> int:
        """Key of the inverse depth of landmark ``j`` (double, 1/m)."""
        return gtsam.symbol(self.inv_depth, _check_index(j))

    def line_delay_key(self) -> int:
        """Key of the line delay (double, in units of ``line_delay_unit_s`` s/row)."""
        return gtsam.symbol(self.line_delay, self.scalar_index)

    def time_offset_key(self) -> int:
        """Key of the camera-IMU time offset ``t_imu = t_cam + offset`` (double, in units of
        ``time_offset_unit_s`` s)."""
        return gtsam.symbol(self.time_offset, self.scalar_index)

    def imu_intrinsics_key(self) -> int:
        """Key of the IMU sensor matrices [E_g, E_a] (gtsam Vector of 18)."""
        return gtsam.symbol(self.imu_intrinsics, self.scalar_index)

    def owns(self, key: int) -> bool:
        """Whether ``key`` is one of this scheme's keys (by its character)."""
        c = chr(gtsam.Symbol(int(key)).chr())
        return c in (self.rot, self.pos, self.bias, self.inv_depth) or (
            c in (self.line_delay, self.time_offset, self.imu_intrinsics)
            and gtsam.Symbol(int(key)).index() == self.scalar_index)

    # ---- units (seconds at the boundary) ------------------------------------------------------
    def line_delay_value(self, line_delay_s: float) -> float:
        """The value the line-delay key holds for ``line_delay_s`` s/row."""
        return float(line_delay_s) / self.line_delay_unit_s

    def line_delay_s(self, value_or_values) -> float:
        """s/row from the key's value, or from ``gtsam.Values`` holding the key."""
        x = value_or_values
        if isinstance(x, gtsam.Values):
            x = x.atDouble(self.line_delay_key())
        return float(x) * self.line_delay_unit_s

    def time_offset_value(self, time_offset_s: float) -> float:
        """The value the time-offset key holds for ``time_offset_s`` s."""
        return float(time_offset_s) / self.time_offset_unit_s

    def time_offset_s(self, value_or_values) -> float:
        """s from the key's value, or from ``gtsam.Values`` holding the key."""
        x = value_or_values
        if isinstance(x, gtsam.Values):
            x = x.atDouble(self.time_offset_key())
        return float(x) * self.time_offset_unit_s


# The keys the estimator uses: r/p/b/l/d/o/k, the line delay in us/row, the time offset in ms.
DEFAULT_KEYS = KeyScheme()


def rot_key(k: int) -> int:
    """Key of rotation control point ``k`` (Rot3), default scheme."""
    return DEFAULT_KEYS.rot_key(k)


def pos_key(k: int) -> int:
    """Key of position control point ``k`` (Point3), default scheme."""
    return DEFAULT_KEYS.pos_key(k)


def bias_key(k: int) -> int:
    """Key of the IMU bias of window frame ``k`` (imuBias.ConstantBias), default scheme."""
    return DEFAULT_KEYS.bias_key(k)


def inv_depth_key(j: int) -> int:
    """Key of the inverse depth of landmark ``j`` (double, 1/m), default scheme."""
    return DEFAULT_KEYS.inv_depth_key(j)


def line_delay_key() -> int:
    """Key of the line delay (double, ``DEFAULT_KEYS.line_delay_unit_s`` s/row per unit)."""
    return DEFAULT_KEYS.line_delay_key()


def time_offset_key() -> int:
    """Key of the camera-IMU time offset ``t_imu = t_cam + offset`` (double,
    ``DEFAULT_KEYS.time_offset_unit_s`` s per unit)."""
    return DEFAULT_KEYS.time_offset_key()


def imu_intrinsics_key() -> int:
    """Key of the IMU sensor matrices [E_g, E_a] (gtsam Vector of 18, row-major 3x3 each)."""
    return DEFAULT_KEYS.imu_intrinsics_key()


def resolve(keys: "KeyScheme | None") -> "KeyScheme":
    """``keys`` or :data:`DEFAULT_KEYS` (read at call time, so the default can be changed)."""
    return DEFAULT_KEYS if keys is None else keys


def key_name(key: int) -> str:
    """Readable name such as ``r12`` for logs and errors."""
    sym = gtsam.Symbol(key)
    return f"{chr(sym.chr())}{sym.index()}"
