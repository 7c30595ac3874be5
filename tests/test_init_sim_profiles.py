"""Initialization on every simulated profile (fast-1 .. slow-2): the project's simulator in
feature mode, rolling-shutter camera 20 Hz (line delay 29.47 us, unknown to the
initialization), IMU 200 Hz with the simulator's noise and biases, 150 tracks at 0.5 px.

Each profile starts at rest for 1 s, then ramps up over 2 s. Two paths are tested per profile:
the default (static initialization during the first second) and the visual-inertial one (static
initialization disabled), which happens during the ramp at 2.0-3.4 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from test_init_euroc import _errors, _run

from gtsam_rsvio.estimator.initialization import InitConfig, initial_spline
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.profiles import PROFILES
from gtsam_rsvio.simulation.simulate import simulate

_CACHE: dict = {}


def _sim(name):
    if name not in _CACHE:
        _CACHE[name] = simulate(SimConfig(profile=name, duration_s=6.0, seed=0))
    return _CACHE[name]


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_static_start(name):
    """At rest: gyro bias to 5 sigma of the mean of 160 samples (sigma 1.7e-4 sqrt(200) /
    sqrt(160) = 1.9e-4 rad/s per axis; measured 2e-4 rad/s in norm); tilt within 0.012 rad,
    the accelerometer bias (0.04, -0.06, 0.05) m/s^2 being read as tilt: about |b_a,perp| / g =
    0.0072 rad (measured 0.0077-0.0079)."""
    r = _sim(name)
    k, res = _run(r.sequence, InitConfig())
    assert res.ok and res.method == "static", res
    assert (r.sequence.features[k].t_ns - r.sequence.features[0].t_ns) / 1e9 < 1.0
    e = _errors(r.sequence, res)
    assert e["bias_gyro_err_rad_s"] < 5 * 1.9e-4 * np.sqrt(3), e
    assert e["tilt_max_rad"] < 0.012, e


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_visual_inertial(name):
    """Static initialization disabled. Measured (seed 0; per profile in the report): tilt
    0.009-0.032 rad, scale 0.84-1.06, body velocity 0.008-0.059 m/s, APE RMSE of the 11 keyframe
    poses after a 4-DoF alignment 2.1-14.3 mm, gyro bias within 1.4e-3 rad/s. The fast
    profiles reach 6 px of rolling-shutter image motion that the global-shutter initialization
    cannot explain (III-D accepts that; the window then calibrates the line delay). Bounds:
    tilt 0.05 rad, scale within 20 %, velocity 0.15 m/s, APE 0.03 m, gyro bias 4e-3 rad/s, and
    the IMU-propagated initial spline within 0.03 m APE of the truth over the window."""
    r = _sim(name)
    seq = r.sequence
    k, res = _run(seq, InitConfig(allow_static=False))
    assert res.ok and res.method == "visual-inertial", res
    t_s = (seq.features[k].t_ns - seq.features[0].t_ns) / 1e9
    e = _errors(seq, res)
    print(name, f"t={t_s:.2f}s", {a: round(b, 4) for a, b in e.items()})
    assert e["tilt_max_rad"] < 0.05, e
    assert abs(e["scale_ratio"] - 1) < 0.2, e
    assert e["vel_body_max_m_s"] < 0.15, e
    assert e["ape_rmse_m"] < 0.03, e
    assert e["bias_gyro_err_rad_s"] < 4e-3, e
    sp = initial_spline(res, r.t0_ns, dt_s=0.05, imu=seq.imu)
    gt = seq.groundtruth
    sel = (gt.t_ns >= res.t_ns[0]) & (gt.t_ns <= res.t_ns[-1])
    ev = sp.evaluate((gt.t_ns[sel] - r.t0_ns) / 1e9)
    from gtsam_rsvio.evaluation.ape import posyaw_alignment

    T = posyaw_alignment(ev.p_W_B, gt.p_W_B[sel])
    ape = np.linalg.norm(ev.p_W_B @ T[:3, :3].T + T[:3, 3] - gt.p_W_B[sel], axis=1)
    assert np.sqrt(np.mean(ape**2)) < 0.03


def test_visual_inertial_with_outlier_tracks():
    """10 % of the tracks jump by 5-30 px (the simulator's outlier effect), medium-1: RANSAC in
    the essential matrix and PnP, the triangulation's reprojection check and the Huber kernels
    keep the initialization within the bounds of the clean case. Measured: tilt 0.037 rad,
    scale 0.99, APE 1.8 mm, gyro bias 4e-4 rad/s."""
    from gtsam_rsvio.simulation.simulate import with_overrides

    cfg = with_overrides(SimConfig(profile="medium-1", duration_s=6.0), effects=dict(outlier_tracks=0.1))
    seq = simulate(cfg).sequence
    k, res = _run(seq, InitConfig(allow_static=False))
    assert res.ok, res
    e = _errors(seq, res)
    assert e["tilt_max_rad"] < 0.05 and abs(e["scale_ratio"] - 1) < 0.2, e
    assert e["ape_rmse_m"] < 0.03 and e["bias_gyro_err_rad_s"] < 4e-3, e


def test_calibrated_line_delay_compensation_on_fast_profile():
    """fast-1 with ``use_calibrated_line_delay`` (the simulator's calibration carries the true
    29.47 us): rotating each observation to its frame's first-row pose removes most of the 6 px
    rolling-shutter motion. Measured: scale 0.844 -> 0.987, APE 14.3 -> 1.3 mm, body velocity
    0.059 -> 0.011 m/s. Bounds: scale within 5 %, APE 5 mm, velocity 0.03 m/s."""
    seq = _sim("fast-1").sequence
    assert seq.calibration.line_delay_s == pytest.approx(29.47e-6)
    k, res = _run(seq, InitConfig(allow_static=False, use_calibrated_line_delay=True))
    assert res.ok, res
    e = _errors(seq, res)
    assert abs(e["scale_ratio"] - 1) < 0.05, e
    assert e["ape_rmse_m"] < 0.005 and e["vel_body_max_m_s"] < 0.03, e
