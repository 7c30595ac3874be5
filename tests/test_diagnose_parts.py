"""Building blocks of diagnose: white-noise band power, Allan deviation, sensor-matrix fit,
visual residuals zero at the truth, the offset fit, track flattening."""

from __future__ import annotations

import numpy as np

from gtsam_rsvio.diagnose import imu as im
from gtsam_rsvio.diagnose import visual as vis
from gtsam_rsvio.simulation import EffectsConfig, SimConfig, simulate


def test_white_band_power_matches_sampled_white_noise():
    rate, dens = 200.0, 2.0e-3
    x = np.random.default_rng(0).standard_normal((20000, 3)) * dens * np.sqrt(rate)
    ratio = im.band_power(x, rate) / im.white_band_power(dens)
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio


def test_allan_deviation_of_white_noise_falls_as_inverse_sqrt_tau():
    rate, dens = 200.0, 1.0e-3
    x = np.random.default_rng(1).standard_normal((40000, 1)) * dens * np.sqrt(rate)
    tau, adev = im.allan_deviation(x, rate)
    # white rate noise: adev(tau) = density / sqrt(tau)
    np.testing.assert_allclose(adev[:8, 0], dens / np.sqrt(tau[:8]), rtol=0.1)


def test_sensor_matrix_fit_recovers_scale_and_misalignment():
    rng = np.random.default_rng(2)
    t = np.arange(4000) / 200.0
    w = np.column_stack([np.sin(2 * t), np.cos(3 * t), 0.5 * np.sin(5 * t + 1)])
    a = 2e-3
    E_true = np.diag([0.01, 0.01, 0.01]) + np.array([[0, 0, 0], [a, 0, 0], [-a, a, 0.0]])
    r = w @ E_true.T + np.array([0.01, -0.02, 0.005]) + 1e-4 * t[:, None] + rng.normal(0, 2e-3, w.shape)
    E, se, _ = im.fit_sensor_matrix(w, r, t)
    s, s_se, a_hat, a_se = im.scale_and_misalignment(E, se)
    assert abs(s - 0.01) < 5 * s_se + 1e-5
    assert abs(a_hat - a) < 5 * a_se + 1e-5


def test_visual_residuals_are_noise_at_the_truth_and_the_offset_fit_finds_a_hidden_offset():
    r = simulate(SimConfig(profile="medium-1", duration_s=5.0, seed=11, effects=EffectsConfig(time_offset=0.005)))
    seq, cal = r.sequence, r.sequence.calibration
    tracks = vis.track_table(seq.features, int(seq.imu.t_ns[0]), r.spline.t_min + 0.05, r.spline.t_max - 0.1)
    assert tracks.n_tracks > 100
    assert np.all(np.bincount(tracks.track) >= vis.MIN_OBS_PER_TRACK)
    model = vis.VisualModel(r.spline, cal.camera, np.asarray(cal.T_B_C), cal.line_delay_s, 0.0)
    at_truth = vis.residuals(model, tracks, (0.005, cal.line_delay_s, 0.0))
    # pixel noise 0.5 px, somewhat amplified by the undistortion towards the image corners
    assert 0.4 < vis.robust_sigma(at_truth.r_px) < 0.7
    at_zero = vis.residuals(model, tracks, (0.0, cal.line_delay_s, 0.0))
    assert vis.robust_sigma(at_zero.r_px) > 1.5 * vis.robust_sigma(at_truth.r_px)
    fit = vis.fit_camera_parameters(model, tracks)
    assert abs(fit["theta"][0] - 0.005) < 2e-4
    assert abs(fit["theta"][1] - cal.line_delay_s) < 1e-6


def test_diagnosis_projects_as_the_factor_kernel():
    """The diagnosis's projection (``_visual_kernel.project_points``) is the one of the track
    factors: a landmark anchored by inverse depth and projected by ``project_track`` lands on the
    same normalized coordinates as its world point through ``project_points`` at the row poses
    (1e-12: two orders of rounding of one formula)."""
    from scipy.spatial.transform import Rotation

    from gtsam_rsvio.factors import _visual_kernel as vk
    from gtsam_rsvio.trajectory.spline import SplitSpline

    rng = np.random.default_rng(5)
    K, dt = 10, 0.05
    R_cp = np.ascontiguousarray(Rotation.from_rotvec(rng.normal(0, 0.3, (K, 3))).as_matrix())
    p_cp = np.ascontiguousarray(rng.normal(0, 0.5, (K, 3)))
    spline = SplitSpline(dt, 0.0, R_cp, p_cp, 0)
    R_BC = Rotation.from_rotvec(rng.normal(0, 1, 3)).as_matrix()
    p_BC = rng.normal(0, 0.05, 3)
    t_frame = np.linspace(0.05, 0.3, 5)
    rows = rng.uniform(0, 480, 5)
    td, off, lam = 3e-5, 2e-3, 0.2
    f_a = np.array([0.1, -0.05, 1.0])
    status, xy_factor, *_ = vk.project_track(
        R_cp, p_cp, np.arange(K, dtype=np.int64), K, 0, *spline.layout.table(0, K - 1), t_frame, rows, td, off,
        vk.MODE_RS, td, f_a, lam,
        R_BC, p_BC, False, np.zeros((4, 2)), False, False, 1.0, 0, 1.0)
    assert status == -1
    ev = spline.evaluate(vk.row_times(t_frame, rows, td, off, vk.MODE_RS))
    p_W = ev.R_W_B[0] @ (R_BC @ (f_a / lam) + p_BC) + ev.p_W_B[0]
    xy, z = vk.project_points(ev.R_W_B, ev.p_W_B, np.ascontiguousarray(np.tile(p_W, (5, 1))), R_BC, p_BC)
    np.testing.assert_allclose(xy[0], f_a[:2], atol=1e-12)      # the anchor sees its own bearing
    np.testing.assert_allclose(z[0], 1.0 / lam, rtol=1e-12)
    np.testing.assert_allclose(xy[1:], xy_factor, atol=1e-12)


def test_intrinsics_prior_puts_the_scale_sigma_on_the_diagonals():
    """The sensor-matrix prior of the reference refinement: [E_g, E_a], each 3x3 row-major (the
    IMU factors' key), scale sigma on the diagonal entries, misalignment sigma elsewhere."""
    from gtsam_rsvio.diagnose import reference as ref

    s = ref.intrinsics_prior_sigmas().reshape(2, 3, 3)
    for E in s:
        np.testing.assert_array_equal(np.diag(E), ref.INTRINSICS_SCALE_PRIOR_SIGMA)
        np.testing.assert_array_equal(E[~np.eye(3, dtype=bool)], ref.INTRINSICS_MISALIGNMENT_PRIOR_SIGMA_RAD)
