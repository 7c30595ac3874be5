"""The truth profiles: speeds as specified, inside the room, derivatives consistent, docs true."""

from __future__ import annotations

import re

import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.simulation import profiles
from gtsam_rsvio.simulation.profiles import PROFILES, ROOM_MAX_M, ROOM_MIN_M, profile_statistics, truth_spline
from gtsam_rsvio.trajectory.so3 import log_np


def test_six_profiles_named_like_whu_rsvi_and_the_mixed_one():
    assert sorted(PROFILES) == sorted([f"{s}-{k}" for s in ("fast", "medium", "slow") for k in (1, 2)] + ["mixed-1"])


def test_mixed_is_slow_then_fast_then_slow():
    """mixed-1 is slow-1 before the blend (to the trapezoid's 3e-8 m; 1e-6 m allows 30x), moves
    like fast-1 in the middle (RMS rates within 5 % of fast-1's over the same 14 s; the shake's
    phase differs, the lap shape is the same) and slows down again."""
    t = np.arange(0.0, 60.0, 0.001)
    mixed = truth_spline("mixed-1", -0.1, 60.1).evaluate(t)
    slow = truth_spline("slow-1", -0.1, 60.1).evaluate(t)
    fast = truth_spline("fast-1", -0.1, 60.1).evaluate(t)
    early = t < profiles.MIXED_FAST_S[0] - 0.1
    assert np.abs(mixed.p_W_B[early] - slow.p_W_B[early]).max() < 1e-6

    def rms(x, sl):
        return float(np.sqrt((np.linalg.norm(x[sl], axis=1) ** 2).mean()))

    mid = (t > 23.0) & (t < 37.0)
    late = t > profiles.MIXED_FAST_S[1] + profiles.MIXED_BLEND_S
    assert rms(mixed.omega_B, mid) == pytest.approx(rms(fast.omega_B, mid), rel=0.05)
    assert rms(mixed.acc_W, mid) == pytest.approx(rms(fast.acc_W, mid), rel=0.05)
    assert rms(mixed.omega_B, late) < 1.0 and rms(mixed.omega_B, early) < 1.0


@pytest.fixture(scope="module")
def stats():
    return {name: profile_statistics(name, 60.0, 200.0) for name in PROFILES}


def test_speeds_as_specified(stats):
    for k in (1, 2):
        fast, med, slow = stats[f"fast-{k}"], stats[f"medium-{k}"], stats[f"slow-{k}"]
        # fast: violent handheld (TUM-RSVI seq09/10): > 3 rad/s and > 10 m/s^2
        assert fast["peak_omega_rad_s"] > 3.0 and fast["peak_acc_m_s2"] > 10.0
        # slow: walking with a phone: below 1 rad/s and 1.5 m/s^2
        assert slow["peak_omega_rad_s"] < 1.0 and slow["peak_acc_m_s2"] < 1.5
        assert slow["peak_omega_rad_s"] < med["peak_omega_rad_s"] < fast["peak_omega_rad_s"]
        assert slow["rms_acc_m_s2"] < med["rms_acc_m_s2"] < fast["rms_acc_m_s2"]
        for s in (fast, med, slow):
            assert s["inside_room"]


def test_docstring_table_is_the_measured_one():
    """The table in the module docstring was produced by profile_statistics (60 s at 1 kHz)."""
    rows = re.findall(r"^\| (\S+-\d) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$",
                      profiles.__doc__, re.M)
    assert len(rows) == len(PROFILES) == 7
    for name, *vals in rows:
        s = profile_statistics(name, 60.0, 1000.0)
        measured = [s["peak_omega_rad_s"], s["rms_omega_rad_s"], s["peak_acc_m_s2"], s["rms_acc_m_s2"],
                    s["peak_speed_m_s"]]
        np.testing.assert_allclose([float(v) for v in vals], measured, atol=0.006, err_msg=name)


@pytest.mark.parametrize("name", ["fast-1", "fast-2"])
def test_truth_derivatives_are_consistent(name):
    """omega_B and acc_W of the spline match finite differences of its own poses (central, h = 1e-4 s:
    truncation ~ h^2 |third derivative| / 6 ~ 1e-6 relative) - one object, consistent derivatives."""
    sp = truth_spline(name, -0.5, 10.5)
    h = 1e-4
    t = np.linspace(3.0, 9.0, 97) + 0.0037   # no knot (multiple of 0.01 s) within h
    e0, ep, em = sp.evaluate(t), sp.evaluate(t + h), sp.evaluate(t - h)
    w_fd = np.array([log_np(a.T @ b) for a, b in zip(em.R_W_B, ep.R_W_B)]) / (2 * h)
    np.testing.assert_allclose(w_fd, e0.omega_B, atol=2e-4 * np.abs(e0.omega_B).max())
    v_fd = (ep.p_W_B - em.p_W_B) / (2 * h)
    a_fd = (ep.p_W_B - 2 * e0.p_W_B + em.p_W_B) / h ** 2
    np.testing.assert_allclose(v_fd, e0.v_W_B, atol=1e-5)
    np.testing.assert_allclose(a_fd, e0.acc_W, atol=1e-3)
    # C2: acceleration continuous across a knot, jerk (piecewise constant) is not
    knot = sp.knot_time(500)
    a_l, a_r = sp.evaluate(knot - 1e-9).acc_W[0], sp.evaluate(knot + 1e-9).acc_W[0]
    assert np.abs(a_l - a_r).max() < 1e-5


def test_rest_then_motion_and_inside_room():
    sp = truth_spline("fast-2", -1.0, 61.0)
    ev = sp.evaluate(np.linspace(0.0, profiles.STILL_S - 2 * sp.dt_s, 50))  # support: 2 knots ahead
    assert np.abs(ev.v_W_B).max() < 1e-12 and np.abs(ev.omega_B).max() < 1e-12
    ev = sp.evaluate(np.linspace(0, 60, 6001))
    assert np.all(ev.p_W_B > ROOM_MIN_M) and np.all(ev.p_W_B < ROOM_MAX_M)


def test_bad_profile_and_interval():
    with pytest.raises(ConfigError, match="unknown"):
        truth_spline("fast-3", 0, 1)
    with pytest.raises(ConfigError):
        truth_spline("fast-1", 1.0, 1.0)
