"""Checks of the data before the window starts (issue 13 items 1, 4 and 5).

:func:`check_imu` cleans the IMU stream and judges its noise model:

- samples beyond the sensor's range, non-finite or isolated spikes are removed and counted
  (:func:`gtsam_rsvio.datasets.imu_quality.clean_imu`); the estimator sees a short gap there,
  which the spline bridges (:mod:`.segments`);
- the white-noise densities are measured from the data (a still stretch, else the
  high-frequency residual: :func:`~gtsam_rsvio.datasets.imu_quality.check_noise`); a given
  model off by more than 3x on either sensor is reported, and the window uses the measured
  level unless ``EstimatorConfig.imu_noise_policy`` is ``"given"``.

:class:`TimeOffsetSearch` calibrates the camera-IMU offset from zero on the first seconds of
frames (:func:`~gtsam_rsvio.estimator.initialization.time_offset.calibrate_time_offset`, the
gyro against the tracks' rotations over +-150 ms): the runner holds frames back until the
search succeeds (first try after ``time_offset_search_s[0]`` of frames, again every second,
given up after ``time_offset_search_s[1]``, 20 s: on real EuRoC V1_01 the first stretch that decides it is 10-15 s, after the rest and the take-off), then feeds them to the estimator with the offset
in the calibration. The window refines it online from there (``estimate_time_offset``). The
window gets the first row's offset, at the calibration's line delay or, when that is unknown,
at the search's own estimate of it, even though the window starts its line delay at
``line_delay_init_s`` (0): converting to the offset of the mean row at line delay 0 (7 ms more
for the simulator's 14 ms readout) made the window move offset and line delay together along
their correlated direction, measured on medium-1, 8 s: 2.16 cm against 0.52 cm.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from gtsam_rsvio.datasets.imu_quality import ImuQualityConfig, check_noise, clean_imu
from gtsam_rsvio.datasets.sequence import CameraCalibration, ImuNoise, ImuSamples
from gtsam_rsvio.estimator.initialization.time_offset import TimeOffsetEstimate, calibrate_time_offset
from gtsam_rsvio.timeutil import NS_PER_S

log = logging.getLogger(__name__)


def check_imu(imu: ImuSamples, given: ImuNoise, noise_policy: str) -> tuple[ImuSamples, ImuNoise, dict, list[str]]:
    """``(cleaned samples, noise model to use, report for summary.json, events)``."""
    cfg = ImuQualityConfig(noise_policy=noise_policy)
    clean, rep = clean_imu(imu, cfg)
    events = []
    if rep.n_rejected:
        events.append(f"IMU samples rejected: {rep.summary()}")
        log.warning("IMU samples rejected: %s", rep.summary())
    chk = check_noise(clean, given, cfg)
    if chk.disagrees:
        events.append(f"IMU noise model: {chk.message}")
        log.warning("%s", chk.message)
    else:
        log.info("%s", chk.message)
    report = {"rejected": dict(rep.counts), "rejected_total": int(rep.n_rejected),
              "noise_measured_by": chk.measured.method,
              "gyroscope_noise_density_measured": chk.measured.gyroscope_noise_density,
              "accelerometer_noise_density_measured": chk.measured.accelerometer_noise_density,
              "gyro_ratio_to_given": chk.gyro_ratio, "acc_ratio_to_given": chk.acc_ratio,
              "given_disagrees": bool(chk.disagrees), "policy": chk.policy,
              "gyroscope_noise_density_used": chk.use.gyroscope_noise_density,
              "accelerometer_noise_density_used": chk.use.accelerometer_noise_density}
    return clean, chk.use, report, events


#: the online offset's prior after a successful search: this many of its standard errors, at least
#: the floor (the search's errors on slow-1 reached 1.2 ms for a stated 0.33 ms)
SEARCH_PRIOR_SIGMAS = 3.0
SEARCH_PRIOR_FLOOR_S = 1.5e-3


class TimeOffsetSearch:
    """Frames held back until the offset is found (module docstring); feed with :meth:`add`."""

    def __init__(self, calibration: CameraCalibration, imu: ImuSamples, search_s: tuple, t_init_s: float = 0.0,
                 window_line_delay_s: float = 0.0):
        self.calib = calibration
        # the line delay the window starts from: a line delay the search estimated is not the
        # window's, so the correction is the first row's offset at this one (the mean row kept)
        self.window_line_delay_s = float(window_line_delay_s)
        self.imu = imu
        self.first_s, self.last_s = float(search_s[0]), float(search_s[1])
        self.t_init_s = float(t_init_s)
        self.frames: list = []
        self._next_try_s = self.first_s
        self.result: TimeOffsetEstimate | None = None
        self.done = False

    def _span_s(self) -> float:
        return (self.frames[-1].t_ns - self.frames[0].t_ns) / NS_PER_S if len(self.frames) > 1 else 0.0

    def add(self, obs) -> bool:
        """Hold ``obs``; True once the search is over (found or given up)."""
        self.frames.append(obs)
        span = self._span_s()
        if span < self._next_try_s:
            return False
        self._next_try_s = span + 1.0
        cam = self.calib.camera
        known = self.calib.line_delay_s
        frames = self.frames[-int(max(2, (self.first_s + 2.0) * max(self.calib.rate_hz, 1.0))):]
        est = calibrate_time_offset(frames, self._shifted_imu(), np.asarray(self.calib.T_B_C)[:3, :3],
                                    line_delay_s=known, image_height=cam.height,
                                    focal_px=0.5 * (cam.fx + cam.fy))
        self.result = est
        if est.ok or span >= self.last_s:
            self.done = True
        return self.done

    def _shifted_imu(self) -> ImuSamples:
        """The IMU with the calibration's offset (plus ``t_init_s``) taken out, so the search
        finds the correction to it."""
        shift_ns = int(round((self.calib.time_offset_s + self.t_init_s) * NS_PER_S))
        return dataclasses.replace(self.imu, t_ns=self.imu.t_ns - shift_ns) if shift_ns else self.imu

    def correction_s(self) -> float | None:
        """The offset to add to the calibration's (plus ``t_init_s``): the first row's, at the
        line delay the search used when it was given, else at the window's starting line delay
        with the mean row's time kept (the time the data fix); None when the search failed."""
        est = self.result
        if est is None or not est.ok:
            return None
        if est.line_delay_estimated:
            return float(est.offset_for_line_delay(self.window_line_delay_s))
        return float(est.offset_s)

    def _line_delay_for_window_s(self, est) -> float:
        """The line delay the search's offset belongs to in the window: the window's starting
        one when the search estimated its own, else the one the search used."""
        return self.window_line_delay_s if est.line_delay_estimated else est.line_delay_s

    def window_overrides(self, prior_sigma_s: float) -> dict:
        """The :class:`EstimatorConfig` fields that give the window's online offset a prior from
        what the search measured (empty when it failed); ``prior_sigma_s`` the configured one.

        Without it, the window at rest let the offset wander to its 20 ms bound (slow-1) before
        motion determined it. When the search estimated the line delay too, or assumed a global
        shutter (0) that the window will estimate, it fixed the mean row's time, not the first
        row's: the prior holds that (``mean_row_time_prior``). An independent 720-row sequence
        in EuRoC layout (no line delay stated, read as global shutter) with a 20 us line delay
        diverged otherwise: the first-row prior held the offset 6.9 ms (345 rows x 20 us) from
        where the line delay needed it (benchmarks/independent.py, speed 1.4, seed 101). With a
        known line delay the first row's offset is what it measured: its own prior, tightened."""
        est = self.result
        if est is None or not est.ok:
            return {}
        sigma = max(SEARCH_PRIOR_SIGMAS * est.std_s, SEARCH_PRIOR_FLOOR_S)
        if est.line_delay_estimated or not est.line_delay_s:
            return {"mean_row_time_prior": (est.mean_row_px, self._line_delay_for_window_s(est), sigma)}
        return {"time_offset_prior_sigma_s": min(prior_sigma_s, sigma)}

    def report(self) -> dict:
        est = self.result
        if est is None:
            return {"ok": False, "reason": "not enough frames to search"}
        return {"ok": bool(est.ok), "reason": est.reason, "offset_s": est.offset_s, "std_s": est.std_s,
                "line_delay_assumed_s": est.line_delay_s, "correction_for_window_s": self.correction_s(),
                "line_delay_estimated": bool(est.line_delay_estimated), "mean_row_px": est.mean_row_px,
                "line_delay_for_window_s": self._line_delay_for_window_s(est),
                "peak_correlation": est.peak_correlation, "cost_ratio": est.cost_ratio,
                "frames_used": est.n_frames, "compute_s": est.compute_s}
