"""``readout`` over a long clip (issue 14, item 7): windows fitted one after the other with
progress lines, their spread, and a known camera-IMU rotation as the start or held fixed.
Short simulated clips (fast-1 feature tracks with the sequence's noisy, biased gyro, as
tests/test_gyro_readout.py) keep the fits to seconds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from gtsam_rsvio.diagnose.readout_windows import fit_readout_windows, split_windows


@pytest.fixture(scope="module")
def fast1():
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    r = simulate(SimConfig(profile="fast-1", duration_s=6.0, seed=3))
    seq = r.sequence
    tf = np.array([f.t_ns for f in seq.features])
    k0 = int(np.searchsorted(tf, r.t0_ns + 4_000_000_000))        # rs_phone.sim_case's clip start
    return r, seq, tf, k0


def _args(fast1, n_frames):
    r, seq, tf, k0 = fast1
    t0 = tf[k0]
    return (seq.features[k0:k0 + n_frames], (tf[k0:k0 + n_frames] - t0) * 1e-9, (seq.imu.t_ns - t0) * 1e-9,
            seq.imu.gyro_rad_s, seq.calibration.camera)


def test_split_windows():
    t = np.arange(0, 60.0, 0.05)                                   # 60 s at 20 Hz
    w = split_windows(t, 3.0)
    assert len(w) == 20 and w[0] == (0, 60) and w[-1] == (1140, 1200)
    assert split_windows(t, 0.0) == [(0, 1200)]                    # 0: one window
    assert split_windows(t[:80], 3.0) == [(0, 80)]                 # 3.95 s <= 1.5 windows: one
    w = split_windows(t[:100], 3.0)                                # 4.95 s: 3 s + the rest
    assert w == [(0, 60), (60, 100)]


def test_windows_each_recover_the_readout_with_progress(fast1):
    """Two windows of 0.5 s (10 frames each), the true rotation as the start. Measured: 14.51 and
    13.27 ms for the true 14.15 ms (+2.6 %, -6.2 %; a cold start of the second window gives the
    same 13.27), formal errors 0.20 and 0.23 ms: on windows this short the formal error is
    optimistic about 2x, which is why the spread across windows is reported. Bounds: 10 % per
    window, 0.5 ms for the median (measured 0.26 ms off), the spread above the formal error."""
    r = fast1[0]
    truth_s = r.line_delay_true_s * 480
    lines = []
    res = fit_readout_windows(*_args(fast1, 20), 0.5, R_G_C=r.T_B_C[:3, :3], progress=lines.append)
    assert len(res.windows) == 2 and all(w.measurable for w in res.windows)
    for w in res.windows:
        assert abs(w.fit.readout_s - truth_s) < 0.1 * truth_s, w.fit.readout_s
    s = res.summary()
    assert s["measurable_windows"] == 2
    assert abs(s["readout_median_s"] - truth_s) < 0.5e-3
    assert s["readout_spread_std_s"] > s["readout_mean_formal_se_s"] > 0
    # the two windows scatter beyond their formal errors: the reported error is scaled to cover it
    assert s["spread_understated"] and s["readout_mean_se_s"] > 2 * s["readout_mean_formal_se_s"]
    # both fits plausible (gyro bias, one rotation): none set aside
    assert s["kept_windows"] == 2 and s["set_aside"] == []
    # the rotation the plausibility check compares windows by (readout_checks: 5 degrees):
    # measured 0.38 and 0.03 deg from the truth, 0.35 deg apart; bound 1 deg, a fifth of the bar
    from gtsam_rsvio.diagnose.readout_checks import MAX_ROTATION_CHANGE_DEG, rotation_angle_deg
    assert rotation_angle_deg(res.windows[0].fit.R_G_C, res.windows[1].fit.R_G_C) < MAX_ROTATION_CHANGE_DEG / 5
    text = "\n".join(lines)
    assert "window 1/2" in text and "window 2/2" in text and "readout" in text
    # the first window starts from the 5 offsets; the second from the first's solution (one solve)
    first, second = text.split("window 1/2")
    assert "offset start 5/5" in first and "offset start" not in second
    json.dumps(res.as_dict())                                      # the report is JSON-ready


def test_held_rotation_is_kept_and_the_readout_still_found(fast1):
    r = fast1[0]
    R = r.T_B_C[:3, :3]
    res = fit_readout_windows(*_args(fast1, 12), 3.0, R_G_C=R, hold_rotation=True)
    f = res.windows[0].fit
    assert len(res.windows) == 1
    np.testing.assert_array_equal(f.R_G_C, R)                      # held: exactly the given rotation
    assert abs(f.line_delay_s - r.line_delay_true_s) < 3 * f.line_delay_se_s + 0.05e-6


def test_cli_reports_unmeasurable_windows_and_needs_a_rotation_to_hold(tmp_path):
    from test_gyro_readout import _gyro_frames_folder

    from gtsam_rsvio.cli import main

    root = _gyro_frames_folder(tmp_path / "c", n_frames=6, n_gyro=150)   # uniform frames: nothing to track
    args = ["readout", str(root), "--format", "gyro-frames", "--intrinsics", "500", "500", "4", "3"]
    res = CliRunner().invoke(main, args + ["--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "tracking: 4/4 frames" in res.output and "window 1/1" in res.output
    assert "readout not measured" in res.output
    d = json.loads((tmp_path / "o" / "readout.json").read_text())
    assert d["summary"]["measurable_windows"] == 0 and "no feature is tracked" in d["windows"][0]["error"]
    res = CliRunner().invoke(main, args + ["--out", str(tmp_path / "o2"), "--hold-rotation"])
    assert res.exit_code == 2 and "--hold-rotation needs --camchain" in res.output
