"""Camera-IMU time offset from zero (``estimator/initialization/time_offset.py``).

Two kinds of data: a small synthetic world built here (global shutter, known rotation rate,
landmarks around a slowly translating camera: the exact answer is known and nothing else is
modelled), and the project's simulator (rolling shutter, its tracker model) on seeds that the
method was not tuned on (tuning used seed 0; ``benchmarks/time_offset.py`` reports seeds 1 and 2).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gtsam_rsvio.datasets.sequence import FrameObservations, ImuSamples
from gtsam_rsvio.errors import InputError
from gtsam_rsvio.estimator.initialization.time_offset import TimeOffsetConfig, calibrate_time_offset

T0_NS = 1_600_000_000_000_000_000
F_PX, W, H = 450.0, 640, 480
R_B_C = Rotation.from_euler("xyz", [-90, 0, -90], degrees=True).as_matrix()   # camera z = body x


def _omega_B(t, amplitude):
    """A body rate whose variation determines an offset (three incommensurate sines), rad/s."""
    a = np.asarray(amplitude)
    return np.stack([a[0] * np.sin(2 * np.pi * 0.7 * t), a[1] * np.sin(2 * np.pi * 1.1 * t + 1.0),
                     a[2] * np.sin(2 * np.pi * 0.5 * t + 2.0) + a[3]], axis=-1)


def synthetic(offset_s, seconds=3.0, amplitude=(0.8, 0.6, 0.4, 0.0), rate_hz=20.0, seed=3,
              pixel_noise_px=0.5, gyro_bias=(0.01, -0.005, 0.008)):
    """Frames (camera clock) and a 200 Hz gyro (IMU clock, ``t_imu = t_cam + offset_s``) of a
    camera moving at 0.3 m/s among landmarks 2-8 m away, global shutter, no distortion."""
    rng = np.random.default_rng(seed)
    dt = 5e-4                                                      # midpoint rule on smooth sines
    t_fine = np.arange(-0.5, seconds + 0.5, dt)                     # IMU-clock seconds since T0
    w = _omega_B(t_fine, amplitude)
    steps = Rotation.from_rotvec(0.5 * (w[:-1] + w[1:]) * dt).as_matrix()
    R = np.empty((len(t_fine), 3, 3))
    R[0] = np.eye(3)
    for k in range(len(steps)):
        R[k + 1] = R[k] @ steps[k]
    v_W = np.array([0.2, 0.2, 0.1])
    dirs = rng.normal(size=(4000, 3))
    p_W = dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * rng.uniform(2.0, 8.0, (4000, 1))
    frames = []
    for k in range(int(seconds * rate_hz)):
        t_cam = k / rate_hz
        i = int(round((t_cam + offset_s + 0.5) / dt))               # the pose at the IMU-clock time
        R_W_C = R[i] @ R_B_C
        p_C = (p_W - v_W * (t_cam + offset_s)) @ R_W_C              # R_W_C^T (p - c), row-wise
        ok = p_C[:, 2] > 0.5
        xy = p_C[ok, :2] / p_C[ok, 2:3]
        uv = xy * F_PX + [W / 2, H / 2] + rng.normal(0, pixel_noise_px, (ok.sum(), 2))
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        ids = np.flatnonzero(ok)[inside]
        uv = uv[inside]
        frames.append(FrameObservations(T0_NS + int(round(t_cam * 1e9)), ids.astype(np.int64), uv,
                                        (uv - [W / 2, H / 2]) / F_PX))
    t_imu = np.arange(-0.4, seconds + 0.4, 0.005)
    gyro = _omega_B(t_imu, amplitude) + np.asarray(gyro_bias) + rng.normal(0, 2e-3, (len(t_imu), 3))
    imu = ImuSamples(T0_NS + np.rint(t_imu * 1e9).astype(np.int64), gyro, np.zeros_like(gyro))
    return frames, imu


@pytest.mark.parametrize("offset_s", [-0.08, 0.013, 0.1])
def test_synthetic_offset_recovered(offset_s):
    frames, imu = synthetic(offset_s)
    est = calibrate_time_offset(frames, imu, R_B_C, line_delay_s=0.0, image_height=H)
    assert est.ok, est.reason
    # exact data up to 0.5 px noise and a 2e-3 rad/s gyro noise: the formal standard error is
    # ~0.05 ms here; 0.3 ms is the estimator's own bar (issue 13) and 5 formal sigmas
    assert abs(est.offset_s - offset_s) < 0.3e-3, (est.offset_s, est.std_s)
    assert abs(est.offset_s - offset_s) < 5 * est.std_s + 0.05e-3
    # the bias is a nuisance: on the short pairs the 0.3 m/s translation, not separable from a
    # rotation at 0.5 px noise, leaks into the rotation about the camera's x and y axes (measured:
    # 0.02-0.03 rad/s on the consecutive pairs, the Kabsch fit's level) and the bias absorbs its mean
    assert np.allclose(est.gyro_bias_rad_s, (0.01, -0.005, 0.008), atol=0.01)
    assert est.peak_correlation > 0.99 and est.cost_ratio > 2.0


def test_constant_rate_is_not_ok():
    """A constant rotation rate (or none) gives the same rotation for every shift: no offset."""
    for amplitude in [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.5)]:
        frames, imu = synthetic(0.02, amplitude=amplitude)
        est = calibrate_time_offset(frames, imu, R_B_C, line_delay_s=0.0)
        assert not est.ok
        assert est.reason.startswith("too little rotation"), est.reason
        assert est.rate_variation_rad_s < 0.05


def test_bad_input():
    frames, imu = synthetic(0.0, seconds=1.0)
    with pytest.raises(InputError, match="at least 2"):
        calibrate_time_offset(frames[:1], imu, R_B_C)
    with pytest.raises(InputError, match="3x3 rotation"):
        calibrate_time_offset(frames, imu, 2 * R_B_C)
    with pytest.raises(InputError, match="not increasing"):
        calibrate_time_offset(frames[::-1], imu, R_B_C)
    est = calibrate_time_offset(frames[:6], imu, R_B_C)             # 5 pairs < min_pairs = 10
    assert not est.ok and "too few usable frame pairs" in est.reason and np.isnan(est.offset_s)
    # frames whose shifted intervals leave the gyro are dropped, not extrapolated
    short = ImuSamples(imu.t_ns[:200], imu.gyro_rad_s[:200], imu.acc_m_s2[:200])    # ends at 0.6 s
    assert "too few usable frame pairs" in calibrate_time_offset(frames, short, R_B_C).reason
    none = ImuSamples(imu.t_ns[:20], imu.gyro_rad_s[:20], imu.acc_m_s2[:20])       # ends before the frames
    assert "no gyro" in calibrate_time_offset(frames, none, R_B_C).reason


@pytest.fixture(scope="module")
def sim_medium():
    from gtsam_rsvio.simulation import SimConfig, parse_effects, simulate

    res = simulate(SimConfig(profile="medium-1", duration_s=4.0, seed=11,
                             effects=parse_effects(["time_offset=-0.02"])))
    return res


def test_simulator_offset_recovered(sim_medium):
    """Rolling shutter 29.47 us x 480 rows, hidden -20 ms, seed 11 (not a tuning seed)."""
    seq = sim_medium.sequence
    c = seq.calibration
    l_true = sim_medium.line_delay_true_s
    obs = list(seq.iter_features())
    est = calibrate_time_offset(obs, seq.imu, c.T_B_C[:3, :3], line_delay_s=l_true, image_height=c.camera.height)
    assert est.ok, est.reason
    # benchmarks/time_offset.py, medium-1 seeds 1-2, line delay known: |error| below 0.6 ms;
    # 1 ms is the window's convergence requirement in the brief
    assert abs(est.offset_s + 0.02) < 1e-3, est
    # the line delay unknown: estimated as a nuisance from the two-view fit of the unrolled
    # bearings (benchmarks/time_offset.py: within 1-10 us, the offset of the mean row within
    # 0.3 ms on fast-1 / medium-1); the first-row offset moves with the line delay's error
    # (vbar = 240 rows: 1 us is 0.24 ms), hence the 1.5 ms
    est_u = calibrate_time_offset(obs, seq.imu, c.T_B_C[:3, :3], line_delay_s=None)
    assert est_u.ok and est_u.line_delay_estimated
    assert abs(est_u.line_delay_s - l_true) < 5e-6, est_u.line_delay_s
    assert abs(est_u.offset_s + 0.02) < 1.5e-3
    assert abs(est_u.offset_for_line_delay(l_true) + 0.02) < 1e-3
    # rows ignored (estimate_line_delay=False): the offset of the mean row, about half the 14 ms
    # readout later; converted with the true line delay it lands within 2.5 ms (the skew is not
    # removed: measured 1.9 ms off on this seed; the window's basin, not a precision claim)
    est_m = calibrate_time_offset(obs, seq.imu, c.T_B_C[:3, :3], line_delay_s=None,
                                  config=TimeOffsetConfig(estimate_line_delay=False))
    assert est_m.line_delay_s == 0.0 and not est_m.line_delay_estimated
    assert 3e-3 < est_m.offset_s + 0.02 < 10e-3
    assert abs(est_m.offset_for_line_delay(l_true) + 0.02) < 2.5e-3


def test_config_validation():
    from gtsam_rsvio.errors import ConfigError

    with pytest.raises(ConfigError):
        TimeOffsetConfig(grid_step_s=0.2)


def test_the_search_says_which_prior_the_window_gets():
    """TimeOffsetSearch.window_overrides (the one place that decides): a failed search gives no
    prior; a search that assumed a global shutter or estimated the line delay fixed the mean
    row's time (mean_row_time_prior at the window's starting line delay); with a known line
    delay the first row's prior is tightened to 3 standard errors, floor 1.5 ms, never loosened."""
    import dataclasses

    from gtsam_rsvio.estimator.initialization.time_offset import _not_ok
    from gtsam_rsvio.estimator.preflight import TimeOffsetSearch

    s = TimeOffsetSearch.__new__(TimeOffsetSearch)
    s.window_line_delay_s = 0.0
    s.result = None
    assert s.window_overrides(5e-3) == {}
    base = _not_ok("x", 50)
    s.result = dataclasses.replace(base, reason="no peak")
    assert s.window_overrides(5e-3) == {}
    ok = dataclasses.replace(base, ok=True, reason="", offset_s=6.9e-3, std_s=0.3e-3, mean_row_px=345.0)
    s.window_line_delay_s = 10e-6
    s.result = dataclasses.replace(ok, line_delay_s=0.0)    # assumed 0: the search's own line delay
    assert s.window_overrides(5e-3) == {"mean_row_time_prior": (345.0, 0.0, 1.5e-3)}       # floor
    s.result = dataclasses.replace(ok, line_delay_s=22e-6, line_delay_estimated=True, std_s=1e-3)
    assert s.window_overrides(5e-3) == {"mean_row_time_prior": (345.0, 10e-6, pytest.approx(3e-3))}
    s.result = dataclasses.replace(ok, line_delay_s=29e-6)
    assert s.window_overrides(5e-3) == {"time_offset_prior_sigma_s": 1.5e-3}
    assert s.window_overrides(1e-3) == {"time_offset_prior_sigma_s": 1e-3}                   # never looser
