"""Least-squares spline fit to sampled trajectories."""

import math

import numpy as np
import pytest

from gtsam_rsvio.errors import RsvioError
from gtsam_rsvio.trajectory.fit import FitConfig, fit_spline
from gtsam_rsvio.trajectory.so3 import exp_np, log_np
from gtsam_rsvio.trajectory.spline import SplitSpline


def _truth_spline(seed=0, n=30, dt=0.05):
    rng = np.random.default_rng(seed)
    R = [np.eye(3)]
    for _ in range(n - 1):
        R.append(R[-1] @ exp_np(rng.normal(size=3) * 0.1))
    p = np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0)
    return SplitSpline(dt, 0.0, np.array(R), p)


def test_fit_recovers_a_spline_exactly():
    truth = _truth_spline()
    t = np.arange(truth.t_min, truth.t_max, 0.005)
    ev = truth.evaluate(t)
    sp = fit_spline(t, ev.R_W_B, ev.p_W_B, truth.dt_s, t_origin_s=truth.t_origin_s)
    # the data come from a spline of the same layout: the fit is exact up to LM's tolerance
    t_in = t[(t >= sp.t_min) & (t < sp.t_max)]
    e, et = sp.evaluate(t_in), truth.evaluate(t_in)
    assert np.abs(e.p_W_B - et.p_W_B).max() < 1e-6
    assert max(np.linalg.norm(log_np(a.T @ b)) for a, b in zip(e.R_W_B, et.R_W_B)) < 1e-6


def test_fit_with_angular_velocity_and_noise():
    truth = _truth_spline(seed=1)
    t = np.arange(truth.t_min, truth.t_max, 0.005)
    ev = truth.evaluate(t)
    rng = np.random.default_rng(2)
    R_noisy = np.array([R @ exp_np(rng.normal(size=3) * 1e-3) for R in ev.R_W_B])
    p_noisy = ev.p_W_B + rng.normal(size=ev.p_W_B.shape) * 1e-3
    w_noisy = ev.omega_B + rng.normal(size=ev.omega_B.shape) * 1e-2
    sp = fit_spline(t, R_noisy, p_noisy, truth.dt_s, omega_B=w_noisy,
                    config=FitConfig(1e-3, 1e-3, 1e-2), t_origin_s=truth.t_origin_s)
    e = sp.evaluate(t)
    # 10 samples per knot with 1 mm / 1 mrad noise: the fitted curve averages it down by
    # ~sqrt(10); 1 mm is a 3-sigma-plus bound on the RMS error
    assert np.sqrt(np.mean(np.sum((e.p_W_B - ev.p_W_B) ** 2, axis=1))) < 1e-3
    assert np.sqrt(np.mean(np.sum((e.omega_B - ev.omega_B) ** 2, axis=1))) < 1e-2


def test_fit_bridges_a_gap_without_singularity():
    truth = _truth_spline(seed=3)
    t = np.arange(truth.t_min, truth.t_max, 0.005)
    keep = (t < 0.4) | (t > 0.7)  # 0.3 s without samples: 6 knots unsupported by data
    ev = truth.evaluate(t[keep])
    sp = fit_spline(t[keep], ev.R_W_B, ev.p_W_B, truth.dt_s, t_origin_s=truth.t_origin_s)
    assert np.isfinite(sp.p_cp).all() and np.isfinite(sp.R_cp).all()
    e = sp.evaluate(t[keep])
    assert np.abs(e.p_W_B - ev.p_W_B).max() < 1e-4


def test_fit_rejects_bad_samples():
    t = np.array([0.0, 0.1, 0.1])
    with pytest.raises(RsvioError, match="increasing"):
        fit_spline(t, np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 3)), 0.05)
    with pytest.raises(RsvioError, match="matching"):
        fit_spline(np.array([0.0, 0.1]), np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 3)), 0.05)


def test_the_fit_covers_a_last_sample_that_falls_on_a_knot_in_floating_point():
    """Found on an independent sequence (seed 102, speed 1.4, 0.05 s knots): the last sample 9
    spacings after the origin computed to 8.999... spacings, floor() gave one control point too
    few and the spline's valid interval ended at the last sample itself (it is half-open), so
    the run stopped. Here the same arithmetic (t0 = 0.3 s, 0.1 s knots, the precondition
    asserted): the fit adds the control point and the sample is inside."""
    t_origin, dt = 0.3, 0.1
    t = np.linspace(t_origin, t_origin + 9 * dt, 10)
    assert math.floor((t[-1] - t_origin) / dt) == 8 and t_origin + 9 * dt == t[-1]
    R = np.array([exp_np(np.array([0.1 * k, 0.0, 0.0])) for k in range(10)])
    sp = fit_spline(t, R, np.zeros((10, 3)), dt, t_origin_s=t_origin)
    assert sp.t_max > t[-1]
    sp.evaluate(t[-1])
