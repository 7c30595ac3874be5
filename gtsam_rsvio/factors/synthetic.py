"""Noise-free synthetic data made from a known spline, for the factors' tests, benchmark and example.

Not a simulator (``gtsam_rsvio.simulation`` is): just enough scene to check that every factor is
zero at the truth and to time a realistic window.

- :func:`wavy_spline`: a smooth, fast trajectory (sinusoidal rotation vector and position);
- :func:`observe_rs`: rolling-shutter projections whose row is consistent with its own exposure
  time, ``v = row(T_W_C(t_frame + v * td)^-1 p_W)``, solved by fixed-point iteration (a
  contraction with factor ~ td * |dv/dt| ~ 1e-2 for our motions; iterated to 1e-12 px);
- :func:`imu_from_spline`: IMU samples from the spline's omega_B and acc_W (``conventions.md``:
  ``a_meas = R_W_B^T (acc_W - g_W) + b_a``, ``omega_meas = omega_B + b_g``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.errors import RsvioError
from gtsam_rsvio.trajectory.so3 import exp_np
from gtsam_rsvio.trajectory.knots import KnotLayout
from gtsam_rsvio.trajectory.spline import SplitSpline

G_W = np.array([0.0, 0.0, -9.81])


def wavy_spline(n_cp: int, dt_s: float, seed: int = 0, rot_amp_rad: float = 0.6,
                pos_amp_m: float = 0.5, freq_hz: float = 1.0, t_origin_s: float = 0.0,
                nonuniform: bool = False) -> SplitSpline:
    """Control points sampled from R = Exp(a sin(w t + phi)) R0 (camera looking along +x of W)
    and p = b sin(w' t + phi') with seeded amplitudes and phases. ``nonuniform``: knots
    ``-2 .. n_cp - 1`` spaced ``dt_s`` times seeded factors in [0.5, 1.6) (knot 0 at
    ``t_origin_s``), on a :class:`~gtsam_rsvio.trajectory.knots.KnotLayout`."""
    rng = np.random.default_rng(seed)
    if nonuniform:
        steps = dt_s * np.random.default_rng(seed + 500).uniform(0.5, 1.6, size=n_cp + 1)
        knots = np.concatenate([[0.0], np.cumsum(steps)])
        knots = t_origin_s + knots - knots[2]            # knot k at knots[k + 2]
        t = knots[1:n_cp + 1]                             # control point k near knot k - 1
    else:
        t = t_origin_s + (np.arange(n_cp) - 1) * dt_s
    ph = rng.uniform(0, 2 * np.pi, size=6)
    fr = freq_hz * rng.uniform(0.7, 1.3, size=6) * 2 * np.pi
    # body z (camera optical axis with the default extrinsic) looks along world +x
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    R = np.array([exp_np(rot_amp_rad * np.sin(fr[:3] * tk + ph[:3]) * [0.5, 1.0, 0.8]) @ R0 for tk in t])
    p = np.array([pos_amp_m * np.sin(fr[3:] * tk + ph[3:]) for tk in t])
    if nonuniform:
        return SplitSpline.on_knots(KnotLayout(knots, first_knot=-2), R, p)
    return SplitSpline(dt_s, t_origin_s, R, p)


def landmarks_in_view(n: int, seed: int = 1, depth_m=(3.0, 8.0), spread: float = 0.6) -> np.ndarray:
    """Points ahead along world +x (where :func:`wavy_spline` looks), (n,3) m."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(*depth_m, size=n)
    yz = rng.uniform(-spread, spread, size=(n, 2)) * x[:, None]
    return np.column_stack([x, yz])


def _project(spline, R_BC, p_BC, camera, p_W, t):
    ev = spline.evaluate(t)
    R, p = ev.R_W_B[0], ev.p_W_B[0]
    p_C = R_BC.T @ (R.T @ (p_W - p) - p_BC)
    if p_C[2] <= 0.05:
        return None, None
    xy = p_C[:2] / p_C[2]
    return xy, camera.distort(xy[None])[0]


def observe_rs(spline: SplitSpline, R_BC, p_BC, camera, p_W: np.ndarray, t_frame_s: float,
               line_delay_s: float, tol_px: float = 1e-12, max_iter: int = 100):
    """The RS observation of ``p_W`` in the frame starting at ``t_frame_s``.

    Returns ``(xy (2,), uv (2,))`` (normalized plane and raw pixel) or ``None`` if the point is
    behind the camera or outside the image. The row satisfies ``uv[1] = v`` with the pose at
    ``t_frame + v * line_delay`` to ``tol_px``.
    """
    v = 0.0
    for _ in range(max_iter):
        t = t_frame_s + max(v, 0.0) * line_delay_s
        if not spline.t_min <= t < spline.t_max:
            return None
        xy, uv = _project(spline, R_BC, p_BC, camera, p_W, t)
        if xy is None:
            return None
        if abs(uv[1] - v) < tol_px:
            break
        v = uv[1]
    else:
        raise RsvioError(f"row fixed point did not converge for point {p_W} at t={t_frame_s}")
    if not camera.in_image(uv[None])[0]:
        return None
    return xy, uv


@dataclass
class ImuSamples:
    t_s: np.ndarray        # (N,) IMU times
    gyro: np.ndarray       # (N,3) rad/s, body
    acc: np.ndarray        # (N,3) m/s^2, body (specific force)


def imu_from_spline(spline: SplitSpline, t_s: np.ndarray, b_a=np.zeros(3), b_g=np.zeros(3),
                    g_W: np.ndarray = G_W) -> ImuSamples:
    ev = spline.evaluate(np.asarray(t_s, dtype=np.float64))
    acc = np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - g_W) + b_a
    gyro = ev.omega_B + b_g
    return ImuSamples(np.asarray(t_s, dtype=np.float64), gyro, acc)


@dataclass
class Window:
    """A noise-free window: truth spline, camera rig, frames, landmark tracks and IMU samples."""

    spline: SplitSpline
    camera: object
    R_B_C: np.ndarray
    p_B_C: np.ndarray
    line_delay_s: float
    frame_times_s: np.ndarray
    p_W: dict            # landmark id -> (3,) world point
    tracks: dict         # landmark id -> list of (frame index, xy (2,), uv (2,))
    inv_depth: dict      # landmark id -> true inverse depth in its anchor camera
    imu: ImuSamples
    b_a: np.ndarray
    b_g: np.ndarray


def default_camera():
    from gtsam_rsvio.camera.models import RadTanCamera

    return RadTanCamera(fx=460.0, fy=460.0, cx=376.0, cy=240.0, width=752, height=480,
                        k1=-0.28, k2=0.07, p1=2e-4, p2=2e-5)


def default_extrinsic():
    """A small, non-trivial T_B_C (camera axes close to the body's)."""
    return exp_np(np.array([0.02, -0.015, 0.01])), np.array([0.03, -0.02, 0.01])


def make_window(seed: int = 0, n_frames: int = 11, frame_rate_hz: float = 20.0, n_features: int = 150,
                dt_knot_s: float = 0.05, imu_rate_hz: float = 200.0, line_delay_s: float = 40e-6,
                t_first_s: float = 0.1, camera=None, rot_amp_rad: float = 0.3,
                pos_amp_m: float = 0.3, freq_hz: float = 1.0, nonuniform: bool = False) -> Window:
    """A window of ``n_frames`` RS frames seeing ``n_features`` landmarks (each in >= 2 frames);
    ``nonuniform``: the spline's knots as :func:`wavy_spline`'s."""
    camera = camera or default_camera()
    R_BC, p_BC = default_extrinsic()
    duration = (n_frames - 1) / frame_rate_hz + camera.height * line_delay_s
    n_cp = int(np.ceil((t_first_s + duration) / (dt_knot_s * (0.5 if nonuniform else 1.0)))) + 5
    spline = wavy_spline(n_cp, dt_knot_s, seed, rot_amp_rad, pos_amp_m, freq_hz, nonuniform=nonuniform)
    frames = t_first_s + np.arange(n_frames) / frame_rate_hz
    rng = np.random.default_rng(seed + 1000)
    p_W, tracks, inv_depth = {}, {}, {}
    j = 0
    attempts = 0
    while len(tracks) < n_features:
        attempts += 1
        if attempts > 50 * n_features:
            raise RsvioError("could not place enough landmarks in view")
        pw = landmarks_in_view(1, seed=int(rng.integers(1 << 31)), spread=0.45)[0]
        obs = []
        for f, t in enumerate(frames):
            o = observe_rs(spline, R_BC, p_BC, camera, pw, t, line_delay_s)
            if o is not None:
                obs.append((f, o[0], o[1]))
        if len(obs) < 2:
            continue
        f0, _, uv0 = obs[0]
        ev = spline.evaluate(frames[f0] + uv0[1] * line_delay_s)
        p_C = R_BC.T @ (ev.R_W_B[0].T @ (pw - ev.p_W_B[0]) - p_BC)
        p_W[j], tracks[j], inv_depth[j] = pw, obs, 1.0 / p_C[2]
        j += 1
    b_a = np.array([0.05, -0.08, 0.1])
    b_g = np.array([0.004, -0.003, 0.002])
    t_imu = np.arange(frames[0], frames[-1] + camera.height * line_delay_s + 1e-9, 1.0 / imu_rate_hz)
    imu = imu_from_spline(spline, t_imu, b_a, b_g)
    return Window(spline, camera, R_BC, p_BC, line_delay_s, frames, p_W, tracks, inv_depth, imu, b_a, b_g)


def window_track(win: Window, j: int, pixel: bool = False, max_targets: int | None = None):
    """The factors' :class:`~gtsam_rsvio.factors.visual.Track` of landmark ``j``."""
    from gtsam_rsvio.factors.visual import Track

    obs = win.tracks[j]
    f0, xy0, uv0 = obs[0]
    tg = obs[1:] if max_targets is None else obs[1:1 + max_targets]
    return Track(
        win.frame_times_s[f0], xy0, uv0[1],
        np.array([win.frame_times_s[f] for f, _, _ in tg]),
        np.array([uv if pixel else xy for _, xy, uv in tg]),
        np.array([uv[1] for _, _, uv in tg]),
    )


def window_values(win: Window, time_offset_s: float | None = None, keys=None):
    """gtsam Values at the truth: control points, inverse depths, line delay, biases per frame,
    under ``keys`` (a :class:`~gtsam_rsvio.keys.KeyScheme`; default the estimator's), the line
    delay and offset in that scheme's units."""
    import gtsam

    from gtsam_rsvio.keys import resolve

    ks = resolve(keys)
    v = gtsam.Values()
    for k in range(win.spline.first_index, win.spline.last_index + 1):
        j = win.spline.local(k)
        v.insert(ks.rot_key(k), gtsam.Rot3(win.spline.R_cp[j]))
        v.insert(ks.pos_key(k), gtsam.Point3(win.spline.p_cp[j]))
    for j, lam in win.inv_depth.items():
        v.insert(ks.inv_depth_key(j), float(lam))
    v.insert(ks.line_delay_key(), ks.line_delay_value(win.line_delay_s))
    if time_offset_s is not None:
        v.insert(ks.time_offset_key(), ks.time_offset_value(time_offset_s))
    for k in range(len(win.frame_times_s)):
        v.insert(ks.bias_key(k), gtsam.imuBias.ConstantBias(win.b_a, win.b_g))
    return v
