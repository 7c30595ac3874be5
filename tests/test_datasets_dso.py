"""The ``dso/`` layout of TUM-VI / TUM-RSVI exports (gtsam_rsvio/datasets/dso.py): small folders
written in its format, JPEG images, an uneven frame rate, malformed files naming file and line, and
the simulator's sequence converted to dso/ giving the ASL folder's trajectory exactly."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from gtsam_rsvio.datasets import detect_format, load_sequence
from gtsam_rsvio.datasets.dso import load_dso
from gtsam_rsvio.errors import InputError
from test_datasets_writers import CAMCHAIN_YAML
from test_kalibr_inputs import IMU_YAML, sim_images  # noqa: F401 (fixture)

T0 = 1_520_530_308_199_447_626          # a TUM-VI-like stamp [ns]
W, H = 32, 24
# uneven frame intervals [ns] (TUM-VI drops and jitters frames)
DT_NS = [50_000_000, 50_000_123, 99_999_877, 50_000_000]


def write_dso(root, cams=("cam1",), ext=".jpg", stems="ns", n_imu=60):
    dso = root / "dso"
    t = T0 + np.concatenate([[0], np.cumsum(DT_NS)]).astype(np.int64)
    rng = np.random.default_rng(0)
    for cam in cams:
        (dso / cam / "images").mkdir(parents=True)
        lines = ["# timestamp [ns] timestamp [s] exposure [ms]"]
        for k, tk in enumerate(t):
            stem = str(tk) if stems == "ns" else f"{k:05d}"
            img = (rng.random((H, W)) * 255).astype(np.uint8)
            cv2.imwrite(str(dso / cam / "images" / (stem + ext)), img)
            lines.append(f"{stem} {tk // 10**9}.{tk % 10**9:09d} {7.5 + k}")
        (dso / cam / "times.txt").write_text("\n".join(lines) + "\n")
        (dso / cam / "camera.txt").write_text("EquiDistant 0.37 0.37 0.5 0.5 0.0 0.0 0.0 0.0\n32 24\ncrop\n32 24\n")
    ti = T0 - 20_000_000 + 5_000_000 * np.arange(n_imu)
    (dso / "imu.txt").write_text("#timestamp [ns] w_RS_S_x [rad s^-1] w_RS_S_y w_RS_S_z a_RS_S_x [m s^-2] a_RS_S_y a_RS_S_z\n"
                                 + "".join(f"{x} 0.1 0.2 {0.01 * i} 0.0 0.0 9.81\n" for i, x in enumerate(ti)))
    text = CAMCHAIN_YAML.format(w=W, h=H)
    (dso / "camchain.yaml").write_text(text + text.replace("cam0:", "cam1:").replace("/cam0/image_raw", "/cam1/image_raw")
                                       .replace("line_delay: 2.9e-05", "line_delay: 2.94737e-05"))
    (dso / "imu_config.yaml").write_text(IMU_YAML.format(an=0.08, aw=4e-4, gn=4e-3, gw=2e-5, rate=200.0))
    (dso / "gt_imu.csv").write_text("#timestamp [ns],p_x,p_y,p_z,q_w,q_x,q_y,q_z\n"
                                    + "".join(f"{T0 + 8_333_333 * k},{k},0,1,1,0,0,0\n" for k in range(5)))
    return root


def test_tum_vi_style_folder_loads(tmp_path):
    root = write_dso(tmp_path / "dataset-room1_512_16")
    assert detect_format(root) == "dso" and detect_format(root / "dso") == "dso"
    seq = load_sequence(root)
    t = [f.t_ns for f in seq.images]
    assert t == list(T0 + np.concatenate([[0], np.cumsum(DT_NS)]))          # the ns stems, exactly
    assert seq.images[2].path.suffix == ".jpg" and seq.images[2].read().shape == (H, W)    # JPEG decodes
    np.testing.assert_allclose(seq.extras["exposure_ms"], [7.5, 8.5, 9.5, 10.5, 11.5])
    c = seq.calibration                                       # cam1 of dso/camchain.yaml
    assert c.line_delay_s == 2.94737e-05 and c.time_offset_s == 0.0021 and c.camera.k1 == 0.02
    assert c.rate_hz == pytest.approx(1e9 / 50_000_061.5)    # median of the uneven intervals
    assert seq.imu_noise.gyroscope_noise_density == 4e-3 and seq.imu_noise.rate_hz == 200.0
    assert len(seq.imu) == 60 and seq.imu.gyro_rad_s[3, 2] == pytest.approx(0.03)
    assert seq.groundtruth.p_W_B[2, 0] == 2.0
    assert seq.extras["format"] == "dso" and seq.name == "dataset-room1_512_16"


def test_dso_frame_ids_take_the_seconds_column_and_png(tmp_path):
    root = write_dso(tmp_path / "s", ext=".png", stems="id")
    seq = load_dso(root / "dso")
    assert [f.path.name for f in seq.images[:2]] == ["00000.png", "00001.png"]
    assert seq.images[1].t_ns == T0 + DT_NS[0]             # parsed exactly from the 9-decimal seconds


def test_camera_choice(tmp_path):
    root = write_dso(tmp_path / "s", cams=("cam0", "cam1"))
    with pytest.raises(InputError, match=r"dso: 2 cameras \(cam0, cam1\): pick one with --camera"):
        load_sequence(root)
    assert load_sequence(root, camera="cam0").calibration.line_delay_s == 2.9e-05
    assert load_sequence(root, config="tum_rsvi").extras["camera"] == "cam1"       # dataset.camera: cam1
    with pytest.raises(InputError, match=r"no cam2/times.txt \(cameras here: cam0, cam1\)"):
        load_sequence(root, camera="cam2")


def test_a_folder_with_mav0_stays_asl(tmp_path):
    root = write_dso(tmp_path / "s")
    (root / "mav0").mkdir()
    assert detect_format(root) != "dso"
    assert detect_format(root / "dso") == "dso"


def _edit(path, line_no, text):
    lines = path.read_text().splitlines()
    lines[line_no - 1] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("line_no, text, match", [
    (3, "{stem} 1520530308.2x 7.5", r"times.txt:3: time '1520530308.2x' is not a number of s"),
    (3, "{stem} {t} 7.5 99", r"times.txt:3: expected 1-3 columns"),
    (3, "{stem} {t} -1", r"times.txt:3: exposure -1 ms is negative"),
    (3, "{stem} {t} nan", r"times.txt:3: exposure \[ms\] 'nan' is not finite"),
    (3, "1520530308000000000", r"times.txt:3: frame time earlier than the previous line's"),
    (3, "123456 {t} 7.5", r"times.txt:3: no image 123456\{.png,.jpg,.jpeg\} in"),
])
def test_malformed_times_name_the_line(tmp_path, line_no, text, match):
    root = write_dso(tmp_path / "s")
    times = root / "dso" / "cam1" / "times.txt"
    stem, t, _ = times.read_text().splitlines()[line_no - 1].split()
    _edit(times, line_no, text.format(stem=stem, t=t))
    with pytest.raises(InputError, match=match):
        load_dso(root)


def test_missing_image_skip_policy(tmp_path):
    root = write_dso(tmp_path / "s")
    stem = (root / "dso" / "cam1" / "times.txt").read_text().splitlines()[2].split()[0]
    (root / "dso" / "cam1" / "images" / f"{stem}.jpg").unlink()
    with pytest.raises(InputError, match=r"times.txt:3: no image"):
        load_dso(root)
    seq = load_dso(root, on_missing_image="skip")
    assert len(seq.images) == 4 and seq.extras["skipped"]["missing_image"] == 1


@pytest.mark.parametrize("text, match", [
    ("1520530308179447626 0.1 0.2", r"imu.txt:3: expected 7 columns, found 3"),
    ("1520530308184447626 0.1 0.2 x 0 0 9.81", r"imu.txt:3: column 4 'x' is not a number"),
    ("1520530308.17 0.1 0.2 0.3 0 0 9.81", r"imu.txt:3: timestamp '1520530308.17' is not an integer"),
])
def test_malformed_imu_names_the_line(tmp_path, text, match):
    root = write_dso(tmp_path / "s")
    _edit(root / "dso" / "imu.txt", 3, text)
    with pytest.raises(InputError, match=match):
        load_dso(root)


def asl_to_dso(asl_root, out_root):
    """The simulator's ASL folder rewritten as dso/ (PNG copied, lossless; times with exposure)."""
    seq = load_sequence(asl_root)
    dso = out_root / "dso"
    (dso / "cam0" / "images").mkdir(parents=True)
    rows = []
    for f in seq.images:
        shutil.copy(f.path, dso / "cam0" / "images" / f"{f.t_ns}.png")
        rows.append(f"{f.t_ns} {f.t_ns // 10**9}.{f.t_ns % 10**9:09d} 5.0\n")
    (dso / "cam0" / "times.txt").write_text("#timestamp [ns] timestamp [s] exposure [ms]\n" + "".join(rows))
    imu = seq.imu
    (dso / "imu.txt").write_text("#timestamp [ns] gx gy gz ax ay az\n" + "".join(
        f"{t} " + " ".join(repr(float(x)) for x in (*g, *a)) + "\n"
        for t, g, a in zip(imu.t_ns, imu.gyro_rad_s, imu.acc_m_s2)))
    shutil.copy(asl_root / "camchain.yaml", dso / "camchain.yaml")
    n = seq.imu_noise
    (dso / "imu_config.yaml").write_text(IMU_YAML.format(an=n.accelerometer_noise_density, aw=n.accelerometer_random_walk,
                                                         gn=n.gyroscope_noise_density, gw=n.gyroscope_random_walk,
                                                         rate=n.rate_hz))
    return out_root


def test_simulated_sequence_as_dso_gives_the_asl_trajectory(sim_images, tmp_path):  # noqa: F811
    from gtsam_rsvio.cli import main

    root = asl_to_dso(sim_images, tmp_path / "dataset-sim")
    common = ["--config", "sim_images", "--max-frames", "30", "--no-progress"]
    r_asl = CliRunner().invoke(main, ["run", str(sim_images), "--out", str(tmp_path / "asl")] + common)
    r_dso = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "dso")] + common)
    assert r_asl.exit_code == 0 and r_dso.exit_code == 0, r_asl.output + r_dso.output
    asl = (tmp_path / "asl" / "frames.tum").read_text().splitlines()
    assert len(asl) >= 10 and (tmp_path / "dso" / "frames.tum").read_text().splitlines() == asl
