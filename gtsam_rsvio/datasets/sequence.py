"""The in-memory sequence that every loader returns and the simulator writes.

Time is absolute int64 nanoseconds everywhere here (``conventions.md``). Frames: ``W`` world
(z up), ``B`` body = IMU, ``C`` camera; ``T_B_C`` maps camera coordinates to body coordinates.
An image timestamp is the time of its FIRST ROW; the row ``v`` of a raw (distorted) pixel is
exposed at ``t_ns + v * line_delay_s`` (before any camera-IMU time offset,
``t_imu = t_cam + time_offset_s``).

Images are referenced by path and read lazily, so a long sequence is never held in memory;
feature-track sequences carry their observations per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from gtsam_rsvio.camera.models import CameraModel
# the sensor data types live in gtsam_rsvio.sensors (the front end and the factors use them
# without the loaders); they are part of the sequence types
from gtsam_rsvio.sensors import FrameObservations, ImageFrame, ImuNoise, ImuSamples  # noqa: F401


@dataclass(frozen=True)
class CameraCalibration:
    """One rolling-shutter (or global-shutter) camera."""

    camera: CameraModel                 # intrinsics, distortion, width x height
    T_B_C: np.ndarray                   # 4x4, camera -> body
    rate_hz: float
    line_delay_s: float | None = None   # seconds per row; None: unknown (estimate it)
    time_offset_s: float = 0.0          # t_imu = t_cam + time_offset_s


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth body poses ``T_W_B``: ``t_ns`` (N,), ``p_W_B`` (N,3), ``q_W_B_wxyz`` (N,4);
    optional ``v_W_B`` (N,3), ``bias_gyro_rad_s`` and ``bias_acc_m_s2`` (N,3)."""

    t_ns: np.ndarray
    p_W_B: np.ndarray
    q_W_B_wxyz: np.ndarray
    v_W_B: np.ndarray | None = None
    bias_gyro_rad_s: np.ndarray | None = None
    bias_acc_m_s2: np.ndarray | None = None


@dataclass
class Sequence:
    """Everything a run needs. Exactly one of ``images`` / ``features`` is normally set."""

    name: str
    imu: ImuSamples
    imu_noise: ImuNoise | None = None
    calibration: CameraCalibration | None = None
    images: list[ImageFrame] | None = None
    features: Iterable[FrameObservations] | None = None
    groundtruth: GroundTruth | None = None
    gravity_m_s2: float = 9.81
    source: str = ""                    # path or description, for messages
    extras: dict = field(default_factory=dict)

    def frame_times_ns(self) -> np.ndarray:
        if self.images is not None:
            return np.array([f.t_ns for f in self.images], dtype=np.int64)
        if self.features is not None:
            return np.array([f.t_ns for f in self.features], dtype=np.int64)
        return np.zeros(0, dtype=np.int64)

    def iter_features(self) -> Iterator[FrameObservations]:
        if self.features is None:
            from gtsam_rsvio.errors import InputError

            raise InputError("this sequence has no feature tracks (run the front end on its images)",
                             self.source or self.name)
        return iter(self.features)
