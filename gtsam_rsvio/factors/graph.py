"""Helpers for putting the factors into a graph of your own: initial ``Values`` for a spline,
tracks from per-frame observations, and the priors a minimal graph needs.

Every helper takes a :class:`~gtsam_rsvio.keys.KeyScheme` (``keys=``, default
:data:`~gtsam_rsvio.keys.DEFAULT_KEYS`) and writes or reads only that scheme's keys; times are
float seconds from the run origin ``t0_ns`` (``conventions.md``).

Why a Ctrl-VIO graph needs priors beyond its measurements (issue 15, measured on a user's own
script; each is one of :func:`minimal_priors`' factors):

- gauge: VIO leaves the world position (3) and yaw (1) free. :func:`spline_gauge_prior_factor`
  fixes them on the pose at a time the data touch (the first frame), not on a control point no
  factor sees (that fixes nothing; the batch example drifted 6-8 cm before that was fixed);
- first bias: with few frames or little excitation the bias is poorly observed; a prior on the
  first frame's bias (the bias random walk carries it on) keeps the system regular;
- line delay (and time offset): at rest or early in a sequence nothing observes them (batch solves
  on the first 0.5-1.4 s of medium-1 leave the line delay anywhere in 0-80 us); a weak prior
  (default 50 us/row, 10 ms) keeps the normal equations regular without biasing later estimates;
- weak priors on every control point and inverse depth (:func:`weak_priors`, 1 rad / 1 m /
  1 m^-1): a visual factor's keys include control points reached only through its line-delay
  range (zero blocks at the current estimate) and spline control points past the last IMU sample;
  without a prior those columns are empty and Cholesky fails ("indeterminant linear system").
  Their information (1 per unit) is ~1e-6 of what the data put on a supported control point.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Sequence

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors.base import SplineLayout
from gtsam_rsvio.factors.gauge import spline_gauge_prior_factor
from gtsam_rsvio.factors.priors import line_delay_prior_factor, time_offset_prior_factor
from gtsam_rsvio.factors.visual import Track
from gtsam_rsvio.keys import KeyScheme, resolve
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.fit import fit_spline
from gtsam_rsvio.trajectory.spline import SplitSpline


# ---- spline <-> Values ---------------------------------------------------------------------------

def spline_values(spline: SplitSpline, keys: KeyScheme | None = None, values: gtsam.Values | None = None,
                  indices: Iterable[int] | None = None) -> gtsam.Values:
    """Insert the spline's control points (default all it holds, by global index) into ``values``
    (a new ``gtsam.Values`` when None) as ``keys.rot_key(k)`` Rot3 and ``keys.pos_key(k)`` Point3;
    returns ``values``."""
    ks = resolve(keys)
    out = gtsam.Values() if values is None else values
    idx = range(spline.first_index, spline.last_index + 1) if indices is None else indices
    for k in idx:
        j = spline.local(int(k))
        out.insert(ks.rot_key(int(k)), gtsam.Rot3(spline.R_cp[j]))
        out.insert(ks.pos_key(int(k)), gtsam.Point3(spline.p_cp[j]))
    return out


def spline_from_values(values: gtsam.Values, layout: SplineLayout, first: int, last: int,
                       keys: KeyScheme | None = None) -> SplitSpline:
    """The spline of control points ``first .. last`` (global indices, at least 4) read from
    ``values`` under ``keys``, on ``layout`` (a :class:`SplineLayout`, or a :class:`KnotLayout`,
    which the spline then shares: extending it appends knots to that layout)."""
    ks = resolve(keys)
    n = last - first + 1
    if n < 4:
        raise ConfigError(f"a cubic spline needs at least 4 control points, got {first}..{last}")
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    for j, k in enumerate(range(first, last + 1)):
        if not (values.exists(ks.rot_key(k)) and values.exists(ks.pos_key(k))):
            raise ConfigError(f"values hold no control point {k} under keys {ks.rot!r}/{ks.pos!r}")
        R[j] = values.atRot3(ks.rot_key(k)).matrix()
        p[j] = values.atPoint3(ks.pos_key(k))
    if isinstance(layout, SplineLayout):
        return SplitSpline(layout.dt_s, layout.t_origin_s, R, p, first)
    return SplitSpline.on_knots(layout, R, p, first)


def spline_values_from_poses(t_s, R_W_B, p_W_B, layout: SplineLayout, keys: KeyScheme | None = None,
                             omega_B=None) -> tuple[SplitSpline, gtsam.Values]:
    """Fit a spline on ``layout`` (least squares, :func:`gtsam_rsvio.trajectory.fit.fit_spline`) to
    sampled poses (``t_s`` (N,) s, ``R_W_B`` (N,3,3), ``p_W_B`` (N,3), optional gyro-like
    ``omega_B`` (N,3) rad/s) and return it with its control points as initial ``Values``. Control
    point 0 sits at ``layout.t_origin_s``, which must not be after ``t_s[0]``; the spline is valid
    up to the last sample."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise ConfigError(f"spline_values_from_poses needs >= 2 pose times, got shape {t.shape}")
    if layout.t_origin_s > t[0]:
        raise ConfigError(f"layout origin {layout.t_origin_s} s is after the first pose {t[0]} s")
    spline = fit_spline(t, R_W_B, p_W_B, layout.dt_s, omega_B=omega_B, t_origin_s=layout.t_origin_s)
    return spline, spline_values(spline, keys)


# ---- tracks from per-frame observations -------------------------------------------------------

def tracks_from_observations(frames: Iterable, t0_ns: int, min_observations: int = 2,
                             pixel: bool = False, t_frame_s: Sequence[float] | None = None) -> dict[int, Track]:
    """Landmark id -> :class:`~gtsam_rsvio.factors.visual.Track` from per-frame observations
    (``datasets.sequence.FrameObservations`` or any object with ``t_ns``, ``feature_ids`` (M,),
    ``uv_raw`` (M,2) and ``xy_norm`` (M,2): the factors sit below the dataset layer).

    Each track is anchored at the landmark's first valid observation (its normalized ``xy`` and
    raw row); the later ones are its targets, with ``meas`` the normalized ``xy_norm`` (or the raw
    pixels ``uv_raw`` with ``pixel=True``, for factors given a camera model) and ``row_px`` the raw
    row ``uv_raw[:, 1]``. Frame times are ``t_ns - t0_ns`` in seconds, or ``t_frame_s`` (one per
    frame, e.g. already shifted to the IMU clock). Observations with a NaN ``xy_norm`` (failed
    undistortion) are skipped; landmarks with fewer than ``min_observations`` (>= 2) are left out.
    """
    if int(min_observations) < 2:
        raise ConfigError(f"a track needs at least 2 observations (anchor and target), got {min_observations}")
    obs = defaultdict(list)
    n_frames = 0
    for f, fr in enumerate(frames):
        n_frames += 1
        if t_frame_s is not None:
            if f >= len(t_frame_s):
                raise ConfigError(f"t_frame_s has {len(t_frame_s)} times for more frames")
            t = float(t_frame_s[f])
        else:
            t = float(to_rel_s(fr.t_ns, t0_ns))
        ok = np.isfinite(fr.xy_norm).all(axis=1) & np.isfinite(fr.uv_raw).all(axis=1)
        for i in np.flatnonzero(ok):
            obs[int(fr.feature_ids[i])].append((t, fr.xy_norm[i], fr.uv_raw[i]))
    if t_frame_s is not None and len(t_frame_s) != n_frames:
        raise ConfigError(f"t_frame_s has {len(t_frame_s)} times for {n_frames} frames")
    tracks = {}
    for j, o in obs.items():
        if len(o) < min_observations:
            continue
        t_a, xy_a, uv_a = o[0]
        tg = o[1:]
        tracks[j] = Track(t_a, xy_a, uv_a[1], np.array([t for t, _, _ in tg]),
                          np.array([uv if pixel else xy for _, xy, uv in tg]),
                          np.array([uv[1] for _, _, uv in tg]))
    return tracks


# ---- priors -----------------------------------------------------------------------------------

def _by_char(values: gtsam.Values, char: str) -> list[int]:
    """Sorted indices of the keys of ``values`` with this character."""
    out = []
    for k in values.keys():
        s = gtsam.Symbol(k)
        if chr(s.chr()) == char:
            out.append(int(s.index()))
    return sorted(out)


def weak_priors(values: gtsam.Values, keys: KeyScheme | None = None, sigma_rot_rad: float = 1.0,
                sigma_pos_m: float = 1.0, sigma_inv_depth: float | None = 1.0) -> gtsam.NonlinearFactorGraph:
    """Weak priors at their current values on every control point (Rot3, ``sigma_rot_rad``;
    Point3, ``sigma_pos_m``) and inverse depth (``sigma_inv_depth`` 1/m; None: none) that
    ``values`` holds under ``keys``: they keep columns that no factor fills at the current
    estimate regular (module docstring). Call it for each batch of new variables."""
    ks = resolve(keys)
    for name, s in (("sigma_rot_rad", sigma_rot_rad), ("sigma_pos_m", sigma_pos_m),
                    ("sigma_inv_depth", 1.0 if sigma_inv_depth is None else sigma_inv_depth)):
        if not (s > 0 and np.isfinite(s)):
            raise ConfigError(f"weak_priors: {name} must be positive and finite, got {s!r}")
    g = gtsam.NonlinearFactorGraph()
    nr = gtsam.noiseModel.Isotropic.Sigma(3, float(sigma_rot_rad))
    npos = gtsam.noiseModel.Isotropic.Sigma(3, float(sigma_pos_m))
    for k in _by_char(values, ks.rot):
        g.add(gtsam.PriorFactorRot3(ks.rot_key(k), values.atRot3(ks.rot_key(k)), nr))
    for k in _by_char(values, ks.pos):
        g.add(gtsam.PriorFactorPoint3(ks.pos_key(k), values.atPoint3(ks.pos_key(k)), npos))
    if sigma_inv_depth is not None:
        nl = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_inv_depth))
        for j in _by_char(values, ks.inv_depth):
            g.add(gtsam.PriorFactorDouble(ks.inv_depth_key(j), values.atDouble(ks.inv_depth_key(j)), nl))
    return g


def minimal_priors(values: gtsam.Values, layout: SplineLayout, t_gauge_s: float,
                   keys: KeyScheme | None = None, *, sigma_gauge_pos_m: float = 1e-4,
                   sigma_gauge_yaw_rad: float = 1e-4, bias_sigmas: tuple = (0.1, 0.01),
                   line_delay_sigma_s: float = 5e-5, time_offset_sigma_s: float = 0.01,
                   weak: bool = True) -> gtsam.NonlinearFactorGraph:
    """Every prior a Ctrl-VIO graph of your own needs so that it is not singular (module
    docstring), at the current values of ``values`` (read under ``keys``):

    - the gauge: position and yaw of the spline's pose at ``t_gauge_s`` (the first frame time),
      sigmas ``sigma_gauge_pos_m``, ``sigma_gauge_yaw_rad``;
    - the first (lowest-index) IMU bias in ``values``: ``bias_sigmas = (acc m/s^2, gyro rad/s)``;
    - the line delay, if ``values`` holds it: ``line_delay_sigma_s`` s/row; the time offset, if
      held: ``time_offset_sigma_s`` s (both converted to the keys' units);
    - with ``weak``, :func:`weak_priors` on every control point and inverse depth in ``values``.

    Returns them as a ``gtsam.NonlinearFactorGraph`` (``graph.push_back(...)``).
    """
    ks = resolve(keys)
    g = gtsam.NonlinearFactorGraph()
    seg, _ = layout.segment(t_gauge_s)
    i = int(seg[0])
    if i < 0:
        raise ConfigError(f"gauge time {t_gauge_s} s is before the spline's first knot {layout.t_origin_s} s")
    pose = spline_from_values(values, layout, i, i + 3, ks).pose(float(t_gauge_s))
    g.add(spline_gauge_prior_factor(layout, float(t_gauge_s), pose.rotation().matrix(), pose.translation(),
                                    sigma_gauge_pos_m, sigma_gauge_yaw_rad, keys=ks))
    biases = _by_char(values, ks.bias)
    if biases:
        sa, sg = (float(x) for x in bias_sigmas)
        b0 = ks.bias_key(biases[0])
        g.add(gtsam.PriorFactorConstantBias(b0, values.atConstantBias(b0),
                                            gtsam.noiseModel.Diagonal.Sigmas(np.array([sa] * 3 + [sg] * 3))))
    if values.exists(ks.line_delay_key()):
        g.add(line_delay_prior_factor(ks.line_delay_s(values), line_delay_sigma_s, keys=ks))
    if values.exists(ks.time_offset_key()):
        g.add(time_offset_prior_factor(ks.time_offset_s(values), time_offset_sigma_s, keys=ks))
    if weak:
        g.push_back(weak_priors(values, ks))
    return g
