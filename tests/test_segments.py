"""Trajectory segments: IMU gaps bridged or ending a segment, the world frame carried across."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
from gtsam_rsvio.estimator.initialization.types import InitResult, LandmarkInit
from gtsam_rsvio.estimator.outputs import write_tum
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.estimator.segments import CarriedState, ImuBreaks, align_to_carried, yaw_rad
from gtsam_rsvio.evaluation.ape import evaluate_run, read_tum_ns
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.simulate import simulate
from gtsam_rsvio.trajectory.so3 import exp_np


def test_breaks_are_the_gaps_longer_than_the_bridge():
    t = np.concatenate([np.arange(0, 1, 0.005), np.arange(1.04, 2, 0.005), np.arange(2.5, 3, 0.005)])
    b = ImuBreaks.find(t, max_bridge_s=0.1)
    assert len(b) == 1                                   # the 45 ms gap is bridged, 0.5 s is not
    assert b.start_s[0] == pytest.approx(1.995) and b.end_s[0] == pytest.approx(2.5)
    assert b.overlapping(2.4, 2.6) == 0 and b.overlapping(1.9, 1.99) is None
    assert b.overlapping(2.5, 2.6) is None               # starts on the first sample after it


def _result(rng, n=4):
    R = np.stack([exp_np(rng.normal(size=3) * 0.5) for _ in range(n)])
    p = rng.normal(size=(n, 3))
    lm = LandmarkInit(np.arange(3), rng.normal(size=(3, 3)), np.zeros(3, dtype=int), np.ones(3))
    return InitResult("visual-inertial", np.arange(n, dtype=np.int64), R, p, rng.normal(size=(n, 3)),
                      np.zeros(3), np.zeros(3), True, 9.81, 1.0, lm)


def test_alignment_carries_yaw_and_position_and_keeps_tilt_and_shape():
    rng = np.random.default_rng(5)
    res = _result(rng)
    R_c, p_c = exp_np(np.array([0.1, -0.2, 2.5])), np.array([3.0, -1.0, 0.5])
    out = align_to_carried(res, R_c, p_c)
    assert yaw_rad(out.R_W_B[0]) == pytest.approx(yaw_rad(R_c), abs=1e-12)
    np.testing.assert_allclose(out.p_W_B[0], p_c, atol=1e-12)
    # a rotation about gravity: the z axis of every body frame in W keeps its world z component
    np.testing.assert_allclose(out.R_W_B[:, 2, :], res.R_W_B[:, 2, :], atol=1e-12)
    # distances between frames and landmarks are unchanged
    d = lambda r: np.linalg.norm(r.p_W_B[:, None] - r.landmarks.p_W[None], axis=2)  # noqa: E731
    np.testing.assert_allclose(d(out), d(res), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out.v_W_B, axis=1), np.linalg.norm(res.v_W_B, axis=1), atol=1e-12)


def test_carried_state_is_held_across_a_break_and_propagated_otherwise():
    t = np.arange(0, 2, 0.005)
    gyro, acc = np.zeros((len(t), 3)), np.tile([0.0, 0.0, 9.81], (len(t), 1))
    c = CarriedState(0.5, np.eye(3), np.zeros(3), np.array([1.0, 0, 0]), np.zeros(3), np.zeros(3))
    g = np.array([0, 0, -9.81])
    R, p, how = c.moved_to(1.0, t, gyro, acc, g, ImuBreaks.find(t, 0.1), 3.0)
    np.testing.assert_allclose(p, [0.5, 0, 0], atol=1e-9)   # 1 m/s for 0.5 s, gravity cancelled
    assert "propagated" in how
    tg = np.concatenate([t[t < 0.7], t[t > 0.9]])
    keep = (t < 0.7) | (t > 0.9)
    R, p, how = c.moved_to(1.0, tg, gyro[keep], acc[keep], g, ImuBreaks.find(tg, 0.1), 3.0)
    np.testing.assert_allclose(p, 0.0) and None
    assert "held" in how


@pytest.fixture(scope="module")
def medium_8s():
    return simulate(SimConfig(profile="medium-1", duration_s=8.0, seed=7))


def _without_imu(seq, t0_s, dur_s):
    imu = seq.imu
    rel = (imu.t_ns - imu.t_ns[0]) * 1e-9
    keep = ~((rel >= t0_s) & (rel < t0_s + dur_s))
    return dataclasses.replace(seq, imu=ImuSamples(imu.t_ns[keep], imu.gyro_rad_s[keep], imu.acc_m_s2[keep]))


def _segments(run_dir):
    rows = np.loadtxt(run_dir / "segments.csv", delimiter=",", skiprows=1, dtype=np.int64, ndmin=2)
    return rows[:, 0], rows[:, 1]


def _unmatched(frames_cam_ns, written_ns, tol_ns=25_000_000):
    """Image stamps with no pose row: rows are stamped on the IMU clock (the image stamp plus
    the offset estimate at the time of writing, here within +-8 ms), so match within 25 ms
    (half a frame period at 20 Hz)."""
    i = np.clip(np.searchsorted(written_ns, frames_cam_ns), 1, max(len(written_ns) - 1, 1))
    near = np.minimum(np.abs(written_ns[i - 1] - frames_cam_ns), np.abs(written_ns[np.minimum(i, len(written_ns) - 1)] - frames_cam_ns))
    return frames_cam_ns[near > tol_ns]


def _ape(sim, run_dir):
    g = sim.sequence.groundtruth
    write_tum(run_dir / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
    return evaluate_run(run_dir, run_dir / "gt.tum", "se3")["rmse_m"]


def test_a_short_imu_gap_is_bridged_in_one_segment(medium_8s, tmp_path):
    seq = _without_imu(medium_8s.sequence, 4.0, 0.035)
    s = run_sequence(seq, EstimatorConfig(), tmp_path)
    assert s["status"] == "completed"
    t, seg = _segments(tmp_path)
    assert set(seg.tolist()) == {0}
    np.testing.assert_array_equal(t, read_tum_ns(tmp_path / "frames.tum").t_ns)
    assert _ape(medium_8s, tmp_path) < 0.02   # clean 8 s runs give 3-6 mm on medium-1


def test_a_long_imu_gap_ends_the_segment_and_loses_only_the_frames_inside(medium_8s, tmp_path):
    seq = _without_imu(medium_8s.sequence, 4.0, 0.5)
    s = run_sequence(seq, EstimatorConfig(), tmp_path)
    assert s["status"] == "completed"
    assert any("segment 0 ended: IMU gap" in e for e in s["events"])
    # the frames after the gap see the ended segment's map: the next window starts from it
    assert any("initialized (map-bridge), segment 1" in e for e in s["events"])
    # one alignment over both segments: 8 s clean runs give 3-6 mm on medium-1, a held position
    # across the 0.5 s gap gave 12 cm (measured); the bridge keeps it within 3x of clean
    assert _ape(medium_8s, tmp_path) < 0.018
    t, seg = _segments(tmp_path)
    assert set(seg.tolist()) == {0, 1}
    assert np.all(np.diff(t) > 0)                      # one pose per frame, in time order
    frames_ns = np.array([f.t_ns for f in seq.features], dtype=np.int64)
    first = int(t[0])
    rel = (frames_ns - seq.imu.t_ns[0]) * 1e-9
    # a frame's rows span [t, t + 480 rows x 0.1 ms (the line delay's upper bound)]
    inside = (rel + 0.048 >= 3.99) & (rel <= 4.51)
    past_end = rel + 0.048 >= (seq.imu.t_ns[-1] - seq.imu.t_ns[0]) * 1e-9   # the run's end, as in any run
    expected = frames_ns[(frames_ns >= first) & ~inside & ~past_end]
    missing = _unmatched(expected, t)
    # frames before the new segment's spline (its initializer had dropped them) may be missing:
    # at most a second of them, all right after the gap
    assert len(missing) <= 20 and (len(missing) == 0 or rel[np.isin(frames_ns, missing)].max() < 5.6)


def test_the_map_bridge_after_a_gap_runs_on_the_estimators_clock(tmp_path):
    """The bridge's window starts from poses the gap map gave at each frame's image stamp plus
    the estimator's offset; its initial spline must use that offset too. It used 0: with image
    stamps 25 ms late (given by ``time_offset_init_s``) the spline began after the first frame's
    earliest rows and the run stopped with a SplineRangeError. Same bound as the test above."""
    from gtsam_rsvio.simulation.config import EffectsConfig

    sim = simulate(SimConfig(profile="medium-1", duration_s=8.0, seed=7, effects=EffectsConfig(time_offset=-0.025)))
    seq = _without_imu(sim.sequence, 4.0, 0.5)
    s = run_sequence(seq, EstimatorConfig(calibrate_time_offset=False, time_offset_init_s=-0.025), tmp_path)
    assert s["status"] == "completed", s["reason"]
    assert any("initialized (map-bridge), segment 1" in e for e in s["events"])
    assert _ape(sim, tmp_path) < 0.018


def test_failing_segments_cannot_walk_the_offset_away():
    """Each ended segment carries its online offset into the next, within the online bounds
    around the first segment's offset: three segments at the upper bound stop at it."""
    from gtsam_rsvio.estimator.segments import carried_offset_s

    start, bounds = 0.004, (-0.02, 0.02)
    off = start
    for _ in range(3):
        off = carried_offset_s(start, off, 0.02, bounds)
    assert off == pytest.approx(0.024)
    assert carried_offset_s(start, off, -0.02, bounds) == pytest.approx(0.004)
    assert carried_offset_s(start, start, -0.005, bounds) == pytest.approx(-0.001)
