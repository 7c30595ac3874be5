"""Dataset configuration files (``configs/*.yaml``): calibration, IMU noise, front-end and
estimator settings of one dataset family. Every key carries its unit in its name
(``_px``, ``_s``, ``_hz``, ``_m_s2``, ...) or is dimensionless by definition (listed in
:data:`DIMENSIONLESS_KEYS`); :func:`load_config` rejects any other key, so a unit can not go
missing silently.

Sections::

    dataset:   format (euroc | tum-rsvi | sim | eqvio | zju | whu | rosbag), camera (cam0/cam1),
               image_topic, imu_topic, groundtruth_topic (bags)
    camera:    model (pinhole | radtan | equidistant), resolution_px [w, h],
               intrinsics_px [fx, fy, cx, cy], distortion (model coefficients, dimensionless),
               T_B_C (4x4 camera -> IMU, row-major, translation in m), rate_hz,
               line_delay_s (seconds per row; null = unknown), time_offset_s (t_imu = t_cam + offset)
    imu:       rate_hz, gyroscope_noise_density_rad_s_sqrthz, gyroscope_random_walk_rad_s2_sqrthz,
               accelerometer_noise_density_m_s2_sqrthz, accelerometer_random_walk_m_s3_sqrthz,
               gravity_m_s2
    frontend:  the fields of :class:`~gtsam_rsvio.frontend.config.FrontendConfig`
    estimator: settings for the estimator, passed through as a dict (unit-named keys)
    layout:    WHU-RSVI file/column map (:class:`~gtsam_rsvio.datasets.whu.WhuLayout`; file names,
               0-based column indices, time units named by the ``*_time_unit`` fields), validated here

A missing ``camera`` or ``imu`` section means: use the dataset's own calibration files.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import make_camera
from gtsam_rsvio.datasets._io import check_rotation, read_yaml
from gtsam_rsvio.datasets.sequence import CameraCalibration, ImuNoise
from gtsam_rsvio.errors import ConfigError, InputError
from gtsam_rsvio.frontend.config import FrontendConfig

from gtsam_rsvio.configs import CONFIG_DIR, config_path  # noqa: F401 - the shipped configs, found by name

UNIT_SUFFIXES = ("_px", "_s", "_ns", "_us", "_hz", "_m", "_rad", "_deg", "_m_s2", "_rad_s", "_sqrthz",
                 "_count", "_frames", "_norm")
#: keys that are counts, flags, names or dimensionless by definition
DIMENSIONLESS_KEYS = {
    "format", "camera", "image_topic", "imu_topic", "groundtruth_topic", "model", "distortion", "T_B_C",
    "max_features", "quality_level", "clahe", "clahe_clip_limit", "clahe_tiles", "klt_pyramid_levels",
    "klt_max_iterations", "mask_path", "visual_loss", "delimiter", "comment", "downscale",
    "imu_noise_policy", "knot_policy",
}
_SECTIONS = ("dataset", "camera", "imu", "frontend", "estimator", "layout")


@dataclass(frozen=True)
class DatasetConfig:
    """A parsed ``configs/*.yaml``."""

    path: str
    format: str
    camera_name: str = "cam0"
    calibration: CameraCalibration | None = None
    imu_noise: ImuNoise | None = None
    gravity_m_s2: float = 9.81
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    estimator: dict = field(default_factory=dict)
    layout: dict = field(default_factory=dict)
    dataset: dict = field(default_factory=dict)


def _has_unit(key: str) -> bool:
    return key in DIMENSIONLESS_KEYS or key.endswith(UNIT_SUFFIXES) or key.startswith("layout.")


def _check_units(d: dict, where: str, path):
    for k, v in d.items():
        if where == "layout":
            continue  # file names and 0-based column indices
        if not _has_unit(k) and not isinstance(v, bool):   # a flag has no unit
            raise ConfigError(f"{path}: key {where}.{k} has no unit in its name "
                              f"(suffixes {UNIT_SUFFIXES}, or one of the dimensionless keys)")
        if isinstance(v, dict):
            _check_units(v, f"{where}.{k}", path)


def _floats(v, n, what, path):
    try:
        arr = np.asarray(v, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: {what} = {v!r} is not a list of numbers") from None
    if arr.size != n or not np.isfinite(arr).all():
        raise ConfigError(f"{path}: {what} needs {n} finite numbers, got {v!r}")
    return arr


def _num(v, what, path) -> float:
    if isinstance(v, bool):
        raise ConfigError(f"{path}: {what} = {v!r} is not a number")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: {what} = {v!r} is not a number") from None
    if not np.isfinite(x):
        raise ConfigError(f"{path}: {what} = {v!r} is not finite")
    return x


def parse_calibration(cam: dict, path) -> CameraCalibration:
    for k in ("model", "resolution_px", "intrinsics_px", "T_B_C", "rate_hz"):
        if k not in cam:
            raise ConfigError(f"{path}: camera.{k} missing")
    wh = _floats(cam["resolution_px"], 2, "camera.resolution_px", path)
    dist = cam.get("distortion") or []
    if not isinstance(dist, list):
        raise ConfigError(f"{path}: camera.distortion = {dist!r} is not a list")
    dist = [_num(d, "camera.distortion", path) for d in dist]
    if min(wh) <= 0 or any(v != int(v) for v in wh):
        raise ConfigError(f"{path}: camera.resolution_px = {cam['resolution_px']!r} is not [width, height]")
    try:
        camera = make_camera(str(cam["model"]), _floats(cam["intrinsics_px"], 4, "camera.intrinsics_px", path),
                             dist, int(wh[0]), int(wh[1]))
    except ConfigError as err:
        if str(err).startswith(str(path)):
            raise
        raise ConfigError(f"{path}: camera: {err}") from None
    T = _floats(cam["T_B_C"], 16, "camera.T_B_C", path).reshape(4, 4)
    try:
        T = check_rotation(T, "camera.T_B_C", path)     # projected onto SO(3), warns naming the file
    except InputError as err:
        raise ConfigError(str(err)) from None
    ld = cam.get("line_delay_s")
    if ld is not None:
        ld = _num(ld, "camera.line_delay_s", path)
    if ld is not None and not (0.0 <= ld < 1e-3):
        raise ConfigError(f"{path}: camera.line_delay_s = {ld} is not a line delay in [0, 1 ms) per row")
    rate = _num(cam["rate_hz"], "camera.rate_hz", path)
    if not rate > 0:
        raise ConfigError(f"{path}: camera.rate_hz = {rate} must be positive")
    return CameraCalibration(camera=camera, T_B_C=T, rate_hz=rate,
                             line_delay_s=ld, time_offset_s=_num(cam.get("time_offset_s", 0.0), "camera.time_offset_s", path))


def parse_imu_noise(imu: dict, path) -> ImuNoise:
    names = {"gyroscope_noise_density": "gyroscope_noise_density_rad_s_sqrthz",
             "gyroscope_random_walk": "gyroscope_random_walk_rad_s2_sqrthz",
             "accelerometer_noise_density": "accelerometer_noise_density_m_s2_sqrthz",
             "accelerometer_random_walk": "accelerometer_random_walk_m_s3_sqrthz", "rate_hz": "rate_hz"}
    vals = {}
    for field_name, key in names.items():
        if key not in imu:
            raise ConfigError(f"{path}: imu.{key} missing")
        v = _num(imu[key], f"imu.{key}", path)
        if not v > 0:
            raise ConfigError(f"{path}: imu.{key} = {v} must be positive")
        vals[field_name] = v
    return ImuNoise(**vals)


def load_config(path) -> DatasetConfig:
    """Read and validate a dataset config. A bare name (``"euroc"``) means the shipped
    ``gtsam_rsvio/configs/<name>.yaml`` (:func:`~gtsam_rsvio.configs.config_path`)."""
    p = Path(path)
    if not p.suffix and not p.exists():
        p = config_path(p.name)
    try:
        y = read_yaml(p)
    except InputError as err:
        raise ConfigError(str(err)) from None
    unknown = set(y) - set(_SECTIONS)
    if "dataset" not in y and y and all(isinstance(v, dict) and ("camera" in v or "imu" in v) for v in y.values()):
        raise ConfigError(f"{p} is a simulator preset file (gtsam_rsvio.simulation.config.load_config), not a "
                          "dataset config; a simulated sequence carries its own calibration (camchain.yaml, "
                          "sensor.yaml): load it without a config, or with configs/euroc.yaml-style settings")
    if unknown and all(str(k).startswith("cam") and isinstance(y[k], dict) for k in unknown):
        raise ConfigError(f"{p} is a Kalibr camchain (entries {sorted(map(str, unknown))}), not a dataset config: "
                          "pass it with --camchain (and the IMU noise file with --imu-yaml)")
    if unknown and {"gyroscope_noise_density", "accelerometer_noise_density"} <= set(y):
        raise ConfigError(f"{p} is a Kalibr imu.yaml, not a dataset config: pass it with --imu-yaml")
    if unknown:
        raise ConfigError(f"{p}: unknown sections {sorted(unknown)} (known: {_SECTIONS})")
    for sec in _SECTIONS:
        if sec in y and not isinstance(y[sec], dict):
            raise ConfigError(f"{p}: section {sec} must be a mapping")
        if sec in y:
            _check_units(y[sec], sec, p)
    ds = y.get("dataset") or {}
    if "format" not in ds:
        raise ConfigError(f"{p}: dataset.format missing")
    if y.get("layout"):  # checked now, so that a bad map names this file (WhuLayout fields)
        from gtsam_rsvio.datasets.whu import WhuLayout

        try:
            WhuLayout.from_dict(y["layout"])
        except ConfigError as err:
            raise ConfigError(f"{p}: layout: {err}") from None
    calib = parse_calibration(y["camera"], p) if y.get("camera") else None
    imu = y.get("imu") or {}
    noise = parse_imu_noise(imu, p) if imu else None
    return DatasetConfig(path=str(p), format=str(ds["format"]), camera_name=str(ds.get("camera", "cam0")),
                         calibration=calib, imu_noise=noise,
                         gravity_m_s2=_num(imu.get("gravity_m_s2", 9.81), "imu.gravity_m_s2", p),
                         frontend=FrontendConfig.from_dict(y.get("frontend")), estimator=dict(y.get("estimator") or {}),
                         layout=dict(y.get("layout") or {}), dataset=dict(ds))


def available_configs() -> list[Path]:
    return sorted(CONFIG_DIR.glob("*.yaml"))
