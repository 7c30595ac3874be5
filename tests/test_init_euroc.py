"""Initialization on real data: EuRoC V1_01_easy, the gtsam wheel's ``eqvio_processed_30s.csv``
(real ADIS16448 IMU at 200 Hz, real KLT tracks at 20 Hz, only 12-35 tracks per frame), against
the packaged ground truth. The MAV sits on the ground with its rotors running for the first
~5 s (accelerometer std 0.2-1.2 m/s^2 at rest), then takes off.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.datasets.sequence import GroundTruth
from gtsam_rsvio.errors import InputError
from gtsam_rsvio.estimator.initialization import InitConfig, Initializer, initial_spline


@pytest.fixture(scope="module")
def seq():
    from gtsam_rsvio.datasets.eqvio import default_eqvio_path, load_eqvio

    try:
        path = default_eqvio_path()
    except InputError as err:
        pytest.skip(f"gtsam example file missing: {err}")
    if not path.exists():
        pytest.skip(f"gtsam example file missing: {path}")
    return load_eqvio(path)


def _gt_at(gt: GroundTruth, t_ns: np.ndarray):
    """Nearest ground-truth sample (20 Hz, stamped within 0.5 ms of the frames)."""
    i = np.clip(np.searchsorted(gt.t_ns, t_ns), 1, len(gt.t_ns) - 1)
    j = np.where(np.abs(gt.t_ns[i] - t_ns) < np.abs(gt.t_ns[i - 1] - t_ns), i, i - 1)
    assert np.abs(gt.t_ns[j] - t_ns).max() < 1_000_000
    R = np.stack([gtsam.Rot3.Quaternion(*q).matrix() for q in gt.q_W_B_wxyz[j]])
    return R, gt.p_W_B[j], gt.v_W_B[j]


def _run(seq, config, start=0):
    init = Initializer(seq.calibration, seq.imu_noise, config)
    for k in range(start, len(seq.features)):
        init.add_frame(seq.features[k])
        res = init.try_initialize(seq.imu)
        if res.ok:
            return k, res
    return None, res


def _errors(seq, res):
    R, p, v = _gt_at(seq.groundtruth, res.t_ns)
    ez = np.array([0.0, 0.0, 1.0])
    tilt = np.arccos(np.clip(np.sum((res.R_W_B.transpose(0, 2, 1) @ ez) * (R.transpose(0, 2, 1) @ ez), 1), -1, 1))
    vb = np.einsum("kji,kj->ki", res.R_W_B, res.v_W_B) - np.einsum("kji,kj->ki", R, v)
    # 4-DoF alignment (yaw + translation: the init is gravity-aligned) of the frame positions
    from gtsam_rsvio.evaluation.ape import posyaw_alignment

    T = posyaw_alignment(res.p_W_B, p)
    ape = np.linalg.norm(res.p_W_B @ T[:3, :3].T + T[:3, 3] - p, axis=1)
    d_est = np.linalg.norm(res.p_W_B - res.p_W_B[0], axis=1)
    d_gt = np.linalg.norm(p - p[0], axis=1)
    return {"tilt_max_rad": float(tilt.max()), "vel_body_max_m_s": float(np.abs(vb).max()),
            "ape_rmse_m": float(np.sqrt(np.mean(ape**2))), "path_m": float(d_gt.max()),
            "scale_ratio": float(d_est @ d_gt / (d_gt @ d_gt)) if d_gt.max() > 1e-6 else float("nan"),
            "bias_gyro_err_rad_s": float(np.linalg.norm(res.bias_gyro_rad_s - seq.groundtruth.bias_gyro_rad_s[0]))}


def test_static_start(seq):
    """Default settings: the MAV at rest on the ground (still images, vibrating IMU) initializes
    statically after static_window_s = 0.8 s. Measured: gyro bias off the ground truth's by
    2.6e-3 rad/s (the ground truth's bias is [-0.002, 0.022, 0.077] rad/s), tilt 0.010 rad (the
    ground truth's z axis is itself 0.004-0.006 rad off the resting accelerometer's, and the
    0.07 m/s^2 accelerometer bias tilts by 0.007 rad). Bounds 1e-2 rad/s (an unestimated bias
    would be 0.08 off) and 0.02 rad."""
    k, res = _run(seq, InitConfig())
    assert res.ok and res.method == "static", res
    t_s = (seq.features[k].t_ns - seq.features[0].t_ns) / 1e9
    assert t_s < 1.5, t_s
    e = _errors(seq, res)
    assert e["bias_gyro_err_rad_s"] < 1e-2, e
    assert e["tilt_max_rad"] < 0.02, e


def test_visual_inertial_at_take_off(seq):
    """Static initialization disabled: the first visual-inertial initialization comes as the MAV
    takes off (frame 220, 11.0 s). Its 11 keyframe poses against the ground truth after a 4-DoF
    (yaw + translation) alignment, measured: APE RMSE 0.012 m over a 0.44 m path, tilt 0.019 rad,
    scale 0.949, body velocity 0.037 m/s, gyro bias 0.0115 rad/s. Bounds about 2x: APE 0.03 m,
    tilt 0.04 rad, scale within 15 %, velocity 0.1 m/s, gyro bias 0.02 rad/s (few tracks, 20-30
    per frame: the SfM rotations are good to ~1 mrad per 50 ms, ~0.01 rad/s of gyro bias)."""
    k, res = _run(seq, InitConfig(allow_static=False))
    assert res.ok and res.method == "visual-inertial", res
    e = _errors(seq, res)
    print("EuRoC V1_01 VI init at frame", k, e, res.diagnostics.get("scale_rel_std"))
    assert e["ape_rmse_m"] < 0.03, e
    assert e["tilt_max_rad"] < 0.04, e
    assert abs(e["scale_ratio"] - 1) < 0.15, e
    assert e["vel_body_max_m_s"] < 0.1, e
    assert e["bias_gyro_err_rad_s"] < 0.02, e
    # the initial spline (IMU-propagated) over the window, against the ground truth at 20 Hz
    t0_ns = int(seq.features[0].t_ns)
    sp = initial_spline(res, t0_ns, dt_s=0.05, imu=seq.imu)
    gt = seq.groundtruth
    sel = (gt.t_ns >= res.t_ns[0]) & (gt.t_ns <= res.t_ns[-1])
    ev = sp.evaluate((gt.t_ns[sel] - t0_ns) / 1e9)
    from gtsam_rsvio.evaluation.ape import posyaw_alignment

    T = posyaw_alignment(ev.p_W_B, gt.p_W_B[sel])
    ape = np.linalg.norm(ev.p_W_B @ T[:3, :3].T + T[:3, 3] - gt.p_W_B[sel], axis=1)
    print("spline APE RMSE over", int(sel.sum()), "ground-truth poses:", float(np.sqrt(np.mean(ape**2))))
    assert np.sqrt(np.mean(ape**2)) < 0.03


def test_visual_inertial_along_the_sequence(seq):
    """Visual-inertial initialization started from every 2 s of the flight (6-26 s, 11 starts,
    about 3 s in all): it must succeed every time. Bounds: median scale error 10 %, worst APE
    RMSE 0.03 m (figures in the report)."""
    rows = []
    for t_start in range(6, 27, 2):
        start = int(np.searchsorted([f.t_ns for f in seq.features], seq.features[0].t_ns + t_start * 10**9))
        k, res = _run(seq, InitConfig(allow_static=False), start)
        assert res.ok, (t_start, res)
        rows.append(_errors(seq, res))
    for key in ("ape_rmse_m", "tilt_max_rad", "scale_ratio", "vel_body_max_m_s", "bias_gyro_err_rad_s"):
        vals = np.array([r[key] for r in rows])
        print(f"{key}: median {np.median(vals):.4f}, min {vals.min():.4f}, max {vals.max():.4f}")
    assert np.median([abs(r["scale_ratio"] - 1) for r in rows]) < 0.1
    assert max(r["ape_rmse_m"] for r in rows) < 0.03
