"""The simulated IMU: strapdown consistency with the truth, noise discretisation, effects."""

from __future__ import annotations

import numpy as np
import pytest

from gtsam_rsvio.simulation import SimConfig, config_from_dict, simulate
from gtsam_rsvio.simulation.imu import colored_noise, misalignment_matrix
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.so3 import exp_np, log_np

G_W = np.array([0.0, 0.0, -9.81])


def _sim(profile="fast-1", duration_s=4.0, rate_hz=200.0, noise=False, **effects):
    cfg = config_from_dict({"profile": profile, "duration_s": duration_s,
                            "imu": {"rate_hz": rate_hz, "noise": noise}, "effects": effects})
    return simulate(cfg, observations=False)


def strapdown(t_s, gyro, acc, R0, p0, v0):
    """Second-order strapdown over the samples (step h = t_{k+1} - t_k):

    ``R_{k+1} = R_k Exp(h (w_k + w_{k+1}) / 2 + h^2/12 w_k x w_{k+1})`` (trapezoid + coning term),
    ``a_k = R_k f_k + g_W``, ``v_{k+1} = v_k + h (a_k + a_{k+1}) / 2``,
    ``p_{k+1} = p_k + h v_k + h^2 (2 a_k + a_{k+1}) / 6`` (exact for a linear acceleration).
    """
    n = len(t_s)
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    R[0], p[0], v[0] = R0, p0, v0
    for k in range(n - 1):
        h = t_s[k + 1] - t_s[k]
        w0, w1 = gyro[k], gyro[k + 1]
        R[k + 1] = R[k] @ exp_np(0.5 * h * (w0 + w1) + h * h / 12.0 * np.cross(w0, w1))
        a0 = R[k] @ acc[k] + G_W
        a1 = R[k + 1] @ acc[k + 1] + G_W
        v[k + 1] = v[k] + 0.5 * h * (a0 + a1)
        p[k + 1] = p[k] + h * v[k] + h * h * (2 * a0 + a1) / 6.0
    return R, p, v


def _strapdown_errors(res, t_a_s, T_s):
    imu = res.sequence.imu
    t = to_rel_s(imu.t_ns, res.t0_ns)
    sel = (t >= t_a_s) & (t <= t_a_s + T_s + 1e-9)
    b_g = res.imu_truth.bias_gyro_rad_s[sel]
    b_a = res.imu_truth.bias_acc_m_s2[sel]
    ts = t[sel]
    ev = res.spline.evaluate(ts)
    R, p, v = strapdown(ts, imu.gyro_rad_s[sel] - b_g, imu.acc_m_s2[sel] - b_a, ev.R_W_B[0], ev.p_W_B[0], ev.v_W_B[0])
    e_R = max(np.linalg.norm(log_np(Ri.T @ Rt)) for Ri, Rt in zip(R, ev.R_W_B))
    e_v = np.linalg.norm(v - ev.v_W_B, axis=1).max()
    e_p = np.linalg.norm(p - ev.p_W_B, axis=1).max()
    return e_R, e_v, e_p, ts


def test_strapdown_reproduces_truth_within_derived_bound():
    """Noise-free IMU (biases known and removed), fast-1 at full speed, T = 1 s from t = 3 s, 800 Hz.

    Bound (leading order in h, step h = 1 / rate; W_k = max |d^k omega_B / dt^k| over the interval,
    F = max |f_B|, J = max jump of the jerk at a knot, Delta = knot spacing of the truth spline):

    - rotation: with the coning term the local error is the trapezoid's, ``h^3/12 |omega''|``, so
      ``E_R(t) <= t h^2 W_2 / 12``;
    - velocity: the truth acceleration ``acc_W`` is piecewise linear (cubic position spline), so the
      trapezoid is exact except over a knot, where it errs by ``<= h^2 J / 8``; rotation errors tilt
      the specific force by at most ``E_R(t) F``. ``E_v(T) <= (T / Delta) h^2 J / 8 + F W_2 h^2 T^2 / 24``;
    - position: ``E_p(T) <= T E_v(T) + (T / Delta) h^3 J``.

    Higher-order terms are O(h |omega|) ~ 3 % of these; the test allows a factor 2. The bound is
    well below any modelling error it guards against (an accelerometer bias of the wrong sign:
    5 cm over 1 s; a gyro bias of the wrong sign: 6 mrad; gravity, a transposed rotation or a
    one-sample shift: far more), though loose against the actual error (worst-case W_2 of the
    piecewise alpha_dot; measured errors are ~1/100 of it), so a second
    check asks for second-order convergence (halving h divides the error by ~4), which no
    modelling error shows.
    """
    T, t_a, rate = 1.0, 3.0, 800.0
    res = _sim("fast-1", 4.5, rate)
    e_R, e_v, e_p, ts = _strapdown_errors(res, t_a, T)
    fine = np.linspace(t_a, t_a + T, 20001)
    ev = res.spline.evaluate(fine, alpha=True)
    W2 = np.linalg.norm(ev.alpha_dot_B, axis=1).max()
    F = np.linalg.norm(np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - G_W), axis=1).max()
    dt = res.spline.dt_s
    knots = res.spline.knot_time(np.arange(res.spline.first_index, res.spline.last_index + 1))
    knots = knots[(knots > t_a) & (knots < t_a + T)]
    J = max(np.linalg.norm(res.spline.evaluate(k + 1e-7).jerk_W[0] - res.spline.evaluate(k - 1e-7).jerk_W[0])
            for k in knots[:: max(1, len(knots) // 50)])
    h = 1.0 / rate
    bound_R = T * h * h * W2 / 12.0
    bound_v = (T / dt) * h * h * J / 8.0 + F * W2 * h * h * T * T / 24.0
    bound_p = T * bound_v + (T / dt) * h ** 3 * J
    assert e_R < 2 * bound_R, (e_R, bound_R)
    assert e_v < 2 * bound_v, (e_v, bound_v)
    assert e_p < 2 * bound_p, (e_p, bound_p)
    # the bound is meaningful: below what a modelling error produces (1 cm, 1 mrad over 1 s)
    assert bound_p < 0.01 and bound_R < 1e-3
    # second-order convergence
    res2 = _sim("fast-1", 4.5, rate / 2)
    e_R2, e_v2, e_p2, _ = _strapdown_errors(res2, t_a, T)
    assert 3.0 < e_R2 / e_R < 5.0, (e_R2, e_R)
    assert 3.0 < e_p2 / e_p < 5.0, (e_p2, e_p)


def test_white_noise_and_bias_walk_discretisation():
    """sigma_d = sigma_c sqrt(rate) per sample; bias increments sigma_rw sqrt(dt) per step."""
    rate = 200.0
    res = _sim("slow-1", 40.0, rate, noise=True)
    c = res.config.imu
    tr = res.imu_truth
    n_g = res.sequence.imu.gyro_rad_s - tr.omega_B - tr.bias_gyro_rad_s
    n_a = res.sequence.imu.acc_m_s2 - tr.f_B - tr.bias_acc_m_s2
    N = n_g.size  # 24000 values: the sample std is within 1 / sqrt(2 N) = 0.5 % (1 sigma)
    assert N >= 24000
    np.testing.assert_allclose(n_g.std(), c.gyroscope_noise_density * np.sqrt(rate), rtol=0.02)
    np.testing.assert_allclose(n_a.std(), c.accelerometer_noise_density * np.sqrt(rate), rtol=0.02)
    db_g = np.diff(tr.bias_gyro_rad_s, axis=0)
    db_a = np.diff(tr.bias_acc_m_s2, axis=0)
    np.testing.assert_allclose(db_g.std(), c.gyroscope_random_walk / np.sqrt(rate), rtol=0.02)
    np.testing.assert_allclose(db_a.std(), c.accelerometer_random_walk / np.sqrt(rate), rtol=0.02)
    # non-zero initial biases, as configured
    np.testing.assert_allclose(tr.bias_gyro_rad_s[0], c.bias_gyro_init_rad_s)
    np.testing.assert_allclose(tr.bias_acc_m_s2[0], c.bias_acc_init_m_s2)
    assert np.all(np.abs(tr.bias_acc_m_s2[0]) > 0)
    # white: lag-1 autocorrelation ~ 0 (|r| < 4 / sqrt(N) per axis)
    for x in (n_g, n_a):
        r1 = np.mean(x[1:] * x[:-1], axis=0) / np.mean(x * x, axis=0)
        assert np.all(np.abs(r1) < 4 / np.sqrt(len(x)))


@pytest.mark.parametrize("profile", ["medium-1", "slow-2"])
def test_accelerometer_reads_specific_force_at_rest(profile):
    """Resting at the start (first 1 s): gyro = b_g, a_meas = R_W_B^T (0 - g_W) + b_a (g up in B)."""
    res = _sim(profile, 1.5)
    t = to_rel_s(res.sequence.imu.t_ns, res.t0_ns)
    rest = t < 0.9
    ev = res.spline.evaluate(t[rest])
    np.testing.assert_allclose(ev.v_W_B, 0.0, atol=1e-12)
    f_B = np.einsum("nji,j->ni", ev.R_W_B, np.array([0.0, 0.0, 9.81]))
    np.testing.assert_allclose(res.sequence.imu.acc_m_s2[rest], f_B + res.config.imu.bias_acc_init_m_s2, atol=1e-12)
    np.testing.assert_allclose(res.sequence.imu.gyro_rad_s[rest], np.tile(res.config.imu.bias_gyro_init_rad_s, (rest.sum(), 1)), atol=1e-12)
    assert np.linalg.norm(res.sequence.imu.acc_m_s2[rest][0] - res.config.imu.bias_acc_init_m_s2) == pytest.approx(9.81)


@pytest.mark.parametrize("name,value", [("imu_scale", 0.005), ("gyro_scale", -0.01), ("acc_scale", 0.02)])
def test_scale_effects(name, value):
    base, eff = _sim(duration_s=3.0), _sim(duration_s=3.0, **{name: value})
    tr = eff.imu_truth
    s_g = value if name in ("imu_scale", "gyro_scale") else 0.0
    s_a = value if name in ("imu_scale", "acc_scale") else 0.0
    np.testing.assert_allclose(eff.sequence.imu.gyro_rad_s - tr.bias_gyro_rad_s, (1 + s_g) * tr.omega_B, atol=1e-12)
    np.testing.assert_allclose(eff.sequence.imu.acc_m_s2 - tr.bias_acc_m_s2, (1 + s_a) * tr.f_B, atol=1e-12)
    changed = np.abs(eff.sequence.imu.gyro_rad_s - base.sequence.imu.gyro_rad_s).max() + \
        np.abs(eff.sequence.imu.acc_m_s2 - base.sequence.imu.acc_m_s2).max()
    assert changed > 1e-3
    assert eff.truth["effects"][name] == value


def test_misalignment_and_g_sensitivity():
    a, gs = 0.003, 0.002
    res = _sim(duration_s=3.0, imu_misalignment=a, gyro_g_sensitivity=gs)
    tr = res.imu_truth
    # regress the measured-minus-bias gyro on [omega_B, f_B]: recovers M_g = I + L and G = gs I
    X = np.column_stack([tr.omega_B, tr.f_B])
    Y = res.sequence.imu.gyro_rad_s - tr.bias_gyro_rad_s
    coef, *_ = np.linalg.lstsq(X, Y, rcond=None)
    np.testing.assert_allclose(coef[:3].T, misalignment_matrix(a), atol=1e-9)
    np.testing.assert_allclose(coef[3:].T, gs * np.eye(3), atol=1e-9)
    Ya = res.sequence.imu.acc_m_s2 - tr.bias_acc_m_s2
    coef_a, *_ = np.linalg.lstsq(tr.f_B, Ya, rcond=None)
    np.testing.assert_allclose(coef_a.T, misalignment_matrix(a), atol=1e-9)
    assert misalignment_matrix(a)[1, 0] == a and misalignment_matrix(a)[2, 0] == -a
    assert res.truth["imu_M_gyro"][2][1] == pytest.approx(a)


def test_colored_noise_has_the_stated_spectrum():
    rate, f0, rms = 200.0, 20.0, 0.05
    res = _sim("slow-1", 40.0, rate, colored_imu_noise=rms, colored_imu_noise_center_hz=f0)
    tr = res.imu_truth
    c_a = res.sequence.imu.acc_m_s2 - tr.f_B - tr.bias_acc_m_s2     # white noise is off
    c_g = res.sequence.imu.gyro_rad_s - tr.omega_B - tr.bias_gyro_rad_s
    np.testing.assert_allclose(np.sqrt(np.mean(c_a ** 2, axis=0)), rms, rtol=1e-9)
    ratio = res.config.imu.gyroscope_noise_density / res.config.imu.accelerometer_noise_density
    np.testing.assert_allclose(np.sqrt(np.mean(c_g ** 2, axis=0)), rms * ratio, rtol=1e-9)
    # Welch-style averaged periodogram: a peak near f0, far above the low-frequency level
    seg = 400
    x = c_a[: (len(c_a) // seg) * seg, 0].reshape(-1, seg)
    P = (np.abs(np.fft.rfft(x * np.hanning(seg), axis=1)) ** 2).mean(axis=0)
    f = np.fft.rfftfreq(seg, 1 / rate)
    assert abs(f[np.argmax(P)] - f0) < 3.0
    assert P[np.argmax(P)] > 20 * P[(f > 1) & (f < 5)].mean()       # not white
    # the generator alone, reproducible and zero when off
    rng = np.random.default_rng(3)
    assert np.all(colored_noise(rng, 100, rate, f0, 4.0, 0.0) == 0)


def test_imu_stream_is_reproducible_and_seeded():
    a = simulate(config_from_dict({"profile": "fast-2", "duration_s": 2.0, "seed": 5}))
    b = simulate(config_from_dict({"profile": "fast-2", "duration_s": 2.0, "seed": 5}))
    c = simulate(config_from_dict({"profile": "fast-2", "duration_s": 2.0, "seed": 6}))
    assert np.array_equal(a.sequence.imu.gyro_rad_s, b.sequence.imu.gyro_rad_s)
    assert np.array_equal(a.sequence.imu.acc_m_s2, b.sequence.imu.acc_m_s2)
    assert not np.array_equal(a.sequence.imu.gyro_rad_s, c.sequence.imu.gyro_rad_s)


def test_imu_rate_and_stamps():
    res = simulate(config_from_dict({"profile": "slow-2", "duration_s": 2.0, "imu": {"rate_hz": 90.0}}))
    t = res.sequence.imu.t_ns
    assert t.dtype == np.int64 and t[0] == res.t0_ns
    d = np.diff(t)
    assert d.min() >= 11111111 and d.max() <= 11111112          # 1e9 / 90 ns, rounded per sample
    assert len(t) == 180
    assert SimConfig().imu.rate_hz == 200.0
