"""The spline-pose gauge prior: Jacobians and its zero at the reference."""

import gtsam
import numpy as np

from gtsam_rsvio.factors.base import SplineLayout
from gtsam_rsvio.factors.gauge import spline_gauge_prior_factor
from gtsam_rsvio.trajectory.so3 import exp_np
from gtsam_rsvio.trajectory.spline import SplitSpline
from numdiff import check_factor_jacobians


def _spline(seed=0, n=8):
    rng = np.random.default_rng(seed)
    R = [exp_np(rng.normal(size=3))]
    for _ in range(n - 1):
        R.append(R[-1] @ exp_np(rng.normal(size=3) * 0.4))
    return SplitSpline(0.05, 0.1, np.array(R), rng.normal(size=(n, 3)))


def test_gauge_prior_jacobians_and_zero():
    sp = _spline()
    layout = SplineLayout(sp.dt_s, sp.t_origin_s)
    for t in (sp.t_min + 0.013, sp.t_min + 0.1, sp.t_max - 1e-3):
        ev = sp.evaluate(t)
        f = spline_gauge_prior_factor(layout, t, ev.R_W_B[0], ev.p_W_B[0])
        v = gtsam.Values()
        sp.insert_into(v)
        assert f.error(v) < 1e-20  # zero at its own reference
        # moved away from the reference so the yaw Jacobian is exercised off zero
        rng = np.random.default_rng(1)
        f2 = spline_gauge_prior_factor(layout, t, ev.R_W_B[0] @ exp_np(rng.normal(size=3) * 0.3),
                                       ev.p_W_B[0] + 0.1)
        check_factor_jacobians(f2, v)


def test_gauge_prior_ignores_roll_pitch():
    sp = _spline(2)
    layout = SplineLayout(sp.dt_s, sp.t_origin_s)
    t = sp.t_min + 0.07
    ev = sp.evaluate(t)
    v = gtsam.Values()
    sp.insert_into(v)
    # a reference that differs only by a world-x rotation (roll about W x): no yaw error
    R_ref = exp_np(np.array([0.2, 0.0, 0.0])) @ ev.R_W_B[0]
    f = spline_gauge_prior_factor(layout, t, R_ref, ev.p_W_B[0])
    e = f.unwhitenedError(v)
    assert abs(e[3]) < 1e-12
    R_yaw = exp_np(np.array([0.0, 0.0, 0.2])) @ ev.R_W_B[0]
    e = spline_gauge_prior_factor(layout, t, R_yaw, ev.p_W_B[0]).unwhitenedError(v)
    assert abs(abs(e[3]) - 0.2) < 1e-12
