"""Whether the window is failing, and whether its calibration sits at a bound.

A failing window (a bias beyond what the sensor can have, a speed no handheld or drone reaches,
a visual outage longer than the IMU can bridge) ends its trajectory segment (:mod:`.segments`).
Few landmarks in the graph alone is no failure: at rest nothing new can be triangulated (tried
as a check, it ended EuRoC's first segment at rest).
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

#: Within this fraction of the bound interval's width, an estimate counts as at its bound.
AT_BOUND_FRACTION = 0.01


class HealthMonitor:
    """Per segment: the visual outage's start and the one bound warning (see :meth:`reset`)."""

    def __init__(self, config):
        self.config = config
        self.outage_start_s: float | None = None
        self.bound_warned = False

    def reset(self) -> None:
        """A new segment: no outage, the bound warning may come again."""
        self.outage_start_s = None
        self.bound_warned = False

    def failure(self, t_s: float, n_features: int, bias, v_W_B_m_s: np.ndarray) -> str | None:
        """Why the window fails at the frame at ``t_s`` (IMU-clock s) with ``n_features`` tracked
        features, the bias ``bias`` (gtsam ConstantBias) and the body velocity; None when healthy.
        A visual outage (fewer than ``min_landmarks`` features) is bridged on the IMU for
        ``max_visual_outage_s``."""
        cfg = self.config
        if n_features < cfg.min_landmarks:
            if self.outage_start_s is None:
                self.outage_start_s = t_s
        else:
            self.outage_start_s = None
        b_g, b_a = np.linalg.norm(bias.gyroscope()), np.linalg.norm(bias.accelerometer())
        if b_g > cfg.max_gyro_bias_rad_s:
            return f"gyro bias {b_g:.3f} rad/s"
        if b_a > cfg.max_acc_bias_m_s2:
            return f"accelerometer bias {b_a:.3f} m/s^2"
        speed = np.linalg.norm(v_W_B_m_s)
        if speed > cfg.max_speed_m_s or not np.isfinite(v_W_B_m_s).all():
            return f"speed {speed:.1f} m/s"
        if self.outage_start_s is not None and t_s - self.outage_start_s > cfg.max_visual_outage_s:
            return (f"visual outage: fewer than {cfg.min_landmarks} features for "
                    f"{t_s - self.outage_start_s:.2f} s")
        return None

    def bound_warning(self, line_delay_s: float | None, time_offset_s: float | None,
                      frames_since_init: int) -> str | None:
        """Once per segment, after the warm-up frames: the online line delay or time offset
        (None: not estimated) at its soft bound, where the estimate is the bound's, not the
        data's. A line delay of 0 is a global shutter, a physical limit and not a setting's."""
        cfg = self.config
        if self.bound_warned or frames_since_init <= cfg.warmup_frames:
            return None
        checks = []
        if line_delay_s is not None:
            checks.append(("line delay", line_delay_s, cfg.line_delay_bounds_s, 1e6, "us"))
        if time_offset_s is not None:
            checks.append(("online time offset", time_offset_s, cfg.time_offset_bounds_s, 1e3, "ms"))
        for name, x, (lo, hi), scale, unit in checks:
            tol = AT_BOUND_FRACTION * (hi - lo)
            at_lo = x <= lo + tol and not (name == "line delay" and lo == 0.0)
            if hi > lo and (at_lo or x >= hi - tol):
                self.bound_warned = True
                msg = (f"warning: {name} {x * scale:.3f} {unit} is at its bound [{lo * scale:g}, {hi * scale:g}] {unit}; "
                       "widen the bounds or check the calibration")
                log.warning("%s", msg)
                return msg
        return None
