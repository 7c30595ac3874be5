"""The Ctrl-VIO window end to end on simulated sequences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gtsam_rsvio.datasets.sequence import GroundTruth
from gtsam_rsvio.errors import ConfigError, EstimationError
from gtsam_rsvio.estimator.ctrl_vio import CtrlVio, EstimatorConfig, ImuExhausted
from gtsam_rsvio.rotations import rot_to_quat_wxyz
from gtsam_rsvio.estimator.runner import estimator_config_from_dict, run_sequence
from gtsam_rsvio.evaluation.ape import compute_ape, evaluate_run, read_tum_ns
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.simulate import simulate
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.so3 import log_np
from sim_truth import truth_init


def _clean(profile, duration_s):
    cfg = SimConfig(profile=profile, duration_s=duration_s, seed=0)
    return replace(cfg, imu=replace(cfg.imu, noise=False), features=replace(cfg.features, pixel_noise_px=0.0))


@pytest.mark.parametrize("method", ["ctrl-vio", "ctrl-vio-margimu"])
def test_window_stays_on_the_truth_with_noise_free_data(method):
    """From the truth, on noise-free data, both marginalization strategies must stay on it."""
    sim = simulate(_clean("medium-1", 4.0))
    seq = sim.sequence
    res, frames = truth_init(sim, list(range(20, 53, 3)))
    est = CtrlVio(EstimatorConfig(method=method), seq.calibration, seq.imu, seq.imu_noise, int(seq.imu.t_ns[0]))
    est.start_from(res, frames)
    err_p, err_R = [], []
    n_marg = 0
    for obs in seq.features[53:]:
        try:
            r = est.process(obs)
        except ImuExhausted:  # the last frames' rows reach past the IMU stream
            break
        assert r.event is None
        n_marg += len(r.marginalized_keyframes)
        e = sim.spline.evaluate(to_rel_s(r.t_ns, int(seq.imu.t_ns[0])))
        err_p.append(np.linalg.norm(r.p_W_B - e.p_W_B[0]))
        err_R.append(np.linalg.norm(log_np(e.R_W_B[0].T @ r.R_W_B)))
    assert n_marg > 10  # marginalization really happened
    # no noise: what is left is the 0.05 s spline's fit to the 0.01 s truth (measured 0.15 mm
    # for strategy 2, a few mm for strategy 1, whose preintegration discretizes the IMU):
    # 1 cm / 0.2 deg, without any alignment (the gauge must not drift either)
    assert max(err_p) < 0.01, max(err_p)
    assert np.degrees(max(err_R)) < 0.2
    assert abs(est.line_delay_s() - sim.line_delay_true_s) < 0.2e-6


def _feed(est, seq):
    """Every frame of ``seq`` through ``est`` up to the end of the IMU data: the marginalized
    keyframes and the line delay of each processed frame."""
    kf, lds = [], []
    for obs in seq.features:
        try:
            r = est.process(obs)
        except ImuExhausted:
            break
        kf += r.marginalized_keyframes
        if r.R_W_B is not None:
            lds.append(r.line_delay_s)
    return kf, lds


def test_ten_seconds_from_zero_line_delay():
    """Real initialization, noisy sensors, line delay started at 0 (issue 8's test, looser)."""
    sim = simulate(SimConfig(profile="medium-1", duration_s=10.0, seed=1))
    seq = sim.sequence
    est = CtrlVio(EstimatorConfig(), seq.calibration, seq.imu, seq.imu_noise, int(seq.imu.t_ns[0]))
    kf, lds = _feed(est, seq)
    assert est.initialized and len(kf) > 50
    t = np.array([k[0] for k in kf])
    q = np.array([rot_to_quat_wxyz(k[1])[0] for k in kf])
    ape = compute_ape(GroundTruth(t, np.array([k[2] for k in kf]), q), seq.groundtruth, "se3")
    # measured 0.7-1.5 cm on 10-15 s of medium-1; the 60 s bar is 3 cm
    assert ape["rmse_m"] < 0.03
    # measured within 0.3 us of truth after 10 s; the 60 s bar is 0.5 us on the last 5 s
    assert abs(np.mean(lds[-20:]) - sim.line_delay_true_s) < 1.0e-6


@pytest.fixture(scope="module")
def medium_5s():
    return simulate(SimConfig(profile="medium-1", duration_s=5.0, seed=2))


# measured on this sequence (keyframe APE, se3): ctrl-vio 4 mm, margIMU 5 mm, gs 19 mm,
# rs-constvel 49 mm; the bounds are loose multiples: the test is that each method runs end to
# end through the same front and back end and produces a sane trajectory
@pytest.mark.parametrize("method,bound_m", [("ctrl-vio-margimu", 0.02), ("gs", 0.1), ("rs-constvel", 0.15)])
def test_comparison_methods_run(method, bound_m, medium_5s, tmp_path):
    from gtsam_rsvio.estimator.outputs import write_tum

    s = run_sequence(medium_5s.sequence, EstimatorConfig(method=method), tmp_path)
    assert s["error"] is None and s["keyframes"] > 5
    assert len(read_tum_ns(tmp_path / "frames.tum").t_ns) > 20
    # no knot spacing given: measured from the IMU (medium holds at the coarsest, test_knot_spacing)
    assert s["knot_dt_s"] == s["knot_spacing"]["dt_s"] == 0.05
    assert any("knot spacing 0.05 s chosen from the IMU" in e for e in s["events"])
    g = medium_5s.sequence.groundtruth
    write_tum(tmp_path / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
    assert evaluate_run(tmp_path, tmp_path / "gt.tum", "se3")["rmse_m"] < bound_m
    if method == "gs":
        assert s["line_delay_final_s"] == 0.0


def test_config_section_and_errors():
    cfg = estimator_config_from_dict({"knot_spacing_s": 0.03, "window_frames": 9, "keyframe_parallax_px": 12.0,
                                      "visual_weight_norm": 800.0, "line_delay_bounds_s": [0.0, 35e-6]},
                                     focal_px=739.0)
    assert cfg.knot_dt_s == 0.03 and cfg.window_size == 9 and cfg.keyframe.min_parallax_px == 12.0
    assert cfg.visual_sigma_px == pytest.approx(739.0 / 800.0)
    assert cfg.line_delay_bounds_s == (0.0, 35e-6)
    with pytest.raises(ConfigError, match="not an estimator setting"):
        estimator_config_from_dict({"knots": 1})
    assert estimator_config_from_dict({"knot_spacing_s": "auto"}).knot_dt_s is None
    for bad in ("fast", -0.01, 0.0):
        with pytest.raises(ConfigError, match="knot_spacing_s must be seconds > 0 or auto"):
            estimator_config_from_dict({"knot_spacing_s": bad})
    with pytest.raises(ConfigError, match="knot_dt_s must be > 0"):
        EstimatorConfig(knot_dt_s=float("nan"))
    with pytest.raises(ConfigError, match="method"):
        EstimatorConfig(method="orb-slam")


def test_frames_must_increase():
    sim = simulate(SimConfig(profile="slow-1", duration_s=3.0, seed=0))  # 40 frames end before the IMU
    seq = sim.sequence
    est = CtrlVio(EstimatorConfig(), seq.calibration, seq.imu, seq.imu_noise, int(seq.imu.t_ns[0]))
    for obs in seq.features[:40]:
        est.process(obs)
    if est.initialized:
        with pytest.raises(EstimationError, match="not after"):
            est.process(seq.features[10])


def test_online_time_offset_is_recovered():
    """A camera-IMU offset the calibration does not know (t_imu = t_cam + 4 ms): estimated
    online it is recovered and the trajectory stays accurate. Measured on 10 s of medium-1:
    -4.004 ms for a -4 ms truth, +3.96 ms for +4 ms (medium-2), APE 0.5-0.7 cm; the bounds
    below leave a 10x margin on the offset error."""
    from gtsam_rsvio.simulation.config import EffectsConfig

    sim = simulate(SimConfig(profile="medium-1", duration_s=10.0, seed=1, effects=EffectsConfig(time_offset=0.004)))
    seq = sim.sequence
    assert seq.calibration.time_offset_s == 0.0  # the estimator is not told
    est = CtrlVio(EstimatorConfig(estimate_time_offset=True), seq.calibration, seq.imu, seq.imu_noise,
                  int(seq.imu.t_ns[0]))
    kf, _ = _feed(est, seq)
    assert abs(est.time_offset_s() - 0.004) < 0.4e-3, est.time_offset_s()
    t = np.array([k[0] for k in kf])
    q = np.array([rot_to_quat_wxyz(k[1])[0] for k in kf])
    ape = compute_ape(GroundTruth(t, np.array([k[2] for k in kf]), q), seq.groundtruth, "se3")
    assert ape["rmse_m"] < 0.03
    assert abs(est.line_delay_s() - sim.line_delay_true_s) < 1e-6


def test_a_configured_offset_reaches_the_initializer_and_the_window_alike():
    """``time_offset_init_s`` (the CLI's ``--time-offset-init-ms``) moves the frames onto the
    IMU clock for the window; the initializer must build its spline on the same clock. It did
    not (it read the calibration's offset alone): with a -25 ms offset the initial spline began
    after the first frame's earliest rows and the run stopped with a SplineRangeError. Data:
    medium-1 with image stamps 25 ms late on the IMU clock, the offset given and refined online. Bounds: 3 cm APE as the other 10 s tests here
    (measured 0.4-0.7 cm)."""
    from gtsam_rsvio.simulation.config import EffectsConfig

    sim = simulate(SimConfig(profile="medium-1", duration_s=8.0, seed=2, effects=EffectsConfig(time_offset=-0.025)))
    seq = sim.sequence
    est = CtrlVio(EstimatorConfig(time_offset_init_s=-0.025), seq.calibration, seq.imu,
                  seq.imu_noise, int(seq.imu.t_ns[0]))
    assert est.offset_s == pytest.approx(-0.025)
    kf, _ = _feed(est, seq)
    assert est.initialized and est.segment == 0
    t = np.array([k[0] for k in kf])
    q = np.array([rot_to_quat_wxyz(k[1])[0] for k in kf])
    ape = compute_ape(GroundTruth(t, np.array([k[2] for k in kf]), q), seq.groundtruth, "se3")
    assert ape["rmse_m"] < 0.03


def test_the_offsets_random_walk_is_in_key_units():
    """The process noise handed to the window is the walk's variance in the key's unit (ms^2:
    (0.3 ms/sqrt(s))^2 x 2 s = 0.18); none when the offset is a constant or not estimated."""
    from gtsam_rsvio.estimator.ctrl_vio import offset_process_noise
    from gtsam_rsvio.keys import time_offset_key

    q = offset_process_noise(EstimatorConfig(time_offset_random_walk_s_per_sqrt_s=3e-4), 2.0)
    assert q == {time_offset_key(): pytest.approx(0.18, rel=1e-12)}
    assert offset_process_noise(EstimatorConfig(estimate_time_offset=False), 2.0) is None
    assert offset_process_noise(EstimatorConfig(time_offset_random_walk_s_per_sqrt_s=0.0), 2.0) is None


def test_adaptive_knots_run_end_to_end_on_a_non_uniform_spline(tmp_path):
    """``knot_policy="adaptive"`` on fast-1 (a still start, then fast motion): the knots are
    non-uniform (the still start at 0.05 s, the motion finer: the IMU test of test_knot_spacing),
    the run completes in one segment, and the trajectory holds the bound of the uniform runs above (3 cm; measured
    0.4-0.9 cm on 8-30 s of fast-1)."""
    from gtsam_rsvio.estimator.outputs import write_tum

    sim = simulate(SimConfig(profile="fast-1", duration_s=8.0, seed=5))
    seq = sim.sequence
    s = run_sequence(seq, replace(EstimatorConfig(), knot_policy="adaptive"), tmp_path)
    assert s["status"] == "completed" and s["segments"] == 1
    kn = s["knots"]
    assert kn["policy"] == "adaptive" and kn["knots_placed"] > 100
    assert kn["spacing_min_s"] < 0.05 and kn["spacing_max_s"] == 0.05
    assert s["control_points"] > kn["knots_placed"]
    g = seq.groundtruth
    write_tum(tmp_path / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
    assert evaluate_run(tmp_path, tmp_path / "gt.tum", "se3")["rmse_m"] < 0.03
