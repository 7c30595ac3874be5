"""Initialization on synthetic data built here from a SplitSpline truth.

The generator (``make_scene``) is also used by the other ``test_init_*`` modules. Truth: a
spline T_W_B(t) with knots every 0.05 s through a smooth analytic motion; the IMU is the
spline's own ``omega_B`` and ``acc_W`` (``a_meas = R_W_B^T (acc_W - g_W) + b_a``, g_W =
(0,0,-9.81)) at 200 Hz; landmarks on a spherical shell 4-8 m around the origin are projected
with a pinhole camera (global shutter unless ``line_delay_s`` is given, then row v is exposed
at ``t + v line_delay_s``) at 20 Hz.

Comparison with truth is gauge-free: tilt ``z_B = R_W_B^T e_z`` (gravity direction in the body
frame), body-frame velocity ``R_W_B^T v_W_B``, distances ``|p_W_Bk - p_W_B0|`` (scale), and the
gyro bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from gtsam_rsvio.camera.models import PinholeCamera
from gtsam_rsvio.datasets.sequence import CameraCalibration, FrameObservations, ImuNoise, ImuSamples
from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.estimator.initialization import InitConfig, Initializer, initialize
from gtsam_rsvio.trajectory.so3 import exp_np
from gtsam_rsvio.trajectory.spline import SplitSpline

G = 9.81
T0_NS = 1_000_000_000_000  # arbitrary absolute origin, int64 ns
R_B_C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera z = body x
T_B_C = np.eye(4)
T_B_C[:3, :3] = R_B_C
T_B_C[:3, 3] = [0.05, 0.01, -0.02]
CAMERA = PinholeCamera(fx=400.0, fy=400.0, cx=319.5, cy=239.5, width=640, height=480)


@dataclass
class Scene:
    truth: SplitSpline
    imu: ImuSamples
    frames: list
    calibration: CameraCalibration
    noise: ImuNoise
    bias_gyro: np.ndarray
    bias_acc: np.ndarray
    landmarks_W: np.ndarray


def _motion(t, amp_p, amp_r):
    p = amp_p * np.array([np.sin(1.7 * t), 0.8 * np.sin(1.3 * t + 1.0), 0.5 * np.sin(2.1 * t + 0.3)])
    r = amp_r * np.array([0.3 * np.sin(1.1 * t), 0.25 * np.sin(1.4 * t + 0.5), 0.6 * np.sin(0.9 * t + 0.2)])
    return exp_np(np.array([0.05, -0.08, 0.3])) @ exp_np(r), p


def make_scene(duration_s=2.0, amp_p=1.0, amp_r=1.0, seed=0, pixel_sigma=0.0, imu_white=False,
               bias_gyro=(0.01, -0.02, 0.015), bias_acc=(0.0, 0.0, 0.0), line_delay_s=0.0,
               n_landmarks=1500, static=False) -> Scene:
    rng = np.random.default_rng(seed)
    dt = 0.05
    n_cp = int(duration_s / dt) + 6
    tk = (np.arange(n_cp) - 1) * dt
    Rp = [_motion(t, 0.0 if static else amp_p, 0.0 if static else amp_r) for t in tk]
    truth = SplitSpline(dt, 0.0, np.stack([r for r, _ in Rp]), np.stack([p for _, p in Rp]))
    noise = ImuNoise(1.7e-4, 2e-5, 2e-3, 3e-3, 200.0)
    t_imu_ns = T0_NS + np.arange(0, int(duration_s * 200) + 1) * 5_000_000
    ev = truth.evaluate((t_imu_ns - T0_NS) / 1e9)
    bg, ba = np.asarray(bias_gyro, float), np.asarray(bias_acc, float)
    g_W = np.array([0.0, 0.0, -G])
    acc = np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - g_W) + ba
    gyro = ev.omega_B + bg
    if imu_white:
        s = np.sqrt(noise.rate_hz)
        gyro = gyro + rng.normal(0, noise.gyroscope_noise_density * s, gyro.shape)
        acc = acc + rng.normal(0, noise.accelerometer_noise_density * s, acc.shape)
    imu = ImuSamples(t_imu_ns.astype(np.int64), gyro, acc)
    # landmarks on a shell 4..8 m around the origin
    d = rng.normal(size=(n_landmarks, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    L = d * rng.uniform(4.0, 8.0, size=(n_landmarks, 1))
    frames = []
    t_frames_ns = T0_NS + np.arange(0, int(duration_s * 20) - 1) * 50_000_000 + 2_000_000
    for t_ns in t_frames_ns:
        # global shutter (or a first guess for the rolling-shutter row), then iterate the row time
        uv = None
        for _ in range(3 if line_delay_s > 0 else 1):
            t_obs = (t_ns - T0_NS) / 1e9 + (0.0 if uv is None else
                                             np.clip(np.nan_to_num(uv[:, 1]), 0, CAMERA.height - 1) * line_delay_s)
            e = truth.evaluate(np.broadcast_to(t_obs, (n_landmarks,)).copy())
            R_W_C = e.R_W_B @ R_B_C
            p_W_C = e.p_W_B + e.R_W_B @ T_B_C[:3, 3]
            p_C = np.einsum("nji,nj->ni", R_W_C, L - p_W_C)
            uv = CAMERA.project(p_C)
        vis = CAMERA.in_image(uv, 2.0) & (p_C[:, 2] > 0.3)
        ids = np.nonzero(vis)[0].astype(np.int64)
        uv = uv[vis] + (rng.normal(0, pixel_sigma, (len(ids), 2)) if pixel_sigma > 0 else 0.0)
        frames.append(FrameObservations(int(t_ns), ids, uv, CAMERA.undistort(uv)))
    calib = CameraCalibration(CAMERA, T_B_C, 20.0, line_delay_s=line_delay_s)  # 0: global shutter
    return Scene(truth, imu, frames, calib, noise, bg, ba, L)


def errors_vs_truth(res, scene: Scene) -> dict:
    """Gauge-free errors of an InitResult against the scene's truth."""
    ev = scene.truth.evaluate((res.t_ns - T0_NS) / 1e9)
    ez = np.array([0.0, 0.0, 1.0])
    z_est = np.einsum("kji,j->ki", res.R_W_B, ez)
    z_true = np.einsum("kji,j->ki", ev.R_W_B, ez)
    tilt = np.arccos(np.clip(np.sum(z_est * z_true, axis=1), -1, 1))
    vb_est = np.einsum("kji,kj->ki", res.R_W_B, res.v_W_B)
    vb_true = np.einsum("kji,kj->ki", ev.R_W_B, ev.v_W_B)
    d_est = np.linalg.norm(res.p_W_B - res.p_W_B[0], axis=1)[1:]
    d_true = np.linalg.norm(ev.p_W_B - ev.p_W_B[0], axis=1)[1:]
    scale = float(np.sum(d_est * d_true) / np.sum(d_true**2))
    return {"tilt_max_rad": float(tilt.max()), "vel_body_max_m_s": float(np.abs(vb_est - vb_true).max()),
            "vel_rms_m_s": float(np.sqrt(np.mean((vb_est - vb_true) ** 2))),
            "scale_ratio": scale, "speed_max_m_s": float(np.linalg.norm(vb_true, axis=1).max()),
            "bias_gyro_err_rad_s": float(np.linalg.norm(res.bias_gyro_rad_s - scene.bias_gyro))}


def run_init(scene, config=InitConfig(), n=11):
    return initialize(scene.frames[:n], scene.imu, scene.calibration, scene.noise, config)


# ---------------------------------------------------------------------------------------------
# noise-free: the only error left is the preintegration's discretisation at 200 Hz
# ---------------------------------------------------------------------------------------------
def test_noise_free_window_recovers_truth():
    """Noise-free data, 11 frames (0.5 s) at 20 Hz, 200 Hz IMU, peak speed 2 m/s, |omega| up to
    about 1 rad/s. Measured: tilt 3.7e-5 rad, body velocity 1.2e-4 m/s, scale 1 + 6e-5, gyro bias
    1.6e-6 rad/s. The bounds are about 5x those; without the midpoint rotation of the acc samples
    (``imu.segment``) the tilt error is 9.5e-4 rad, above the bound."""
    sc = make_scene()
    res = run_init(sc, InitConfig(vi_refine=False))
    assert res.ok, res
    assert res.method == "visual-inertial"
    e = errors_vs_truth(res, sc)
    assert e["tilt_max_rad"] < 2e-4, e
    assert e["vel_body_max_m_s"] < 1e-3, e
    assert abs(e["scale_ratio"] - 1) < 5e-4, e
    assert e["bias_gyro_err_rad_s"] < 1e-5, e
    # frames of the output: gravity-aligned W, first frame at the origin with zero yaw
    assert np.allclose(res.p_W_B[0], 0.0)
    assert abs(np.arctan2(res.R_W_B[0][1, 0], res.R_W_B[0][0, 0])) < 1e-9
    assert not res.acc_bias_estimated and np.all(res.bias_acc_m_s2 == 0)
    # landmarks: positions consistent with their inverse depths in the anchor camera
    lm = res.landmarks
    assert len(lm) >= 100
    R_W_C = res.R_W_B[lm.anchor_frame] @ R_B_C
    p_W_C = res.p_W_B[lm.anchor_frame] + res.R_W_B[lm.anchor_frame] @ T_B_C[:3, 3]
    z = np.einsum("kji,kj->ki", R_W_C, lm.p_W - p_W_C)[:, 2]
    assert np.allclose(1.0 / z, lm.inv_depth)
    # ... and with the true depths (scale): truth is metric, anchors are window frames
    ev = sc.truth.evaluate((res.t_ns[lm.anchor_frame] - T0_NS) / 1e9)
    Rt_W_C = ev.R_W_B @ R_B_C
    pt_W_C = ev.p_W_B + ev.R_W_B @ T_B_C[:3, 3]
    z_true = np.einsum("kji,kj->ki", Rt_W_C, sc.landmarks_W[lm.feature_ids] - pt_W_C)[:, 2]
    assert np.max(np.abs(lm.inv_depth * z_true - 1)) < 2e-3


def test_noise_free_with_vi_refinement():
    """The visual-inertial bundle adjustment must not spoil exact data (same bounds). Its prior
    on the gyro bias (0 +- 0.05 rad/s by default) is a MAP estimate's pull towards 0: on this
    exact data it moves the bias by 6.5e-5 rad/s; held weak (10 rad/s) here, so that the test
    checks the refinement's model alone."""
    sc = make_scene(seed=3)
    res = run_init(sc, InitConfig(gyro_bias_prior_sigma_rad_s=10.0))
    assert res.ok, res
    e = errors_vs_truth(res, sc)
    assert e["tilt_max_rad"] < 2e-4 and e["vel_body_max_m_s"] < 1e-3, e
    assert abs(e["scale_ratio"] - 1) < 5e-4 and e["bias_gyro_err_rad_s"] < 1e-5, e
    assert res.diagnostics["vi_error_after"] <= res.diagnostics["vi_error_before"]


# ---------------------------------------------------------------------------------------------
# noisy: pixel noise, IMU white noise at the densities, an accelerometer bias VINS ignores
# ---------------------------------------------------------------------------------------------
def run_initializer(sc: Scene, config=InitConfig()):
    init = Initializer(sc.calibration, sc.noise, config)
    res = None
    for f in sc.frames:
        init.add_frame(f)
        res = init.try_initialize(sc.imu)
        if res.ok:
            return res
    return res


NOISY = dict(pixel_sigma=0.5, imu_white=True, bias_acc=(0.05, -0.03, 0.08))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_keyframe_window_within_bounds(seed):
    """0.5 px pixel noise, IMU white noise at the ImuNoise densities, b_a = (0.05, -0.03, 0.08)
    m/s^2 (the alignment does not model it), the Initializer's keyframe window (11 keyframes at
    15 px, about 1.2 s). Bounds:

    - tilt < 0.015 rad: an unmodelled b_a tilts gravity by up to |b_a,perp| / g = 0.0098 rad;
    - scale within 5 % and body velocity within 0.05 m/s (2.5 % of the 2 m/s peak speed): b_a is
      a few % of the window's non-gravity acceleration;
    - gyro bias within 3e-3 rad/s: SfM rotations of ~130 tracks at 0.5 px / f = 400 px are good
      to ~3e-4 rad, over 10 intervals of ~0.12 s that is < 1e-3 rad/s, plus the b_a coupling.
    Measured (seeds 0..4): tilt 0.0006-0.0136 rad, scale within 0.7 %, velocity <= 0.014 m/s,
    gyro bias <= 1.1e-3 rad/s. With 10 px keyframes (VINS-Mono's value) the window is 0.7 s and
    scale errors reach 4.6 %, velocity errors 0.08 m/s: hence the 15 px default."""
    sc = make_scene(duration_s=4.0, seed=seed, **NOISY)
    res = run_initializer(sc)
    assert res.ok, res
    assert (res.t_ns[-1] - res.t_ns[0]) / 1e9 > 0.6  # keyframes, not 11 consecutive frames (0.5 s)
    e = errors_vs_truth(res, sc)
    assert e["tilt_max_rad"] < 0.015, e
    assert abs(e["scale_ratio"] - 1) < 0.05, e
    assert e["vel_body_max_m_s"] < 0.05, e
    assert e["bias_gyro_err_rad_s"] < 3e-3, e


@pytest.mark.parametrize("seed", [1, 2])
def test_noisy_consecutive_window_needs_vi_refinement(seed):
    """11 consecutive frames (0.5 s), same noise: the position differences between frames 50 ms
    apart are so noisy that the linear alignment's scale collapses (errors-in-variables; it
    measured 22 % and 0.6 % of the final scale for seeds 1 and 2) and |g| comes out about 10 %
    low; the gravity refinement and the visual-inertial bundle adjustment recover it to within
    14 % (measured 0.86 / 0.88). Bound 20 %, and the refinement must help."""
    sc = make_scene(seed=seed, **NOISY)
    res = run_init(sc)
    assert res.ok, res
    e = errors_vs_truth(res, sc)
    assert abs(e["scale_ratio"] - 1) < 0.2, e
    lin = initialize(sc.frames[:11], sc.imu, sc.calibration, sc.noise, InitConfig(vi_refine=False))
    e_lin = errors_vs_truth(lin, sc)
    assert abs(e["scale_ratio"] - 1) < abs(e_lin["scale_ratio"] - 1), (e, e_lin)
    assert e["tilt_max_rad"] < 0.04, e


def test_initializer_waits_for_parallax_on_slow_motion():
    """Slow motion (0.15 of the default amplitude, peak speed about 0.3 m/s): 11 consecutive
    frames hold too little parallax; the keyframe window of :class:`Initializer` spreads its 11
    frames over a longer time and then succeeds."""
    sc = make_scene(duration_s=6.0, amp_p=0.15, amp_r=0.3, seed=4, pixel_sigma=0.3)
    first = run_init(sc)
    assert not first.ok and "parallax" in first.reason, first
    res = run_initializer(sc)
    assert res is not None and res.ok, res
    span_s = (res.t_ns[-1] - res.t_ns[0]) / 1e9
    assert span_s > 0.5 + 1e-9, span_s  # more than 11 consecutive frames
    e = errors_vs_truth(res, sc)
    assert e["tilt_max_rad"] < 0.02 and abs(e["scale_ratio"] - 1) < 0.1, e


def test_pure_rotation_is_not_yet():
    """Rotation only (no translation): the raw image motion exceeds the 20 px threshold but the
    gyro-compensated parallax does not, so there is no baseline to triangulate: not yet."""
    sc = make_scene(amp_p=0.0, amp_r=1.0)
    f = CAMERA.fx
    a, b = sc.frames[0], sc.frames[10]
    _, ia, ib = np.intersect1d(a.feature_ids, b.feature_ids, return_indices=True)
    raw_px = f * np.mean(np.linalg.norm(a.xy_norm[ia] - b.xy_norm[ib], axis=1))
    assert raw_px > 20.0
    res = run_init(sc, InitConfig(allow_static=False))
    assert not res.ok and "parallax" in res.reason, res


def test_too_few_frames_is_not_yet():
    sc = make_scene()
    res = run_init(sc, n=3)
    assert not res.ok and "frames" in res.reason


def test_inconsistent_input_raises():
    sc = make_scene(duration_s=1.0)
    with pytest.raises(EstimationError, match="increasing"):
        initialize(sc.frames[:6][::-1], sc.imu, sc.calibration)
    with pytest.raises(EstimationError, match="calibration"):
        initialize(sc.frames[:6], sc.imu, None)
    keep = (sc.imu.t_ns < T0_NS + 100_000_000) | (sc.imu.t_ns > T0_NS + 200_000_000)
    gappy = ImuSamples(sc.imu.t_ns[keep], sc.imu.gyro_rad_s[keep], sc.imu.acc_m_s2[keep])
    with pytest.raises(EstimationError, match="gap"):
        initialize(sc.frames[:11], gappy, sc.calibration, config=InitConfig(allow_static=False))


def test_waits_for_imu_of_the_newest_frame():
    sc = make_scene(duration_s=1.0)
    short = sc.imu.between(sc.imu.t_ns[0], sc.frames[8].t_ns)
    res = initialize(sc.frames[:11], short, sc.calibration)
    assert not res.ok and "IMU" in res.reason


def test_acc_bias_reported_only_when_observable():
    """b_a = (0.05, -0.03, 0.08) m/s^2. With the default 11 keyframes (~1.2 s) its marginal std
    stays near the 0.2 m/s^2 prior (measured 0.08-0.15): reported as zero, not estimated. With 30
    keyframes (3.45 s) the std falls to (0.016, 0.020, 0.005) m/s^2, below the 0.05 gate: the
    estimate is reported (measured (0.059, -0.018, 0.077)); bound 3 marginal sigmas per axis."""
    sc = make_scene(duration_s=8.0, seed=1, **NOISY)
    short = run_initializer(sc)
    assert short.ok and not short.acc_bias_estimated and np.all(short.bias_acc_m_s2 == 0)
    long = run_initializer(sc, InitConfig(window_size=30))
    assert long.ok and long.acc_bias_estimated, long.diagnostics.get("acc_bias_std_m_s2")
    std = np.array(long.diagnostics["acc_bias_std_m_s2"])
    assert np.all(std < 0.05)
    assert np.all(np.abs(long.bias_acc_m_s2 - sc.bias_acc) < 3 * std), (long.bias_acc_m_s2, std)


def test_config_is_validated():
    from gtsam_rsvio.errors import ConfigError

    with pytest.raises(ConfigError, match="min_parallax_px"):
        InitConfig(min_parallax_px=0.0)
    with pytest.raises(ConfigError, match="min_pnp_points"):
        InitConfig(min_pnp_points=3)
    with pytest.raises(ConfigError, match="min_frames"):
        InitConfig(window_size=4, min_frames=5)


def test_tracks_with_nan_and_empty_frames():
    """Undistortion failures (NaN) are not observations; a window of empty frames is not yet."""
    sc = make_scene(duration_s=1.0)
    f0 = sc.frames[0]
    xy = f0.xy_norm.copy()
    xy[:5] = np.nan
    frames = [FrameObservations(f0.t_ns, f0.feature_ids, f0.uv_raw, xy)] + sc.frames[1:11]
    res = initialize(frames, sc.imu, sc.calibration, sc.noise)
    assert res.ok
    assert not np.isin(f0.feature_ids[:5], res.landmarks.feature_ids[res.landmarks.anchor_frame == 0]).any()
    empty = [FrameObservations(f.t_ns, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
             for f in sc.frames[:11]]
    res = initialize(empty, sc.imu, sc.calibration, sc.noise)
    assert not res.ok


# ---------------------------------------------------------------------------------------------
# the gyro bias under poor visual rotations (rolling shutter under fast rotation)
# ---------------------------------------------------------------------------------------------
def _perturbed_rotations(sc: Scene, sigma_rad: float, rng) -> tuple[np.ndarray, object]:
    from gtsam_rsvio.estimator.initialization.imu import Preintegrator, imu_params

    t_ns = np.array([f.t_ns for f in sc.frames[:11]], dtype=np.int64)
    R_true = sc.truth.evaluate((t_ns - T0_NS) / 1e9).R_W_B
    R = [R_true[0]]
    for a, b in zip(R_true[:-1], R_true[1:]):   # each relative rotation misstated on its own
        R.append(R[-1] @ (a.T @ b) @ exp_np(rng.normal(0.0, sigma_rad, 3)))
    return np.stack(R), Preintegrator(sc.imu, t_ns, imu_params(G, sc.noise))


def test_gyro_bias_prior_holds_poor_rotations():
    """Each relative rotation of a frame pair misstated by 13 mrad per axis (what a global-shutter
    SfM gave on the independent 1.4x-speed sequence, 14 ms readout at 3 rad/s): 10 pairs 50 ms
    apart hold the bias only to about 13e-3 / (0.05 sqrt(10)) = 0.08 rad/s per axis. Over 30 draws
    the least squares (no prior) scatter by about that, and the std it reports matches its own
    scatter (0.7-1.4x: 30 draws of 3 axes give the RMS to about +-10 %); the prior (0.05 rad/s)
    takes the RMS error below 0.6x that of the least squares (measured: 0.081 vs 0.028 rad/s,
    the reported std 0.077)."""
    from gtsam_rsvio.estimator.initialization.alignment import solve_gyro_bias

    sc = make_scene()
    rng = np.random.default_rng(7)
    err = {None: [], 0.05: []}
    std_ls = []
    for _ in range(30):
        R, pre = _perturbed_rotations(sc, 13e-3, rng)
        for prior in err:
            bg, _, _, std = solve_gyro_bias(R, pre, prior, 2)
            err[prior].append(bg - sc.bias_gyro)
            if prior is None:
                std_ls.append(std)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    ratio = rms[None] / float(np.sqrt(np.mean(np.square(std_ls))))
    assert 0.7 < ratio < 1.4, (rms, ratio)
    assert rms[0.05] < 0.6 * rms[None], rms


def test_refinement_rejected_when_its_gyro_bias_leaves_the_prior(monkeypatch, caplog):
    """A refinement whose gyro bias lands beyond the prior's 99 % (chi-square, 3 dof) is not
    taken: the alignment's states and bias stay, and the log says why."""
    from gtsam_rsvio.estimator.initialization import vi_refine
    from gtsam_rsvio.estimator.initialization.initializer import CHI2_3DOF_99

    sc = make_scene(seed=3)
    plain = run_init(sc, InitConfig(vi_refine=False))
    real = vi_refine.refine

    def refine_far(*a, **k):
        out = real(*a, **k)
        out["bias_gyro"] = np.array([0.0, 0.0, 0.28])   # 5.6 sigma of the 0.05 rad/s prior
        return out

    monkeypatch.setattr(vi_refine, "refine", refine_far)
    with caplog.at_level("WARNING"):
        res = run_init(sc)
    assert res.ok, res
    d = res.diagnostics
    # refused by the bias gate alone: the refinement passed the cost and tilt checks
    assert d["vi_gyro_bias_chi2"] > CHI2_3DOF_99
    assert d["vi_error_after"] < d["vi_error_before"] and d["vi_tilt_change_rad"] < d["vi_allowed_tilt_change_rad"]
    np.testing.assert_array_equal(res.bias_gyro_rad_s, plain.bias_gyro_rad_s)
    np.testing.assert_array_equal(res.R_W_B, plain.R_W_B)
    assert not res.acc_bias_estimated and not res.bias_acc_m_s2.any()
    assert any("refinement rejected" in r.message for r in caplog.records)
    # the unforced refinement on the same data is taken
    monkeypatch.undo()
    assert run_init(sc).diagnostics["vi_gyro_bias_chi2"] < CHI2_3DOF_99
