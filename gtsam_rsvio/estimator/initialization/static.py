"""Static initialization: the device is at rest over the last ``static_window_s`` of IMU data.

Detection over the window ``[t_newest - static_window_s, t_newest]``:

- IMU quiet: the per-axis standard deviations of gyro and accelerometer samples are below
  ``max(floor, 5 sigma_d)`` with the sensor's discrete white-noise sigma
  ``sigma_d = density sqrt(rate_hz)``;
- IMU not accelerating on average: ``| |mean acc| - g | < 5 sigma_d + 0.3 m/s^2`` (also
  needed with a vibrating IMU);
- images still (when frames are given): every window frame within the static window sees the
  tracks it shares with the newest frame moved by less than ``static_max_parallax_px`` (median;
  0.5 px tracking noise alone gives a median of about 0.8 px between two frames), and those frames span at least 80 % of the static window (a camera in uniform motion
  also gives a quiet IMU, so a quiet IMU alone is not rest).

At rest = images still and not accelerating and (IMU quiet, or ``static_require_quiet_imu`` is
False and the acc std is below ``static_max_acc_vibration_m_s2``: a multicopter on the ground
with spinning rotors, as at the start of EuRoC V1_01, vibrates at 0.2-1.2 m/s^2 while at rest).
Without frames, only the IMU decides (quiet and not accelerating).

States at rest (``a_meas = R_W_B^T (0 - g_W) + b_a``, ``omega_meas = b_g``):

    b_g = mean(omega_meas),   z_B = mean(a_meas) / |mean(a_meas)|  (= R_W_B^T e_z, b_a neglected),
    R_W_B = the rotation with R_W_B z_B = e_z and zero yaw,   v_W_B = 0,   p_W_B = 0.

The accelerometer bias cannot be told from a tilt at rest: reported as zero, not estimated.
"""

from __future__ import annotations

import logging

import numpy as np

from gtsam_rsvio.datasets.sequence import ImuNoise, ImuSamples
from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.timeutil import NS_PER_S

log = logging.getLogger(__name__)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation R with R a_hat = b_hat (Rodrigues; antiparallel: 180 deg about an
    axis orthogonal to a)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-12:
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def yaw_of(R: np.ndarray) -> float:
    """Z-Y-X yaw of a rotation matrix."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def gravity_aligned_rotation(z_B: np.ndarray) -> np.ndarray:
    """R_W_B with ``R_W_B z_B = e_z`` and zero yaw."""
    R = rotation_between(z_B, np.array([0.0, 0.0, 1.0]))
    return rot_z(-yaw_of(R)) @ R


def detect_static(imu: ImuSamples, t_end_ns: int, noise: ImuNoise | None, config: InitConfig,
                  gravity_m_s2: float) -> tuple[bool, dict]:
    """Is the IMU at rest over ``[t_end - static_window_s, t_end]``? Returns (flag, statistics)."""
    t0 = int(t_end_ns - round(config.static_window_s * NS_PER_S))
    w = imu.between(t0, int(t_end_ns) + 1)
    info: dict = {"samples": len(w)}
    if len(w) < 10 or w.t_ns[0] - t0 > 0.1 * config.static_window_s * NS_PER_S:
        return False, info | {"why": "IMU does not cover the static window"}
    sg = np.std(w.gyro_rad_s, axis=0).max()
    sa = np.std(w.acc_m_s2, axis=0).max()
    thr_g, thr_a = config.static_gyro_std_max_rad_s, config.static_acc_std_max_m_s2
    if noise is not None:
        thr_g = max(thr_g, 5 * noise.gyroscope_noise_density * np.sqrt(noise.rate_hz))
        thr_a = max(thr_a, 5 * noise.accelerometer_noise_density * np.sqrt(noise.rate_hz))
    dg = abs(np.linalg.norm(w.acc_m_s2.mean(axis=0)) - gravity_m_s2)
    info.update({"gyro_std_rad_s": float(sg), "acc_std_m_s2": float(sa), "gyro_thr": thr_g,
                 "acc_thr": thr_a, "acc_norm_minus_g": float(dg)})
    info["imu_quiet"] = bool(sg < thr_g and sa < thr_a)
    info["not_accelerating"] = bool(dg < thr_a + 0.3)
    info["vibration_ok"] = bool(sa < config.static_max_acc_vibration_m_s2)
    return bool(info["imu_quiet"] and info["not_accelerating"]), info


def images_still(frames, focal_px: float, config: InitConfig) -> tuple[bool, dict]:
    """The image part of the detection (module docstring): (flag, statistics)."""
    if len(frames) < 2:
        return False, {"why": "fewer than 2 frames"}
    t_new = frames[-1].t_ns
    t_lo = t_new - round(config.static_window_s * NS_PER_S)
    older = [f for f in frames[:-1] if f.t_ns >= t_lo] or [frames[-2]]
    span = (t_new - min(f.t_ns for f in older)) / NS_PER_S
    # include the oldest frame inside the window or just before it, so that a sparse keyframe
    # window ([f0, newest]) still tests the whole static period
    before = [f for f in frames[:-1] if f.t_ns < t_lo]
    if before:
        older = [before[-1]] + older
        span = (t_new - before[-1].t_ns) / NS_PER_S
    motion = []
    for f in older:
        _, ia, ib = np.intersect1d(f.feature_ids, frames[-1].feature_ids, return_indices=True)
        d = np.linalg.norm(f.xy_norm[ia] - frames[-1].xy_norm[ib], axis=1)
        d = d[np.isfinite(d)]
        motion.append(focal_px * float(np.median(d)) if d.size else np.inf)
    m = float(max(motion))
    info = {"image_motion_px": m, "image_span_s": float(span)}
    return bool(m < config.static_max_parallax_px and span >= 0.8 * config.static_window_s), info


def at_rest(imu: ImuSamples, frames, t_end_ns: int, noise: ImuNoise | None, config: InitConfig,
            gravity_m_s2: float, focal_px: float) -> tuple[bool, dict]:
    """At rest over ``[t_end - static_window_s, t_end]`` (module docstring): the images still
    (``frames``, the newest last; fewer than 2: the IMU alone decides), not accelerating, and
    the IMU quiet or (``static_require_quiet_imu`` False) vibrating below
    ``static_max_acc_vibration_m_s2``. Returns (flag, statistics). The static initialization
    and the window's zero-velocity prior both ask this."""
    quiet, info = detect_static(imu, t_end_ns, noise, config, gravity_m_s2)
    if len(frames) < 2:
        return quiet, info
    still, vinfo = images_still(frames, focal_px, config)
    info.update(vinfo)
    imu_ok = info.get("imu_quiet", False) or (not config.static_require_quiet_imu and info.get("vibration_ok", False))
    return bool(still and imu_ok and info.get("not_accelerating", False)), info


def static_states(imu: ImuSamples, t_end_ns: int, config: InitConfig):
    """(R_W_B, b_g, mean acc) from the static window ending at ``t_end_ns``."""
    t0 = int(t_end_ns - round(config.static_window_s * NS_PER_S))
    w = imu.between(t0, int(t_end_ns) + 1)
    acc = w.acc_m_s2.mean(axis=0)
    return gravity_aligned_rotation(acc), w.gyro_rad_s.mean(axis=0), acc
