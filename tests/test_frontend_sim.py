"""Acceptance on the simulator's rolling-shutter images (slow: ~1 min; ``pytest -m slow``).

fast-1, 20 s, image mode, scored against the truth projection at each point's row time
(benchmarks/frontend_sim.py has the method and prints the figures). Settings: KLT window 11 px,
4 pyramid levels, KLT started from the measured-gyro rotation, anchor re-tracking every 10
frames with a 7 px window.

The issue's bar "median track length >= 10 frames" is out of reach on fast-1 for any tracker
in this simulator: its own ideal feature tracker (no tracking error) gets a median of 4 frames,
because features cross the image in a few frames (15-75 px/frame). The test checks that, and
holds the front end to at least half of the ideal tracker's median instead.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("gtsam_rsvio.simulation.render", reason="simulator image mode not available")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import frontend_sim  # noqa: E402

from gtsam_rsvio.frontend import FrontendConfig  # noqa: E402


@pytest.mark.slow
def test_fast1_images_against_truth():
    cfg = FrontendConfig(klt_window_px=11, klt_pyramid_levels=4, anchor_refresh_frames=10, anchor_window_px=7)
    res = frontend_sim.evaluate("fast-1", 20.0, 0, cfg, gyro_prediction=True)
    assert res["frames"] == 400
    assert res["mean_per_frame"] >= 100                   # measured 150
    assert res["frac_over_2px"] <= 0.01, res["frac_over_2px"]   # measured 0.18 %
    ideal = frontend_sim.ideal_tracker_median_length("fast-1", 20.0, 0)
    assert ideal < 10                                     # the bar of 10 is physically out of reach here
    assert res["median_track_length"] >= 0.5 * ideal, (res["median_track_length"], ideal)   # measured 3 vs 4
