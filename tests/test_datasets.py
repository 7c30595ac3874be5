"""Loaders on tiny files written in each exact layout (tests/test_datasets_writers.py), on the
gtsam wheel's eqvio csv, and (when ../shared is present) on the real EuRoC V1_01 folder."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SHARED
from gtsam_rsvio.camera.models import EquidistantCamera, PinholeCamera, RadTanCamera
from gtsam_rsvio.datasets import detect_format, load_sequence
from gtsam_rsvio.datasets.config import available_configs, load_config, _has_unit
from gtsam_rsvio.datasets.eqvio import load_eqvio
from gtsam_rsvio.datasets.euroc import load_euroc
from gtsam_rsvio.datasets.whu import WhuLayout, load_whu
from gtsam_rsvio.datasets.zju import load_zju
from gtsam_rsvio.errors import ConfigError, InputError
from test_datasets_writers import CAM_DT_NS, IMU_DT_NS, T0_NS, imu_rows, write_euroc, write_whu, write_zju

EUROC_REAL = SHARED / "data" / "euroc-v1-01-sensors"


def test_euroc_values(tmp_path):
    seq = load_euroc(write_euroc(tmp_path / "V1"))
    t, g, a = imu_rows(40)
    np.testing.assert_array_equal(seq.imu.t_ns, t)
    np.testing.assert_array_equal(seq.imu.gyro_rad_s, g)      # repr() round-trips exactly
    np.testing.assert_array_equal(seq.imu.acc_m_s2, a)
    cam = seq.calibration.camera
    assert isinstance(cam, RadTanCamera) and (cam.width, cam.height) == (64, 48)
    assert cam.k1 == -0.28340811 and cam.fx == 45.8654
    assert seq.calibration.T_B_C[0, 3] == -0.0216401454975
    assert seq.calibration.line_delay_s == 0.0                # EuRoC: global shutter
    assert seq.imu_noise.gyroscope_noise_density == 1.6968e-4
    assert [f.t_ns for f in seq.images] == [T0_NS + CAM_DT_NS * k for k in range(4)]
    assert seq.images[2].read().shape == (48, 64)
    gt = seq.groundtruth
    assert gt.t_ns[1] == T0_NS + 2 * IMU_DT_NS and gt.p_W_B[1, 0] == pytest.approx(0.2)
    np.testing.assert_allclose(np.linalg.norm(gt.q_W_B_wxyz, axis=1), 1.0)
    assert gt.bias_acc_m_s2[0, 2] == 0.03
    assert seq.features is None and detect_format(tmp_path / "V1") == "euroc"


def test_simulator_layout_camchain_and_features(tmp_path):
    root = write_euroc(tmp_path / "sim", camchain=True, features=True, groundtruth=True)
    assert detect_format(root) == "sim"
    seq = load_sequence(root)
    c = seq.calibration
    assert isinstance(c.camera, EquidistantCamera) and c.camera.k4 == 0.005   # camchain wins over sensor.yaml
    assert c.line_delay_s == 2.9e-5 and c.time_offset_s == 0.0021
    # T_cam_imu inverted: the camera origin in the body frame
    np.testing.assert_allclose(c.T_B_C @ np.array([0, 0, 0, 1.0]), [0.0, -0.1, 0.05, 1.0], atol=1e-12)  # -R^T t
    frames = list(seq.iter_features())
    assert len(frames) == 4 and [len(f) for f in frames] == [5] * 4
    f2 = frames[2]
    np.testing.assert_array_equal(f2.feature_ids, np.arange(2, 7))
    np.testing.assert_allclose(f2.uv_raw[0], [10.0 + 4 + 1.0, 10.0])
    np.testing.assert_allclose(c.camera.distort(f2.xy_norm), f2.uv_raw, atol=1e-9)   # xy_norm from the model


def test_sim_features_without_images_and_empty_frames(tmp_path):
    root = write_euroc(tmp_path / "sim", camchain=True, features=True, images=False)
    lines = (root / "mav0/features/data.csv").read_text().splitlines()
    t1 = str(T0_NS + CAM_DT_NS)
    (root / "mav0/features/data.csv").write_text("\n".join(ln for ln in lines if not ln.startswith(t1)) + "\n")
    seq = load_euroc(root)
    assert seq.images is None
    counts = [len(f) for f in seq.features]
    assert counts == [5, 0, 5, 5]                  # the frame without tracks is kept, empty


def test_tum_rsvi_export_detected_uses_cam1_and_unknown_line_delay(tmp_path):
    root = write_euroc(tmp_path / "dataset-seq3", camera="cam1", groundtruth=False)
    assert detect_format(root) == "tum-rsvi"
    seq = load_sequence(root, config="tum_rsvi")
    assert seq.extras["camera"] == "cam1" and len(seq.images) == 4
    assert seq.calibration.line_delay_s is None     # to be estimated
    assert seq.gravity_m_s2 == 9.80766


def test_eqvio_wheel_file():
    seq = load_eqvio()
    assert detect_format(seq.source) == "eqvio"
    assert len(seq.imu) == 6001 and len(seq.features) == 601
    # first IMU row of the file: 1403715273.2621431 s, parsed exactly from its text
    assert seq.imu.t_ns[0] == 1_403_715_273_262_143_100
    np.testing.assert_allclose(seq.imu.acc_m_s2[0], [9.0874956666666655, 0.13075533333333333, -3.6938381666666662])
    # T_ci is EuRoC cam0's T_BS (camera -> IMU), from EuRoC V1_01 cam0/sensor.yaml
    T_BS = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
                     [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
                     [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949], [0, 0, 0, 1]])
    np.testing.assert_allclose(seq.calibration.T_B_C, T_BS, atol=1e-8)
    f0 = seq.features[0]
    np.testing.assert_array_equal(f0.feature_ids[:3], [1, 2, 3])
    np.testing.assert_allclose(f0.xy_norm[0], [0.24214458769801039, 0.29022359629266958])
    cam = seq.calibration.camera
    assert cam.in_image(f0.uv_raw).all()
    np.testing.assert_allclose(cam.undistort(f0.uv_raw), f0.xy_norm, atol=1e-9)
    gt = seq.groundtruth
    assert gt.t_ns[0] <= seq.features[0].t_ns and gt.t_ns[-1] >= seq.features[-1].t_ns   # covers the window
    assert len(gt.t_ns) == 621


@pytest.mark.skipif(not EUROC_REAL.is_dir(), reason="../shared/data/euroc-v1-01-sensors not present")
def test_eqvio_imu_matches_real_euroc_rows():
    """SOURCE.txt says the eqvio IMU rows are EuRoC's; the times agree to < 0.5 us."""
    e = load_euroc(EUROC_REAL)
    q = load_eqvio()
    i0 = int(np.searchsorted(e.imu.t_ns, q.imu.t_ns[0] - 500))
    np.testing.assert_array_equal(e.imu.gyro_rad_s[i0:i0 + 6001], q.imu.gyro_rad_s)
    assert np.abs(e.imu.t_ns[i0:i0 + 6001] - q.imu.t_ns).max() < 500


def test_zju_values(tmp_path):
    root = write_zju(tmp_path / "A0")
    assert detect_format(root) == "zju"
    seq = load_zju(root)
    assert seq.imu.t_ns[0] == 1_543_985_427_500_000_000
    assert seq.imu.t_ns[1] - seq.imu.t_ns[0] == 2_500_000                    # 400 Hz, exact
    # the benchmark's own writer prints %.14e: 15 digits, 10 us resolution, parsed exactly as written
    assert seq.images[1].t_ns == 1_543_985_427_533_330_000
    assert isinstance(seq.calibration.camera, PinholeCamera) and seq.calibration.camera.width == 64
    # extrinsic q [x y z w] = 90 deg about x
    np.testing.assert_allclose(seq.calibration.T_B_C[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    assert seq.calibration.line_delay_s is None
    assert seq.imu_noise.gyroscope_noise_density == 0.0025 and seq.imu_noise.rate_hz == 400
    # ground truth: quaternion FIRST in x y z w -> stored w x y z
    np.testing.assert_allclose(seq.groundtruth.q_W_B_wxyz[0], [0.8, 0.0, 0.0, 0.6])
    np.testing.assert_allclose(seq.groundtruth.p_W_B[3], [0.3, 2.0, 3.0])


def test_whu_default_and_remapped_layout(tmp_path):
    root = write_whu(tmp_path / "fast1")
    assert detect_format(root) == "whu"
    cfg = load_config("whu_rsvi")
    seq = load_sequence(root, config=cfg)
    assert len(seq.imu) == 30 and len(seq.images) == 3
    assert seq.imu.t_ns[0] == 100_000_000_000
    np.testing.assert_allclose(seq.groundtruth.q_W_B_wxyz[0], [1, 0, 0, 0])
    # a remapped layout: whitespace, time in us in the LAST column, quaternion w x y z
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "imu.txt").write_text("".join(f"1 2 3 4 5 6 {1000 * k}\n" for k in range(3)))
    (tmp_path / "other" / "cams.txt").write_text("")
    lay = WhuLayout(delimiter="whitespace", imu_file="imu.txt", imu_time_unit="us", imu_time_col=6,
                    imu_gyro_cols=(0, 1, 2), imu_acc_cols=(3, 4, 5), image_list_file="cams.txt")
    with pytest.raises(InputError, match="cams.txt"):   # empty image list
        load_whu(tmp_path / "other", lay)
    (tmp_path / "other" / "cams.txt").write_text("0.5 a.png\n")
    (tmp_path / "other" / "images").mkdir()
    (tmp_path / "other" / "images" / "a.png").write_bytes((root / "images" / "0.png").read_bytes())
    seq = load_whu(tmp_path / "other", lay, on_missing_image="error")
    np.testing.assert_array_equal(seq.imu.t_ns, [0, 1_000_000, 2_000_000])
    np.testing.assert_array_equal(seq.imu.acc_m_s2[0], [4, 5, 6])
    with pytest.raises(ConfigError, match="groundtruth_quat_order"):
        WhuLayout(groundtruth_quat_order="zyxw")
    with pytest.raises(ConfigError, match="unknown WHU layout keys"):
        WhuLayout.from_dict({"imu_fil": "x"})


def test_configs_parse_and_every_key_has_a_unit():
    mine = {"tum_rsvi.yaml", "sensetime.yaml", "whu_rsvi.yaml", "euroc.yaml"}
    found = {p.name for p in available_configs()} & mine
    assert found == mine
    tum = load_config("tum_rsvi")
    c = tum.calibration
    assert isinstance(c.camera, EquidistantCamera) and c.camera.fx == 739.1654756101043
    assert c.T_B_C[1, 3] == -0.0570823 and np.linalg.det(c.T_B_C[:3, :3]) == pytest.approx(1, abs=1e-4)
    assert tum.frontend.max_features == 150 and tum.frontend.min_distance_px == 25 and tum.frontend.fb_threshold_px == 0.5
    assert tum.estimator["knot_spacing_s"] == "auto" and tum.estimator["line_delay_bounds_s"] == [0.0, 35e-6]
    assert tum.imu_noise.accelerometer_noise_density == 8.0e-2 and tum.gravity_m_s2 == 9.80766
    assert load_config("sensetime").imu_noise.rate_hz == 400
    assert not _has_unit("knot_spacing") and _has_unit("knot_spacing_s")


def test_config_rejects_unitless_and_unknown_keys(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("dataset: {format: euroc}\nestimator: {knot_spacing: 0.05}\n")
    with pytest.raises(ConfigError, match="knot_spacing has no unit"):
        load_config(p)
    p.write_text("dataset: {format: euroc}\nfrontend: {max_featurez: 3}\n")
    with pytest.raises(ConfigError, match="no unit|unknown frontend"):
        load_config(p)
    p.write_text("dataset: {format: euroc}\nfrontend: {fb_threshold_px: -1}\n")
    with pytest.raises(ConfigError, match="fb_threshold_px"):
        load_config(p)


@pytest.mark.skipif(not EUROC_REAL.is_dir(), reason="../shared/data/euroc-v1-01-sensors not present")
def test_real_euroc_folder():
    seq = load_sequence(EUROC_REAL, config="euroc")
    assert len(seq.imu) == 29120 and len(seq.images) == 95
    assert seq.calibration.camera.fx == 458.654 and seq.calibration.camera.k2 == 0.07395907
    assert seq.images[0].read().shape == (480, 752)


def test_simulator_writer_output_round_trips(tmp_path):
    """The simulator's own writer (gtsam_rsvio.simulation.writer) -> this loader: the same
    observations, IMU, ground truth and calibration as the in-memory sequence."""
    sim = pytest.importorskip("gtsam_rsvio.simulation.simulate", reason="simulator not available")
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.writer import write_sequence

    r = sim.simulate(SimConfig(profile="fast-1", duration_s=2.0, seed=3))
    out = write_sequence(r, tmp_path / "fast1")
    assert detect_format(out) == "sim"
    seq = load_sequence(out)
    mem = list(r.sequence.features)
    got = list(seq.features)
    assert len(got) == len(mem) and sum(len(f) for f in got) > 1000
    for a, b in zip(mem, got):
        assert a.t_ns == b.t_ns
        np.testing.assert_array_equal(a.feature_ids, b.feature_ids)
        np.testing.assert_allclose(b.uv_raw, a.uv_raw, atol=1e-8)            # written with %.9f
        np.testing.assert_allclose(b.xy_norm, a.xy_norm, atol=1e-9)
    np.testing.assert_array_equal(seq.imu.t_ns, r.sequence.imu.t_ns)
    np.testing.assert_allclose(seq.calibration.T_B_C, r.T_B_C, atol=1e-12)
    assert seq.calibration.line_delay_s == pytest.approx(r.config.camera.line_delay_us * 1e-6, rel=1e-12)
    np.testing.assert_allclose(seq.groundtruth.p_W_B, r.sequence.groundtruth.p_W_B, atol=1e-9)


def test_simulator_preset_file_is_not_a_dataset_config(tmp_path):
    p = tmp_path / "sim.yaml"
    p.write_text("default:\n  duration_s: 60.0\n  camera:\n    rate_hz: 20.0\nwhu:\n  imu:\n    rate_hz: 90.0\n")
    with pytest.raises(ConfigError, match="simulator preset file"):
        load_config(p)


# ----------------------------------------------------------------------------------------
# audit of issue #5: calibration files in the forms real tools write them

def test_yaml_floats_without_a_dot(tmp_path):
    """PyYAML (YAML 1.1) reads ``29e-6`` as a STRING; Kalibr files edited by hand and yaml-cpp
    output write floats that way. Before: 'is not a number'."""
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    c = root / "camchain.yaml"
    c.write_text(c.read_text().replace("line_delay: 2.9e-05", "line_delay: 29e-6")
                 .replace("timeshift_cam_imu: 0.0021", "timeshift_cam_imu: -2E-3"))
    cal = load_euroc(root).calibration
    assert cal.line_delay_s == 29e-6 and cal.time_offset_s == -2e-3
    z = write_zju(tmp_path / "A0")
    y = z / "imu" / "sensor.yaml"
    y.write_text(y.read_text().replace("sigma_w: 0.0025", "sigma_w: 25e-4"))
    assert load_zju(z).imu_noise.gyroscope_noise_density == 25e-4


def test_camchain_T_imu_cam_form(tmp_path):
    """OpenVINS-style Kalibr files give ``T_imu_cam`` (camera -> IMU) instead of ``T_cam_imu``.
    Before: ignored, and sensor.yaml's T_BS silently used instead."""
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    c = root / "camchain.yaml"
    c.write_text(c.read_text().replace("T_cam_imu", "T_imu_cam"))
    T = load_euroc(root).calibration.T_B_C
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.0, -0.05])           # taken as written, not inverted
    np.testing.assert_allclose(T[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])


def test_camchain_locations(tmp_path):
    """Beside mav0 as ``camchain.yaml``, in a TUM-style ``dso/`` folder, as Kalibr's own
    ``camchain-imucam-<bag>.yaml`` (one only), or named explicitly."""
    root = write_euroc(tmp_path / "s", camera="cam1", groundtruth=False, camchain=True)
    text = (root / "camchain.yaml").read_text().replace("cam0:", "cam1:")
    (root / "camchain.yaml").unlink()
    assert load_euroc(root, camera="cam1").extras["camchain"] is None
    (root / "dso").mkdir()
    (root / "dso" / "camchain.yaml").write_text(text)
    seq = load_euroc(root, camera="cam1")
    assert seq.extras["camchain"].endswith("dso/camchain.yaml") and seq.calibration.line_delay_s == 2.9e-5
    (root / "dso" / "camchain.yaml").unlink()
    (root / "camchain-imucam-dataset-seq1.yaml").write_text(text)
    assert load_euroc(root, camera="cam1").calibration.time_offset_s == 0.0021
    (root / "camchain-imucam-other.yaml").write_text(text)
    with pytest.raises(InputError, match="several Kalibr camchain files"):
        load_euroc(root, camera="cam1")
    explicit = tmp_path / "my_chain.yaml"
    explicit.write_text(text.replace("line_delay: 2.9e-05", "line_delay: 3.0e-05"))
    assert load_sequence(root, camera="cam1", camchain=explicit).calibration.line_delay_s == 3.0e-5
    with pytest.raises(InputError, match="nope.yaml: file missing"):
        load_euroc(root, camera="cam1", camchain=tmp_path / "nope.yaml")


def test_zju_detected_by_its_folders(tmp_path):
    """A ZJU folder missing camera/data.csv: before, 'no known dataset layout'; now the ZJU
    loader names the missing file."""
    root = write_zju(tmp_path / "A0")
    (root / "camera" / "data.csv").unlink()
    assert detect_format(root) == "zju"
    with pytest.raises(InputError, match=r"camera/data.csv: file missing"):
        load_sequence(root)


def test_whu_auto_detection_with_the_config_layout(tmp_path):
    """``--format auto`` with a WHU config whose layout renames the files."""
    root = write_whu(tmp_path / "slow2")
    (root / "imu.csv").rename(root / "imu_data.txt")
    cfg_path = tmp_path / "whu.yaml"
    from gtsam_rsvio.datasets.config import config_path

    cfg_path.write_text(config_path("whu_rsvi").read_text().replace("imu_file: imu.csv", "imu_file: imu_data.txt"))
    cfg = load_config(cfg_path)
    assert detect_format(root, whu_layout=cfg.layout) == "whu"
    seq = load_sequence(root, config=cfg)
    assert seq.extras["format"] == "whu" and len(seq.imu) == 30
    with pytest.raises(InputError, match="no known dataset layout"):
        detect_format(root)


def test_whu_calibration_from_a_camchain_in_the_layout(tmp_path):
    from test_datasets_writers import CAMCHAIN_YAML, H, W

    root = write_whu(tmp_path / "fast1")
    (root / "calib.yaml").write_text(CAMCHAIN_YAML.format(w=W, h=H))
    seq = load_whu(root, {"calibration_file": "calib.yaml", "calibration_camera": "cam0"})
    c = seq.calibration
    assert isinstance(c.camera, EquidistantCamera) and c.line_delay_s == 2.9e-5 and c.time_offset_s == 0.0021
    with pytest.raises(InputError, match="calib.yaml: no entry 'cam3'"):
        load_whu(root, {"calibration_file": "calib.yaml", "calibration_camera": "cam3"})


def test_sim_yaml_every_value_has_a_unit():
    """configs/sim.yaml is read by the simulator's loader (no unit check there): every numeric
    field carries its unit in its name or in a comment on its line."""
    from gtsam_rsvio.datasets.config import UNIT_SUFFIXES, config_path

    missing = []
    for ln in config_path("sim").read_text().splitlines():
        body, _, comment = ln.partition("#")
        if ":" not in body or not body.split(":", 1)[1].strip():
            continue                                                  # comment, preset or section line
        key, value = (s.strip() for s in body.split(":", 1))
        if not any(ch.isdigit() for ch in value):
            continue                                                  # names and flags
        if not (key.endswith(UNIT_SUFFIXES) or comment.strip()):
            missing.append(key)
    assert not missing, f"sim.yaml fields without a unit: {missing}"


@pytest.mark.skipif(not (SHARED / "data" / "euroc-v1-01-groundtruth" / "V1_01_easy.csv").is_file(),
                    reason="../shared/data/euroc-v1-01-groundtruth not present")
def test_embedded_eqvio_groundtruth_is_the_shared_rows():
    """The embedded window is the shared OpenVINS file's rows, unchanged (SOURCE.txt)."""
    from gtsam_rsvio.datasets.eqvio import embedded_data_dir

    emb = (embedded_data_dir() / "groundtruth_eqvio_window.csv").read_text().splitlines()
    src = (SHARED / "data" / "euroc-v1-01-groundtruth" / "V1_01_easy.csv").read_text().splitlines()
    rows = [ln for ln in src[1:] if 1403715272262142976 <= int(ln.split(",")[0]) <= 1403715304262142976]
    assert emb == [src[0]] + rows and len(rows) == 621
