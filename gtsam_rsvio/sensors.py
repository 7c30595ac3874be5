"""Sensor descriptions and sensor data shared by the loaders, the simulator, the front end, the
factors and the estimator: IMU noise densities, raw IMU samples, image frames on disk and the
feature observations of one frame (time: absolute int64 nanoseconds, ``conventions.md``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtsam_rsvio.errors import ConfigError, InputError


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities (EuRoC ``sensor.yaml`` names and units) and the rate.

    Discretisation used by the factors: white noise of density sigma_c sampled at ``rate_hz`` has
    per-sample standard deviation ``sigma_c * sqrt(rate_hz)`` (the average of the continuous
    noise over one sample period, as Kalibr documents its densities); a random walk of density
    sigma_w drifts by ``N(0, sigma_w^2 T)`` over an interval T.
    """

    gyroscope_noise_density: float      # rad / s / sqrt(Hz)
    gyroscope_random_walk: float        # rad / s^2 / sqrt(Hz)
    accelerometer_noise_density: float  # m / s^2 / sqrt(Hz)
    accelerometer_random_walk: float    # m / s^3 / sqrt(Hz)
    rate_hz: float                      # nominal sample rate

    def __post_init__(self):
        for name in ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
                     "accelerometer_random_walk", "rate_hz"):
            x = getattr(self, name)
            if not (isinstance(x, (int, float)) and x > 0 and math.isfinite(x)):
                raise ConfigError(f"ImuNoise.{name} must be positive and finite, got {x!r}")

    @property
    def gyro_sigma_discrete(self) -> float:
        """rad/s per sample."""
        return self.gyroscope_noise_density * math.sqrt(self.rate_hz)

    @property
    def acc_sigma_discrete(self) -> float:
        """m/s^2 per sample."""
        return self.accelerometer_noise_density * math.sqrt(self.rate_hz)

    def bias_walk_sigmas(self, interval_s: float) -> np.ndarray:
        """[acc(3), gyro(3)] standard deviations of the bias drift over ``interval_s``."""
        if not (interval_s > 0 and math.isfinite(interval_s)):
            raise ConfigError(f"bias walk interval must be positive, got {interval_s!r}")
        s = math.sqrt(interval_s)
        return np.array([self.accelerometer_random_walk * s] * 3 + [self.gyroscope_random_walk * s] * 3)


@dataclass(frozen=True)
class ImuSamples:
    """Raw IMU samples: ``t_ns`` (N,) int64 strictly increasing, ``gyro_rad_s`` and ``acc_m_s2`` (N,3)
    in the body frame (accelerometer: specific force, ``R_W_B^T (acc_W - g_W) + b_a + noise``)."""

    t_ns: np.ndarray
    gyro_rad_s: np.ndarray
    acc_m_s2: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def between(self, t0_ns: int, t1_ns: int) -> "ImuSamples":
        """Samples with t0 <= t < t1."""
        a, b = np.searchsorted(self.t_ns, [t0_ns, t1_ns], side="left")
        return ImuSamples(self.t_ns[a:b], self.gyro_rad_s[a:b], self.acc_m_s2[a:b])


@dataclass(frozen=True)
class FrameObservations:
    """Feature observations of one frame.

    ``feature_ids`` (M,) int64, stable across frames; ``uv_raw`` (M,2) raw distorted pixels (u
    column, v row: the row fixes the observation time); ``xy_norm`` (M,2) undistorted
    normalized coordinates (NaN where undistortion failed).
    """

    t_ns: int
    feature_ids: np.ndarray
    uv_raw: np.ndarray
    xy_norm: np.ndarray

    def __len__(self) -> int:
        return int(self.feature_ids.shape[0])


@dataclass(frozen=True)
class ImageFrame:
    """A frame on disk, read lazily (8-bit grey)."""

    t_ns: int
    path: Path

    def read(self) -> np.ndarray:
        import cv2

        img = cv2.imread(str(self.path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError("image missing or unreadable", self.path)
        return img
