"""The one numerical-derivative checker of the test suite.

Perturbs through the manifold's ``retract`` (right perturbation, as gtsam: Rot3 ``R Exp(d)``,
Pose3 ``T Exp(xi)``, vectors additive) with central differences, and compares with the analytic
Jacobian, printing both matrices on failure.

Tolerance: a central difference with step h has truncation error ~ h^2 |f'''| / 6 and rounding
error ~ eps |f| / h; with h = 1e-6 both are ~1e-10 relative for the O(1)-scaled quantities we
test, so ``atol = rtol = 1e-6`` leaves four orders of margin while catching any wrong term
(a wrong term is O(1) or at least O(h^0) off).
"""

from __future__ import annotations

import numpy as np

STEP = 1e-6
TOL = 1e-6


def numerical_jacobian(f, x0, retract, dim, local=None, step=STEP):
    """d f(retract(x0, d)) / d d at d = 0, by central differences.

    ``f`` returns a vector, or a 3x3 rotation matrix when ``local`` is given: then the output
    difference is taken in the right tangent, ``local(f0, f1) = Log(f0^T f1)``.
    """
    f0 = np.asarray(f(x0), dtype=float)
    cols = []
    for k in range(dim):
        d = np.zeros(dim)
        d[k] = step
        fp = np.asarray(f(retract(x0, d)), dtype=float)
        fm = np.asarray(f(retract(x0, -d)), dtype=float)
        if local is None:
            cols.append((fp - fm).ravel() / (2 * step))
        else:
            cols.append((local(f0, fp) - local(f0, fm)) / (2 * step))
    return np.stack(cols, axis=-1)


def assert_jacobian(analytic, numeric, name="", atol=TOL, rtol=TOL):
    analytic = np.asarray(analytic, dtype=float)
    numeric = np.asarray(numeric, dtype=float)
    assert analytic.shape == numeric.shape, f"{name}: shape {analytic.shape} vs {numeric.shape}"
    err = np.abs(analytic - numeric)
    bound = atol + rtol * np.abs(numeric)
    if not (err <= bound).all():
        np.set_printoptions(precision=6, suppress=True, linewidth=150)
        raise AssertionError(
            f"Jacobian {name} mismatch (max abs err {err.max():.3e}):\n"
            f"analytic:\n{analytic}\nnumeric:\n{numeric}"
        )


def rot_retract(R, d):
    from gtsam_rsvio.trajectory.so3 import exp_np

    return R @ exp_np(d)


def rot_local(R0, R1):
    from gtsam_rsvio.trajectory.so3 import log_np

    return log_np(R0.T @ R1)
