"""Trajectory segments: what carries the world frame across a failure or an IMU gap.

A run's trajectory is a sequence of *segments*; segment ``k`` starts at the k-th
(re-)initialization of the window. The estimator ends a segment when the window fails (a
health check, an indeterminate solve) or when the IMU stream has a gap the spline cannot bridge
(:class:`ImuBreaks`), and starts the next one *in the same world frame*:

- the last healthy state (:class:`CarriedState`: IMU-clock time, ``R_W_B``, ``p_W_B``,
  ``v_W_B``, biases) is kept after every frame that passed the health checks;
- at the next initialization the initializer's result, expressed in its own gravity-aligned
  frame ``W'`` (zero yaw and zero position at its first frame), is moved into ``W`` by the
  rotation about the gravity axis and the translation that put its first frame on the carried
  pose (:func:`align_to_carried`):

      R_W_B = Rz(psi) R_W'_B,   p_W_B = Rz(psi) (p_W'_B - p_W'_B0) + p_c,   v_W = Rz(psi) v_W',
      psi   = yaw(R_c) - yaw(R_W'_B0),

  where ``(R_c, p_c)`` is the carried state moved to the new first frame's time: integrated
  with the IMU (:func:`~gtsam_rsvio.estimator.prediction.propagate`, bias-corrected) when the
  IMU is continuous over that interval and it is at most ``max_propagation_s`` long, else held
  (its yaw and position; the motion during a long IMU gap is not observed by the IMU).

Tilt and gravity are observable and come from the new initialization; yaw and position are the
gauge freedoms of VIO (paper sec. III-D), so this is the whole of what must be carried.

After an IMU gap the window holds no state, but the last segment's map does: when the first
frames after the gap see enough of its landmarks (their world points at the segment's end),
each frame's pose comes from PnP against them and the velocity from those poses
(:func:`bridge_result`), so the new segment continues in the same world frame at the same
scale, with no yaw or position to carry. Otherwise the initializer runs and its result is
aligned as above.

Short IMU gaps are *bridged*: the spline IMU factor (eq. 10) has residuals only at the sample
times, so a gap shorter than ``2 * knot_dt_s`` leaves every control point's four-segment
support with samples, and the preintegration factor (eq. 12) integrates across it with the
covariance of its length. Longer gaps end the segment (:class:`ImuBreaks`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.estimator.initialization.static import rot_z
from gtsam_rsvio.estimator.initialization.static import yaw_of as yaw_rad
from gtsam_rsvio.estimator.initialization.types import InitResult
from gtsam_rsvio.estimator.prediction import propagate


@dataclass(frozen=True)
class ImuBreaks:
    """IMU intervals longer than ``max_bridge_s`` (IMU-clock seconds since ``t0_ns``).

    ``start_s[i]`` is the last sample before gap i, ``end_s[i]`` the first sample after it.
    """

    start_s: np.ndarray
    end_s: np.ndarray

    @staticmethod
    def find(imu_t_s: np.ndarray, max_bridge_s: float) -> "ImuBreaks":
        t = np.asarray(imu_t_s, dtype=np.float64)
        gap = np.nonzero(np.diff(t) > max_bridge_s)[0]
        return ImuBreaks(t[gap], t[gap + 1])

    def __len__(self) -> int:
        return int(self.start_s.shape[0])

    def overlapping(self, t_a_s: float, t_b_s: float) -> int | None:
        """Index of the first break that overlaps ``[t_a_s, t_b_s]``, or None."""
        hit = np.nonzero((self.end_s > t_a_s) & (self.start_s < t_b_s))[0]
        return int(hit[0]) if len(hit) else None

    def describe(self, i: int) -> str:
        return (f"IMU gap of {(self.end_s[i] - self.start_s[i]) * 1e3:.1f} ms "
                f"({self.start_s[i]:.3f}-{self.end_s[i]:.3f} s)")


@dataclass(frozen=True)
class CarriedState:
    """The last healthy body state, IMU clock (seconds since the run's ``t0_ns``)."""

    t_s: float
    R_W_B: np.ndarray
    p_W_B: np.ndarray
    v_W_B: np.ndarray
    bias_gyro_rad_s: np.ndarray
    bias_acc_m_s2: np.ndarray

    def moved_to(self, t_s: float, imu_t_s, gyro, acc, g_W, breaks: ImuBreaks,
                 max_propagation_s: float) -> tuple[np.ndarray, np.ndarray, str]:
        """``(R_W_B, p_W_B, how)`` at ``t_s``: IMU-integrated when the IMU is continuous and
        the interval short enough, else held (``how`` says which)."""
        dt = t_s - self.t_s
        if 0.0 <= dt <= max_propagation_s and breaks.overlapping(self.t_s, t_s) is None:
            R, p, _ = propagate(self.R_W_B, self.p_W_B, self.v_W_B, self.t_s, t_s, imu_t_s, gyro, acc,
                                self.bias_gyro_rad_s, self.bias_acc_m_s2, g_W)
            return R, p, f"IMU-propagated over {dt:.2f} s"
        return self.R_W_B, self.p_W_B, f"held over {dt:.2f} s"


def align_to_carried(res: InitResult, R_c: np.ndarray, p_c: np.ndarray) -> InitResult:
    """The initializer's result moved so that its first frame has the carried yaw and position
    (module docstring). Landmarks are inverse depths in their anchor cameras: unchanged."""
    Rz = rot_z(yaw_rad(R_c) - yaw_rad(res.R_W_B[0]))
    R = np.einsum("ij,njk->nik", Rz, res.R_W_B)
    p = (res.p_W_B - res.p_W_B[0]) @ Rz.T + np.asarray(p_c, dtype=np.float64)
    v = res.v_W_B @ Rz.T
    lm = res.landmarks
    lm = dataclasses.replace(lm, p_W=(lm.p_W - res.p_W_B[0]) @ Rz.T + p_c) if len(lm) else lm
    return dataclasses.replace(res, R_W_B=R, p_W_B=p, v_W_B=v, landmarks=lm)


def pnp_body_pose(p_W: np.ndarray, xy_norm: np.ndarray, T_B_C: np.ndarray, max_error_norm: float,
                  min_inliers: int) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Body pose ``(R_W_B, p_W_B, inliers)`` of a frame from world points of the last segment's
    map and their undistorted normalized observations (RANSAC PnP, then a refinement on the
    inliers; rolling shutter ignored: a new window's start). None when too few inliers."""
    import cv2

    if len(p_W) < min_inliers:
        return None
    ok, rvec, tvec, inl = cv2.solvePnPRansac(p_W.astype(np.float64), xy_norm.astype(np.float64), np.eye(3), None,
                                             reprojectionError=max_error_norm, iterationsCount=200,
                                             flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < min_inliers:
        return None
    idx = inl[:, 0]
    rvec, tvec = cv2.solvePnPRefineLM(p_W[idx].astype(np.float64), xy_norm[idx].astype(np.float64), np.eye(3),
                                      None, rvec, tvec)
    R_C_W = cv2.Rodrigues(rvec)[0]
    R_W_C, p_W_C = R_C_W.T, -R_C_W.T @ tvec.ravel()
    T = np.asarray(T_B_C, dtype=np.float64)
    R_W_B = R_W_C @ T[:3, :3].T
    p_W_B = p_W_C - R_W_B @ T[:3, 3]
    return R_W_B, p_W_B, int(len(idx))


def bridge_result(frames, map_W: dict, T_B_C: np.ndarray, bias_gyro, bias_acc, gravity_m_s2: float,
                  t_imu_s: np.ndarray, max_error_norm: float = 0.01, min_inliers: int = 10) -> InitResult | None:
    """A window start after an IMU gap from the map the last segment held (its landmarks' world
    points, ``map_W``: feature id -> p_W): every frame's pose by PnP, velocities from the
    positions' least-squares line over the frames' IMU-clock times ``t_imu_s``, the biases
    carried. The world frame and the metric scale are the last segment's, with no alignment
    (module docstring). None when a frame has too few map points in view."""
    from gtsam_rsvio.estimator.initialization.types import LandmarkInit

    R, p = [], []
    for f in frames:
        ids = [i for i, fid in enumerate(f.feature_ids) if int(fid) in map_W and np.isfinite(f.xy_norm[i]).all()]
        if len(ids) < min_inliers:
            return None
        pts = np.array([map_W[int(f.feature_ids[i])] for i in ids])
        pose = pnp_body_pose(pts, f.xy_norm[ids], T_B_C, max_error_norm, min_inliers)
        if pose is None:
            return None
        R.append(pose[0])
        p.append(pose[1])
    R, p, t = np.array(R), np.array(p), np.asarray(t_imu_s, dtype=np.float64)
    A = np.stack([np.ones_like(t), t - t.mean()], axis=1)
    coef = np.linalg.lstsq(A, p, rcond=None)[0]
    v = np.tile(coef[1], (len(t), 1))
    T = np.asarray(T_B_C, dtype=np.float64)
    feat, pw, anchor, lam = [], [], [], []
    for fid, p_W in map_W.items():
        for k, f in enumerate(frames):
            hit = np.nonzero(f.feature_ids == fid)[0]
            if len(hit):
                p_C = T[:3, :3].T @ (R[k].T @ (p_W - p[k]) - T[:3, 3])
                if p_C[2] > 0:
                    feat.append(fid), pw.append(p_W), anchor.append(k), lam.append(1.0 / p_C[2])
                break
    lm = LandmarkInit(np.array(feat, dtype=np.int64), np.array(pw).reshape(-1, 3), np.array(anchor, dtype=int),
                      np.array(lam))
    return InitResult("map-bridge", np.array([f.t_ns for f in frames], dtype=np.int64), R, p, v,
                      np.asarray(bias_gyro, dtype=np.float64), np.asarray(bias_acc, dtype=np.float64), True,
                      float(gravity_m_s2), 1.0, lm)


#: posed observations a new point of the gap map needs (3 rays over 0.1 s drifted 30 cm over a
#: 3 s gap on medium-1; its depth must be well determined, the map is all the gap has)
GAP_MAP_MIN_RAYS = 6


class GapMap:
    """The ended segment's map, kept alive through an IMU gap by vision alone.

    Each frame inside (and after) the gap is posed by PnP against the map (:func:`pnp_body_pose`);
    features not in the map collect their observations from posed frames and enter it once
    triangulated (:func:`~gtsam_rsvio.estimator.landmarks.triangulate`, the window's depth,
    parallax and reprojection checks). So a gap longer than the map's tracks still ends with
    a map in view, at the old segment's scale (visual odometry drifts in scale only slowly over
    a few seconds, and the window takes over after the gap). A frame that PnP cannot pose ends
    it (:attr:`lost`).
    """

    def __init__(self, points_W: dict, T_B_C: np.ndarray, triangulation, max_error_norm: float = 0.01,
                 min_inliers: int = 10):
        self.points_W = dict(points_W)
        self.T_B_C = np.asarray(T_B_C, dtype=np.float64)
        self.triangulation = triangulation
        self.max_error_norm = max_error_norm
        self.min_inliers = min_inliers
        self._rays: dict[int, list] = {}      # feature id -> [(R_W_C, p_W_C, xy), ...]
        self.lost = False
        self.frames_posed = 0

    def track(self, obs) -> tuple[np.ndarray, np.ndarray] | None:
        """Pose ``obs`` (body, world) and grow the map from it; None when it cannot be posed."""
        from gtsam_rsvio.estimator.landmarks import triangulate

        if self.lost:
            return None
        ok = np.isfinite(obs.xy_norm).all(axis=1)
        known = [i for i in np.nonzero(ok)[0] if int(obs.feature_ids[i]) in self.points_W]
        pose = None
        if len(known) >= self.min_inliers:
            pts = np.array([self.points_W[int(obs.feature_ids[i])] for i in known])
            pose = pnp_body_pose(pts, obs.xy_norm[known], self.T_B_C, self.max_error_norm, self.min_inliers)
        if pose is None:
            self.lost = True
            return None
        R_W_B, p_W_B, _ = pose
        R_W_C = R_W_B @ self.T_B_C[:3, :3]
        p_W_C = p_W_B + R_W_B @ self.T_B_C[:3, 3]
        self.frames_posed += 1
        for i in np.nonzero(ok)[0]:
            fid = int(obs.feature_ids[i])
            if fid in self.points_W:
                continue
            rays = self._rays.setdefault(fid, [])
            rays.append((R_W_C, p_W_C, obs.xy_norm[i].copy()))
            if len(rays) >= GAP_MAP_MIN_RAYS and len(rays) % 2 == 0:
                R = np.array([r[0] for r in rays])
                p = np.array([r[1] for r in rays])
                xy = np.array([r[2] for r in rays])
                lam = triangulate(R, p, xy, self.triangulation)
                if lam is not None:
                    self.points_W[fid] = R[0] @ (np.array([xy[0, 0], xy[0, 1], 1.0]) / lam) + p[0]
                    del self._rays[fid]
        return R_W_B, p_W_B
