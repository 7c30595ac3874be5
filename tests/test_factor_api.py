"""The factor API for other graphs (issue 15 item 1): key schemes, scaled line-delay and
time-offset keys, and the clamp-and-penalize support guard inside gtsam's optimizers.

Data: :func:`gtsam_rsvio.factors.synthetic.make_window` (noise-free RS projections, IMU samples
from the spline itself), so every factor is zero at the truth to ~1e-10 (see
``test_factors_visual``'s docstring for that bound). Jacobians go through
``numdiff.check_factor_jacobians`` (central differences through ``Values.retract``).
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from gtsam_rsvio import factors as fx
from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors.synthetic import make_window, window_track, window_values
from gtsam_rsvio.keys import DEFAULT_KEYS, KeyScheme
from numdiff import check_factor_jacobians

SIGMA = 1.0 / 460.0  # one pixel on the normalized plane
NOISE = fx.ImuNoise(1.7e-4, 1.9e-5, 2.0e-3, 3.0e-3, 200.0)  # EuRoC-like densities, 200 Hz
SECONDS = KeyScheme(line_delay_unit_s=1.0, time_offset_unit_s=1.0)  # the old unscaled keys
SCALED = KeyScheme()                                                 # us/row and ms
OTHER = KeyScheme(rot="R", pos="P", bias="B", inv_depth="L", line_delay="D", time_offset="O",
                  imu_intrinsics="K")


@pytest.fixture(scope="module")
def win():
    return make_window(seed=4, n_features=8, rot_amp_rad=0.5)


def _layout(win):
    return fx.SplineLayout(win.spline.dt_s, win.spline.t_origin_s)


def _ext(win):
    return (win.R_B_C, win.p_B_C)


def _window_graph(win, keys, n_tracks=None, robust=None):
    """Track factors of every landmark and stacked spline IMU factors, all under ``keys``."""
    layout = _layout(win)
    g = gtsam.NonlinearFactorGraph()
    for j in list(win.tracks)[:n_tracks]:
        g.add(fx.rs_track_factor(layout, _ext(win), keys.inv_depth_key(j), window_track(win, j), SIGMA,
                                 robust=robust, keys=keys, off_key=keys.time_offset_key(),
                                 time_offset_range_s=(-1e-3, 1e-3)))
    t, gyro, acc = win.imu.t_s, win.imu.gyro, win.imu.acc
    for f in fx.spline_imu_factors(layout, t, gyro, acc, win.frame_times_s,
                                   [keys.bias_key(k) for k in range(len(win.frame_times_s))],
                                   NOISE, keys=keys):
        g.add(f)
    return g


def test_key_scheme_defaults_are_the_conventions_keys():
    assert DEFAULT_KEYS.rot_key(3) == gtsam.symbol("r", 3)
    assert DEFAULT_KEYS.pos_key(3) == gtsam.symbol("p", 3)
    assert DEFAULT_KEYS.bias_key(2) == gtsam.symbol("b", 2)
    assert DEFAULT_KEYS.inv_depth_key(7) == gtsam.symbol("l", 7)
    assert DEFAULT_KEYS.line_delay_key() == gtsam.symbol("d", 0)
    assert DEFAULT_KEYS.time_offset_key() == gtsam.symbol("o", 0)
    assert OTHER.owns(OTHER.rot_key(5)) and not OTHER.owns(DEFAULT_KEYS.rot_key(5))
    with pytest.raises(ConfigError, match="distinct"):
        KeyScheme(rot="p")
    with pytest.raises(ConfigError, match="single"):
        KeyScheme(rot="rot")
    with pytest.raises(ConfigError, match="positive"):
        KeyScheme(line_delay_unit_s=0.0)


def test_a_scheme_renames_every_key_and_changes_no_number(win):
    """The same window under the default keys and under OTHER: the factors' keys are exactly
    the renamed ones and their errors are equal (1e-12 relative: the same arithmetic)."""
    g_def, g_oth = _window_graph(win, SECONDS), _window_graph(win, OTHER)
    v_def = window_values(win, time_offset_s=2e-4, keys=SECONDS)
    v_oth = window_values(win, time_offset_s=2e-4, keys=OTHER)
    for v, ks in ((v_def, SECONDS), (v_oth, OTHER)):  # the same perturbation of the spline
        for k in range(win.spline.first_index, win.spline.last_index + 1):
            v.update(ks.pos_key(k), v.atPoint3(ks.pos_key(k)) + 1e-3 * np.sin(np.arange(3) + k))
    keys_oth = {gtsam.Symbol(k).chr() for k in g_oth.keyVector()}
    assert keys_oth <= {ord(c) for c in "RPBLDO"}
    for i in range(g_def.size()):
        assert g_oth.at(i).error(v_oth) == pytest.approx(g_def.at(i).error(v_def), rel=1e-12, abs=1e-15)


def test_two_splines_and_a_users_own_keys_in_one_graph(win):
    """Two splines (default keys and OTHER) and the user's own r0 / p0 Pose3 keys in one graph:
    gtsam's LM from a perturbed start brings both line delays and both trajectories back to the
    truth (noise-free data: the cost falls to ~0)."""
    ks_a = KeyScheme()                       # r, p, b, l, d, o (scaled units)
    win_b = make_window(seed=5, n_features=8, rot_amp_rad=0.4)
    graph = _window_graph(win, ks_a, n_tracks=6)
    graph.push_back(_window_graph(win_b, OTHER, n_tracks=6))
    values = window_values(win, time_offset_s=0.0, keys=ks_a)
    values.insert(window_values(win_b, time_offset_s=0.0, keys=OTHER))
    # the user's own keys named like our default control points, of another type
    user_r, user_p = gtsam.symbol("x", 0), gtsam.symbol("y", 0)
    for k, pose in ((user_r, gtsam.Pose3()), (user_p, gtsam.Pose3(gtsam.Rot3(), np.ones(3)))):
        values.insert(k, pose)
        graph.add(gtsam.PriorFactorPose3(k, pose, gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    for w, ks in ((win, ks_a), (win_b, OTHER)):
        graph.push_back(fx.minimal_priors(window_values(w, time_offset_s=0.0, keys=ks),
                                          _layout(w), w.frame_times_s[0], keys=ks,
                                          bias_sigmas=(0.1, 0.01)))
    truth = gtsam.Values(values)
    start = gtsam.Values(values)
    for ks, w in ((ks_a, win), (OTHER, win_b)):
        start.update(ks.line_delay_key(), ks.line_delay_value(w.line_delay_s + 5e-6))
    assert graph.error(truth) < 1e-6
    result = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()
    for ks, w in ((ks_a, win), (OTHER, win_b)):
        assert abs(ks.line_delay_s(result) - w.line_delay_s) < 1e-8  # 0.01 us of a 5 us error
    assert result.atPose3(user_p).equals(truth.atPose3(user_p), 1e-6)


def test_scaled_keys_convert_inside_and_scale_the_jacobian(win):
    """A line delay in us/row and an offset in ms: the same error as in seconds, the time
    columns of the Jacobian times exactly 1e-6 and 1e-3, and the scaled Hessian entries O(1)
    where the seconds ones are ~1e10 and ~1e5 (issue 15: Dogleg and iSAM2 need O(1))."""
    layout = _layout(win)
    hess = {}
    for ks in (SECONDS, SCALED):
        v = window_values(win, time_offset_s=3e-4, keys=ks)
        H_td = H_off = 0.0
        for j in win.tracks:
            f = fx.rs_track_factor(layout, _ext(win), ks.inv_depth_key(j), window_track(win, j), SIGMA,
                                   keys=ks, off_key=ks.time_offset_key(), time_offset_range_s=(-1e-3, 1e-3))
            A, _ = f.linearize(v).jacobian()
            H_td += float(A[:, -2] @ A[:, -2])
            H_off += float(A[:, -1] @ A[:, -1])
        hess[ks] = (H_td, H_off, v)
    (td_s, off_s, _), (td_u, off_u, _) = hess[SECONDS], hess[SCALED]
    assert td_u == pytest.approx(td_s * 1e-12, rel=1e-9)
    assert off_u == pytest.approx(off_s * 1e-6, rel=1e-9)
    assert td_s > 1e9 and off_s > 1e4          # what the issue measured (1e12 on 4 s of data)
    assert 1e-3 < td_u < 1e3 and 1e-3 < off_u < 1e3
    # the scaled factor's Jacobians against numerical derivatives (steps in key units)
    v = hess[SCALED][2]
    rng = np.random.default_rng(0)
    j = list(win.tracks)[1]
    f = fx.rs_track_factor(layout, _ext(win), SCALED.inv_depth_key(j), window_track(win, j), SIGMA,
                           keys=SCALED, off_key=SCALED.time_offset_key(), time_offset_range_s=(-1e-3, 1e-3),
                           validate=True)
    v.update(SCALED.line_delay_key(), v.atDouble(SCALED.line_delay_key()) + rng.normal())
    steps = {SCALED.line_delay_key(): 1e-4, SCALED.time_offset_key(): 1e-4}  # 1e-10 s/row, 1e-7 s
    blocks = check_factor_jacobians(f, v, steps=steps)
    assert np.abs(blocks[SCALED.line_delay_key()]).max() > 0


def test_priors_and_bounds_take_seconds_and_convert():
    v = gtsam.Values()
    v.insert(SCALED.line_delay_key(), 30.0)      # 30 us/row
    v.insert(SCALED.time_offset_key(), -2.0)     # -2 ms
    # a 1 us sigma prior at 29 us: 0.5 (1 / 1)^2
    assert fx.line_delay_prior_factor(29e-6, 1e-6, keys=SCALED).error(v) == pytest.approx(0.5)
    assert fx.time_offset_prior_factor(0.0, 1e-3, keys=SCALED).error(v) == pytest.approx(2.0)
    assert fx.line_delay_bounds_factor(0.0, 20e-6, 1e-6, keys=SCALED).error(v) == pytest.approx(50.0)
    assert fx.time_offset_bounds_factor(-1e-3, 1e-3, 1e-3, keys=SCALED).error(v) == pytest.approx(0.5)


def test_mean_row_time_prior_value_and_jacobian():
    """o + vbar (td - td0) in seconds: at -2 ms and 30 us/row with 360 rows from td0 = 20 us the
    mean row is 1.6 ms late, so a 1 ms sigma gives 0.5 (1.6)^2; the Jacobian (linear: exact) is
    checked against the numerical derivative through retract, in both key schemes."""
    v = gtsam.Values()
    v.insert(SCALED.line_delay_key(), 30.0)      # 30 us/row
    v.insert(SCALED.time_offset_key(), -2.0)     # -2 ms
    f = fx.mean_row_time_prior_factor(360.0, 20e-6, 1e-3, keys=SCALED)
    assert f.error(v) == pytest.approx(0.5 * 1.6 ** 2)
    blocks = check_factor_jacobians(f, v)
    assert blocks[SCALED.time_offset_key()][0, 0] == pytest.approx(1.0)            # 1 ms per ms / 1 ms
    assert blocks[SCALED.line_delay_key()][0, 0] == pytest.approx(360 * 1e-6 / 1e-3)
    w = gtsam.Values()
    w.insert(DEFAULT_KEYS.line_delay_key(), DEFAULT_KEYS.line_delay_value(25e-6))
    w.insert(DEFAULT_KEYS.time_offset_key(), DEFAULT_KEYS.time_offset_value(-1e-3))
    g = fx.mean_row_time_prior_factor(400.0, 0.0, 2e-3)
    assert g.error(w) == pytest.approx(0.5 * ((-1e-3 + 400 * 25e-6) / 2e-3) ** 2)
    check_factor_jacobians(g, w)
    with pytest.raises(ConfigError):
        fx.mean_row_time_prior_factor(360.0, 0.0, 0.0)


# ---- the support guard inside gtsam's optimizers (issue 15 item 1, third point) ---------------

TD_RANGE_S = (0.0, 1e-4)   # the visual factors' line-delay range (the window's truth: 40 us/row)
TD_START_S = 2e-3          # 2000 us/row: every row ~1 s away, far outside every factor's keys


def _guard_problem(win, keys, priors=True):
    """The window's RS tracks (Cauchy), IMU factors, bias walks and minimal priors, with the line
    delay started at TD_START_S and the spline 1 cm / 0.01 rad off."""
    layout = _layout(win)
    graph = gtsam.NonlinearFactorGraph()
    robust = fx.RobustKernel("cauchy", 3.0)
    for j in win.tracks:
        graph.add(fx.rs_track_factor(layout, _ext(win), keys.inv_depth_key(j), window_track(win, j), SIGMA,
                                     robust=robust, line_delay_range_s=TD_RANGE_S, keys=keys))
    imu = win.imu
    n_f = len(win.frame_times_s)
    for f in fx.spline_imu_factors(layout, imu.t_s, imu.gyro, imu.acc, win.frame_times_s,
                                   [keys.bias_key(k) for k in range(n_f)], NOISE, keys=keys):
        graph.add(f)
    for k in range(n_f - 1):
        graph.add(fx.bias_random_walk_factor(keys.bias_key(k), keys.bias_key(k + 1),
                                             win.frame_times_s[k + 1] - win.frame_times_s[k], NOISE))
    truth = window_values(win, keys=keys)
    if priors:
        graph.push_back(fx.minimal_priors(truth, layout, win.frame_times_s[0], keys=keys))
    start = gtsam.Values(truth)
    for k in range(win.spline.first_index, win.spline.last_index + 1):
        start.update(keys.pos_key(k), start.atPoint3(keys.pos_key(k)) + 0.01 * np.cos(np.arange(3) + k))
        start.update(keys.rot_key(k), start.atRot3(keys.rot_key(k)).retract(0.01 * np.sin(np.arange(3) + k)))
    start.update(keys.line_delay_key(), keys.line_delay_value(TD_START_S))
    return graph, start


def test_single_observation_cauchy_factor_is_penalized_out_of_its_range(win):
    """The issue's case: one observation with a Cauchy kernel, line delay far out of range.
    gtsam's Robust model around the same residual gives a bounded loss (~1e2); ours adds the
    penalty after the kernel: 1000 sigmas per row per us/row outside, ~3.6e12 here."""
    layout = _layout(win)
    j = next(iter(win.tracks))
    tr = window_track(win, j)
    anchor = (tr.anchor_t_frame_s, tr.anchor_xy, tr.anchor_row_px)
    target = (tr.t_frame_s[0], tr.meas[0], tr.row_px[0])
    robust = fx.RobustKernel("cauchy", 3.0)
    f = fx.rs_reprojection_factor(layout, _ext(win), SCALED.inv_depth_key(j), anchor, target, SIGMA,
                                  robust=robust, line_delay_range_s=TD_RANGE_S, keys=SCALED)
    v = window_values(win, keys=SCALED)
    assert f.error(v) < 1e-12
    v.update(SCALED.line_delay_key(), SCALED.line_delay_value(TD_START_S))
    q = fx.SUPPORT_PENALTY * (TD_START_S - TD_RANGE_S[1]) / 1e-6
    assert f.error(v) > 2 * 0.5 * q ** 2 * 0.99        # two rows of at least q each
    assert f.error(v) > 1e12
    # the old form: gtsam's Cauchy on the residual at the range's end plus the old 1e6 per row
    cauchy = robust.gtsam(gtsam.noiseModel.Unit.Create(2))
    assert cauchy.loss(np.hypot(1e6, 1e6)) < 400


def test_leaving_the_range_inside_levenberg_marquardt(win):
    graph, start = _guard_problem(win, SCALED)
    result = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()   # must not raise
    assert abs(SCALED.line_delay_s(result) - win.line_delay_s) < 1e-8   # 0.01 us of 40 us


def test_leaving_the_range_inside_isam2_update(win):
    """iSAM2 (Gauss-Newton, no trial steps) linearizes at 2000 us/row: the clamped system's
    penalty gradient brings the next estimate back into the range, then the data converge it."""
    graph, start = _guard_problem(win, SCALED)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-3)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    isam.update(graph, start)                                           # must not raise
    td_first = SCALED.line_delay_s(isam.calculateEstimate())
    assert TD_RANGE_S[0] - 1e-7 <= td_first <= TD_RANGE_S[1] + 1e-7     # back in the range (+-0.1 us)
    for _ in range(6):
        isam.update()
    assert abs(SCALED.line_delay_s(isam.calculateEstimate()) - win.line_delay_s) < 1e-8


def test_leaving_the_range_inside_incremental_fixed_lag_smoother(win):
    graph, start = _guard_problem(win, SCALED)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-3)
    params.relinearizeSkip = 1
    smoother = gtsam.IncrementalFixedLagSmoother(10.0, params)
    stamps = {k: 0.0 for k in start.keys()}
    smoother.update(graph, start, stamps)                               # must not raise
    for _ in range(6):
        smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
    assert abs(SCALED.line_delay_s(smoother.calculateEstimate()) - win.line_delay_s) < 1e-8


# ---- helpers (issue 15 item 1, fourth point) ---------------------------------------------------

def test_tracks_from_observations_match_the_windows_tracks(win):
    """Per-frame FrameObservations (absolute ns stamps, a NaN observation and a landmark seen
    once added) give exactly the window's tracks: times to 1 ns, coordinates bit for bit."""
    from gtsam_rsvio.sensors import FrameObservations

    t0_ns = 1_400_000_000_000_000_000
    per_frame = {f: [] for f in range(len(win.frame_times_s))}
    for j, obs in win.tracks.items():
        for f, xy, uv in obs:
            per_frame[f].append((j, xy, uv))
    per_frame[0].append((999, np.array([np.nan, 0.0]), np.array([1.0, 2.0])))   # failed undistortion
    per_frame[1].append((999, np.array([0.1, 0.1]), np.array([300.0, 200.0])))  # then seen once
    frames = [FrameObservations(t0_ns + int(round(win.frame_times_s[f] * 1e9)),
                                np.array([o[0] for o in per_frame[f]], dtype=np.int64),
                                np.array([o[2] for o in per_frame[f]]), np.array([o[1] for o in per_frame[f]]))
              for f in sorted(per_frame)]
    tracks = fx.tracks_from_observations(frames, t0_ns)
    assert set(tracks) == set(win.tracks)  # 999 has one valid observation: no track
    for j, tr in tracks.items():
        ref = window_track(win, j)
        assert tr.anchor_t_frame_s == pytest.approx(ref.anchor_t_frame_s, abs=1e-9)
        np.testing.assert_allclose(tr.t_frame_s, ref.t_frame_s, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(tr.meas, ref.meas)
        np.testing.assert_array_equal(tr.row_px, ref.row_px)
        np.testing.assert_array_equal(tr.anchor_xy, ref.anchor_xy)
    pix = fx.tracks_from_observations(frames, t0_ns, pixel=True, t_frame_s=win.frame_times_s)
    j = next(iter(pix))
    np.testing.assert_array_equal(pix[j].meas, window_track(win, j, pixel=True).meas)
    with pytest.raises(ConfigError, match="at least 2"):
        fx.tracks_from_observations(frames, t0_ns, min_observations=1)


def test_spline_values_from_poses_and_back(win):
    """Poses sampled from the window's spline at 200 Hz, fitted on the same knots under another
    scheme, come back within the fit's 1e-6 (its sigmas are 1e-3 on 1e-3-spaced samples)."""
    layout = _layout(win)
    t = np.arange(win.spline.t_min, win.spline.t_max, 0.005)
    ev = win.spline.evaluate(t)
    spline, values = fx.spline_values_from_poses(t, ev.R_W_B, ev.p_W_B, layout, keys=OTHER, omega_B=ev.omega_B)
    assert values.exists(OTHER.rot_key(spline.last_index)) and not values.exists(DEFAULT_KEYS.rot_key(0))
    back = fx.spline_from_values(values, layout, spline.first_index, spline.last_index, keys=OTHER)
    t_in = t[(t > spline.t_min) & (t < min(spline.t_max, win.spline.t_max))]
    np.testing.assert_allclose(back.evaluate(t_in).p_W_B, win.spline.evaluate(t_in).p_W_B, atol=1e-6)
    with pytest.raises(ConfigError, match="after the first pose"):
        fx.spline_values_from_poses(t, ev.R_W_B, ev.p_W_B, fx.SplineLayout(0.05, t[0] + 0.01))


def test_minimal_priors_make_the_graph_regular(win):
    """Without priors the window's normal equations have the 4 gauge directions (and columns no
    factor fills) in their null space; with :func:`minimal_priors` the smallest eigenvalue is at
    least the weak priors' information (1 per unit, relative 1e-9 of the largest)."""
    graph, _ = _guard_problem(win, SCALED)
    bare, _ = _guard_problem(win, SCALED, priors=False)
    truth = window_values(win, keys=SCALED)
    ev_bare = np.linalg.eigvalsh(bare.linearize(truth).hessian()[0])
    assert (ev_bare < 1e-9 * ev_bare.max()).sum() >= 4
    ev = np.linalg.eigvalsh(graph.linearize(truth).hessian()[0])
    assert ev.min() > 0.5
