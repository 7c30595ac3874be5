"""What the initializer returns: :class:`InitResult` on success, :class:`NotYet` otherwise.

Frames: ``W`` is gravity-aligned (z up, ``g_W = (0, 0, -g)``), its origin at the body position
of the first window frame and its yaw chosen so that the first body frame has zero yaw (yaw
and position are unobservable; this fixes the gauge). ``B`` body = IMU, ``C`` camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np


@dataclass(frozen=True)
class LandmarkInit:
    """Triangulated tracks: ``feature_ids`` (M,), ``p_W`` (M,3) m, the window frame index of the
    anchor (first observation in the window) ``anchor_frame`` (M,), and ``inv_depth`` (M,) 1/m:
    ``1 / z`` of the point in the anchor camera frame ``C_anchor``."""

    feature_ids: np.ndarray
    p_W: np.ndarray
    anchor_frame: np.ndarray
    inv_depth: np.ndarray

    def __len__(self) -> int:
        return int(self.feature_ids.shape[0])


@dataclass(frozen=True)
class InitResult:
    """Initial states of the window frames, in the gravity-aligned world W.

    ``t_ns`` (K,) int64 frame timestamps (the first row's time, camera clock); ``R_W_B`` (K,3,3),
    ``p_W_B`` (K,3) m, ``v_W_B`` (K,3) m/s the body state at those times (IMU clock
    ``t_ns + time_offset_s``); ``bias_gyro_rad_s`` and ``bias_acc_m_s2`` (3,) constant over the
    window (``acc_bias_estimated`` False: it was not observable and is reported as zero);
    ``scale`` metres per SfM unit (NaN for the static method); ``method`` is
    ``"visual-inertial"`` or ``"static"``.
    """

    method: str
    t_ns: np.ndarray
    R_W_B: np.ndarray
    p_W_B: np.ndarray
    v_W_B: np.ndarray
    bias_gyro_rad_s: np.ndarray
    bias_acc_m_s2: np.ndarray
    acc_bias_estimated: bool
    gravity_m_s2: float
    scale: float
    landmarks: LandmarkInit
    time_offset_s: float = 0.0
    diagnostics: dict = field(default_factory=dict)

    ok = True

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def T_W_B(self, k: int) -> gtsam.Pose3:
        """Pose of window frame k as a gtsam.Pose3."""
        return gtsam.Pose3(gtsam.Rot3(self.R_W_B[k]), self.p_W_B[k])

    @property
    def g_W(self) -> np.ndarray:
        return np.array([0.0, 0.0, -self.gravity_m_s2])


@dataclass(frozen=True)
class NotYet:
    """Initialization not possible with these frames yet (too little parallax, too few tracks,
    an alignment that failed its checks): the caller retries with later frames."""

    reason: str
    diagnostics: dict = field(default_factory=dict)

    ok = False
