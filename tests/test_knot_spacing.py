"""The knot spacing measured from the IMU (estimator/knot_spacing.py).

The effect is hidden in generated IMU data whose bandwidth is known (sinusoids at set
frequencies over white noise), so the right answer comes from the signal, not from the code:
noise alone or slow motion needs no finer spline than the coarsest candidate, a fast sinusoid
needs a finer one, and a faster one no coarser. The simulator's profiles are checked last.
"""

from __future__ import annotations

import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.sensors import ImuSamples
from gtsam_rsvio.estimator.knot_spacing import (FALLBACK_KNOT_DT_S, KnotSpacingConfig, bspline_design,
                                                 choose_knot_spacing, residual_variance)

RATE_HZ = 200.0
SIGMA_G = 0.003     # rad/s per sample, the simulator's order
SIGMA_A = 0.03      # m/s^2 per sample


def _imu(seconds: float, gyro_fn=None, acc_fn=None, seed: int = 0, drop=None) -> ImuSamples:
    rng = np.random.default_rng(seed)
    t_s = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    if drop is not None:
        t_s = t_s[(t_s < drop[0]) | (t_s >= drop[1])]
    g = np.zeros((len(t_s), 3)) if gyro_fn is None else gyro_fn(t_s)
    a = np.tile([0.0, 0.0, 9.81], (len(t_s), 1)) if acc_fn is None else acc_fn(t_s)
    g = g + SIGMA_G * rng.standard_normal(g.shape)
    a = a + SIGMA_A * rng.standard_normal(a.shape)
    return ImuSamples(t_ns=np.round(t_s * 1e9).astype(np.int64) + 10**18, gyro_rad_s=g, acc_m_s2=a)


def _sine_acc(f_hz: float, amp: float):
    def fn(t):
        a = np.tile([0.0, 0.0, 9.81], (len(t), 1))
        a[:, 0] += amp * np.sin(2 * np.pi * f_hz * t)
        return a
    return fn


def test_basis_partition_of_unity_and_exact_polynomials():
    """A B-spline basis sums to 1, and a degree-d spline reproduces any degree-d polynomial
    (rounding only: the tolerance is 1e-9 of the signal's size)."""
    t = np.sort(np.random.default_rng(1).uniform(0.0, 1.0, 300))
    for degree in (1, 2):
        A = bspline_design(t, 0.0, 0.07, degree)
        assert np.allclose(A.sum(axis=1), 1.0, atol=1e-12)
        x = np.polyval(np.arange(1.0, degree + 2.0), t)[:, None]
        assert residual_variance(t, x, 0.07, degree) < 1e-18 * float((x * x).mean())
    with pytest.raises(ValueError):
        bspline_design(t, 0.0, 0.07, 3)


def test_residual_level_is_the_white_noise_at_every_spacing():
    """``RSS / (n - m)`` is unbiased: white noise of sigma gives sigma^2 at any spacing. 40 s of
    3 axes at 200 Hz is >= 18000 degrees of freedom, so the variance's relative standard error
    is <= 1.1 %; 5 % is over 4 standard errors."""
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 40.0, 1.0 / RATE_HZ)
    x = 0.7 * rng.standard_normal((len(t), 3))
    for dt in (0.05, 0.02):
        for degree in (1, 2):
            assert residual_variance(t, x, dt, degree) == pytest.approx(0.49, rel=0.05)


def test_noise_and_slow_motion_keep_the_coarsest_spacing():
    assert choose_knot_spacing(_imu(20.0, seed=3)).dt_s == 0.05
    slow = _imu(20.0, acc_fn=_sine_acc(0.5, 2.0), seed=4,
                gyro_fn=lambda t: np.stack([0.5 * np.sin(2 * np.pi * 0.4 * t), 0 * t, 0 * t], axis=1))
    c = choose_knot_spacing(slow)
    assert c.dt_s == 0.05 and c.reason == "the coarsest candidate holds the motion"


def test_a_fast_rotation_alone_needs_no_finer_spline_for_the_accelerometer():
    """A constant 20 rad/s spin about x with gravity only: the specific force in the body frame
    is a 3.2 Hz sinusoid of 9.81 m/s^2 on y and z (which 0.05 s knots misfit by ~40 sigma),
    but in the world frame it is constant. The rotation into the window's first frame (the
    module's maths) must see that: coarsest."""
    w = 20.0

    def acc(t):
        return np.stack([0 * t, 9.81 * np.sin(w * t), 9.81 * np.cos(w * t)], axis=1)

    c = choose_knot_spacing(_imu(20.0, gyro_fn=lambda t: np.tile([w, 0.0, 0.0], (len(t), 1)), acc_fn=acc, seed=5))
    assert c.dt_s == 0.05, c.message()


@pytest.mark.parametrize("sensor", ["gyro", "accelerometer"])
def test_fast_motion_needs_a_finer_spline_and_faster_no_coarser(sensor):
    """A sinusoid far above a knot spacing's bandwidth misfits it: 6 Hz of 8 m/s^2 (or 3 rad/s)
    is ~300 (~1000) sigma per sample, so the 0.05 s spline cannot hold it and a finer one is
    chosen; at 8 Hz the choice is no coarser than at 6 Hz."""
    def make(f):
        if sensor == "gyro":
            return _imu(20.0, seed=6, gyro_fn=lambda t: np.stack([3.0 * np.sin(2 * np.pi * f * t), 0 * t, 0 * t], 1))
        return _imu(20.0, seed=6, acc_fn=_sine_acc(f, 8.0))

    c6, c8 = choose_knot_spacing(make(6.0)), choose_knot_spacing(make(8.0))
    assert c6.dt_s < 0.05 and c8.dt_s <= c6.dt_s, (c6.message(), c8.message())
    assert sensor[:4] in c6.reason
    # the chosen spacing passes and the next coarser fails, as the reported ratios say
    k = c6.candidates_s.index(c6.dt_s)
    ratios = c6.gyro_ratio if sensor == "gyro" else c6.acc_ratio
    assert ratios[k] <= 9.0 < ratios[k - 1]            # the default factor 3, squared


def test_gaps_short_records_and_low_rates_fall_back_with_a_reason():
    gapped = _imu(5.0, acc_fn=_sine_acc(6.0, 8.0), seed=7, drop=(1.5, 2.5))
    c = choose_knot_spacing(gapped)
    assert c.windows == 1 and c.dt_s < 0.05           # the gap splits 5 s into 1.5 s and 2.5 s
    short = choose_knot_spacing(_imu(1.5, seed=8))
    assert short.dt_s == FALLBACK_KNOT_DT_S and "too few" in short.reason
    with pytest.raises(ConfigError):
        KnotSpacingConfig(candidates_s=(0.05, -0.01))
    with pytest.raises(ConfigError):
        KnotSpacingConfig(window_s=0.08)


def test_misfit_floor_is_the_data_not_the_stated_noise():
    """The choice uses no noise model: 10x the white noise (a worse sensor, or a misstated
    calibration) over slow motion still gets the coarsest spacing."""
    rng = np.random.default_rng(9)
    imu = _imu(20.0, seed=9)
    noisy = ImuSamples(imu.t_ns, imu.gyro_rad_s + 10 * SIGMA_G * rng.standard_normal(imu.gyro_rad_s.shape),
                       imu.acc_m_s2 + 10 * SIGMA_A * rng.standard_normal(imu.acc_m_s2.shape))
    assert choose_knot_spacing(noisy).dt_s == 0.05


@pytest.mark.parametrize("profile,want", [("fast-2", 0.03), ("medium-2", 0.05), ("slow-2", 0.05)])
def test_simulated_profiles(profile, want):
    """The simulator's profiles, seed 13 (not a seed the policy was looked at with: 0, 5, 31):
    fast misfits 0.04 s knots 10x in variance (beyond 3^2) and 0.03 s 3.6x, medium and slow hold
    at 0.05 s."""
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    sim = simulate(SimConfig(profile=profile, duration_s=8.0, seed=13, mode="features").validate())
    assert choose_knot_spacing(sim.sequence.imu).dt_s == want


def test_the_cli_and_the_config_files_parse_the_spacing_the_same_way():
    """One parser (parse_knot_spacing) for a config file's knot_spacing_s and --knot-spacing-s;
    the option keeps "auto" apart from "not given" (None)."""
    import click

    from gtsam_rsvio.commands._types import KNOT_SPACING
    from gtsam_rsvio.errors import ConfigError
    from gtsam_rsvio.estimator.knot_spacing import parse_knot_spacing

    assert parse_knot_spacing("auto", "x") is None and parse_knot_spacing(None, "x") is None
    assert parse_knot_spacing(" Auto ", "x") is None and parse_knot_spacing("0.03", "x") == 0.03
    assert KNOT_SPACING.convert("auto", None, None) == "auto" and KNOT_SPACING.convert("0.03", None, None) == 0.03
    for bad in ("-1", "0", "nan", "inf", "fast"):
        with pytest.raises(ConfigError, match="must be seconds > 0 or auto"):
            parse_knot_spacing(bad, "x")
        with pytest.raises(click.BadParameter, match="must be seconds > 0 or auto"):
            KNOT_SPACING.convert(bad, None, None)


# ---- knots placed by the motion within a run (AdaptiveKnots) ----------------------------------

def _slow_then_fast(seconds: float = 12.0, t_fast=(4.0, 8.0), seed: int = 11) -> ImuSamples:
    """0.4 Hz of 0.5 rad/s outside ``t_fast``, 6 Hz of 3 rad/s inside (the fast test's signal)."""
    def gyro(t):
        fast = (t >= t_fast[0]) & (t < t_fast[1])
        x = np.where(fast, 3.0 * np.sin(2 * np.pi * 6.0 * t), 0.5 * np.sin(2 * np.pi * 0.4 * t))
        return np.stack([x, 0 * t, 0 * t], axis=1)
    return _imu(seconds, gyro_fn=gyro, seed=seed)


def _rule(imu: ImuSamples, **kw):
    from gtsam_rsvio.estimator.knot_spacing import AdaptiveKnots, AdaptiveKnotsConfig

    t_s = (imu.t_ns - imu.t_ns[0]) * 1e-9
    return AdaptiveKnots(t_s, imu.gyro_rad_s, imu.acc_m_s2, AdaptiveKnotsConfig(**kw))


def test_adaptive_knots_follow_the_motion_causally():
    """Measured on the 0.6 s before each time: coarsest in the slow stretches, finer in the
    fast one (the signal the whole-recording test says needs < 0.05 s), coarse again after."""
    rule = _rule(_slow_then_fast())
    assert rule.measured_spacing_s(3.9) == 0.05                      # slow: the window ends before 4 s
    assert rule.measured_spacing_s(6.0) < 0.05                       # inside the fast stretch
    assert rule.measured_spacing_s(4.3) < 0.05                       # 0.3 s into it: seen already
    assert rule.measured_spacing_s(11.0) == 0.05                     # slow again


def test_adaptive_spacing_changes_by_at_most_the_step_ratio_within_the_candidates():
    """Placing knots through the stretch: every step within max_step_ratio (1.5) of the last,
    all inside [0.02, 0.05] s, finer than 0.04 s in the fast stretch and 0.05 s at the end."""
    rule = _rule(_slow_then_fast())
    t, prev, placed = 1.0, 0.05, []
    while t < 11.9:
        dt = rule.next_spacing_s(prev, t)
        assert prev / 1.5 - 1e-12 <= dt <= prev * 1.5 + 1e-12 and 0.02 - 1e-12 <= dt <= 0.05 + 1e-12
        placed.append((t, dt))
        t, prev = t + dt, dt
    fast = [dt for tk, dt in placed if 5.0 < tk < 8.0]
    assert max(fast) < 0.04 and placed[-1][1] == 0.05
    assert rule.summary()["knots_placed"] == len(placed) and rule.summary()["spacing_min_s"] < 0.04


def test_adaptive_knots_keep_the_spacing_without_enough_uninterrupted_imu():
    """An IMU gap inside the window: only the samples after it count; with less than 80 % of a
    window after the gap the previous spacing is kept."""
    imu = _imu(6.0, seed=12, drop=(3.0, 3.5), gyro_fn=lambda t: np.stack([3.0 * np.sin(2 * np.pi * 6.0 * t),
                                                                         0 * t, 0 * t], 1))
    rule = _rule(imu)
    assert rule.measured_spacing_s(3.7) is None                      # 0.2 s since the gap
    assert rule.next_spacing_s(0.04, 3.7) == 0.04
    assert rule.measured_spacing_s(4.3) < 0.05                       # 0.8 s after it: measured
    with pytest.raises(ConfigError):
        _rule(imu, max_step_ratio=1.0)
