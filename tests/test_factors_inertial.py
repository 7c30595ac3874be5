"""Inertial factors (paper eq. 10-12) and priors: zero at the truth, Jacobians through retract,
noise discretisation, grouping, preintegration convergence and first-order bias correction.

Tolerances:
- spline IMU at the truth: the samples are the spline's own omega_B and R^T (acc_W - g_W), so
  the residual is float64 rounding of ~10 m/s^2 quantities: 1e-12 leaves margin.
- Jacobians: numdiff.check_factor_jacobians (rtol 1e-6, atol 1e-6 of the block's scale).
- preintegration at the truth is not exact: gtsam integrates each piece's (midpoint-interpolated)
  measurement with the rotation at the start of its interval, a first-order scheme (error
  ~ 0.5 |omega| |a| h T). The test
  checks the first-order convergence (error halves when h halves, ratio in [1.6, 2.4]) and
  the bound at h = 1/3200 s implied by that model, 0.5 * max|omega| * max|f| * h * T.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError, FactorShapeError
from gtsam_rsvio.factors import (
    FactorSupportError,
    ImuNoise,
    SplineLayout,
    bias_random_walk_factor,
    gauge_prior_factors,
    line_delay_bounds_factor,
    line_delay_prior_factor,
    make_factor,
    preintegrate,
    spline_imu_factor,
    spline_imu_factors,
    spline_preintegration_factor,
)
from gtsam_rsvio.factors.synthetic import imu_from_spline, wavy_spline
from gtsam_rsvio.keys import DEFAULT_KEYS, bias_key, line_delay_key, pos_key, rot_key
from numdiff import check_factor_jacobians

NOISE = ImuNoise(gyroscope_noise_density=1.7e-4, accelerometer_noise_density=2e-3, gyroscope_random_walk=1.9e-5,
                 accelerometer_random_walk=3e-3, rate_hz=200.0)  # EuRoC ADIS16448 figures
B_A = np.array([0.1, -0.2, 0.05])
B_G = np.array([0.01, 0.02, -0.01])


@pytest.fixture(scope="module")
def spline():
    return wavy_spline(20, 0.05, seed=3, rot_amp_rad=0.8, pos_amp_m=0.6, freq_hz=1.5)


def _layout(sp):
    return SplineLayout(sp.dt_s, sp.t_origin_s)


def _values(sp, n_bias=4):
    v = gtsam.Values()
    sp.insert_into(v)
    for k in range(n_bias):
        v.insert(bias_key(k), gtsam.imuBias.ConstantBias(B_A, B_G))
    return v


def _perturbed(v, seed, scale=0.05):
    rng = np.random.default_rng(seed)
    d = gtsam.VectorValues()
    for k, n in v.dims().items():
        d.insert(k, rng.normal(size=n) * scale)
    return v.retract(d)


def test_noise_discretisation():
    assert NOISE.gyro_sigma_discrete == pytest.approx(1.7e-4 / math.sqrt(1 / 200.0))
    assert NOISE.acc_sigma_discrete == pytest.approx(2e-3 * math.sqrt(200.0))
    np.testing.assert_allclose(NOISE.bias_walk_sigmas(0.05),
                               [3e-3 * math.sqrt(0.05)] * 3 + [1.9e-5 * math.sqrt(0.05)] * 3)
    with pytest.raises(ConfigError):
        ImuNoise(0.0, 1, 1, 1, 200)


def test_spline_imu_zero_at_truth_grouping_and_noise(spline):
    layout = _layout(spline)
    frames = [0.1, 0.2, 0.3, 0.4]
    t = np.arange(0.1, 0.5, 0.005)
    imu = imu_from_spline(spline, t, B_A, B_G)
    fs = spline_imu_factors(layout, imu.t_s, imu.gyro, imu.acc, frames,
                            [bias_key(k) for k in range(4)], NOISE, validate=True)
    v = _values(spline)
    # every sample used exactly once; groups never mix segments or biases
    assert sum(f.dim() for f in fs) == 6 * len(t)
    # 0.1..0.5 s: 8 segments, bias changes on segment boundaries (0.1 s = 2 knots): 8 groups
    assert len(fs) == 8
    for f in fs:
        assert np.abs(f.unwhitenedError(v)).max() < 1e-12
        sig = 1.0 / np.diag(f.noiseModel().R())
        np.testing.assert_allclose(sig[:6], [NOISE.gyro_sigma_discrete] * 3 + [NOISE.acc_sigma_discrete] * 3)
    # a wrong bias is seen with the right sign and size
    v.update(bias_key(0), gtsam.imuBias.ConstantBias(B_A + [0.01, 0, 0], B_G))
    e0 = fs[0].unwhitenedError(v).reshape(-1, 6)
    np.testing.assert_allclose(e0[:, 3], 0.01, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spline_imu_jacobians(spline, seed):
    layout = _layout(spline)
    t = np.sort(np.random.default_rng(seed).uniform(0.2, 0.25, 9))  # one segment, random times
    imu = imu_from_spline(spline, t, B_A, B_G)
    f = spline_imu_factor(layout, imu.t_s, imu.gyro, imu.acc, bias_key(1), NOISE, validate=True)
    check_factor_jacobians(f, _perturbed(_values(spline), seed))


@pytest.mark.parametrize("seed", [0, 1])
def test_spline_imu_with_intrinsics_jacobians_and_model(spline, seed):
    """Sensor matrices: Jacobians through retract (the Vector key is additive), and the model:
    measurements made with (I + E) are explained exactly when the key holds E."""
    from gtsam_rsvio.keys import imu_intrinsics_key

    rng = np.random.default_rng(seed)
    E_g, E_a = rng.normal(size=(3, 3)) * 5e-3, rng.normal(size=(3, 3)) * 5e-3
    layout = _layout(spline)
    t = np.sort(rng.uniform(0.2, 0.25, 7))
    imu = imu_from_spline(spline, t, B_A, B_G)
    ev = spline.evaluate(t)
    y = np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - np.array([0.0, 0.0, -9.81]))
    gyro = ev.omega_B @ (np.eye(3) + E_g).T + B_G
    acc = y @ (np.eye(3) + E_a).T + B_A
    np.testing.assert_allclose(imu.gyro, ev.omega_B + B_G, atol=1e-12)  # the truth model above
    k = imu_intrinsics_key()
    f = spline_imu_factor(layout, t, gyro, acc, bias_key(1), NOISE, validate=True, intrinsics_key=k)
    v = _values(spline)
    v.insert(k, np.concatenate([E_g.ravel(), E_a.ravel()]))
    assert np.abs(f.unwhitenedError(v)).max() < 1e-10
    v.update(k, np.zeros(18))
    assert np.abs(f.unwhitenedError(v)).max() > 1e-3  # without E the samples do not fit
    v.update(k, rng.normal(size=18) * 1e-2)
    check_factor_jacobians(f, _perturbed(v, seed))


def test_spline_imu_rejects_two_segments(spline):
    imu = imu_from_spline(spline, np.array([0.21, 0.26]), B_A, B_G)
    with pytest.raises(FactorSupportError):
        spline_imu_factor(_layout(spline), imu.t_s, imu.gyro, imu.acc, bias_key(0), NOISE)


def test_bias_random_walk():
    f = bias_random_walk_factor(bias_key(0), bias_key(1), 0.05, NOISE)
    v = gtsam.Values()
    v.insert(bias_key(0), gtsam.imuBias.ConstantBias(B_A, B_G))
    v.insert(bias_key(1), gtsam.imuBias.ConstantBias(B_A + 1e-3, B_G - 2e-4))
    np.testing.assert_allclose(f.unwhitenedError(v), [1e-3] * 3 + [-2e-4] * 3, atol=1e-15)
    np.testing.assert_allclose(1.0 / np.diag(f.noiseModel().R()), NOISE.bias_walk_sigmas(0.05))


def _preint_error(spline, h, bias_hat=None):
    layout = _layout(spline)
    t_i, t_j = 0.12, 0.31  # straddles 4 knots; t_i and t_j in different segments
    # samples every h from t_i (preintegrate interpolates them to each piece's midpoint)
    t_s = np.arange(t_i, t_j + h, h)
    imu = imu_from_spline(spline, t_s, B_A, B_G)
    pim = preintegrate(t_i, t_j, t_s, imu.gyro, imu.acc, NOISE,
                       bias_hat or gtsam.imuBias.ConstantBias(B_A, B_G))
    f = spline_preintegration_factor(layout, t_i, t_j, pim, bias_key(0), validate=True)
    return f, f.unwhitenedError(_values(spline, 1))


def test_preintegration_converges_to_zero_at_truth(spline):
    errs = [np.abs(_preint_error(spline, h)[1]).max() for h in (1 / 800, 1 / 1600, 1 / 3200)]
    for a, b in zip(errs, errs[1:]):
        assert 1.6 < a / b < 2.4, errs
    ev = spline.evaluate(np.linspace(0.12, 0.31, 200))
    w_max = np.linalg.norm(ev.omega_B, axis=1).max()            # ~8 rad/s on this spline
    f_max = np.linalg.norm(ev.acc_W - [0, 0, -9.81], axis=1).max()  # ~76 m/s^2
    assert errs[-1] < 0.5 * w_max * f_max * (1 / 3200) * 0.19, errs


def test_preintegration_keys_and_jacobians(spline):
    f, _ = _preint_error(spline, 1 / 200)
    keys = list(f.keys())
    # t_i = 0.12 in segment 2, t_j = 0.31 in segment 6: 4 + 4 control points, then the bias
    assert keys == [rot_key(k) for k in (2, 3, 4, 5, 6, 7, 8, 9)] + \
        [pos_key(k) for k in (2, 3, 4, 5, 6, 7, 8, 9)] + [bias_key(0)]
    for seed in range(3):
        check_factor_jacobians(f, _perturbed(_values(spline, 1), seed, 0.02))
    # overlapping supports (both times in neighbouring segments share 3 control points)
    imu = imu_from_spline(spline, np.arange(0.2, 0.27, 0.005), B_A, B_G)
    pim = preintegrate(0.21, 0.26, imu.t_s, imu.gyro, imu.acc, NOISE)
    f2 = spline_preintegration_factor(_layout(spline), 0.21, 0.26, pim, bias_key(0), validate=True)
    assert len(f2.keys()) == 2 * 5 + 1
    check_factor_jacobians(f2, _perturbed(_values(spline, 1), 5, 0.02))


def test_preintegration_first_order_bias_correction(spline):
    """Integrated about a wrong bias_hat, the factor at the true bias differs from the one
    integrated about the true bias only to second order in the bias error."""
    _, e_true = _preint_error(spline, 1 / 400)
    diffs = []
    for s in (1e-2, 5e-3):
        hat = gtsam.imuBias.ConstantBias(B_A + s * np.array([1.0, -2.0, 0.5]), B_G + s * 0.1 * np.array([-1.0, 1.0, 2.0]))
        _, e = _preint_error(spline, 1 / 400, hat)
        diffs.append(np.abs(e - e_true).max())
    assert 3.0 < diffs[0] / diffs[1] < 5.0, diffs  # quadratic: halving the bias error quarters it


def test_preintegrate_input_errors():
    t = np.arange(0.0, 0.1, 0.005)
    with pytest.raises(ConfigError):
        preintegrate(0.05, 0.04, t, np.zeros((20, 3)), np.zeros((20, 3)), NOISE)
    with pytest.raises(ConfigError):
        preintegrate(0.05, 0.3, t, np.zeros((20, 3)), np.zeros((20, 3)), NOISE)


# ---- priors ----------------------------------------------------------------------------------

def test_gauge_priors_fix_position_and_yaw_only(spline):
    R0, p0 = spline.R_cp[2], spline.p_cp[2]
    fs = gauge_prior_factors(2, R0, p0, validate=True)
    v = _values(spline, 0)
    assert all(np.abs(f.unwhitenedError(v)).max() < 1e-12 for f in fs)
    yaw = fs[1]
    vp = _perturbed(v, 3, 0.1)
    check_factor_jacobians(yaw, vp)
    # a rotation about world z changes the yaw residual by its angle; about world x not at all
    for axis, expect in ((np.array([0, 0, 1.0]), 0.03), (np.array([1.0, 0, 0]), 0.0)):
        vr = gtsam.Values()
        vr.insert(rot_key(2), gtsam.Rot3(gtsam.Rot3.Expmap(0.03 * axis).matrix() @ R0))
        assert yaw.unwhitenedError(vr)[0] == pytest.approx(expect, abs=1e-12)


def test_line_delay_prior_and_bounds():
    """Arguments in s/row; the key holds DEFAULT_KEYS.line_delay_unit_s s/row per unit, so the
    unwhitened bounds error is in key units (seconds / unit)."""
    u = DEFAULT_KEYS.line_delay_unit_s
    v = gtsam.Values()
    v.insert(line_delay_key(), 3e-5 / u)
    assert line_delay_prior_factor(3e-5, 1e-6).error(v) == pytest.approx(0.0)
    b = line_delay_bounds_factor(0.0, 1e-4, 1e-7, validate=True)
    for td, e in ((5e-5, 0.0), (1.5e-4, 5e-5), (-2e-5, 2e-5)):
        v.update(line_delay_key(), td / u)
        assert b.unwhitenedError(v)[0] * u == pytest.approx(e, abs=1e-18)
        check_factor_jacobians(b, v, steps={line_delay_key(): 1e-9 / u})


# ---- the shape-validating wrapper ------------------------------------------------------------

def _bad(kind, this, values, H):
    e = np.zeros(2)
    if H is not None:
        if kind == "rows":
            H[0] = np.zeros((3, 3))
        elif kind == "one_d":
            H[0] = np.zeros(3)
        elif kind == "cols":
            H[0] = np.zeros((2, 2))
        elif kind == "nan":
            H[0] = np.full((2, 3), np.nan)
        elif kind == "int":
            H[0] = np.zeros((2, 3), dtype=np.int64)
        # "unassigned": nothing
    if kind == "tuple":
        return e, H
    if kind == "err_len":
        return np.zeros(3)
    return e


@pytest.mark.parametrize("kind", ["rows", "one_d", "cols", "nan", "int", "unassigned", "tuple", "err_len"])
def test_shape_checked_callback_turns_crashes_into_exceptions(kind):
    from functools import partial

    f = make_factor(gtsam.noiseModel.Unit.Create(2), [rot_key(0)], partial(_bad, kind), [3],
                    "bad", validate=True)
    v = gtsam.Values()
    v.insert(rot_key(0), gtsam.Rot3())
    with pytest.raises(FactorShapeError):
        f.linearize(v)


def test_make_factor_rejects_duplicate_keys():
    with pytest.raises(FactorShapeError):
        make_factor(gtsam.noiseModel.Unit.Create(2), [rot_key(0), rot_key(0)], lambda *a: None, [3, 3], "dup")


def test_spline_imu_grouping_with_frames_off_the_knots(spline):
    """Frames between knots split segments: each (segment, bias) pair is one factor, each sample
    used once with the bias of the frame interval it falls in."""
    layout = _layout(spline)
    frames = [0.12, 0.17, 0.22]  # knots at 0.05 multiples: 0.15, 0.20 split the frame intervals
    t = np.arange(0.12, 0.27, 0.005)
    imu = imu_from_spline(spline, t, B_A, B_G)
    keys = [bias_key(k) for k in range(3)]
    fs = spline_imu_factors(layout, imu.t_s, imu.gyro, imu.acc, frames, keys, NOISE)
    assert sum(f.dim() for f in fs) == 6 * len(t)
    # segments [0.10,0.15) [0.15,0.20) [0.20,0.25) [0.25,0.30) x frames -> (2,b0) (3,b0) (3,b1)
    # (4,b1) (4,b2) (5,b2)
    assert len(fs) == 6
    v = _values(spline, 3)
    for f in fs:
        assert np.abs(f.unwhitenedError(v)).max() < 1e-12
    # moving b1 changes exactly the factors holding samples in [0.17, 0.22)
    v.update(bias_key(1), gtsam.imuBias.ConstantBias(B_A, B_G + 1e-3))
    changed = [np.abs(f.unwhitenedError(v)).max() > 1e-6 for f in fs]
    assert changed == [bias_key(1) in list(f.keys()) for f in fs] and sum(changed) == 2
