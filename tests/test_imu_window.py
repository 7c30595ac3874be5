"""The window's IMU groups when a keyframe leaves with strategy 1 (estimator/imu_window.py)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from gtsam_rsvio import factors as fx
from gtsam_rsvio.estimator.frames import WindowFrame
from gtsam_rsvio.estimator.imu_window import WindowImu
from gtsam_rsvio.keys import bias_key
from gtsam_rsvio.trajectory.spline import SplineLayout

NOISE = fx.ImuNoise(1.7e-4, 1.9e-5, 2.0e-3, 3.0e-3, 200.0)   # EuRoC-like densities, 200 Hz
LAYOUT = SplineLayout(dt_s=0.05)


class _Window:
    """The two calls WindowImu makes of a FactorWindow: groups of factors under tags."""

    def __init__(self):
        self.groups: dict = {}

    def add(self, factor, tag):
        self.groups.setdefault(tag, []).append(factor)

    def add_all(self, factors, tag):
        for f in factors:
            self.add(f, tag)

    def remove_tag(self, tag):
        return len(self.groups.pop(tag, []))


def _control_points(factor) -> set[int]:
    """Indices of the control points (rotation keys 'r') a factor reads."""
    return {gtsam.Symbol(k).index() for k in factor.keys() if chr(gtsam.Symbol(k).chr()) == "r"}


def _frame(fid, t_s):
    return WindowFrame(fid, int(t_s * 1e9), t_s, None)


@pytest.mark.parametrize("t_s1", [1.249, 1.2005])   # keyframe s+1 late (u = 0.98) and early (0.01) in its segment
def test_the_samples_reaching_the_kept_control_points_stay_raw(t_s1):
    """Segment i holds control points i..i+3, so a sample reaches the first kept control point
    c1 (the first of keyframe s+1's segment) from ``t_cut = (c1 - 3) dt`` on: those samples must
    stay raw IMU factors (they are what holds c1 once the older ones are marginalized); the ones
    before go into the preintegration factor, which then reads no control point after c1."""
    t = np.arange(0.0, 3.0, 1.0 / NOISE.rate_hz)
    imu = WindowImu(t, np.zeros((len(t), 3)), np.tile([0.0, 0.0, 9.81], (len(t), 1)), NOISE, 9.81, 0.1)
    s, s1 = _frame(0, 0.5), _frame(1, t_s1)
    c1 = int(LAYOUT.segment(t_s1)[0][0])
    win = _Window()
    win.add_all(imu._raw(LAYOUT, *imu.between(s.t_s, s1.t_s), s.t_s, s.fid), ("imu", s.fid))
    imu.preintegrate_leaving(win, LAYOUT, s, s1, gtsam.imuBias.ConstantBias(), c1)
    raw, pre = win.groups[("imu", s.fid)], win.groups[("preint", s.fid)]
    assert sum(len(f.keys()) > 0 for f in raw) == len(raw) and len(pre) == 1
    assert all(max(_control_points(f)) >= c1 for f in raw)           # every raw group reaches c1 ...
    assert min(min(_control_points(f)) for f in raw) == c1 - 3        # ... and they start where t_cut is
    assert max(_control_points(pre[0])) == c1                          # weight 0 at t_cut (u = 0)
    assert bias_key(s.fid) in pre[0].keys()
    # one raw group per segment from t_cut's (c1 - 3) to t_s1's, none skipped
    first_segments = sorted(min(_control_points(f)) for f in raw)
    assert first_segments == list(range(c1 - 3, first_segments[-1] + 1)) and first_segments[-1] >= c1 - 1


def test_an_interval_shorter_than_three_segments_stays_raw():
    """Keyframes 0.1 s apart on 0.05 s knots: every sample reaches a kept control point, so
    nothing is preintegrated."""
    t = np.arange(0.0, 3.0, 1.0 / NOISE.rate_hz)
    imu = WindowImu(t, np.zeros((len(t), 3)), np.tile([0.0, 0.0, 9.81], (len(t), 1)), NOISE, 9.81, 0.1)
    s, s1 = _frame(0, 1.0), _frame(1, 1.1)
    win = _Window()
    imu.preintegrate_leaving(win, LAYOUT, s, s1, gtsam.imuBias.ConstantBias(), int(LAYOUT.segment(1.1)[0][0]))
    assert ("preint", s.fid) not in win.groups and len(win.groups[("imu", s.fid)]) >= 2
