"""What the window holds per frame (:class:`WindowFrame`) and what it gives back per frame
(:class:`FrameResult`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.datasets.sequence import FrameObservations
from gtsam_rsvio.errors import EstimationError


class ImuExhausted(EstimationError):
    """A frame whose rows need IMU data beyond the end of the IMU stream (the end of the data)."""


@dataclass
class WindowFrame:
    fid: int                      # frame id (bias key index)
    t_ns: int                     # image timestamp (first row), camera clock
    t_s: float                    # IMU-clock seconds since t0_ns
    obs: FrameObservations


@dataclass(frozen=True)
class FrameResult:
    t_ns: int
    initialized: bool
    R_W_B: np.ndarray | None = None
    p_W_B: np.ndarray | None = None
    v_W_B: np.ndarray | None = None
    line_delay_s: float | None = None
    optimization_ms: float = 0.0
    marginalization_ms: float = 0.0
    marginalized_keyframes: tuple = ()     # (t_ns, R_W_B, p_W_B) of keyframes that left the window
    event: str | None = None
    segment: int = -1                      # trajectory segment of this frame (segments.py)
    # (t_ns, R_W_B, p_W_B) of frames seen before this (re-)initialization whose poses the new
    # window's spline now holds: written before this frame, so that no frame is lost
    recovered_frames: tuple = ()
