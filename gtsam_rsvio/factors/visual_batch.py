"""All reprojection track factors of a window, linearized in one compiled call.

The window's visual cost is the sum of its track factors (:mod:`.visual`, eq. 6, 7, 9):

    C(x, lam) = sum_i sum_m rho(|r_im(x, lam_i)| / sigma)

with x the control points and the line delay, lam_i each landmark's inverse depth and rho the
robust loss. :class:`VisualBatch` holds the tracks as plain arrays and evaluates, for every
track at once (one numba call, no Python per track):

- ``error``: C, each observation contributing gtsam's robust loss, exactly what the track
  factor's ``error()`` gives;
- ``linearize``: the Gauss-Newton system of the IRLS-whitened residuals e = sqrt(w) r / sigma,
  J = sqrt(w) dr/d(x, lam) / sigma (what the track factor's ``linearize()`` gives, i.e. gtsam's
  ``Robust::WhitenSystem``), accumulated as

      H_xx += J_x^T J_x,   g_x -= J_x^T e,   (the system H dx = g; gtsam's b = -e)
      h_i  = J_lam^T J_lam,   g_i = -J_lam^T e,   u_i = J_x^T J_lam   (one per landmark)

  Each inverse depth is a scalar touching only its own track, so the landmark block of H is
  diagonal; the window eliminates it with a Schur complement (:func:`schur_reduce`,
  :func:`back_substitute`): S = H_xx - sum_i u_i u_i^T / h_i, r = g_x - sum_i u_i g_i / h_i,
  then d lam_i = (g_i - u_i^T dx) / h_i.

The per-track CustomFactors remain the reference (and are what a marginalization linearizes):
:meth:`VisualBatch.factors` builds exactly those, and the tests require both to give the same
H and g. Unlike a CustomFactor, whose keys are fixed at construction, the batch finds each
track's control points from the current line delay; a time outside the window's control points
makes ``error`` infeasible (``INFEASIBLE_ERROR`` per row, so LM rejects the step) and
``linearize`` raise :class:`~gtsam_rsvio.factors.base.FactorSupportError`.

Residuals on the normalized image plane (the estimator's choice); modes rs, gs and cv as the
track factors, with an optional camera-IMU time-offset key (rs, gs): t = t_frame + off (+ row td).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numba import njit

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors import _visual_kernel as vk
from gtsam_rsvio.trajectory import kernels_nonuniform as kn
from gtsam_rsvio.factors.base import FactorSupportError, RobustKernel, SplineLayout
from gtsam_rsvio.factors.visual import (
    INFEASIBLE_ERROR,
    Extrinsics,
    Track,
    cv_track_factor,
    gs_track_factor,
    rs_track_factor,
)
from gtsam_rsvio.keys import KeyScheme, key_name, resolve

_MODES = {"rs": vk.MODE_RS, "gs": vk.MODE_GS, "cv": vk.MODE_CV}


@njit(cache=True)
def _accumulate(R_all, p_all, g_first, knots, first_knot, Mc_tab, dt_tab, td, off, td_unit, off_unit, mode, td_known, ptr, t_frame, rows, xy, lam,
                R_BC, p_BC, sigma, kind, kk, col_rot, col_pos, col_td, col_off, want_jac,
                H, g, h_l, g_l, u_cols, u_vals, u_count, rho_obs):
    """One pass over all tracks; returns (cost, index of the first unsupported track or -1).

    Without Jacobians: cost = sum of robust losses and ``rho_obs[j]`` the loss of target
    observation j (the anchor's entry stays 0). With Jacobians: the system of the module
    docstring is added into H, g, h_l, g_l, u_* and cost is 0.5 |e|^2 of the whitened IRLS
    residuals (the constant term of the linear system). ``td``/``off`` are in seconds; their
    Jacobian columns are per key unit (times ``td_unit``/``off_unit``, s per unit).
    """
    n = lam.shape[0]
    K = R_all.shape[0]
    cost = 0.0
    bad = -1
    L_max = u_cols.shape[1]
    loc_cols = np.empty(L_max, dtype=np.int64)
    u_loc = np.empty(L_max)
    nz = np.empty(L_max, dtype=np.int64)
    gc = np.empty(L_max, dtype=np.int64)
    j0 = np.empty(L_max)
    j1 = np.empty(L_max)
    f_a = np.empty(3)
    for i in range(n):
        a = ptr[i]
        b = ptr[i + 1]
        M = b - a - 1
        tf = t_frame[a:b]
        rw = rows[a:b]
        t = vk.row_times(tf, rw, td, off, mode)
        # the time range as loops: t.min() / t.max() / np.arange compile numba's generic
        # reductions (about 1.5 s of a first run)
        t_lo = t[0]
        t_hi = t[0]
        for q in range(1, t.shape[0]):
            t_lo = min(t_lo, t[q])
            t_hi = max(t_hi, t[q])
        lo, _, row_lo = kn.locate(knots, first_knot, dt_tab, t_lo)
        hi, _, row_hi = kn.locate(knots, first_knot, dt_tab, t_hi)
        hi += 3
        if row_lo < 0 or row_hi < 0 or lo < g_first or hi >= g_first + K:
            if bad < 0:
                bad = i
            cost += 0.5 * 2 * M * INFEASIBLE_ERROR * INFEASIBLE_ERROR
            continue
        Kr = hi - lo + 1
        s0 = lo - g_first
        compact = np.empty(Kr, dtype=np.int64)
        for q in range(Kr):
            compact[q] = q
        f_a[0] = xy[a, 0]
        f_a[1] = xy[a, 1]
        f_a[2] = 1.0
        status, _, J_cp, J_col, e = vk.project_track(
            R_all[s0:s0 + Kr], p_all[s0:s0 + Kr], compact, Kr, lo, knots, first_knot, Mc_tab, dt_tab, tf, rw,
            td, off, mode,
            td_known, f_a, lam[i], R_BC, p_BC, want_jac, xy[a + 1:b], True, True, sigma, kind, kk)
        if status >= 0:  # cannot happen: the support was checked above
            if bad < 0:
                bad = i
            cost += 0.5 * 2 * M * INFEASIBLE_ERROR * INFEASIBLE_ERROR
            continue
        if not want_jac:
            for m in range(M):
                rho = 0.5 * (e[2 * m] * e[2 * m] + e[2 * m + 1] * e[2 * m + 1])
                rho_obs[a + 1 + m] = rho
                cost += rho
            continue
        for r in range(2 * M):  # d/d(key) = d/d(seconds) * (seconds per key unit)
            J_col[r, 1] *= td_unit
            J_col[r, 2] *= off_unit
        # local columns: rotation then position blocks of each control point, then td, off
        L = 0
        for q in range(Kr):
            c = col_rot[s0 + q]
            for j in range(3):
                loc_cols[L] = c + j if c >= 0 else -1
                L += 1
        for q in range(Kr):
            c = col_pos[s0 + q]
            for j in range(3):
                loc_cols[L] = c + j if c >= 0 else -1
                L += 1
        # the scalar columns after the control points: which column of J_col each one reads
        n_sc = 0
        sc_src = np.empty(2, dtype=np.int64)
        if mode == vk.MODE_RS and col_td >= 0:
            loc_cols[L] = col_td
            sc_src[n_sc] = 1
            n_sc += 1
            L += 1
        if mode != vk.MODE_CV and col_off >= 0:
            loc_cols[L] = col_off
            sc_src[n_sc] = 2
            n_sc += 1
            L += 1
        for p in range(L):
            u_loc[p] = 0.0
        for m in range(M):
            r0 = 2 * m
            # gather the columns this observation touches (anchor and target control points, td)
            nnz = 0
            for p in range(L):
                if loc_cols[p] < 0:
                    continue
                if p < 6 * Kr:
                    x0 = J_cp[p // 3, r0, p % 3]
                    x1 = J_cp[p // 3, r0 + 1, p % 3]
                else:
                    x0 = J_col[r0, sc_src[p - 6 * Kr]]
                    x1 = J_col[r0 + 1, sc_src[p - 6 * Kr]]
                if x0 != 0.0 or x1 != 0.0:
                    nz[nnz] = p
                    j0[nnz] = x0
                    j1[nnz] = x1
                    gc[nnz] = loc_cols[p]
                    nnz += 1
            e0 = e[r0]
            e1 = e[r0 + 1]
            l0 = J_col[r0, 0]
            l1 = J_col[r0 + 1, 0]
            cost += 0.5 * (e0 * e0 + e1 * e1)
            h_l[i] += l0 * l0 + l1 * l1
            g_l[i] -= l0 * e0 + l1 * e1
            for ip in range(nnz):
                a0 = j0[ip]
                a1 = j1[ip]
                ca = gc[ip]
                g[ca] -= a0 * e0 + a1 * e1
                u_loc[nz[ip]] += a0 * l0 + a1 * l1
                for iq in range(ip, nnz):  # upper triangle in (ip, iq); mirrored below
                    v = a0 * j0[iq] + a1 * j1[iq]
                    cb = gc[iq]
                    if ca <= cb:
                        H[ca, cb] += v
                    else:
                        H[cb, ca] += v
        c = 0
        for p in range(L):
            if loc_cols[p] >= 0 and u_loc[p] != 0.0:
                u_cols[i, c] = loc_cols[p]
                u_vals[i, c] = u_loc[p]
                c += 1
        u_count[i] = c
    if want_jac:  # the tracks went into the upper triangle of a symmetric H: mirror it
        nx = H.shape[0]
        for r in range(nx):
            for c2 in range(r + 1, nx):
                H[c2, r] = H[r, c2]
    return cost, bad


@njit(cache=True)
def schur_reduce(S, r, h_l, g_l, u_cols, u_vals, u_count):
    """In place: S -= sum_i u_i u_i^T / h_i and r -= sum_i u_i g_i / h_i (``h_l`` damped)."""
    for i in range(h_l.shape[0]):
        inv = 1.0 / h_l[i]
        c = u_count[i]
        for p in range(c):
            a = u_cols[i, p]
            up = u_vals[i, p] * inv
            r[a] -= up * g_l[i]
            for q in range(c):
                S[a, u_cols[i, q]] -= up * u_vals[i, q]


@njit(cache=True)
def back_substitute(dx, h_l, g_l, u_cols, u_vals, u_count):
    """d lam_i = (g_i - u_i^T dx) / h_i."""
    n = h_l.shape[0]
    d = np.empty(n)
    for i in range(n):
        s = g_l[i]
        for p in range(u_count[i]):
            s -= u_vals[i, p] * dx[u_cols[i, p]]
        d[i] = s / h_l[i]
    return d


@dataclass
class LinearizedVisual:
    """The visual part of the window's Gauss-Newton system (module docstring)."""

    half_bb: float           # 0.5 |e|^2 at the linearization point
    h_l: np.ndarray          # (n,) landmark diagonal
    g_l: np.ndarray          # (n,)
    u_cols: np.ndarray       # (n, L_max) global x columns of u_i
    u_vals: np.ndarray       # (n, L_max)
    u_count: np.ndarray      # (n,)


@dataclass
class _Entry:
    track: Track
    lam_key: int


class VisualBatch:
    """The window's landmark tracks (one per inverse-depth key) and their batched evaluation.

    ``mode`` 'rs' (line delay key ``td_key``), 'gs' or 'cv' (known line delay ``td_known_s``).
    ``sigma`` is the normalized-plane standard deviation, ``robust`` the per-observation kernel.
    ``keys`` (:class:`~gtsam_rsvio.keys.KeyScheme`) gives the default line-delay key and the
    units of the line-delay and time-offset keys; the control points' columns come from the
    caller's :class:`ControlPoints`.
    """

    def __init__(self, mode: str, layout: SplineLayout, T_B_C, sigma: float,
                 robust: RobustKernel | None = None, td_known_s: float = 0.0,
                 td_key: int | None = None, line_delay_range_s=(0.0, 1e-4),
                 off_key: int | None = None, time_offset_range_s=(0.0, 0.0),
                 keys: KeyScheme | None = None):
        if mode not in _MODES:
            raise ConfigError(f"VisualBatch mode must be one of {sorted(_MODES)}, got {mode!r}")
        if not (sigma > 0 and np.isfinite(sigma)):
            raise ConfigError(f"sigma must be positive and finite, got {sigma!r}")
        self.mode = mode
        self.layout = layout
        self.extrinsics = Extrinsics.from_any(T_B_C)
        self.sigma = float(sigma)
        self.robust = robust
        self.td_known_s = float(td_known_s)
        self.keys = resolve(keys)
        self.td_key = (self.keys.line_delay_key() if td_key is None else td_key) if mode == "rs" else None
        self.line_delay_range_s = tuple(float(x) for x in line_delay_range_s)
        if off_key is not None and mode == "cv":
            raise ConfigError("the constant-velocity model does not support a time-offset key")
        self.off_key = off_key
        self.time_offset_range_s = tuple(float(x) for x in time_offset_range_s)
        self._tracks: dict[int, _Entry] = {}
        self._packed = None

    # ---- content ------------------------------------------------------------------------
    def set_track(self, lam_key: int, track: Track) -> None:
        """Add or replace the track of the landmark with inverse-depth key ``lam_key``."""
        self._tracks[int(lam_key)] = _Entry(track, int(lam_key))
        self._packed = None

    def remove(self, lam_key: int) -> bool:
        self._packed = None
        return self._tracks.pop(int(lam_key), None) is not None

    def __contains__(self, lam_key: int) -> bool:
        return int(lam_key) in self._tracks

    def __len__(self) -> int:
        return len(self._tracks)

    def lam_keys(self) -> list[int]:
        return sorted(self._tracks)

    def track(self, lam_key: int) -> Track | None:
        """The track of ``lam_key`` (the object ``set_track`` was given), None if there is none."""
        e = self._tracks.get(int(lam_key))
        return None if e is None else e.track

    def tracks(self) -> dict[int, Track]:
        """A new dict ``{lam_key: track}`` of all tracks, in the order they were added (a replaced
        track keeps its place)."""
        return {k: e.track for k, e in self._tracks.items()}

    def subset(self, lam_keys) -> "VisualBatch":
        """A batch with the same model holding only these landmarks' tracks."""
        out = VisualBatch(self.mode, self.layout, self.extrinsics, self.sigma, self.robust, self.td_known_s,
                          self.td_key, self.line_delay_range_s, self.off_key, self.time_offset_range_s,
                          self.keys)
        for k in lam_keys:
            out._tracks[int(k)] = self._tracks[int(k)]
        return out

    def factors(self, lam_keys) -> list[gtsam.CustomFactor]:
        """The per-track CustomFactors of these landmarks (the batch's reference form)."""
        out = []
        for k in lam_keys:
            tr = self._tracks[int(k)].track
            if self.mode == "rs":
                out.append(rs_track_factor(self.layout, self.extrinsics, int(k), tr, self.sigma, self.robust,
                                           td_key=self.td_key, line_delay_range_s=self.line_delay_range_s,
                                           off_key=self.off_key, time_offset_range_s=self.time_offset_range_s,
                                           keys=self.keys))
            elif self.mode == "gs":
                out.append(gs_track_factor(self.layout, self.extrinsics, int(k), tr, self.sigma, self.robust,
                                           off_key=self.off_key, time_offset_range_s=self.time_offset_range_s,
                                           keys=self.keys))
            else:
                out.append(cv_track_factor(self.layout, self.extrinsics, int(k), tr, self.sigma, self.td_known_s,
                                           self.robust, keys=self.keys))
        return out

    # ---- packing ------------------------------------------------------------------------
    def _pack(self) -> dict:
        if self._packed is None:
            keys = np.array(sorted(self._tracks), dtype=np.int64)
            tr = [self._tracks[int(k)].track for k in keys]
            sizes = np.array([t.size + 1 for t in tr], dtype=np.int64)
            ptr = np.zeros(len(tr) + 1, dtype=np.int64)
            np.cumsum(sizes, out=ptr[1:])
            if tr:
                t_frame = np.concatenate([np.concatenate([[t.anchor_t_frame_s], t.t_frame_s]) for t in tr])
                rows = np.concatenate([np.concatenate([[t.anchor_row_px], t.row_px]) for t in tr])
                xy = np.concatenate([np.vstack([t.anchor_xy[None], t.meas]) for t in tr])
            else:
                t_frame, rows, xy = np.zeros(0), np.zeros(0), np.zeros((0, 2))
            self._packed = {"keys": keys, "ptr": ptr, "t_frame": np.ascontiguousarray(t_frame),
                            "rows": np.ascontiguousarray(rows), "xy": np.ascontiguousarray(xy)}
        return self._packed

    def _run(self, values: gtsam.Values, cps: "ControlPoints", want_jac: bool, H=None, g=None,
             robust: bool = True):
        pk = self._pack()
        n = len(pk["keys"])
        lam = np.array([values.atDouble(int(k)) for k in pk["keys"]])
        td_unit, off_unit = self.keys.line_delay_unit_s, self.keys.time_offset_unit_s
        td = values.atDouble(self.td_key) * td_unit if self.td_key is not None else 0.0
        off = values.atDouble(self.off_key) * off_unit if self.off_key is not None else 0.0
        # the Jacobian buffers only when linearizing: an error-only evaluation (every LM trial)
        # never touches them
        L_max = 6 * cps.R.shape[0] + 2 if want_jac else 0
        lin = LinearizedVisual(0.0, np.zeros(n), np.zeros(n), np.zeros((n, L_max), dtype=np.int64),
                               np.zeros((n, L_max)), np.zeros(n, dtype=np.int64))
        if H is None:
            H = np.zeros((1, 1))
            g = np.zeros(1)
        rho = np.zeros(len(pk["t_frame"]))
        kind, kk = (0, 1.0) if (self.robust is None or not robust) else (self.robust.code, float(self.robust.k))
        tab = self.layout.table(cps.first, cps.first + cps.R.shape[0] - 1)
        cost, bad = _accumulate(
            cps.R, cps.p, cps.first, tab.knots_s, tab.first_knot, tab.Mc, tab.dt_s, td, off, td_unit, off_unit,
            _MODES[self.mode],
            self.td_known_s, pk["ptr"], pk["t_frame"], pk["rows"], pk["xy"], lam,
            self.extrinsics.R_B_C, self.extrinsics.p_B_C, self.sigma, kind, kk,
            cps.col_rot, cps.col_pos, cps.col_td, cps.col_off, want_jac, H, g,
            lin.h_l, lin.g_l, lin.u_cols, lin.u_vals, lin.u_count, rho)
        lin.half_bb = cost
        if want_jac and bad >= 0:
            raise FactorSupportError(
                f"track of {key_name(int(pk['keys'][bad]))}: an observation time at line delay {td!r} s/row "
                f"and time offset {off!r} s "
                f"needs control points outside the window ({cps.first}..{cps.first + cps.R.shape[0] - 1})")
        return cost, lin, rho

    # ---- evaluation ---------------------------------------------------------------------
    def error(self, values: gtsam.Values, cps: "ControlPoints") -> float:
        """Sum of the robust losses of every observation (gtsam's ``graph.error`` of the tracks)."""
        return self._run(values, cps, False)[0]

    def linearize(self, values: gtsam.Values, cps: "ControlPoints", H: np.ndarray,
                  g: np.ndarray) -> LinearizedVisual:
        """Add the tracks' Gauss-Newton system into ``H`` (nx, nx) and ``g`` (nx,) (columns as
        ``cps``); returns the landmark part."""
        return self._run(values, cps, True, H, g)[1]

    def observation_chi2(self, values: gtsam.Values, cps: "ControlPoints") -> dict[int, np.ndarray]:
        """Squared whitened residual norm |r / sigma|^2 (no robust kernel) of each target
        observation, per landmark key, in the track's target order."""
        _, _, rho = self._run(values, cps, False, robust=False)
        pk = self._pack()
        out = {}
        for i, k in enumerate(pk["keys"]):
            out[int(k)] = 2.0 * rho[pk["ptr"][i] + 1:pk["ptr"][i + 1]]
        return out


@dataclass
class ControlPoints:
    """The window's control points as arrays, read once per evaluation, and their columns in
    the window's dense system: ``R`` (K,3,3), ``p`` (K,3) for global indices
    ``first .. first+K-1``; ``col_rot``/``col_pos`` (K,) the first column of each key (-1: not
    a variable), ``col_td`` the line delay's and ``col_off`` the time offset's column (-1: none)."""

    first: int
    R: np.ndarray
    p: np.ndarray
    col_rot: np.ndarray
    col_pos: np.ndarray
    col_td: int
    col_off: int = -1
