"""A rolling-shutter visual-inertial sequence made without the project's simulator.

The acceptance of issues 13 and 19 has to hold on sequences the estimator was not developed
on. This generator shares no code with ``gtsam_rsvio.simulation`` (only numpy): another motion
model, another camera, other rates and noise, written in the EuRoC / ASL layout with a
``features/data.csv`` that ``gtsam-rsvio run`` reads like any dataset.

Maths
-----
Motion (hand-held, in a room 10 m x 8 m x 3 m): position and the Z-Y-X Euler angles
(yaw psi, pitch theta, roll phi) are each a constant plus a sum of sinusoids
``sum_i A_i sin(2 pi f_i t + c_i)`` with random phases, so every derivative is analytic:
``p'' = -sum_i A_i (2 pi f_i)^2 sin(.)``. A slow yaw sweep of +-1.3 rad turns the camera around
the room; the shake adds 1.5-3.5 Hz (``--speed`` scales amplitudes and frequencies). The body
rotation is ``R_W_B = Rz(psi) Ry(theta) Rx(phi)`` and its body rate, from the Euler rates,

    omega_B = [phi' - psi' sin(theta),
               theta' cos(phi) + psi' cos(theta) sin(phi),
               -theta' sin(phi) + psi' cos(theta) cos(phi)].

IMU (body = IMU frame): ``gyro = omega_B + b_g + n_g``, ``acc = R_W_B^T (p'' - g_W) + b_a + n_a``
with ``g_W = (0, 0, -9.81)``, white noise of density ``sigma`` (per sample ``sigma sqrt(rate)``)
and biases walking with density ``sigma_b`` (per step ``sigma_b / sqrt(rate)``).

Camera: pinhole with radial-tangential distortion (k1, k2, p1, p2), looking along body x
(``R_B_C`` columns: camera x = -body y, y = -body z, z = body x), offset from the IMU by a lever
arm. Rolling shutter: row v of the image stamped ``t_cam`` (its first row) is exposed at IMU
time ``t = t_cam + offset + v td`` (``t_imu = t_cam + offset``: the conventions' sign; "stamps
6 ms late" is ``offset = -6 ms``). A landmark's row is the fixed point of
``v = row(project(T_W_C(t_cam + offset + v td)^-1 P))``, found by iterating from the middle
row (each step shrinks the error by ``td |dv/dt| << 1``; 6 steps reach 1e-9 px here).

Tracks: landmarks on the walls, floor and ceiling; a landmark's observations in consecutive
frames form one track (one id); a track ends when the point leaves the image or, at random, with
probability ``--drop`` per frame (a KLT loss); the point seen again gets a new id. At most
``--max-features`` per frame, tracks kept first. Pixel noise is Gaussian.

Run: ``python benchmarks/independent_sequence.py OUT [--seed 0] [--seconds 30] [--offset-ms -6]
[--line-delay-us 20] [--speed 1.0]``. Used by ``benchmarks/independent.py``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

G_W = np.array([0.0, 0.0, -9.81])
T0_NS = 1_700_000_000_000_000_000
ROOM_M = np.array([10.0, 8.0, 3.0])       # x, y, z extent, centred at (0, 0, 1.5)


@dataclass(frozen=True)
class Setup:
    seconds: float = 30.0
    seed: int = 0
    speed: float = 1.0                 # scales motion amplitudes and frequencies
    offset_s: float = -6e-3            # t_imu = t_cam + offset
    line_delay_s: float = 20e-6        # per row
    width: int = 1280
    height: int = 720
    fx: float = 800.0
    fy: float = 795.0
    cx: float = 637.0
    cy: float = 362.0
    dist: tuple = (-0.12, 0.04, 2e-4, -1e-4)
    camera_hz: float = 25.0
    imu_hz: float = 400.0
    gyro_nd: float = 3e-4              # rad/s/sqrt(Hz)
    acc_nd: float = 3e-3               # m/s^2/sqrt(Hz)
    gyro_rw: float = 2e-5              # rad/s^2/sqrt(Hz)
    acc_rw: float = 3e-4               # m/s^3/sqrt(Hz)
    pixel_sigma: float = 0.7
    landmarks: int = 4000
    max_features: int = 180
    drop: float = 0.02
    lever_m: tuple = (0.06, 0.012, -0.025)


def _sines(rng, n, amp, f_lo, f_hi):
    return rng.uniform(0.5, 1.0, n) * amp, rng.uniform(f_lo, f_hi, n), rng.uniform(0, 2 * np.pi, n)


class Motion:
    """Position and Euler angles as constants plus sums of sinusoids (module docstring)."""

    def __init__(self, rng, speed: float):
        s = speed
        self.terms = {
            # (axis): list of (A, f, c) arrays; slow wander + walking sway + shake
            "x": [_sines(rng, 2, 1.6, 0.03 * s, 0.08 * s), _sines(rng, 2, 0.015 * s, 1.5 * s, 3.0 * s)],
            "y": [_sines(rng, 2, 1.3, 0.03 * s, 0.08 * s), _sines(rng, 2, 0.015 * s, 1.5 * s, 3.0 * s)],
            "z": [_sines(rng, 2, 0.25, 0.1 * s, 0.3 * s), _sines(rng, 2, 0.01 * s, 1.5 * s, 3.0 * s)],
            "yaw": [_sines(rng, 2, 1.3, 0.04 * s, 0.1 * s), _sines(rng, 2, 0.06 * s, 1.8 * s, 3.5 * s)],
            "pitch": [_sines(rng, 2, 0.2, 0.1 * s, 0.3 * s), _sines(rng, 2, 0.05 * s, 1.8 * s, 3.5 * s)],
            "roll": [_sines(rng, 2, 0.15, 0.1 * s, 0.3 * s), _sines(rng, 2, 0.04 * s, 1.8 * s, 3.5 * s)],
        }
        self.const = {"x": 0.0, "y": 0.0, "z": 1.4, "yaw": rng.uniform(-np.pi, np.pi), "pitch": 0.0, "roll": 0.0}

    def _eval(self, key, t, order):
        out = np.full_like(t, self.const[key] if order == 0 else 0.0)
        for A, f, c in self.terms[key]:
            w = 2 * np.pi * f
            arg = w[None, :] * t[:, None] + c[None, :]
            if order == 0:
                out += (A * np.sin(arg)).sum(1)
            elif order == 1:
                out += (A * w * np.cos(arg)).sum(1)
            else:
                out += (-A * w * w * np.sin(arg)).sum(1)
        return out

    def pose(self, t):
        p = np.stack([self._eval(k, t, 0) for k in "xyz"], 1)
        return euler_R(self._eval("yaw", t, 0), self._eval("pitch", t, 0), self._eval("roll", t, 0)), p

    def acc_W(self, t):
        return np.stack([self._eval(k, t, 2) for k in "xyz"], 1)

    def vel_W(self, t):
        return np.stack([self._eval(k, t, 1) for k in "xyz"], 1)

    def omega_B(self, t):
        psi, th, ph = (self._eval(k, t, 0) for k in ("yaw", "pitch", "roll"))
        dpsi, dth, dph = (self._eval(k, t, 1) for k in ("yaw", "pitch", "roll"))
        return np.stack([dph - dpsi * np.sin(th),
                         dth * np.cos(ph) + dpsi * np.cos(th) * np.sin(ph),
                         -dth * np.sin(ph) + dpsi * np.cos(th) * np.cos(ph)], 1)


def euler_R(yaw, pitch, roll):
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    R = np.empty(yaw.shape + (3, 3))
    R[:, 0] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], 1)
    R[:, 1] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], 1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], 1)
    return R


def quat_wxyz(R):
    """Rotation matrices to unit quaternions (w >= 0), Shepperd's method."""
    out = np.empty((len(R), 4))
    for i, m in enumerate(R):
        tr = np.trace(m)
        k = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
        if k == 0:
            s = 2 * np.sqrt(1 + tr)
            q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif k == 1:
            s = 2 * np.sqrt(1 + m[0, 0] - m[1, 1] - m[2, 2])
            q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif k == 2:
            s = 2 * np.sqrt(1 - m[0, 0] + m[1, 1] - m[2, 2])
            q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2 * np.sqrt(1 - m[0, 0] - m[1, 1] + m[2, 2])
            q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        q = np.array(q)
        out[i] = q if q[0] >= 0 else -q
    return out


def room_landmarks(rng, n):
    """Points on the six surfaces of the room, in proportion to their areas."""
    lo, hi = -ROOM_M / 2 + np.array([0, 0, 1.5]), ROOM_M / 2 + np.array([0, 0, 1.5])
    areas = np.array([ROOM_M[1] * ROOM_M[2]] * 2 + [ROOM_M[0] * ROOM_M[2]] * 2 + [ROOM_M[0] * ROOM_M[1]] * 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    P = rng.uniform(lo, hi, (n, 3))
    axis = face // 2
    P[np.arange(n), axis] = np.where(face % 2 == 0, lo[axis], hi[axis])
    return P


R_B_C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def distort(xn, dist):
    k1, k2, p1, p2 = dist
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], 1)


def project_rolling(motion: Motion, su: Setup, P: np.ndarray, t_first_imu_s: float):
    """Pixels (u, v) of world points ``P`` in the frame whose first row is exposed at
    ``t_first_imu_s``, and which are valid (in front, inside the image with 2 px margin)."""
    p_B_C = np.asarray(su.lever_m)
    v = np.full(len(P), su.height / 2.0)
    for _ in range(6):
        t = t_first_imu_s + v * su.line_delay_s
        R, p = motion.pose(t)
        R_W_C = R @ R_B_C
        p_W_C = p + np.einsum("nij,j->ni", R, p_B_C)
        X = np.einsum("nji,nj->ni", R_W_C, P - p_W_C)
        z = X[:, 2]
        zs = np.where(z > 0.3, z, 1.0)
        xd = distort(X[:, :2] / zs[:, None], su.dist)
        uv = np.stack([su.fx * xd[:, 0] + su.cx, su.fy * xd[:, 1] + su.cy], 1)
        v = np.clip(uv[:, 1], -50.0, su.height + 50.0)
    r_n = np.hypot(*(X[:, :2] / zs[:, None]).T)
    ok = (z > 0.3) & (r_n < 1.0) & (uv[:, 0] > 2) & (uv[:, 0] < su.width - 3) & (uv[:, 1] > 2) & (uv[:, 1] < su.height - 3)
    return uv, ok


def generate(out: str | Path, su: Setup) -> Path:
    rng = np.random.default_rng(su.seed)
    motion = Motion(rng, su.speed)
    out = Path(out)
    mav = out / "mav0"
    for d in ("imu0", "cam0", "features", "state_groundtruth_estimate0"):
        (mav / d).mkdir(parents=True, exist_ok=True)
    # IMU
    n_imu = int(su.seconds * su.imu_hz)
    t_imu_ns = T0_NS + np.round(np.arange(n_imu) * 1e9 / su.imu_hz).astype(np.int64)
    t = (t_imu_ns - T0_NS) * 1e-9
    R, p = motion.pose(t)
    step = 1.0 / su.imu_hz
    b_g = np.array([0.012, -0.007, 0.004]) + np.cumsum(rng.normal(0, su.gyro_rw * np.sqrt(step), (n_imu, 3)), 0)
    b_a = np.array([0.06, -0.04, 0.05]) + np.cumsum(rng.normal(0, su.acc_rw * np.sqrt(step), (n_imu, 3)), 0)
    gyro = motion.omega_B(t) + b_g + rng.normal(0, su.gyro_nd * np.sqrt(su.imu_hz), (n_imu, 3))
    f_B = np.einsum("nji,nj->ni", R, motion.acc_W(t) - G_W)
    acc = f_B + b_a + rng.normal(0, su.acc_nd * np.sqrt(su.imu_hz), (n_imu, 3))
    with open(mav / "imu0" / "data.csv", "w") as fh:
        fh.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                 "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n")
        for k in range(n_imu):
            fh.write(f"{t_imu_ns[k]}," + ",".join(f"{x:.9g}" for x in (*gyro[k], *acc[k])) + "\n")
    (mav / "imu0" / "sensor.yaml").write_text(
        "sensor_type: imu\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, "
        f"0.0, 0.0, 0.0, 0.0, 1.0]\nrate_hz: {su.imu_hz:g}\ngyroscope_noise_density: {su.gyro_nd:g}\n"
        f"gyroscope_random_walk: {su.gyro_rw:g}\naccelerometer_noise_density: {su.acc_nd:g}\n"
        f"accelerometer_random_walk: {su.acc_rw:g}\n")
    q = quat_wxyz(R)
    v_W = motion.vel_W(t)
    with open(mav / "state_groundtruth_estimate0" / "data.csv", "w") as fh:
        fh.write("#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],"
                 "v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],"
                 "b_w_RS_S_z [rad s^-1],b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]\n")
        for k in range(n_imu):
            fh.write(f"{t_imu_ns[k]}," + ",".join(f"{x:.9g}" for x in (*p[k], *q[k], *v_W[k], *b_g[k], *b_a[k])) + "\n")
    # camera
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_B_C, su.lever_m
    (mav / "cam0" / "sensor.yaml").write_text(
        "sensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [" + ", ".join(f"{x:.12g}" for x in T.ravel()) + "]\n"
        f"rate_hz: {su.camera_hz:g}\nresolution: [{su.width}, {su.height}]\ncamera_model: pinhole\n"
        f"intrinsics: [{su.fx:g}, {su.fy:g}, {su.cx:g}, {su.cy:g}]\ndistortion_model: radial-tangential\n"
        "distortion_coefficients: [" + ", ".join(f"{x:g}" for x in su.dist) + "]\n")
    P = room_landmarks(rng, su.landmarks)
    # frames: the first row of frame k exposed at IMU time t_first; stamped t_first - offset
    margin = su.height * su.line_delay_s + abs(su.offset_s) + 0.05
    t_first = np.arange(0.5, su.seconds - margin, 1.0 / su.camera_hz)
    stamps = T0_NS + np.round((t_first - su.offset_s) * 1e9).astype(np.int64)
    track = -np.ones(len(P), dtype=np.int64)      # current track id per landmark (-1: none)
    next_id = 0
    rows = []
    for k, tf in enumerate(t_first):
        uv, ok = project_rolling(motion, su, P, float(tf))
        alive = ok & (track >= 0) & (rng.random(len(P)) >= su.drop)
        track[~alive] = -1
        n_new = su.max_features - int(alive.sum())
        cand = np.flatnonzero(ok & ~alive)
        if n_new > 0 and cand.size:
            pick = rng.choice(cand, min(n_new, cand.size), replace=False)
            track[pick] = next_id + np.arange(pick.size)
            next_id += pick.size
        for i in np.flatnonzero(track >= 0):
            u, v = uv[i] + rng.normal(0, su.pixel_sigma, 2)
            if 2 < u < su.width - 3 and 2 < v < su.height - 3:
                rows.append((stamps[k], int(track[i]), u, v))
    rows.sort(key=lambda r: (r[0], r[1]))
    with open(mav / "cam0" / "data.csv", "w") as fh:
        fh.write("#timestamp [ns],filename\n")
        for s in stamps:
            fh.write(f"{s},{s}.png\n")
    with open(mav / "features" / "data.csv", "w") as fh:
        fh.write("#timestamp [ns],feature_id,u [px],v [px]\n")
        for s, i, u, v in rows:
            fh.write(f"{s},{i},{u:.9f},{v:.9f}\n")
    (out / "truth.txt").write_text(f"{su}\n")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--offset-ms", type=float, default=-6.0)
    ap.add_argument("--line-delay-us", type=float, default=20.0)
    ap.add_argument("--speed", type=float, default=1.0)
    a = ap.parse_args()
    su = Setup(seconds=a.seconds, seed=a.seed, offset_s=a.offset_ms * 1e-3, line_delay_s=a.line_delay_us * 1e-6,
               speed=a.speed)
    print(generate(a.out, su))


if __name__ == "__main__":
    main()
