"""APE through evo: alignments recover known transforms; errors are clear."""

import numpy as np
import pytest

from gtsam_rsvio.datasets.sequence import GroundTruth
from gtsam_rsvio.errors import RsvioError
from gtsam_rsvio.estimator.outputs import RunWriter
from gtsam_rsvio.rotations import rot_to_quat_wxyz
from gtsam_rsvio.evaluation.ape import compute_ape, evaluate_run, posyaw_alignment
from gtsam_rsvio.trajectory.so3 import exp_np

T0 = 1403715273262142976


def _traj(n=200, seed=0):
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 50_000_000
    p = np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0)
    R = [exp_np(rng.normal(size=3) * 0.3) for _ in range(n)]
    q = np.array([rot_to_quat_wxyz(r)[0] for r in R])
    return GroundTruth(t, p, q), np.array(R)


def _transformed(gt, R_R, t_R, R_all, s=1.0):
    p = s * gt.p_W_B @ R_R.T + t_R
    q = np.array([rot_to_quat_wxyz(R_R @ r)[0] for r in R_all])
    return GroundTruth(gt.t_ns, p, q)


def test_alignments_remove_their_transform():
    gt, R_all = _traj()
    yaw_only = exp_np(np.array([0.0, 0.0, 1.1]))
    est = _transformed(gt, yaw_only, np.array([1.0, -2.0, 0.5]), R_all)
    for align in ("se3", "posyaw", "sim3"):
        assert compute_ape(est, gt, align)["rmse_m"] < 1e-9
    # a tilt is not removable by the 4-DoF alignment, but is by SE(3)
    tilted = _transformed(gt, exp_np(np.array([0.2, 0.0, 1.1])), np.zeros(3), R_all)
    assert compute_ape(tilted, gt, "se3")["rmse_m"] < 1e-9
    assert compute_ape(tilted, gt, "posyaw")["rmse_m"] > 1e-3
    scaled = _transformed(gt, yaw_only, np.zeros(3), R_all, s=1.3)
    assert compute_ape(scaled, gt, "sim3")["rmse_m"] < 1e-9
    assert compute_ape(scaled, gt, "se3")["rmse_m"] > 1e-3


def test_known_error_is_measured():
    gt, R_all = _traj(seed=1)
    offsets = np.where(np.arange(len(gt.t_ns)) % 2 == 0, 0.01, -0.01)
    est = GroundTruth(gt.t_ns, gt.p_W_B + offsets[:, None] * np.array([1.0, 0.0, 0.0]), gt.q_W_B_wxyz)
    r = compute_ape(est, gt, "posyaw")
    # alternating +-1 cm along x has zero mean: alignment cannot remove it; RMSE = 1 cm
    assert r["rmse_m"] == pytest.approx(0.01, rel=1e-3)


def test_posyaw_closed_form():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3))
    T = np.eye(4)
    T[:3, :3] = exp_np(np.array([0, 0, -2.0]))
    T[:3, 3] = [3, 4, 5]
    b = a @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(posyaw_alignment(a, b), T, atol=1e-12)


def test_evaluate_run_writes_ape_json(tmp_path):
    gt, R_all = _traj(seed=2)
    with RunWriter(tmp_path / "run") as w:
        for t, p, R in zip(gt.t_ns, gt.p_W_B, R_all):
            w.keyframe(int(t), R, p + 0.001)
    gt_file = tmp_path / "gt.tum"
    with RunWriter(tmp_path / "gtrun") as w:
        for t, p, R in zip(gt.t_ns, gt.p_W_B, R_all):
            w.keyframe(int(t), R, p)
    (tmp_path / "gtrun" / "keyframes.tum").rename(gt_file)
    r = evaluate_run(tmp_path / "run", gt_file, "se3")
    assert r["rmse_m"] < 1e-6 and (tmp_path / "run" / "ape.json").exists()
    with pytest.raises(RsvioError, match="no frames.tum|no keyframes.tum"):
        evaluate_run(tmp_path / "empty", gt_file)


def test_disjoint_times_fail_clearly():
    gt, R_all = _traj()
    far = GroundTruth(gt.t_ns + 10**12, gt.p_W_B, gt.q_W_B_wxyz)
    with pytest.raises(RsvioError):
        compute_ape(far, gt)


def test_segments_are_also_aligned_on_their_own(tmp_path):
    """Two segments, the second shifted 5 cm and turned 0.02 rad as a long IMU gap leaves it:
    each aligned on its own is exact (1e-9 m: rounding), the whole file under one alignment
    is not (the shift cannot be aligned away: > 1 cm)."""
    gt, R_all = _traj(seed=4)
    half = len(gt.t_ns) // 2
    R_off = exp_np(np.array([0.0, 0.0, 0.02]))
    with RunWriter(tmp_path / "run") as w:
        for k, (t, p, R) in enumerate(zip(gt.t_ns, gt.p_W_B, R_all)):
            if k >= half:
                p, R = R_off @ p + np.array([0.05, 0.0, 0.0]), R_off @ R
            w.frame(int(t), R, p, segment=int(k >= half))
            w.keyframe(int(t), R, p)
    with RunWriter(tmp_path / "gtrun") as w:
        for t, p, R in zip(gt.t_ns, gt.p_W_B, R_all):
            w.keyframe(int(t), R, p)
    r = evaluate_run(tmp_path / "run", tmp_path / "gtrun" / "keyframes.tum", "se3")
    assert r["rmse_m"] > 0.01
    assert [s["segment"] for s in r["segments"]] == [0, 1]
    assert [s["n_poses"] for s in r["segments"]] == [half, len(gt.t_ns) - half]
    assert max(s["rmse_m"] for s in r["segments"]) < 1e-9
