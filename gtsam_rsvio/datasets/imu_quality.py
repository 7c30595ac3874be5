"""IMU data quality: sample faults, gaps, and the white-noise level measured from the data.

Three independent pieces, each a function of :class:`~gtsam_rsvio.datasets.sequence.ImuSamples`
(int64 ns stamps, body-frame gyro rad/s and specific force m/s^2) and one frozen
:class:`ImuQualityConfig`:

1. :func:`clean_imu` -> ``(ImuSamples, CleanReport)``: a sample (one row: gyro and accel together)
   is removed when any axis is non-finite (``non_finite``), its stamp does not increase
   (``time_not_increasing``), it is at or beyond the sensor range ``|x| >= range`` (``out_of_range``;
   defaults 35 rad/s = 2000 deg/s, 16 g), or it is an isolated spike (``spike``): on some axis

       z_n = |x_n - median(x_{n-h..n+h}, excluding n)| / s_n  >  spike_threshold_sigma

   with ``s_n`` a robust local scale of the first differences: ``1.4826 MAD(dx)`` over blocks of
   ``spike_block`` samples, the largest of the sample's block and its two neighbours, floored at
   ``*_spike_scale_floor``. The median of 2h = 6 neighbours is not moved by a spike or a 2-sample
   burst among them (bursts of 3 are caught, see the second pass below); under
   smooth motion ``x_n - median ~ x'' dt^2`` while ``dx ~ x' dt``, so fast motion raises the scale
   faster than the residual and is never rejected. Samples over the threshold are tested a second
   time against neighbours without the other candidates (a good sample beside a burst of 3 is
   kept). The threshold (default 25 sigma) keeps a margin of 6x over the largest ``z`` measured on
   clean data (``tests/test_imu_quality.py``: 2.5-3.0 on the six simulated profiles, 4.3 on real
   EuRoC V1_01 with its rotor vibration): a spike must exceed 25 x the local scale, e.g. ~0.1 rad/s
   at rest on the ADIS16448, 4.5-8 rad/s (gyro) and 15-35 m/s^2 (accel) during the simulator's
   fast-1/2 motion.
2. :func:`find_gaps`: intervals between consecutive stamps longer than ``gap_factor`` x the nominal
   period (the median interval), as ``(t_start_ns, t_end_ns)`` = (last stamp before, first after).
   The default factor 2.5 lists two or more missing samples, not one (a removed spike leaves 2x).
3. :func:`check_noise`: white-noise densities measured from the data against a given
   :class:`~gtsam_rsvio.sensors.ImuNoise`. Discretisation (as ``ImuNoise`` documents):
   ``sigma_c = sigma_d / sqrt(rate)`` with ``rate = 1e9 / nominal period``. Two measurements:

   - static (:func:`static_noise`): windows of ``static_window_s`` (sliding by ``static_step_s``)
     where every axis is still (gyro std < ``static_gyro_std_max_rad_s``, accel std <
     ``static_acc_std_max_m_s2``, ``|mean gyro| < static_gyro_mean_max_rad_s``,
     ``| |mean acc| - g | < static_acc_norm_tol_m_s2``); in each, sigma_d per axis is the std of the
     residual of a quadratic fit in time (so a slow drift is not noise); the level is the median over
     the still windows. The thresholds admit a multicopter on the ground with spinning rotors (EuRoC
     V1_01 1.4-2.8 s: gyro std 0.011-0.022 rad/s, accel 0.17-0.38 m/s^2) and exclude the slowest
     simulated hand-held motion (slow-1/2: gyro std >= 0.069 rad/s in every moving 1 s window).
   - high-frequency residual (:func:`hf_noise`): the k-th difference (``hf_order``, default 3) of
     each axis, within runs of uninterrupted samples, cancels any polynomial motion of degree < k;
     for white noise ``var(Delta^k x) = C(2k, k) sigma_d^2`` (6 for k = 2, 20 for k = 3), estimated
     robustly as ``1.4826 median|Delta^k x| / sqrt(C(2k, k))``. Motion bandwidth: a sinusoid of
     amplitude A at f adds ``(A^2/2) (2 sin(pi f / rate))^(2k) / C(2k, k)`` to sigma_d^2; at 200 Hz,
     k = 3, its rms contribution is ``3.1e-4 A`` at 4 Hz, ``4.8e-3 A`` at 10 Hz, ``0.035 A`` at
     20 Hz, so the method tolerates motion up to a few Hz of amplitude ~100-1000 sigma_d. Measured
     bias (module tests, 20 s, sigma known): gyro within 2 % on fast-1/2, medium-1, slow-1; accel
     within 3 % on medium/slow, +50 % on fast-1/2, where the simulator's C2 truth spline (knots every
     2 samples) has jerk jumps whose sampled size is comparable to the noise (noise-free fast-1
     alone reads 0.9 sigma_d).

   :class:`NoiseCheck` gives both measurements, the one used (static when a still window exists,
   else high-frequency), the ratios measured / given, the verdict (disagreement beyond
   ``noise_factor``, default 3x, either way, on either sensor) and ``use``, the model to run with
   (``noise_policy``: ``measured`` (default) the measured densities x ``noise_inflation``, except
   a sensor measured below ``implausibly_quiet_ratio`` (1e-3) x its given density, which keeps
   the given one (noise-free data);
   ``given``; ``bounded`` the given clipped to [measured, noise_factor x measured]). Random walks
   are not measurable from seconds of data and are kept from the given model; the rate is the
   data's. White-noise levels measured at rest are a lower bound of what a window needs under
   motion (vibration, unmodelled effects): ``noise_inflation`` or ``bounded`` keep a margin.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.errors import ConfigError, InputError
from gtsam_rsvio.sensors import ImuNoise
from gtsam_rsvio.timeutil import NS_PER_S

REASONS = ("non_finite", "time_not_increasing", "out_of_range", "spike")
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ImuQualityConfig:
    """Settings of the IMU checks (units in the names)."""

    gyro_range_rad_s: float = 35.0            # |gyro| >= this on any axis: rejected (2000 deg/s)
    acc_range_m_s2: float = 16.0 * 9.80665    # |acc| >= this on any axis: rejected (16 g)
    spike_threshold_sigma: float = 25.0       # z above this: an isolated spike
    spike_half_window: int = 3                # h: neighbours n-h..n+h (excluding n)
    spike_block: int = 100                    # samples per block of the local MAD scale
    gyro_spike_scale_floor_rad_s: float = 1e-3
    acc_spike_scale_floor_m_s2: float = 1e-2
    gap_factor: float = 2.5                   # interval > this x nominal period: a gap
    static_window_s: float = 1.0              # still windows are this long
    static_step_s: float = 0.1
    static_gyro_std_max_rad_s: float = 0.025  # per axis
    static_acc_std_max_m_s2: float = 0.5      # per axis (admits rotor vibration at rest)
    static_gyro_mean_max_rad_s: float = 0.2   # |mean gyro| per axis (bias bound; excludes steady turns)
    static_acc_norm_tol_m_s2: float = 0.5     # | |mean acc| - g |
    static_quiet_ratio: float = 1.25          # the level: windows within this ratio of the quietest
    gravity_m_s2: float = 9.81
    hf_order: int = 3                         # k of the k-th difference
    noise_factor: float = 3.0                 # given vs measured disagree beyond this ratio
    noise_policy: str = "measured"            # measured | given | bounded
    noise_inflation: float = 1.0              # "measured" uses measured x this
    # "measured": a sensor measured below this fraction of its given density keeps the given
    # one: no real IMU is 1000x quieter than its model (the misstated file is 250x off
    # the other way), but noise-free data (a simulator's exact IMU: 5e-6x) are, and with them
    # every window's marginalization failed (the IMU factors weighed 1e10x the visual ones)
    implausibly_quiet_ratio: float = 1e-3

    def __post_init__(self):
        for name in ("gyro_range_rad_s", "acc_range_m_s2", "spike_threshold_sigma", "gyro_spike_scale_floor_rad_s",
                     "acc_spike_scale_floor_m_s2", "static_window_s", "static_step_s", "static_gyro_std_max_rad_s",
                     "static_acc_std_max_m_s2", "static_gyro_mean_max_rad_s", "static_acc_norm_tol_m_s2",
                     "static_quiet_ratio",
                     "gravity_m_s2", "noise_inflation", "implausibly_quiet_ratio"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"ImuQualityConfig.{name} must be positive and finite, got {v!r}")
        if not self.gap_factor > 1.0:
            raise ConfigError(f"ImuQualityConfig.gap_factor must exceed 1, got {self.gap_factor!r}")
        if not self.noise_factor > 1.0:
            raise ConfigError(f"ImuQualityConfig.noise_factor must exceed 1, got {self.noise_factor!r}")
        if self.spike_half_window < 1 or self.spike_block < 10 or not 1 <= self.hf_order <= 8:
            raise ConfigError(f"ImuQualityConfig: spike_half_window >= 1, spike_block >= 10, hf_order in 1..8 "
                              f"(got {self.spike_half_window}, {self.spike_block}, {self.hf_order})")
        if self.noise_policy not in ("measured", "given", "bounded"):
            raise ConfigError(f"ImuQualityConfig.noise_policy must be measured, given or bounded, "
                              f"got {self.noise_policy!r}")


# ----------------------------------------------------------------------------------------- faults

@dataclass(frozen=True)
class CleanReport:
    """What :func:`clean_imu` removed. ``counts``: reason -> samples (each sample counted once, under
    the first reason of :data:`REASONS` that applies); ``rejected_t_ns`` / ``rejected_reason``: one
    entry per removed sample; ``max_spike_z``: the largest spike statistic among the KEPT samples
    (the margin left to the threshold)."""

    n_input: int
    n_kept: int
    counts: dict
    rejected_t_ns: np.ndarray
    rejected_reason: tuple
    max_spike_z: float

    @property
    def n_rejected(self) -> int:
        return self.n_input - self.n_kept

    def summary(self) -> str:
        parts = [f"{k} {v}" for k, v in self.counts.items() if v]
        head = f"IMU: {self.n_rejected} of {self.n_input} samples rejected"
        return head + (f" ({', '.join(parts)})" if parts else "")


def _block_scale(dx: np.ndarray, block: int, floor: float) -> np.ndarray:
    """Per-sample robust scale (N,3) of first differences ``dx`` (N-1,3): 1.4826 MAD per block,
    the max over the block and its neighbours, floored."""
    n = dx.shape[0] + 1
    nb = max(1, int(math.ceil(n / block)))
    s = np.full((nb, 3), floor)
    for b in range(nb):
        d = dx[b * block:min((b + 1) * block, n - 1)]
        d = d[np.all(np.isfinite(d), axis=1)]
        if len(d) >= 5:
            s[b] = np.maximum(_MAD_TO_SIGMA * np.median(np.abs(d - np.median(d, axis=0)), axis=0), floor)
    s = np.maximum(s, np.maximum(np.vstack([s[:1], s[:-1]]), np.vstack([s[1:], s[-1:]])))
    return np.repeat(s, block, axis=0)[:n]


def spike_statistic(x: np.ndarray, half_window: int, block: int, floor: float,
                    exclude: np.ndarray | None = None) -> np.ndarray:
    """``z`` (N,3) of the module docstring for one sensor's samples ``x`` (N,3); NaN rows of ``x`` are
    ignored as neighbours (their own z is NaN), and so are the rows flagged in ``exclude`` (N,)."""
    h = half_window
    pad = np.full((h, 3), np.nan)
    xn = x if exclude is None else np.where(exclude[:, None], np.nan, x)
    xp = np.vstack([pad, xn, pad])
    win = np.lib.stride_tricks.sliding_window_view(xp, 2 * h + 1, axis=0)   # (N, 3, 2h+1)
    nb = np.delete(win, h, axis=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # all-NaN neighbourhoods give NaN
        med = np.nanmedian(nb, axis=2)
    scale = _block_scale(np.diff(x, axis=0), block, floor)
    return np.abs(x - med) / scale


def _spike_z(g, a, config: ImuQualityConfig, exclude=None) -> np.ndarray:
    """Per sample, the larger spike statistic of its six axes (-1 where undefined)."""
    zg = spike_statistic(g, config.spike_half_window, config.spike_block, config.gyro_spike_scale_floor_rad_s, exclude)
    za = spike_statistic(a, config.spike_half_window, config.spike_block, config.acc_spike_scale_floor_m_s2, exclude)
    return np.fmax(np.where(np.isfinite(zg), zg, -1.0).max(axis=1), np.where(np.isfinite(za), za, -1.0).max(axis=1))


def clean_imu(imu: ImuSamples, config: ImuQualityConfig = ImuQualityConfig()) -> tuple[ImuSamples, CleanReport]:
    """Remove faulty samples (module docstring, part 1); returns the kept samples and the report."""
    t = np.asarray(imu.t_ns, dtype=np.int64)
    g = np.array(imu.gyro_rad_s, dtype=float)
    a = np.array(imu.acc_m_s2, dtype=float)
    n = len(t)
    reason = np.full(n, -1, dtype=int)

    def mark(mask, k):
        reason[(reason < 0) & mask] = k

    mark(~(np.all(np.isfinite(g), axis=1) & np.all(np.isfinite(a), axis=1)), 0)
    # a stamp not after the last earlier stamp (running max: one bad stamp does not condemn the rest)
    prev_max = np.maximum.accumulate(np.concatenate([[np.iinfo(np.int64).min], t[:-1]]))
    mark(t <= prev_max, 1)
    with np.errstate(invalid="ignore"):
        mark(np.any(np.abs(g) >= config.gyro_range_rad_s, axis=1)
             | np.any(np.abs(a) >= config.acc_range_m_s2, axis=1), 2)
    bad = reason >= 0
    g[bad], a[bad] = np.nan, np.nan
    max_z = 0.0
    if n >= 2 * config.spike_half_window + 1:
        z = _spike_z(g, a, config)
        cand = z > config.spike_threshold_sigma
        if cand.any():
            # second pass: each candidate tested against neighbours without the other candidates, so
            # a good sample next to a burst (whose median the burst pulled) is kept
            z = np.where(cand, _spike_z(g, a, config, exclude=cand), z)
        mark(z > config.spike_threshold_sigma, 3)
        kept_z = z[reason < 0]
        max_z = float(kept_z.max()) if kept_z.size else 0.0
    keep = reason < 0
    counts = {r: int(np.sum(reason == k)) for k, r in enumerate(REASONS)}
    report = CleanReport(n, int(keep.sum()), counts, t[~keep].copy(),
                         tuple(REASONS[k] for k in reason[~keep]), max_z)
    kept = ImuSamples(t[keep].copy(), np.asarray(imu.gyro_rad_s)[keep].copy(), np.asarray(imu.acc_m_s2)[keep].copy())
    return kept, report


# ------------------------------------------------------------------------------------------- gaps

def nominal_period_ns(imu: ImuSamples) -> int:
    """The median interval between consecutive stamps (ns)."""
    if len(imu) < 2:
        raise InputError("fewer than 2 IMU samples: no sample period")
    return int(np.median(np.diff(np.asarray(imu.t_ns, dtype=np.int64))))


def find_gaps(imu: ImuSamples, gap_factor: float | None = None,
              config: ImuQualityConfig = ImuQualityConfig()) -> list[tuple[int, int]]:
    """``[(t_start_ns, t_end_ns), ...]``: consecutive stamps further apart than ``gap_factor`` (default
    ``config.gap_factor``) x the nominal period; t_start is the last sample before, t_end the first after."""
    k = config.gap_factor if gap_factor is None else float(gap_factor)
    if not k > 1.0:
        raise ConfigError(f"gap_factor must exceed 1, got {k!r}")
    t = np.asarray(imu.t_ns, dtype=np.int64)
    if len(t) < 2:
        return []
    dt = np.diff(t)
    idx = np.nonzero(dt > k * nominal_period_ns(imu))[0]
    return [(int(t[i]), int(t[i + 1])) for i in idx]


def uninterrupted_runs(imu: ImuSamples, config: ImuQualityConfig) -> list[slice]:
    """Index ranges of uninterrupted samples (split at the gaps)."""
    t = np.asarray(imu.t_ns, dtype=np.int64)
    if len(t) < 2:
        return [slice(0, len(t))]
    cut = np.nonzero(np.diff(t) > config.gap_factor * nominal_period_ns(imu))[0] + 1
    edges = np.concatenate([[0], cut, [len(t)]])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


# ------------------------------------------------------------------------------------------ noise

@dataclass(frozen=True)
class StillWindow:
    t_start_ns: int
    t_end_ns: int
    gyro_sigma_d_rad_s: np.ndarray      # (3,) per-axis std of the quadratic-fit residual
    acc_sigma_d_m_s2: np.ndarray        # (3,)


@dataclass(frozen=True)
class NoiseMeasurement:
    """Per-sample white-noise std (``sigma_d``, per axis and its RMS over axes) and the densities
    ``sigma_c = rms sigma_d / sqrt(rate_hz)``. ``stretches``: merged still intervals (static only)."""

    method: str                          # "static" | "high-frequency"
    rate_hz: float
    gyro_sigma_d_rad_s: np.ndarray
    acc_sigma_d_m_s2: np.ndarray
    samples: int
    stretches: tuple = ()                # ((t_start_ns, t_end_ns), ...)

    @property
    def gyroscope_noise_density(self) -> float:
        return float(np.sqrt(np.mean(self.gyro_sigma_d_rad_s ** 2)) / math.sqrt(self.rate_hz))

    @property
    def accelerometer_noise_density(self) -> float:
        return float(np.sqrt(np.mean(self.acc_sigma_d_m_s2 ** 2)) / math.sqrt(self.rate_hz))


def still_windows(imu: ImuSamples, config: ImuQualityConfig = ImuQualityConfig()) -> list[StillWindow]:
    """Every window of ``static_window_s`` (step ``static_step_s``) that passes the still test."""
    t = np.asarray(imu.t_ns, dtype=np.int64)
    if len(t) < 10:
        return []
    period = nominal_period_ns(imu)
    win_ns, step_ns = int(round(config.static_window_s * NS_PER_S)), int(round(config.static_step_s * NS_PER_S))
    min_samples = int(0.9 * win_ns / period)
    out = []
    for t0 in range(int(t[0]), int(t[-1]) - win_ns + 1, step_ns):
        a, b = np.searchsorted(t, [t0, t0 + win_ns])
        if b - a < max(min_samples, 10):
            continue
        gw, aw = imu.gyro_rad_s[a:b], imu.acc_m_s2[a:b]
        if (np.std(gw, axis=0).max() >= config.static_gyro_std_max_rad_s
                or np.std(aw, axis=0).max() >= config.static_acc_std_max_m_s2
                or np.abs(gw.mean(axis=0)).max() >= config.static_gyro_mean_max_rad_s
                or abs(np.linalg.norm(aw.mean(axis=0)) - config.gravity_m_s2) >= config.static_acc_norm_tol_m_s2):
            continue
        tt = (t[a:b] - t[a]).astype(float) / NS_PER_S
        V = np.vander(tt - tt.mean(), 3)
        res = np.column_stack([gw, aw]) - V @ np.linalg.lstsq(V, np.column_stack([gw, aw]), rcond=None)[0]
        sd = np.sqrt(np.sum(res ** 2, axis=0) / (len(tt) - 3))
        out.append(StillWindow(int(t0), int(t0 + win_ns), sd[:3], sd[3:]))
    return out


def static_noise(imu: ImuSamples, config: ImuQualityConfig = ImuQualityConfig()) -> NoiseMeasurement | None:
    """The noise level of the still windows (median over windows, per axis), or None without one."""
    wins = still_windows(imu, config)
    if not wins:
        return None
    stretches: list[list[int]] = []
    for w in wins:
        if stretches and w.t_start_ns <= stretches[-1][1]:
            stretches[-1][1] = w.t_end_ns
        else:
            stretches.append([w.t_start_ns, w.t_end_ns])
    t = np.asarray(imu.t_ns, dtype=np.int64)
    n = int(sum(int(np.diff(np.searchsorted(t, s))[0]) for s in stretches))
    return NoiseMeasurement("static", NS_PER_S / nominal_period_ns(imu),
                            _quietest(np.array([w.gyro_sigma_d_rad_s for w in wins]), config.static_quiet_ratio),
                            _quietest(np.array([w.acc_sigma_d_m_s2 for w in wins]), config.static_quiet_ratio), n,
                            tuple((int(a), int(b)) for a, b in stretches))


def _quietest(sd: np.ndarray, ratio: float) -> np.ndarray:
    """Per-axis median of the windows (rows of ``sd``) whose RMS level is within ``ratio`` of the
    lowest: a window that takes in the start of a motion (still by the thresholds, but moving by
    more than the noise) does not raise the level; a long rest still averages over its windows."""
    level = np.sqrt(np.mean(sd ** 2, axis=1))
    return np.median(sd[level <= ratio * level.min()], axis=0)


def hf_noise(imu: ImuSamples, config: ImuQualityConfig = ImuQualityConfig()) -> NoiseMeasurement:
    """The noise level from the k-th differences (module docstring), over the whole sequence."""
    k = config.hf_order
    c = math.comb(2 * k, k)
    dg, da = [], []
    for r in uninterrupted_runs(imu, config):
        if r.stop - r.start > k:
            dg.append(np.diff(imu.gyro_rad_s[r], n=k, axis=0))
            da.append(np.diff(imu.acc_m_s2[r], n=k, axis=0))
    if not dg:
        raise InputError(f"too few uninterrupted IMU samples for a difference of order {k}")
    dg, da = np.vstack(dg), np.vstack(da)
    return NoiseMeasurement("high-frequency", NS_PER_S / nominal_period_ns(imu),
                            _MAD_TO_SIGMA * np.median(np.abs(dg), axis=0) / math.sqrt(c),
                            _MAD_TO_SIGMA * np.median(np.abs(da), axis=0) / math.sqrt(c), int(len(dg)))


@dataclass(frozen=True)
class NoiseCheck:
    """The given IMU noise model against the data (module docstring, part 3).

    ``measured``: the measurement used (``static`` when a still window exists, else
    ``high_frequency``); ratios are measured / given densities; ``disagrees``: a ratio outside
    [1 / factor, factor]; ``use``: the model to run with; ``message``: one line for the log.
    """

    given: ImuNoise
    measured: NoiseMeasurement
    static: NoiseMeasurement | None
    high_frequency: NoiseMeasurement
    gyro_ratio: float
    acc_ratio: float
    factor: float
    gyro_disagrees: bool
    acc_disagrees: bool
    use: ImuNoise
    policy: str
    message: str = field(default="")

    @property
    def disagrees(self) -> bool:
        return self.gyro_disagrees or self.acc_disagrees

    @property
    def gyroscope_noise_density(self) -> float:
        return self.measured.gyroscope_noise_density

    @property
    def accelerometer_noise_density(self) -> float:
        return self.measured.accelerometer_noise_density


def check_noise(imu: ImuSamples, given: ImuNoise, config: ImuQualityConfig = ImuQualityConfig()) -> NoiseCheck:
    """Measure the white-noise densities (static first, else high-frequency) and judge ``given``."""
    st = static_noise(imu, config)
    hf = hf_noise(imu, config)
    m = st if st is not None else hf
    mg, ma = m.gyroscope_noise_density, m.accelerometer_noise_density
    rg, ra = mg / given.gyroscope_noise_density, ma / given.accelerometer_noise_density
    f = config.noise_factor
    dis_g, dis_a = not (1 / f <= rg <= f), not (1 / f <= ra <= f)
    quiet: list[str] = []
    if config.noise_policy == "given":
        ug, ua = given.gyroscope_noise_density, given.accelerometer_noise_density
    elif config.noise_policy == "bounded":
        ug = float(np.clip(given.gyroscope_noise_density, mg, f * mg))
        ua = float(np.clip(given.accelerometer_noise_density, ma, f * ma))
    else:
        ug, ua = mg * config.noise_inflation, ma * config.noise_inflation
        quiet = [name for name, r in (("gyroscope", rg), ("accelerometer", ra)) if r < config.implausibly_quiet_ratio]
        if "gyroscope" in quiet:
            ug = given.gyroscope_noise_density
        if "accelerometer" in quiet:
            ua = given.accelerometer_noise_density
    use = ImuNoise(ug, given.gyroscope_random_walk, ua, given.accelerometer_random_walk, float(m.rate_hz))
    where = (f"{m.method}, {len(m.stretches)} still stretch(es) from "
             f"{(m.stretches[0][0] - int(imu.t_ns[0])) / NS_PER_S:.2f} s" if m.stretches else m.method)
    msg = (f"IMU noise measured ({where}): gyro {mg:.3g} rad/s/sqrt(Hz) = {rg:.2g} x given, "
           f"accel {ma:.3g} m/s^2/sqrt(Hz) = {ra:.2g} x given")
    if dis_g or dis_a:
        msg += (f"; the given model disagrees beyond {f:g}x on "
                + " and ".join(s for s, d in (("the gyroscope", dis_g), ("the accelerometer", dis_a)) if d))
    if config.noise_policy == "measured" and quiet:
        msg += (f"; the {' and '.join(quiet)} measured below {config.implausibly_quiet_ratio:g} x given "
                "(noise-free data?): the given level kept for it")
    msg += f"; using {config.noise_policy} (gyro {ug:.3g}, accel {ua:.3g})"
    return NoiseCheck(given, m, st, hf, rg, ra, f, dis_g, dis_a, use, config.noise_policy, msg)
