"""Outputs, keyframe decision and IMU prediction of the estimator."""

import numpy as np
import pytest

from gtsam_rsvio.datasets.sequence import FrameObservations
from gtsam_rsvio.estimator.keyframes import KeyframeConfig, mean_parallax_px, second_newest_is_keyframe
from gtsam_rsvio.estimator.outputs import RunWriter, format_time_s
from gtsam_rsvio.rotations import quat_wxyz_to_rot, rot_to_quat_wxyz
from gtsam_rsvio.estimator.prediction import ImuPredictor, propagate
from gtsam_rsvio.trajectory.fit import fit_spline
from gtsam_rsvio.trajectory.so3 import exp_np


def test_time_formatting_is_exact():
    assert format_time_s(1403715273262142976) == "1403715273.262142976"
    assert format_time_s(5) == "0.000000005"
    assert format_time_s(-1_500_000_000) == "-1.500000000"


def test_quaternion_conversions_agree_with_gtsam():
    import gtsam

    rng = np.random.default_rng(0)
    R = np.array([exp_np(rng.normal(size=3) * 1.5) for _ in range(50)])
    # the trace <= 0 branches of Shepperd's method: rotations by ~pi about each axis
    R = np.concatenate([R, [exp_np(axis * (np.pi - 1e-3)) for axis in np.eye(3)]])
    q = rot_to_quat_wxyz(R)
    assert (q[:, 0] >= 0).all()
    for Rn, qn in zip(R, q):
        g = gtsam.Rot3.Quaternion(*qn).matrix()  # gtsam takes w, x, y, z
        np.testing.assert_allclose(g, Rn, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_rot(q), R, atol=1e-12)


def test_run_writer_flushes_each_line(tmp_path):
    w = RunWriter(tmp_path, config={"a": 1})
    w.keyframe(1403715273262142976, np.eye(3), [1.0, 2.0, 3.0])
    w.line_delay(10, 29.47e-6, -3.69e-3)
    # read before close: lines are already on disk
    line = (tmp_path / "keyframes.tum").read_text().strip()
    assert line == "1403715273.262142976 1.000000000 2.000000000 3.000000000 0.000000000 0.000000000 0.000000000 1.000000000"
    assert (tmp_path / "line_delay.csv").read_text().splitlines()[1] == "10,29.470000,-3.690000"
    w.close()
    assert (tmp_path / "config.json").exists()


def _obs(t, ids, xy):
    xy = np.asarray(xy, dtype=float)
    return FrameObservations(t, np.asarray(ids, dtype=np.int64), xy * 500 + 300, xy)


def test_keyframe_decision():
    cfg = KeyframeConfig(min_parallax_px=10.0, min_tracked=3, focal_px=500.0)
    ids = np.arange(10)
    base = np.zeros((10, 2))
    f0 = _obs(0, ids, base)
    f1_small = _obs(1, ids, base + 0.01)      # 0.01 * sqrt(2) * 500 = 7.1 px
    f1_large = _obs(1, ids, base + 0.02)      # 14.1 px
    f2 = _obs(2, ids, base)
    assert mean_parallax_px(f0, f1_small, 500.0)[0] == pytest.approx(0.01 * np.sqrt(2) * 500)
    assert not second_newest_is_keyframe([f0, f1_small, f2], cfg)
    assert second_newest_is_keyframe([f0, f1_large, f2], cfg)
    lost = _obs(2, ids + 100, base)            # nothing tracked into the newest frame
    assert second_newest_is_keyframe([f0, f1_small, lost], cfg)
    assert second_newest_is_keyframe([f0, f1_small], cfg)


def test_a_visual_outage_frame_is_never_a_keyframe():
    """Frames with fewer than outage_features observations (an outage) are dropped, where
    VINS-Mono's first rule (nothing of frame j tracked in j-1) made each one a keyframe; the
    first frame after the outage, seen by the next, is one by the parallax rule (no common
    feature with the outage frame before it)."""
    cfg = KeyframeConfig(min_parallax_px=10.0, min_tracked=3, focal_px=500.0)
    ids = np.arange(10)
    base = np.zeros((10, 2))
    f0 = _obs(0, ids, base)
    dark = [_obs(t, [], np.zeros((0, 2))) for t in (1, 2)]
    two = _obs(2, ids[:2], base[:2])                  # fewer than outage_features = 3
    back = _obs(3, ids, base + 0.001)
    assert not second_newest_is_keyframe([f0, dark[0], dark[1]], cfg, 3)
    assert not second_newest_is_keyframe([f0, two, back], cfg, 3)
    assert not second_newest_is_keyframe([f0, dark[1], back], cfg, 3)
    assert second_newest_is_keyframe([dark[1], back, _obs(4, ids, base + 0.002)], cfg, 3)
    assert second_newest_is_keyframe([f0, dark[0], dark[1]], cfg)      # 0: VINS-Mono's rule alone


def test_propagation_is_exact_for_constant_rates():
    # constant body rate w and constant specific force: rotation exact; with zero rotation rate,
    # position and velocity under constant a_W are exact for the zero-order hold
    g_W = np.array([0.0, 0.0, -9.81])
    t = np.arange(0, 1.0001, 0.005)
    w = np.array([0.3, -0.2, 0.5])
    R, p, v = propagate(np.eye(3), np.zeros(3), np.zeros(3), 0.0, 1.0, t,
                        np.tile(w, (len(t), 1)), np.tile([0.0, 0.0, 9.81], (len(t), 1)),
                        np.zeros(3), np.zeros(3), g_W)
    np.testing.assert_allclose(R, exp_np(w), atol=1e-12)
    a_spec = np.array([1.0, 0.5, 9.81 + 0.2])
    R, p, v = propagate(np.eye(3), np.zeros(3), np.zeros(3), 0.0, 1.0, t, np.zeros((len(t), 3)),
                        np.tile(a_spec, (len(t), 1)), np.zeros(3), np.zeros(3), g_W)
    a_W = a_spec + g_W
    np.testing.assert_allclose(v, a_W, atol=1e-12)
    np.testing.assert_allclose(p, 0.5 * a_W, atol=1e-12)


def test_imu_predictor_extends_spline_along_truth():
    # truth: a smooth motion; IMU from the truth spline; predicted control points must track
    # the truth's continuation to within the integration error over ~0.2 s (mm level)
    g_W = np.array([0.0, 0.0, -9.81])
    ts = np.arange(0.0, 3.0, 0.005)
    rot = np.stack([0.5 * np.sin(ts), 0.2 * ts, 0.1 * np.cos(2 * ts)], 1)
    R = np.array([exp_np(r) for r in rot])
    p = np.stack([np.sin(ts), 0.5 * ts * ts, 0.2 * ts], 1)
    truth = fit_spline(ts, R, p, 0.05)
    imu_t = np.arange(truth.t_min, truth.t_max - 1e-9, 0.005)
    ev = truth.evaluate(imu_t)
    acc_m = np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - g_W)
    cut = 40  # keep the first 40 control points, then predict the rest
    est = type(truth)(truth.dt_s, truth.t_origin_s, truth.R_cp[:cut], truth.p_cp[:cut])
    t_ref = float(est.t_max - 1.5 * est.dt_s)
    pred = ImuPredictor(imu_t, ev.omega_B, acc_m, np.zeros(3), np.zeros(3), g_W, t_ref)
    est.extend_to(t_ref + 0.2, pred)
    t_check = np.linspace(t_ref, t_ref + 0.2, 9)
    e_est, e_true = est.evaluate(t_check), truth.evaluate(t_check)
    # zero-order hold over 5 ms steps with |a| ~ 1-2 m/s^2 and the control-point/pose offset of a
    # cubic B-spline (|p_k - p(t_{k-1})| ~ dt^2 |a| / 6 ~ 0.4 mm): a 5 mm bound
    assert np.abs(e_est.p_W_B - e_true.p_W_B).max() < 5e-3
