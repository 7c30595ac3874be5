"""The truth trajectories: ``fast-1 .. slow-2`` (WHU-RSVI's design: two shapes x three speeds) and
``mixed-1`` (slow, then fast, then slow: what one knot spacing cannot serve, issue 19).

Each truth trajectory IS a :class:`~gtsam_rsvio.trajectory.spline.SplitSpline` (knot spacing
``TRUTH_KNOT_DT_S`` = 0.01 s), so poses, ``omega_B``, ``acc_W`` and their derivatives all come
from one C2 object and are mutually consistent to rounding. Its control points are samples of a
smooth analytic design ``(R_d(t), p_d(t))``: control point k holds the design at the knot time
``t_origin + (k - 1) dt`` (the pose at ``u = 0`` of segment i lies near control point i + 1).
The B-spline smooths the design slightly (amplitude loss ``~ (2 pi f dt)^2 / 6 < 1.2 %`` at the
highest design frequency, 4.2 Hz); the spline, not the design, is the truth.

Scene: a room ``ROOM_MIN_M .. ROOM_MAX_M`` = 8 m x 6 m x 3 m, z up, trajectory centred at
(0, 0, 1.4) m. Body frame B: x forward, y left, z up; the default camera looks along body x.

Design, with ``phi(t)`` a warped time that is 0 while the device rests (first ``STILL_S`` s)
and ramps up over ``RAMP_S`` s with a C2 quintic smoothstep ``e(t)`` (so the motion starts
from rest), and the hand shake multiplied by ``e(t)``:

- shape 1 ("loop"): ellipse ``p = (1.8 cos w phi, 1.2 sin w phi, 1.4 + 0.15 sin 2 w phi)``, the
  camera looking across the room (yaw = polar angle of p + 2.2 rad, between the direction of
  travel and the centre, plus a sway ``0.3 sin(w phi / 2)``): the optical axis meets a wall
  2.9-6.3 m away (shape 2: 2.1-6.4 m).
- shape 2 ("eight"): lemniscate ``p = (0.8 sin w phi, 1.6 sin 2 w phi, 1.3 + 0.3 sin 3 w phi)``,
  the camera facing the +x wall with yaw ``0.8 sin(w phi)``, pitch ``0.25 sin(2 w phi)``.
- hand shake (both): rotation vector and position offsets as sums of two sinusoids per axis at
  incommensurate frequencies; amplitude and frequency grow with speed.

Speeds: ``w = 2 pi / lap_s`` with lap 7 s (fast), 12 s (medium), 24 s (slow); shake
(rotation amplitude, position amplitude, base frequency) 0.10 rad, 12 mm, 2.2 Hz (fast), 0.05 rad,
6 mm, 1.2 Hz (medium), 0.025 rad, 4 mm, 0.6 Hz (slow).

Mixed (``mixed-1``): slow-1's design whose lap rate, shake amplitudes and shake frequency move
to fast-1's between ``MIXED_FAST_S`` = 20 s and 40 s, blended over ``MIXED_BLEND_S`` = 2 s by the
same quintic smoothstep ``m(t)`` in [0, 1]: every rate ``r`` in the design becomes
``r_slow + m(t) (r_fast - r_slow)`` and every phase its integral, ``a(t) = int_0^t w(s) e(s) ds``
and ``2 pi int_0^t f(s) ds`` for the shake (computed on a 1 ms grid by the trapezoid rule: before
18 s its design is slow-1's to 3e-8 m), which the truth spline samples at its control points. Outside the fast interval it is slow-1's motion with a phase offset.

Measured over 60 s at 1 kHz by :func:`profile_statistics` (``python -m
gtsam_rsvio.simulation.profiles`` prints this table); |acc_W| is the kinematic acceleration
(gravity excluded):

| profile | peak |omega_B| rad/s | RMS |omega_B| rad/s | peak |acc_W| m/s^2 | RMS |acc_W| m/s^2 | peak speed m/s |
|---|---|---|---|---|---|
| fast-1 | 5.53 | 2.94 | 14.45 | 7.88 | 2.11 |
| medium-1 | 1.76 | 0.94 | 2.39 | 1.24 | 1.08 |
| slow-1 | 0.64 | 0.34 | 0.41 | 0.22 | 0.51 |
| fast-2 | 5.51 | 2.85 | 16.40 | 8.71 | 3.51 |
| medium-2 | 1.63 | 0.84 | 3.15 | 1.77 | 1.87 |
| slow-2 | 0.51 | 0.26 | 0.84 | 0.40 | 0.91 |
| mixed-1 | 5.26 | 1.64 | 14.36 | 4.31 | 2.10 |
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.trajectory.spline import SplitSpline

TRUTH_KNOT_DT_S = 0.01
ROOM_MIN_M = np.array([-4.0, -3.0, 0.0])
ROOM_MAX_M = np.array([4.0, 3.0, 3.0])
STILL_S = 1.0
RAMP_S = 2.0
MIXED_FAST_S = (20.0, 40.0)
MIXED_BLEND_S = 2.0


@dataclass(frozen=True)
class Profile:
    """One design: shape 1 or 2, lap period, shake amplitudes and base frequency."""

    name: str
    shape: int
    lap_s: float
    shake_rot_rad: float      # amplitude of each rotation-shake sinusoid
    shake_pos_m: float        # amplitude of each position-shake sinusoid
    shake_hz: float           # base frequency of the shake
    # mixed: the profile whose rates the design takes between fast_s (s since the IMU start)
    fast: "Profile | None" = None
    fast_s: tuple = ()


PROFILES = {
    "fast-1": Profile("fast-1", 1, 7.0, 0.10, 0.012, 2.2),
    "medium-1": Profile("medium-1", 1, 12.0, 0.05, 0.006, 1.2),
    "slow-1": Profile("slow-1", 1, 24.0, 0.025, 0.004, 0.6),
    "fast-2": Profile("fast-2", 2, 7.0, 0.10, 0.012, 2.2),
    "medium-2": Profile("medium-2", 2, 12.0, 0.05, 0.006, 1.2),
    "slow-2": Profile("slow-2", 2, 24.0, 0.025, 0.004, 0.6),
}
PROFILES["mixed-1"] = Profile("mixed-1", 1, 24.0, 0.025, 0.004, 0.6, fast=PROFILES["fast-1"], fast_s=MIXED_FAST_S)

# per-axis multipliers of the shake frequency (two sinusoids per axis) and fixed phases
_SHAKE_FREQ = np.array([[1.00, 1.73], [1.19, 0.61], [0.87, 1.41]])
_SHAKE_PHASE = np.array([[0.3, 2.1], [1.7, 4.0], [5.2, 0.9]])


def _envelope(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e(t) (quintic smoothstep from 0 at STILL_S to 1 at STILL_S + RAMP_S) and phi(t) = int e."""
    x = np.clip((t - STILL_S) / RAMP_S, 0.0, 1.0)
    e = x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
    phi = RAMP_S * (x ** 6 - 3.0 * x ** 5 + 2.5 * x ** 4) + np.maximum(t - STILL_S - RAMP_S, 0.0)
    return e, phi


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)


def _fast_share(t: np.ndarray, fast_s: tuple) -> np.ndarray:
    """m(t): 0 before fast_s[0], 1 from fast_s[0] + MIXED_BLEND_S to fast_s[1] - MIXED_BLEND_S, 0 after."""
    return _smoothstep((t - fast_s[0]) / MIXED_BLEND_S) * _smoothstep((fast_s[1] - t) / MIXED_BLEND_S)


def _integral(t: np.ndarray, rate) -> np.ndarray:
    """int_0^t rate(s) ds at each t (trapezoid on a 1 ms grid, interpolated)."""
    lo, hi = min(float(t.min()), 0.0), max(float(t.max()), 0.0)
    grid = np.linspace(lo, hi, int(np.ceil((hi - lo) / 1e-3)) + 2)
    r = rate(grid)
    F = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(grid))])
    F -= np.interp(0.0, grid, F)
    return np.interp(t, grid, F)


def _phases(profile: Profile, t: np.ndarray, phi: np.ndarray):
    """(lap angle a(t), shake cycles int f dt, rotation and position shake amplitudes) of the design."""
    w = 2.0 * np.pi / profile.lap_s
    if profile.fast is None:
        return w * phi, None, profile.shake_rot_rad, profile.shake_pos_m
    f = profile.fast
    wf = 2.0 * np.pi / f.lap_s

    def blend(slow, fast, tt):
        return slow + _fast_share(tt, profile.fast_s) * (fast - slow)

    a = _integral(t, lambda tt: _envelope(tt)[0] * blend(w, wf, tt))
    cycles = _integral(t, lambda tt: blend(profile.shake_hz, f.shake_hz, tt))
    return (a, cycles, blend(profile.shake_rot_rad, f.shake_rot_rad, t)[:, None],
            blend(profile.shake_pos_m, f.shake_pos_m, t)[:, None])


def _rpy_to_R(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), vectorized (N,3,3)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def _exp_batch(w: np.ndarray) -> np.ndarray:
    """Rodrigues for (N,3) rotation vectors."""
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th ** 2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th ** 2 / 24.0, (1.0 - np.cos(ths)) / ths ** 2)
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def design_pose(profile: Profile, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The analytic design ``(R_W_B (N,3,3), p_W_B (N,3))`` at times t (s since the IMU start)."""
    t = np.asarray(t_s, dtype=np.float64)
    e, phi = _envelope(t)
    a, cycles, amp_rot, amp_pos = _phases(profile, t, phi)
    if profile.shape == 1:
        p = np.stack([1.8 * np.cos(a), 1.2 * np.sin(a), 1.4 + 0.15 * np.sin(2 * a)], axis=1)
        yaw = np.arctan2(1.2 * np.sin(a), 1.8 * np.cos(a)) + 2.2 + 0.3 * np.sin(0.5 * a)
        # arctan2 of an ellipse point is smooth except for its 2 pi wrap, which Rz ignores
        pitch = 0.10 * np.sin(3 * a)
        roll = 0.05 * np.sin(2 * a)
    elif profile.shape == 2:
        p = np.stack([0.8 * np.sin(a), 1.6 * np.sin(2 * a), 1.3 + 0.3 * np.sin(3 * a)], axis=1)
        yaw = 0.8 * np.sin(a)
        pitch = 0.25 * np.sin(2 * a)
        roll = 0.10 * np.sin(a + 0.5)
    else:  # pragma: no cover - PROFILES holds only shapes 1 and 2
        raise ConfigError(f"unknown shape {profile.shape}")
    if cycles is None:    # one shake frequency: the closed form (the six profiles' truth, bit for bit)
        arg = 2.0 * np.pi * profile.shake_hz * _SHAKE_FREQ[None] * t[:, None, None] + _SHAKE_PHASE[None]
        arg_p = (2.0 * np.pi * profile.shake_hz * 1.1 * _SHAKE_FREQ[None, ::-1] * t[:, None, None]
                 + _SHAKE_PHASE[None, :, ::-1])
    else:
        arg = 2.0 * np.pi * _SHAKE_FREQ[None] * cycles[:, None, None] + _SHAKE_PHASE[None]
        arg_p = 2.0 * np.pi * 1.1 * _SHAKE_FREQ[None, ::-1] * cycles[:, None, None] + _SHAKE_PHASE[None, :, ::-1]
    shake = np.sin(arg).sum(axis=2) * e[:, None]   # (N,3), each axis in [-2, 2]
    shake_p = np.sin(arg_p).sum(axis=2) * e[:, None]
    R = _rpy_to_R(roll, pitch, yaw) @ _exp_batch(amp_rot * shake)
    p = p + amp_pos * shake_p
    return R, p


def profile_by_name(name: str) -> Profile:
    if name not in PROFILES:
        raise ConfigError(f"profile {name!r} unknown; choose one of {sorted(PROFILES)}")
    return PROFILES[name]


def truth_spline(name: str, t_start_s: float, t_end_s: float, dt_s: float = TRUTH_KNOT_DT_S,
                 time_warp=None) -> SplitSpline:
    """The truth trajectory of profile ``name`` as a spline valid on at least [t_start, t_end].

    ``time_warp``: optional smooth non-decreasing map t -> design time (vectorized); the control
    points then hold ``design_pose(time_warp(t_cp))`` (used by the ``rest`` fault of
    :mod:`~gtsam_rsvio.simulation.faults` to hold the pose still)."""
    profile = profile_by_name(name)
    if not t_end_s > t_start_s:
        raise ConfigError(f"truth interval end {t_end_s} s is not after its start {t_start_s} s")
    n = int(np.ceil((t_end_s - t_start_s) / dt_s)) + 4
    t_cp = t_start_s + (np.arange(n) - 1) * dt_s
    R, p = design_pose(profile, t_cp if time_warp is None else np.asarray(time_warp(t_cp), dtype=np.float64))
    return SplitSpline(dt_s, t_start_s, R, p)


def profile_statistics(name: str, duration_s: float = 60.0, rate_hz: float = 1000.0) -> dict:
    """Peak and RMS of |omega_B| (rad/s), |acc_W| (m/s^2, gravity excluded) and peak |v_W_B|."""
    spline = truth_spline(name, -0.1, duration_s + 0.1)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    ev = spline.evaluate(t)
    w = np.linalg.norm(ev.omega_B, axis=1)
    a = np.linalg.norm(ev.acc_W, axis=1)
    v = np.linalg.norm(ev.v_W_B, axis=1)
    inside = np.all((ev.p_W_B > ROOM_MIN_M + 0.3) & (ev.p_W_B < ROOM_MAX_M - 0.3))
    return {
        "peak_omega_rad_s": float(w.max()), "rms_omega_rad_s": float(np.sqrt(np.mean(w ** 2))),
        "peak_acc_m_s2": float(a.max()), "rms_acc_m_s2": float(np.sqrt(np.mean(a ** 2))),
        "peak_speed_m_s": float(v.max()), "inside_room": bool(inside),
    }


def statistics_table(duration_s: float = 60.0) -> str:
    rows = []
    for name in PROFILES:
        s = profile_statistics(name, duration_s)
        rows.append(f"| {name} | {s['peak_omega_rad_s']:.2f} | {s['rms_omega_rad_s']:.2f} | "
                    f"{s['peak_acc_m_s2']:.2f} | {s['rms_acc_m_s2']:.2f} | {s['peak_speed_m_s']:.2f} |")
    return "\n".join(rows)


if __name__ == "__main__":  # pragma: no cover
    print(statistics_table())
