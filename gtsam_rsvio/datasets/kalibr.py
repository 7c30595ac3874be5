"""Kalibr calibration files given by the user (``run --camchain FILE --imu-yaml FILE``).

camchain (``camchain.yaml``, Kalibr's ``camchain-imucam-<bag>.yaml``; per-camera keys in
:func:`~gtsam_rsvio.datasets.euroc.read_kalibr_camchain`)::

    cam0:                         one entry per camera, named camN
      T_cam_imu: 4x4 rows         IMU -> camera (or T_imu_cam, camera -> IMU)
      intrinsics, distortion_model, distortion_coeffs, resolution, timeshift_cam_imu [s],
      line_delay [s per row] (optional), rostopic: /cam0/image_raw (optional)
    cam1: ...

The camera is picked (:func:`select_camera`) by ``camera``: an entry name (``cam1``) or an
entry's ``rostopic`` (``/cam1/image_raw``); without it, the only entry, or the entry whose
``rostopic`` is the image topic asked for; anything else is an :class:`InputError` listing the
entries.

imu.yaml (Kalibr's IMU noise input, :func:`read_kalibr_imu`)::

    accelerometer_noise_density: 1.86e-03   # m/s^2/sqrt(Hz)
    accelerometer_random_walk: 4.33e-04     # m/s^3/sqrt(Hz)
    gyroscope_noise_density: 1.87e-04       # rad/s/sqrt(Hz)
    gyroscope_random_walk: 2.66e-05         # rad/s^2/sqrt(Hz)
    rostopic: /imu0                         (optional, not used)
    update_rate: 200.0                      # Hz

or the same keys under one ``imuN:`` entry (Kalibr's ``imu-<bag>.yaml`` result file).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets._io import read_yaml, yaml_float
from gtsam_rsvio.datasets.sequence import ImuNoise
from gtsam_rsvio.errors import InputError

log = logging.getLogger(__name__)

_IMU_KEYS = {"gyroscope_noise_density": "gyroscope_noise_density", "gyroscope_random_walk": "gyroscope_random_walk",
             "accelerometer_noise_density": "accelerometer_noise_density",
             "accelerometer_random_walk": "accelerometer_random_walk", "update_rate": "rate_hz"}


def camchain_entries(path) -> dict[str, str | None]:
    """``{entry name: rostopic or None}`` of the camera entries (``camN`` mappings) of a camchain."""
    y = read_yaml(path)
    entries = {str(k): (v.get("rostopic") if isinstance(v.get("rostopic"), str) else None)
               for k, v in y.items() if isinstance(v, dict) and str(k).startswith("cam")}
    if not entries:
        raise InputError(f"no camera entries (cam0, cam1, ...) in this camchain (keys: {sorted(map(str, y))})", path)
    return entries


def select_camera(path, camera: str | None = None, image_topic: str | None = None) -> str:
    """The camchain entry to use (rules in the module docstring)."""
    entries = camchain_entries(path)
    listing = ", ".join(f"{k} ({t})" if t else k for k, t in entries.items())
    if camera is not None:
        if camera in entries:
            return camera
        by_topic = [k for k, t in entries.items() if t == camera]
        if by_topic:
            return by_topic[0]
        raise InputError(f"no camera {camera!r} (by name or rostopic) in this camchain; entries: {listing}", path)
    if len(entries) == 1:
        return next(iter(entries))
    by_topic = [k for k, t in entries.items() if image_topic is not None and t == image_topic]
    if by_topic:
        return by_topic[0]
    raise InputError(f"{len(entries)} cameras in this camchain: pick one with --camera NAME|ROSTOPIC "
                     f"(entries: {listing})", path)


def read_kalibr_imu(path) -> ImuNoise:
    """Kalibr's ``imu.yaml`` (layout in the module docstring) -> :class:`ImuNoise`."""
    y = read_yaml(path)
    if not any(k in y for k in _IMU_KEYS):
        nested = [k for k, v in y.items() if isinstance(v, dict) and str(k).startswith("imu")]
        if len(nested) != 1:
            raise InputError(f"expected the Kalibr IMU keys ({', '.join(_IMU_KEYS)}) at the top level or under "
                             f"one imuN entry (keys: {sorted(map(str, y))})", path)
        y = y[nested[0]]
    vals = {}
    for key, field_name in _IMU_KEYS.items():
        v = yaml_float(y, key, path)
        if not v > 0:
            raise InputError(f"{key} = {v} must be positive", path)
        vals[field_name] = v
    return ImuNoise(**vals)


def check_imu_rate(noise: ImuNoise, imu_t_ns: np.ndarray, path) -> None:
    """Warn when the file's ``update_rate`` is more than 10 % off the samples' median rate (the
    noise discretisation uses the file's rate, ``sigma_d = sigma_c sqrt(rate)``)."""
    dt = np.diff(np.asarray(imu_t_ns, dtype=np.int64))
    if dt.size == 0:
        return
    measured = 1e9 / float(np.median(dt))
    if abs(measured - noise.rate_hz) > 0.1 * noise.rate_hz:
        log.warning("%s: update_rate %.6g Hz but the IMU samples come at %.6g Hz", path, noise.rate_hz, measured)


def frame_rate_hz(frame_t_ns: np.ndarray) -> float:
    """Nominal camera rate from frame times: 1 / median interval (0 with fewer than 2 frames)."""
    dt = np.diff(np.asarray(frame_t_ns, dtype=np.int64))
    return 1e9 / float(np.median(dt)) if dt.size else 0.0


def camchain_path(path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InputError("camchain file missing", p)
    return p
