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


# ---- Values-level checks (any key type, through gtsam's own retract) ---------------------------

def values_jacobian(f, values, key, step=STEP):
    """d f(values.retract(delta on ``key`` only)) / d delta at 0, central differences.

    ``f`` maps gtsam.Values to a vector. ``values.retract`` applies each type's own chart
    (Rot3 ``R Exp(d)``, Point3/double/ConstantBias additive), so this checks Jacobians in
    exactly the tangent gtsam's optimizers use. A partial VectorValues retracts only ``key``.
    """
    import gtsam

    dim = values.dims()[key]
    cols = []
    for c in range(dim):
        d = np.zeros(dim)
        d[c] = step
        vp = gtsam.VectorValues()
        vp.insert(key, d)
        vm = gtsam.VectorValues()
        vm.insert(key, -d)
        cols.append((np.asarray(f(values.retract(vp))) - np.asarray(f(values.retract(vm)))) / (2 * step))
    return np.stack(cols, axis=-1)


def check_factor_jacobians(factor, values, steps=None, rtol=TOL, atol_rel=TOL):
    """Every block of ``factor.linearize(values)`` against the numerical derivative of
    ``factor.whitenedError`` through retract, key by key.

    Valid for factors whose noise model is Gaussian (Unit, Isotropic, Diagonal, Gaussian): then
    the linearized A is exactly the whitened Jacobian. ``steps`` maps keys to a step other than
    STEP (time-like keys whose natural scale is far from 1, e.g. the line delay in s/row).
    Absolute tolerance ``atol_rel * max|J|`` of the block: central differences are accurate to
    ~1e-10 relative at these steps (module docstring), so 1e-6 leaves margin yet catches any
    wrong term. Returns the analytic blocks by key.
    """
    steps = steps or {}
    jf = factor.linearize(values)
    A, _ = jf.jacobian()
    dims = values.dims()
    col = 0
    blocks = {}
    for key in factor.keys():
        d = dims[key]
        Ja = A[:, col:col + d]
        col += d
        Jn = values_jacobian(lambda v: factor.whitenedError(v), values, key, steps.get(key, STEP))
        assert_jacobian(Ja, Jn, f"key {key}", atol=atol_rel * max(1.0, float(np.abs(Jn).max())), rtol=rtol)
        blocks[key] = Ja
    return blocks
