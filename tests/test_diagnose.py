"""diagnose (issue 7): hidden effects are named and estimated within 20 %, clean data gives "none".

Each case simulates medium-1 with ONE effect whose magnitude is drawn (seeded) from the
real-device range of ``EFFECT_RANGES`` and passes only the sequence to ``diagnose_sequence``;
the truth is compared afterwards. Most cases run the residual tests on the ground-truth
trajectory (``reference_spline``: an oracle reference, seconds per case); the product path (the
estimator, then the batch refinement) is tested on an IMU-side case, an outlier case and a clean
sequence here, and over 10 seeds per effect by ``benchmarks/model_study.py --reference estimator``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gtsam_rsvio.diagnose import DiagnoseConfig, diagnose_sequence, write_report
from gtsam_rsvio.diagnose.catalogue import TESTS
from gtsam_rsvio.simulation import EffectsConfig, SimConfig, simulate
from gtsam_rsvio.simulation.config import EFFECT_RANGES, draw_effect

SECONDS = 5.0
CFG = DiagnoseConfig(reference="groundtruth", max_seconds=SECONDS, rerun=True)


def _diagnose(effects: dict, seed: int):
    r = simulate(SimConfig(profile="medium-1", duration_s=SECONDS + 0.5, seed=seed, effects=EffectsConfig(**effects)))
    return diagnose_sequence(r.sequence, CFG, reference_spline=r.spline)


def test_catalogue_covers_the_issue_list():
    need = {"line_delay_mismatch", "time_offset", "imu_scale", "imu_misalignment", "colored_imu_noise",
            "outlier_tracks", "distortion_mismatch"}
    assert need <= set(TESTS)
    assert need <= set(EFFECT_RANGES)


@pytest.mark.parametrize("name", sorted(TESTS))
def test_hidden_effect_is_named_and_estimated(name):
    i = sorted(TESTS).index(name)
    _, value = draw_effect(np.random.default_rng([7, i]), [name])
    rep = _diagnose({name: value}, seed=40 + i)
    est = next(e for e in rep["effects"] if e["name"] == name)
    assert rep["found"] == name, (name, value, [(e["name"], e["estimate"]) for e in rep["effects"] if e["detected"]])
    assert abs(est["estimate"] - value) <= 0.2 * abs(value), (name, value, est["estimate"])
    assert rep["after"] is not None and rep["gain"] is not None


def test_effect_drawn_from_the_whole_catalogue():
    """The effect itself is drawn too: the code under test is told neither name nor magnitude."""
    name, value = draw_effect(np.random.default_rng(2024), sorted(TESTS))
    rep = _diagnose({name: value}, seed=77)
    est = next(e for e in rep["effects"] if e["name"] == name)
    assert rep["found"] == name
    assert abs(est["estimate"] - value) <= 0.2 * abs(value)


@pytest.mark.parametrize("seed", [300, 301])
def test_clean_sequence_gives_none(seed):
    rep = _diagnose({}, seed=seed)
    assert rep["found"] == "none", [(e["name"], e["estimate"]) for e in rep["effects"] if e["detected"]]
    assert rep["after"] is None


def test_report_schema(tmp_path):
    rep = _diagnose({"time_offset": 0.005}, seed=5)
    pj, pm = write_report(rep, tmp_path)
    d = json.loads(pj.read_text())
    assert d["found"] == "time_offset"
    names = [e["name"] for e in d["effects"]]
    assert sorted(names) == sorted(TESTS)
    for e in d["effects"]:
        for k in ("name", "statistic", "threshold", "detected", "estimate", "unit", "confidence", "ape_before_m",
                  "ape_after_m", "residuals_before", "residuals_after"):
            assert k in e, k
        assert isinstance(e["detected"], bool)
    for k in ("residuals", "ape"):
        assert k in d["before"] and k in d["after"]
    found = next(e for e in d["effects"] if e["name"] == "time_offset")
    assert found["residuals_after"] is not None
    assert all(e["residuals_after"] is None for e in d["effects"] if e["name"] != "time_offset")
    # the residuals improve when the offset is in the model
    assert d["after"]["residuals"]["visual_rms_px"] < d["before"]["residuals"]["visual_rms_px"]
    assert "time_offset" in pm.read_text()


def test_cli_diagnose_on_a_simulated_folder(tmp_path):
    from click.testing import CliRunner

    from gtsam_rsvio.cli import main

    data = tmp_path / "seq"
    runner = CliRunner()
    res = runner.invoke(main, ["simulate", "medium-1", "--out", str(data), "--duration", "5.5", "--seed", "9",
                               "--effect", "line_delay_mismatch=8e-6", "--no-progress"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["diagnose", str(data), "--out", str(tmp_path / "d"), "--reference", "groundtruth",
                               "--max-seconds", "5"])
    assert res.exit_code == 0, res.output
    d = json.loads((tmp_path / "d" / "report.json").read_text())
    assert d["found"] == "line_delay_mismatch"
    est = next(e for e in d["effects"] if e["name"] == "line_delay_mismatch")["estimate"]
    assert abs(est - 8e-6) <= 0.2 * 8e-6


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TESTS))
def test_acceptance_ten_seeds(name):
    """>= 9 of 10 seeds named and within 20 % at real-device magnitudes (the benchmark's draw)."""
    ok = 0
    for s in range(10):
        _, value = draw_effect(np.random.default_rng([1000, s]), [name])
        rep = _diagnose({name: value}, seed=100 + s)
        est = next(e for e in rep["effects"] if e["name"] == name)["estimate"]
        ok += rep["found"] == name and abs(est - value) <= 0.2 * abs(value)
    assert ok >= 9, ok


@pytest.mark.slow
def test_acceptance_false_alarms():
    alarms = sum(_diagnose({}, seed=200 + s)["found"] != "none" for s in range(10))
    assert alarms <= 1, alarms


EST_CFG = DiagnoseConfig(reference="estimator", max_seconds=10.0, rerun=False)


@pytest.mark.parametrize("name,draw_seed", [("imu_scale", 3), ("outlier_tracks", 4)])
def test_estimator_reference_names_imu_and_outlier_effects(name, draw_seed):
    """On the estimator's own (batch-refined) trajectory, effects the window's spline could not
    decide (its gyro residual was ~100x the noise) are named and estimated within 20 %."""
    _, value = draw_effect(np.random.default_rng([1000, draw_seed]), [name])
    r = simulate(SimConfig(profile="medium-1", duration_s=10.5, seed=100 + draw_seed, effects=EffectsConfig(**{name: value})))
    rep = diagnose_sequence(r.sequence, EST_CFG)
    assert rep["reference"] == "estimator"
    est = next(e for e in rep["effects"] if e["name"] == name)
    assert est["decidable"] is not False
    assert rep["found"] == name, (name, value, [(e["name"], e["estimate"]) for e in rep["effects"] if e["detected"]])
    assert abs(est["estimate"] - value) <= 0.2 * abs(value), (name, value, est["estimate"])


@pytest.mark.parametrize("seed", [204, 205])
def test_estimator_reference_clean_sequences(seed):
    """Clean data on the estimator reference: every test decided, none fires except, at its
    stated rate, misalignment. Seed 205 is the one false alarm of the 10-seed benchmark
    (-0.000504 rad against 0.0005): misalignment's null sigma there is 2.8e-4 rad (stated rate
    7 %), so this test bounds it by 3 null sigma instead of asserting "none"; seed 204 is clean."""
    from gtsam_rsvio.diagnose.catalogue import NULL_SIGMA

    r = simulate(SimConfig(profile="medium-1", duration_s=10.5, seed=seed))
    rep = diagnose_sequence(r.sequence, EST_CFG)
    assert all(e.get("decidable", True) is not False for e in rep["effects"])
    fired = [e["name"] for e in rep["effects"] if e["detected"]]
    assert set(fired) <= {"imu_misalignment"}, fired
    mis = next(e for e in rep["effects"] if e["name"] == "imu_misalignment")
    assert abs(mis["estimate"]) < 3 * NULL_SIGMA["estimator"]["imu_misalignment"]
    if seed == 204:
        assert rep["found"] == "none"
