"""``gtsam-rsvio evaluate``: prints rmse/mean/median/max, writes ape.json, reads ground truth in
the loaders' formats. The expected error is built in: an alternating +-1 cm error along z, which
a position-and-yaw alignment cannot remove (zero mean, no x-y component), so every statistic is
1 cm whatever the trajectory."""

import json

import numpy as np
from click.testing import CliRunner

from gtsam_rsvio.cli import main
from gtsam_rsvio.estimator.outputs import RunWriter
from gtsam_rsvio.trajectory.so3 import exp_np

T0 = 1_600_000_000_000_000_000


def _truth(n=120, seed=4):
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 50_000_000
    p = np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0)
    R = np.array([exp_np(rng.normal(size=3) * 0.3) for _ in range(n)])
    return t, p, R


def _write_euroc_mocap(path, t, p, R):
    from scipy.spatial.transform import Rotation

    q_xyzw = Rotation.from_matrix(R).as_quat()
    with open(path, "w") as fh:
        fh.write("#timestamp [ns],p_x [m],p_y [m],p_z [m],q_w [],q_x [],q_y [],q_z []\n")
        for ti, pi, q in zip(t, p, q_xyzw):
            fh.write(f"{ti},{pi[0]:.9f},{pi[1]:.9f},{pi[2]:.9f},{q[3]:.9f},{q[0]:.9f},{q[1]:.9f},{q[2]:.9f}\n")


def test_evaluate_prints_and_writes_ape_json_for_tum_and_euroc_truth(tmp_path):
    t, p, R = _truth()
    err = np.zeros_like(p)
    err[:, 2] = np.where(np.arange(len(t)) % 2 == 0, 0.01, -0.01)
    with RunWriter(tmp_path / "run") as w:
        for ti, pi, Ri in zip(t, p + err, R):
            w.keyframe(int(ti), Ri, pi)
    with RunWriter(tmp_path / "gt") as w:
        for ti, pi, Ri in zip(t, p, R):
            w.keyframe(int(ti), Ri, pi)
    tum = tmp_path / "gt" / "keyframes.tum"
    csv = tmp_path / "mocap.csv"
    _write_euroc_mocap(csv, t, p, R)
    seen = []
    for gt in (tum, csv):
        out = CliRunner().invoke(main, ["evaluate", str(tmp_path / "run"), "--gt", str(gt), "--align", "posyaw"])
        assert out.exit_code == 0, out.output
        assert "rmse 0.0100 m, mean 0.0100 m, median 0.0100 m, max 0.0100 m" in out.output
        d = json.loads((tmp_path / "run" / "ape.json").read_text())
        assert d["n_poses"] == len(t) and d["align"] == "posyaw" and d["groundtruth"] == str(gt)
        for k in ("rmse_m", "mean_m", "median_m", "max_m"):
            assert abs(d[k] - 0.01) < 1e-6
        seen.append(d["rmse_m"])
    assert abs(seen[0] - seen[1]) < 1e-8


def test_evaluate_missing_run_is_a_one_line_error(tmp_path):
    t, p, R = _truth(10)
    gt = tmp_path / "mocap.csv"
    _write_euroc_mocap(gt, t, p, R)
    out = CliRunner().invoke(main, ["evaluate", str(tmp_path / "nothing"), "--gt", str(gt)])
    assert out.exit_code == 1
    assert "keyframes.tum" in out.output and out.output.count("\n") == 1
