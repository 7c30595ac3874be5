"""Knots at arbitrary times: the cumulative basis of a non-uniform cubic B-spline, and its layout.

Maths
-----
Uniform case (Ctrl-VIO, paper eq. 1-3; ``conventions.md``): on segment i, u in [0, 1),

    R(t) = R_i prod_{j=1..3} Exp(lambda_j(u) d_j),      d_j = Log(R_{i+j-1}^T R_{i+j})
    p(t) = p_i + sum_{j=1..3} lambda_j(u) (p_{i+j} - p_{i+j-1})
    lambda(u) = Mc [1, u, u^2, u^3]^T,   6 Mc = [[6,0,0,0],[5,3,-3,1],[1,3,3,-2],[0,0,0,1]].

These formulas hold for any B-spline basis: only lambda changes when the knots are not evenly
spaced. The non-uniform basis is the de Boor-Cox recursion (de Boor 1972; Cox 1972). For
non-decreasing knots t_m, the order-r basis function N_{m,r} (degree r-1, support
[t_m, t_{m+r})) is

    N_{m,1}(t) = 1 on [t_m, t_{m+1}), else 0
    N_{m,r}(t) = (t - t_m) / (t_{m+r-1} - t_m) N_{m,r-1}(t)
                 + (t_{m+r} - t) / (t_{m+r} - t_{m+1}) N_{m+1,r-1}(t)        (0/0 := 0).

On segment i, t = t_i + u Dt_i with Dt_i = t_{i+1} - t_i, each factor above is linear in u,
``a + b u`` with a = (t_i - t_m) / (t_{m+r-1} - t_m), b = Dt_i / (t_{m+r-1} - t_m) (and
likewise for the second), so the recursion runs on polynomial coefficients in u. This is
Qin's recursive matrix representation (K. Qin, "General matrix representations for B-splines",
The Visual Computer 16, 2000: the order-k blending matrix M^k(i) built from M^{k-1}(i) with
these a and b), the form this module computes. For the cubic (r = 4) only N_{i-3..i, 4} are non-zero on the
segment and they depend only on the six knots t_{i-2} .. t_{i+3}. The blending matrix M_i
(4x4, row k = the coefficients of B_k(u) = N_{i-3+k,4}(t_i + u Dt_i) in [1, u, u^2, u^3]) has
first and last rows in closed form

    B_0(u) = Dt_i^2 (1 - u)^3 / ((t_{i+1} - t_{i-2}) (t_{i+1} - t_{i-1}))
    B_3(u) = Dt_i^2 u^3       / ((t_{i+3} - t_i)     (t_{i+2} - t_i)),

and with Dt the same everywhere these are (1 - u)^3 / 6 and u^3 / 6, the uniform spline's.
The cumulative form is the suffix sum of its rows,

    Mc_i[j] = sum_{k = j..3} M_i[k],   lambda_j(u) = Mc_i[j] [1, u, u^2, u^3]^T,

so lambda_0 = sum_k B_k = 1 (partition of unity) and B_k = lambda_k - lambda_{k+1}. The time
derivatives divide by Dt_i, the segment's own duration: d lambda / dt = (d lambda / du) / Dt_i.
On uniform knots Mc_i = Mc exactly (up to rounding).

Continuity: with strictly increasing (simple) knots every N_{m,4} is C2, so lambda_j and p(t)
are C2 at the knots. Across knot t_{i+1} the rotation formula moves from segment i to i+1:
there lambda_1^{(i)} = 1 with zero first and second derivatives (control point i's basis ends),
lambda_3^{(i+1)} = 0 likewise (control point i+4's begins), and lambda_{j+1}^{(i)} =
lambda_j^{(i+1)} with their derivatives (both sum the same basis functions), so R(t), omega_B
and alpha_B are continuous too. The third derivative (jerk, d alpha / dt) jumps at knots.

Knots are required strictly increasing here: a repeated knot makes a zero-length segment
(u undefined) and lowers the continuity there, which the estimator does not want.

Indices (the uniform spline's, ``conventions.md``, unchanged)
--------------------------------------------------------------
Knot k is at time t_k; segment i is [t_i, t_{i+1}); control points i .. i+3 determine it, and
segment i's basis uses knots t_{i-2} .. t_{i+3}. Control point k's basis function N_{k-3,4} is
non-zero on (t_{k-3}, t_{k+1}). A spline with control points ``first .. last`` therefore needs
knots ``first - 2 .. last`` (two more knots than control points) and is valid on
[t_first, t_{last-2}); on uniform knots t_k = t_origin + k dt this is the uniform spline's
interval [t_origin + first dt, t_origin + (last - 2) dt). :class:`KnotLayout` holds knots
``first_knot .. first_knot + K - 1``; the default ``first_knot = -2`` suits control points
``0 .. K - 3``. Times are float64 seconds relative to the run's origin, as everywhere in the
estimator.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gtsam_rsvio.errors import ConfigError, SplineRangeError


def _checked_knots(knots_s) -> np.ndarray:
    """A float64 copy of ``knots_s``, or ConfigError naming the offending knot."""
    t = np.array(knots_s, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 6:
        raise ConfigError(f"a cubic spline segment needs a 1-D knot vector of at least 6 knots, "
                          f"got shape {t.shape}")
    if not np.isfinite(t).all():
        j = int(np.argmax(~np.isfinite(t)))
        raise ConfigError(f"knot {j} is not finite: {t[j]!r}")
    step = np.diff(t)
    if not (step > 0).all():
        j = int(np.argmax(~(step > 0)))
        raise ConfigError(f"knots must be strictly increasing: knot {j + 1} ({t[j + 1]!r} s) "
                          f"does not follow knot {j} ({t[j]!r} s)")
    return t


def _times_linear(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Coefficients (S,4) of (a + b u) * c(u), for cubic-or-lower c (degree stays <= 3)."""
    out = a[:, None] * c
    out[:, 1:] += b[:, None] * c[:, :-1]
    return out


def blending_matrices(knots_s) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment blending matrices M (S,4,4) and durations Dt (S,) of a cubic B-spline.

    ``knots_s`` (K,) float64 seconds, strictly increasing. Array-local segment s is
    [knots_s[s+2], knots_s[s+3]) and uses knots_s[s .. s+5]; S = K - 5. Row k of M[s] holds the
    coefficients of B_k(u) (the basis function of the segment's k-th control point) in
    [1, u, u^2, u^3], u the fraction of the segment's duration (module docstring).
    """
    t = _checked_knots(knots_s)
    S = t.shape[0] - 5
    tau = np.lib.stride_tricks.sliding_window_view(t, 6)   # (S,6): global t_{i-2} .. t_{i+3}
    t0 = tau[:, 2]
    dt = tau[:, 3] - tau[:, 2]
    # basis of order r restricted to the segment, by local knot index m (tau_m .. tau_{m+r})
    one = np.zeros((S, 4))
    one[:, 0] = 1.0
    N = {2: one}                                       # order 1: only N_{2,1} (the segment) is 1
    for r in (2, 3, 4):
        nxt = {}
        for m in range(3 - r, 3):
            c = np.zeros((S, 4))
            if m in N:                                 # (t - tau_m) / (tau_{m+r-1} - tau_m)
                den = tau[:, m + r - 1] - tau[:, m]
                c += _times_linear(N[m], (t0 - tau[:, m]) / den, dt / den)
            if m + 1 in N:                             # (tau_{m+r} - t) / (tau_{m+r} - tau_{m+1})
                den = tau[:, m + r] - tau[:, m + 1]
                c += _times_linear(N[m + 1], (tau[:, m + r] - t0) / den, -dt / den)
            nxt[m] = c
        N = nxt
    M = np.stack([N[k - 1] for k in range(4)], axis=1)  # control point i+k <-> N_{i-3+k} (local k-1)
    return M, np.ascontiguousarray(dt)


def cumulative_basis(knots_s) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment cumulative basis Mc (S,4,4) and durations Dt (S,) (seconds).

    Same convention as :data:`gtsam_rsvio.trajectory.kernels.MC`: ``lambda = Mc[s] @ [1, u,
    u^2, u^3]``, row 0 the partition of unity; segments as :func:`blending_matrices`.
    """
    M, dt = blending_matrices(knots_s)
    Mc = np.ascontiguousarray(np.cumsum(M[:, ::-1, :], axis=1)[:, ::-1, :])
    return Mc, dt


class KnotTable(NamedTuple):
    """A run of knots for the compiled kernels (``kernels_nonuniform.locate``): ``knots_s``
    (K,) are knots ``first_knot .. first_knot + K - 1``; ``Mc`` (K-5,4,4) and ``dt_s`` (K-5,) the
    cumulative bases and durations of segments ``first_knot + 2 .. first_knot + K - 4``."""

    knots_s: np.ndarray
    first_knot: int
    Mc: np.ndarray
    dt_s: np.ndarray


class KnotLayout:
    """Knot layout of the non-uniform spline: knot ``first_knot + j`` at ``knots_s[j]`` seconds.

    The same methods as :class:`gtsam_rsvio.trajectory.spline.SplineLayout` for arbitrary
    strictly increasing knots, with the index convention of the module docstring (segment i =
    [t_i, t_{i+1}), control points i .. i+3, knots i-2 .. i+3). On the knots of a SplineLayout
    (:meth:`uniform`) :meth:`segment` and :meth:`first_cp` give its answers (but at a knot
    exactly, see :meth:`segment`) and :meth:`basis` its Mc and dt. Unlike SplineLayout the knots end, so times outside [t_min, t_max) raise
    :class:`SplineRangeError`.

    Append-only: :meth:`append` adds knots at the end (the estimator's window grows its spline
    knot by knot); a knot once placed never moves, so a segment's basis, and every factor built
    on it, stays valid. The arrays handed out are read-only.
    """

    def __init__(self, knots_s, first_knot: int = -2):
        t = _checked_knots(knots_s)
        self.first_knot = int(first_knot)
        Mc, dt = cumulative_basis(t)
        self._set(t, Mc, dt)

    def _set(self, t, Mc, dt) -> None:
        for a in (t, Mc, dt):
            a.flags.writeable = False
        self._t, self._Mc, self._dt = t, Mc, dt

    def append(self, t_s: float) -> None:
        """Add knot ``last_knot + 1`` at ``t_s`` seconds (after the last knot): segment
        ``last_segment + 1`` becomes defined. ConfigError for a time not after the last knot."""
        t_new = float(t_s)
        if not (t_new > self._t[-1] and np.isfinite(t_new)):
            raise ConfigError(f"knot {self.last_knot + 1} at {t_new!r} s does not follow knot "
                              f"{self.last_knot} ({float(self._t[-1])!r} s)")
        t = np.append(self._t, t_new)
        Mc1, dt1 = cumulative_basis(t[-6:])
        self._set(t, np.concatenate([self._Mc, Mc1]), np.concatenate([self._dt, dt1]))

    def drop_before(self, k: int) -> None:
        """Forget knots before knot ``k`` (and their segments): a window that drops its old
        control points keeps its knots bounded, and :meth:`append` stays O(window)."""
        j = int(k) - self.first_knot
        if j <= 0:
            return
        if self.n_knots - j < 6:
            raise SplineRangeError(f"dropping knots before {k} would leave {self.n_knots - j} (< 6)")
        self._set(self._t[j:].copy(), self._Mc[j:].copy(), self._dt[j:].copy())
        self.first_knot += j

    def spacing_s(self, k: int) -> float:
        """``t_k - t_{k-1}`` (global knot index), s."""
        return float(self.knot_time(k) - self.knot_time(k - 1))

    def table(self, first_cp: int, last_cp: int) -> "KnotTable":
        """What a compiled kernel needs to place times on control points ``first_cp ..
        last_cp``: their knots ``first_cp - 2 .. last_cp`` and the bases of segments ``first_cp
        .. last_cp - 3`` (read-only views; SplineRangeError if not held)."""
        j0 = int(first_cp) - 2 - self.first_knot
        j1 = int(last_cp) - self.first_knot
        if j0 < 0 or j1 >= self.n_knots or j1 - j0 < 5:
            raise SplineRangeError(f"control points {first_cp}..{last_cp} need knots {first_cp - 2}.."
                                   f"{last_cp} (held: {self.first_knot}..{self.last_knot})")
        return KnotTable(self._t[j0:j1 + 1], int(first_cp) - 2, self._Mc[j0:j1 - 4], self._dt[j0:j1 - 4])

    @classmethod
    def uniform(cls, dt_s: float, t_origin_s: float, first_knot: int, last_knot: int) -> "KnotLayout":
        """Knots ``t_origin_s + k * dt_s`` for k = first_knot .. last_knot, computed as
        :meth:`SplitSpline.knot_time` computes them."""
        k = np.arange(int(first_knot), int(last_knot) + 1)
        return cls(float(t_origin_s) + k * float(dt_s), first_knot)

    def __repr__(self) -> str:
        return (f"KnotLayout({self.n_knots} knots {self.first_knot}..{self.last_knot}, "
                f"valid [{self.t_min!r}, {self.t_max!r}) s)")

    # ---- knots and segments -------------------------------------------------------------------
    @property
    def knots_s(self) -> np.ndarray:
        """Knot times (K,), read-only; entry j is knot ``first_knot + j``."""
        return self._t

    @property
    def n_knots(self) -> int:
        return self._t.shape[0]

    @property
    def last_knot(self) -> int:
        return self.first_knot + self.n_knots - 1

    @property
    def first_segment(self) -> int:
        """First segment with all six knots (global index)."""
        return self.first_knot + 2

    @property
    def last_segment(self) -> int:
        return self.last_knot - 3

    @property
    def t_min(self) -> float:
        """Start of the valid interval (inclusive): knot ``first_segment``."""
        return float(self._t[2])

    @property
    def t_max(self) -> float:
        """End of the valid interval (exclusive): knot ``last_segment + 1``."""
        return float(self._t[-3])

    def knot_time(self, k) -> np.ndarray | float:
        """Time of knot k (global index; raises :class:`SplineRangeError` for a knot not held)."""
        j = np.asarray(k) - self.first_knot
        if ((j < 0) | (j >= self.n_knots)).any():
            raise SplineRangeError(f"knot {k!r} is not held (held: {self.first_knot}..{self.last_knot})")
        return self._t[j]

    def _local_segments(self, i) -> np.ndarray:
        s = np.atleast_1d(np.asarray(i, dtype=np.int64)) - self.first_segment
        bad = (s < 0) | (s >= self._dt.shape[0])
        if bad.any():
            raise SplineRangeError(
                f"segment {int(s[np.argmax(bad)]) + self.first_segment} is not defined by the knots "
                f"(segments {self.first_segment}..{self.last_segment})")
        return s

    def segment_time_range(self, i: int) -> tuple[float, float]:
        """[start, end) of segment i."""
        s = int(self._local_segments(i)[0])
        return float(self._t[s + 2]), float(self._t[s + 3])

    def duration(self, i) -> np.ndarray:
        """Duration (seconds) of segments i (global indices)."""
        return self._dt[self._local_segments(i)]

    def segment(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Global segment index i (int64) and fraction u = (t - t_i) / (t_{i+1} - t_i) per time.

        Raises :class:`SplineRangeError` naming the first time outside [t_min, t_max). At a knot
        t_k exactly this gives (k, 0); SplineLayout's ``floor((t - t_origin) / dt)`` can round
        that to (k - 1, 1 - ulp) instead, a time where the spline is continuous.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        bad = ~((t >= self.t_min) & (t < self.t_max))      # NaN is bad too
        if bad.any():
            raise SplineRangeError(
                f"time {float(t[np.argmax(bad)])!r} s is outside the knots' valid interval "
                f"[{self.t_min!r}, {self.t_max!r}) s")
        j = np.searchsorted(self._t, t, side="right") - 1  # knot array position: t_j <= t < t_{j+1}
        u = (t - self._t[j]) / self._dt[j - 2]
        return (j + self.first_knot).astype(np.int64), u

    def first_cp(self, t_s) -> np.ndarray:
        """Global index of the first of the four control points supporting each time."""
        i, _ = self.segment(t_s)
        if (i < 0).any():
            raise SplineRangeError(
                f"time {float(np.atleast_1d(t_s)[np.argmax(i < 0)])!r} s lies in segment "
                f"{int(i[np.argmax(i < 0)])} (negative control-point index)")
        return i

    # ---- what the kernel needs --------------------------------------------------------------
    def basis(self, i) -> tuple[np.ndarray, np.ndarray]:
        """Cumulative basis Mc (N,4,4) and duration dt (N,) of segments i (global), C-contiguous:
        the per-sample inputs of :func:`gtsam_rsvio.trajectory.kernels_nonuniform.evaluate`."""
        s = self._local_segments(i)
        return np.ascontiguousarray(self._Mc[s]), np.ascontiguousarray(self._dt[s])

    def basis_at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(i, u, Mc, dt) for each time: :meth:`segment` and :meth:`basis` together."""
        i, u = self.segment(t_s)
        Mc, dt = self.basis(i)
        return i, u, Mc, dt
