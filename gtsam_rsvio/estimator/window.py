"""The sliding window's nonlinear problem and its marginalization (paper sec. III-D, III-E).

:class:`FactorWindow` holds the window's factors in tagged slots, the current estimate and the
marginal prior. The window problem (eq. 13) is

    argmin_X  sum |r_c|^2 + sum |r_i|^2 + sum |r_b|^2 + |r_p|^2

solved with gtsam's Levenberg-Marquardt (damped: the window starts each frame from IMU-predicted
control points and a line delay that may be far from truth, where undamped Gauss-Newton steps,
as in iSAM2, are not safe).

Marginalization by Schur complement (the facts note's recipe, checked against numpy there):
the factors touching the keys to drop, F_m, are linearized at the current estimate x0,

    sum_{f in F_m} |A_f dx - b_f|^2  =  |R_mm dx_m + R_ms dx_s - d_m|^2  +  |H_s dx_s - c_s|^2,

and eliminating dx_m (``eliminatePartialSequential``) leaves the Gaussian factor on the
separator s, stored as ``LinearContainerFactor``s with linearization point x0_s. A
LinearContainerFactor keeps its Jacobian; as the separator moves, its error is evaluated at
``localCoordinates(x0_s, x_s)`` (first-estimate Jacobians for the prior itself). The factors of
F_m and the dropped keys leave the window.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from typing import Callable, Hashable, Iterable

import gtsam
import numpy as np

from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.keys import key_name

log = logging.getLogger(__name__)

REGULARIZATION = 1e-2  # sqrt-information of the weak prior on every marginalized key


@dataclass(frozen=True)
class SolverConfig:
    """Levenberg-Marquardt settings for one window solve."""

    max_iterations: int = 10
    relative_error_tol: float = 1e-6
    absolute_error_tol: float = 1e-9
    lambda_initial: float = 1e-4
    # damping lambda * diag(J^T J) instead of lambda * I: steps are scaled per variable, which
    # matters when a double of ~1e-5 (the line delay, s/row) sits beside metres and radians
    diagonal_damping: bool = True
    # "lm" (default) or "gn": Gauss-Newton, undamped like iSAM2's updates; kept to measure why
    # the window does not run on IncrementalFixedLagSmoother (benchmarks/smoother_choice.py)
    optimizer: str = "lm"
    verbose: bool = False


class FactorWindow:
    """Factors in tagged slots, the estimate, and marginalization into a prior.

    A tag is any hashable label chosen by the caller (for example ``("visual", frame_id)``); it
    lets the keyframe policy drop all visual factors of a frame, or all raw IMU factors of an
    interval, without knowing slot numbers.
    """

    PRIOR_TAG = ("prior",)

    def __init__(self) -> None:
        self.values = gtsam.Values()
        self._slots: dict[int, tuple[Hashable, gtsam.NonlinearFactor]] = {}
        self._by_tag: dict[Hashable, set[int]] = {}
        self._next = itertools.count()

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

    def factors_tagged(self, tag: Hashable) -> list[gtsam.NonlinearFactor]:
        return [self._slots[s][1] for s in self._by_tag.get(tag, ())]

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

    def tags(self) -> list[Hashable]:
        return [tag for tag, _ in self._slots.values()]

    def graph(self) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for _, f in self._slots.values():
            g.add(f)
        return g

    def error(self) -> float:
        return self.graph().error(self.values)

    # ---- solve ----------------------------------------------------------------------------
    def optimize(self, config: SolverConfig = SolverConfig()) -> tuple[float, float, int]:
        """Run LM from the current estimate; returns (initial error, final error, iterations)."""
        graph = self.graph()
        if config.optimizer == "gn":
            return self._optimize_gauss_newton(graph, config)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(config.max_iterations)
        params.setRelativeErrorTol(config.relative_error_tol)
        params.setAbsoluteErrorTol(config.absolute_error_tol)
        params.setlambdaInitial(config.lambda_initial)
        params.setDiagonalDamping(config.diagonal_damping)
        if config.verbose:
            params.setVerbosityLM("SUMMARY")
        e0 = graph.error(self.values)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, self.values, params)
        try:
            result = opt.optimize()
        except RuntimeError as err:  # indeterminate system: an unconstrained direction
            raise EstimationError(f"window solve failed: {err}") from err
        self.values = result
        return e0, graph.error(result), opt.iterations()

    def _optimize_gauss_newton(self, graph, config: SolverConfig) -> tuple[float, float, int]:
        params = gtsam.GaussNewtonParams()
        params.setMaxIterations(config.max_iterations)
        params.setRelativeErrorTol(config.relative_error_tol)
        params.setAbsoluteErrorTol(config.absolute_error_tol)
        e0 = graph.error(self.values)
        opt = gtsam.GaussNewtonOptimizer(graph, self.values, params)
        try:
            result = opt.optimize()
        except RuntimeError as err:
            raise EstimationError(f"window solve failed: {err}") from err
        self.values = result
        return e0, graph.error(result), opt.iterations()

    # ---- marginalization ------------------------------------------------------------------
    def marginalize(self, keys_to_drop: Iterable[int]) -> list[int]:
        """Schur-complement ``keys_to_drop`` out of the window into LinearContainerFactors.

        Every factor touching a dropped key is consumed; the resulting prior factors (tagged
        ``PRIOR_TAG``) constrain the separator, and the dropped keys leave ``values``.
        Returns the separator keys.
        """
        drop = [int(k) for k in keys_to_drop]
        if not drop:
            return []
        drop_set = set(drop)
        for k in drop:
            if not self.values.exists(k):
                raise EstimationError(f"cannot marginalize {key_name(k)}: not in the window")
        consumed = [s for s, (_, f) in self._slots.items() if drop_set.intersection(f.keys())]
        g = gtsam.NonlinearFactorGraph()
        separator: set[int] = set()
        touched: set[int] = set()
        for s in consumed:
            f = self._slots[s][1]
            g.add(f)
            touched.update(f.keys())
            separator.update(k for k in f.keys() if k not in drop_set)
        # a key no factor touches carries no information: it simply leaves the window
        to_eliminate = [k for k in drop if k in touched]
        if not to_eliminate:
            for k in drop:
                self.values.erase(k)
            return []
        linear = g.linearize(self.values)
        # A dropped key can carry no information although factors list it (a control point a
        # factor keeps as a key for a line delay it never reaches has a zero Jacobian block), or
        # a combination of dropped keys can be unconstrained although each has information (a
        # per-key test did not catch those: measured on medium-1); elimination would be
        # singular. A weak prior (sqrt-information REGULARIZATION, i.e. sigma 100 in tangent
        # units: rad, m, 1/m, s/row) on every dropped key makes it well posed. It only touches
        # eliminated variables: a key with information I changes the separator's prior by
        # about REGULARIZATION^2 / I relative (1e-7 for the test problem's I ~ 1e3).
        dims = self.values.dims()
        for k in to_eliminate:
            n = dims[k]
            linear.add(gtsam.JacobianFactor(k, np.eye(n) * REGULARIZATION, np.zeros(n),
                                            gtsam.noiseModel.Unit.Create(n)))
        ordering = gtsam.Ordering()
        for k in to_eliminate:
            ordering.push_back(k)
        # sequential, not multifrontal: on a static start (slow-1, gs) the multifrontal partial
        # elimination declared the system indeterminate although the eliminated block was
        # positive definite (min eigenvalue 1.0 with the weak prior); the sequential one, the
        # same Schur complement, succeeds
        _, remaining = linear.eliminatePartialSequential(ordering)
        # each LinearContainerFactor copies the linearization point of its own keys only
        prior = gtsam.LinearContainerFactor.ConvertLinearGraph(remaining, self.values)
        for s in consumed:
            self._drop_slot(s)
        for i in range(prior.size()):
            f = prior.at(i)
            if f is not None:
                self.add(f, self.PRIOR_TAG)
        for k in drop:
            self.values.erase(k)
        log.debug("marginalized %d keys into %d prior factors on %d separator keys",
                  len(drop), prior.size(), len(separator))
        return sorted(separator)

