"""The zero-velocity prior (factors/zero_velocity.py): Jacobians, its residual is the spline's
velocity, and the window uses it at rest."""

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.factors import SplineLayout, spline_zero_velocity_factor
from gtsam_rsvio.factors.synthetic import wavy_spline
from gtsam_rsvio.trajectory.spline import SplitSpline
from numdiff import check_factor_jacobians


def _spline(seed=0, n=8):
    return wavy_spline(n, 0.05, seed, t_origin_s=0.1)


def test_the_residual_is_the_splines_velocity_and_the_jacobians_check():
    sp = _spline()
    layout = SplineLayout(sp.dt_s, sp.t_origin_s)
    v = gtsam.Values()
    sp.insert_into(v)
    for t in (sp.t_min + 0.013, sp.t_min + 0.1, sp.t_max - 1e-3):
        f = spline_zero_velocity_factor(layout, t, 0.01)
        # the spline's own velocity (SplitSpline.evaluate, not the factor's weights): to
        # rounding of O(1) values
        np.testing.assert_allclose(f.unwhitenedError(v), sp.evaluate(t).v_W_B[0], rtol=0, atol=1e-12)
        check_factor_jacobians(f, v)


def test_a_spline_at_rest_has_no_error():
    sp = _spline(1)
    p = np.tile([1.0, -2.0, 0.5], (sp.n, 1))
    sp = SplitSpline(sp.dt_s, sp.t_origin_s, sp.R_cp, p)
    v = gtsam.Values()
    sp.insert_into(v)
    f = spline_zero_velocity_factor(SplineLayout(sp.dt_s, sp.t_origin_s), sp.t_min + 0.07, 0.01)
    assert f.error(v) < 1e-24


def test_bad_sigma_is_refused():
    with pytest.raises(ConfigError, match="sigma"):
        spline_zero_velocity_factor(SplineLayout(0.05), 0.1, 0.0)
