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
from gtsam_rsvio.estimator.initialization import InitConfig, Initializer, initial_spline, initialize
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
            t_obs = (t_ns - T0_NS) / 1e9 + (0.0 if uv is None else np.nan_to_num(uv[:, 1]) * line_delay_s)
            e = truth.evaluate(np.broadcast_to(t_obs, (n_landmarks,)).copy())
            R_W_C = e.R_W_B @ R_B_C
            p_W_C = e.p_W_B + e.R_W_B @ T_B_C[:3, 3]
            p_C = np.einsum("nji,nj->ni", R_W_C, L - p_W_C)
            uv = CAMERA.project(p_C)
        vis = CAMERA.in_image(uv, 2.0) & (p_C[:, 2] > 0.3)
        ids = np.nonzero(vis)[0].astype(np.int64)
        uv = uv[vis] + (rng.normal(0, pixel_sigma, (len(ids), 2)) if pixel_sigma > 0 else 0.0)
        frames.append(FrameObservations(int(t_ns), ids, uv, CAMERA.undistort(uv)))
    calib = CameraCalibration(CAMERA, T_B_C, 20.0)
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
