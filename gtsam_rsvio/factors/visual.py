"""Reprojection factors of a landmark in inverse depth: rolling shutter (paper eq. 6, 7, 9),
global shutter and constant-velocity rolling shutter (RS-VINS-Mono style).

A landmark is anchored at its first observation: ``anchor_xy`` is that observation on the
normalized image plane (undistorted, ``p_C[:2] / p_C[2]``), and its inverse depth
``lam = 1 / p_C_a[2]`` (1/m, key ``l<j>``) is along the anchor camera's z axis. Each target
observation gives the residual (eq. 6)

    r = xy(p_C_b) - xy_meas                         (normalized plane, the paper's choice)
    r = camera.distort(xy(p_C_b)) - uv_meas         (pixels, when a camera model is given)

with ``p_C_b`` the anchor ray at depth 1/lam, moved through ``T_W_C(t_a) = T_W_B(t_a) T_B_C``
and ``T_W_C(t_b)^-1`` (eq. 5). The maths and Jacobians are in :mod:`._visual_kernel`.

Observation times (``conventions.md``): rows are raw (distorted) pixel rows, ``t_frame`` is the
image timestamp (first row) on the camera clock, in seconds from the run origin:

- ``rs``: ``t = t_frame + row * td (+ off)``, td the line delay key (s/row), eq. 6;
  its Jacobian is analytic (eq. 7, 9: rows times the time derivative of the residual);
- ``gs``: ``t = t_frame (+ off)``: the paper's "GS methods" (the line delay is ignored);
- ``cv``: the pose at ``t_frame`` moved to the row time with the frame's constant velocity
  (spline omega_B and v_W_B at t_frame) and a *known* line delay, as RS-VINS-Mono does with its
  per-frame velocity state; no line-delay key (the model cannot estimate it well).

``off`` is the optional camera-IMU time offset key, ``t_imu = t_cam + off`` (rs and gs).

Support (the control points a factor reads): a factor's keys are fixed at construction, but td
and off move the row times and can carry them across a knot. The builders take the range each
may take, ``line_delay_range_s = (lo, hi)`` and ``time_offset_range_s``, and make every control
point that supports any time in that range a key (usually one neighbour more for rows that lie
within ``row * (hi - lo)`` of a knot; keys the current times do not touch get zero blocks).

Outside that range the factor clamps and penalizes, and never raises (issue 15): with
``td_c = clip(td, lo, hi)`` and ``off_c = clip(off, off_lo, off_hi)`` (always inside the keys'
support) every row is

    e_i = e_i(td_c, off_c) + sgn(e_i) q,    q = SUPPORT_PENALTY (|td - td_c| / 1 us + |off - off_c| / 1 ms)

with ``e_i(td_c, off_c)`` the whitened (and robustified) row at the clamped times, ``sgn(0) = 1``.
The penalty is added after the robust kernel, so no kernel bounds it: 1 us/row outside the
range adds 1000 sigmas to every row (a cost of 1e6 per row; the old guard's Cauchy-wrapped
single-observation factor gave 179), a trial step there is rejected by LM and Dogleg, and a
linearization there (iSAM2, Gauss-Newton, a smoother's update) gets the clamped system plus
the penalty's gradient, ``d e_i / d td = sgn(e_i) SUPPORT_PENALTY sgn(td - td_c)`` (per 1 us; the
clamped rows no longer depend on td), which returns the next step to the range. The factor is
continuous in td and off (q = 0 at the range's ends) and its Jacobians are exact on either side.
:class:`~gtsam_rsvio.factors.base.FactorSupportError` is raised only at construction, never by
an evaluation. Keep the range wider than the line-delay bounds factor
(:func:`~gtsam_rsvio.factors.priors.line_delay_bounds_factor`).

Units: the line delay and offset keys hold ``keys.line_delay_unit_s`` s/row and
``keys.time_offset_unit_s`` s per unit (:mod:`gtsam_rsvio.keys`); the factor converts inside and
scales their Jacobian columns by the unit, so a scaled key (us/row, ms) has O(1) Hessian entries.

Stacking and robustness: ``*_track_factor`` puts all target observations of one landmark into
one factor (the stacking lever of the facts note: one factor per landmark instead of one per
observation). A gtsam robust noise model on a stacked factor would reweight all rows by the
whole factor's norm, so the track factors whiten and robustify each 2-row observation
themselves, exactly as gtsam's ``Robust`` noise model treats a one-observation factor: for
``error()`` (callback without Jacobians) each observation's error is ``sqrt(2 rho) n`` so it
contributes gtsam's robust loss ``rho``; for ``linearize()`` (with Jacobians) it is the IRLS
system ``sqrt(w) r``, ``sqrt(w) J`` that gtsam's ``Robust::WhitenSystem`` builds. A track
factor therefore gives gtsam's optimizers the same costs and linear systems as one robust
factor per observation (tested against ``cloneWithNewNoiseModel(Robust)``), at a fraction of
the keys. Its noise model is Unit (its error is already whitened). ``*_reprojection_factor``
builds the same factor for one observation (2 rows, whitened, Unit noise): a gtsam ``Robust``
noise model would bound the support penalty (Cauchy's loss grows only as a logarithm).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Sequence

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors import _visual_kernel as vk
from gtsam_rsvio.factors.base import (
    FactorSupportError,
    RobustKernel,
    SplineLayout,
    make_factor,
)
from gtsam_rsvio.keys import LINE_DELAY_KEY_UNIT_S, TIME_OFFSET_KEY_UNIT_S, KeyScheme, key_name, resolve
from gtsam_rsvio.trajectory.knots import KnotTable

DEFAULT_LINE_DELAY_RANGE_S = (0.0, 1e-4)
INFEASIBLE_ERROR = 1e6  # per row, whitened: VisualBatch's error outside the window's control points
SUPPORT_PENALTY = 1e3   # whitened sigmas per row per 1 us/row (line delay) or 1 ms (offset) outside the range

_MODES = {"rs": vk.MODE_RS, "gs": vk.MODE_GS, "cv": vk.MODE_CV}


@dataclass(frozen=True)
class Extrinsics:
    """T_B_C as plain data: ``R_B_C`` (3,3) and ``p_B_C`` (3,) m, mapping camera to body."""

    R_B_C: np.ndarray
    p_B_C: np.ndarray

    @classmethod
    def from_any(cls, T_B_C) -> "Extrinsics":
        """From an Extrinsics, a gtsam.Pose3, a 4x4 matrix or a pair (R_B_C, p_B_C)."""
        if isinstance(T_B_C, cls):
            return T_B_C
        if isinstance(T_B_C, gtsam.Pose3):
            return cls(np.array(T_B_C.rotation().matrix()), np.array(T_B_C.translation()))
        if isinstance(T_B_C, (tuple, list)) and len(T_B_C) == 2:
            R, p = T_B_C
        else:
            T = np.asarray(T_B_C, dtype=np.float64)
            if T.shape != (4, 4):
                raise ConfigError(f"T_B_C must be a Pose3, a 4x4 matrix or (R, p); got shape {T.shape}")
            R, p = T[:3, :3], T[:3, 3]
        R = np.ascontiguousarray(R, dtype=np.float64)
        p = np.ascontiguousarray(p, dtype=np.float64).reshape(3)
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ConfigError("R_B_C is not a rotation matrix")
        return cls(R, p)


@dataclass(frozen=True)
class Track:
    """All observations of one landmark, as plain data.

    anchor: the first observation (``anchor_t_frame_s`` image timestamp, s; ``anchor_xy`` on the
    normalized plane; ``anchor_row_px`` its raw pixel row). targets: ``t_frame_s`` (M,) image
    timestamps, ``meas`` (M,2) normalized xy (or raw pixels uv when the factor has a camera),
    ``row_px`` (M,) raw pixel rows.
    """

    anchor_t_frame_s: float
    anchor_xy: np.ndarray
    anchor_row_px: float
    t_frame_s: np.ndarray
    meas: np.ndarray
    row_px: np.ndarray

    def __post_init__(self):
        for name, shape in (("anchor_xy", (2,)),):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != shape:
                raise ConfigError(f"Track.{name} must have shape {shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        t = np.atleast_1d(np.asarray(self.t_frame_s, dtype=np.float64))
        z = np.asarray(self.meas, dtype=np.float64).reshape(-1, 2)
        rows = np.atleast_1d(np.asarray(self.row_px, dtype=np.float64))
        if not (t.ndim == 1 and len(t) >= 1 and z.shape == (len(t), 2) and rows.shape == t.shape):
            raise ConfigError(
                f"Track targets need matching t_frame_s (M,), meas (M,2), row_px (M,); got "
                f"{t.shape}, {np.shape(self.meas)}, {rows.shape}"
            )
        allv = np.concatenate([t, z.ravel(), rows, self.anchor_xy, [self.anchor_t_frame_s, self.anchor_row_px]])
        if not np.isfinite(allv).all():
            raise ConfigError("Track contains NaN or inf")
        if (rows < 0).any() or self.anchor_row_px < 0:
            raise ConfigError("Track rows must be >= 0 (raw pixel rows)")
        object.__setattr__(self, "t_frame_s", t)
        object.__setattr__(self, "meas", z)
        object.__setattr__(self, "row_px", rows)
        object.__setattr__(self, "anchor_t_frame_s", float(self.anchor_t_frame_s))
        object.__setattr__(self, "anchor_row_px", float(self.anchor_row_px))

    @property
    def size(self) -> int:
        return len(self.t_frame_s)


@dataclass
class _TrackData:
    """Everything a track callback needs (plain arrays, preallocated buffers)."""

    mode: int
    rot_slots: list              # (key, range position) of each rotation key
    pos_slots: list              # (key, range position) of each position key
    compact: np.ndarray          # range position -> key position (-1: not a key)
    n_keys: int                  # number of control points that are keys
    lam_key: int
    td_key: int | None
    off_key: int | None
    g0: int
    R_buf: np.ndarray
    p_buf: np.ndarray
    t_frame: np.ndarray
    rows: np.ndarray
    f_a: np.ndarray
    meas: np.ndarray
    R_BC: np.ndarray
    p_BC: np.ndarray
    knots: KnotTable             # the knots of control points g0 .. g0 + Kr - 1
    td_known: float
    td_unit: float               # s/row per unit of the line-delay key
    off_unit: float              # s per unit of the time-offset key
    td_box: tuple                # (lo, hi) s/row: the range the keys support
    off_box: tuple               # (lo, hi) s
    camera: object
    whiten: bool
    sigma: float
    robust_code: int
    robust_k: float
    col_slots: list = field(default_factory=list)  # (H slot, column of J_col)


def _support(layout: SplineLayout, t_lo: np.ndarray, t_hi: np.ndarray) -> list[int]:
    """Sorted global indices of all control points supporting some time in [t_lo, t_hi]."""
    i_lo = layout.first_cp(t_lo)
    i_hi = layout.first_cp(t_hi)
    cps: set[int] = set()
    for a, b in zip(i_lo, i_hi):
        cps.update(range(int(a), int(b) + 4))
    return sorted(cps)


def _clamp(x: float, box: tuple) -> float:
    return min(max(x, box[0]), box[1])


def _track_error(d: _TrackData, this, values, H):
    R_buf, p_buf = d.R_buf, d.p_buf
    for key, j in d.rot_slots:
        R_buf[j] = values.atRot3(key).matrix()
    for key, j in d.pos_slots:
        p_buf[j] = values.atPoint3(key)
    lam = values.atDouble(d.lam_key)
    td = values.atDouble(d.td_key) * d.td_unit if d.td_key is not None else 0.0
    off = values.atDouble(d.off_key) * d.off_unit if d.off_key is not None else 0.0
    # clamp into the range the keys support (module docstring): never wrong control points
    td_c = _clamp(td, d.td_box) if d.td_key is not None else td
    off_c = _clamp(off, d.off_box) if d.off_key is not None else off
    want = H is not None
    finish = d.camera is None
    status, xy, J_cp, J_col, e = vk.project_track(
        R_buf, p_buf, d.compact, d.n_keys, d.g0, d.knots.knots_s, d.knots.first_knot, d.knots.Mc,
        d.knots.dt_s, d.t_frame, d.rows, td_c, off_c,
        d.mode, d.td_known, d.f_a, lam, d.R_BC, d.p_BC, want, d.meas, finish, d.whiten, d.sigma,
        d.robust_code, d.robust_k)
    if status >= 0:  # internal invariant: the builder made keys for every clamped time
        raise FactorSupportError(
            f"reprojection factor of {key_name(d.lam_key)}: observation time at line delay {td_c!r} s/row "
            f"and offset {off_c!r} s lies outside the keys built for range {d.td_box}, {d.off_box}")
    if not finish:
        res = d.camera.distort(xy) - d.meas
        if want:
            Jd = np.ascontiguousarray(d.camera.distort_jacobian(xy), dtype=np.float64)
            vk.apply_pixel(Jd, J_cp, J_col)
        if d.whiten:
            e = vk.robust_rows(np.ascontiguousarray(res, dtype=np.float64), d.sigma, d.robust_code,
                               d.robust_k, J_cp, J_col, want)
        else:
            e = res.reshape(-1)
    ex_td = (td - td_c) / LINE_DELAY_KEY_UNIT_S   # us/row outside the range
    ex_off = (off - off_c) / TIME_OFFSET_KEY_UNIT_S  # ms outside the range
    q = SUPPORT_PENALTY * (abs(ex_td) + abs(ex_off))
    sgn = np.where(e >= 0.0, 1.0, -1.0) if q > 0.0 else None
    if q > 0.0:
        e = e + sgn * q
    if want:
        for s in range(2 * d.n_keys):
            H[s] = J_cp[s]
        # time columns: d/d(key) = d/d(seconds) * unit; a clamped time no longer moves the rows,
        # the penalty does (d q / d key = SUPPORT_PENALTY sgn(excess) unit / 1 us or 1 ms)
        for c, ex, unit, ref in ((1, ex_td, d.td_unit, LINE_DELAY_KEY_UNIT_S),
                                 (2, ex_off, d.off_unit, TIME_OFFSET_KEY_UNIT_S)):
            J_col[:, c] *= 0.0 if ex != 0.0 else unit
            if ex != 0.0:
                J_col[:, c] += sgn * (SUPPORT_PENALTY * np.sign(ex) * unit / ref)
        for s, c in d.col_slots:
            H[s] = np.ascontiguousarray(J_col[:, c:c + 1])
    return e


def _build(
    mode: str,
    layout: SplineLayout,
    T_B_C,
    lam_key: int,
    track: Track,
    sigma: float,
    robust: RobustKernel | None,
    camera,
    td_key: int | None,
    off_key: int | None,
    line_delay_range_s: Sequence[float],
    time_offset_range_s: Sequence[float],
    td_known_s: float,
    stacked: bool,
    validate: bool | None,
    keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    code = _MODES[mode]
    ks = resolve(keys)
    ext = Extrinsics.from_any(T_B_C)
    if camera is not None and not (hasattr(camera, "distort") and hasattr(camera, "distort_jacobian")):
        raise ConfigError("camera must provide distort(xy) and distort_jacobian(xy)")
    if not (sigma > 0 and np.isfinite(sigma)):
        raise ConfigError(f"sigma must be positive and finite, got {sigma!r}")
    td_lo, td_hi = (float(x) for x in line_delay_range_s)
    off_lo, off_hi = (float(x) for x in time_offset_range_s)
    if td_lo > td_hi or off_lo > off_hi:
        raise ConfigError(f"ranges must be (lo, hi) with lo <= hi: {line_delay_range_s}, {time_offset_range_s}")
    if off_key is None:
        off_lo = off_hi = 0.0
    t_frame = np.concatenate([[track.anchor_t_frame_s], track.t_frame_s])
    rows = np.concatenate([[track.anchor_row_px], track.row_px])
    if code == vk.MODE_RS:
        t_lo = t_frame + off_lo + rows * td_lo
        t_hi = t_frame + off_hi + rows * td_hi
    else:
        t_lo = t_frame + off_lo
        t_hi = t_frame + off_hi
    cps = _support(layout, t_lo, t_hi)
    g0 = cps[0]
    Kr = cps[-1] - g0 + 1
    compact = np.full(Kr, -1, dtype=np.int64)
    slot_of = [k - g0 for k in cps]
    compact[slot_of] = np.arange(len(cps))
    rot_keys = [ks.rot_key(k) for k in cps]
    pos_keys = [ks.pos_key(k) for k in cps]
    keys = rot_keys + pos_keys + [lam_key]
    dims = [3] * (2 * len(cps)) + [1]
    col_slots = [(len(keys) - 1, 0)]
    if code == vk.MODE_RS:
        if td_key is None:
            td_key = ks.line_delay_key()
        keys.append(td_key)
        dims.append(1)
        col_slots.append((len(keys) - 1, 1))
    if off_key is not None:
        if code == vk.MODE_CV:
            raise ConfigError("the constant-velocity model does not support a time-offset key")
        keys.append(off_key)
        dims.append(1)
        col_slots.append((len(keys) - 1, 2))
    M = track.size
    data = _TrackData(
        mode=code, rot_slots=list(zip(rot_keys, slot_of)), pos_slots=list(zip(pos_keys, slot_of)),
        compact=compact, n_keys=len(cps), lam_key=lam_key,
        td_key=td_key if code == vk.MODE_RS else None, off_key=off_key, g0=g0,
        R_buf=np.tile(np.eye(3), (Kr, 1, 1)), p_buf=np.zeros((Kr, 3)),
        t_frame=np.ascontiguousarray(t_frame), rows=np.ascontiguousarray(rows),
        f_a=np.array([track.anchor_xy[0], track.anchor_xy[1], 1.0]),
        meas=np.ascontiguousarray(track.meas), R_BC=ext.R_B_C, p_BC=ext.p_B_C,
        knots=layout.table(g0, g0 + Kr - 1), td_known=float(td_known_s),
        td_unit=float(ks.line_delay_unit_s), off_unit=float(ks.time_offset_unit_s),
        td_box=(td_lo, td_hi), off_box=(off_lo, off_hi), camera=camera,
        whiten=True, sigma=float(sigma), robust_code=0 if robust is None else robust.code,
        robust_k=1.0 if robust is None else float(robust.k), col_slots=col_slots,
    )
    if not stacked and M != 1:
        raise ConfigError(f"a single-observation factor takes a track with 1 target, got {M}")
    # whitened and robustified inside, per observation (module docstring): Unit noise
    noise = gtsam.noiseModel.Unit.Create(2 * M)
    return make_factor(noise, keys, partial(_track_error, data), dims, f"{mode} reprojection", validate)


def _single(track_or_none, anchor, target):
    if track_or_none is not None:
        return track_or_none
    (ta, xya, rowa), (tb, zb, rowb) = anchor, target
    return Track(ta, np.asarray(xya), rowa, np.array([tb]), np.asarray(zb).reshape(1, 2), np.array([rowb]))


def rs_track_factor(
    layout: SplineLayout, T_B_C, lam_key: int, track: Track, sigma: float,
    robust: RobustKernel | None = None, camera=None, td_key: int | None = None,
    off_key: int | None = None, line_delay_range_s=DEFAULT_LINE_DELAY_RANGE_S,
    time_offset_range_s=(0.0, 0.0), validate: bool | None = None, keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    """Rolling-shutter reprojection of all observations of one landmark (eq. 6, 7, 9).

    Keys: rotation control points (Rot3) then position control points (Point3) of ``keys``
    (:class:`~gtsam_rsvio.keys.KeyScheme`, default ``r<k>``/``p<k>``) supporting every row time
    for td in ``line_delay_range_s`` (s/row) and off in ``time_offset_range_s`` (s), the inverse
    depth ``lam_key`` (double, 1/m), the line delay ``td_key`` (double, in units of
    ``keys.line_delay_unit_s`` s/row; default ``keys.line_delay_key()``) and optionally the time
    offset ``off_key`` (double, in units of ``keys.time_offset_unit_s`` s). ``sigma`` is in
    normalized-plane units (or pixels with ``camera``); the error is whitened and per-observation
    robust, clamped and penalized outside the ranges (module docstring), 2M rows.
    """
    return _build("rs", layout, T_B_C, lam_key, track, sigma, robust, camera, td_key, off_key,
                  line_delay_range_s, time_offset_range_s, 0.0, True, validate, keys)


def gs_track_factor(
    layout: SplineLayout, T_B_C, lam_key: int, track: Track, sigma: float,
    robust: RobustKernel | None = None, camera=None, off_key: int | None = None,
    time_offset_range_s=(0.0, 0.0), validate: bool | None = None, keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    """Global-shutter reprojection of one landmark's track: every row at ``t_frame (+ off)``."""
    return _build("gs", layout, T_B_C, lam_key, track, sigma, robust, camera, None, off_key,
                  (0.0, 0.0), time_offset_range_s, 0.0, True, validate, keys)


def cv_track_factor(
    layout: SplineLayout, T_B_C, lam_key: int, track: Track, sigma: float, line_delay_s: float,
    robust: RobustKernel | None = None, camera=None, validate: bool | None = None,
    keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    """Constant-velocity rolling-shutter reprojection (RS-VINS-Mono style) with a known line
    delay: the row pose is the frame pose moved by the frame's velocity for ``row * line_delay_s``."""
    return _build("cv", layout, T_B_C, lam_key, track, sigma, robust, camera, None, None,
                  (0.0, 0.0), (0.0, 0.0), line_delay_s, True, validate, keys)


def rs_reprojection_factor(
    layout: SplineLayout, T_B_C, lam_key: int, anchor, target, sigma: float,
    robust: RobustKernel | None = None, camera=None, td_key: int | None = None,
    off_key: int | None = None, line_delay_range_s=DEFAULT_LINE_DELAY_RANGE_S,
    time_offset_range_s=(0.0, 0.0), validate: bool | None = None, keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    """One rolling-shutter observation (eq. 6): 2 rows, whitened by ``sigma`` and robustified
    inside (Unit noise model: a gtsam ``Robust`` model would bound the support penalty), as a
    one-target :func:`rs_track_factor`.

    ``anchor = (t_frame_s, xy_norm (2,), row_px)``, ``target = (t_frame_s, meas (2,), row_px)``.
    """
    return _build("rs", layout, T_B_C, lam_key, _single(None, anchor, target), sigma, robust, camera,
                  td_key, off_key, line_delay_range_s, time_offset_range_s, 0.0, False, validate, keys)


def gs_reprojection_factor(
    layout: SplineLayout, T_B_C, lam_key: int, anchor, target, sigma: float,
    robust: RobustKernel | None = None, camera=None, off_key: int | None = None,
    time_offset_range_s=(0.0, 0.0), validate: bool | None = None, keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    """One global-shutter observation (rows ignored), as :func:`rs_reprojection_factor`."""
    return _build("gs", layout, T_B_C, lam_key, _single(None, anchor, target), sigma, robust, camera,
                  None, off_key, (0.0, 0.0), time_offset_range_s, 0.0, False, validate, keys)


def cv_reprojection_factor(
    layout: SplineLayout, T_B_C, lam_key: int, anchor, target, sigma: float, line_delay_s: float,
    robust: RobustKernel | None = None, camera=None, validate: bool | None = None,
    keys: KeyScheme | None = None,
) -> gtsam.CustomFactor:
    """One constant-velocity rolling-shutter observation, as :func:`cv_track_factor`."""
    return _build("cv", layout, T_B_C, lam_key, _single(None, anchor, target), sigma, robust, camera,
                  None, None, (0.0, 0.0), (0.0, 0.0), line_delay_s, False, validate, keys)
