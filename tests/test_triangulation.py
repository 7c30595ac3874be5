"""The one triangulation (``estimator/landmarks.py``): the midpoint of the rays, the anchor's inverse
depth with its acceptance tests, and world points refined by Gauss-Newton (the initializer's SfM
and the diagnosis use these)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from gtsam_rsvio.estimator.landmarks import triangulate, triangulate_many, triangulate_points


def _views(rng, X_W, n, baseline_m, noise_norm=0.0):
    """``n`` cameras (world from camera ``R_W_C``, centres ``p_W_C``) within ``baseline_m`` of the
    origin looking roughly along +z, and the normalized coordinates of ``X_W`` in each."""
    R = Rotation.from_rotvec(rng.normal(0.0, 0.1, (n, 3))).as_matrix()
    c = rng.uniform(-baseline_m, baseline_m, (n, 3))
    p_C = np.einsum("nji,nj->ni", R, X_W - c)
    xy = p_C[:, :2] / p_C[:, 2:3] + rng.normal(0.0, noise_norm, (n, 2))
    return R, c, xy


def _reprojection(X, R, c, xy):
    p_C = np.einsum("nji,nj->ni", R, X - c)
    return (p_C[:, :2] / p_C[:, 2:3] - xy).ravel()


def test_exact_rays_give_the_point():
    """Noise-free rays meet at the point: midpoint and refined agree with it to rounding (1e-9 m
    at 5 m depth and 0.6 m baselines is a million times the float64 rounding of the sums)."""
    rng = np.random.default_rng(0)
    X = np.array([[0.4, -0.3, 5.0], [-1.0, 0.5, 8.0]])
    views = [_views(rng, x, 6, 0.3) for x in X]
    R, c, xy = (np.concatenate([v[i] for v in views]) for i in range(3))
    ptr = np.array([0, 6, 12])
    for it in (0, 5):
        np.testing.assert_allclose(triangulate_points(R, c, xy, ptr, gauss_newton_iterations=it), X, atol=1e-9)
    # the inverse depth in the anchor (first) camera of each landmark
    lam = triangulate_many(R, c, xy, ptr)
    z_anchor = [(R[a].T @ (x - c[a]))[2] for a, x in zip(ptr[:-1], X)]
    np.testing.assert_allclose(lam, 1.0 / np.array(z_anchor), rtol=1e-9)


def test_inverse_depth_is_the_midpoint_of_the_points_entry():
    """One implementation: with noise, the accepted inverse depth is 1 / z of the 0-iteration point
    in the anchor camera (the same midpoint; rtol 1e-12: only the frame change's rounding)."""
    rng = np.random.default_rng(1)
    R, c, xy = _views(rng, np.array([0.2, 0.1, 4.0]), 5, 0.3, noise_norm=1e-3)
    ptr = np.array([0, 5])
    X = triangulate_points(R, c, xy, ptr, gauss_newton_iterations=0)[0]
    lam = triangulate(R, c, xy)
    assert lam is not None
    np.testing.assert_allclose(lam, 1.0 / (R[0].T @ (X - c[0]))[2], rtol=1e-12)


def test_gauss_newton_reaches_the_least_squares_point():
    """With 1e-3 noise on the normalized plane (1 px at f = 1000 px) the refined point is the
    minimizer of the reprojection error (scipy's least squares from the true point, to 1e-6 m at
    4 m: five damped Gauss-Newton steps converge quadratically from the midpoint) and reprojects
    better than the midpoint."""
    rng = np.random.default_rng(2)
    X_true = np.array([0.5, -0.2, 4.0])
    R, c, xy = _views(rng, X_true, 8, 0.4, noise_norm=1e-3)
    ptr = np.array([0, 8])
    X_mid = triangulate_points(R, c, xy, ptr, gauss_newton_iterations=0)[0]
    X_gn = triangulate_points(R, c, xy, ptr)[0]
    X_ls = least_squares(_reprojection, X_true, args=(R, c, xy), xtol=1e-14, ftol=1e-14).x
    np.testing.assert_allclose(X_gn, X_ls, atol=1e-6)
    assert np.sum(_reprojection(X_gn, R, c, xy) ** 2) < np.sum(_reprojection(X_mid, R, c, xy) ** 2)


def test_unused_observations_are_ignored():
    """Observations with ``use`` False may hold anything (NaN poses: times off the spline)."""
    rng = np.random.default_rng(3)
    R, c, xy = _views(rng, np.array([0.0, 0.3, 6.0]), 6, 0.3, noise_norm=5e-4)
    ptr = np.array([0, 6])
    use = np.array([False, True, True, False, True, True])
    R_bad, c_bad, xy_bad = R.copy(), c.copy(), xy.copy()
    R_bad[~use], c_bad[~use], xy_bad[~use] = np.nan, np.nan, 7.0
    ref = triangulate_points(R[use], c[use], xy[use], np.array([0, 4]))
    np.testing.assert_array_equal(triangulate_points(R_bad, c_bad, xy_bad, ptr, use), ref)
    # fewer than two used rays: no point
    assert np.isnan(triangulate_points(R, c, xy, ptr, np.eye(6, dtype=bool)[0])).all()


def test_parallel_rays():
    """No baseline (a rotating camera): the inverse depth is rejected (parallax below
    ``min_parallax_rad``), the midpoint is undetermined (NaN), and the refined point still
    reprojects onto every observation (to 1e-9 on the normalized plane) at the far end of the
    start range along the first ray."""
    rng = np.random.default_rng(4)
    X = np.array([0.3, 0.2, 6.0])
    R, _, xy = _views(rng, X, 5, 0.0)
    c = np.zeros((5, 3))
    ptr = np.array([0, 5])
    assert np.isnan(triangulate_many(R, c, xy, ptr)[0])
    assert np.isnan(triangulate_points(R, c, xy, ptr, gauss_newton_iterations=0)).all()
    X_gn = triangulate_points(R, c, xy, ptr)[0]
    assert np.isfinite(X_gn).all()
    assert np.abs(_reprojection(X_gn, R, c, xy)).max() < 1e-9
