"""The health monitor's visual check inside a run: a camera that slips against the IMU (the
image drifts while the gyro sees no such rotation) ends the segment with the misfit named,
while the same sequence without the slip runs through without it (health.py)."""

from __future__ import annotations

import dataclasses

from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.simulation import SimConfig, simulate
from gtsam_rsvio.timeutil import to_rel_s

SLIP_START_S = 4.0
SLIP_RAD_PER_FRAME = 0.004     # 1.8 px a frame at the 460 px focal length, 0.08 rad/s at 20 Hz


def _slipped(seq):
    t0 = int(seq.imu.t_ns[0])
    frames = []
    for f in seq.features:
        k = round((to_rel_s(int(f.t_ns), t0) - SLIP_START_S) * 20.0)
        if k > 0:
            xy = f.xy_norm.copy()
            xy[:, 0] += k * SLIP_RAD_PER_FRAME
            uv = f.uv_raw.copy()
            uv[:, 0] += k * SLIP_RAD_PER_FRAME * seq.calibration.camera.fx
            f = dataclasses.replace(f, xy_norm=xy, uv_raw=uv)
        frames.append(f)
    return dataclasses.replace(seq, features=frames)


def _misfit_events(summary):
    return [e for e in summary["events"] if "the images misfit the window" in e]


def test_a_slipping_camera_ends_the_segment_with_the_misfit_named(tmp_path):
    seq = simulate(SimConfig(profile="medium-1", duration_s=7.0, seed=3)).sequence
    cfg = EstimatorConfig(knot_dt_s=0.05)
    clean = run_sequence(seq, cfg, tmp_path / "clean")
    assert clean["status"] == "completed" and not _misfit_events(clean)
    slipped = run_sequence(_slipped(seq), cfg, tmp_path / "slipped")
    ev = _misfit_events(slipped)
    assert ev, slipped["events"]
    # 10 frames in a row (0.5 s at 20 Hz) after the slip has grown past 3 px: within 1 s of it
    t_ns = int(ev[0].split(":")[0])
    assert SLIP_START_S < to_rel_s(t_ns, int(seq.imu.t_ns[0])) < SLIP_START_S + 1.0, ev[0]
    assert slipped["segments"] >= 2
