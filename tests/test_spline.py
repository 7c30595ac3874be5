"""Spline maths: every Jacobian against numerical derivatives, and the spline's properties."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import SplineRangeError
from gtsam_rsvio.trajectory.so3 import exp_np, log_np
from gtsam_rsvio.trajectory.spline import SplitSpline
from numdiff import assert_jacobian, numerical_jacobian, rot_local, rot_retract

DT = 0.05


def random_spline(seed: int, step_rad: float, n: int = 8, dt: float = DT, first: int = 0) -> SplitSpline:
    """Control points whose neighbours differ by rotations of exactly ``step_rad``."""
    rng = np.random.default_rng(seed)
    R = [exp_np(rng.normal(size=3) * 2.0)]
    for _ in range(n - 1):
        axis = rng.normal(size=3)
        R.append(R[-1] @ exp_np(axis / np.linalg.norm(axis) * step_rad))
    p = rng.normal(size=(n, 3))
    return SplitSpline(dt, 0.37, np.array(R), p, first_index=first)


STEPS = [1e-9, 1e-5, 0.3, 1.5, 2.5]  # rad between neighbouring control points


def _times(sp: SplitSpline, rng, m=4):
    return rng.uniform(sp.t_min, sp.t_max, size=m)


def _scale(x):
    """Absolute tolerance follows the quantity's size (alpha at 2.5 rad per 50 ms is ~1e3)."""
    return 1e-6 * max(1.0, float(np.abs(x).max()))


@pytest.mark.parametrize("step", STEPS)
def test_rotation_jacobians_match_retract_differences(step):
    sp = random_spline(7, step)
    rng = np.random.default_rng(11)
    for t in _times(sp, rng):
        ev = sp.evaluate(t, jacobians=True, alpha=True)
        i0 = ev.start_index[0]
        for k in range(4):
            j = sp.local(i0 + k)

            def with_cp(Rk, which):
                R = sp.R_cp.copy()
                R[j] = Rk
                e = SplitSpline(sp.dt_s, sp.t_origin_s, R, sp.p_cp, sp.first_index).evaluate(
                    t, alpha=True
                )
                return getattr(e, which)[0]

            R0 = sp.R_cp[j]
            num_R = numerical_jacobian(lambda X: with_cp(X, "R_W_B"), R0, rot_retract, 3, rot_local)
            assert_jacobian(ev.d_R_d_rot[0, k], num_R, f"dR/dR{k} step={step}")
            num_w = numerical_jacobian(lambda X: with_cp(X, "omega_B"), R0, rot_retract, 3)
            assert_jacobian(ev.d_omega_d_rot[0, k], num_w, f"domega/dR{k}", atol=_scale(num_w))
            num_a = numerical_jacobian(lambda X: with_cp(X, "alpha_B"), R0, rot_retract, 3)
            assert_jacobian(ev.d_alpha_d_rot[0, k], num_a, f"dalpha/dR{k}", atol=_scale(num_a))


def test_position_weights_are_the_jacobians():
    sp = random_spline(3, 0.5)
    rng = np.random.default_rng(5)
    for t in _times(sp, rng):
        ev = sp.evaluate(t, jacobians=True)
        for k in range(4):
            j = sp.local(ev.start_index[0] + k)
            for name, w in (("p_W_B", ev.w_pos), ("v_W_B", ev.w_vel), ("acc_W", ev.w_acc)):

                def f(pk):
                    p = sp.p_cp.copy()
                    p[j] = pk
                    e = SplitSpline(sp.dt_s, sp.t_origin_s, sp.R_cp, p, sp.first_index).evaluate(t)
                    return getattr(e, name)[0]

                num = numerical_jacobian(f, sp.p_cp[j].copy(), lambda x, d: x + d, 3)
                assert_jacobian(w[0, k] * np.eye(3), num, f"{name}/dp{k}", atol=_scale(num))


@pytest.mark.parametrize("step", [1e-9, 0.3, 2.5])
def test_time_derivatives(step):
    sp = random_spline(21, step)
    rng = np.random.default_rng(2)
    h = 1e-7
    for t in _times(sp, rng):
        e0 = sp.evaluate(t, alpha=True)
        ep = sp.evaluate(t + h, alpha=True)
        em = sp.evaluate(t - h, alpha=True)
        pairs = {
            "omega_B": (rot_local(e0.R_W_B[0], ep.R_W_B[0]) - rot_local(e0.R_W_B[0], em.R_W_B[0])) / (2 * h),
        }
        for q, dq in (("p_W_B", "v_W_B"), ("v_W_B", "acc_W"), ("acc_W", "jerk_W"),
                      ("omega_B", "alpha_B"), ("alpha_B", "alpha_dot_B")):
            pairs[dq] = (getattr(ep, q)[0] - getattr(em, q)[0]) / (2 * h)
        for name, num in pairs.items():
            ana = getattr(e0, name)[0]
            # central difference in time: error ~ h^2 |d3/dt3| ~ 1e-14 * (rates up to 1e6) + rounding
            # eps |q| / h ~ 1e-9 |q|; 1e-5 relative to the largest rate covers both.
            tol = 1e-5 * max(1.0, np.abs(ana).max(), np.abs(getattr(e0, name)).max())
            assert np.abs(ana - num).max() < tol, (name, ana, num)


def test_equal_control_points_give_constant_pose_and_zero_rates():
    R = exp_np(np.array([0.3, -1.2, 2.0]))
    p = np.array([1.0, -2.0, 3.0])
    sp = SplitSpline(DT, 0.0, np.tile(R, (6, 1, 1)), np.tile(p, (6, 1)))
    ev = sp.evaluate(np.linspace(sp.t_min, sp.t_max - 1e-9, 50), alpha=True)
    np.testing.assert_allclose(ev.R_W_B, np.broadcast_to(R, ev.R_W_B.shape), atol=1e-14)
    np.testing.assert_allclose(ev.p_W_B, np.broadcast_to(p, ev.p_W_B.shape), atol=1e-14)
    for name in ("v_W_B", "acc_W", "jerk_W", "omega_B", "alpha_B", "alpha_dot_B"):
        # rounding in the basis sums of O(1) coordinates, divided by dt^k (dt^3 = 1.25e-4)
        assert np.abs(getattr(ev, name)).max() < 1e-9, name


def test_collinear_equally_spaced_positions_give_constant_velocity():
    v = np.array([0.4, -1.1, 2.5])
    p = np.array([k * DT * v for k in range(7)]) + 1.0
    sp = SplitSpline(DT, 0.0, np.tile(np.eye(3), (7, 1, 1)), p)
    ev = sp.evaluate(np.linspace(sp.t_min, sp.t_max - 1e-9, 40))
    np.testing.assert_allclose(ev.v_W_B, np.broadcast_to(v, ev.v_W_B.shape), atol=1e-12)
    assert np.abs(ev.acc_W).max() < 1e-9


def test_integrating_rates_reproduces_pose():
    sp = random_spline(5, 0.4, n=9)
    t = np.linspace(sp.t_min, sp.t_max - 1e-9, 20001)
    ev = sp.evaluate(t)
    h = t[1] - t[0]
    # rotation: midpoint rule on omega_B, error O(h^2) per step -> ~1e-7 rad over the run
    R = ev.R_W_B[0].copy()
    for k in range(len(t) - 1):
        R = R @ exp_np(0.5 * (ev.omega_B[k] + ev.omega_B[k + 1]) * h)
    assert np.linalg.norm(log_np(R.T @ ev.R_W_B[-1])) < 1e-5
    # position: trapezoid on acc then on v (cumulative), error O(h^2)
    v = ev.v_W_B[0] + np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (ev.acc_W[1:] + ev.acc_W[:-1]) * h, axis=0)])
    p = ev.p_W_B[0] + np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (v[1:] + v[:-1]) * h, axis=0)])
    np.testing.assert_allclose(v, ev.v_W_B, atol=1e-5)
    np.testing.assert_allclose(p, ev.p_W_B, atol=1e-6)


def test_vectorized_equals_scalar():
    sp = random_spline(9, 1.0)
    t = np.random.default_rng(0).uniform(sp.t_min, sp.t_max, 30)
    ev = sp.evaluate(t, jacobians=True, alpha=True)
    for n, tn in enumerate(t):
        e1 = sp.evaluate(float(tn), jacobians=True, alpha=True)
        for field in ev.__dataclass_fields__:
            np.testing.assert_allclose(getattr(e1, field)[0], getattr(ev, field)[n], atol=1e-12, rtol=0)


def test_positions_match_gtsam_cumulative_spline():
    # gtsam's Pose3 spline couples rotation and translation, so it equals the split spline
    # only with constant rotation; density = knots per second, padFront aligns the time origins
    # (established by sampling both, see the facts note).
    rng = np.random.default_rng(4)
    n = 9
    P = rng.normal(size=(n, 3))
    g = gtsam.CumulativeSplineTrajectoryPose3(1.0 / DT, True)
    for k in range(n):
        g.addControlPoint(gtsam.Pose3(gtsam.Rot3(), P[k]))
    sp = SplitSpline(DT, 0.0, np.tile(np.eye(3), (n, 1, 1)), P)
    for t in np.linspace(sp.t_min, sp.t_max - 1e-6, 17):
        np.testing.assert_allclose(sp.evaluate(t).p_W_B[0], g.sampleTrajectory(t).translation(), atol=1e-9)


def test_single_axis_rotation_matches_gtsam_cumulative_spline():
    n = 9
    angles = np.cumsum(np.random.default_rng(8).uniform(-0.8, 0.8, n))
    axis = np.array([0.2, -0.5, 0.8]) / np.linalg.norm([0.2, -0.5, 0.8])
    R = np.array([exp_np(axis * a) for a in angles])
    g = gtsam.CumulativeSplineTrajectoryRot3(1.0 / DT, True)
    for k in range(n):
        g.addControlPoint(gtsam.Rot3(R[k]))
    sp = SplitSpline(DT, 0.0, R, np.zeros((n, 3)))
    for t in np.linspace(sp.t_min, sp.t_max - 1e-6, 17):
        np.testing.assert_allclose(sp.evaluate(t).R_W_B[0], g.sampleTrajectory(t).matrix(), atol=1e-9)


def test_out_of_range_time_names_time_and_interval():
    sp = random_spline(1, 0.2, n=6)
    for t in (sp.t_min - 1e-3, sp.t_max, sp.t_max + 1.0, float("nan")):
        with pytest.raises(SplineRangeError) as err:
            sp.evaluate(t)
        msg = str(err.value)
        assert repr(sp.t_min) in msg and repr(sp.t_max) in msg
        assert repr(float(t)) in msg
    # the start is inclusive
    sp.evaluate(sp.t_min)


def test_bookkeeping_extend_drop_values_roundtrip():
    sp = random_spline(2, 0.3, n=6, first=10)
    assert (sp.first_index, sp.last_index) == (10, 15)
    t_end = sp.t_max + 0.12
    added = sp.extend_to(t_end)
    assert added == [16, 17, 18]
    sp.evaluate(t_end)  # now valid
    np.testing.assert_array_equal(sp.R_cp[-1], sp.R_cp[-4])  # copy-last fallback
    assert list(sp.indices_touched(sp.t_min, sp.t_min + 1e-9)) == [10, 11, 12, 13]
    t_mid = sp.knot_time(12) + 0.3 * DT
    assert list(sp.indices_touched(t_mid, sp.knot_time(13) + 0.1 * DT)) == list(range(12, 17))

    values = gtsam.Values()
    sp.insert_into(values)
    other = SplitSpline.from_values(values, sp.dt_s, sp.t_origin_s, 10, 18)
    t = np.linspace(sp.t_min, sp.t_max - 1e-9, 11)
    np.testing.assert_allclose(other.evaluate(t).R_W_B, sp.evaluate(t).R_W_B, atol=1e-12)
    np.testing.assert_allclose(other.evaluate(t).p_W_B, sp.evaluate(t).p_W_B, atol=1e-12)

    before = sp.evaluate(sp.knot_time(14) + 0.5 * DT)
    sp.drop_front(12)
    assert sp.first_index == 12 and sp.t_min == pytest.approx(sp.knot_time(12))
    after = sp.evaluate(sp.knot_time(14) + 0.5 * DT)
    np.testing.assert_allclose(after.R_W_B, before.R_W_B, atol=1e-14)
    assert after.start_index[0] == before.start_index[0] == 14
    with pytest.raises(SplineRangeError):
        sp.evaluate(sp.knot_time(11.5))
    with pytest.raises(Exception, match="leave"):
        sp.drop_front(sp.last_index - 1)


def test_predictor_sees_extended_spline():
    sp = random_spline(2, 0.3, n=5)
    seen = []

    def predictor(spline, k):
        seen.append((k, spline.last_index))
        return exp_np(np.array([0.0, 0.0, 0.1 * k])), np.array([k, 0.0, 0.0])

    sp.extend_to(sp.t_max + 2.5 * DT, predictor)
    assert seen == [(5, 4), (6, 5), (7, 6)]
    np.testing.assert_allclose(sp.p_cp[-1], [7.0, 0.0, 0.0])


def test_a_time_an_ulp_below_t_max_is_in_the_last_segment():
    """The valid interval is [t_min, t_max) in time. On uniform knots floor((t - t0) / dt) can
    round a time just below t_max up to the segment after the last (here t0 = 0.3 s, 0.03 s
    knots, t_max = t0 + 17 dt: the precondition is asserted): it belongs to the last segment
    (u just below 1), with the pose continuous there."""
    from gtsam_rsvio.factors.synthetic import wavy_spline

    sp = wavy_spline(20, 0.03, seed=1, t_origin_s=0.3)
    t = np.nextafter(sp.t_max, -np.inf)
    assert math.floor((t - 0.3) / 0.03) == sp.last_index - 2          # one past the last segment
    i, u = sp.segment(t)
    assert i[0] == sp.last_index - 3 and 0.999 < u[0] <= 1.0
    np.testing.assert_allclose(sp.evaluate(t).p_W_B, sp.evaluate(sp.t_max - 1e-9).p_W_B, atol=1e-6)
