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

After an IMU gap the window holds no state, but the last segment's map does: the gap map
(:mod:`.gap_map`, rolling-shutter visual odometry with a local bundle adjustment) follows the
frames through the gap from the segment's landmarks; when the first frames after the gap are
posed by it, their poses and velocities start the next window (:func:`bridge_result`), so the
new segment continues in the same world frame at the same scale, with no yaw or position to
carry. Otherwise the initializer runs and its result is aligned as above.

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


def carried_offset_s(start_s: float, current_s: float, online_s: float, bounds_s: tuple) -> float:
    """The offset a new segment starts from: the ended one's (``current_s`` plus its online
    ``online_s``), held within the online bounds around the first segment's ``start_s``, so
    segments that fail one after the other cannot walk it away one bound at a time (eleven did,
    to -28.7 ms, on a noise-free IMU whose measured noise broke every window)."""
    lo, hi = bounds_s
    return float(np.clip(current_s + online_s, start_s + lo, start_s + hi))


def bridge_result(frames, gap_map, T_B_C: np.ndarray, bias_gyro, bias_acc, gravity_m_s2: float,
                  time_offset_s: float, min_inliers: int = 10) -> InitResult | None:
    """A window start after an IMU gap from the map the ended segment held, as the gap map
    (:class:`~gtsam_rsvio.estimator.gap_map.GapMap`) followed it: every frame's pose and
    velocity from the gap map (adjusted first), the biases carried. The world frame and the
    metric scale are the ended segment's, with no alignment (module docstring). The gap map
    posed each frame at its image stamp plus ``time_offset_s`` (the estimator's offset), so the
    result carries that offset. None when a frame was not posed or sees fewer than
    ``min_inliers`` map points."""
    from gtsam_rsvio.estimator.initialization.types import LandmarkInit

    map_W = gap_map.points_W
    for f in frames:
        if sum(int(fid) in map_W for fid in f.feature_ids) < min_inliers:
            return None
    gap_map.adjust()
    states = [gap_map.frame_state(f.t_ns) for f in frames]
    if any(s is None for s in states):
        return None
    R = np.array([s[0] for s in states])
    p = np.array([s[1] for s in states])
    v = np.array([s[2] for s in states])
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
                      float(gravity_m_s2), 1.0, lm, time_offset_s=float(time_offset_s))
