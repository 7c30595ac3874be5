"""Sensor descriptions shared by the loaders, the simulator, the factors and the estimator."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.errors import ConfigError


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
