"""Static initialization: detection from the IMU and the images, and the states at rest."""

from __future__ import annotations

import numpy as np

from test_init_synthetic import NOISY, T0_NS, make_scene, run_init

from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.estimator.initialization import InitConfig, Initializer, initial_spline
from gtsam_rsvio.estimator.initialization.static import gravity_aligned_rotation, rotation_between


def test_rotation_helpers():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        R = rotation_between(a, b)
        assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1)
        assert np.allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b))
    R = rotation_between(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))  # antiparallel
    assert np.allclose(R @ [0, 0, 1.0], [0, 0, -1.0]) and np.isclose(np.linalg.det(R), 1)
    z_B = rng.normal(size=3)
    R = gravity_aligned_rotation(z_B)
    assert np.allclose(R @ (z_B / np.linalg.norm(z_B)), [0, 0, 1])
    assert abs(np.arctan2(R[1, 0], R[0, 0])) < 1e-12


def test_static_scene_initializes_at_rest():
    """Device at rest, IMU white noise at the densities (gyro 1.7e-4 rad/s/sqrt(Hz), acc 2e-3
    m/s^2/sqrt(Hz) at 200 Hz), 0.5 px pixel noise, no accelerometer bias. Over the 0.8 s static
    window (160 samples) the mean gyro has sigma 1.7e-4 * sqrt(200) / sqrt(160) = 1.9e-4 rad/s
    and the mean acc direction sigma 2.8e-2 / sqrt(160) / 9.81 = 2.3e-4 rad: bounds 5 sigma."""
    sc = make_scene(duration_s=2.0, static=True, seed=7, pixel_sigma=0.5, imu_white=True)
    res = run_init(sc, n=20)  # 0.95 s of frames: the images must be still over the 0.8 s window
    assert res.ok and res.method == "static", res
    assert np.linalg.norm(res.bias_gyro_rad_s - sc.bias_gyro) < 5 * 1.9e-4 * np.sqrt(3)
    R_true = sc.truth.evaluate(np.array([(res.t_ns[-1] - T0_NS) / 1e9])).R_W_B[0]
    z_est, z_true = res.R_W_B[-1].T[:, 2], R_true.T[:, 2]
    assert np.arccos(np.clip(z_est @ z_true, -1, 1)) < 5 * 2.3e-4 * np.sqrt(2)
    assert np.all(res.v_W_B == 0) and np.all(res.p_W_B == 0)
    assert not res.acc_bias_estimated and np.isnan(res.scale)
    assert len(res.landmarks) > 50 and np.allclose(res.landmarks.inv_depth, 1 / 5.0)
    # the initial spline of a static start stands still
    sp = initial_spline(res, T0_NS, imu=sc.imu)
    ev = sp.evaluate(np.linspace(sp.t_min, sp.t_max - 1e-6, 20))
    assert np.abs(ev.v_W_B).max() < 5e-3 and np.abs(ev.p_W_B).max() < 1e-3


def test_initializer_static_before_window_is_full():
    """At rest no frame is a keyframe, the window holds [first, newest]; the static path needs
    no full window and succeeds once the IMU covers static_window_s (0.8 s)."""
    sc = make_scene(duration_s=2.0, static=True, seed=8, imu_white=True)
    init = Initializer(sc.calibration, sc.noise)
    for k, f in enumerate(sc.frames):
        init.add_frame(f)
        res = init.try_initialize(sc.imu)
        if res.ok:
            break
    assert res.ok and res.method == "static"
    t_s = (sc.frames[k].t_ns - sc.frames[0].t_ns) / 1e9
    assert 0.6 <= t_s <= 1.0, t_s


def test_moving_scene_is_not_static():
    res = run_init(make_scene(seed=1, **NOISY))
    assert res.ok and res.method == "visual-inertial"


def test_quiet_imu_with_moving_images_is_not_rest():
    """A quiet IMU alone does not prove rest (uniform motion also gives one): a moving camera
    with an IMU at rest is not initialized as static."""
    moving = make_scene(seed=2)
    still = make_scene(static=True, seed=2, imu_white=True)
    res = run_init(moving.__class__(**{**moving.__dict__, "imu": still.imu}))
    assert not (res.ok and res.method == "static")


def test_vibrating_imu_at_rest():
    """Rotor vibration (acc std 1 m/s^2, gyro 0.05 rad/s, as EuRoC V1_01 on the ground) with still
    images: static by default, not static when a quiet IMU is required."""
    sc = make_scene(duration_s=2.0, static=True, seed=9)
    rng = np.random.default_rng(9)
    n = len(sc.imu)
    vib = ImuSamples(sc.imu.t_ns, sc.imu.gyro_rad_s + rng.normal(0, 0.05, (n, 3)),
                     sc.imu.acc_m_s2 + rng.normal(0, 1.0, (n, 3)))
    shaken = sc.__class__(**{**sc.__dict__, "imu": vib})
    res = run_init(shaken, n=20)
    assert res.ok and res.method == "static", res
    # mean of 160 samples of sigma 0.05: 4e-3 rad/s per axis; bound 5 sigma
    assert np.abs(res.bias_gyro_rad_s - sc.bias_gyro).max() < 5 * 0.05 / np.sqrt(160)
    res = run_init(shaken, InitConfig(static_require_quiet_imu=True), n=20)
    assert not (res.ok and res.method == "static")
