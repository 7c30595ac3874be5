"""diagnose --joint (issue 16 item 1): hidden effects found together by the joint refinement.

Sequences: medium-1, 5 s, simulator seeds 510-515 (not the seeds the catalogue's thresholds were
measured on, 100-109 and 200-209, nor those of test_diagnose*.py); ``--joint`` development used
seeds 61-63 and 71-74. The residuals are taken on the simulator's exact trajectory
(``reference_spline``: the fixed reference the joint covariance is conditional on); the estimator
reference is tested in a slow case. Tolerances: 20 % is the issue's acceptance bar for a
recovered effect; "within 3 std" is the covariance's own claim (for 37 reported parameters a
correct covariance fails it somewhere with probability 1 - 0.9973^37 = 9.5 %).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gtsam_rsvio.diagnose import DiagnoseConfig, diagnose_sequence, write_report
from gtsam_rsvio.diagnose import joint as jt
from gtsam_rsvio.simulation import EffectsConfig, SimConfig, simulate
from gtsam_rsvio.simulation.config import draw_effect
from gtsam_rsvio.simulation.imu import sensor_matrices

SECONDS = 5.0
CFG = DiagnoseConfig(reference="groundtruth", max_seconds=SECONDS, rerun=False, joint=True)


def _joint(effects: dict, seed: int):
    r = simulate(SimConfig(profile="medium-1", duration_s=SECONDS + 0.5, seed=seed, effects=EffectsConfig(**effects)))
    rep = diagnose_sequence(r.sequence, CFG, reference_spline=r.spline)
    return rep, {p["name"]: p for p in rep["joint"]["parameters"]}


def _rho(joint: dict, a: str, b: str) -> float:
    n = joint["names"]
    return joint["correlation"][n.index(a)][n.index(b)]


def test_time_offset_and_line_delay_mismatch_recovered_together(tmp_path):
    """6 ms of image-stamp offset with a line-delay mismatch drawn from the real-device range:
    both within 20 % and separable; the report carries the section (json and md)."""
    _, td = draw_effect(np.random.default_rng([510, 1]), ["line_delay_mismatch"])
    rep, p = _joint({"time_offset": 0.006, "line_delay_mismatch": td}, seed=510)
    off, ld = p["time_offset"], p["line_delay"]
    assert abs(off["estimate"] - 0.006) <= 0.2 * 0.006, off
    assert abs(ld["estimate"] - td) <= 0.2 * abs(td), (ld, td)
    assert off["separable"] and ld["separable"], (off, ld)
    # they ARE correlated (rows are exposed at offset + v line_delay) but below the threshold
    assert 0.3 < abs(_rho(rep["joint"], "time_offset", "line_delay")) < jt.CORRELATION_THRESHOLD
    assert off["value"] == pytest.approx(0.006, rel=0.2)       # calibration 0 + the change
    pj, pm = write_report(rep, tmp_path)
    d = json.loads(pj.read_text())["joint"]
    for e in d["parameters"]:
        for k in ("name", "estimate", "std", "unit", "separable", "correlated_with", "prior_sigma"):
            assert k in e, k
    assert {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "gyro_E_zy", "acc_E_xy", "gyro_G_xz"} <= {
        e["name"] for e in d["parameters"]}
    assert "Joint refinement" in pm.read_text()


def test_imu_scale_with_misalignment_recovered_together():
    """A scale and a misalignment on both sensors (magnitudes drawn from the real-device
    ranges): the gyro's scale and misalignment within 20 % each, every entry of both full 3x3
    sensor matrices within 3 std of the truth ``E = diag(1 + s)(I + L) - I``."""
    _, s = draw_effect(np.random.default_rng([511, 1]), ["imu_scale"])
    _, a = draw_effect(np.random.default_rng([511, 2]), ["imu_misalignment"])
    eff = {"imu_scale": s, "imu_misalignment": a}
    rep, p = _joint(eff, seed=511)
    der = rep["joint"]["derived"]
    assert abs(der["gyro_scale"]["estimate"] - s) <= 0.2 * abs(s), (der, s)
    a_true = a * (1 + s)   # (E_yx - E_zx + E_zy) / 3 of diag(1 + s)(I + L) - I
    assert abs(der["gyro_misalignment_lower_pattern"]["estimate"] - a_true) <= 0.2 * abs(a_true), (der, a)
    M_g, M_a, _ = sensor_matrices(EffectsConfig(**eff))
    for sensor, M in (("gyro", M_g), ("acc", M_a)):
        E = M - np.eye(3)
        for i in range(3):
            for j in range(3):
                e = p[f"{sensor}_E_{'xyz'[i]}{'xyz'[j]}"]
                assert abs(e["estimate"] - E[i, j]) <= 3 * e["std"], (e, E[i, j])


def test_clean_sequence_every_estimate_within_three_std():
    rep, p = _joint({}, seed=512)
    off = {n: e["estimate"] / e["std"] for n, e in p.items() if abs(e["estimate"]) > 3 * e["std"]}
    assert not off, off
    assert rep["joint"]["converged"]        # the last step below 1 % of every std, before the cap


def test_library_entry_point_on_fast_motion_with_a_large_offset():
    """``joint_on_reference`` alone (no catalogue start given: it starts from the catalogue's
    three-parameter camera fit) on fast-1 with -9 ms and -12 us/row, the far end of the ranges:
    both within 20 %, converged."""
    r = simulate(SimConfig(profile="fast-1", duration_s=SECONDS + 0.5, seed=514,
                           effects=EffectsConfig(time_offset=-0.009, line_delay_mismatch=-12e-6)))
    res = jt.joint_on_reference(r.sequence, r.spline, r.spline.t_min + 0.05, SECONDS - 0.1, max_seconds=SECONDS)
    lay = res["layout"]
    assert res["converged"]
    assert abs(res["theta"][lay.index("time_offset")] + 0.009) <= 0.2 * 0.009
    assert abs(res["theta"][lay.index("line_delay")] + 12e-6) <= 0.2 * 12e-6


def test_separability_rule_names_the_partner():
    """The rule on a hand-made covariance: a pair correlated 0.99 is not separable and names each
    other; a parameter the data leave at 0.8 of its prior sigma is not separable; the rest are.
    An estimate 4 prior sigmas out is flagged implausible and left out of what is applied."""
    lay = jt.layout_for(type("Cam", (), {"name": "pinhole"})())
    P = len(lay.names)
    std = 0.01 * lay.prior
    C = np.diag(std ** 2)
    i, j, k = lay.index("fx"), lay.index("cx"), lay.index("acc_E_zz")
    C[i, j] = C[j, i] = 0.99 * std[i] * std[j]
    C[k, k] = (0.8 * lay.prior[k]) ** 2
    res = {"theta": np.zeros(P), "cov": C, "layout": lay, "sigma": {}, "iterations": 1, "n_visual_obs": 0,
           "n_imu_samples": 0, "wall_s": 0.0}
    res["theta"][lay.index("acc_E_xy")] = 4.0 * lay.prior[lay.index("acc_E_xy")]   # beyond 3 prior sigmas
    sec = jt.separability(res)
    out = {e["name"]: e for e in sec["parameters"]}
    assert sec["implausible"] == ["acc_E_xy"] and not out["acc_E_xy"]["plausible"]
    assert not np.any(jt.plausible_part(res))          # not applied for the re-refinement
    assert not out["fx"]["separable"] and out["fx"]["correlated_with"][0]["name"] == "cx"
    assert out["cx"]["correlated_with"][0]["correlation"] == pytest.approx(0.99)
    assert not out["acc_E_zz"]["separable"] and "prior sigma" in out["acc_E_zz"]["reason"]
    assert all(e["separable"] for n, e in out.items() if n not in ("fx", "cx", "acc_E_zz"))


def test_imu_jacobian_is_the_model():
    """The IMU blocks' Jacobian times theta is the sensor model's prediction
    ``E omega + G f + b + b' (t - mean t)`` (and ``E_a f + b_a + b'_a (t - mean t)``), term by term."""
    rng = np.random.default_rng(3)
    n = 50
    t, w, f = np.sort(rng.uniform(0, 2, n)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    E, G, b, db = (rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=3), rng.normal(size=3))
    Xg, Xa = jt._imu_design(t, w, f)
    tc = (t - t.mean())[:, None]
    th = np.concatenate([E.ravel(), G.ravel(), b, db])
    np.testing.assert_allclose((jt._imu_block(Xg, 2) @ th).reshape(n, 3),
                               w @ E.T + f @ G.T + b + tc * db, atol=1e-12)
    th_a = np.concatenate([E.ravel(), b, db])
    np.testing.assert_allclose((jt._imu_block(Xa, 1) @ th_a).reshape(n, 3), f @ E.T + b + tc * db,
                               atol=1e-12)


@pytest.mark.slow
def test_estimator_reference_time_offset_and_line_delay():
    """The product path (Ctrl-VIO, the batch refinement, the joint fit, one re-refinement with the
    estimate applied) on 10 s: both within 20 %."""
    _, td = draw_effect(np.random.default_rng([513, 1]), ["line_delay_mismatch"])
    r = simulate(SimConfig(profile="medium-1", duration_s=10.5, seed=513,
                           effects=EffectsConfig(time_offset=0.006, line_delay_mismatch=td)))
    rep = diagnose_sequence(r.sequence, DiagnoseConfig(reference="estimator", max_seconds=10.0, rerun=False,
                                                       joint=True))
    p = {e["name"]: e for e in rep["joint"]["parameters"]}
    assert rep["joint"]["refinements"] == 1
    assert abs(p["time_offset"]["estimate"] - 0.006) <= 0.2 * 0.006, p["time_offset"]
    assert abs(p["line_delay"]["estimate"] - td) <= 0.2 * abs(td), (p["line_delay"], td)


def test_cli_diagnose_joint_on_a_simulated_folder(tmp_path):
    """``gtsam-rsvio diagnose --joint`` on a written folder (the ground-truth reference as the CLI
    builds it: a spline fitted to the folder's ground truth, not the simulator's own)."""
    from click.testing import CliRunner

    from gtsam_rsvio.cli import main

    data = tmp_path / "seq"
    runner = CliRunner()
    res = runner.invoke(main, ["simulate", "medium-1", "--out", str(data), "--duration", "5.5", "--seed", "515",
                               "--effect", "time_offset=0.006", "--effect", "line_delay_mismatch=-7e-6",
                               "--no-progress"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["diagnose", str(data), "--out", str(tmp_path / "d"), "--reference", "groundtruth",
                               "--max-seconds", "5", "--no-rerun", "--joint"])
    assert res.exit_code == 0, res.output
    assert "joint:" in res.output
    d = json.loads((tmp_path / "d" / "report.json").read_text())
    p = {e["name"]: e for e in d["joint"]["parameters"]}
    assert abs(p["time_offset"]["estimate"] - 0.006) <= 0.2 * 0.006, p["time_offset"]
    assert abs(p["line_delay"]["estimate"] + 7e-6) <= 0.2 * 7e-6, p["line_delay"]
