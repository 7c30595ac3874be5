"""The IMU trajectory T_W_B(t): a cumulative cubic B-spline split into SO(3) x R^3.

Indexing (``conventions.md``): control point k holds ``(R_k, p_k)``; a time t lies in segment
``i`` (``t_i <= t < t_{i+1}``) with fraction ``u = (t - t_i) / (t_{i+1} - t_i)``, and control
points ``i .. i+3`` determine the pose there (paper eq. 1-3). The pose at ``u = 0`` lies near
control point ``i + 1``. Indices are global (they name gtsam keys); after
:meth:`SplitSpline.drop_front` the spline holds control points ``first_index .. last_index``
and is valid on ``[t_first_index, t_{last_index - 2})``.

Knots: uniform, ``t_k = t_origin_s + k * dt_s`` (:class:`SplineLayout`, the paper's spline;
segment ``floor((t - t_origin_s) / dt_s)``), or at arbitrary increasing times
(:class:`~gtsam_rsvio.trajectory.knots.KnotLayout`, issue 19: each segment its own basis, the
window's adaptive knots). Both evaluate through one kernel with each sample's basis.

Times here are float64 seconds relative to the run's origin ``t0_ns`` (see ``timeutil``).
The maths and Jacobians are in :mod:`gtsam_rsvio.trajectory.kernels` and
:mod:`gtsam_rsvio.trajectory.knots`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError, RsvioError, SplineRangeError
from gtsam_rsvio.keys import pos_key, rot_key
from gtsam_rsvio.trajectory import kernels
from gtsam_rsvio.trajectory import kernels_nonuniform as kn
from gtsam_rsvio.trajectory.knots import KnotLayout, KnotTable

# (spline, new global index k) -> (R_W_B (3,3), p_W_B (3,)) for a new control point
Predictor = Callable[["SplitSpline", int], "tuple[np.ndarray, np.ndarray]"]


@dataclass(frozen=True)
class SplineLayout:
    """Knot layout of the uniform spline: knot k at ``t_origin_s + k * dt_s`` (seconds)."""

    dt_s: float
    t_origin_s: float = 0.0

    def __post_init__(self):
        if not (self.dt_s > 0 and math.isfinite(self.dt_s)):
            raise ConfigError(f"SplineLayout.dt_s must be positive and finite, got {self.dt_s!r}")
        if not math.isfinite(self.t_origin_s):
            raise ConfigError(f"SplineLayout.t_origin_s must be finite, got {self.t_origin_s!r}")

    def knot_time(self, k) -> np.ndarray | float:
        """Time of knot k (global index), s: ``t_origin_s + k dt_s``."""
        return self.t_origin_s + np.asarray(k) * self.dt_s

    def segment(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Global segment index i (int64) and fraction u for each time (no range check)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        s = (t - self.t_origin_s) / self.dt_s
        i = np.floor(s)
        if not np.isfinite(i).all():
            raise SplineRangeError(f"non-finite time in {t!r}")
        return i.astype(np.int64), s - i

    def first_cp(self, t_s) -> np.ndarray:
        """Global index of the first of the four control points supporting each time."""
        i, _ = self.segment(t_s)
        if (i < 0).any():
            raise SplineRangeError(
                f"time {float(np.atleast_1d(t_s)[np.argmax(i < 0)])!r} s is before the first knot "
                f"{self.t_origin_s!r} s (negative control-point index)"
            )
        return i

    def basis(self, i) -> tuple[np.ndarray, np.ndarray]:
        """Cumulative basis Mc (N,4,4) and duration dt (N,) of segments i, as
        :meth:`KnotLayout.basis`: the uniform ``kernels.MC`` and ``dt_s`` everywhere."""
        n = np.atleast_1d(i).shape[0]
        return np.repeat(kernels.MC[None], n, axis=0), np.full(n, self.dt_s)  # writable: one kernel type

    def basis_at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(i, u, Mc (N,4,4), dt (N,)) per time, as :meth:`KnotLayout.basis_at`."""
        i, u = self.segment(t_s)
        return (i, u, *self.basis(i))

    def table(self, first_cp: int, last_cp: int) -> KnotTable:
        """The knots of control points ``first_cp .. last_cp`` for the compiled kernels
        (:meth:`KnotLayout.table`)."""
        return _uniform_table(self.dt_s, self.t_origin_s, int(first_cp), int(last_cp))

    def spacing_s(self, k: int) -> float:
        """``t_k - t_{k-1}``, s: ``dt_s``."""
        return self.dt_s


@functools.lru_cache(maxsize=64)
def _uniform_table(dt_s: float, t_origin_s: float, first_cp: int, last_cp: int) -> KnotTable:
    return KnotLayout.uniform(dt_s, t_origin_s, first_cp - 2, last_cp).table(first_cp, last_cp)


@dataclass(frozen=True)
class SplineEval:
    """The spline at N times. Arrays have a leading axis N (a single time gives N = 1).

    ``start_index[n]`` is the global index of the first of the four control points that support
    time n. Jacobians (right perturbation ``R_k <- R_k Exp(delta_k)``) are with respect to those
    four rotation control points, in order: ``d_R_d_rot[n, k]`` is the 3x3 derivative of the
    right tangent of R_W_B(t_n) w.r.t. delta of control point ``start_index[n] + k``; the same
    for ``d_omega_d_rot`` and ``d_alpha_d_rot``. Position quantities are linear in the position
    control points: d p_W_B / d p_k = ``w_pos[n, k]`` I (likewise ``w_vel``, ``w_acc``).

    Time derivatives: d/dt of R_W_B (right tangent) is ``omega_B``; of ``p_W_B`` is ``v_W_B``;
    of ``v_W_B`` is ``acc_W``; of ``acc_W`` is ``jerk_W``; of ``omega_B`` is ``alpha_B``; of
    ``alpha_B`` is ``alpha_dot_B``.
    """

    start_index: np.ndarray
    R_W_B: np.ndarray
    p_W_B: np.ndarray
    v_W_B: np.ndarray
    acc_W: np.ndarray
    jerk_W: np.ndarray
    omega_B: np.ndarray
    alpha_B: np.ndarray
    alpha_dot_B: np.ndarray
    w_pos: np.ndarray
    w_vel: np.ndarray
    w_acc: np.ndarray
    d_R_d_rot: np.ndarray
    d_omega_d_rot: np.ndarray
    d_alpha_d_rot: np.ndarray

    @classmethod
    def from_kernel(cls, start_index: np.ndarray, out: tuple) -> "SplineEval":
        return cls(start_index, *out)


def copy_last_predictor(spline: "SplitSpline", k: int) -> tuple[np.ndarray, np.ndarray]:
    """Fallback predictor: the new control point copies the last one."""
    return spline.R_cp[-1].copy(), spline.p_cp[-1].copy()


#: (spline, new global knot index k) -> time of knot k (s, after knot k - 1): where
#: :meth:`SplitSpline.extend_to` puts the next knot of a spline on a :class:`KnotLayout`
KnotRule = Callable[["SplitSpline", int], float]


def repeat_last_spacing(spline: "SplitSpline", k: int) -> float:
    """Fallback knot rule: the next knot at the last spacing."""
    return float(spline.knot_time(k - 1)) + spline.layout.spacing_s(k - 1)


class SplitSpline:
    """Split SO(3) x R^3 cumulative cubic B-spline with global control-point indices, on uniform
    knots (:class:`SplineLayout`, the constructor) or arbitrary ones (:class:`KnotLayout`,
    :meth:`on_knots`); both are evaluated by ``kernels_nonuniform`` with each segment's basis."""

    def __init__(
        self,
        dt_s: float,
        t_origin_s: float,
        R_cp: np.ndarray,
        p_cp: np.ndarray,
        first_index: int = 0,
    ):
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise RsvioError(f"knot spacing dt_s must be positive and finite, got {dt_s}")
        self._init(SplineLayout(float(dt_s), float(t_origin_s)), R_cp, p_cp, first_index)

    @classmethod
    def on_knots(cls, layout: KnotLayout, R_cp: np.ndarray, p_cp: np.ndarray, first_index: int = 0) -> "SplitSpline":
        """Control points ``first_index ..`` on ``layout``'s knots, which must hold knots
        ``first_index - 2 .. last_index`` (module docstring of ``knots``). The spline appends
        to ``layout`` when it extends (:meth:`extend_to`): give each spline its own layout."""
        spline = cls.__new__(cls)
        spline._init(layout, R_cp, p_cp, first_index)
        layout.table(spline.first_index, spline.last_index)  # raises if the knots are missing
        return spline

    def _init(self, layout, R_cp, p_cp, first_index) -> None:
        R_cp = np.ascontiguousarray(R_cp, dtype=np.float64).reshape(-1, 3, 3)
        p_cp = np.ascontiguousarray(p_cp, dtype=np.float64).reshape(-1, 3)
        if R_cp.shape[0] != p_cp.shape[0]:
            raise RsvioError(f"{R_cp.shape[0]} rotation but {p_cp.shape[0]} position control points")
        if R_cp.shape[0] < 4:
            raise RsvioError(f"a cubic spline needs at least 4 control points, got {R_cp.shape[0]}")
        if not (np.isfinite(R_cp).all() and np.isfinite(p_cp).all()):
            raise RsvioError("control points contain NaN or inf")
        self.first_index = int(first_index)
        self._layout = layout
        self._R = R_cp
        self._p = p_cp
        self._deltas = None  # cached (D, Q) of consecutive rotation pairs

    # ---- layout -------------------------------------------------------------------------
    @property
    def layout(self) -> "SplineLayout | KnotLayout":
        """The knot layout (shared with the factors)."""
        return self._layout

    @property
    def uniform(self) -> bool:
        return isinstance(self._layout, SplineLayout)

    @property
    def dt_s(self) -> float:
        """The knot spacing of a uniform spline, s (RsvioError on non-uniform knots)."""
        if not self.uniform:
            raise RsvioError("a spline on non-uniform knots has no single knot spacing")
        return self._layout.dt_s

    @property
    def t_origin_s(self) -> float:
        """Time of knot 0 of a uniform spline, s (RsvioError on non-uniform knots)."""
        if not self.uniform:
            raise RsvioError("a spline on non-uniform knots has no knot origin")
        return self._layout.t_origin_s

    @property
    def n(self) -> int:
        """Number of control points held."""
        return self._R.shape[0]

    @property
    def last_index(self) -> int:
        return self.first_index + self.n - 1

    @property
    def R_cp(self) -> np.ndarray:
        """Rotation control points (n,3,3), read-only view; use :meth:`set_control_points`."""
        v = self._R.view()
        v.flags.writeable = False
        return v

    @property
    def p_cp(self) -> np.ndarray:
        """Position control points (n,3), read-only view; use :meth:`set_control_points`."""
        v = self._p.view()
        v.flags.writeable = False
        return v

    def knot_time(self, k) -> np.ndarray | float:
        """Time of knot k (global index), s."""
        return self._layout.knot_time(k)

    def knot_times(self) -> np.ndarray:
        """Times of the knots the held control points use (``first_index - 2 .. last_index``), s."""
        return np.asarray(self._layout.knot_time(np.arange(self.first_index - 2, self.last_index + 1)),
                          dtype=np.float64)

    @property
    def t_min(self) -> float:
        """Start of the valid interval (inclusive)."""
        return float(self._layout.knot_time(self.first_index))

    @property
    def t_max(self) -> float:
        """End of the valid interval (exclusive)."""
        return float(self._layout.knot_time(self.first_index + self.n - 3))

    def segment(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Global segment index i (int64) and fraction u in [0, 1) for each time.

        Raises :class:`SplineRangeError` naming the first offending time and the interval.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        bad = ~((t >= self.t_min) & (t < self.t_max))
        if bad.any():
            tb = t[np.argmax(bad)]
            raise SplineRangeError(
                f"time {tb!r} s is outside the spline's valid interval "
                f"[{self.t_min!r}, {self.t_max!r}) s"
            )
        i, u = self._layout.segment(t)
        # the valid interval is [t_min, t_max) in time; a uniform layout's floor((t - t0) / dt)
        # can put a time an ulp inside it one segment outside: that time belongs to the end segment
        lo, hi = self.first_index, self.first_index + self.n - 4
        off = (i < lo) | (i > hi)
        if off.any():
            i = np.clip(i, lo, hi)
            t_i = np.asarray(self._layout.knot_time(i), dtype=np.float64)
            u = np.where(off, (t - t_i) / (np.asarray(self._layout.knot_time(i + 1), dtype=np.float64) - t_i), u)
        return i, u

    def support(self, t_s) -> np.ndarray:
        """Global index of the first of the four control points supporting each time."""
        return self.segment(t_s)[0]

    def indices_touched(self, t_a_s: float, t_b_s: float) -> range:
        """Global indices of all control points that some time in [t_a, t_b] depends on."""
        if t_b_s < t_a_s:
            raise RsvioError(f"interval end {t_b_s} s is before its start {t_a_s} s")
        i_a = int(self.segment(t_a_s)[0][0])
        i_b = int(self.segment(t_b_s)[0][0])
        return range(i_a, i_b + 4)

    def segment_time_range(self, i: int) -> tuple[float, float]:
        """[start, end) of segment i."""
        return float(self.knot_time(i)), float(self.knot_time(i + 1))

    # ---- evaluation -----------------------------------------------------------------------
    def _pair_deltas(self):
        if self._deltas is None:
            self._deltas = kernels.pair_deltas(self._R)
        return self._deltas

    def evaluate(self, t_s, jacobians: bool = False, alpha: bool = False) -> SplineEval:
        """Pose, velocities, accelerations (and Jacobians if asked) at one or many times."""
        i, u = self.segment(t_s)
        Mc, dt = self._layout.basis(i)
        D, Q = self._pair_deltas()
        out = kn.evaluate(self._R, self._p, D, Q, i - self.first_index, u, Mc, dt, jacobians, alpha)
        return SplineEval.from_kernel(i, out)

    def pose(self, t_s: float) -> gtsam.Pose3:
        """T_W_B at one time as a gtsam.Pose3."""
        ev = self.evaluate(t_s)
        return gtsam.Pose3(gtsam.Rot3(ev.R_W_B[0]), ev.p_W_B[0])

    # ---- control-point bookkeeping ------------------------------------------------------------
    def local(self, k: int) -> int:
        """Array position of global control point k (raises if not held)."""
        j = int(k) - self.first_index
        if not 0 <= j < self.n:
            raise RsvioError(
                f"control point {k} is not held (held: {self.first_index}..{self.last_index})"
            )
        return j

    def set_control_points(self, first: int, R_cp: np.ndarray, p_cp: np.ndarray) -> None:
        """Overwrite control points ``first .. first + len - 1`` (global indices)."""
        R_cp = np.asarray(R_cp, dtype=np.float64).reshape(-1, 3, 3)
        p_cp = np.asarray(p_cp, dtype=np.float64).reshape(-1, 3)
        j0 = self.local(first)
        self.local(first + R_cp.shape[0] - 1)
        self._R[j0 : j0 + R_cp.shape[0]] = R_cp
        self._p[j0 : j0 + p_cp.shape[0]] = p_cp
        self._deltas = None

    def extend_to(self, t_end_s: float, predictor: Predictor | None = None,
                  knot_rule: KnotRule | None = None) -> list[int]:
        """Append control points until ``t_end_s`` is inside the valid interval.

        Each new point comes from ``predictor(spline, k)`` (default: copy the last point). The
        predictor sees the spline as extended so far. On a :class:`KnotLayout` control point k
        needs knot k, placed by ``knot_rule(spline, k)`` (default :func:`repeat_last_spacing`)
        unless the layout holds it already. Returns the new global indices.
        """
        predictor = predictor or copy_last_predictor
        knot_rule = knot_rule or repeat_last_spacing
        if not math.isfinite(t_end_s):
            raise SplineRangeError(f"cannot extend the spline to time {t_end_s!r}")
        added: list[int] = []
        while t_end_s >= self.t_max:
            k = self.last_index + 1
            if not self.uniform and self._layout.last_knot < k:
                self._layout.append(knot_rule(self, k))
            R_new, p_new = predictor(self, k)
            R_new = np.asarray(R_new, dtype=np.float64).reshape(1, 3, 3)
            p_new = np.asarray(p_new, dtype=np.float64).reshape(1, 3)
            self._R = np.concatenate([self._R, R_new])
            self._p = np.concatenate([self._p, p_new])
            self._deltas = None
            added.append(k)
        return added

    def drop_front(self, new_first_index: int) -> None:
        """Forget control points before ``new_first_index`` (global); at least 4 remain."""
        j = int(new_first_index) - self.first_index
        if j <= 0:
            return
        if self.n - j < 4:
            raise RsvioError(
                f"dropping control points before {new_first_index} would leave {self.n - j} (< 4)"
            )
        self._R = np.ascontiguousarray(self._R[j:])
        self._p = np.ascontiguousarray(self._p[j:])
        self.first_index += j
        self._deltas = None
        if not self.uniform:      # its own knots (on_knots): those before first_index - 2 are unused
            self._layout.drop_before(self.first_index - 2)

    def on_knot_layout(self) -> "SplitSpline":
        """The same spline on a :class:`KnotLayout` of its own knots (``first_index - 2 ..
        last_index``, copied), to be extended by a knot rule."""
        return SplitSpline.on_knots(KnotLayout(self.knot_times(), self.first_index - 2), self._R.copy(),
                                    self._p.copy(), self.first_index)

    def copy(self) -> "SplitSpline":
        """A copy with its own control points (and its own knots: an extension of either spline
        never moves the other's)."""
        if self.uniform:
            return SplitSpline(self.dt_s, self.t_origin_s, self._R.copy(), self._p.copy(), self.first_index)
        lay = self._layout
        return SplitSpline.on_knots(KnotLayout(lay.knots_s, lay.first_knot), self._R.copy(), self._p.copy(),
                                    self.first_index)

    # ---- gtsam Values ---------------------------------------------------------------------
    def insert_into(self, values: gtsam.Values, indices=None) -> None:
        """Insert control points (default: all held) under keys r<k>, p<k>."""
        for k in self._indices(indices):
            j = self.local(k)
            values.insert(rot_key(k), gtsam.Rot3(self._R[j]))
            values.insert(pos_key(k), gtsam.Point3(self._p[j]))

    def update_into(self, values: gtsam.Values, indices=None) -> None:
        """Overwrite existing control-point entries in ``values``."""
        for k in self._indices(indices):
            j = self.local(k)
            values.update(rot_key(k), gtsam.Rot3(self._R[j]))
            values.update(pos_key(k), gtsam.Point3(self._p[j]))

    def read_from(self, values: gtsam.Values, indices=None) -> None:
        """Read control points (default: all held) from ``values``; missing keys raise."""
        for k in self._indices(indices):
            j = self.local(k)
            rk, pk = rot_key(k), pos_key(k)
            if not (values.exists(rk) and values.exists(pk)):
                raise RsvioError(f"values hold no control point {k}")
            self._R[j] = values.atRot3(rk).matrix()
            self._p[j] = values.atPoint3(pk)
        self._deltas = None

    @classmethod
    def from_values(
        cls, values: gtsam.Values, dt_s: float, t_origin_s: float, first: int, last: int
    ) -> "SplitSpline":
        """Build a spline from control points ``first .. last`` stored in ``values``."""
        n = last - first + 1
        spline = cls(dt_s, t_origin_s, np.tile(np.eye(3), (max(n, 4), 1, 1)), np.zeros((max(n, 4), 3)), first)
        if n < 4:
            raise RsvioError(f"a cubic spline needs at least 4 control points, got {n}")
        spline.read_from(values)
        return spline

    def _indices(self, indices):
        return range(self.first_index, self.last_index + 1) if indices is None else indices
