"""Marginalization: the window's prior equals the corresponding block of the full batch problem."""

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig
from gtsam_rsvio.keys import pos_key, rot_key


def _chain_problem(n=8, seed=0):
    """Rot3 + Point3 chain: nonlinear rotation betweens, position betweens, sparse absolute rotations."""
    rng = np.random.default_rng(seed)
    truth = [gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3) * 0.5), rng.normal(size=3)) for _ in range(n)]
    factors = []
    nR = gtsam.noiseModel.Isotropic.Sigma(3, 0.05)
    nP = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    factors.append(gtsam.PriorFactorRot3(rot_key(0), truth[0].rotation(), nR))
    factors.append(gtsam.PriorFactorPoint3(pos_key(0), truth[0].translation(), nP))
    for k in range(n - 1):
        dR = truth[k].rotation().between(truth[k + 1].rotation()).retract(rng.normal(size=3) * 0.02)
        factors.append(gtsam.BetweenFactorRot3(rot_key(k), rot_key(k + 1), dR, nR))
        dp = truth[k + 1].translation() - truth[k].translation() + rng.normal(size=3) * 0.05
        factors.append(gtsam.BetweenFactorPoint3(pos_key(k), pos_key(k + 1), dp, nP))
    for k in range(0, n, 3):
        factors.append(gtsam.PriorFactorRot3(rot_key(k), truth[k].rotation().retract(rng.normal(size=3) * 0.05), nR))
    init = gtsam.Values()
    for k in range(n):
        init.insert(rot_key(k), truth[k].rotation().retract(rng.normal(size=3) * 0.1))
        init.insert(pos_key(k), truth[k].translation() + rng.normal(size=3) * 0.2)
    return factors, init


def _batch(factors, init):
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(200)
    result = gtsam.LevenbergMarquardtOptimizer(g, init, params).optimize()
    return g, result


def test_marginal_prior_equals_batch_marginal_information():
    factors, init = _chain_problem()
    g, x_star = _batch(factors, init)
    window = FactorWindow()
    window.values = gtsam.Values(x_star)
    for f in factors:
        window.add(f, "f")
    drop = [rot_key(0), pos_key(0), rot_key(1), pos_key(1)]
    sep = window.marginalize(drop)
    assert set(sep) == {rot_key(2), pos_key(2)}
    assert all(not window.values.exists(k) for k in drop)
    # the remaining problem (prior + other factors) has the same marginal covariance on the kept
    # keys as the full batch problem linearized at the same point: Schur-complement algebra,
    # exact but for the weak prior (sqrt-information 1e-2) put on each eliminated key, which
    # shifts the result by ~1e-4 / I relative; the least-constrained kept key here has
    # I ~ 33 (covariance 0.03), so up to 3e-6, measured 1.7e-6: 1e-5 bounds it
    kept = [rot_key(k) for k in range(2, 8)] + [pos_key(k) for k in range(2, 8)]
    full = gtsam.Marginals(g, x_star)
    reduced = gtsam.Marginals(window.graph(), window.values)
    for k in kept:
        np.testing.assert_allclose(reduced.marginalCovariance(k), full.marginalCovariance(k), rtol=1e-5, atol=1e-12)
    # and the solution does not move: the prior was linearized at the optimum
    window.optimize(SolverConfig(max_iterations=50, relative_error_tol=1e-14, absolute_error_tol=0.0))
    for k in range(2, 8):
        np.testing.assert_allclose(window.values.atPoint3(pos_key(k)), x_star.atPoint3(pos_key(k)), atol=1e-8)
        np.testing.assert_allclose(
            gtsam.Rot3.Logmap(window.values.atRot3(rot_key(k)).between(x_star.atRot3(rot_key(k)))), 0, atol=1e-8)


def test_sequential_marginalization_tracks_batch_solution():
    """Marginalizing away from the optimum too (sliding along the chain) stays near the batch answer."""
    factors, init = _chain_problem(n=10, seed=3)
    g, x_star = _batch(factors, init)
    window = FactorWindow()
    window.values = gtsam.Values(init)
    for f in factors:
        window.add(f, "f")
    window.optimize(SolverConfig(max_iterations=50))
    for k in range(4):
        window.marginalize([rot_key(k), pos_key(k)])
        window.optimize(SolverConfig(max_iterations=50))
    # every marginalization happened at the window optimum, which equals the batch optimum for
    # the remaining keys up to the solver tolerance; 1e-6 m / rad bounds the LM stopping error
    for k in range(4, 10):
        np.testing.assert_allclose(window.values.atPoint3(pos_key(k)), x_star.atPoint3(pos_key(k)), atol=1e-6)


def test_tags_remove_and_errors():
    factors, init = _chain_problem(n=4)
    window = FactorWindow()
    window.values = gtsam.Values(init)
    for i, f in enumerate(factors):
        window.add(f, ("between", i) if i >= 2 else ("prior", i))
    n = len(window.factors())
    assert window.remove(lambda tag: tag[0] == "between" and tag[1] == 2) == 1
    assert len(window.factors()) == n - 1
    with pytest.raises(EstimationError, match="not in the window"):
        window.marginalize([rot_key(99)])


def test_untouched_keys_just_leave():
    factors, init = _chain_problem(n=4)
    window = FactorWindow()
    window.values = gtsam.Values(init)
    window.values.insert(rot_key(50), gtsam.Rot3())
    for f in factors:
        window.add(f, "f")
    assert window.marginalize([rot_key(50)]) == []
    assert not window.values.exists(rot_key(50))
    assert len(window.factors()) == len(factors)


def _point_chain(n=8, seed=3):
    """Point3 chain with priors and betweens: linear factors, so the linearization point is moot."""
    rng = np.random.default_rng(seed)
    truth = rng.normal(size=(n, 3))
    nP = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    f = [gtsam.PriorFactorPoint3(pos_key(0), truth[0], nP)]
    for k in range(n - 1):
        f.append(gtsam.BetweenFactorPoint3(pos_key(k), pos_key(k + 1), truth[k + 1] - truth[k] + rng.normal(size=3) * 0.05, nP))
    for k in range(0, n, 2):
        f.append(gtsam.PriorFactorPoint3(pos_key(k), truth[k] + rng.normal(size=3) * 0.1, nP))
    init = gtsam.Values()
    for k in range(n):
        init.insert(pos_key(k), truth[k] + rng.normal(size=3) * 0.3)
    return f, init


@pytest.mark.parametrize("fej", [False, True])
def test_first_estimates_fix_the_separator_linearization_point(fej):
    """With first estimates, a prior's keys are linearized at the value they had when they
    entered it (d0 carries the move since); on linear factors that changes nothing, so both
    settings must reach the same solution after marginalizing."""
    factors, init = _point_chain()
    out = {}
    for flag in (False, fej):
        w = FactorWindow(first_estimates=flag)
        w.values = gtsam.Values(init)
        for f in factors:
            w.add(f, "f")
        w.optimize(SolverConfig(max_iterations=20))
        sep = w.marginalize([pos_key(0), pos_key(1)])
        x_bar = w.values.atPoint3(sep[0])
        w.values.update(sep[0], x_bar + np.array([0.3, -0.2, 0.1]))  # move the separator key
        if flag:
            lp, d0 = w.linearization_point(w.columns())
            np.testing.assert_allclose(lp.atPoint3(sep[0]), x_bar)
            np.testing.assert_allclose(d0[:3], [0.3, -0.2, 0.1])
        w.optimize(SolverConfig(max_iterations=50, relative_error_tol=1e-14, absolute_error_tol=0.0))
        out[flag] = np.array([w.values.atPoint3(pos_key(k)) for k in range(2, 8)])
    np.testing.assert_allclose(out[fej], out[False], atol=1e-9)


def test_process_noise_raises_the_kept_keys_marginal_variance_by_exactly_q():
    """``marginalize(process_noise={key: q})``: the remaining problem's covariance is the one
    without it plus q on that key alone (the offset's random walk). Scalar keys: a0 is dropped,
    x (first separator column) and o (second) kept, so a wrong column would raise x's variance
    instead; the prior is all that remains on them, so its covariance is theirs. Linear factors:
    exact up to rounding (1e-9)."""
    from gtsam_rsvio.keys import time_offset_key

    a0, x, o = pos_key(900), rot_key(900), time_offset_key()
    n = gtsam.noiseModel.Isotropic.Sigma(1, 0.3)
    factors = [gtsam.PriorFactorDouble(a0, 1.0, n), gtsam.BetweenFactorDouble(a0, x, 0.5, n),
               gtsam.BetweenFactorDouble(a0, o, -0.2, n)]
    values = gtsam.Values()
    for k, v in ((a0, 1.0), (x, 1.5), (o, 0.8)):
        values.insert(k, v)

    def marginals(q):
        w = FactorWindow()
        w.values = gtsam.Values(values)
        for f in factors:
            w.add(f, "f")
        w.marginalize([a0], process_noise=None if q is None else {o: q})
        m = gtsam.Marginals(w.graph(), w.values)
        return m.marginalCovariance(x)[0, 0], m.marginalCovariance(o)[0, 0], m.jointMarginalCovariance([x, o]).at(x, o)[0, 0]

    vx, vo, cxo = marginals(None)
    q = 0.05
    vx2, vo2, cxo2 = marginals(q)
    assert vo2 == pytest.approx(vo + q, rel=1e-9)
    assert vx2 == pytest.approx(vx, rel=1e-9) and cxo2 == pytest.approx(cxo, rel=1e-9)
