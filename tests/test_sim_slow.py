"""Full-length simulations (60 s, every profile): excluded from the default run (``-m slow``)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from gtsam_rsvio.simulation import PROFILES, config_from_dict, simulate, write_sequence
from gtsam_rsvio.simulation.features import project_rs


@pytest.mark.slow
@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_sixty_seconds_of_features(profile):
    res = simulate(config_from_dict({"profile": profile, "duration_s": 60.0, "features": {"pixel_noise_px": 0.0}}))
    counts = np.array([len(f) for f in res.sequence.features])
    assert len(counts) == 1200
    assert counts.mean() > 145 and counts.min() >= 100
    # every 50th frame: re-solve the RS projection from scratch and match the stored pixels
    for k in range(0, len(counts), 50):
        obs = res.sequence.features[k]
        L = np.array([res.landmarks_W[int(i)] for i in obs.feature_ids])
        uv, _, _, ok = project_rs(res.spline, res.camera_true, res.T_B_C, L, res.frame_time_imu_s(k),
                                  res.line_delay_true_s)
        assert ok.all()
        assert np.abs(uv - obs.uv_raw).max() < 1e-6


@pytest.mark.slow
def test_sixty_seconds_of_images_under_two_minutes(tmp_path):
    """The bar of issue 3 (640x480, 20 Hz, 60 s, written as PNG): < 120 s on the 2-core machine."""
    cfg = config_from_dict({"profile": "fast-1", "duration_s": 60.0, "mode": "images"})
    simulate(config_from_dict({"profile": "fast-1", "duration_s": 0.2, "mode": "images"})).render(0)  # compile
    t0 = time.perf_counter()
    res = simulate(cfg)
    write_sequence(res, tmp_path)
    elapsed = time.perf_counter() - t0
    assert len(list((tmp_path / "mav0/cam0/data").glob("*.png"))) == 1200
    assert elapsed < 120.0, elapsed
