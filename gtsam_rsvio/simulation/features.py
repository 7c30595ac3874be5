"""Feature mode: 3D landmarks tracked like a KLT front end would, with rolling-shutter pixels.

Rolling-shutter projection. A landmark ``l_W`` seen in the frame whose row 0 is exposed at
``t_f`` (IMU clock) appears at the raw pixel ``(u, v)`` solving the fixed point

    (u, v) = pi( T_C_W(t_f + v * line_delay) l_W ),   T_C_W = (T_W_B T_B_C)^-1,

with pi the TRUE camera's projection (distortion included): the pixel's own row fixes its time.
It is solved by the iteration ``v_{j+1} = pi_v(T_C_W(t_f + v_j ld) l_W)`` from the row of the
previous frame (or the centre row). The map is a contraction with factor
``|ld * dv/dt| <= ld * f_y * |omega| ~ 70e-6 * 460 * 6 ~ 0.2`` (fast profiles), so it converges
geometrically; the loop runs until every ``|v_{j+1} - v_j| < 1e-10`` px. With exposure
``E > 0`` the pixel is the mean of the projections at ``K`` sub-times ``t_v + E ((k + 1/2)/K - 1/2)``
(the centroid of a blurred blob) and the same iteration solves for it.

Tracker model (per frame): active tracks whose landmark leaves the field of view (pixel within
``border_px`` of the edge, depth < ``min_depth_m`` or outside the radius where the distortion
is invertible), reach ``max_track_length_frames`` or are dropped at random (``drop_probability``)
end for good; then new landmarks are spawned until ``target_per_frame`` tracks are active, at
random pixels at least ``min_distance_px`` from every active track (and ``spawn_margin_px``
inside the image edge, the front end's detection margin; default 0, anywhere), at a depth of
``U(depth_fraction_range)`` times the distance to the wall along that pixel's ray (depth
variety from ~0.4 m to the walls, 1-7 m). Observations get isotropic Gaussian pixel noise. With
``outlier_tracks = q``, each new track is an outlier with probability q: 1-3 frames after its
start it jumps by ``U(outlier_jump_px)`` px in a random direction and keeps that offset (a
tracker that locked onto a neighbouring corner).

Against the front end on the simulator's own rendered images (``benchmarks/frontend_sim.py``,
20 s, median track length, this model -> the front end with its 80 px detection margin):
fast-1 4 -> 10, medium-1 10 -> 36, slow-1 17 -> 65. With ``spawn_margin_px = 80`` this model
gives 9, 17 and 21: the margin explains fast-1, while on the slower profiles the random loss
(``drop_probability``) and ``max_track_length_frames`` end tracks that the front end keeps.
The default stays 0, the setting of every published table; on the estimator (fast-1, 20 s,
seeds 0 / 1) 80 px gave 1.28 / 1.39 cm keyframe APE against 0.77 / 1.42 cm without.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtsam_rsvio.camera.models import CameraModel
from gtsam_rsvio.errors import RsvioError
from gtsam_rsvio.simulation.config import FeatureConfig
from gtsam_rsvio.simulation.scene import ray_box_distance
from gtsam_rsvio.trajectory.spline import SplitSpline

RS_TOL_PX = 1e-10
RS_MAX_ITER = 100


def project_rs(spline: SplitSpline, camera: CameraModel, T_B_C: np.ndarray, l_W: np.ndarray,
               t_frame_s: float, line_delay_s: float, exposure_s: float = 0.0, n_sub: int = 1,
               v_init: np.ndarray | None = None):
    """Solve the rolling-shutter projection of landmarks ``l_W`` (M,3) in one frame.

    Returns ``uv`` (M,2) raw pixels, ``t_row_s`` (M,) the row times ``t_f + v ld``, ``depth_m``
    (M,) camera z at that time (mean over sub-samples) and ``ok`` (M,) (finite, converged).
    """
    l_W = np.atleast_2d(np.asarray(l_W, dtype=float))
    M = l_W.shape[0]
    H = camera.height
    K = n_sub if exposure_s > 0 else 1
    frac = ((np.arange(K) + 0.5) / K - 0.5) * exposure_s if K > 1 else np.zeros(1)
    R_B_C, t_B_C = T_B_C[:3, :3], T_B_C[:3, 3]
    v = np.full(M, 0.5 * (H - 1)) if v_init is None else np.where(np.isfinite(v_init), v_init, 0.5 * (H - 1))
    uv = np.full((M, 2), np.nan)
    depth = np.full(M, np.nan)
    ok = np.zeros(M, bool)
    if M == 0:
        return uv, np.zeros(0), depth, ok
    converged = False
    for _ in range(RS_MAX_ITER):
        vc = np.clip(v, -H, 2 * H)  # keep diverging points' times inside the spline
        t = (t_frame_s + vc * line_delay_s)[:, None] + frac[None, :]
        ev = spline.evaluate(t.ravel())
        l_rep = np.repeat(l_W, K, axis=0)
        p_B = np.einsum("nji,nj->ni", ev.R_W_B, l_rep - ev.p_W_B)
        p_C = (p_B - t_B_C) @ R_B_C
        uv_k = camera.project(p_C).reshape(M, K, 2)
        uv = uv_k.mean(axis=1)
        depth = p_C[:, 2].reshape(M, K).mean(axis=1)
        v_new = uv[:, 1]
        step = np.abs(v_new - v)
        v = np.where(np.isfinite(v_new), v_new, v)
        if np.all((step < RS_TOL_PX) | ~np.isfinite(v_new)):
            converged = True
            break
    ok = np.isfinite(uv).all(axis=1) & (depth > 0)
    if not converged:
        ok &= step < 1e-6
    return uv, t_frame_s + v * line_delay_s, depth, ok


def valid_radius(camera: CameraModel) -> float:
    """Largest normalized radius |xy| of the image (its corners, undistorted), plus 5 %."""
    W, H = camera.width, camera.height
    corners = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1], [0, H / 2], [W - 1, H / 2],
                        [W / 2, 0], [W / 2, H - 1]], float)
    xy = camera.undistort(corners)
    r = np.linalg.norm(xy, axis=1)
    if not np.isfinite(r).any():
        raise RsvioError("camera distortion cannot be inverted at the image corners")
    return 1.05 * float(np.nanmax(r))


@dataclass
class Track:
    landmark_id: int
    start_frame: int
    max_length: int
    outlier: bool = False
    jump_frame: int = -1
    jump_px: np.ndarray = field(default_factory=lambda: np.zeros(2))
    length: int = 0
    last_v: float = np.nan


@dataclass
class FrameTruth:
    """Noise-free truth of one frame's observations (same order as the FrameObservations)."""

    feature_ids: np.ndarray
    uv_true: np.ndarray       # noise-free, outlier-free pixel (M,2)
    t_row_s: np.ndarray       # row exposure time, IMU clock, seconds since t0 (M,)
    outlier: np.ndarray       # (M,) bool: this observation carries an outlier jump


class FeatureTracker:
    """Stateful tracker simulation; call :meth:`step` once per frame in time order."""

    def __init__(self, config: FeatureConfig, outlier_fraction: float, camera_true: CameraModel,
                 T_B_C: np.ndarray, room_lo: np.ndarray, room_hi: np.ndarray,
                 rng: np.random.Generator):
        self.cfg = config
        self.q_out = outlier_fraction
        self.cam = camera_true
        self.T_B_C = np.asarray(T_B_C, float)
        self.lo, self.hi = room_lo, room_hi
        self.rng = rng
        self.r_max = valid_radius(camera_true)
        self.landmarks: dict[int, np.ndarray] = {}
        self.tracks: list[Track] = []
        self.next_id = 0
        self.outlier_ids: set[int] = set()

    def _visible(self, uv, depth, ok):
        b = self.cfg.border_px
        W, H = self.cam.width, self.cam.height
        with np.errstate(invalid="ignore"):
            inside = ok & (uv[:, 0] >= b) & (uv[:, 0] <= W - 1 - b) & (uv[:, 1] >= b) & (uv[:, 1] <= H - 1 - b)
            inside &= depth >= self.cfg.min_depth_m
        if inside.any():
            xy = self.cam.undistort(uv[inside])
            r_ok = np.isfinite(xy).all(axis=1) & (np.linalg.norm(np.nan_to_num(xy, nan=1e9), axis=1) <= self.r_max)
            idx = np.nonzero(inside)[0]
            inside[idx[~r_ok]] = False
        return inside

    def _spawn(self, frame: int, spline, t_frame_s, line_delay_s, active_uv: np.ndarray) -> None:
        need = self.cfg.target_per_frame - len(self.tracks)
        if need <= 0:
            return
        W, H, b = self.cam.width, self.cam.height, max(self.cfg.border_px + 1.0, self.cfg.spawn_margin_px)
        cand = np.column_stack([self.rng.uniform(b, W - 1 - b, 6 * need), self.rng.uniform(b, H - 1 - b, 6 * need)])
        taken = [p for p in active_uv]
        d2 = self.cfg.min_distance_px ** 2
        chosen = []
        for c in cand:
            if len(chosen) >= need:
                break
            if taken and np.min(np.sum((np.asarray(taken) - c) ** 2, axis=1)) < d2:
                continue
            taken.append(c)
            chosen.append(c)
        if not chosen:
            return
        uv = np.asarray(chosen)
        xy = self.cam.undistort(uv)
        good = np.isfinite(xy).all(axis=1) & (np.linalg.norm(np.nan_to_num(xy, nan=1e9), axis=1) <= self.r_max)
        uv, xy = uv[good], xy[good]
        if len(uv) == 0:
            return
        ev = spline.evaluate(t_frame_s + uv[:, 1] * line_delay_s)
        R_W_C = ev.R_W_B @ self.T_B_C[:3, :3]
        o = ev.p_W_B + ev.R_W_B @ self.T_B_C[:3, 3]
        bear_C = np.column_stack([xy, np.ones(len(xy))])
        d = np.einsum("nij,nj->ni", R_W_C, bear_C)
        s_wall = ray_box_distance(o, d, self.lo, self.hi)        # along d, whose z_C component is 1
        lo_f, hi_f = self.cfg.depth_fraction_range
        s = np.maximum(self.rng.uniform(lo_f, hi_f, len(uv)) * s_wall, self.cfg.min_depth_m)
        s = np.minimum(s, s_wall * 0.999)
        pts = o + s[:, None] * d
        for p in pts:
            lid = self.next_id
            self.next_id += 1
            self.landmarks[lid] = p
            tr = Track(lid, frame, int(self.rng.integers(max(2, self.cfg.max_track_length_frames // 4),
                                                          self.cfg.max_track_length_frames + 1)))
            if self.q_out > 0 and self.rng.uniform() < self.q_out:
                tr.outlier = True
                tr.jump_frame = frame + int(self.rng.integers(1, 4))
                ang = self.rng.uniform(0, 2 * np.pi)
                tr.jump_px = self.rng.uniform(*self.cfg.outlier_jump_px) * np.array([np.cos(ang), np.sin(ang)])
            self.tracks.append(tr)

    def step(self, frame: int, spline: SplitSpline, t_frame_s: float, line_delay_s: float,
             exposure_s: float, n_sub: int):
        """Observations of one frame: ``(ids, uv_noisy, FrameTruth)``, ids ascending."""
        # 1. end tracks at random or by length, before projecting
        keep = []
        for tr in self.tracks:
            if tr.length >= tr.max_length or self.rng.uniform() < self.cfg.drop_probability:
                continue
            keep.append(tr)
        self.tracks = keep
        # 2. project the surviving landmarks, keep the visible ones
        if self.tracks:
            L = np.array([self.landmarks[tr.landmark_id] for tr in self.tracks])
            v0 = np.array([tr.last_v for tr in self.tracks])
            uv, t_row, depth, ok = project_rs(spline, self.cam, self.T_B_C, L, t_frame_s, line_delay_s,
                                              exposure_s, n_sub, v0)
            vis = self._visible(uv, depth, ok)
            self.tracks = [tr for tr, m in zip(self.tracks, vis) if m]
            active_uv = uv[vis]
        else:
            active_uv = np.zeros((0, 2))
        # 3. spawn new landmarks where tracks were lost, then project everything once more
        self._spawn(frame, spline, t_frame_s, line_delay_s, active_uv)
        if not self.tracks:
            z = np.zeros(0)
            return np.zeros(0, np.int64), np.zeros((0, 2)), FrameTruth(z.astype(np.int64), np.zeros((0, 2)), z, z.astype(bool))
        L = np.array([self.landmarks[tr.landmark_id] for tr in self.tracks])
        v0 = np.array([tr.last_v for tr in self.tracks])
        uv, t_row, depth, ok = project_rs(spline, self.cam, self.T_B_C, L, t_frame_s, line_delay_s,
                                          exposure_s, n_sub, v0)
        vis = self._visible(uv, depth, ok)   # spawned points near the border may fall out
        noise = self.rng.standard_normal((len(self.tracks), 2)) * self.cfg.pixel_noise_px
        jumped = np.array([tr.outlier and frame >= tr.jump_frame for tr in self.tracks])
        jump = np.array([tr.jump_px for tr in self.tracks])
        uv_obs = uv + noise + np.where(jumped[:, None], jump, 0.0)
        W, H = self.cam.width, self.cam.height
        with np.errstate(invalid="ignore"):   # a noisy or jumped pixel must still lie in the image
            vis &= (uv_obs[:, 0] >= 0) & (uv_obs[:, 0] <= W - 1) & (uv_obs[:, 1] >= 0) & (uv_obs[:, 1] <= H - 1)
        kept = []
        for tr, m, vv in zip(self.tracks, vis, uv[:, 1]):
            if m:
                tr.length += 1
                tr.last_v = vv
                kept.append(tr)
        self.tracks = kept
        ids = np.array([tr.landmark_id for tr in kept], np.int64)
        for tr, j in zip(kept, jumped[vis]):
            if j:
                self.outlier_ids.add(tr.landmark_id)
        order = np.argsort(ids, kind="stable")
        ids = ids[order]
        truth = FrameTruth(ids, uv[vis][order], t_row[vis][order], jumped[vis][order])
        return ids, uv_obs[vis][order], truth
