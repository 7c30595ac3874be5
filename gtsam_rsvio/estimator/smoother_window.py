"""The Ctrl-VIO window solved on gtsam's own fixed-lag smoother (``run --backend gtsam``).

:class:`SmootherWindow` offers the interface :class:`~gtsam_rsvio.estimator.ctrl_vio.CtrlVio`
uses on :class:`~gtsam_rsvio.estimator.window.FactorWindow` (``values``, ``batch``, ``add``,
``add_all``, ``remove_tag``, ``remove``, ``optimize``, ``marginalize``, ``observation_chi2``,
``marginal_covariance``), so the estimator's factors, keyframe policy, both marginalization
strategies and landmark re-anchoring are unchanged; only who solves and who marginalizes
differs. Here gtsam does both: every ``optimize`` is one ``smoother.update`` (Levenberg-Marquardt
over the window inside ``BatchFixedLagSmoother``), and the smoother turns the factors of the
keys it drops into ``LinearContainerFactor`` priors itself.

Synchronisation. The estimator edits ``values`` and the visual batch directly between solves.
``values`` is a :class:`gtsam.Values` that records erasures; at each ``optimize`` the window
sends the smoother what changed since the last one: new keys (``newTheta``, stamped with the
update counter), factors added and removed by tag (``factorsToRemove`` by smoother slot), one
track factor per landmark whose track changed (the public ``factors.visual`` track factor on the
smoother's keys, :mod:`.smoother_tracks`), and the keys that left.

Keys and re-stamping. Smoother timestamps are a logical clock (the update count) with a lag of
``LAG``: nothing ages out by itself. A key leaves the smoother exactly when the window re-stamps
it ``STALE`` (far in the past) in an update: ``marginalize(keys)`` re-stamps the keyframe
policy's keys (control points, bias, anchored inverse depths), so gtsam marginalizes them after
that update's solve (``BatchFixedLagSmoother::update`` optimizes, then marginalizes; one solve
per frame, the dropped keys take part in it once more). A key the estimator erases without
marginalization (a non-keyframe's bias, a landmark taken out) has lost its factors: it is
re-stamped ``STALE`` with a weak prior and leaves without information. Every dropped key gets
the weak prior ``WEAK_PRIOR_SIGMA`` (the dense window's regularization of eliminated keys: a
key a factor lists but never reaches would make the elimination singular). Each inverse depth
also gets a prior at its triangulated value (``inverse_depth_prior_sigma``, 1 /m: nothing beside
the 1e2-1e5 of a tracked landmark, but a zero-parallax one at the window's start would leave
gtsam's Cholesky an unconstrained direction).

Internal keys (the smoother's side of the boundary, converted in one place, ``_internal``):
the key scheme ``SmootherConfig.keys`` (default :data:`~.smoother_tracks.SMOOTHER_KEYS`): the
line delay ``D0`` in us/row and the time offset ``O0`` in ms (module :mod:`.smoother_tracks`
says why), the inverse depths ``q<n>`` with n a serial (a re-anchored or re-triangulated
landmark re-enters under the same ``l<j>`` while its old inverse depth is still in the
smoother, waiting to be marginalized). Factors of the estimator on ``d0``/``o0`` (prior, soft
bounds) are wrapped by :func:`_scaled_error` (``_convert``). Everything else passes as is.

Which gtsam smoother (measured on simulated medium-1, seed 0, line delay from 0, a loaded 2-core
machine; ``benchmarks/backends.py`` has the acceptance table):

- ``IncrementalFixedLagSmoother`` (``SmootherConfig.kind="incremental"``: iSAM2 Gauss-Newton,
  per-type relinearization thresholds, relinearization every update): it cannot start the
  window. With Cholesky the first update (15 frames, 4 s run) throws "indeterminate linear
  system near r8": iSAM2 has no damping, and the first window has exactly singular directions
  (Jacobi-scaled eigenvalues 1e-16: rotations of all control points against the
  accelerometer bias while the attitude barely changes, and zero-parallax inverse depths).
  With QR it runs and diverges (a speed of 1.6e11 m/s at 0.8 s, four segments in 4 s).
- ``BatchFixedLagSmoother`` (the default, chosen): its update is Levenberg-Marquardt over the
  whole window, the same problem as the dense window; trial steps are rejected, so the window
  survives its singular start. Cholesky by default; the few updates it finds indeterminate
  (2 per initialization, measured) are finished with QR (``qr_fallbacks``), which is 5-10x
  slower per update, so QR is not the default. medium-1 8 s: keyframe APE 0.83 cm against the
  dense window's 0.28 cm (the trajectories part at 1.0-1.6 s, while the line delay is barely
  observable, by up to 6 cm, and stay 1-3 cm apart); line delay 29.67 us (dense 29.61, truth
  29.47); 0.05x against 0.34x real time. Tried and not better on the same data: the line
  delay in s/row, offset in s and inverse depth x 1e-3 with lambda 1e5 (all Hessian diagonals
  1e8-1e10, so gtsam's ``lambda I`` acts like our ``lambda diag(H)``; the units are
  ``SmootherConfig.keys``', the inverse-depth scale was a knob of the smoother's own track
  factor, which the public one has replaced): 0.82 cm; initial lambda
  1: 0.79 cm; no inverse-depth prior: 0.92 cm; marginalizing in an update of its own:
  1.07 cm; ``lambdaUpperBound`` 1e5 (gtsam's default): 1.31 cm and two re-initializations.
  Where they part: in the first frames after initialization gtsam's LM often takes no step
  (one iteration, no decrease found up to its lambda bound) while the dense LM runs its 10
  warm-up iterations (medium-1 seed 0, timing.csv); a bound of 1e9 x lambda0 with the
  balanced units still gave 1.09 cm, and QR instead of Cholesky for the first 25 updates the
  same 0.83 cm (the steps are not a Cholesky accuracy problem). 12 s acceptance rows: ``benchmarks/backends.py``
  (gtsam / dense APE 0.34-4.6x over six rows, 1.5x met on one; line delay within 0.41 us on
  five of six, +1.01 us on slow-1 seed 1).
  Speed: gtsam's LM tries ``lambdaUpperBound`` before it gives up, and a converged window
  makes every update's last iteration do so (10 trials, 60 % of the time): the bound is
  ``lambda_upper_ratio`` (10) times the initial lambda. The remaining cost is the per-landmark
  Python callbacks (about 70 us each, 2000-3000 per update) and gtsam's elimination.

gtsam facts this relies on (read in ``gtsam/nonlinear/BatchFixedLagSmoother.cpp``, 4.3):
``factorsToRemove`` only resets a slot (it is never reused), so the window compacts the
smoother (a new one from its live factors, marginal priors included) when null slots exceed
``COMPACT_FACTOR`` times the live ones; ``enforceConsistency``'s linearization-point freeze is
never filled (``linearValues_`` is empty), so the batch smoother relinearizes every key as
the dense window does; ``marginalCovariance`` is not implemented (``marginal_covariance`` here
uses ``gtsam.Marginals`` on the smoother's factors).
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Hashable, Iterable

import gtsam
import numpy as np

from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.estimator.smoother_tracks import SMOOTHER_KEYS, track_factor
from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig, SolveStats
from gtsam_rsvio.factors.visual_batch import ControlPoints, VisualBatch
from gtsam_rsvio.keys import DEFAULT_KEYS, KeyScheme, key_name, line_delay_key, pos_key, rot_key, time_offset_key
from gtsam_rsvio.trajectory.kernels import segment_from_values

log = logging.getLogger(__name__)

LAG = 1e6            # smoother lag in update counts: no key ages out by itself
STALE = -1e9         # the timestamp that makes a key marginalizable in the next update
WEAK_PRIOR_SIGMA = 100.0   # tangent units of the key (rad, m, 1/m, us/row, ms), as window.REGULARIZATION
COMPACT_FACTOR = 3.0

TD_KEY = SMOOTHER_KEYS.line_delay_key()     # D0: line delay, us/row
OFF_KEY = SMOOTHER_KEYS.time_offset_key()   # O0: time offset, ms
_CHR = {c: ord(c) for c in "rpbldo"}


@dataclass(frozen=True)
class SmootherConfig:
    """Which gtsam smoother and its settings."""

    kind: str = "batch"                    # "batch" (BatchFixedLagSmoother) or "incremental"
    # iSAM2 (incremental) only: relinearization thresholds per key type, in the internal
    # units (rad, m, 1/m, us/row, ms; bias [m/s^2, rad/s]); relinearization every update
    relinearize_threshold: dict = field(default_factory=lambda: {
        "r": 1e-3, "p": 1e-3, "b": 1e-3, "q": 1e-3, "D": 0.05, "O": 0.01})
    isam_factorization: str = "CHOLESKY"    # iSAM2: CHOLESKY or QR
    isam_iterations: int = 3               # iSAM2 updates per frame (the first carries the new factors)
    weak_prior_sigma: float = WEAK_PRIOR_SIGMA
    # the smoother's keys (module docstring): inverse depths q<serial>, line delay D0 and time
    # offset O0 in the scheme's units (us/row, ms); r/p/b as the estimator's. Its characters
    # name relinearize_threshold's entries
    keys: KeyScheme = SMOOTHER_KEYS
    # a prior on each inverse depth at its triangulated value (1/m; None: none)
    inverse_depth_prior_sigma: float | None = 1.0
    marginalize_now: bool = False          # marginalize in an update of its own (else: with the next frame's)
    lambda_initial: float | None = None    # batch LM's initial lambda (None: the SolverConfig's)
    lambda_upper_ratio: float = 10.0       # batch LM gives up at lambda_initial times this
    linear_solver: str = "MULTIFRONTAL_CHOLESKY"   # batch: QR finishes an update Cholesky cannot

    def __post_init__(self):
        if self.kind not in ("batch", "incremental"):
            raise EstimationError(f"SmootherConfig.kind must be 'batch' or 'incremental', not {self.kind!r}")
        # control points and biases pass through under the estimator's own characters
        same = (self.keys.rot, self.keys.pos, self.keys.bias) == (DEFAULT_KEYS.rot, DEFAULT_KEYS.pos, DEFAULT_KEYS.bias)
        if not same or not {self.keys.inv_depth, self.keys.line_delay, self.keys.time_offset} <= set(self.relinearize_threshold):
            raise EstimationError("SmootherConfig.keys may change the inverse-depth, line-delay and time-offset "
                                  "characters only, and relinearize_threshold must name them")


class _TrackedValues(gtsam.Values):
    """The estimator's view of the estimate (its own keys and units); records erasures."""

    def __init__(self, *args):
        super().__init__(*args)
        self.erased: set[int] = set()

    def erase(self, key):  # noqa: D102 (gtsam's erase, recorded)
        self.erased.add(int(key))
        super().erase(key)


@dataclass
class _Rec:
    """A factor as the smoother holds it, and its slot there (None until known)."""

    factor: gtsam.NonlinearFactor
    index: int | None = None


def _scaled_error(inner, user_keys, scales, this, values, H):
    small = gtsam.Values()
    for uk, ik, s in zip(user_keys, this.keys(), scales):
        _copy_value(values, ik, small, uk, 1.0 / s)
    if H is None:
        err = inner.error(small)
        e = np.zeros(inner.dim())
        e[0] = math.sqrt(2.0 * max(err, 0.0))
        return e
    jf = inner.linearize(small)
    A = jf.getA()
    col = 0
    for i, (uk, s) in enumerate(zip(user_keys, scales)):
        d = _dim_of(uk)
        H[i] = np.ascontiguousarray(A[:, col:col + d] / s)
        col += d
    return -np.asarray(jf.getb())


def _dim_of(key: int) -> int:
    c = gtsam.Symbol(key).chr()
    return {_CHR["r"]: 3, _CHR["p"]: 3, _CHR["b"]: 6}.get(c, 1)


def _copy_value(src: gtsam.Values, k_src: int, dst: gtsam.Values, k_dst: int, scale: float = 1.0) -> None:
    """Copy one value across the boundary; a scalar is multiplied by ``scale``."""
    c = gtsam.Symbol(k_src).chr()
    if c == _CHR["r"]:
        dst.insert(k_dst, src.atRot3(k_src))
    elif c == _CHR["p"]:
        dst.insertPoint3(k_dst, src.atPoint3(k_src))
    elif c == _CHR["b"]:
        dst.insert(k_dst, src.atConstantBias(k_src))
    else:
        dst.insert(k_dst, float(src.atDouble(k_src)) * scale)


def _weak_prior(key: int, values: gtsam.Values, sigma: float) -> gtsam.NonlinearFactor:
    c = gtsam.Symbol(key).chr()
    if c == _CHR["r"]:
        return gtsam.PriorFactorRot3(key, values.atRot3(key), gtsam.noiseModel.Isotropic.Sigma(3, sigma))
    if c == _CHR["p"]:
        return gtsam.PriorFactorPoint3(key, values.atPoint3(key), gtsam.noiseModel.Isotropic.Sigma(3, sigma))
    if c == _CHR["b"]:
        return gtsam.PriorFactorConstantBias(key, values.atConstantBias(key), gtsam.noiseModel.Isotropic.Sigma(6, sigma))
    return gtsam.PriorFactorDouble(key, values.atDouble(key), gtsam.noiseModel.Isotropic.Sigma(1, sigma))


class SmootherWindow:
    """FactorWindow's interface on a gtsam fixed-lag smoother (module docstring)."""

    PRIOR_TAG = ("prior",)

    def __init__(self, batch: VisualBatch | None = None, first_estimates: bool = False,
                 config: SmootherConfig = SmootherConfig()) -> None:
        self.config = config
        self.values = _TrackedValues()
        self.batch = batch
        # the batch smoother relinearizes every key; the incremental one freezes the keys of a
        # marginal prior (iSAM2's fixed variables) whatever this says
        self.first_estimates = first_estimates
        self._slots: dict[int, tuple[Hashable, gtsam.NonlinearFactor]] = {}
        self._by_tag: dict[Hashable, set[int]] = {}
        self._next = itertools.count()
        self._rec: dict[int, _Rec] = {}           # user slot -> its factor in the smoother
        self._pending: set[int] = set()           # user slots not yet sent
        self._orphans: list[gtsam.NonlinearFactor] = []   # to send untracked (consumed by a marginalization)
        self._remove: list[_Rec] = []             # to remove from the smoother
        self._vis: dict[int, tuple[_Rec, object, int]] = {}  # user l key -> (rec, track, internal key)
        self._live: dict[int, int] = {}           # user key -> internal key, for keys in the smoother
        self._drop: set[int] = set()              # internal keys to re-stamp STALE next update
        self._serial = itertools.count()
        self._clock = 0
        self._est = gtsam.Values()                # the smoother's estimate (internal keys)
        self._smoother = self._new_smoother()
        self.last_iterations = 0
        self.last_solve: SolveStats | None = None
        self.qr_fallbacks = 0          # batch updates finished with QR

    # ---- the smoother ----------------------------------------------------------------------
    def _new_smoother(self):
        if self.config.kind == "batch":
            p = gtsam.LevenbergMarquardtParams()
            p.setLinearSolverType(self.config.linear_solver)
            return gtsam.BatchFixedLagSmoother(LAG, p)
        p = gtsam.ISAM2Params()
        th = gtsam.ISAM2ThresholdMap()
        for c, v in self.config.relinearize_threshold.items():
            dim = {"r": 3, "p": 3, "b": 6}.get(c, 1)
            th.insert((c, np.full(dim, float(v))))
        p.setRelinearizeThreshold(th)
        p.relinearizeSkip = 1
        p.findUnusedFactorSlots = True
        p.setFactorization(self.config.isam_factorization)
        return gtsam.IncrementalFixedLagSmoother(LAG, p)

    # ---- content (FactorWindow's interface) -----------------------------------------------
    def add(self, factor: gtsam.NonlinearFactor, tag: Hashable) -> int:
        slot = next(self._next)
        self._slots[slot] = (tag, factor)
        self._by_tag.setdefault(tag, set()).add(slot)
        self._pending.add(slot)
        return slot

    def add_all(self, factors: Iterable[gtsam.NonlinearFactor], tag: Hashable) -> list[int]:
        return [self.add(f, tag) for f in factors]

    def _drop_slot(self, slot: int, consumed: bool = False) -> None:
        tag, f = self._slots.pop(slot)
        slots = self._by_tag[tag]
        slots.discard(slot)
        if not slots:
            del self._by_tag[tag]
        rec = self._rec.pop(slot, None)
        if slot in self._pending:
            self._pending.discard(slot)
            if consumed:  # added and consumed before it was sent: send it for the marginalization
                self._orphans.append(self._convert(f))
        elif rec is not None and not consumed:
            self._remove.append(rec)

    def remove_tag(self, tag: Hashable) -> int:
        slots = list(self._by_tag.get(tag, ()))
        for s in slots:
            self._drop_slot(s)
        return len(slots)

    def remove(self, which: Callable[[Hashable], bool]) -> int:
        drop = [s for s, (tag, _) in self._slots.items() if which(tag)]
        for s in drop:
            self._drop_slot(s)
        return len(drop)

    def insert(self, key: int, value) -> None:
        if isinstance(value, (float, gtsam.Rot3, gtsam.imuBias.ConstantBias)):
            self.values.insert(key, value)
        else:
            self.values.insert(key, gtsam.Point3(value))

    def factors(self, which: Callable[[Hashable], bool] | None = None) -> list[gtsam.NonlinearFactor]:
        return [f for tag, f in self._slots.values() if which is None or which(tag)]

    # ---- the boundary ---------------------------------------------------------------------
    def _internal(self, ukey: int) -> int:
        ks = self.config.keys
        if ukey == line_delay_key():
            return ks.line_delay_key()
        if ukey == time_offset_key():
            return ks.time_offset_key()
        if gtsam.Symbol(ukey).chr() == _CHR["l"]:
            return ks.inv_depth_key(next(self._serial))
        return ukey

    def _scale(self, ukey: int) -> float:
        # internal units per estimator key unit (the estimator's keys hold DEFAULT_KEYS' units)
        if ukey == line_delay_key():
            return DEFAULT_KEYS.line_delay_unit_s / self.config.keys.line_delay_unit_s
        if ukey == time_offset_key():
            return DEFAULT_KEYS.time_offset_unit_s / self.config.keys.time_offset_unit_s
        return 1.0

    def _convert(self, f: gtsam.NonlinearFactor) -> gtsam.NonlinearFactor:
        """A factor of the estimator in the smoother's keys (scalar calibration keys scaled)."""
        keys = [int(k) for k in f.keys()]
        if not any(k in (line_delay_key(), time_offset_key()) for k in keys):
            if any(gtsam.Symbol(k).chr() == _CHR["l"] for k in keys):
                raise EstimationError("a non-visual factor touches an inverse depth: " + ", ".join(map(key_name, keys)))
            return f
        ikeys = [self._internal(k) if k in (line_delay_key(), time_offset_key()) else k for k in keys]
        scales = [self._scale(k) for k in keys]
        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(f.dim()), ikeys,
                                  partial(_scaled_error, f, keys, scales))

    def _sync(self):
        """(newFactors, newTheta, timestamps, factorsToRemove) of what changed since the last update."""
        self._clock += 1
        T = float(self._clock)
        new_f = gtsam.NonlinearFactorGraph()
        new_v = gtsam.Values()
        stamps: dict[int, float] = {}
        sent: list[_Rec] = []
        vals = self.values
        # keys that left without marginalization: the stale generation goes with a weak prior
        for ukey in list(self._live):
            if ukey in vals.erased or not vals.exists(ukey):
                self._drop.add(self._live.pop(ukey))
        # new keys
        for ukey in vals.keys():
            if ukey in self._live:
                continue
            ikey = self._internal(ukey)
            if ikey == ukey and self._est.exists(ikey):
                raise EstimationError(f"key {key_name(ukey)} re-entered the window while still in the smoother")
            _copy_value(vals, ukey, new_v, ikey, self._scale(ukey))
            stamps[ikey] = T
            if gtsam.Symbol(ikey).chr() == ord(self.config.keys.inv_depth) and self.config.inverse_depth_prior_sigma is not None:
                new_f.add(_weak_prior(ikey, new_v, self.config.inverse_depth_prior_sigma))
            self._live[ukey] = ikey
        vals.erased.clear()
        # visual tracks: one factor per landmark, rebuilt when its track or its key changed
        tracks = self.batch.tracks() if self.batch is not None else {}
        for lam, (rec, tr, ikey) in list(self._vis.items()):
            if tracks.get(lam) is not tr or self._live.get(lam) != ikey:
                self._remove.append(rec)
                del self._vis[lam]
        for lam, tr in tracks.items():
            if lam in self._vis:
                continue
            ikey = self._live.get(lam)
            if ikey is None:
                raise EstimationError(f"track of {key_name(lam)} without its inverse depth in the window")
            rec = _Rec(track_factor(self.batch, ikey, tr, self.config.keys))
            self._vis[lam] = (rec, tr, ikey)
            new_f.add(rec.factor)
            sent.append(rec)
        # factors added by tag
        for slot in sorted(self._pending):
            rec = _Rec(self._convert(self._slots[slot][1]))
            self._rec[slot] = rec
            new_f.add(rec.factor)
            sent.append(rec)
        self._pending.clear()
        for f in self._orphans:
            new_f.add(f)
        self._orphans = []
        # keys leaving: weak prior (keeps the elimination well posed), stamped stale
        for ikey in self._drop:
            new_f.add(_weak_prior(ikey, self._est, self.config.weak_prior_sigma))
            stamps[ikey] = STALE
        self._drop = set()
        remove = [r.index for r in self._remove if r.index is not None]
        self._remove = []
        return new_f, new_v, stamps, remove, sent

    def _live_recs(self):
        yield from self._rec.values()
        for rec, _, _ in self._vis.values():
            yield rec

    def _update(self, new_f, new_v, stamps, remove, sent):
        sm = self._smoother
        if self.config.kind == "batch":
            g = sm.getFactors()
            n_null = sum(1 for i in range(g.size()) if g.at(i) is None) if g.size() > 2000 else 0
            if n_null > COMPACT_FACTOR * (g.size() - n_null) + 1000:
                # gtsam never reuses a removed factor's slot: start a smoother from the live ones
                removed = set(remove)
                old_f = [g.at(i) for i in range(g.size()) if g.at(i) is not None and i not in removed]
                theta = sm.calculateEstimate()
                old_stamps = {int(k): float(t) for k, t in sm.timestamps().items()}
                self._smoother = sm = self._new_smoother()
                full = gtsam.NonlinearFactorGraph()
                for f in old_f:
                    full.add(f)
                for i in range(new_f.size()):
                    full.add(new_f.at(i))
                theta.insert(new_v)
                old_stamps.update(stamps)
                new_f, new_v, stamps, remove = full, theta, old_stamps, []
                for r in self._live_recs():
                    r.index = None
                sent = list(self._live_recs())
        try:
            res = sm.update(new_f, new_v, stamps, remove)
        except RuntimeError as err:
            if self.config.kind != "batch" or self.config.linear_solver == "MULTIFRONTAL_QR":
                raise EstimationError(f"gtsam {self.config.kind} smoother update failed: {err}") from err
            # Cholesky met a (numerically) indeterminate system: gtsam's LM damps with lambda I,
            # which is below round-off beside the IMU's 1e9-1e12 Hessian entries, and the batch
            # smoother's LM loop does not catch the exception. The update had inserted and removed
            # its factors and keys before its solve, so the same update is finished with QR.
            self.qr_fallbacks += 1
            p = sm.params()
            p.setLinearSolverType("MULTIFRONTAL_QR")
            try:
                res = sm.update()
            except RuntimeError as err2:
                raise EstimationError(f"gtsam batch smoother update failed (QR too): {err2}") from err2
            finally:
                p.setLinearSolverType(self.config.linear_solver)
        its = res.getIterations()
        self._last_res = res
        if self.config.kind == "incremental":
            idx = list(sm.getISAM2Result().getNewFactorsIndices())
            by_id = {id(r.factor): r for r in sent}
            for j, i in enumerate(idx):
                r = by_id.get(id(new_f.at(j)))
                if r is not None:
                    r.index = int(i)
            for _ in range(self.config.isam_iterations - 1):
                sm.update()
            its = self.config.isam_iterations
        else:
            want = {id(r.factor): r for r in sent}
            g = sm.getFactors()
            for i in range(g.size()):
                f = g.at(i)
                if f is not None:
                    r = want.pop(id(f), None)
                    if r is not None:
                        r.index = i
                        if not want:
                            break
        self._est = sm.calculateEstimate()
        return its, res.getError()

    def _read_estimate(self) -> None:
        """The estimator's values from the smoother's estimate (its keys and units)."""
        est = self._est
        out = _TrackedValues()
        for ukey, ikey in self._live.items():
            _copy_value(est, ikey, out, ukey, 1.0 / self._scale(ukey))
        self.values = out

    # ---- solve --------------------------------------------------------------------------
    def optimize(self, config: SolverConfig = SolverConfig()) -> tuple[float, float, int]:
        """One smoother update with everything that changed; returns (NaN, final error,
        iterations). The initial error is not computed (it would cost a full evaluation).

        Batch: LM with ``config``'s iteration limit, tolerances and initial lambda (gtsam's
        damping ``lambda I``; ``diagonal_damping`` and ``optimizer`` do not apply).
        Incremental: ``SmootherConfig.isam_iterations`` iSAM2 updates.
        """
        if self.config.kind == "batch":
            p = self._smoother.params()
            p.setMaxIterations(int(config.max_iterations))
            p.setRelativeErrorTol(float(config.relative_error_tol))
            p.setAbsoluteErrorTol(float(config.absolute_error_tol))
            lam0 = float(config.lambda_initial if self.config.lambda_initial is None else self.config.lambda_initial)
            p.setlambdaInitial(lam0)
            # gtsam's batch LM tries up to lambdaUpperBound before giving up; at a converged
            # window every last iteration ramps lambda there (10 trials from 1e-4 to 1e5, each
            # an elimination and a full error evaluation: 60 % of an update's time, measured)
            p.setlambdaUpperBound(lam0 * self.config.lambda_upper_ratio)
        new_f, new_v, stamps, remove, sent = self._sync()
        its, err = self._update(new_f, new_v, stamps, remove, sent)
        self.last_iterations = its
        # a deadline (SolverConfig.deadline, run --realtime) is not honoured: one gtsam update
        # cannot be cut short between its LM iterations
        self.last_solve = SolveStats(max(int(its), 1), False, time.perf_counter())
        self._read_estimate()
        if config.verbose:
            log.info("smoother (%s): error %.6g in %d iterations", self.config.kind, err, its)
        return float("nan"), float(err), int(its)

    # ---- marginalization ---------------------------------------------------------------
    def marginalize(self, keys_to_drop: Iterable[int], tracks: Iterable[int] = (),
                    process_noise: dict[int, float] | None = None) -> list[int]:
        """Hand ``keys_to_drop`` to gtsam for marginalization in the next update
        (``process_noise`` is not applied: gtsam's smoother forms its prior itself).

        They leave the estimator's view now: every factor touching them leaves its tag (the
        smoother consumes it into its marginal prior), the tracks of dropped inverse depths
        leave the batch. Returns [] (the separator is gtsam's business)."""
        drop = [int(k) for k in keys_to_drop]
        drop_set = set(drop)
        for k in drop:
            if not self.values.exists(k):
                raise EstimationError(f"cannot marginalize {key_name(k)}: not in the window")
        for s in [s for s, (_, f) in self._slots.items() if drop_set.intersection(int(k) for k in f.keys())]:
            self._drop_slot(s, consumed=True)
        if self.batch is not None:
            named = {int(k) for k in tracks} | {k for k in drop if k in self.batch}
            for lam in named:
                if lam not in drop_set:
                    raise EstimationError(f"a consumed track's inverse depth must be marginalized too: {key_name(lam)}")
                self.batch.remove(lam)
                self._vis.pop(lam, None)   # consumed by gtsam's marginalization
            cps = {gtsam.Symbol(k).index() for k in drop if gtsam.Symbol(k).chr() == _CHR["r"]}
            for lam, (rec, tr, _) in self._vis.items():
                if self.batch.track(lam) is not tr:
                    continue  # replaced or gone: the next update removes it before marginalizing
                if cps and any(gtsam.Symbol(k).chr() == _CHR["r"] and gtsam.Symbol(k).index() in cps
                               for k in rec.factor.keys()):
                    raise EstimationError(f"track of {key_name(lam)} uses a marginalized control point")
        for k in drop:
            ikey = self._live.pop(k, None)
            gtsam.Values.erase(self.values, k)
            if ikey is not None:
                self._drop.add(ikey)
        if self.config.marginalize_now:
            # one more update now (one LM iteration at the solved estimate), which gtsam ends by
            # marginalizing: the prior is formed where the dense window forms it
            self.optimize(SolverConfig(max_iterations=1, relative_error_tol=1.0))
        return []

    # ---- queries --------------------------------------------------------------------------
    def control_points(self, values: gtsam.Values) -> ControlPoints:
        cps = sorted(gtsam.Symbol(k).index() for k in values.keys() if gtsam.Symbol(k).chr() == _CHR["r"])
        K = len(cps)
        R, p = segment_from_values(values, [rot_key(k) for k in cps], [pos_key(k) for k in cps])
        if cps and cps[-1] - cps[0] + 1 != K:
            raise EstimationError(f"control points of the window are not contiguous: {cps[0]}..{cps[-1]}")
        neg = np.full(K, -1, dtype=np.int64)
        return ControlPoints(cps[0] if K else 0, R, p, neg, neg.copy(), -1, -1)

    def observation_chi2(self) -> dict[int, np.ndarray]:
        if self.batch is None or not len(self.batch):
            return {}
        return self.batch.observation_chi2(self.values, self.control_points(self.values))

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """The smoother's factors (internal keys), marginal priors included."""
        g = self._smoother.getFactors()
        out = gtsam.NonlinearFactorGraph()
        for i in range(g.size()):
            if g.at(i) is not None:
                out.add(g.at(i))
        return out

    def marginal_covariance(self, keys: list[int]) -> np.ndarray | None:
        """Joint marginal covariance of the scalar keys (line delay, time offset; s^2) from
        ``gtsam.Marginals`` on the smoother's factors at its estimate; None if not available."""
        if any(k not in self._live for k in keys):
            return None
        ik = [self._live[k] for k in keys]
        if any(_dim_of(k) != 1 for k in keys):
            return None
        try:
            m = gtsam.Marginals(self.graph(), self._est)
            C = m.jointMarginalCovariance(ik).fullMatrix()
        except RuntimeError:
            return None
        s = np.array([1.0 / self._scale(k) for k in keys])
        C = C * s[:, None] * s[None, :]
        return 0.5 * (C + C.T) if np.isfinite(C).all() else None


BACKENDS = ("dense", "gtsam")


def make_window(backend: str, first_estimates: bool = False):
    """The estimator's window for ``EstimatorConfig.backend``: ``"dense"`` our LM and Schur
    complement (:class:`~gtsam_rsvio.estimator.window.FactorWindow`), ``"gtsam"`` gtsam's
    ``BatchFixedLagSmoother`` (:class:`SmootherWindow`)."""
    if backend == "dense":
        return FactorWindow(first_estimates=first_estimates)
    if backend == "gtsam":
        return SmootherWindow(first_estimates=first_estimates)
    raise EstimationError(f"backend must be one of {BACKENDS}, not {backend!r}")
