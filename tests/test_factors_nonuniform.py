"""Every factor on non-uniform knots (issue 19): zero at the truth, analytic Jacobians against
central differences through ``retract`` (``numdiff.check_factor_jacobians``, its own tolerance),
the batched visual system equal to the per-track factors, and the uniform knots of a
:class:`KnotLayout` giving the :class:`SplineLayout`'s factors.

The truth comes from outside the factors: :func:`synthetic.wavy_spline` / ``make_window`` with
knots spaced 0.5-1.6 x 0.05 s (neighbouring segments up to 3x apart), their IMU samples and
observations made by evaluating that spline (``SplitSpline.evaluate``, checked against scipy's
B-spline in ``test_nonuniform_spline.py``).
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.estimator.window import FactorWindow
from gtsam_rsvio.factors import (
    RobustKernel,
    SplineLayout,
    preintegrate,
    rs_track_factor,
    spline_gauge_prior_factor,
    spline_imu_factor,
    spline_imu_factors,
    spline_preintegration_factor,
    spline_zero_velocity_factor,
)
from gtsam_rsvio.factors.synthetic import imu_from_spline, make_window, wavy_spline, window_track, window_values
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.keys import DEFAULT_KEYS, bias_key, inv_depth_key, line_delay_key, time_offset_key
from gtsam_rsvio.trajectory.knots import KnotLayout
from gtsam_rsvio.trajectory.spline import SplitSpline
from numdiff import check_factor_jacobians
from test_factors_inertial import B_A, B_G, NOISE, _perturbed, _values
from test_visual_batch import _reference_system

SIGMA = 1.0 / 460.0
STEPS = {line_delay_key(): DEFAULT_KEYS.line_delay_value(1e-10), time_offset_key(): DEFAULT_KEYS.time_offset_value(1e-7)}


@pytest.fixture(scope="module")
def spline():
    return wavy_spline(24, 0.05, seed=3, rot_amp_rad=0.8, pos_amp_m=0.6, freq_hz=1.5, nonuniform=True)


def test_the_knots_really_are_non_uniform(spline):
    dt = np.diff(spline.knot_times())
    assert dt.max() / dt.min() > 2.5 and not spline.uniform


def test_imu_factors_are_zero_at_the_truth_and_their_jacobians_hold(spline):
    t = np.arange(spline.t_min + 0.01, spline.t_max - 0.01, 0.005)
    imu = imu_from_spline(spline, t, B_A, B_G)
    frames = t[0] + np.array([0.0, 0.1, 0.2, 0.3])
    fs = spline_imu_factors(spline.layout, imu.t_s, imu.gyro, imu.acc, frames,
                            [bias_key(k) for k in range(4)], NOISE, validate=True)
    v = _values(spline)
    assert sum(f.dim() for f in fs) == 6 * len(t)
    for f in fs:
        assert np.abs(f.unwhitenedError(v)).max() < 1e-11
    vp = _perturbed(v, 1)
    for f in fs[::5]:
        check_factor_jacobians(f, vp)


def _preint(spline, h):
    i = spline.first_index + 4
    t_i = float(spline.knot_time(i)) + 0.3 * spline.layout.spacing_s(i + 1)
    t_j = float(spline.knot_time(i + 3)) + 0.6 * spline.layout.spacing_s(i + 4)
    t_s = np.arange(t_i, t_j + h, h)
    imu = imu_from_spline(spline, t_s, B_A, B_G)
    pim = preintegrate(t_i, t_j, t_s, imu.gyro, imu.acc, NOISE, gtsam.imuBias.ConstantBias(B_A, B_G))
    return spline_preintegration_factor(spline.layout, t_i, t_j, pim, bias_key(0), validate=True)


def test_preintegration_factor_across_unequal_segments(spline):
    """At the truth the error is the preintegration's discretisation only: it converges to zero
    at first order in the sample period (ratio 2 per halving, as test_factors_inertial's uniform
    case); the Jacobians hold."""
    v = _values(spline, 1)
    errs = [np.abs(_preint(spline, h).unwhitenedError(v)).max() for h in (1 / 1000, 1 / 2000, 1 / 4000)]
    for a, b in zip(errs, errs[1:]):
        assert 1.6 < a / b < 2.4, errs
    f = _preint(spline, 1 / 400)
    for seed in range(2):
        check_factor_jacobians(f, _perturbed(v, seed))


def test_gauge_and_zero_velocity_priors_on_non_uniform_knots(spline):
    t = float(spline.knot_time(spline.first_index + 6)) + 0.013
    ev = spline.evaluate(t)
    v = _values(spline, 0)
    g = spline_gauge_prior_factor(spline.layout, t, ev.R_W_B[0], ev.p_W_B[0], validate=True)
    assert np.abs(g.unwhitenedError(v)).max() < 1e-12
    z = spline_zero_velocity_factor(spline.layout, t, 0.01, validate=True)
    np.testing.assert_allclose(z.unwhitenedError(v), ev.v_W_B[0], atol=1e-12)
    vp = _perturbed(v, 4)
    check_factor_jacobians(g, vp)
    check_factor_jacobians(z, vp)


@pytest.fixture(scope="module")
def win():
    return make_window(seed=4, n_frames=8, n_features=20, rot_amp_rad=0.5, nonuniform=True)


def test_visual_track_factors_zero_at_truth_and_jacobians(win):
    assert not win.spline.uniform
    v = window_values(win)
    ext = (win.R_B_C, win.p_B_C)
    for j in win.tracks:
        f = rs_track_factor(win.spline.layout, ext, inv_depth_key(j), window_track(win, j), SIGMA, validate=True)
        assert np.abs(f.unwhitenedError(v)).max() * SIGMA < 1e-10, j
    vt = window_values(win, time_offset_s=0.0)
    rng = np.random.default_rng(2)
    d = gtsam.VectorValues()
    for k, n in vt.dims().items():
        s = DEFAULT_KEYS.line_delay_value(2e-6) if k == line_delay_key() else (
            DEFAULT_KEYS.time_offset_value(2e-6) if k == time_offset_key() else 1e-2)
        d.insert(k, rng.normal(size=n) * s)
    vp = vt.retract(d)
    for j in list(win.tracks)[:4]:
        f = rs_track_factor(win.spline.layout, ext, inv_depth_key(j), window_track(win, j), SIGMA,
                            off_key=time_offset_key(), time_offset_range_s=(-1e-3, 1e-3), validate=True)
        blocks = check_factor_jacobians(f, vp, steps=STEPS)
        assert np.abs(blocks[line_delay_key()]).max() > 0 and np.abs(blocks[time_offset_key()]).max() > 0


def test_visual_batch_equals_the_track_factors_on_non_uniform_knots(win):
    """The batch's Gauss-Newton system against gtsam's linearization of the per-track factors
    (as ``test_visual_batch``: the same compiled projection, relative 1e-9)."""
    batch = VisualBatch("rs", win.spline.layout, (win.R_B_C, win.p_B_C), SIGMA, RobustKernel("cauchy", 1.0),
                        line_delay_range_s=(0.0, 1e-4))
    for j in win.tracks:
        batch.set_track(inv_depth_key(j), window_track(win, j))
    v = _perturbed(window_values(win), 3, 2e-3)
    window = FactorWindow(batch)
    window.values = v
    cols = window.columns()
    cps = window.control_points(v, cols)
    H = np.zeros((cols.n, cols.n))
    g = np.zeros(cols.n)
    batch.linearize(v, cps, H, g)
    lam_keys = batch.lam_keys()
    used = [k for k in cols.order if k in set().union(*(set(f.keys()) for f in batch.factors(lam_keys)))]
    H_ref, g_ref, _ = _reference_system(batch, v, used, lam_keys)
    idx = np.concatenate([np.arange(cols.start[k], cols.start[k] + cols.dims[k]) for k in used])
    nx = len(idx)
    assert np.abs(H[np.ix_(idx, idx)]).max() > 0
    np.testing.assert_allclose(H[np.ix_(idx, idx)], H_ref[:nx, :nx], atol=1e-9 * np.abs(H_ref).max())
    np.testing.assert_allclose(g[idx], g_ref[:nx], atol=1e-9 * np.abs(g_ref).max())


def test_uniform_knots_on_a_knot_layout_give_the_uniform_layouts_factors():
    """The same spline on SplineLayout and on KnotLayout.uniform: every factor's error and
    Jacobians agree to rounding (1e-9 relative: only the knots' computation differs)."""
    sp_u = wavy_spline(20, 0.05, seed=5, rot_amp_rad=0.8)
    lay_k = KnotLayout.uniform(0.05, 0.0, -2, sp_u.last_index)
    sp_k = SplitSpline.on_knots(lay_k, sp_u.R_cp, sp_u.p_cp)
    assert isinstance(sp_u.layout, SplineLayout)
    t_e = np.random.default_rng(1).uniform(sp_u.t_min, sp_u.t_max, 50)
    for a, b in zip(SplitSpline.evaluate(sp_k, t_e, True, True).__dict__.values(),
                    sp_u.evaluate(t_e, True, True).__dict__.values()):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * max(1.0, np.abs(b).max()))
    t = np.sort(np.random.default_rng(0).uniform(0.2, 0.25, 7))
    imu = imu_from_spline(sp_u, t, B_A, B_G)
    vp = _perturbed(_values(sp_u, 2), 6)
    pairs = [tuple(spline_imu_factor(lay, imu.t_s, imu.gyro, imu.acc, bias_key(1), NOISE) for lay in (sp_u.layout, lay_k))]
    t_p = np.arange(0.2, 0.45, 0.005)
    imu_p = imu_from_spline(sp_u, t_p, B_A, B_G)
    pim = preintegrate(0.21, 0.43, t_p, imu_p.gyro, imu_p.acc, NOISE)
    pairs.append(tuple(spline_preintegration_factor(lay, 0.21, 0.43, pim, bias_key(0)) for lay in (sp_u.layout, lay_k)))
    pairs.append(tuple(spline_zero_velocity_factor(lay, 0.333, 0.01) for lay in (sp_u.layout, lay_k)))
    for fu, fk in pairs:
        assert list(fu.keys()) == list(fk.keys())
        np.testing.assert_allclose(fk.unwhitenedError(vp), fu.unwhitenedError(vp), rtol=1e-9, atol=1e-12)
        Au = fu.linearize(vp).jacobian()[0]
        Ak = fk.linearize(vp).jacobian()[0]
        np.testing.assert_allclose(Ak, Au, rtol=0, atol=1e-9 * np.abs(Au).max())


def test_spline_from_values_on_a_knot_layout(spline):
    """A user's graph reads its non-uniform spline back from Values (factors.graph)."""
    from gtsam_rsvio.factors import spline_from_values

    back = spline_from_values(_values(spline, 0), spline.layout, spline.first_index, spline.last_index)
    assert back.layout is spline.layout and not back.uniform
    t = np.linspace(spline.t_min, spline.t_max - 1e-9, 40)
    np.testing.assert_array_equal(back.evaluate(t).p_W_B, spline.evaluate(t).p_W_B)


def test_dropping_control_points_drops_their_knots():
    """A window's spline on its own growing knots: drop_front forgets the knots the held control
    points no longer use, so the layout stays the window's size; what remains evaluates as
    before (the same knots and bases, bit for bit)."""
    sp = wavy_spline(24, 0.05, seed=3, nonuniform=True).copy()
    t = np.linspace(float(sp.knot_time(10)), sp.t_max - 1e-9, 30)
    before = sp.evaluate(t).p_W_B
    sp.drop_front(10)
    assert sp.layout.first_knot == 8 and sp.layout.n_knots == sp.n + 2
    np.testing.assert_array_equal(sp.evaluate(t).p_W_B, before)
    sp.extend_to(sp.t_max + 0.2)
    assert sp.layout.n_knots == sp.n + 2
