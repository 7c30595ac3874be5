"""The batched visual evaluation equals the per-track CustomFactors it stands for.

Reference: the track factors of :mod:`gtsam_rsvio.factors.visual` (their Jacobians are checked
against numerical derivatives in ``test_factors_visual.py``), linearized by gtsam. The batch
must give the same cost and the same Gauss-Newton system (H, g), with the landmark block
diagonal; the window's own LM must reach gtsam's LM solution of the same problem.
Tolerances: both sides evaluate the same compiled projection, so they differ by summation
order only (relative 1e-9 on H and g; 1e-7 on an optimum reached by two solvers).
"""

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig
from gtsam_rsvio.factors import RobustKernel, SplineLayout, line_delay_prior_factor
from gtsam_rsvio.factors.base import FactorSupportError
from gtsam_rsvio.factors.synthetic import make_window, window_track, window_values
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.keys import DEFAULT_KEYS, inv_depth_key, line_delay_key, pos_key, rot_key, time_offset_key

SIGMA = 1.0 / 460.0


def _problem(mode: str, n_features: int = 25, seed: int = 0, offset: bool = False):
    win = make_window(seed=seed, n_frames=6, n_features=n_features)
    layout = SplineLayout(win.spline.dt_s, win.spline.t_origin_s)
    batch = VisualBatch(mode, layout, (win.R_B_C, win.p_B_C), SIGMA, RobustKernel("cauchy", 1.0),
                        td_known_s=win.line_delay_s, line_delay_range_s=(0.0, 1e-4),
                        off_key=time_offset_key() if offset else None, time_offset_range_s=(-0.01, 0.01))
    for j in win.tracks:
        batch.set_track(inv_depth_key(j), window_track(win, j))
    truth = window_values(win)
    # a perturbed estimate: residuals of a few sigma, so the robust weights are not all 1
    rng = np.random.default_rng(seed + 7)
    v = gtsam.Values()
    for k in range(win.spline.first_index, win.spline.last_index + 1):
        v.insert(rot_key(k), truth.atRot3(rot_key(k)).retract(rng.normal(size=3) * 2e-3))
        v.insert(pos_key(k), truth.atPoint3(pos_key(k)) + rng.normal(size=3) * 2e-3)
    for j in win.tracks:
        v.insert(inv_depth_key(j), truth.atDouble(inv_depth_key(j)) * (1 + 0.05 * rng.normal()))
    v.insert(line_delay_key(), DEFAULT_KEYS.line_delay_value(win.line_delay_s + 5e-6))
    if offset:
        v.insert(time_offset_key(), DEFAULT_KEYS.time_offset_value(3e-3))
    return win, batch, v


def _reference_system(batch: VisualBatch, values: gtsam.Values, x_keys, lam_keys):
    g = gtsam.NonlinearFactorGraph()
    for f in batch.factors(lam_keys):
        g.add(f)
    lin = g.linearize(values)
    ordering = gtsam.Ordering()
    for k in list(x_keys) + list(lam_keys):
        ordering.push_back(k)
    A = lin.augmentedHessian(ordering)
    return A[:-1, :-1], A[:-1, -1], g.error(values)


@pytest.mark.parametrize("mode,offset", [("rs", False), ("gs", False), ("cv", False), ("rs", True), ("gs", True)])
def test_batch_system_equals_track_factors(mode, offset):
    win, batch, v = _problem(mode, offset=offset)
    window = FactorWindow(batch)
    window.values = v
    cols = window.columns()
    cps = window.control_points(v, cols)
    H = np.zeros((cols.n, cols.n))
    g = np.zeros(cols.n)
    lin = batch.linearize(v, cps, H, g)
    lam_keys = batch.lam_keys()
    # the reference in the same column order: x keys (window layout), then inverse depths
    used = [k for k in cols.order if k in set().union(*(set(f.keys()) for f in batch.factors(lam_keys)))]
    H_ref, g_ref, e_ref = _reference_system(batch, v, used, lam_keys)
    idx = np.concatenate([np.arange(cols.start[k], cols.start[k] + cols.dims[k]) for k in used])
    nx = len(idx)
    scale = np.abs(H_ref).max()
    # columns the tracks do not reach are zero in the batch too
    untouched = np.setdiff1d(np.arange(cols.n), idx)
    assert np.abs(H[np.ix_(untouched, untouched)]).max(initial=0.0) == 0.0
    np.testing.assert_allclose(H[np.ix_(idx, idx)], H_ref[:nx, :nx], atol=1e-9 * scale)
    np.testing.assert_allclose(g[idx], g_ref[:nx], atol=1e-9 * np.abs(g_ref).max())
    H_ll = H_ref[nx:, nx:]
    assert np.abs(H_ll - np.diag(np.diag(H_ll))).max() == 0.0  # one scalar per track
    np.testing.assert_allclose(lin.h_l, np.diag(H_ll), rtol=1e-9)
    np.testing.assert_allclose(lin.g_l, g_ref[nx:], atol=1e-9 * np.abs(g_ref).max())
    U = np.zeros((len(lam_keys), cols.n))
    for i in range(len(lam_keys)):
        U[i, lin.u_cols[i, :lin.u_count[i]]] = lin.u_vals[i, :lin.u_count[i]]
    np.testing.assert_allclose(U[:, idx], H_ref[nx:, :nx], atol=1e-9 * scale)
    assert batch.error(v, cps) == pytest.approx(e_ref, rel=1e-10)


def test_track_accessors_read_the_tracks_set():
    win, batch, _ = _problem("rs", n_features=6)
    js = list(win.tracks)                              # the order _problem set them in
    lams = [inv_depth_key(j) for j in js]
    np.testing.assert_array_equal(batch.track(lams[0]).meas, window_track(win, js[0]).meas)
    replaced = window_track(win, js[1])
    batch.set_track(lams[0], replaced)
    assert batch.track(lams[0]) is replaced            # the object given, until replaced
    got = batch.tracks()
    assert list(got) == lams and got[lams[0]] is replaced   # first-set order, replacing keeps the place
    got.clear()
    assert len(batch) == len(lams)                     # a new dict: the batch is not changed through it
    assert batch.remove(lams[1]) and batch.track(lams[1]) is None and lams[1] not in batch.tracks()
    assert batch.subset([lams[0]]).track(lams[0]) is replaced


def test_observation_chi2_is_the_unrobust_cost():
    win, batch, v = _problem("rs")
    plain = batch.subset(batch.lam_keys())
    plain.robust = None
    window = FactorWindow(batch)
    window.values = v
    chi2 = window.observation_chi2()
    cps = window.control_points(v, window.columns())
    total = sum(float(x.sum()) for x in chi2.values())
    assert total == pytest.approx(2.0 * plain.error(v, cps), rel=1e-10)
    assert sorted(chi2) == batch.lam_keys()
    assert all(len(chi2[inv_depth_key(j)]) == len(win.tracks[j]) - 1 for j in win.tracks)


def test_outside_the_window_is_infeasible_then_raises():
    win, batch, v = _problem("rs")
    window = FactorWindow(batch)
    v.update(line_delay_key(), DEFAULT_KEYS.line_delay_value(0.05))  # 24 s of rolling shutter: far past the spline
    window.values = v
    cols = window.columns()
    cps = window.control_points(v, cols)
    assert batch.error(v, cps) > 1e10
    with pytest.raises(FactorSupportError):
        batch.linearize(v, cps, np.zeros((cols.n, cols.n)), np.zeros(cols.n))


def test_window_lm_reaches_gtsam_lm_optimum():
    win, batch, v = _problem("rs", n_features=20)
    truth = window_values(win)
    priors = []
    nR = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
    nP = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
    for k in range(win.spline.first_index, win.spline.last_index + 1):
        priors.append(gtsam.PriorFactorRot3(rot_key(k), truth.atRot3(rot_key(k)), nR))
        priors.append(gtsam.PriorFactorPoint3(pos_key(k), truth.atPoint3(pos_key(k)), nP))
    priors.append(line_delay_prior_factor(win.line_delay_s, 1e-5))
    window = FactorWindow(batch)
    window.values = gtsam.Values(v)
    for f in priors:
        window.add(f, "prior")
    e0, e1, _ = window.optimize(SolverConfig(max_iterations=100, relative_error_tol=1e-14, absolute_error_tol=0.0))
    assert e1 < e0
    g = gtsam.NonlinearFactorGraph()
    for f in priors + batch.factors(batch.lam_keys()):
        g.add(f)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(200)
    ref = gtsam.LevenbergMarquardtOptimizer(g, gtsam.Values(v), params).optimize()
    assert e1 == pytest.approx(g.error(ref), rel=1e-7)
    assert DEFAULT_KEYS.line_delay_s(window.values) == pytest.approx(DEFAULT_KEYS.line_delay_s(ref), abs=1e-10)
    for j in win.tracks:
        k = inv_depth_key(j)
        assert window.values.atDouble(k) == pytest.approx(ref.atDouble(k), rel=1e-6)


def test_marginalizing_tracks_equals_gtsam_elimination():
    """Dropping inverse depths (their tracks consumed) leaves the Schur complement gtsam's own
    elimination of the same CustomFactors gives, constant term included."""
    from gtsam_rsvio.estimator.window import ELIMINATION_PRIOR_SIGMA

    win, batch, v = _problem("rs", n_features=12)
    drop = batch.lam_keys()[:5]
    ref_graph = gtsam.NonlinearFactorGraph()
    for f in batch.factors(drop):
        ref_graph.add(f)
    linear = ref_graph.linearize(v)
    for k in drop:
        linear.add(gtsam.JacobianFactor(k, np.eye(1) / ELIMINATION_PRIOR_SIGMA["l"], np.zeros(1), gtsam.noiseModel.Unit.Create(1)))
    ordering = gtsam.Ordering()
    for k in drop:
        ordering.push_back(k)
    _, remaining = linear.eliminatePartialSequential(ordering)
    window = FactorWindow(batch)
    window.values = gtsam.Values(v)
    sep = window.marginalize(drop)
    assert all(k not in batch for k in drop) and len(batch) == 7
    prior = window.factors(lambda tag: tag == FactorWindow.PRIOR_TAG)
    assert len(prior) == 1 and sorted(prior[0].keys()) == sep
    ordering = gtsam.Ordering()
    for k in sep:
        ordering.push_back(k)
    A_ref = remaining.augmentedHessian(ordering)
    gf = gtsam.GaussianFactorGraph()
    gf.push_back(prior[0].linearize(window.values))
    A = gf.augmentedHessian(ordering)
    np.testing.assert_allclose(A, A_ref, atol=1e-8 * np.abs(A_ref).max())
