"""Readout (line delay), camera-gyro offset and rotation from a gyro and a video
(gtsam_rsvio.diagnose.gyro_readout), and the phone-clip loaders (gtsam_rsvio.datasets.phone)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import SHARED
from gtsam_rsvio.diagnose.gyro_readout import _Problem
from gtsam_rsvio.estimator.initialization.gyro_pairs import GyroRotation, PairObservations
from gtsam_rsvio.datasets.phone import load_gyro_frames, load_mars_logger
from gtsam_rsvio.errors import InputError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import rs_phone  # noqa: E402


def test_gyro_rotation_of_a_constant_rate_is_exact_between_samples():
    w = np.array([0.3, -0.2, 0.5])
    t = np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.002, 0.004, 200)])
    g = GyroRotation(t, np.tile(w, (len(t), 1)))
    tab = g.table(np.zeros(3))
    tq = np.linspace(0.0, t[-1], 37)
    R = g.at(tab, tq)
    np.testing.assert_allclose(R, Rotation.from_rotvec(tq[:, None] * w).as_matrix(), atol=1e-12)
    R_b = g.at(g.table(w), tq)                      # the bias removes the whole rate
    np.testing.assert_allclose(R_b, np.broadcast_to(np.eye(3), R_b.shape), atol=1e-12)
    with pytest.raises(InputError, match="leave the gyro"):
        g.at(tab, np.array([t[-1] + 1e-3]))


def test_translation_direction_is_eliminated_exactly_on_coplanar_bearings():
    """Noise-free pairs from a camera translating along v: the weighted linear fit returns +-v
    and zero residuals; a wrong line delay does not (the residual carries the readout)."""
    rng = np.random.default_rng(1)
    v_true = np.array([0.3, -0.2, 0.93])
    v_true /= np.linalg.norm(v_true)
    X = rng.uniform([-3, -2, 4], [3, 2, 9], (60, 3))
    c1, c2 = np.zeros(3), 0.1 * v_true
    d1, d2 = X - c1, X - c2
    obs = PairObservations(np.zeros(60, np.int64), np.zeros((60, 2)), np.zeros((60, 2)),
                           d1[:, :2] / d1[:, 2:], d2[:, :2] / d2[:, 2:])
    g = GyroRotation(np.array([-1.0, 2.0]), np.zeros((2, 3)))
    p = _Problem(obs, g, np.array([0.0, 0.05]), 500.0, (np.zeros(60), np.zeros(60)), np.eye(3))
    D1, D2 = p.bearings(np.zeros(8))
    v = p.velocities(D1, D2)[0]
    assert abs(abs(v @ v_true) - 1.0) < 1e-9
    assert np.abs(p.residuals(np.zeros(8))).max() < 1e-6


def test_simulated_fast1_readout_offset_and_rotation_are_recovered():
    """1 s of fast-1 with the sequence's noisy, biased gyro. Bounds: 3 formal standard errors
    (measured: 13.93 +- 0.16 ms against 14.15; offset 0.14 +- 0.10 ms against 0), the rotation
    within 0.5 deg (measured 0.14), a global shutter at least 1.5x the cost (measured 2.1x)."""
    c = rs_phone.sim_case("fast-1")
    f = c["fit"]
    assert abs(f.line_delay_s - c["truth_s"]) < 3 * f.line_delay_se_s + 0.05e-6, (f.line_delay_s, f.line_delay_se_s)
    assert f.line_delay_se_s < 1e-6
    assert abs(f.time_offset_s) < 3 * f.time_offset_se_s + 1e-4
    assert c["R_err_deg"] < 0.5
    assert f.hypotheses["global shutter"]["cost"] > 1.5 * f.cost
    assert f.hypotheses["truth"]["cost"] < 1.01 * f.cost


def _gyro_frames_folder(root: Path, n_frames=3, n_gyro=50) -> Path:
    (root / "frames").mkdir(parents=True)
    def seconds(us: int) -> str:         # exact decimal text of a microsecond stamp
        return f"{us // 1_000_000}.{us % 1_000_000:06d}"

    t0_us = 4328040426246
    with open(root / "gyro.txt", "w") as fh:
        for i in range(n_gyro):
            fh.write(f"{0.01 * i:.6e},{0.02:.6e},{-0.01:.6e},{seconds(t0_us + 2400 * i)}\n")
    with open(root / "framestamp.txt", "w") as fh:
        for i in range(n_frames):
            fh.write(f"{seconds(t0_us + 33300 * i)}\n")
    for i in range(n_frames):
        cv2.imwrite(str(root / "frames" / f"RE_frame-{i + 1}.jpg"), np.full((6, 8, 3), 40 * i, np.uint8))
    return root


def test_gyro_frames_loader_and_its_bad_input(tmp_path):
    c = load_gyro_frames(_gyro_frames_folder(tmp_path / "ok"))
    assert [f.t_ns for f in c.frames] == [4328040426246000, 4328040459546000, 4328040492846000]
    assert c.frames[2].read().shape == (6, 8) and c.gyro_rad_s.shape == (50, 3)
    assert c.gyro_t_ns[1] - c.gyro_t_ns[0] == 2_400_000
    bad = _gyro_frames_folder(tmp_path / "unsorted")
    lines = (bad / "gyro.txt").read_text().splitlines()
    lines[4], lines[5] = lines[5], lines[4]
    (bad / "gyro.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"gyro.txt:6: timestamp .* earlier"):
        load_gyro_frames(bad)
    extra = _gyro_frames_folder(tmp_path / "extra")
    cv2.imwrite(str(extra / "frames" / "RE_frame-9.jpg"), np.zeros((6, 8), np.uint8))
    with pytest.raises(InputError, match=r"RE_frame-9.jpg: frame number 9 has no stamp"):
        load_gyro_frames(extra)
    nan = _gyro_frames_folder(tmp_path / "nan")
    (nan / "gyro.txt").write_text((nan / "gyro.txt").read_text().replace("2.000000e-02", "nan", 1))
    with pytest.raises(InputError, match=r"gyro.txt:1: .*not finite"):
        load_gyro_frames(nan)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="gyro.txt: file missing"):
        load_gyro_frames(tmp_path / "empty")


def _mars_folder(root: Path, n_frames=4, n_meta=None) -> Path:
    root.mkdir(parents=True)
    w = cv2.VideoWriter(str(root / "movie.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (64, 48))
    if not w.isOpened():
        pytest.skip("OpenCV can not write mp4 here")
    for k in range(n_frames):
        w.write(np.full((48, 64, 3), 30 * k, np.uint8))
    w.release()
    with open(root / "movie_metadata.csv", "w") as fh:
        fh.write("Timestamp[nanosec],fx[px],fy[px],Frame No.,Exposure time[nanosec],Sensor frame duration[nanosec],"
                 "Frame readout time[nanosec],ISO,Focal length,Focus distance,AF mode,Unix time[nanosec]\n")
        for k in range(n_meta or n_frames):
            fh.write(f"{1000000000 + 33400000 * k},80.5,80.5,{k},10000000,33333333,20733000,144,3.95,0.16,3,0\n")
    with open(root / "gyro_accel.csv", "w") as fh:
        fh.write("Timestamp[nanosec],gx[rad/s],gy[rad/s],gz[rad/s],ax[m/s^2],ay[m/s^2],az[m/s^2],Unix time[nanosec]\n")
        for i in range(20):
            fh.write(f"{990000000 + 10000000 * i},0.01,0.02,0.03,0,9.8,0,0\n")
    return root


def test_mars_loader_and_its_bad_input(tmp_path):
    c = load_mars_logger(_mars_folder(tmp_path / "ok"))
    assert len(c.frames) == 4 and c.readout_s == pytest.approx(0.020733)
    assert c.camera.width == 64 and c.camera.height == 48 and c.camera.cx == 31.5 and c.camera.fx == 80.5
    imgs = [f.read() for f in c.frames]
    assert imgs[3].shape == (48, 64) and imgs[3].mean() > imgs[0].mean()
    assert c.frames[1].read().mean() == pytest.approx(imgs[1].mean())        # going back re-opens the decoder
    assert len(c.within_gyro(0.01).frames) == 4 and len(c.within_gyro(0.05).frames) == 2   # gyro 0.99..1.18 s
    with pytest.raises(InputError, match="the movie has 4 frames, movie_metadata.csv 5 lines"):
        load_mars_logger(_mars_folder(tmp_path / "count", n_meta=5))
    bad = _mars_folder(tmp_path / "meta")
    text = (bad / "movie_metadata.csv").read_text().splitlines()
    text[2] = text[2].replace(",80.5,", ",-80.5,", 1)
    (bad / "movie_metadata.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match=r"movie_metadata.csv:3: focal length"):
        load_mars_logger(bad)
    dup = _mars_folder(tmp_path / "dup")
    g = (dup / "gyro_accel.csv").read_text().splitlines()
    g[3] = g[2]
    (dup / "gyro_accel.csv").write_text("\n".join(g) + "\n")
    with pytest.raises(InputError, match=r"gyro_accel.csv:4: duplicate timestamp"):
        load_mars_logger(dup)
    (tmp_path / "ok" / "movie.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="movie.mp4"):
        load_mars_logger(tmp_path / "ok")


@pytest.mark.skipif(not (SHARED / "data" / "rs-phone-gyro-frames").is_dir(),
                    reason="../shared/data/rs-phone-gyro-frames (real phone frames and gyro) not present")
def test_real_car_phone_clip_is_a_rolling_shutter_of_about_31_ms():
    """The car clip (20 frames, 412 Hz gyro). Measured: 31.47 +- 0.26 ms; a global shutter costs
    2.7x, the 15.139 ms alternative of the source script 1.6x, its 33.312 ms 1.006x. The bounds
    are wide (28-35 ms) because the formal error ignores the model's own errors (skew, resizing)."""
    f = rs_phone.gyro_frames_case()
    assert 28e-3 < f.readout_s < 35e-3, f.readout_s
    assert f.hypotheses["global shutter"]["cost"] > 2.0 * f.cost
    assert f.hypotheses["15.139 ms"]["cost"] > 1.3 * f.cost
    assert f.hypotheses["33.312 ms"]["cost"] < 1.05 * f.cost


def test_readout_cli_needs_intrinsics_for_gyro_frames(tmp_path):
    from click.testing import CliRunner

    from gtsam_rsvio.cli import main

    root = _gyro_frames_folder(tmp_path / "c")
    res = CliRunner().invoke(main, ["readout", str(root), "--format", "gyro-frames", "--out", str(tmp_path / "o")])
    assert res.exit_code == 1 and "give --intrinsics FX FY CX CY" in res.output
