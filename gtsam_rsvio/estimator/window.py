"""The sliding window's nonlinear problem and its marginalization (paper sec. III-D, III-E).

:class:`FactorWindow` holds the window's factors in tagged slots, the landmark tracks in a
:class:`~gtsam_rsvio.factors.visual_batch.VisualBatch`, the current estimate and the marginal
prior. The window problem (eq. 13) is

    argmin_X  sum |r_c|^2 + sum |r_i|^2 + sum |r_b|^2 + |r_p|^2

solved with Levenberg-Marquardt (damped: the window starts each frame from IMU-predicted
control points and a line delay that may be far from truth, where undamped Gauss-Newton steps,
as in iSAM2, are not safe: on medium-1 15 s they met an indeterminate system where LM reached
0.93 cm; ``benchmarks/backends.py`` compares the window with gtsam's own smoother). Each iteration
linearizes once: the nonlinear factors through gtsam, the tracks in one compiled call; the
inverse depths (one scalar per track, a diagonal block) are eliminated by Schur complement and
the reduced dense system, a few hundred tangent dimensions, is solved by Cholesky. Nothing is
rebuilt per iteration, and no Python runs per track.

Marginalization by Schur complement: the factors touching the keys to drop, F_m (and the
tracks whose inverse depths are dropped), are linearized at the current estimate x0 into the
same dense layout, H dx = g with constant b^T b. With m the dropped and s the separator columns,

    H_s = H_ss - H_sm H_mm^-1 H_ms,   g_s = g_s - H_sm H_mm^-1 g_m,   f_s = b^T b - g_m^T H_mm^-1 g_m

(the inverse depths first, by the same diagonal Schur step as in the solve). The quadratic
0.5 (f_s - 2 dx_s^T g_s + dx_s^T H_s dx_s) becomes one dense ``HessianFactor`` in a
``LinearContainerFactor`` with linearization point x0_s: it keeps its Hessian (first-estimate
Jacobians for the prior itself) and is evaluated at ``localCoordinates(x0_s, x_s)`` as the
separator moves. The tests require it to equal gtsam's own elimination
(``eliminatePartialSequential``) of the same factors, constant included, and the block of a
full batch solution. The factors of F_m and the dropped keys leave the window.

A time budget (``SolverConfig.deadline``, ``run --realtime``): the solve stops before an
iteration that would end past the deadline (each is predicted to cost as much as the one before
it), never before ``min_iterations`` (at least one); :attr:`FactorWindow.last_solve` says how many iterations ran and
whether the deadline cut them short (``timing.csv``'s ``iterations``, ``deadline_hit``).

Measured (medium-1 and fast-1, 10-20 s, 2-core machine): the per-track CustomFactors with
gtsam's LM and ``eliminatePartialSequential`` ran at 0.19x and 0.12x real time; this design at
about 0.6x, with the same trajectory (keyframe APE 1.07 cm against 1.07 cm on medium-1 10 s).
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass
from typing import Callable, Hashable, Iterable

import gtsam
import numpy as np
import scipy.linalg

from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.factors.visual_batch import ControlPoints, VisualBatch, back_substitute, schur_reduce
from gtsam_rsvio.keys import key_name, pos_key, rot_key
from gtsam_rsvio.trajectory.kernels import segment_from_values

log = logging.getLogger(__name__)

#: Standard deviation of the weak prior every marginalized key gets before it is eliminated
#: (:meth:`FactorWindow.marginalize`), in the key's own tangent unit, by the key's character in
#: the default :class:`~gtsam_rsvio.keys.KeyScheme`: rotation control points (rad), position
#: control points (m), biases (m/s^2 and rad/s), inverse depths (1/m). The calibration keys (line
#: delay, time offset) are never marginalized and have none.
ELIMINATION_PRIOR_SIGMA = {"r": 100.0, "p": 100.0, "b": 100.0, "l": 100.0}
#: Levenberg-Marquardt gives up on an iteration once its damping factor (relative to the
#: diagonal, dimensionless) passes this: no step of any length lowers the error.
LAMBDA_MAX = 1e5


@dataclass(frozen=True)
class DenseColumns:
    """Column layout of the dense system: ``order`` keys, ``start[k]`` first column, ``n``
    columns, ``dims`` per key; ``lam`` the batch's inverse-depth keys (kept apart); ``cps`` the
    control-point indices (contiguous)."""

    order: list
    start: dict
    n: int
    dims: dict
    lam: list
    cps: list


def _solve_spd(S: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """Solve S x = r for symmetric positive definite S (Jacobi-scaled Cholesky); None if S is
    not positive definite. The scaling keeps the solve independent of the keys' units: inverse
    depths (1/m), metres, radians and the calibration keys (us/row, ms) have diagonal entries
    several orders of magnitude apart (in s/row the line delay's was ~1e12)."""
    d = np.diag(S)
    if not np.all(d > 0) or not np.all(np.isfinite(S)):
        return None
    s = 1.0 / np.sqrt(d)
    try:
        c = scipy.linalg.cho_factor(S * s[:, None] * s[None, :], lower=False, check_finite=False)
    except np.linalg.LinAlgError:
        return None
    if r.ndim == 2:
        return s[:, None] * scipy.linalg.cho_solve(c, s[:, None] * r, check_finite=False)
    return s * scipy.linalg.cho_solve(c, s * r, check_finite=False)


class SolveDeadline:
    """When the current solve must end: ``t_s``, a ``time.perf_counter()`` time, or None (no
    limit). Mutable on purpose: the runner moves it before every frame (``estimator/realtime.py``)
    while the solver settings holding it stay frozen."""

    __slots__ = ("t_s",)

    def __init__(self, t_s: float | None = None) -> None:
        self.t_s = t_s

    def __repr__(self) -> str:
        return f"SolveDeadline(t_s={self.t_s})"

    def __deepcopy__(self, memo) -> "SolveDeadline":   # configs are copied (asdict): one deadline
        return self


@dataclass(frozen=True)
class SolveStats:
    """The last :meth:`FactorWindow.optimize`: iterations run (at least one), whether the deadline
    stopped it before its own criteria did, and when it ended (``perf_counter`` s)."""

    iterations: int
    deadline_hit: bool
    t_end_s: float


@dataclass(frozen=True)
class SolverConfig:
    """Levenberg-Marquardt settings for one window solve."""

    max_iterations: int = 10
    relative_error_tol: float = 1e-6
    absolute_error_tol: float = 1e-9
    lambda_initial: float = 1e-4
    # damping lambda * diag(J^T J) instead of lambda * I: steps are scaled per variable, so
    # the damping does not depend on the keys' units (metres, radians, us/row, 1/m)
    diagonal_damping: bool = True
    verbose: bool = False
    # a time budget (None: none): no iteration after the first ``min_iterations`` starts that is
    # predicted to end past ``deadline.t_s`` (module docstring)
    deadline: SolveDeadline | None = None
    min_iterations: int = 1


def _elimination_sqrt_info(key: int) -> float:
    """sqrt-information of the weak prior a marginalized ``key`` gets (``ELIMINATION_PRIOR_SIGMA``)."""
    c = chr(gtsam.Symbol(int(key)).chr())
    if c not in ELIMINATION_PRIOR_SIGMA:
        raise EstimationError(f"marginalizing {key_name(key)}: no elimination prior for keys of kind {c!r} "
                              f"(known: {sorted(ELIMINATION_PRIOR_SIGMA)})")
    return 1.0 / ELIMINATION_PRIOR_SIGMA[c]


class FactorWindow:
    """Factors in tagged slots, the estimate, and marginalization into a prior.

    A tag is any hashable label chosen by the caller (for example ``("visual", frame_id)``); it
    lets the keyframe policy drop all visual factors of a frame, or all raw IMU factors of an
    interval, without knowing slot numbers.
    """

    PRIOR_TAG = ("prior",)

    def __init__(self, batch: VisualBatch | None = None, first_estimates: bool = False) -> None:
        self.values = gtsam.Values()
        self.batch = batch
        # first-estimate Jacobians: keys of a marginal prior keep the value they had when they
        # entered it as the linearization point of every factor (:meth:`linearization_point`)
        self.first_estimates = first_estimates
        self._fej = gtsam.Values()
        self._slots: dict[int, tuple[Hashable, gtsam.NonlinearFactor]] = {}
        self._by_tag: dict[Hashable, set[int]] = {}
        self._next = itertools.count()
        self.last_solve: SolveStats | None = None

    # ---- content ------------------------------------------------------------------------
    def add(self, factor: gtsam.NonlinearFactor, tag: Hashable) -> int:
        slot = next(self._next)
        self._slots[slot] = (tag, factor)
        self._by_tag.setdefault(tag, set()).add(slot)
        return slot

    def _drop_slot(self, slot: int) -> None:
        tag, _ = self._slots.pop(slot)
        slots = self._by_tag[tag]
        slots.discard(slot)
        if not slots:
            del self._by_tag[tag]

    def remove_tag(self, tag: Hashable) -> int:
        """Remove every factor with exactly this tag (constant time per factor)."""
        slots = self._by_tag.pop(tag, set())
        for s in slots:
            del self._slots[s]
        return len(slots)

    def add_all(self, factors: Iterable[gtsam.NonlinearFactor], tag: Hashable) -> list[int]:
        return [self.add(f, tag) for f in factors]

    def insert(self, key: int, value) -> None:
        """Insert a value (Rot3, Point3, ConstantBias or float) for a new key."""
        if isinstance(value, float):
            self.values.insert(key, value)
        elif isinstance(value, gtsam.Rot3):
            self.values.insert(key, value)
        elif isinstance(value, gtsam.imuBias.ConstantBias):
            self.values.insert(key, value)
        else:
            self.values.insert(key, gtsam.Point3(value))

    def remove(self, which: Callable[[Hashable], bool]) -> int:
        """Remove every factor whose tag satisfies ``which``; returns how many."""
        drop = [s for s, (tag, _) in self._slots.items() if which(tag)]
        for s in drop:
            self._drop_slot(s)
        return len(drop)

    def factors(self, which: Callable[[Hashable], bool] | None = None) -> list[gtsam.NonlinearFactor]:
        return [f for tag, f in self._slots.values() if which is None or which(tag)]

    def graph(self) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for _, f in self._slots.values():
            g.add(f)
        return g

    # ---- solve ----------------------------------------------------------------------------
    def columns(self) -> "DenseColumns":
        """Dense column layout: every key a nonlinear factor or the batch touches, except the
        batch's inverse depths (eliminated by Schur complement)."""
        lam = set(self.batch.lam_keys()) if self.batch is not None else set()
        keys: set[int] = set()
        for _, f in self._slots.values():
            keys.update(f.keys())
        cps: list[int] = []
        if self.batch is not None and len(self.batch):
            cps = sorted(gtsam.Symbol(k).index() for k in self.values.keys() if gtsam.Symbol(k).chr() == ord("r"))
            if cps and cps[-1] - cps[0] + 1 != len(cps):
                raise EstimationError(f"control points of the window are not contiguous: {cps[0]}..{cps[-1]}")
            keys.update(rot_key(k) for k in cps)
            keys.update(pos_key(k) for k in cps)
            for k in (self.batch.td_key, self.batch.off_key):
                if k is not None and self.values.exists(k):
                    keys.add(k)
        clash = keys & lam
        if clash:
            raise EstimationError("a non-visual factor touches inverse depths " + ", ".join(key_name(k) for k in sorted(clash)[:5]))
        dims = self.values.dims()
        order = sorted(keys)
        start = {}
        n = 0
        for k in order:
            start[k] = n
            n += dims[k]
        return DenseColumns(order, start, n, dims, sorted(lam), cps)

    def control_points(self, values: gtsam.Values, cols: "DenseColumns") -> ControlPoints:
        """The window's control points (and line delay, offset) at ``values``, packed for the
        batch."""
        cps = cols.cps
        K = len(cps)
        R, p = segment_from_values(values, [rot_key(k) for k in cps], [pos_key(k) for k in cps])
        td = self.batch.td_key if self.batch is not None else None
        off = self.batch.off_key if self.batch is not None else None
        return ControlPoints(cps[0] if K else 0, R, p,
                             np.array([cols.start[rot_key(k)] for k in cps], dtype=np.int64),
                             np.array([cols.start[pos_key(k)] for k in cps], dtype=np.int64),
                             int(cols.start.get(td, -1)) if td is not None else -1,
                             int(cols.start.get(off, -1)) if off is not None else -1)

    def _error(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, cols: "DenseColumns") -> float:
        e = graph.error(values)
        if self.batch is not None and len(self.batch):
            e += self.batch.error(values, self.control_points(values, cols))
        return e

    def observation_chi2(self) -> dict[int, np.ndarray]:
        """Per landmark key, |r / sigma|^2 of each target observation at the estimate."""
        if self.batch is None or not len(self.batch):
            return {}
        return self.batch.observation_chi2(self.values, self.control_points(self.values, self.columns()))

    def linearization_point(self, cols: "DenseColumns"):
        """(values to linearize at, d0): the estimate with every first-estimate key at its first
        estimate x_bar, and d0 = x (-) x_bar in the dense layout (None without such keys).

        The linear model about that point is |A (d0 + s) - b|^2 in the step s: the Jacobians
        stay at x_bar (a prior's keys see one linearization point from every factor, so no
        factor adds information along a direction the prior says is unobservable), while d0
        carries the state's move since then to first order (gtsam's fixed-lag smoothers keep
        their separator's linearization point the same way)."""
        if not self.first_estimates or self._fej.size() == 0:
            return self.values, None
        for k in list(self._fej.keys()):  # keys that left the window by another way
            if not self.values.exists(k):
                self._fej.erase(k)
        lp = gtsam.Values(self.values)
        lp.update(self._fej)
        dv = lp.localCoordinates(self.values)
        d0 = np.zeros(cols.n)
        for k in self._fej.keys():
            if k in cols.start:
                d0[cols.start[k]:cols.start[k] + cols.dims[k]] = dv.at(k)
        return lp, d0

    def _linear_system(self, graph: gtsam.NonlinearFactorGraph, cols: "DenseColumns", values: gtsam.Values):
        """(H, g, b^T b) of ``graph`` linearized at ``values``, in the dense layout ``cols``."""
        H = np.zeros((cols.n, cols.n))
        g = np.zeros(cols.n)
        lin = graph.linearize(values)
        gk = list(lin.keyVector())
        if not gk:
            return H, g, 0.0
        ordering = gtsam.Ordering()
        idx = []
        for k in gk:
            ordering.push_back(k)
            idx.extend(range(cols.start[k], cols.start[k] + cols.dims[k]))
        A = lin.augmentedHessian(ordering)
        idx = np.asarray(idx)
        H[np.ix_(idx, idx)] += A[:-1, :-1]
        g[idx] += A[:-1, -1]
        return H, g, float(A[-1, -1])

    def system(self, graph: gtsam.NonlinearFactorGraph, cols: "DenseColumns", values: gtsam.Values):
        """H dx = g of the whole window linearized at ``values`` (landmarks kept apart)."""
        H, g, _ = self._linear_system(graph, cols, values)
        vis = None
        if self.batch is not None and len(self.batch):
            vis = self.batch.linearize(values, self.control_points(values, cols), H, g)
        return H, g, vis

    def _retract(self, cols: "DenseColumns", dx: np.ndarray, dl: np.ndarray | None,
                 base: gtsam.Values | None = None) -> gtsam.Values:
        vv = gtsam.VectorValues()
        for k in cols.order:
            s = cols.start[k]
            vv.insert(k, dx[s:s + cols.dims[k]])
        if dl is not None:
            for k, d in zip(cols.lam, dl):
                vv.insert(k, np.array([d]))
        return (self.values if base is None else base).retract(vv)

    def optimize(self, config: SolverConfig = SolverConfig()) -> tuple[float, float, int]:
        """Levenberg-Marquardt from the current estimate; returns
        (initial error, final error, iterations).

        The system is assembled densely (the window has a few hundred tangent dimensions): the
        nonlinear factors through gtsam's linearization (``augmentedHessian``), the tracks through
        :class:`~gtsam_rsvio.factors.visual_batch.VisualBatch` in one compiled call; the inverse
        depths are eliminated by Schur complement and the reduced system solved by Cholesky
        with Jacobi scaling. Damping as gtsam's LM with ``diagonal_damping``: H_ii + lambda
        clamp(H_ii, 1e-6, 1e32); lambda / 10 after a step that lowers the error, x 10 after one
        that does not, stop above ``LAMBDA_MAX`` or when the decrease is below the tolerances; with
        ``config.deadline``, also before an iteration (after the first) or a retried step
        predicted to end past it. :attr:`last_solve` records the iterations and why it stopped.
        """
        graph = self.graph()
        cols = self.columns()
        lam_lm = config.lambda_initial
        cost = self._error(graph, self.values, cols)
        e0 = cost
        it = 0
        t_limit = config.deadline.t_s if config.deadline is not None else None
        hit = False
        last_ms = 0.0   # the previous iteration's cost, the prediction of the next one's
        while it < config.max_iterations:
            t_it = time.perf_counter()
            if it >= max(1, config.min_iterations) and t_limit is not None and t_it + last_ms * 1e-3 > t_limit:
                hit = True
                break
            lp, d0 = self.linearization_point(cols)
            H, g, vis = self.system(graph, cols, lp)
            if d0 is not None:  # the model in the step s from the estimate: g - H d0
                g = g - H @ d0
                if vis is not None:
                    vis.g_l = vis.g_l - (vis.u_vals * d0[vis.u_cols]).sum(axis=1)
            it += 1
            new_values = None
            while True:
                t_try = time.perf_counter()
                Hd = H.copy()
                h_l = None
                if lam_lm > 0.0:
                    dg = np.diag(H) if config.diagonal_damping else np.ones(cols.n)
                    Hd[np.diag_indices(cols.n)] += lam_lm * np.clip(dg, 1e-6, 1e32)
                r = g.copy()
                if vis is not None:
                    h_l = vis.h_l + lam_lm * (np.clip(vis.h_l, 1e-6, 1e32) if config.diagonal_damping else 1.0)
                    schur_reduce(Hd, r, h_l, vis.g_l, vis.u_cols, vis.u_vals, vis.u_count)
                dx = _solve_spd(Hd, r)
                if dx is not None:
                    dl = back_substitute(dx, h_l, vis.g_l, vis.u_cols, vis.u_vals, vis.u_count) if vis is not None else None
                    trial = self._retract(cols, dx, dl) if d0 is None else self._retract(cols, d0 + dx, dl, lp)
                    trial_cost = self._error(graph, trial, cols)
                    if np.isfinite(trial_cost) and trial_cost < cost:
                        new_values = trial
                        lam_lm = lam_lm / 10.0
                        break
                lam_lm = lam_lm * 10.0
                if lam_lm > LAMBDA_MAX:
                    break
                now = time.perf_counter()   # a rejected step after the first iteration: retry in time?
                if it > max(1, config.min_iterations) and t_limit is not None and now + (now - t_try) > t_limit:
                    hit = True
                    break
            last_ms = (time.perf_counter() - t_it) * 1e3
            if new_values is None:
                break
            decrease = cost - trial_cost
            self.values = new_values
            prev, cost = cost, trial_cost
            if abs(decrease) <= config.absolute_error_tol or abs(decrease) <= config.relative_error_tol * abs(prev):
                break
        self.last_solve = SolveStats(it, hit, time.perf_counter())
        if config.verbose:
            log.info("window LM: error %.6g -> %.6g in %d iterations", e0, cost, it)
        return e0, cost, it

    def marginal_covariance(self, keys: list[int]) -> np.ndarray | None:
        """Joint marginal covariance of scalar ``keys`` (e.g. the line delay and the time offset)
        at the current estimate: the Gauss-Newton information of the whole window with the
        inverse depths Schur-eliminated, inverted on those columns (None: a key not in the
        window, or a singular system)."""
        cols = self.columns()
        if any(k not in cols.start or cols.dims[k] != 1 for k in keys):
            return None
        H, g, vis = self.system(self.graph(), cols, self.values)
        if vis is not None:
            schur_reduce(H, g, vis.h_l.copy(), vis.g_l, vis.u_cols, vis.u_vals, vis.u_count)
        E = np.zeros((cols.n, len(keys)))
        for j, k in enumerate(keys):
            E[cols.start[k], j] = 1.0
        try:
            X = np.linalg.solve(H, E)
        except np.linalg.LinAlgError:
            return None
        C = X[[cols.start[k] for k in keys], :]
        return 0.5 * (C + C.T) if np.isfinite(C).all() else None

    # ---- marginalization ------------------------------------------------------------------
    def marginalize(self, keys_to_drop: Iterable[int], tracks: Iterable[int] = (),
                    process_noise: dict[int, float] | None = None) -> list[int]:
        """Schur-complement ``keys_to_drop`` out of the window into a LinearContainerFactor.

        Every factor touching a dropped key is consumed, and so are the batch's tracks of the
        inverse-depth keys ``tracks`` (the caller names every track whose observations use a
        dropped control point; a track whose inverse depth is dropped is always consumed). Their
        system is assembled densely at the current estimate x0 as in :meth:`optimize`, the
        inverse depths and the other dropped keys are eliminated (each with the weak prior
        ``ELIMINATION_PRIOR_SIGMA``, below), and what remains, H_s dx_s = g_s on the separator s, becomes
        one dense ``HessianFactor`` (0.5 dx^T H_s dx - dx^T g_s) wrapped in a
        ``LinearContainerFactor`` with linearization point x0_s, tagged ``PRIOR_TAG``. The
        consumed factors, tracks and dropped keys leave the window. Returns the separator keys.

        ``process_noise`` ``{key: q}`` (a 1-D key, q in the key's unit squared): the prior
        forgets that much of what it knew about the key, as a random walk of variance q since
        the last marginalization would: the prior's covariance P = H_s^-1 becomes P + q e e^T
        (e the key's column), in information form by Woodbury without inverting H_s,

            H' = H - s H e e^T H,  g' = g - s H e e^T g,  f' = f - s (e^T g)^2,
            s = 1 / (1/q + e^T H e),

        which keeps the prior's mean H^-1 g and its minimum 0.5 (f - g^T H^-1 g).
        """
        drop = [int(k) for k in keys_to_drop]
        if not drop:
            return []
        drop_set = set(drop)
        for k in drop:
            if not self.values.exists(k):
                raise EstimationError(f"cannot marginalize {key_name(k)}: not in the window")
        consumed = [s for s, (_, f) in self._slots.items() if drop_set.intersection(f.keys())]
        track_keys: list[int] = []
        if self.batch is not None:  # a dropped inverse depth takes its track along
            track_keys = sorted({int(k) for k in tracks if k in self.batch} | {k for k in drop if k in self.batch})
            kept = [key_name(k) for k in track_keys if k not in drop_set]
            if kept:
                raise EstimationError("a consumed track's inverse depth must be marginalized too: " + ", ".join(kept[:5]))
        graph = gtsam.NonlinearFactorGraph()
        for s in consumed:
            graph.add(self._slots[s][1])
        cols = self.columns()
        # with first estimates the consumed factors are linearized at the same point as in the
        # solve, and the prior is a quadratic about that point
        lp, _ = self.linearization_point(cols)
        H, g, bb = self._linear_system(graph, cols, lp)
        if track_keys:
            sub = self.batch.subset(track_keys)
            vis = sub.linearize(lp, self.control_points(lp, cols), H, g)
            # the tracks' inverse depths (all dropped) go first, each with the weak prior
            h_l = vis.h_l + ELIMINATION_PRIOR_SIGMA["l"] ** -2     # all inverse depths (1/m)
            schur_reduce(H, g, h_l, vis.g_l, vis.u_cols, vis.u_vals, vis.u_count)
            bb += 2.0 * vis.half_bb - float(np.sum(vis.g_l ** 2 / h_l))
        # A dropped key can carry no information although factors list it (a control point a
        # factor keeps as a key for a line delay it never reaches has a zero Jacobian block), or
        # a combination of dropped keys can be unconstrained although each has information
        # (measured on medium-1); elimination would be singular. A weak prior
        # (ELIMINATION_PRIOR_SIGMA, 100 in each key's tangent unit) on every dropped key makes it
        # well posed. It only touches eliminated variables: a key with information I changes the
        # separator's prior by about sigma^-2 / I relative (1e-7 for the test problem's I ~ 1e3).
        m_cols, m_info, s_keys = [], [], []
        for k in cols.order:
            rng = range(cols.start[k], cols.start[k] + cols.dims[k])
            if k in drop_set:
                m_cols.extend(rng)
                m_info.extend([_elimination_sqrt_info(k)] * len(rng))
            elif np.any(H[list(rng)] != 0.0):
                s_keys.append(k)
        s_cols = [c for k in s_keys for c in range(cols.start[k], cols.start[k] + cols.dims[k])]
        prior = None
        if s_cols:
            H_s = H[np.ix_(s_cols, s_cols)]
            g_s = g[s_cols]
            f_s = bb  # |d|^2 left over: the prior's error at x0 is f_s / 2
            if m_cols:
                Hmm = H[np.ix_(m_cols, m_cols)] + np.diag(np.square(m_info))
                Hms = H[np.ix_(m_cols, s_cols)]
                X = _solve_spd(Hmm, np.column_stack([Hms, g[m_cols]]))
                if X is None:
                    raise EstimationError("marginalization failed: the eliminated block is not positive definite")
                H_s = H_s - Hms.T @ X[:, :-1]
                g_s = g_s - Hms.T @ X[:, -1]
                f_s -= float(g[m_cols] @ X[:, -1])
            for k, q in (process_noise or {}).items():
                if k in s_keys and q > 0.0:
                    if cols.dims[k] != 1:
                        raise EstimationError(f"process noise needs a 1-D key, {key_name(k)} has {cols.dims[k]}")
                    H_s, g_s, f_s = _add_process_noise(H_s, g_s, f_s, s_cols.index(cols.start[k]), q)
            prior = _dense_prior(s_keys, cols.dims, 0.5 * (H_s + H_s.T), g_s, f_s, lp)
        for s in consumed:
            self._drop_slot(s)
        for k in track_keys:
            self.batch.remove(k)
        if prior is not None:
            self.add(prior, self.PRIOR_TAG)
        for k in drop:
            self.values.erase(k)
            if self._fej.exists(k):
                self._fej.erase(k)
        if self.first_estimates:  # the separator's new keys: their first estimate is now
            new = [k for k in s_keys if not self._fej.exists(k)]
            if new:
                keep = gtsam.Values(lp)
                for k in list(keep.keys()):
                    if k not in new:
                        keep.erase(k)
                self._fej.insert(keep)
        log.debug("marginalized %d keys into a prior on %d separator keys", len(drop), len(s_keys))
        return sorted(s_keys)


def _add_process_noise(H: np.ndarray, g: np.ndarray, f: float, i: int, q: float):
    """The quadratic prior (H, g, f) after a random walk of variance ``q`` on coordinate ``i``
    (:meth:`FactorWindow.marginalize`'s Woodbury update)."""
    He = H[:, i].copy()
    s = 1.0 / (1.0 / q + He[i])
    return H - s * np.outer(He, He), g - s * He * g[i], f - s * g[i] ** 2


def _dense_prior(keys: list[int], dims: dict, H: np.ndarray, g: np.ndarray, f: float,
                 values: gtsam.Values) -> gtsam.LinearContainerFactor:
    """A LinearContainerFactor holding the dense quadratic 0.5 (f - 2 dx^T g + dx^T H dx) on
    ``keys`` (gtsam's HessianFactor error).

    gtsam's Python bindings build HessianFactors of at most three keys; a HessianFactor built
    from a graph sums its factors' blocks, so one-key factors carry the diagonal blocks and
    two-key factors (zero diagonal blocks) the off-diagonal ones.
    """
    d = [dims[k] for k in keys]
    starts = np.concatenate([[0], np.cumsum(d)]).astype(int)
    # which off-diagonal blocks are nonzero (one vectorized pass, not one test per block)
    nz = np.add.reduceat(np.add.reduceat(np.abs(H), starts[:-1], axis=0), starts[:-1], axis=1) > 0.0
    zeros = {n: (np.zeros((n, n)), np.zeros(n)) for n in set(d)}
    parts = gtsam.GaussianFactorGraph()
    for i, ki in enumerate(keys):
        a, b = starts[i], starts[i + 1]
        parts.add(gtsam.HessianFactor(ki, H[a:b, a:b], g[a:b], f if i == 0 else 0.0))
        Zi, zi = zeros[d[i]]
        for j in np.nonzero(nz[i, i + 1:])[0] + i + 1:
            c, e = starts[j], starts[j + 1]
            Zj, zj = zeros[d[j]]
            parts.add(gtsam.HessianFactor(ki, keys[j], Zi, H[a:b, c:e], zi, Zj, zj, 0.0))
    # the container copies the linearization point of its own keys only
    return gtsam.LinearContainerFactor(gtsam.HessianFactor(parts), values)

