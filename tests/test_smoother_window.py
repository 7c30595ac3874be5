"""The gtsam backend (``estimator/smoother_window.py``): its track factors, its solve and its
marginalization against the dense window's, and the backend choice in the estimator.

References: the per-track CustomFactors of ``factors.visual`` (Jacobians checked numerically in
``test_factors_visual.py``) and the dense window (``FactorWindow``, whose marginalization equals
gtsam's own elimination in ``test_visual_batch.py``). Tolerances: the scaled track factor calls
the same compiled kernel, so equal to 1e-12 relative; two LM solvers reaching the same optimum
agree to 1e-6 relative (their stopping points differ by the tolerance 1e-14 on the error).
"""

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.estimator.smoother_tracks import scaled_track_factor
from gtsam_rsvio.estimator.smoother_window import OFF_KEY, STALE, TD_KEY, SmootherWindow
from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig
from gtsam_rsvio.factors import RobustKernel, SplineLayout, line_delay_prior_factor
from gtsam_rsvio.factors.synthetic import make_window, window_track, window_values
from gtsam_rsvio.factors.visual import rs_track_factor
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.keys import DEFAULT_KEYS, inv_depth_key, line_delay_key, pos_key, rot_key, time_offset_key

SIGMA = 1.0 / 460.0
TD_RANGE = (0.0, 1e-4)
OFF_RANGE = (-0.01, 0.01)


def _window(n_features=12, seed=0):
    win = make_window(seed=seed, n_frames=6, n_features=n_features)
    layout = SplineLayout(win.spline.dt_s, win.spline.t_origin_s)
    return win, layout


def test_scaled_track_factor_is_the_track_factor_in_us_and_ms():
    win, layout = _window()
    truth = window_values(win)
    j = sorted(win.tracks)[0]
    tr = window_track(win, j)
    robust = RobustKernel("cauchy", 1.0)
    ref = rs_track_factor(layout, (win.R_B_C, win.p_B_C), inv_depth_key(j), tr, SIGMA, robust,
                          line_delay_range_s=TD_RANGE, off_key=time_offset_key(), time_offset_range_s=OFF_RANGE)
    from gtsam_rsvio.factors.visual import Extrinsics
    ours = scaled_track_factor("rs", layout, Extrinsics.from_any((win.R_B_C, win.p_B_C)), inv_depth_key(j), tr, SIGMA,
                               robust, TD_KEY, TD_RANGE, OFF_KEY, OFF_RANGE)
    td_s, off_s = win.line_delay_s + 3e-6, 2e-3
    v_ref = gtsam.Values(truth)
    v_ref.insert(time_offset_key(), DEFAULT_KEYS.time_offset_value(off_s))   # the estimator's key units
    v_ref.update(line_delay_key(), DEFAULT_KEYS.line_delay_value(td_s))
    v_ours = gtsam.Values()
    for k in ours.keys():
        if k == TD_KEY:
            v_ours.insert(k, td_s * 1e6)
        elif k == OFF_KEY:
            v_ours.insert(k, off_s * 1e3)
        elif gtsam.Symbol(k).chr() == ord("r"):
            v_ours.insert(k, truth.atRot3(k))
        elif gtsam.Symbol(k).chr() == ord("p"):
            v_ours.insert(k, truth.atPoint3(k))
        else:
            v_ours.insert(k, truth.atDouble(k))
    assert ours.error(v_ours) == pytest.approx(ref.error(v_ref), rel=1e-12)
    jf_ref, jf = ref.linearize(v_ref), ours.linearize(v_ours)   # keep them alive: getA is a view
    A_ref, A = np.array(jf_ref.getA()), np.array(jf.getA())
    # same key order (control points, inverse depth, line delay, offset): scaled scalar columns
    np.testing.assert_allclose(A[:, :-2], A_ref[:, :-2], rtol=1e-12, atol=1e-12 * np.abs(A_ref).max())
    u_td, u_off = 1e-6 / DEFAULT_KEYS.line_delay_unit_s, 1e-3 / DEFAULT_KEYS.time_offset_unit_s
    np.testing.assert_allclose(A[:, -2], A_ref[:, -2] * u_td, rtol=1e-12, atol=1e-18 / DEFAULT_KEYS.line_delay_unit_s)
    np.testing.assert_allclose(A[:, -1], A_ref[:, -1] * u_off, rtol=1e-12, atol=1e-15 / DEFAULT_KEYS.time_offset_unit_s)


def test_scaled_track_factor_clamps_instead_of_raising():
    win, layout = _window()
    truth = window_values(win)
    j = sorted(win.tracks)[0]
    from gtsam_rsvio.factors.visual import Extrinsics
    f = scaled_track_factor("rs", layout, Extrinsics.from_any((win.R_B_C, win.p_B_C)), inv_depth_key(j),
                            window_track(win, j), SIGMA, None, TD_KEY, TD_RANGE, None, OFF_RANGE)
    v = gtsam.Values()
    for k in f.keys():
        c = gtsam.Symbol(k).chr()
        if k == TD_KEY:
            v.insert(k, 5e4)  # 50 ms per row: far beyond the factor's control points
        elif c == ord("r"):
            v.insert(k, truth.atRot3(k))
        elif c == ord("p"):
            v.insert(k, truth.atPoint3(k))
        else:
            v.insert(k, truth.atDouble(k))
    at_hi = gtsam.Values(v)
    at_hi.update(TD_KEY, TD_RANGE[1] * 1e6)
    assert f.error(v) == pytest.approx(f.error(at_hi), rel=1e-12)   # the clamped evaluation
    jf = f.linearize(v)
    A = np.array(jf.getA())
    assert np.isfinite(A).all() and np.abs(A[:, -1]).max() == 0.0   # no gradient along the clamp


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
    tr = smooth.batch._tracks[lam].track
    smooth.batch.remove(lam)
    smooth.values.erase(lam)
    smooth.values.insert(lam, 0.5)
    smooth.batch.set_track(lam, tr)
    smooth.optimize(TIGHT)
    assert smooth._live[lam] != old
    assert not smooth._smoother.calculateEstimate().exists(old)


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
