"""Acceptance on the simulator's rolling-shutter images (about 15 s): fast-1, 20 s, image mode,
the front end of ``configs/sim_images.yaml``, scored against the truth projection at each
point's row time (``benchmarks/frontend_sim.py`` has the method and prints the figures).

The bars are the issue's: at least 100 features per frame, at most 1 % of tracked points more
than 2 px off, median track length at least 10 frames. Measured on seed 0: 150, 0.13 %, 10.
The length bar is met by the detection margin (new corners 80 px plus two frames of image
motion inside the edge); without it the median is 3 with the same tracking accuracy, because
corners born at the edge leave the image within a frame or two of fast-1's hand shake.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import pytest

pytest.importorskip("gtsam_rsvio.simulation.render", reason="simulator image mode not available")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import frontend_sim  # noqa: E402


def test_fast1_images_meet_the_bars():
    cfg = frontend_sim.sim_images_frontend()
    assert cfg.detection_margin_px == 80.0 and cfg.detection_horizon_frames == 2.0
    res = frontend_sim.evaluate("fast-1", 20.0, 0, cfg, gyro_prediction=True)
    assert res["frames"] == 400
    assert res["mean_per_frame"] >= 100, res["mean_per_frame"]              # measured 150
    assert res["frac_over_2px"] <= 0.01, res["frac_over_2px"]               # measured 0.13 %
    assert res["median_track_length"] >= 10, res["median_track_length"]     # measured 10


@pytest.mark.slow
def test_without_the_detection_margin_tracks_are_short_but_as_accurate():
    cfg = replace(frontend_sim.sim_images_frontend(), detection_margin_px=0.0, detection_horizon_frames=0.0)
    res = frontend_sim.evaluate("fast-1", 20.0, 0, cfg, gyro_prediction=True)
    assert res["median_track_length"] <= 4, res["median_track_length"]      # measured 3
    assert res["frac_over_2px"] <= 0.01, res["frac_over_2px"]               # measured 0.18 %
