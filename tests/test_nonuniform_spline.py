"""The non-uniform cumulative cubic B-spline (issue 19 item 1): knots.py and kernels_nonuniform.py.

Reference values come from outside the code under test: the uniform kernel the project used before (``tests/uniform_kernel.py``)
and its constant ``MC`` (on uniform knots), scipy's B-spline (the basis and the positions on
non-uniform knots), central differences through ``retract`` (Jacobians) and in time (rates),
and continuity at the knots.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline

from gtsam_rsvio.errors import ConfigError, SplineRangeError
from gtsam_rsvio.trajectory import kernels
from gtsam_rsvio.trajectory import kernels_nonuniform as kn
from gtsam_rsvio.trajectory.knots import KnotLayout, blending_matrices, cumulative_basis
from gtsam_rsvio.trajectory.so3 import exp_np, log_np
from gtsam_rsvio.trajectory.spline import SplineEval, SplineLayout
import uniform_kernel
from numdiff import assert_jacobian, numerical_jacobian, rot_local, rot_retract

T_ORIGIN = 0.37
# clearly non-uniform spacings (s): ratios up to 4.7 between neighbours
SPACINGS = np.array([0.02, 0.05, 0.031, 0.08, 0.017, 0.06, 0.045, 0.025, 0.07, 0.038, 0.022])
STEPS = [1e-9, 1e-5, 0.3, 1.5, 2.5]  # rad between neighbouring rotation control points
FIELDS = ("R_W_B", "p_W_B", "v_W_B", "acc_W", "jerk_W", "omega_B", "alpha_B", "alpha_dot_B",
          "w_pos", "w_vel", "w_acc", "d_R_d_rot", "d_omega_d_rot", "d_alpha_d_rot")


def control_points(seed: int, step_rad: float, n: int):
    """Rotations whose neighbours differ by exactly ``step_rad``, positions N(0, 1)."""
    rng = np.random.default_rng(seed)
    R = [exp_np(rng.normal(size=3) * 2.0)]
    for _ in range(n - 1):
        axis = rng.normal(size=3)
        R.append(R[-1] @ exp_np(axis / np.linalg.norm(axis) * step_rad))
    return np.array(R), rng.normal(size=(n, 3))


def nonuniform_layout(n_cp: int) -> KnotLayout:
    """Knots -2 .. n_cp-1 (two more than the control points 0 .. n_cp-1) at SPACINGS."""
    knots = T_ORIGIN + np.concatenate([[0.0], np.cumsum(SPACINGS[: n_cp + 1])])
    return KnotLayout(knots, first_knot=-2)


def nu_eval(layout: KnotLayout, R, p, t, jac=False, alpha=True) -> SplineEval:
    """The non-uniform kernel at times t (control points 0 .. n-1, so local index = global)."""
    i, u, Mc, dt = layout.basis_at(t)
    D, Q = kernels.pair_deltas(R)
    return SplineEval.from_kernel(i, kn.evaluate(R, p, D, Q, i, u, Mc, dt, jac, alpha))


def nu_at(R, p, i, u, Mc, dt, jac=True, alpha=True) -> SplineEval:
    D, Q = kernels.pair_deltas(R)
    return SplineEval.from_kernel(i, kn.evaluate(R, p, D, Q, i, u, Mc, dt, jac, alpha))


# ---- (a) uniform knots: the uniform kernel's outputs ------------------------------------------

def test_uniform_knots_give_the_uniform_basis():
    Mc, dt = cumulative_basis(T_ORIGIN + np.arange(-2, 12) * 0.05)
    np.testing.assert_allclose(Mc, np.broadcast_to(kernels.MC, Mc.shape), rtol=0, atol=1e-14)
    np.testing.assert_allclose(dt, 0.05, rtol=1e-12)


def _both_kernels(dt_s: float, seed: int, step: float, rng_seed: int, want_jac: bool, want_alpha: bool):
    """(knot layout, R, p, t, uniform kernel's outputs, general kernel's outputs) on uniform
    knots of spacing ``dt_s``, 9 control points."""
    n = 9
    R, p = control_points(seed, step, n)
    ul = SplineLayout(dt_s, T_ORIGIN)
    kl = KnotLayout.uniform(dt_s, T_ORIGIN, -2, n - 1)
    t = np.random.default_rng(rng_seed).uniform(kl.t_min, kl.t_max, 40)
    i, u = ul.segment(t)
    D, Q = kernels.pair_deltas(R)
    ref = uniform_kernel.evaluate(R, p, D, Q, i, u, dt_s, want_jac, want_alpha)
    got = kn.evaluate(R, p, D, Q, i, u, *kl.basis(i), want_jac, want_alpha)
    return kl, R, p, t, ref, got


@pytest.mark.parametrize("step", STEPS)
@pytest.mark.parametrize("flags", [(True, True), (True, False), (False, False)])
def test_uniform_knots_reproduce_the_uniform_kernel(step, flags):
    """Every output equals the uniform kernel's to 1e-12 ABSOLUTE: dt = 1 s and rotation steps
    <= 2.5 rad keep all values (rates, Jacobians) of order 1, so 1e-12 is ~1e4 ulp of them; the
    only difference is the basis computed from knots instead of the constant MC (~1e-15)."""
    want_jac, want_alpha = flags
    kl, R, p, t, ref, got = _both_kernels(1.0, 3, step, 1, want_jac, want_alpha)
    assert max(np.abs(r).max() for r in ref) < 20.0       # "order 1" holds for this data
    for name, a, b in zip(FIELDS, got, ref):
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
    # and through the knot layout's own segment lookup
    got2 = nu_eval(kl, R, p, t, want_jac, want_alpha)
    for name, b in zip(FIELDS, ref):
        np.testing.assert_allclose(getattr(got2, name), b, rtol=0, atol=1e-12, err_msg=name)


def test_uniform_knots_reproduce_the_uniform_kernel_at_the_estimators_spacing():
    """dt = 0.05 s: rates scale as dt^-k (alpha_dot ~ 2.5 rad / dt^3 = 2e4), so 1e-12 is taken
    relative to each output's largest entry (the same ~1e4 ulp)."""
    _, _, _, _, ref, got = _both_kernels(0.05, 8, 1.5, 2, True, True)
    for name, a, b in zip(FIELDS, got, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()), err_msg=name)


# ---- (b) analytic Jacobians on non-uniform knots ---------------------------------------------

def _tol(*arrays):
    """Central differences with h = numdiff.STEP = 1e-6: truncation h^2 |f'''| / 6 ~ 2e-13 and
    rounding eps |f| / h ~ 2e-10 times the size of f and of its derivatives, so an absolute
    1e-6 x max(1, |f|, |J|) keeps >= 1e3 margin; a wrong term is O(|J|) off."""
    return 1e-6 * max(1.0, *(float(np.abs(a).max()) for a in arrays))


@pytest.mark.parametrize("step", STEPS)
def test_rotation_jacobians_match_retract_differences(step):
    n = 9
    R0, p = control_points(7, step, n)
    layout = nonuniform_layout(n)
    rng = np.random.default_rng(11)
    times = list(rng.uniform(layout.t_min, layout.t_max, 4)) + [float(layout.knot_time(3))]
    for t in times:
        ev = nu_eval(layout, R0, p, t, jac=True)
        i0 = int(ev.start_index[0])
        for k in range(4):
            j = i0 + k

            def with_cp(Rk, which):
                R = R0.copy()
                R[j] = Rk
                return getattr(nu_eval(layout, R, p, t), which)[0]

            num_R = numerical_jacobian(lambda X: with_cp(X, "R_W_B"), R0[j], rot_retract, 3, rot_local)
            assert_jacobian(ev.d_R_d_rot[0, k], num_R, f"dR/dR{k} step={step} t={t}", atol=_tol(num_R))
            num_w = numerical_jacobian(lambda X: with_cp(X, "omega_B"), R0[j], rot_retract, 3)
            assert_jacobian(ev.d_omega_d_rot[0, k], num_w, f"domega/dR{k} step={step} t={t}",
                            atol=_tol(num_w, ev.omega_B))
            num_a = numerical_jacobian(lambda X: with_cp(X, "alpha_B"), R0[j], rot_retract, 3)
            assert_jacobian(ev.d_alpha_d_rot[0, k], num_a, f"dalpha/dR{k} step={step} t={t}",
                            atol=_tol(num_a, ev.alpha_B))


def test_position_weights_are_the_jacobians():
    n = 9
    R, p0 = control_points(3, 0.5, n)
    layout = nonuniform_layout(n)
    rng = np.random.default_rng(5)
    for t in rng.uniform(layout.t_min, layout.t_max, 5):
        ev = nu_eval(layout, R, p0, t, jac=True)
        for k in range(4):
            j = int(ev.start_index[0]) + k
            for name, w in (("p_W_B", ev.w_pos), ("v_W_B", ev.w_vel), ("acc_W", ev.w_acc)):

                def f(pk):
                    p = p0.copy()
                    p[j] = pk
                    return getattr(nu_eval(layout, R, p, t), name)[0]

                num = numerical_jacobian(f, p0[j].copy(), lambda x, d: x + d, 3)
                assert_jacobian(w[0, k] * np.eye(3), num, f"{name}/dp{k}", atol=_tol(num, getattr(ev, name)))


# ---- (c) time derivatives on non-uniform knots ------------------------------------------------

@pytest.mark.parametrize("step", [1e-9, 0.3, 2.5])
def test_time_derivatives(step):
    n = 9
    R, p = control_points(21, step, n)
    layout = nonuniform_layout(n)
    rng = np.random.default_rng(2)
    h = 1e-7
    # times inside segments (u in [0.05, 0.95]; h is < 1e-3 of the shortest segment), so t +- h
    # stays on one cubic piece: jerk and alpha_dot jump at knots
    seg = rng.integers(layout.first_segment, layout.last_segment + 1, 8)
    times = [layout.knot_time(s) + rng.uniform(0.05, 0.95) * layout.duration(s)[0] for s in seg]
    for t in times:
        e0, ep, em = (nu_eval(layout, R, p, x) for x in (t, t + h, t - h))
        pairs = {"omega_B": ("R_W_B", (rot_local(e0.R_W_B[0], ep.R_W_B[0])
                                       - rot_local(e0.R_W_B[0], em.R_W_B[0])) / (2 * h))}
        for q, dq in (("p_W_B", "v_W_B"), ("v_W_B", "acc_W"), ("acc_W", "jerk_W"),
                      ("omega_B", "alpha_B"), ("alpha_B", "alpha_dot_B")):
            pairs[dq] = (q, (getattr(ep, q)[0] - getattr(em, q)[0]) / (2 * h))
        for name, (q, num) in pairs.items():
            ana = getattr(e0, name)[0]
            # rounding: ~1e-15 |q| / (2h) = 5e-9 |q|; truncation h^2/6 |q'''| with each time
            # derivative ~ |q| / (shortest segment 0.017 s): ~1e-11 |dq|. 1e-6 (max(1,|dq|) + |q|)
            # keeps a 200x margin on rounding; a missing term of dq is O(|dq|).
            qmag = 1.0 if q == "R_W_B" else float(np.abs(getattr(e0, q)).max())
            tol = 1e-6 * (max(1.0, float(np.abs(ana).max())) + qmag)
            assert np.abs(ana - num).max() < tol, (name, t, ana, num)


def _scipy_spline(layout: KnotLayout, coeffs):
    """scipy's B-spline with our control points: coefficient k <-> basis N_{k-3,4}, which needs
    knot k-3 (the one before the first held) and knot n (after the last): both lie outside the
    valid interval and do not change it, so any values below / above do."""
    t = layout.knots_s
    return BSpline(np.concatenate([[t[0] - 1.0], t, [t[-1] + 1.0]]), coeffs, 3, extrapolate=False)


def test_positions_and_rotation_match_scipy_bspline():
    n = 9
    R, p = control_points(4, 0.8, n)
    layout = nonuniform_layout(n)
    t = np.linspace(layout.t_min, layout.t_max - 1e-9, 157)
    ev = nu_eval(layout, R, p, t)
    ref = _scipy_spline(layout, p)
    for name, order in (("p_W_B", 0), ("v_W_B", 1), ("acc_W", 2), ("jerk_W", 3)):
        r = ref.derivative(order)(t) if order else ref(t)
        np.testing.assert_allclose(getattr(ev, name), r, rtol=0, atol=1e-10 * max(1.0, np.abs(r).max()),
                                   err_msg=name)
    # rotation: paper eq. 1 with lambda_j = sum_{k >= j} of scipy's basis values
    basis = _scipy_spline(layout, np.eye(n))(t)                       # (T, n)
    i, _ = layout.segment(t)
    for m in range(t.shape[0]):
        b = basis[m, i[m]:i[m] + 4]
        lam = np.cumsum(b[::-1])[::-1]
        Rm = R[i[m]].copy()
        for j in range(1, 4):
            Rm = Rm @ exp_np(lam[j] * log_np(R[i[m] + j - 1].T @ R[i[m] + j]))
        assert np.linalg.norm(log_np(Rm.T @ ev.R_W_B[m])) < 1e-12


# ---- (d) partition of unity and C2 continuity -----------------------------------------------

def _knots():
    return T_ORIGIN + np.concatenate([[0.0], np.cumsum(SPACINGS)])


def test_basis_partitions_unity_and_matches_scipy():
    knots = _knots()
    M, dt = blending_matrices(knots)
    np.testing.assert_allclose(M.sum(axis=1), np.broadcast_to([1.0, 0.0, 0.0, 0.0], (M.shape[0], 4)),
                               rtol=0, atol=1e-14)
    Mc, _ = cumulative_basis(knots)
    np.testing.assert_allclose(Mc[:, 0], np.broadcast_to([1.0, 0.0, 0.0, 0.0], (M.shape[0], 4)), atol=1e-14)
    np.testing.assert_allclose(dt, np.diff(knots)[2:-2], rtol=1e-15)
    # every basis function of every segment against scipy's (coefficients = unit vectors)
    layout = KnotLayout(knots)
    n_cp = knots.shape[0] - 2
    ref = _scipy_spline(layout, np.eye(n_cp))
    uu = np.linspace(0.0, 1.0 - 1e-12, 11)
    for s in range(M.shape[0]):
        ts = knots[s + 2] + uu * dt[s]
        mine = np.vander(uu, 4, increasing=True) @ M[s].T              # (11, 4)
        np.testing.assert_allclose(mine, ref(ts)[:, s:s + 4], rtol=0, atol=1e-14, err_msg=f"segment {s}")


def test_basis_is_c2_across_knots():
    """B_k on segment i at u = 1 equals B_{k-1} on segment i+1 at u = 0 (same control point),
    with first and second time derivatives (each by its own segment's duration); the third
    derivative jumps (shown, so the comparison can fail)."""
    M, dt = blending_matrices(_knots())
    D1 = np.diag([1.0, 2.0, 3.0], -1)             # d/du on coefficient vectors
    jumps = []
    for s in range(M.shape[0] - 1):
        a, b = M[s], M[s + 1]
        for order in range(4):
            end = a @ np.ones(4) / dt[s] ** order                          # u = 1
            start = b[:, 0] / dt[s + 1] ** order                           # u = 0
            scale = max(1.0, np.abs(end).max())
            diff = np.abs(end[1:] - start[:3]).max()
            if order < 3:
                assert diff < 1e-12 * scale, (s, order, end, start)
                assert abs(end[0]) < 1e-12 * scale and abs(start[3]) < 1e-12 * scale  # ending / starting
            else:
                jumps.append(diff / scale)
            a = a @ D1
            b = b @ D1
    assert max(jumps) > 1e-2


def test_spline_is_c2_across_knots():
    """Pose, velocity, acceleration, omega, alpha continuous at every knot (segment i at u = 1,
    i+1 at u = 0); tolerance 1e-12 x the quantity's size (rounding of one evaluation). Jerk and
    alpha_dot jump, which shows the two sides are evaluated differently."""
    n = 10
    R, p = control_points(6, 0.8, n)
    layout = nonuniform_layout(n)
    segs = np.arange(layout.first_segment, layout.last_segment)
    left = nu_at(R, p, segs, np.ones(segs.shape[0]), *layout.basis(segs))
    right = nu_at(R, p, segs + 1, np.zeros(segs.shape[0]), *layout.basis(segs + 1))
    for m in range(segs.shape[0]):
        assert np.linalg.norm(log_np(left.R_W_B[m].T @ right.R_W_B[m])) < 1e-12
    for name in ("p_W_B", "v_W_B", "acc_W", "omega_B", "alpha_B"):
        a, b = getattr(left, name), getattr(right, name)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max()), err_msg=name)
    for name in ("jerk_W", "alpha_dot_B"):
        a, b = getattr(left, name), getattr(right, name)
        assert np.abs(a - b).max() > 1e-3 * np.abs(a).max(), name


# ---- (e) the layout: segment lookup, range, validation ---------------------------------------

def test_segment_matches_spline_layout_on_uniform_knots():
    for dt, first_knot, last_knot in ((0.05, -2, 30), (0.03, 5, 40), (1.0, -2, 8)):
        ul = SplineLayout(dt, T_ORIGIN)
        kl = KnotLayout.uniform(dt, T_ORIGIN, first_knot, last_knot)
        rng = np.random.default_rng(0)
        mids = T_ORIGIN + (np.arange(kl.first_segment, kl.last_segment + 1) + 0.5) * dt
        # not at knots exactly: there the uniform layout's rounding may pick the previous
        # segment (next test)
        t = np.concatenate([rng.uniform(kl.t_min, kl.t_max, 200), mids, [kl.t_min + 1e-9]])
        i_k, u_k = kl.segment(t)
        i_u, u_u = ul.segment(t)
        assert i_k.dtype == np.int64
        np.testing.assert_array_equal(i_k, i_u)
        np.testing.assert_allclose(u_k, u_u, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(kl.first_cp(t), ul.first_cp(t))
        assert kl.t_min == pytest.approx(T_ORIGIN + (first_knot + 2) * dt, abs=1e-12)
        assert kl.t_max == pytest.approx(T_ORIGIN + (last_knot - 2) * dt, abs=1e-12)
        np.testing.assert_allclose(kl.duration(np.arange(kl.first_segment, kl.last_segment + 1)), dt, rtol=1e-9)


def test_at_a_knot_the_layout_starts_the_segment_and_the_pose_is_continuous():
    """At knot t_k exactly the knot layout says (k, 0); the uniform layout may round to
    (k-1, 1 - ulp). Either way the outputs agree (continuity), to the 1e-12 of (a)."""
    n = 12
    R, p = control_points(9, 0.7, n)
    ul = SplineLayout(1.0, T_ORIGIN)
    kl = KnotLayout.uniform(1.0, T_ORIGIN, -2, n - 1)
    t = np.asarray(kl.knot_time(np.arange(kl.first_segment, kl.last_segment + 1)))
    i_k, u_k = kl.segment(t)
    np.testing.assert_array_equal(i_k, np.arange(kl.first_segment, kl.last_segment + 1))
    np.testing.assert_array_equal(u_k, 0.0)
    i, u = ul.segment(t)
    D, Q = kernels.pair_deltas(R)
    ref = uniform_kernel.evaluate(R, p, D, Q, i, u, 1.0, False, True)
    got = nu_eval(kl, R, p, t, jac=False)
    for name in ("R_W_B", "p_W_B", "v_W_B", "acc_W", "omega_B", "alpha_B"):
        np.testing.assert_allclose(getattr(got, name), ref[FIELDS.index(name)], rtol=0, atol=1e-12, err_msg=name)


def test_times_outside_the_knots_raise_spline_range_error():
    kl = nonuniform_layout(8)
    for t in (kl.t_min - 1e-3, np.nextafter(kl.t_min, -np.inf), kl.t_max, kl.t_max + 1.0, float("nan")):
        with pytest.raises(SplineRangeError) as err:
            kl.segment(t)
        msg = str(err.value)
        assert repr(kl.t_min) in msg and repr(kl.t_max) in msg and repr(float(t)) in msg
        with pytest.raises(SplineRangeError):
            kl.first_cp([kl.t_min, t])
        with pytest.raises(SplineRangeError):
            kl.basis_at(t)
    i, u = kl.segment([kl.t_min, np.nextafter(kl.t_max, -np.inf)])    # start inclusive, end exclusive
    assert list(i) == [kl.first_segment, kl.last_segment] and u[0] == 0.0 and u[1] <= 1.0
    with pytest.raises(SplineRangeError):
        kl.basis([kl.last_segment + 1])
    with pytest.raises(SplineRangeError):
        kl.knot_time(kl.last_knot + 1)


@pytest.mark.parametrize("knots, what", [
    ([0.0, 0.1, 0.2, 0.2, 0.3, 0.4, 0.5], "strictly increasing"),
    ([0.0, 0.1, 0.3, 0.2, 0.4, 0.5, 0.6], "strictly increasing"),
    ([0.0, 0.1, 0.2, 0.3, 0.4], "at least 6"),
    ([0.0, 0.1, float("nan"), 0.3, 0.4, 0.5], "not finite"),
])
def test_bad_knots_raise_config_error(knots, what):
    with pytest.raises(ConfigError, match=what):
        KnotLayout(knots)
