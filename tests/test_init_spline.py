"""The initial SplitSpline built from the initialization's states."""

from __future__ import annotations

import numpy as np
import pytest

from test_init_synthetic import T0_NS, make_scene, run_init

from gtsam_rsvio.estimator.initialization import initial_spline
from gtsam_rsvio.trajectory.so3 import log_np


def _pose_errors(sp, res, t_imu_ns, truth):
    """Position and rotation errors of the spline against the truth, both expressed relative to
    the first frame (init's gauge: yaw and origin differ from the truth's)."""
    t_s = (t_imu_ns - T0_NS) / 1e9
    ev = sp.evaluate(t_s)
    tr = truth.evaluate(t_s)
    tr0 = truth.evaluate(np.array([(res.t_ns[0] - T0_NS) / 1e9]))
    # truth in the init's world: T_Winit_Wtrue = T_Winit_B0 T_Wtrue_B0^-1
    R_a = res.R_W_B[0] @ tr0.R_W_B[0].T
    p_true = (tr.p_W_B - tr0.p_W_B[0]) @ R_a.T
    R_true = np.einsum("ij,njk->nik", R_a, tr.R_W_B)
    dp = np.linalg.norm(ev.p_W_B - p_true, axis=1)
    dr = np.array([np.linalg.norm(log_np(a.T @ b)) for a, b in zip(ev.R_W_B, R_true)])
    return dp, dr


@pytest.mark.parametrize("propagate", [True, False])
def test_spline_meets_frame_poses(propagate):
    sc = make_scene()
    res = run_init(sc)
    sp = initial_spline(res, T0_NS, dt_s=0.05, imu=sc.imu, propagate=propagate)
    assert sp.dt_s == 0.05
    t_s = (res.t_ns - T0_NS) / 1e9
    assert sp.t_min <= t_s[0] and sp.t_max > t_s[-1]
    ev = sp.evaluate(t_s)
    # fit sigmas 1e-3 m / 1e-3 rad: the frame poses are met to that order
    assert np.linalg.norm(ev.p_W_B - res.p_W_B, axis=1).max() < 2e-3
    dr = [np.linalg.norm(log_np(a.T @ b)) for a, b in zip(ev.R_W_B, res.R_W_B)]
    assert max(dr) < 2e-3


def test_imu_propagation_follows_motion_between_frames():
    """Noise-free scene. Half-way between frames (20 Hz) the IMU-propagated spline follows the
    truth to 3.0e-5 m / 7.9e-5 rad (measured, knots 0.025 s; 9.1e-5 rad with 0.05 s knots): the
    bound is 2e-4 m / 5e-4 rad. The frame-only spline (knots 0.05 s) interpolates the motion
    between frames: 5.8 mm / 1.5 mrad off (measured), so it must be at least 10x worse."""
    sc = make_scene()
    res = run_init(sc)
    t_mid = (res.t_ns[:-1] + 25_000_000).astype(np.int64)
    sp_p = initial_spline(res, T0_NS, dt_s=0.025, imu=sc.imu, propagate=True)
    dp_p, dr_p = _pose_errors(sp_p, res, t_mid, sc.truth)
    assert dp_p.max() < 2e-4 and dr_p.max() < 5e-4, (dp_p.max(), dr_p.max())
    sp_f = initial_spline(res, T0_NS, dt_s=0.05, propagate=False)
    dp_f, _ = _pose_errors(sp_f, res, t_mid, sc.truth)
    assert dp_f.max() > 10 * dp_p.max(), (dp_f.max(), dp_p.max())
    # the propagated spline's angular velocity is the bias-corrected gyro
    ev = sp_p.evaluate((t_mid - T0_NS) / 1e9)
    tr = sc.truth.evaluate((t_mid - T0_NS) / 1e9)
    assert np.abs(ev.omega_B - tr.omega_B).max() < 0.05


def test_propagate_needs_imu():
    sc = make_scene(duration_s=1.0)
    res = run_init(sc)
    with pytest.raises(ValueError):
        initial_spline(res, T0_NS)


def test_lead_knots_move_the_origin_only():
    sc = make_scene(duration_s=1.0)
    res = run_init(sc)
    a = initial_spline(res, T0_NS, imu=sc.imu)
    b = initial_spline(res, T0_NS, imu=sc.imu, lead_knots=1)
    t_first = (res.t_ns[0] - T0_NS) / 1e9
    assert a.t_min == pytest.approx(t_first) and b.t_min == pytest.approx(t_first - 0.05)
    t = np.linspace(t_first, (res.t_ns[-1] - T0_NS) / 1e9, 15)
    assert np.abs(a.evaluate(t).p_W_B - b.evaluate(t).p_W_B).max() < 1e-3
