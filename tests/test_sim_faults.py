"""Fault injection of the simulator (gtsam_rsvio.simulation.faults): syntax, what each fault does to
the data, the truth that stays consistent, and the record in truth.yaml read back from disk."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.simulation import SimConfig, simulate, write_sequence
from gtsam_rsvio.simulation.faults import Fault, parse_fault, parse_faults, rest_time_warp, simulate_with_faults
from gtsam_rsvio.timeutil import to_rel_s

G = 9.81


def _cfg(duration_s=6.0, mode="features", profile="medium-1"):
    return SimConfig(profile=profile, duration_s=duration_s, mode=mode)


def test_parse_syntax_and_round_trip():
    assert parse_fault("imu_gap=8.0:0.5") == Fault("imu_gap", 8.0, 0.5)
    assert parse_fault("imu_spike=8:1000") == Fault("imu_spike", 8.0, 0.0, 1000.0, "gx")
    assert parse_fault("imu_spike=8:-50:az").axis == "az"
    assert parse_fault("rest=8:3") == Fault("rest", 8.0, 3.0, 1.0)
    assert parse_fault("rest=8:3:0.5").value == 0.5
    for f in parse_faults(["imu_gap=8:0.035", "no_features=8:1", "black_images=8:1", "imu_spike=8:1000:gx",
                           "rest=8:3"]):
        assert parse_fault(f.spec()) == f
    for bad, msg in [("imu_gap", "NAME=VALUE"), ("gap=1:2", "unknown fault"), ("imu_gap=8", "T:DURATION"),
                     ("imu_gap=8:0", "positive"), ("imu_gap=-1:1", "T >= 0"), ("imu_spike=8:1:wx", "axis"),
                     ("rest=8:3:0", "ramp"), ("no_features=a:1", "seconds")]:
        with pytest.raises(ConfigError, match=msg):
            parse_fault(bad)
    with pytest.raises(ConfigError, match="overlap"):
        rest_time_warp(parse_faults(["rest=3:1", "rest=4.5:1"]))
    with pytest.raises(ConfigError, match="after the sequence"):
        simulate_with_faults(_cfg(2.0), ["imu_gap=3:0.1"], observations=False)


def test_imu_gap_and_spike_leave_the_truth_unchanged():
    clean = simulate(_cfg(), observations=False)
    r = simulate_with_faults(_cfg(), ["imu_gap=0.3:0.2", "imu_gap=3:0.035", "imu_spike=4:1000:gx"], observations=False)
    imu, t0 = r.sequence.imu, r.t0_ns
    t = to_rel_s(imu.t_ns, t0)
    assert not np.any((t >= 0.3) & (t < 0.5)) and not np.any((t >= 3.0) & (t < 3.035))
    assert len(clean.sequence.imu) - len(imu) == 40 + 7
    g0, g1 = r.truth["faults"][0], r.truth["faults"][1]
    assert g0["imu_samples_removed"] == 40 and g1["imu_samples_removed"] == 7
    assert (g1["gap_t_start_ns"] - t0, g1["gap_t_end_ns"] - t0) == (2_995_000_000, 3_035_000_000)
    sp = r.truth["faults"][2]
    i = int(np.searchsorted(imu.t_ns, sp["sample_t_ns"]))
    assert sp["sample_t_ns"] - t0 == 4_000_000_000 and imu.gyro_rad_s[i, 0] == 1000.0
    assert sp["original_value"] == clean.sequence.imu.gyro_rad_s[int(np.searchsorted(clean.sequence.imu.t_ns,
                                                                                    sp["sample_t_ns"])), 0]
    # every other sample untouched, ground truth and spline identical to the clean run
    keep = np.isin(clean.sequence.imu.t_ns, imu.t_ns)
    g = imu.gyro_rad_s.copy()
    g[i, 0] = clean.sequence.imu.gyro_rad_s[keep][i, 0]
    np.testing.assert_array_equal(g, clean.sequence.imu.gyro_rad_s[keep])
    np.testing.assert_array_equal(r.sequence.groundtruth.p_W_B, clean.sequence.groundtruth.p_W_B)
    np.testing.assert_array_equal(r.spline.p_cp, clean.spline.p_cp)
    assert r.truth["imu_samples"] == len(imu)


def test_visual_outage_in_feature_mode():
    clean = simulate(_cfg())
    r = simulate_with_faults(_cfg(), ["no_features=3:1", "black_images=4.5:0.5"])
    feats, cfeats = list(r.sequence.features), list(clean.sequence.features)
    assert [f.t_ns for f in feats] == [f.t_ns for f in cfeats]            # frames keep their stamps
    rec = r.truth["faults"]
    assert rec[0]["frames"] == 20 and rec[1]["frames"] == 10
    blank = set(rec[0]["frame_t_ns"]) | set(rec[1]["frame_t_ns"])
    for f, c in zip(feats, cfeats):
        if f.t_ns in blank:
            assert len(f) == 0
        else:
            assert len(f) == len(c) > 0                                     # the same observations
            assert sorted(map(tuple, f.uv_raw)) == sorted(map(tuple, c.uv_raw))
    # no id seen before an outage is seen again after it; the renamed ids point at the same landmark
    k_end = max(k for k, f in enumerate(feats) if f.t_ns in set(rec[0]["frame_t_ns"]))
    before = {int(i) for f in feats[:k_end] for i in f.feature_ids}
    after = {int(i) for f in feats[k_end + 1:] for i in f.feature_ids}
    assert before and after and not (before & after)
    k = k_end + 1
    assert np.all(np.diff(feats[k].feature_ids) > 0)
    uv_clean = {int(i): tuple(uv) for i, uv in zip(cfeats[k].feature_ids, cfeats[k].uv_raw)}
    renamed = [i for i in feats[k].feature_ids if int(i) not in uv_clean]
    assert renamed
    for i, uv in zip(feats[k].feature_ids, feats[k].uv_raw):     # same observation, the same landmark
        j = [c for c, v in uv_clean.items() if v == tuple(uv)]
        assert len(j) == 1 and np.array_equal(r.landmarks_W[int(i)], clean.landmarks_W[j[0]])
    assert r.truth["observations"] == sum(len(f) for f in feats)


def test_visual_outage_in_image_mode():
    r = simulate_with_faults(_cfg(mode="images"), ["no_features=3:1", "black_images=4.5:0.5"])
    ks = [int(np.searchsorted(r.frame_t_cam_ns, t)) for t in (r.truth["faults"][0]["frame_t_ns"][0],
                                                              r.truth["faults"][1]["frame_t_ns"][-1])]
    grey, black = r.render(ks[0]), r.render(ks[1])
    assert grey.dtype == np.uint8 and np.all(grey == 128) and np.all(black == 0)
    assert r.render(ks[0] - 1).std() > 10                                   # textured outside


def test_rest_holds_the_body_still_and_smoothly():
    r = simulate_with_faults(_cfg(10.0), ["rest=4:3"], observations=False)
    t = np.arange(0.0, 10.0, 0.001)
    ev = r.spline.evaluate(t)
    inner = (t >= 4.05) & (t <= 6.95)
    assert np.abs(ev.omega_B[inner]).max() < 1e-9 and np.abs(ev.acc_W[inner]).max() < 1e-9
    assert np.abs(ev.v_W_B[inner]).max() < 1e-9
    # a smooth ramp: the acceleration of the slow-down stays within the profile's own range
    clean = simulate(_cfg(10.0), observations=False).spline.evaluate(t)
    assert np.linalg.norm(ev.acc_W, axis=1).max() < 1.5 * np.linalg.norm(clean.acc_W, axis=1).max()
    assert np.abs(np.diff(ev.acc_W, axis=0)).max() < 2 * np.abs(np.diff(clean.acc_W, axis=0)).max()
    # the IMU reads gravity + bias + noise; the ground truth is the held pose
    imu = r.sequence.imu
    ti = to_rel_s(imu.t_ns, r.t0_ns)
    m = (ti > 4.05) & (ti < 6.95)
    np.testing.assert_allclose(imu.gyro_rad_s[m].mean(axis=0), r.config.imu.bias_gyro_init_rad_s, atol=5e-4)
    assert abs(np.linalg.norm(imu.acc_m_s2[m].mean(axis=0) - r.config.imu.bias_acc_init_m_s2) - G) < 0.01
    gt = r.sequence.groundtruth
    mg = (to_rel_s(gt.t_ns, r.t0_ns) > 4.05) & (to_rel_s(gt.t_ns, r.t0_ns) < 6.95)
    assert np.ptp(gt.p_W_B[mg], axis=0).max() < 1e-9
    np.testing.assert_allclose(r.truth["faults"][0]["hold_p_W_B"], gt.p_W_B[mg][0], atol=1e-9)
    # before the ramp the trajectory is the clean one
    before = t < 2.9
    np.testing.assert_allclose(ev.p_W_B[before], clean.p_W_B[before], atol=1e-12)


def test_faults_read_back_from_disk(tmp_path):
    """Written in the EuRoC layout: the loader sees the gap and the blank frames; truth.yaml lists them."""
    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.datasets.imu_quality import clean_imu, find_gaps

    specs = ["imu_gap=2:0.5", "no_features=3:1", "imu_spike=4.5:1000:gx", "rest=1.5:0.2:0.3"]
    r = simulate_with_faults(_cfg(6.0), specs)
    out = write_sequence(r, tmp_path / "seq")
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert [f["spec"] for f in truth["faults"]] == [parse_fault(s).spec() for s in specs]
    seq = load_sequence(out, "auto", None)
    gaps = find_gaps(seq.imu)
    assert gaps == [(truth["faults"][0]["gap_t_start_ns"], truth["faults"][0]["gap_t_end_ns"])]
    blank = set(truth["faults"][1]["frame_t_ns"])
    assert all((len(f) == 0) == (f.t_ns in blank) for f in seq.iter_features())
    _, rep = clean_imu(seq.imu)
    assert rep.rejected_t_ns.tolist() == [truth["faults"][2]["sample_t_ns"]]


def test_cli_fault_option(tmp_path):
    from click.testing import CliRunner

    from gtsam_rsvio.cli import main

    out = tmp_path / "s"
    res = CliRunner().invoke(main, ["simulate", "medium-1", "--duration", "2", "--out", str(out), "--no-progress",
                                    "--fault", "imu_gap=1:0.1", "--fault", "imu_spike=1.5:1000:gx"])
    assert res.exit_code == 0, res.output
    assert "faults: imu_gap=1:0.1, imu_spike=1.5:1000:gx" in res.output
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert [f["name"] for f in truth["faults"]] == ["imu_gap", "imu_spike"]
    assert truth["faults"][0]["imu_samples_removed"] == 20
    bad = CliRunner().invoke(main, ["simulate", "medium-1", "--duration", "2", "--out", str(tmp_path / "b"),
                                    "--no-progress", "--fault", "imu_gap=1"])
    assert bad.exit_code != 0 and "imu_gap=T:DURATION" in bad.output
