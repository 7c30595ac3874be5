"""Plausibility of readout fits and an error bar that covers the windows' spread (issue 16,
item 5; gtsam_rsvio/diagnose/readout_checks.py). Fits are built by hand (no solve): the checks
read only their numbers."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from gtsam_rsvio.diagnose.gyro_readout import ReadoutFit
from gtsam_rsvio.diagnose.readout_checks import (MAX_GYRO_BIAS_RAD_S, MAX_ROTATION_CHANGE_DEG, rotation_angle_deg,
                                                 rotation_outliers, spread_check, window_flags)
from gtsam_rsvio.diagnose.readout_windows import ReadoutWindow, WindowedReadout

R_CAL = Rotation.from_euler("xyz", [90.0, 0.0, -90.0], degrees=True).as_matrix()


def _fit(readout_ms=20.0, se_ms=0.5, bias=(0.01, -0.005, 0.002), R=R_CAL, cost=100.0, hypotheses=None):
    ld = readout_ms * 1e-3 / 480
    return ReadoutFit(ld, se_ms * 1e-3 / 480, readout_ms * 1e-3, se_ms * 1e-3, 0.01, 1e-4, np.asarray(R), np.asarray(bias, float),
                      cost, 0.3, 500, 2.0, hypotheses or {})


def _turned(deg, axis=(0.0, 0.0, 1.0)):
    """R_CAL turned by ``deg`` about ``axis`` (any length)."""
    u = np.asarray(axis, dtype=float)
    return R_CAL @ Rotation.from_rotvec(np.radians(deg) * u / np.linalg.norm(u)).as_matrix()


def test_a_plausible_fit_has_no_flags():
    assert window_flags(_fit(), R_CAL) == []
    assert window_flags(_fit(R=_turned(2.0)), R_CAL) == []        # a calibration 2 degrees off: plausible


def test_the_issue_16_clip_is_flagged_twice():
    """The RealSense clip of issue 16: 145 degrees from the calibration, gyro bias 0.19 rad/s."""
    f = _fit(readout_ms=21.5, se_ms=1.1, bias=(0.0, 0.19, 0.0), R=_turned(145.0, (1.0, 0.0, 0.0)))
    flags = window_flags(f, R_CAL)
    assert len(flags) == 2
    assert "gyro bias 0.190 rad/s" in flags[0] and "145.0 deg from the calibration" in flags[1]
    # without a calibration the bias still gives it away; with the rotation held it is not fitted
    assert len(window_flags(f)) == 1 and len(window_flags(f, R_CAL, rotation_held=True)) == 1
    assert MAX_GYRO_BIAS_RAD_S == 0.1


def test_a_held_hypothesis_that_fits_better_marks_a_local_minimum():
    better = {"17.2 ms": {"readout_s": 17.2e-3, "cost": 95.0, "line_delay_s": 17.2e-3 / 480}}
    worse = {"17.2 ms": {"readout_s": 17.2e-3, "cost": 140.0, "line_delay_s": 17.2e-3 / 480}}
    assert "local minimum" in window_flags(_fit(hypotheses=better))[0]
    assert window_flags(_fit(hypotheses=worse)) == []
    # within the tolerance (equal costs: the free fit reached the held value's minimum)
    same = {"20 ms": {"readout_s": 20e-3, "cost": 100.0 * (1 - 1e-6), "line_delay_s": 20e-3 / 480}}
    assert window_flags(_fit(hypotheses=same)) == []


def test_rotation_outliers_against_the_windows_medoid():
    Rs = [_turned(a, ax) for a, ax in ((0.3, (1, 0, 0)), (0.2, (0, 1, 0)), (0.4, (0, 0, 1)), (0.1, (1, 1, 0)))]
    assert rotation_outliers(Rs) == [None] * 4
    flags = rotation_outliers(Rs + [_turned(90.0, (0, 1, 0))])
    assert flags[:4] == [None] * 4 and "deg from the windows' medoid" in flags[4]
    # two windows: no majority; more than the bar apart, both are set aside
    two = rotation_outliers([R_CAL, _turned(MAX_ROTATION_CHANGE_DEG + 1.0)])
    assert two[0] is not None and two[0] == two[1]
    assert rotation_outliers([R_CAL, _turned(1.0)]) == [None, None]
    assert rotation_outliers([R_CAL]) == [None]
    assert abs(rotation_angle_deg(R_CAL, _turned(33.0, (1, 2, 3))) - 33.0) < 1e-9


def test_spread_check_errors_that_hold_and_errors_that_do_not():
    """n = 200 windows: with the right errors the Birge ratio is 1 +- 1/sqrt(2 dof) = 0.05 (bound
    0.2, 4 sigma); with errors 4x too small it is 4 +- 0.2 (bounds 3.2-4.8)."""
    rng = np.random.default_rng(7)
    se = rng.uniform(0.2, 0.6, 200)
    right = spread_check(20.0 + rng.normal(0.0, se), se)
    assert abs(right["birge_ratio"] - 1.0) < 0.2 and not right["understated"]
    assert right["se"] == right["formal_se"] * max(1.0, right["birge_ratio"])
    low = spread_check(20.0 + rng.normal(0.0, 4.0 * se), se)
    assert 3.2 < low["birge_ratio"] < 4.8 and low["understated"] and "scatter" in low["note"]
    one = spread_check(np.array([20.0]), np.array([0.3]))
    assert one["se"] == 0.3 and one["dof"] == 0 and "one window" in one["note"]


def test_the_covering_error_covers_where_the_formal_one_does_not():
    """5 windows whose true errors are 3x their formal ones, 500 trials: the formal 95 % interval
    covers the truth with P(|z| < 1.96 / 3) = 0.50; scaled by the Birge ratio it is about a
    Student t with 4 dof, P(|t| < 1.96) = 0.88 (a little more with the ratio floored at 1).
    Binomial std over 500 trials 0.02: bounds 0.6 and 0.8."""
    rng = np.random.default_rng(11)
    hit_formal = hit_cover = 0
    for _ in range(500):
        se = rng.uniform(0.2, 0.6, 5)
        sc = spread_check(20.0 + rng.normal(0.0, 3.0 * se), se)
        hit_formal += abs(sc["mean"] - 20.0) < 1.96 * sc["formal_se"]
        hit_cover += abs(sc["mean"] - 20.0) < 1.96 * sc["se"]
    assert hit_formal / 500 < 0.6 and hit_cover / 500 > 0.8


def test_the_summary_keeps_implausible_windows_out():
    """Three plausible windows at 20.0 / 20.4 / 19.8 ms and one with a gyro bias of 0.3 rad/s at
    7.5 ms: the median and mean are the three's, the fourth is listed with its reason."""
    ws = []
    for i, (r, b) in enumerate(((20.0, 0.01), (20.4, 0.01), (7.5, 0.3), (19.8, 0.01))):
        w = ReadoutWindow(10 * i, 10 * i + 10, 3.0 * i, 3.0 * i + 2.9, fit=_fit(r, bias=(b, 0, 0)), measurable=True)
        w.flags = window_flags(w.fit)
        ws.append(w)
    s = WindowedReadout(ws, 3.0).summary()
    assert s["measurable_windows"] == 4 and s["kept_windows"] == 3
    assert abs(s["readout_median_s"] - 20.0e-3) < 1e-12
    assert len(s["set_aside"]) == 1 and s["set_aside"][0]["t_start_s"] == 6.0
    assert "gyro bias 0.300" in s["set_aside"][0]["flags"][0]
    assert s["readout_mean_se_s"] >= s["readout_mean_formal_se_s"] > 0


def test_a_negative_readout_is_flagged():
    """rs_phone's Honor clip on v: -2.13 +- 0.31 ms (7 errors below 0); -0.2 +- 0.3 ms is noise."""
    assert "negative" in window_flags(_fit(readout_ms=-2.13, se_ms=0.31))[0]
    assert window_flags(_fit(readout_ms=-0.2, se_ms=0.3)) == []
