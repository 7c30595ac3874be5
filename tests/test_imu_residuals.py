"""The window's IMU residual check (estimator/imu_residuals.py): its arithmetic, and on short
simulated runs a stated noise the residuals contradict, or not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
from gtsam_rsvio.estimator.imu_residuals import ImuResidualCheck
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.simulate import simulate


class _Residuals:
    """Stands in for a raw IMU factor: ``unwhitenedError`` gives fixed rows (gyro, accel)."""

    def __init__(self, e):
        self.e = np.asarray(e, dtype=np.float64)

    def unwhitenedError(self, values):  # noqa: N802 - gtsam's name
        return self.e.ravel()


def test_the_ratio_is_the_residual_rms_over_sigma_corrected_for_the_fit():
    rng = np.random.default_rng(0)
    chk = ImuResidualCheck(gyro_sigma=0.01, acc_sigma=0.1, rate_hz=200.0, knot_dt_s=0.05)
    # 20000 samples: gyro residuals at 2 sigma, accelerometer at 0.5 sigma
    e = np.concatenate([rng.normal(0, 0.02, (20000, 1, 3)), rng.normal(0, 0.05, (20000, 1, 3))], axis=1)
    chk.add([_Residuals(e[:12000]), _Residuals(e[12000:])], None)
    g, a = chk.ratios()
    f = 1.0 / (200.0 * 0.05)
    # sampling error of an RMS over 60000 values: 1 / sqrt(2 x 60000) = 0.3 %; 1 % allowed
    assert g == pytest.approx(2.0 / np.sqrt(1 - f), rel=0.01)
    assert a == pytest.approx(0.5 / np.sqrt(1 - f), rel=0.01)
    assert chk.samples == 20000 and chk.disagrees() == (False, False)
    chk.add([_Residuals(np.tile([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]], (20000, 1, 1)))], None)   # gyro at 50 sigma
    assert chk.disagrees() == (True, False) and "gyro disagrees beyond 3x" in chk.message()
    low = ImuResidualCheck(gyro_sigma=0.01, acc_sigma=0.1, rate_hz=200.0, knot_dt_s=0.05)
    low.add([_Residuals(np.tile([[0.05, 0.05, 0.05], [0.001, 0.001, 0.001]], (100, 1, 1)))], None)
    msg = low.message()   # gyro at 5 sigma, accelerometer at 0.01 sigma: one cause each
    assert "gyro: the samples are noisier" in msg and "accelerometer: the model is more pessimistic" in msg


def test_intervals_at_different_knot_spacings_weigh_their_absorbed_share_by_samples():
    """Adaptive knots: an interval at 0.05 s (f = 0.1 at 200 Hz) and three times as many samples
    at 0.025 s (f = 0.2): the share is their sample-weighted mean 0.175, exactly, and the message
    names the spacings' range."""
    chk = ImuResidualCheck(gyro_sigma=0.01, acc_sigma=0.1, rate_hz=200.0, knot_dt_s=0.05)
    chk.add([_Residuals(np.full((100, 2, 3), 0.5))], None, knot_dt_s=0.05)
    chk.add([_Residuals(np.full((300, 2, 3), 0.5))], None, knot_dt_s=0.025)
    assert chk.absorbed_share == pytest.approx(0.175, abs=1e-12)
    assert "0.025-0.05 s knots" in chk.message()


def test_due_once_after_ten_seconds_of_samples():
    chk = ImuResidualCheck(gyro_sigma=1.0, acc_sigma=1.0, rate_hz=100.0, knot_dt_s=0.05)
    chk.add([_Residuals(np.ones((999, 2, 3)))], None)
    assert not chk.due()
    chk.add([_Residuals(np.ones((1, 2, 3)))], None)
    assert chk.due() and not chk.due()


@pytest.fixture(scope="module")
def medium_8():
    return simulate(SimConfig(profile="medium-1", duration_s=12.0, seed=8))


def _given(seq, gyro_x: float, acc_x: float):
    n = seq.imu_noise
    return dataclasses.replace(seq, imu_noise=dataclasses.replace(
        n, gyroscope_noise_density=n.gyroscope_noise_density * gyro_x,
        accelerometer_noise_density=n.accelerometer_noise_density * acc_x))


def test_the_true_noise_agrees_with_the_residuals(medium_8, tmp_path):
    s = run_sequence(medium_8.sequence, EstimatorConfig(imu_noise_policy="given"), tmp_path)
    r = s["imu_residuals"]
    # measured on medium-1 / slow-1 seed 3, 15 s, the true noise given: gyro 1.03 / 1.01,
    # accelerometer 1.07 / 0.98; 0.8-1.25 leaves room for the seed and the shorter run
    assert r["samples"] > 1500 and 0.8 < r["gyro_ratio"] < 1.25 and 0.8 < r["acc_ratio"] < 1.25
    assert not (r["gyro_disagrees"] or r["acc_disagrees"])
    assert any("IMU residuals of the solved window" in e and "within 3x" in e for e in s["events"])


def test_a_gyro_stated_4x_too_low_is_reported(medium_8, tmp_path):
    s = run_sequence(_given(medium_8.sequence, 0.25, 1.0), EstimatorConfig(imu_noise_policy="given"), tmp_path)
    r = s["imu_residuals"]
    # the residuals measure the true level: 4x the stated one (seed 3: 4.11, with the
    # accelerometer also 250x off); 3-5.5 spans the fit's share and the seed
    assert r["gyro_disagrees"] and 3.0 < r["gyro_ratio"] < 5.5
    assert not r["acc_disagrees"]
    assert any("the gyro disagrees beyond 3x" in e for e in s["events"])
    assert "imu_residuals" in (tmp_path / "summary.json").read_text()
