"""Written sequences: the EuRoC/ASL layout, the truth files, the project's loaders, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from gtsam_rsvio.cli import main
from gtsam_rsvio.datasets.detect import load_sequence
from gtsam_rsvio.errors import ConfigError, RsvioError
from gtsam_rsvio.simulation import config_from_dict, load_truth_spline, parse_effects, simulate, write_sequence
from gtsam_rsvio.simulation.config import load_config

HEADERS = {
    "mav0/imu0/data.csv": "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                          "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]",
    "mav0/cam0/data.csv": "#timestamp [ns],filename",
    "mav0/features/data.csv": "#timestamp [ns],feature_id,u [px],v [px]",
}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim_features")
    cfg = config_from_dict({"profile": "fast-2", "duration_s": 2.5, "seed": 7,
                            "effects": {"time_offset": 0.003, "line_delay_mismatch": 2e-6, "outlier_tracks": 0.1}})
    res = simulate(cfg)
    write_sequence(res, out)
    return res, out


def test_layout_and_headers(written):
    res, out = written
    for rel, header in HEADERS.items():
        assert (out / rel).read_text().splitlines()[0] == header
    gt_header = (out / "mav0/state_groundtruth_estimate0/data.csv").read_text().splitlines()[0].split(",")
    assert gt_header[0] == "#timestamp" and len(gt_header) == 17 and gt_header[4].startswith("q_RS_w")
    assert gt_header[8].startswith("v_RS_R_x") and gt_header[11].startswith("b_w_RS_S_x") and gt_header[14].startswith("b_a_RS_S_x")
    cam = yaml.safe_load((out / "mav0/cam0/sensor.yaml").read_text())
    for key in ("T_BS", "rate_hz", "resolution", "camera_model", "intrinsics", "distortion_model", "distortion_coefficients"):
        assert key in cam
    np.testing.assert_allclose(np.reshape(cam["T_BS"]["data"], (4, 4)), res.T_B_C)
    imu = yaml.safe_load((out / "mav0/imu0/sensor.yaml").read_text())
    assert imu["gyroscope_noise_density"] == res.config.imu.gyroscope_noise_density and imu["rate_hz"] == 200.0
    chain = yaml.safe_load((out / "camchain.yaml").read_text())["cam0"]
    np.testing.assert_allclose(np.array(chain["T_cam_imu"]) @ res.T_B_C, np.eye(4), atol=1e-12)
    assert chain["line_delay"] == pytest.approx(res.config.camera.line_delay_us / 1e6)     # configured
    assert chain["timeshift_cam_imu"] == 0.0
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert truth["time_offset_s_true"] == 0.003 and truth["seed"] == 7 and truth["profile"] == "fast-2"
    assert truth["line_delay_s_true"] == pytest.approx(chain["line_delay"] + 2e-6)
    assert truth["effects"]["outlier_tracks"] == 0.1 and len(truth["outlier_track_ids"]) > 0
    assert truth["bias_acc_init_m_s2"] == list(res.config.imu.bias_acc_init_m_s2)


def test_features_file_sorted_and_exact(written):
    res, out = written
    data = np.loadtxt(out / "mav0/features/data.csv", delimiter=",", skiprows=1, dtype=str)
    t = data[:, 0].astype(np.int64)
    ids = data[:, 1].astype(np.int64)
    order = np.lexsort((ids, t))
    assert np.array_equal(order, np.arange(len(t)))                      # time, then id
    uv = data[:, 2:4].astype(float)
    mem = np.concatenate([f.uv_raw for f in res.sequence.features])
    np.testing.assert_allclose(uv, mem, atol=1e-9)                        # %.9f
    assert set(np.unique(t)) <= set(res.frame_t_cam_ns.tolist())


def test_project_loader_reads_the_written_sequence(written):
    res, out = written
    seq = load_sequence(out)
    np.testing.assert_array_equal(seq.imu.t_ns, res.sequence.imu.t_ns)
    np.testing.assert_allclose(seq.imu.gyro_rad_s, res.sequence.imu.gyro_rad_s, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(seq.imu.acc_m_s2, res.sequence.imu.acc_m_s2, rtol=1e-8, atol=1e-12)
    assert seq.calibration.line_delay_s == pytest.approx(res.config.camera.line_delay_us / 1e6)
    assert seq.calibration.time_offset_s == 0.0
    np.testing.assert_allclose(seq.calibration.T_B_C, res.T_B_C, atol=1e-12)
    assert seq.calibration.camera.k1 == pytest.approx(res.camera_configured.k1)
    frames = list(seq.iter_features())
    mem = [f for f in res.sequence.features if len(f)]
    assert len(frames) >= len(mem)
    by_t = {f.t_ns: f for f in frames}
    for f in mem:
        g = by_t[f.t_ns]
        assert np.array_equal(g.feature_ids, f.feature_ids)
        np.testing.assert_allclose(g.uv_raw, f.uv_raw, atol=1e-9)
    gt = seq.groundtruth
    np.testing.assert_allclose(gt.p_W_B, res.sequence.groundtruth.p_W_B, atol=1e-10)
    np.testing.assert_allclose(gt.bias_acc_m_s2, res.sequence.groundtruth.bias_acc_m_s2, atol=1e-10)
    # the truth spline file reproduces the in-memory truth
    sp, t0 = load_truth_spline(out)
    assert t0 == res.t0_ns
    np.testing.assert_allclose(sp.evaluate([0.5, 1.7]).R_W_B, res.spline.evaluate([0.5, 1.7]).R_W_B, atol=1e-15)


def test_image_mode_writes_pngs_the_loader_reads(tmp_path):
    cfg = config_from_dict({"profile": "medium-1", "duration_s": 0.5, "mode": "images", "images": {"texture_px": 512}})
    res = simulate(cfg)
    write_sequence(res, tmp_path)
    assert not (tmp_path / "mav0/features").exists()
    seq = load_sequence(tmp_path)
    assert len(seq.images) == len(res.frame_t_cam_ns) == 10
    assert np.array_equal(seq.images[3].read(), res.render(3))


def test_refuses_to_overwrite(written, tmp_path):
    res, out = written
    with pytest.raises(RsvioError, match="exists"):
        write_sequence(res, out)


def test_config_and_effect_parsing(tmp_path):
    assert parse_effects([]).active() == {}                                    # all off by default
    e = parse_effects(["time_offset=0.003", "imu_scale = 0.005"])
    assert e.time_offset == 0.003 and e.imu_scale == 0.005 and e.active() == {"time_offset": 0.003, "imu_scale": 0.005}
    for bad in (["nope=1"], ["time_offset"], ["time_offset=x"], ["time_offset=nan"]):
        with pytest.raises(ConfigError):
            parse_effects(bad)
    with pytest.raises(ConfigError):
        config_from_dict({"imu": {"rate": 10}})
    with pytest.raises(ConfigError, match="line delay"):
        config_from_dict({"camera": {"line_delay_us": 2000.0}}).validate()       # us taken for ns
    with pytest.raises(ConfigError, match="frame period"):
        config_from_dict({"effects": {"exposure_blur": 0.06}}).validate()
    config_from_dict({"camera": {"rate_hz": 30.0, "line_delay_us": 69.44},
                      "effects": {"line_delay_mismatch": 15e-6}}).validate()     # readout > period: allowed
    with pytest.raises(ConfigError):
        config_from_dict({"effects": {"outlier_tracks": 1.5}}).validate()
    p = tmp_path / "sim.yaml"
    p.write_text("whu:\n  imu: {rate_hz: 90}\n  camera: {rate_hz: 30, line_delay_us: 69.44}\n")
    c = load_config(p, "whu")
    assert c.imu.rate_hz == 90.0 and c.camera.line_delay_us == 69.44
    with pytest.raises(ConfigError, match="preset"):
        load_config(p, "tum")


def test_repository_sim_config_presets():
    from gtsam_rsvio.configs import config_path

    path = config_path("sim")
    d, w = load_config(path, "default"), load_config(path, "whu")
    assert d.imu.rate_hz == 200 and d.camera.rate_hz == 20 and d.camera.line_delay_us == 29.47
    assert w.imu.rate_hz == 90 and w.camera.rate_hz == 30 and w.camera.line_delay_us == 69.44
    w.validate()


def test_cli_simulate(tmp_path):
    out = tmp_path / "cli"
    r = CliRunner().invoke(main, ["simulate", "slow-2", "--out", str(out), "--duration", "1.0", "--seed", "3",
                                  "--line-delay-us", "40", "--effect", "time_offset=0.002", "--no-progress"])
    assert r.exit_code == 0, r.output
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert truth["seed"] == 3 and truth["time_offset_s_true"] == 0.002
    assert truth["line_delay_s_configured"] == pytest.approx(40e-6)
    assert (out / "mav0/features/data.csv").is_file()
    for args, msg in ((["fast-7"], "unknown"), (["fast-1", "--mode", "video"], "mode"),
                      (["fast-1", "--effect", "bogus=1"], "bogus")):
        r = CliRunner().invoke(main, ["simulate", *args, "--out", str(tmp_path / "bad"), "--no-progress"])
        assert r.exit_code == 1 and msg in r.output, r.output
    # a bad number is refused by click at parse time (a usage error, exit 2) naming the option
    r = CliRunner().invoke(main, ["simulate", "fast-1", "--duration", "-1", "--out", str(tmp_path / "bad")])
    assert r.exit_code == 2 and "Invalid value for '--duration'" in r.output, r.output


def test_effect_catalogue_draws_valid_effects():
    from dataclasses import replace

    from gtsam_rsvio.simulation.config import EFFECT_RANGES, EffectsConfig, SimConfig, draw_effect

    assert set(EFFECT_RANGES) <= {f for f in EffectsConfig.__dataclass_fields__}
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        name, value = draw_effect(rng)
        _, lo, hi, signed = EFFECT_RANGES[name]
        assert lo <= abs(value) <= hi and (signed or value > 0)
        replace(SimConfig(), effects=replace(EffectsConfig(), **{name: value})).validate()
        seen.add(name)
    assert seen == set(EFFECT_RANGES)
    with pytest.raises(ConfigError):
        draw_effect(rng, ["wrong"])
