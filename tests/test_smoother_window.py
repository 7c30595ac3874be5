"""The gtsam backend (``estimator/smoother_window.py``): its track factors, its solve and its
marginalization against the dense window's, and the backend choice in the estimator.

References: the per-track CustomFactors of ``factors.visual`` (Jacobians checked numerically in
``test_factors_visual.py``) and the dense window (``FactorWindow``, whose marginalization equals
gtsam's own elimination in ``test_visual_batch.py``). Tolerances: the smoother's track factor is
that public factor on other keys, so equal to the last bit; two LM solvers reaching the same
optimum agree to 1e-6 relative (their stopping points differ by the tolerance 1e-14 on the error).
"""

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.estimator.smoother_tracks import SMOOTHER_KEYS, track_factor
from gtsam_rsvio.estimator.smoother_window import OFF_KEY, STALE, TD_KEY, SmootherWindow
from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig
from gtsam_rsvio.factors import RobustKernel, SplineLayout, line_delay_prior_factor
from gtsam_rsvio.factors.synthetic import make_window, window_track, window_values
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.keys import DEFAULT_KEYS, inv_depth_key, line_delay_key, pos_key, rot_key, time_offset_key

SIGMA = 1.0 / 460.0
TD_RANGE = (0.0, 1e-4)
OFF_RANGE = (-0.01, 0.01)


def _window(n_features=12, seed=0):
    win = make_window(seed=seed, n_frames=6, n_features=n_features)
    layout = SplineLayout(win.spline.dt_s, win.spline.t_origin_s)
    return win, layout


def _batch(win, layout, mode, offset):
    batch = VisualBatch(mode, layout, (win.R_B_C, win.p_B_C), SIGMA, RobustKernel("cauchy", 1.0),
                        td_known_s=win.line_delay_s, line_delay_range_s=TD_RANGE,
                        off_key=time_offset_key() if offset else None, time_offset_range_s=OFF_RANGE)
    for j in win.tracks:
        batch.set_track(inv_depth_key(j), window_track(win, j))
    return batch


def _rename(key):
    """The estimator's key -> the smoother's (l<j> -> q<j> here; the window numbers q by serial)."""
    c = chr(gtsam.Symbol(key).chr())
    if c == "l":
        return SMOOTHER_KEYS.inv_depth_key(gtsam.Symbol(key).index())
    return {line_delay_key(): TD_KEY, time_offset_key(): OFF_KEY}.get(key, key)


@pytest.mark.parametrize("mode,offset", [("rs", False), ("rs", True), ("gs", True), ("cv", False)])
def test_the_smoothers_track_factor_is_the_public_factor_on_its_keys(mode, offset):
    """track_factor builds factors.visual's track factor (the batch's reference form, whose
    Jacobians test_factors_visual.py checks numerically) on q/D0/O0: the same keys renamed, the
    same error and linear system to the last bit, inside and outside the line-delay range."""
    win, layout = _window()
    batch = _batch(win, layout, mode, offset)
    j = sorted(win.tracks)[0]
    ref = batch.factors([inv_depth_key(j)])[0]
    ours = track_factor(batch, SMOOTHER_KEYS.inv_depth_key(j), batch.track(inv_depth_key(j)))
    assert [int(k) for k in ours.keys()] == [_rename(int(k)) for k in ref.keys()]
    off_s = 2e-3 if offset else None
    for td_s in (win.line_delay_s + 3e-6, TD_RANGE[1] + 5e-6):   # in the range, then 5 us/row beyond it
        v_ref = window_values(win, off_s)
        v_ref.update(line_delay_key(), DEFAULT_KEYS.line_delay_value(td_s))
        v_ours = window_values(win, off_s, keys=SMOOTHER_KEYS)
        v_ours.update(TD_KEY, SMOOTHER_KEYS.line_delay_value(td_s))
        assert ours.error(v_ours) == ref.error(v_ref)
        jf_ref, jf = ref.linearize(v_ref), ours.linearize(v_ours)   # keep them alive: getA is a view
        np.testing.assert_array_equal(np.array(jf.getA()), np.array(jf_ref.getA()))
        np.testing.assert_array_equal(np.array(jf.getb()), np.array(jf_ref.getb()))


def test_beyond_its_range_the_smoothers_factor_penalizes_and_points_back():
    """50 ms/row, far beyond the factor's control points: no exception inside gtsam's update
    (issue 15), a cost far above the one at the range's end, and a line-delay gradient that
    sends a step back into the range (the public factor's clamp-and-penalize guard)."""
    win, layout = _window()
    batch = _batch(win, layout, "rs", False)
    j = sorted(win.tracks)[0]
    f = track_factor(batch, SMOOTHER_KEYS.inv_depth_key(j), batch.track(inv_depth_key(j)))
    v = window_values(win, keys=SMOOTHER_KEYS)
    v.update(TD_KEY, SMOOTHER_KEYS.line_delay_value(0.05))
    at_hi = window_values(win, keys=SMOOTHER_KEYS)
    at_hi.update(TD_KEY, SMOOTHER_KEYS.line_delay_value(TD_RANGE[1]))
    assert f.error(v) > 1e6 * max(f.error(at_hi), 1.0)
    jf = f.linearize(v)
    A, b = np.array(jf.getA()), np.array(jf.getb())
    assert np.isfinite(A).all() and np.isfinite(b).all()
    col = [int(k) for k in f.keys()].index(TD_KEY)
    assert -(A[:, col] @ b) > 0.0   # d cost / d td_us = e^T J_td > 0: descent lowers td


def _problem_windows(n_features=12):
    win, layout = _window(n_features)
    truth = window_values(win)
    rng = np.random.default_rng(3)
    v = gtsam.Values()
    for k in range(win.spline.first_index, win.spline.last_index + 1):
        v.insert(rot_key(k), truth.atRot3(rot_key(k)).retract(rng.normal(size=3) * 2e-3))
        v.insert(pos_key(k), truth.atPoint3(pos_key(k)) + rng.normal(size=3) * 2e-3)
    for j in win.tracks:
        v.insert(inv_depth_key(j), truth.atDouble(inv_depth_key(j)) * (1 + 0.05 * rng.normal()))
    v.insert(line_delay_key(), DEFAULT_KEYS.line_delay_value(win.line_delay_s + 5e-6))
    priors = []
    for k in range(win.spline.first_index, win.spline.last_index + 1):
        priors.append(gtsam.PriorFactorRot3(rot_key(k), truth.atRot3(rot_key(k)), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
        priors.append(gtsam.PriorFactorPoint3(pos_key(k), truth.atPoint3(pos_key(k)), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    priors.append(line_delay_prior_factor(win.line_delay_s, 1e-5))
    out = []
    for cls in (FactorWindow, SmootherWindow):
        batch = VisualBatch("rs", layout, (win.R_B_C, win.p_B_C), SIGMA, RobustKernel("cauchy", 1.0),
                            line_delay_range_s=TD_RANGE)
        for j in win.tracks:
            batch.set_track(inv_depth_key(j), window_track(win, j))
        w = cls(batch)
        for k in v.keys():
            c = gtsam.Symbol(k).chr()
            w.insert(k, v.atRot3(k) if c == ord("r") else v.atPoint3(k) if c == ord("p") else float(v.atDouble(k)))
        for f in priors:
            w.add(f, ("prior", len(w.factors())))
        out.append(w)
    return win, out


TIGHT = SolverConfig(max_iterations=50, relative_error_tol=1e-14, absolute_error_tol=0.0)


def test_smoother_solve_and_marginalization_match_the_dense_window():
    """The same problem on both backends: the same optimum, then the same optimum after
    marginalizing the first control point and the landmarks whose tracks use it (gtsam's
    LinearContainerFactor prior against our Schur complement)."""
    from gtsam_rsvio.estimator.smoother_window import SmootherConfig

    win, (dense, smooth) = _problem_windows()
    smooth.config = SmootherConfig(inverse_depth_prior_sigma=None)
    dense.optimize(TIGHT)
    smooth.optimize(TIGHT)

    def close(a, b):
        assert DEFAULT_KEYS.line_delay_s(a.values) == pytest.approx(DEFAULT_KEYS.line_delay_s(b.values), abs=1e-11)
        for j in win.tracks:
            k = inv_depth_key(j)
            if a.values.exists(k):
                assert b.values.atDouble(k) == pytest.approx(a.values.atDouble(k), rel=1e-6)
        for k in a.values.keys():
            if gtsam.Symbol(k).chr() == ord("p"):
                np.testing.assert_allclose(b.values.atPoint3(k), a.values.atPoint3(k), atol=1e-7)

    close(dense, smooth)
    keys_of = {inv_depth_key(j): set(dense.batch.factors([inv_depth_key(j)])[0].keys()) for j in win.tracks}
    k0 = min(gtsam.Symbol(k).index() for ks in keys_of.values() for k in ks if gtsam.Symbol(k).chr() == ord("r"))
    first = range(win.spline.first_index, k0 + 1)   # up to the first control point a track sees
    users = [lam for lam, ks in keys_of.items() if any(rot_key(k) in ks for k in first)]
    assert users and len(users) < len(win.tracks)
    drop = [rot_key(k) for k in first] + [pos_key(k) for k in first] + users
    dense.marginalize(drop)
    smooth.marginalize(drop)
    assert all(not smooth.values.exists(k) for k in drop) and all(k not in smooth.batch for k in users)
    dense.optimize(TIGHT)
    smooth.optimize(TIGHT)   # gtsam marginalizes the stale keys after this update's solve
    close(dense, smooth)
    g = smooth.graph()
    kinds = [type(g.at(i)).__name__ for i in range(g.size())]
    assert "LinearContainerFactor" in kinds
    stamps = {int(k): float(t) for k, t in smooth._smoother.timestamps().items()}
    assert STALE not in stamps.values() and len(stamps) == smooth.values.size()


def test_a_key_erased_and_reinserted_is_a_new_smoother_key():
    """A landmark taken out and re-triangulated (same l<j>) enters under a new internal key
    while its old one leaves with only its weak prior."""
    win, (_, smooth) = _problem_windows(n_features=8)
    smooth.optimize(TIGHT)
    lam = smooth.batch.lam_keys()[0]
    old = smooth._live[lam]
    tr = smooth.batch.track(lam)
    smooth.batch.remove(lam)
    smooth.values.erase(lam)
    smooth.values.insert(lam, 0.5)
    smooth.batch.set_track(lam, tr)
    smooth.optimize(TIGHT)
    assert smooth._live[lam] != old
    assert not smooth._smoother.calculateEstimate().exists(old)


def test_the_window_sends_each_landmark_the_public_track_factor():
    """After a solve, the smoother holds for every track the batch's reference factor on the
    smoother's keys: the same error at the estimate (the estimator's values are the smoother's
    estimate under the estimator's keys, copied exactly), and no estimator l/d/o key."""
    win, (_, smooth) = _problem_windows(n_features=8)
    smooth.optimize(TIGHT)
    lams = smooth.batch.lam_keys()
    assert sorted(smooth._vis) == lams
    for lam in lams:
        rec, tr, ikey = smooth._vis[lam]
        assert tr is smooth.batch.track(lam) and ikey == smooth._live[lam]
        assert chr(gtsam.Symbol(ikey).chr()) == SMOOTHER_KEYS.inv_depth
        keys = [int(k) for k in rec.factor.keys()]
        assert ikey in keys and TD_KEY in keys and line_delay_key() not in keys
        assert rec.factor.error(smooth._est) == smooth.batch.factors([lam])[0].error(smooth.values)


def test_backend_choice_is_validated():
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig

    with pytest.raises(ConfigError, match="backend"):
        EstimatorConfig(backend="isam")


@pytest.mark.slow   # 40 s on the loaded 2-core machine (about 10 s alone)
def test_gtsam_backend_runs_slides_marginalizes_and_finds_the_line_delay(tmp_path):
    """3 s of simulated medium-1 (line delay from 0, truth 29.47 us) on the gtsam backend with
    a 5-frame window: one segment, keyframes marginalized by gtsam (written as they leave), and
    the line delay within 3 us of truth (the dense window on the same data: within 1 us;
    3 us is a rough recovery after 2.2 s of motion, the bar of issue 15 is on 60 s)."""
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    sim = simulate(SimConfig(profile="medium-1", duration_s=3.0, seed=0))
    s = run_sequence(sim.sequence, EstimatorConfig(backend="gtsam", window_size=5, knot_dt_s=0.05), tmp_path / "run")
    assert s["segments"] == 1 and s["status"] == "completed", s
    keyframes = (tmp_path / "run" / "keyframes.tum").read_text().splitlines()
    assert len(keyframes) > 10   # far more than a 5-frame window holds: gtsam marginalized them
    assert abs(s["line_delay_final_s"] - sim.line_delay_true_s) < 3e-6


def test_run_backend_option_reaches_the_estimator_config(tmp_path):
    import json

    from click.testing import CliRunner

    from gtsam_rsvio.cli import main

    data = tmp_path / "sim"
    r = CliRunner().invoke(main, ["simulate", "medium-1", "--duration", "1", "--out", str(data)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "run"
    r = CliRunner().invoke(main, ["run", str(data), "--out", str(out), "--backend", "gtsam", "--no-progress",
                                  "--max-frames", "3"])
    # 3 frames are too few to initialize (exit 1, said): the run got as far as the estimator
    assert r.exit_code == 1 and "never initialized" in r.output, r.output
    assert json.loads((out / "config.json").read_text())["estimator"]["backend"] == "gtsam"
    r = CliRunner().invoke(main, ["run", str(data), "--out", str(tmp_path / "bad"), "--backend", "isam"])
    assert r.exit_code == 2 and "--backend" in r.output
