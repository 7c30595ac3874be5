"""Issue 13 on short cases: the offset found from zero, IMU faults and noise checked, real EuRoC."""

from __future__ import annotations

import dataclasses

import gtsam
import pytest

from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
from gtsam_rsvio.estimator.outputs import write_tum
from gtsam_rsvio.estimator.preflight import check_imu
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.evaluation.ape import evaluate_run
from gtsam_rsvio.simulation.config import SimConfig, parse_effects
from gtsam_rsvio.simulation.simulate import simulate

GT_EQVIO = "gtsam_rsvio/data/euroc_v1_01/groundtruth_eqvio_window.csv"


def _ape(sim, run_dir):
    g = sim.sequence.groundtruth
    write_tum(run_dir / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
    return evaluate_run(run_dir, run_dir / "gt.tum", "se3")["rmse_m"]


@pytest.fixture(scope="module")
def offset_20ms():
    cfg = SimConfig(profile="medium-1", duration_s=8.0, seed=41)
    return simulate(dataclasses.replace(cfg, effects=parse_effects(["time_offset=0.02"], cfg.effects)).validate())


def test_a_20ms_offset_is_found_from_zero_and_refined(offset_20ms, tmp_path):
    s = run_sequence(offset_20ms.sequence, EstimatorConfig(), tmp_path)
    assert s["status"] == "completed" and s["time_offset_search"]["ok"]
    # the bar of issue 13 is 0.3 ms; measured on 20 s of medium-1: 0.02-0.04 ms
    assert abs(s["time_offset_final_s"] - 0.02) < 3e-4
    assert abs(s["line_delay_final_s"] - offset_20ms.line_delay_true_s) < 1e-6
    u = s["calibration_uncertainty"]
    assert 0 < u["time_offset_std_s"] < 1e-3 and 0 < u["line_delay_std_s"] < 1e-6
    assert _ape(offset_20ms, tmp_path) < 0.02   # 8 s clean medium-1 runs: 3-6 mm


def test_the_offset_held_fixed_when_asked(offset_20ms, tmp_path):
    cfg = EstimatorConfig(calibrate_time_offset=False, estimate_time_offset=False, time_offset_init_s=0.02)
    s = run_sequence(offset_20ms.sequence, cfg, tmp_path, max_frames=60)
    assert "time_offset_search" not in s and s["time_offset_online_s"] is None
    assert s["time_offset_final_s"] == pytest.approx(0.02, abs=1e-12)


@pytest.fixture(scope="module")
def medium_6s():
    return simulate(SimConfig(profile="medium-1", duration_s=6.0, seed=43))


def test_an_imu_spike_is_rejected_and_a_misstated_noise_replaced(medium_6s):
    seq = medium_6s.sequence
    gyro = seq.imu.gyro_rad_s.copy()
    gyro[400, 0] = 1000.0
    imu = ImuSamples(seq.imu.t_ns, gyro, seq.imu.acc_m_s2)
    true = seq.imu_noise
    wrong = dataclasses.replace(true, gyroscope_noise_density=true.gyroscope_noise_density / 4,
                                accelerometer_noise_density=true.accelerometer_noise_density * 250)
    clean, use, report, events = check_imu(imu, wrong, "measured")
    assert len(clean) == len(imu) - 1 and report["rejected_total"] == 1
    assert report["given_disagrees"] and any("disagrees" in e for e in events)
    # the simulator's static start measures the noise within 3-4 % (imu_quality tests)
    assert use.gyroscope_noise_density == pytest.approx(true.gyroscope_noise_density, rel=0.1)
    assert use.accelerometer_noise_density == pytest.approx(true.accelerometer_noise_density, rel=0.1)
    _, kept, _, _ = check_imu(imu, wrong, "given")
    assert kept.accelerometer_noise_density == wrong.accelerometer_noise_density


def test_real_euroc_with_the_defaults(tmp_path):
    """gtsam's eqvio_processed_30s.csv (real EuRoC V1_01 IMU and KLT tracks), run as a user would:
    the dataset's calibration, offset searched from 0, the datasheet noise given. Before the
    re-anchored tracks kept their depth at rest this diverged (0.81 m after 30 s, 83 m with
    the measured noise); measured now 3.0 cm over 30 s. 15 s here to keep the suite short."""
    from pathlib import Path

    from gtsam_rsvio.datasets.detect import load_sequence

    seq = load_sequence(gtsam.findExampleDataFile("eqvio_processed_30s.csv"), "auto", None)
    s = run_sequence(seq, EstimatorConfig(), tmp_path, max_frames=300)
    assert s["status"] == "completed" and s["segments"] == 1
    gt = Path(__file__).resolve().parents[1] / GT_EQVIO
    assert evaluate_run(tmp_path, gt, "se3")["rmse_m"] < 0.05       # the bar over 30 s
    assert abs(s["line_delay_final_s"]) < 2e-6                       # global shutter
    # the search and the window agree on this data: -0.9 ms and +0.25 ms (not the 3.69 ms of
    # the model study's fit against the ground truth's clock)
    assert abs(s["time_offset_final_s"]) < 2e-3


@pytest.mark.parametrize("zero_velocity", [0.01, None])
def test_real_euroc_at_rest_with_fine_knots(tmp_path, zero_velocity):
    """EuRoC V1_01 stands on the ground for its first ~5 s, rotors on (its ground truth moves
    1-3 mm in the frames below). With knots of 0.03 s and no zero-velocity prior the window
    drifted at rest (0.45 m/s after 3 s; APE 76-89 m over 30 s); with it, 3.72 cm over 30 s
    (factors/zero_velocity.py). Here the first 100 frames (4.9 s, all at rest): measured drift
    1.9 cm with the prior, 2.06 m without."""
    import numpy as np

    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.evaluation.ape import read_tum_ns

    seq = load_sequence(gtsam.findExampleDataFile("eqvio_processed_30s.csv"), "auto", None)
    run_sequence(seq, EstimatorConfig(knot_dt_s=0.03, zero_velocity_sigma_m_s=zero_velocity), tmp_path,
                 max_frames=100)
    f = read_tum_ns(tmp_path / "frames.tum")
    drift_m = np.linalg.norm(f.p_W_B - f.p_W_B[0], axis=1).max()
    if zero_velocity is None:
        assert drift_m > 0.5        # the fault the prior fixes
    else:
        assert drift_m < 0.05       # 2.6x the measured 1.9 cm; the fault is 40x above it


def test_knots_finer_than_the_rows_reach_back(tmp_path):
    """The first frame's rows can reach 24 ms back (the online offset's range and margin): the
    spline started one knot before the first frame, and with 0.02 s knots every run stopped at
    its window's start (SplineRangeError; found on real EuRoC). It now starts as many knots
    earlier as the reach needs."""
    sim = simulate(SimConfig(profile="medium-1", duration_s=4.0, seed=43))
    s = run_sequence(sim.sequence, EstimatorConfig(knot_dt_s=0.02), tmp_path)
    assert s["status"] == "completed" and s["keyframes"] > 0 and s["segments"] == 1


def test_time_offset_and_noise_settings_from_the_cli_and_a_config_file(tmp_path):
    import json

    from click.testing import CliRunner

    from gtsam_rsvio.cli import main
    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict

    r = CliRunner().invoke(main, ["simulate", "medium-1", "--out", str(tmp_path / "sim"), "--duration", "3",
                                  "--no-progress"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["run", str(tmp_path / "sim"), "--out", str(tmp_path / "run"), "--no-progress",
                                  "--time-offset", "fixed", "--time-offset-init-ms", "5", "--imu-noise", "given",
                                  "--max-frames", "40"])
    assert r.exit_code == 0, r.output
    est = json.loads((tmp_path / "run" / "config.json").read_text())["estimator"]
    assert not est["estimate_time_offset"] and not est["calibrate_time_offset"]
    assert est["time_offset_init_s"] == 0.005 and est["imu_noise_policy"] == "given"
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["time_offset_final_s"] == pytest.approx(0.005, abs=1e-12)
    # the same from a config file: flags need no unit suffix
    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset:\n  format: euroc\nestimator:\n  estimate_time_offset: false\n  calibrate_time_offset: false\n"
                   "  time_offset_init_s: 0.002\n  imu_noise_policy: given\n")
    e = estimator_config_from_dict(load_config(str(cfg)).estimator)
    assert (e.estimate_time_offset, e.calibrate_time_offset, e.time_offset_init_s, e.imu_noise_policy) == \
        (False, False, 0.002, "given")


def test_independent_sequence_read_as_global_shutter_calibrates_offset_and_line_delay(tmp_path):
    """A sequence not from the project's simulator (benchmarks/independent_sequence.py: 720 rows,
    20 us line delay, stamps 6 ms late), in EuRoC layout without a line delay, so it is read as
    global shutter: the offset search's result is kept as a prior on the mean row's time, and the
    window finds both. Measured (8 s, seed 101): offset within 0.025 ms, line delay within 0.1 us;
    the bounds (0.3 ms, 0.5 us) are issue 13's offset bar and the 60 s table's line-delay bar. This
    short case passed with the first-row prior too (the offset could still move 6.9 ms); it checks
    the path end to end on data the simulator did not make, not that prior's failure."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from independent_sequence import Setup, generate

    from gtsam_rsvio.datasets.detect import load_sequence

    su = Setup(seconds=8.0, seed=101, speed=1.0, offset_s=-6e-3)
    seq = load_sequence(str(generate(tmp_path / "seq", su)), "auto", None)
    assert seq.calibration.line_delay_s == 0.0            # read as global shutter
    s = run_sequence(seq, EstimatorConfig(), tmp_path / "run")
    assert s["time_offset_search"]["ok"] and s["time_offset_search"]["line_delay_assumed_s"] == 0.0
    assert abs(s["time_offset_final_s"] - su.offset_s) < 0.3e-3
    assert abs(s["line_delay_final_s"] - su.line_delay_s) < 0.5e-6
