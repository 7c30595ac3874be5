"""Whether the window is failing, and whether its calibration sits at a bound.

A failing window (a bias beyond what the sensor can have, a speed no handheld or drone reaches,
a visual outage longer than the IMU can bridge, images the solved window no longer explains)
ends its trajectory segment (:mod:`.segments`). Few landmarks in the graph alone is no failure:
at rest nothing new can be triangulated (tried as a check, it ended EuRoC's first segment at
rest).

The visual check: after each solve, the median reprojection error of the newest frame's
observations of the graph's landmarks, ``sqrt(median chi2) * visual_sigma_px`` (chi2 of the
whitened residual, before the outlier rejection; frames with fewer than ``MIN_MISFIT_OBS`` such
observations do not count). A window that has left the truth keeps fitting its older frames
(their observations agree with its landmarks, the disagreeing ones were rejected) while each
new frame, predicted from a wrong state, misfits, loses its observations to the rejection and
leaves the tail on the IMU alone. Measured (median error of the newest frame, px, visual
sigma 1 px; longest run of frames above 3 px): simulated fast-1 / medium-1 / slow-1 20 s
(seed 5, features) at most 0.97 / 0.99 / 0.94, fast-1 12 s through the front end (images) 0.65;
independent sequences (benchmarks/independent_sequence.py) seed 101 1.4x speed 30 s, 102 1.4x
20 s, 103 1.0x 20 s at most 1.28 / 1.24 / 1.30; real EuRoC V1_01 30 s median 0.46, at
take-off (6.55-7.0 s) 3 + 4 frames of 3.5-18 px that the window absorbs (longest run 4). The
independent seed 101 at 1.4x speed cut to 5 s, which diverged silently (45 cm APE, one
segment, "completed"): median 2.66 px from its initialization on, a run of 10 frames above
3 px 1.7 s after it. Hence 3 px on 10 frames in a row.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

#: Within this fraction of the bound interval's width, an estimate counts as at its bound.
AT_BOUND_FRACTION = 0.01
#: A frame with fewer observations of the graph's landmarks does not count in the visual check.
MIN_MISFIT_OBS = 5


class HealthMonitor:
    """Per segment: the visual outage's start and the one bound warning (see :meth:`reset`)."""

    def __init__(self, config):
        self.config = config
        self.outage_start_s: float | None = None
        self.bound_warned = False
        self.misfit_frames = 0              # frames in a row whose newest observations misfit
        self.misfit_px = float("nan")       # the last measured newest-frame error, px

    def reset(self) -> None:
        """A new segment: no outage, no misfit, the bound warning may come again."""
        self.outage_start_s = None
        self.bound_warned = False
        self.misfit_frames = 0
        self.misfit_px = float("nan")

    def newest_misfit_px(self, newest_chi2: np.ndarray | None) -> float | None:
        """Median reprojection error (px) of the newest frame's observations from their
        chi-square; None when fewer than ``MIN_MISFIT_OBS``."""
        if newest_chi2 is None or len(newest_chi2) < MIN_MISFIT_OBS:
            return None
        return float(np.sqrt(np.median(newest_chi2))) * self.config.visual_sigma_px

    def failure(self, t_s: float, n_features: int, bias, v_W_B_m_s: np.ndarray,
                newest_chi2: np.ndarray | None = None) -> str | None:
        """Why the window fails at the frame at ``t_s`` (IMU-clock s) with ``n_features`` tracked
        features, the bias ``bias`` (gtsam ConstantBias), the body velocity and the chi-square
        of the newest frame's observations of the graph's landmarks (see the module docstring);
        None when healthy. A visual outage (fewer than ``min_landmarks`` features) is bridged on
        the IMU for ``max_visual_outage_s``."""
        cfg = self.config
        err_px = self.newest_misfit_px(newest_chi2)
        if err_px is not None and cfg.visual_misfit_px is not None:
            self.misfit_px = err_px
            self.misfit_frames = self.misfit_frames + 1 if err_px > cfg.visual_misfit_px else 0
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
        if cfg.visual_misfit_px is not None and self.misfit_frames >= cfg.visual_misfit_frames:
            return (f"the images misfit the window: the newest frame's median reprojection error "
                    f"{self.misfit_px:.1f} px (> {cfg.visual_misfit_px:g} px) on {self.misfit_frames} frames in a row")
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
