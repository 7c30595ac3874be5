"""The knot spacing the motion needs, measured from the IMU before the window starts.

A uniform cubic B-spline with knot spacing ``dt`` can hold motion up to about ``1 / (2 dt)``;
faster motion leaves a misfit in the raw-IMU factor that no weight can fix (issue 19: 0.05 s
knots misfit fast-1's accelerometer by 10 sigma). Which ``dt`` a recording needs is a property
of its IMU signal, so it is measured there, the coarsest that holds the motion, not set per
profile name.

Maths
-----
On one window of the recording (``window_s``, uninterrupted samples), each sensor is fitted by
least squares with the function class the spline gives it at spacing ``dt``:

- gyro: the body angular rate of a cumulative cubic SO(3) spline is, to first order in the
  rotation between control points, the derivative of a cubic B-spline: a uniform *quadratic*
  B-spline (C1) on the same knots, one coefficient per knot and axis;
- accelerometer: ``f_B = R_W_B^T (a_W - g_W)``; the position spline's ``a_W = p''`` is a
  uniform *linear* B-spline (C0, piecewise linear) on the same knots. The samples are rotated to
  the window's first body frame with the integrated gyro, ``R_0B(t_n) f_n = R_0W (a_W - g_W)``:
  ``R_0W`` is one constant rotation (which leaves the least-squares residual's norm unchanged)
  and ``g_W`` a constant, which the linear spline holds exactly. The gyro's noise and bias tilt
  the integrated rotation by ``~ sigma_g sqrt(window_s / rate)`` and ``b_g window_s``: a slow
  error the spline holds, not a misfit.

The unbiased residual level of a fit with ``n`` samples and ``m`` coefficients per axis is
``s^2(dt) = RSS / (3 (n - m))``: white noise gives ``sigma_d^2`` at every spacing, and motion
the spacing cannot hold adds to it. The finest candidate ``dt_min`` gives the floor: what no
candidate spline represents (the sensor's noise, vibration above every candidate's bandwidth).
A spacing holds the motion of a window when its residual level is within a factor ``k`` of
that floor,

    ratio(dt) = s^2(dt) / s^2(dt_min) <= k^2,

and the recording's spacing is the largest candidate whose ``quantile`` (default 0.9) of the
window ratios, per sensor, passes for both sensors: one uniform spacing has to serve the fastest
sustained motion, not the typical one. The floor is the data's own, not the stated noise: a
misstated noise model (issue 13) does not move the choice.

The factor ``k`` (``misfit_rms_factor``, default 3) is the one the window's own check of its
IMU residuals warns beyond (``estimator/imu_residuals.py``, ``ImuQualityConfig.noise_factor``,
the default here): the spline is the coarsest whose misfit the window would
accept. A finer spline is not free: with the same 11 frames each control point has fewer
observations. Measured (60 s, features, seed 31; keyframe APE at 0.05 / 0.03 / 0.02 s):
fast-1 0.90 / 0.80 / 1.02 cm, medium-1 1.44 / 1.50 / 2.50 cm, slow-1 1.59 / 2.21 cm at 0.05 /
0.03 s. With ``k = sqrt(2)`` (the misfit no larger than the floor) fast-1 got 0.02 s and lost 27 %;
with ``k = 3`` it gets 0.03 s (its accelerometer ratio is 3.6 there, 10.7 at 0.04 s).

Bounds: the candidates ``candidates_s`` run from 0.05 s (the paper's real-data spacing; a
coarser spline would save time, not accuracy) to 0.015 s, and a candidate needs at least
``min_samples_per_knot`` IMU samples per knot (4), so a 100 Hz IMU stops at 0.04 s.

Windows lie inside the IMU's uninterrupted runs (``datasets.imu_quality``'s gaps); with fewer than ``min_windows`` usable windows
the fallback spacing is returned and the choice says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.datasets.imu_quality import ImuQualityConfig, uninterrupted_runs
from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.sensors import ImuSamples
from gtsam_rsvio.trajectory.so3 import expmap

#: the fallback and the coarsest candidate (the paper's spacing on real data)
FALLBACK_KNOT_DT_S = 0.05


def parse_knot_spacing(value, where: str) -> float | None:
    """A knot spacing as a user writes it (a config file, the CLI): seconds > 0, or ``auto`` /
    None (measured from the IMU, returned as None)."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "auto"):
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} must be seconds > 0 or auto, not {value!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise ConfigError(f"{where} must be seconds > 0 or auto, not {value!r}")
    return x


@dataclass(frozen=True)
class KnotSpacingConfig:
    """How :func:`choose_knot_spacing` measures; every field with its unit."""

    candidates_s: tuple = (0.05, 0.04, 0.03, 0.025, 0.02, 0.015)
    window_s: float = 2.0                  # length of one fitted window of IMU samples
    # a spacing passes within this factor of the floor's level: the window's IMU check's
    misfit_rms_factor: float = ImuQualityConfig.noise_factor
    quantile: float = 0.9                  # over the windows: one spacing serves the fastest motion
    min_samples_per_knot: int = 4
    min_windows: int = 1

    def __post_init__(self):
        c = tuple(float(x) for x in self.candidates_s)
        if not c or any(not x > 0 for x in c) or len(set(c)) != len(c):
            raise ConfigError(f"knot spacing candidates must be distinct positive seconds, got {self.candidates_s}")
        object.__setattr__(self, "candidates_s", tuple(sorted(c, reverse=True)))
        if not self.window_s > 2 * max(c):
            raise ConfigError(f"knot spacing window_s ({self.window_s}) must exceed two coarsest spacings")
        if not (self.misfit_rms_factor > 1 and 0 < self.quantile <= 1):
            raise ConfigError("knot spacing misfit_rms_factor must be > 1 and quantile in (0, 1]")


@dataclass(frozen=True)
class KnotSpacingChoice:
    """The chosen spacing and what it was chosen from."""

    dt_s: float
    reason: str
    windows: int = 0
    # per candidate (coarsest first): the quantile of the windows' variance ratio, per sensor
    candidates_s: tuple = ()
    gyro_ratio: tuple = ()
    acc_ratio: tuple = ()
    # the floor's residual level per sample (median over the windows): rad/s and m/s^2
    gyro_floor_rad_s: float | None = None
    acc_floor_m_s2: float | None = None

    def as_dict(self) -> dict:
        return {"dt_s": self.dt_s, "reason": self.reason, "windows": self.windows,
                "candidates_s": list(self.candidates_s), "gyro_ratio": list(self.gyro_ratio),
                "acc_ratio": list(self.acc_ratio), "gyro_floor_rad_s": self.gyro_floor_rad_s,
                "acc_floor_m_s2": self.acc_floor_m_s2}

    def message(self) -> str:
        table = ", ".join(f"{d:g} s: {g:.2f}/{a:.2f}" for d, g, a in
                          zip(self.candidates_s, self.gyro_ratio, self.acc_ratio))
        return (f"knot spacing {self.dt_s:g} s chosen from the IMU ({self.reason}; misfit ratio gyro/accel "
                f"per spacing over {self.windows} windows: {table})" if table else
                f"knot spacing {self.dt_s:g} s ({self.reason})")


def bspline_design(t_s: np.ndarray, t0_s: float, dt_s: float, degree: int) -> np.ndarray:
    """Design matrix (n x m) of the uniform B-spline of ``degree`` (1 or 2) with knots
    ``t0 + k dt`` covering ``t_s`` (>= t0): row n holds the basis values at ``t_s[n]``."""
    x = (np.asarray(t_s, float) - t0_s) / dt_s
    seg = np.floor(x).astype(np.int64)
    u = x - seg
    if degree == 1:
        w = np.stack([1.0 - u, u], axis=1)
    elif degree == 2:
        w = np.stack([0.5 * (1.0 - u) ** 2, 0.5 + u - u * u, 0.5 * u * u], axis=1)
    else:
        raise ValueError(f"degree must be 1 or 2, not {degree}")
    m = int(seg.max()) + degree + 1
    A = np.zeros((len(x), m))
    rows = np.arange(len(x))
    for j in range(degree + 1):
        A[rows, seg + j] = w[:, j]
    return A


def residual_variance(t_s: np.ndarray, x: np.ndarray, dt_s: float, degree: int) -> float:
    """``RSS / (axes (n - m))`` of the least-squares fit of ``x`` (n x axes) by the uniform
    B-spline of ``degree`` at spacing ``dt_s``; nan when the fit has no residual freedom."""
    A = bspline_design(t_s, float(t_s[0]), dt_s, degree)
    A = A[:, A.any(axis=0)]
    n, m = A.shape
    if n <= m:
        return float("nan")
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    r = x - A @ coef
    return float((r * r).sum() / (x.shape[1] * (n - m)))


def _rotated_specific_force(t_s: np.ndarray, gyro: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """``R_0B(t_n) f_n``: the specific force in the window's first body frame, with ``R_0B``
    integrated from the gyro (midpoint rule)."""
    out = np.empty_like(acc)
    R = np.eye(3)
    dR = np.empty((3, 3))
    out[0] = acc[0]
    for k in range(1, len(t_s)):
        expmap(0.5 * (gyro[k - 1] + gyro[k]) * (t_s[k] - t_s[k - 1]), dR)
        R = R @ dR
        out[k] = R @ acc[k]
    return out


def _windows(imu: ImuSamples, t_s: np.ndarray, window_s: float) -> list[slice]:
    """Consecutive windows of ``window_s`` seconds inside the IMU's uninterrupted runs
    (``datasets.imu_quality``: split at the gaps)."""
    out = []
    for run in uninterrupted_runs(imu, ImuQualityConfig()):
        a, b = run.start, run.stop
        t_lo = t_s[a]
        while t_lo + window_s <= t_s[b - 1] + 1e-12:
            lo, hi = np.searchsorted(t_s, [t_lo, t_lo + window_s], side="left")
            out.append(slice(int(lo), int(hi)))
            t_lo += window_s
    return out


def choose_knot_spacing(imu: ImuSamples, config: KnotSpacingConfig = KnotSpacingConfig()) -> KnotSpacingChoice:
    """The coarsest candidate spacing that holds the recording's motion (module docstring)."""
    t_s = (np.asarray(imu.t_ns, np.int64) - int(imu.t_ns[0])) * 1e-9
    if len(t_s) < 3:
        return KnotSpacingChoice(FALLBACK_KNOT_DT_S, "too few IMU samples to measure, the fallback")
    rate_hz = 1.0 / float(np.median(np.diff(t_s)))
    cands = tuple(d for d in config.candidates_s if d * rate_hz >= config.min_samples_per_knot)
    if not cands:
        return KnotSpacingChoice(FALLBACK_KNOT_DT_S, f"the IMU rate {rate_hz:.0f} Hz is too low for every candidate")
    wins = _windows(imu, t_s, config.window_s)
    if len(wins) < config.min_windows:
        return KnotSpacingChoice(FALLBACK_KNOT_DT_S, f"{len(wins)} gap-free {config.window_s:g} s windows of IMU "
                                                     "data, too few to measure: the fallback")
    gyro = np.asarray(imu.gyro_rad_s, float)
    acc = np.asarray(imu.acc_m_s2, float)
    var = np.full((len(wins), len(cands), 2), np.nan)
    for w, sl in enumerate(wins):
        tw = t_s[sl]
        fw = _rotated_specific_force(tw, gyro[sl], acc[sl])
        for c, dt in enumerate(cands):
            var[w, c, 0] = residual_variance(tw, gyro[sl], dt, 2)
            var[w, c, 1] = residual_variance(tw, fw, dt, 1)
    floor = var[:, -1:, :]
    tiny = np.finfo(float).tiny
    ratio = var / np.maximum(floor, tiny)
    q = np.nanquantile(ratio, config.quantile, axis=0)           # (candidates, sensors)
    bound = config.misfit_rms_factor ** 2
    ok = (q <= bound).all(axis=1)
    c_best = int(np.flatnonzero(ok)[0])                           # the finest always passes (ratio 1)
    floor_med = np.sqrt(np.nanmedian(floor[:, 0, :], axis=0))
    reason = ("the coarsest candidate holds the motion" if c_best == 0 else
              f"coarser spacings misfit the {'gyro' if q[c_best - 1, 0] > bound else 'accelerometer'}")
    return KnotSpacingChoice(cands[c_best], reason, len(wins), cands, tuple(float(x) for x in q[:, 0]),
                             tuple(float(x) for x in q[:, 1]), float(floor_med[0]), float(floor_med[1]))


# ---- knots placed by the motion within the run (issue 19 item 2) ------------------------------

@dataclass(frozen=True)
class AdaptiveKnotsConfig:
    """How :class:`AdaptiveKnots` spaces each new knot; every field with its unit."""

    candidates_s: tuple = KnotSpacingConfig.candidates_s
    window_s: float = 0.6                  # the IMU stretch each decision is measured on (causal)
    misfit_rms_factor: float = ImuQualityConfig.noise_factor
    max_step_ratio: float = 1.5            # neighbouring knot spacings differ by at most this factor
    min_samples_per_knot: int = KnotSpacingConfig.min_samples_per_knot

    def __post_init__(self):
        KnotSpacingConfig(self.candidates_s, max(self.window_s, 2.01 * max(self.candidates_s)),
                          self.misfit_rms_factor)          # the same checks of the shared fields
        if not (self.max_step_ratio > 1.0 and self.window_s > 2 * max(self.candidates_s)):
            raise ConfigError("adaptive knots need max_step_ratio > 1 and window_s above two coarsest spacings")


class AdaptiveKnots:
    """The spacing of each new knot, from the IMU of the last ``window_s`` before the data's end.

    Maths: the test of :func:`choose_knot_spacing` (module docstring) on one short window, the
    last ``window_s`` seconds of uninterrupted IMU before ``t_avail_s`` (the newest frame's last
    row: what a live run has). Per candidate ``dt`` (coarsest first) the variance ratio
    ``s^2(dt) / s^2(dt_min)`` of the gyro (quadratic B-spline) and of the rotated specific force
    (linear B-spline); the spacing is the coarsest whose ratios are both within
    ``misfit_rms_factor^2``. Motion ahead of the newest knot is taken to be the motion just
    seen: the new knot lies at most three spacings past the newest row.

    The step from the previous spacing is limited to ``max_step_ratio`` either way (a sudden
    jump between neighbouring segments is allowed by the non-uniform basis, but a spline whose
    neighbouring segments differ by 3x weights its control points very unevenly), and spacings
    stay inside the candidates' range. With too little uninterrupted IMU in the window the
    previous spacing is kept. Decisions are cached per ``t_avail_s`` (all knots of one extension
    share one measurement).
    """

    def __init__(self, imu_t_s: np.ndarray, gyro: np.ndarray, acc: np.ndarray,
                 config: AdaptiveKnotsConfig = AdaptiveKnotsConfig()):
        self.config = config
        self.t_s = np.asarray(imu_t_s, dtype=np.float64)
        self.gyro = np.asarray(gyro, dtype=np.float64)
        self.acc = np.asarray(acc, dtype=np.float64)
        rate_hz = 1.0 / float(np.median(np.diff(self.t_s))) if len(self.t_s) > 2 else 0.0
        self.candidates_s = tuple(d for d in config.candidates_s if d * rate_hz >= config.min_samples_per_knot)
        self._gap_s = ImuQualityConfig().gap_factor / rate_hz if rate_hz > 0 else math.inf
        self._cache: tuple[float, float | None] = (math.nan, None)
        self.spacings_s: list[float] = []      # every spacing this rule placed, in order

    def measured_spacing_s(self, t_avail_s: float) -> float | None:
        """The coarsest candidate that holds the motion of the window before ``t_avail_s``, or
        None when the window has too few uninterrupted samples (or no candidate is usable)."""
        if self._cache[0] == t_avail_s:
            return self._cache[1]
        out = None
        if self.candidates_s:
            hi = int(np.searchsorted(self.t_s, t_avail_s, side="right"))
            lo = int(np.searchsorted(self.t_s, t_avail_s - self.config.window_s, side="left"))
            if hi - lo > 3:
                steps = np.diff(self.t_s[lo:hi])
                gaps = np.flatnonzero(steps > self._gap_s)
                if len(gaps):
                    lo += int(gaps[-1]) + 1
            tw = self.t_s[lo:hi]
            if len(tw) > 3 and tw[-1] - tw[0] > 0.8 * self.config.window_s:
                fw = _rotated_specific_force(tw, self.gyro[lo:hi], self.acc[lo:hi])
                var = np.array([[residual_variance(tw, self.gyro[lo:hi], dt, 2), residual_variance(tw, fw, dt, 1)]
                                for dt in self.candidates_s])
                ratio = var / np.maximum(var[-1:], np.finfo(float).tiny)
                ok = np.flatnonzero((ratio <= self.config.misfit_rms_factor ** 2).all(axis=1))
                out = self.candidates_s[int(ok[0])] if len(ok) else self.candidates_s[-1]
        self._cache = (t_avail_s, out)
        return out

    def next_spacing_s(self, previous_s: float, t_avail_s: float) -> float:
        """The spacing of the next knot: the measured one, within ``max_step_ratio`` of
        ``previous_s`` and inside the candidates' range."""
        want = self.measured_spacing_s(t_avail_s)
        if want is None:
            want = previous_s
        r = self.config.max_step_ratio
        lo = min(self.candidates_s) if self.candidates_s else previous_s
        hi = max(self.candidates_s) if self.candidates_s else previous_s
        dt = min(max(want, previous_s / r, lo), previous_s * r, hi)
        self.spacings_s.append(dt)
        return dt

    def rule(self, t_avail_s: float):
        """A knot rule for :meth:`SplitSpline.extend_to`: knot k at ``t_{k-1}`` plus
        :meth:`next_spacing_s` of the previous spacing."""
        def place(spline, k: int) -> float:
            prev = spline.layout.spacing_s(k - 1)
            return float(spline.knot_time(k - 1)) + self.next_spacing_s(prev, t_avail_s)
        return place

    def summary(self) -> dict:
        """What the rule placed: count and the spacings' min / median / max, s."""
        s = np.asarray(self.spacings_s)
        if not len(s):
            return {"policy": "adaptive", "knots_placed": 0}
        return {"policy": "adaptive", "knots_placed": int(len(s)), "spacing_min_s": float(s.min()),
                "spacing_median_s": float(np.median(s)), "spacing_max_s": float(s.max()),
                "share_per_candidate": {f"{d:g}": float(np.mean(np.isclose(s, d))) for d in self.candidates_s}}
