"""Landmark-track factors for gtsam's fixed-lag smoothers: scaled calibration keys, no raising.

One ``gtsam.CustomFactor`` per landmark holds all of its target observations (paper eq. 6, 7,
9; the stacking and per-observation robust whitening of :mod:`gtsam_rsvio.factors.visual`,
whose compiled kernel :func:`~gtsam_rsvio.factors._visual_kernel.project_track` it calls). Two
things differ, both for an optimizer that runs inside gtsam rather than our own loop:

Scaling. The line delay key holds microseconds per row and the time offset key milliseconds:

    td_s = 1e-6 * td_us,   off_s = 1e-3 * off_ms,
    d r / d td_us = 1e-6 d r / d td_s,   d r / d off_ms = 1e-3 d r / d off_s.

In s/row the line delay's Hessian diagonal is about 1e12 (the issue 15 measurement) beside
O(1e3-1e8) for rotations and positions: gtsam's LM damping ``lambda I`` never damps it, iSAM2's
relinearization threshold never fires for it, and the Schur complements of a Cholesky
elimination cancel in its column. In us/row it is O(1-10) on a window.

Feasibility. A factor's control points are fixed at construction (the support of every row time
for td and off within their ranges). A line delay or offset beyond its range is clamped for the
evaluation, ``td_eval = clip(td, lo, hi)``, and its Jacobian column is then zero (the clamped
function's derivative); the soft bounds factors of the window pull it back. The residual never
needs a control point the factor lacks, so neither ``error()`` nor ``linearize()`` raises inside
``smoother.update`` (an exception there leaves gtsam's smoothers unusable, issue 15). Should the
support still be missed (it cannot with the clamp), the factor returns ``INFEASIBLE_ERROR`` per
row with zero Jacobians instead of raising.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np

from gtsam_rsvio.factors import _visual_kernel as vk
from gtsam_rsvio.factors.visual import INFEASIBLE_ERROR, Extrinsics, Track
from gtsam_rsvio.keys import pos_key, rot_key

TD_US_PER_S = 1e6      # line delay key unit: us/row
OFF_MS_PER_S = 1e3     # time offset key unit: ms

_MODES = {"rs": vk.MODE_RS, "gs": vk.MODE_GS, "cv": vk.MODE_CV}


@dataclass
class _Data:
    mode: int
    rot_keys: list
    pos_keys: list
    slot_of: list            # range position of each control-point key
    compact: np.ndarray
    n_keys: int
    lam_key: int
    td_key: int | None       # us/row
    off_key: int | None      # ms
    td_range_s: tuple
    scales: tuple            # internal units per (1/m, s/row, s) of the inverse depth, td, off
    off_range_s: tuple
    g0: int
    R_buf: np.ndarray
    p_buf: np.ndarray
    t_frame: np.ndarray
    rows: np.ndarray
    f_a: np.ndarray
    meas: np.ndarray
    R_BC: np.ndarray
    p_BC: np.ndarray
    dt: float
    t_origin: float
    td_known: float
    sigma: float
    robust_code: int
    robust_k: float


def _error(d: _Data, this, values, H):
    for key, j in zip(d.rot_keys, d.slot_of):
        d.R_buf[j] = values.atRot3(key).matrix()
    for key, j in zip(d.pos_keys, d.slot_of):
        d.p_buf[j] = values.atPoint3(key)
    s_lam, s_td, s_off = d.scales
    lam = values.atDouble(d.lam_key) / s_lam
    td_s = off_s = 0.0
    td_free = off_free = True
    if d.td_key is not None:
        raw = values.atDouble(d.td_key) / s_td
        td_s = min(max(raw, d.td_range_s[0]), d.td_range_s[1])
        td_free = td_s == raw
    if d.off_key is not None:
        raw = values.atDouble(d.off_key) / s_off
        off_s = min(max(raw, d.off_range_s[0]), d.off_range_s[1])
        off_free = off_s == raw
    want = H is not None
    status, _, J_cp, J_col, e = vk.project_track(
        d.R_buf, d.p_buf, d.compact, d.n_keys, d.g0, d.dt, d.t_origin, d.t_frame, d.rows, td_s, off_s,
        d.mode, d.td_known, d.f_a, lam, d.R_BC, d.p_BC, want, d.meas, True, True, d.sigma,
        d.robust_code, d.robust_k)
    rows = 2 * (d.t_frame.shape[0] - 1)
    if status >= 0:  # unreachable with the clamp; never raise inside an optimizer's update
        e = np.full(rows, INFEASIBLE_ERROR)
        J_cp = np.zeros((2 * d.n_keys, rows, 3))
        J_col = np.zeros((rows, 3))
    if want:
        for s in range(2 * d.n_keys):
            H[s] = J_cp[s]
        s = 2 * d.n_keys
        H[s] = np.ascontiguousarray(J_col[:, 0:1] / s_lam)
        if d.td_key is not None:
            s += 1
            H[s] = J_col[:, 1:2] / s_td if td_free else np.zeros((rows, 1))
        if d.off_key is not None:
            s += 1
            H[s] = J_col[:, 2:3] / s_off if off_free else np.zeros((rows, 1))
    return e


def scaled_track_factor(mode: str, layout, extrinsics: Extrinsics, lam_key: int, track: Track, sigma: float,
                        robust, td_key_us: int | None, td_range_s: tuple, off_key_ms: int | None,
                        off_range_s: tuple, td_known_s: float = 0.0,
                        scales: tuple = (1.0, TD_US_PER_S, OFF_MS_PER_S)) -> gtsam.CustomFactor:
    """The track factor of one landmark with the line delay key in us/row and the offset in ms.

    Keys: rotation control points (Rot3), position control points (Point3) supporting every row
    time for td in ``td_range_s`` and off in ``off_range_s`` (seconds), the inverse depth
    ``lam_key`` (1/m), ``td_key_us`` (mode rs only) and ``off_key_ms`` (rs, gs; None: no offset).
    Error: 2M whitened, per-observation robust rows (as ``factors.visual.rs_track_factor``).
    """
    code = _MODES[mode]
    td_key = td_key_us if code == vk.MODE_RS else None
    if code == vk.MODE_CV:
        off_key_ms = None
    td_lo, td_hi = (float(x) for x in (td_range_s if td_key is not None else (0.0, 0.0)))
    off_lo, off_hi = (float(x) for x in (off_range_s if off_key_ms is not None else (0.0, 0.0)))
    t_frame = np.concatenate([[track.anchor_t_frame_s], track.t_frame_s])
    rows = np.concatenate([[track.anchor_row_px], track.row_px])
    if td_key is not None:
        t_lo, t_hi = t_frame + off_lo + rows * td_lo, t_frame + off_hi + rows * td_hi
    else:
        t_lo, t_hi = t_frame + off_lo, t_frame + off_hi
    i_lo, i_hi = layout.first_cp(t_lo), layout.first_cp(t_hi)
    cps = sorted({k for a, b in zip(i_lo, i_hi) for k in range(int(a), int(b) + 4)})
    g0 = cps[0]
    Kr = cps[-1] - g0 + 1
    compact = np.full(Kr, -1, dtype=np.int64)
    slot_of = [k - g0 for k in cps]
    compact[slot_of] = np.arange(len(cps))
    rot_keys = [rot_key(k) for k in cps]
    pos_keys = [pos_key(k) for k in cps]
    keys = rot_keys + pos_keys + [lam_key]
    if td_key is not None:
        keys.append(td_key)
    if off_key_ms is not None:
        keys.append(off_key_ms)
    data = _Data(
        mode=code, rot_keys=rot_keys, pos_keys=pos_keys, slot_of=slot_of, compact=compact, n_keys=len(cps),
        lam_key=int(lam_key), scales=tuple(float(x) for x in scales), td_key=td_key, off_key=off_key_ms, td_range_s=(td_lo, td_hi),
        off_range_s=(off_lo, off_hi), g0=g0, R_buf=np.tile(np.eye(3), (Kr, 1, 1)), p_buf=np.zeros((Kr, 3)),
        t_frame=np.ascontiguousarray(t_frame), rows=np.ascontiguousarray(rows),
        f_a=np.array([track.anchor_xy[0], track.anchor_xy[1], 1.0]), meas=np.ascontiguousarray(track.meas),
        R_BC=extrinsics.R_B_C, p_BC=extrinsics.p_B_C, dt=layout.dt_s, t_origin=layout.t_origin_s,
        td_known=float(td_known_s), sigma=float(sigma), robust_code=0 if robust is None else robust.code,
        robust_k=1.0 if robust is None else float(robust.k))
    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * track.size), keys, partial(_error, data))
