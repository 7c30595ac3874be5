"""Typed, frozen configuration of the simulator (one dataclass per concern, units in names).

Every field can be set from ``configs/sim.yaml`` (section names = the dataclass attribute names of
:class:`SimConfig`) and the effects from the command line with ``--effect NAME=VALUE``.

Effects (all off by default, i.e. magnitude 0; see :class:`EffectsConfig` for the exact model):

| name | unit | what changes |
|---|---|---|
| ``time_offset`` | s | true ``t_imu = t_cam + time_offset``; ``camchain.yaml`` still says 0 |
| ``imu_scale`` | 1 | gyro and accel scale factor ``1 + s`` on every axis |
| ``gyro_scale`` / ``acc_scale`` | 1 | the same, one sensor only (adds to ``imu_scale``) |
| ``imu_misalignment`` | rad | lower-triangular axis non-orthogonality ``(+a, -a, +a)``, both sensors |
| ``gyro_g_sensitivity`` | rad s^-1 / (m s^-2) | gyro reads ``+ G f_B``, ``G = g I`` |
| ``colored_imu_noise`` | m s^-2 (RMS, accel) | resonant AR(2) vibration, gyro RMS scaled by the density ratio |
| ``outlier_tracks`` | 1 (fraction of tracks) | feature mode: tracks that jump once to a wrong place and stay there |
| ``line_delay_mismatch`` | s per row | true line delay = configured + value |
| ``distortion_mismatch`` | 1 | true k1 = configured k1 + value |
| ``exposure_blur`` | s | exposure time; each row is integrated over ``t_row +- exposure / 2`` (feature mode: the centroid) |

:data:`EFFECT_RANGES` gives magnitudes of real devices per effect and :func:`draw_effect` draws one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from gtsam_rsvio.errors import ConfigError

# default extrinsic: camera z (optical axis) = body x (forward), camera x = -body y, camera y = -body z,
# then a small rotation so that no axis is exactly aligned (a real mount never is)
_R_B_C_NOMINAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _default_T_B_C() -> tuple:
    from gtsam_rsvio.trajectory.so3 import exp_np

    R = _R_B_C_NOMINAL @ exp_np(np.array([0.010, -0.020, 0.015]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.05, -0.03, 0.02]
    return tuple(tuple(float(x) for x in row) for row in T)


@dataclass(frozen=True)
class ImuConfig:
    """IMU: rate and continuous-time noise densities (defaults: EuRoC ADIS16448 datasheet values)."""

    rate_hz: float = 200.0
    gyroscope_noise_density: float = 1.6968e-4      # rad / s / sqrt(Hz)
    gyroscope_random_walk: float = 1.9393e-5        # rad / s^2 / sqrt(Hz)
    accelerometer_noise_density: float = 2.0e-3     # m / s^2 / sqrt(Hz)
    accelerometer_random_walk: float = 3.0e-3       # m / s^3 / sqrt(Hz)
    bias_gyro_init_rad_s: tuple = (0.0020, -0.0030, 0.0015)
    bias_acc_init_m_s2: tuple = (0.040, -0.060, 0.050)
    noise: bool = True                               # False: exact measurements (bias still applied)


@dataclass(frozen=True)
class CameraConfig:
    """Rolling-shutter camera (CONFIGURED values: what the estimator is told)."""

    rate_hz: float = 20.0
    width_px: int = 640
    height_px: int = 480
    intrinsics_px: tuple = (458.654, 457.296, 319.5, 239.5)   # fx, fy, cx, cy
    distortion_model: str = "radial-tangential"                # or "equidistant", "pinhole"
    distortion_coefficients: tuple = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    T_B_C: tuple = field(default_factory=_default_T_B_C)      # 4x4 camera -> body
    line_delay_us: float = 29.47                               # seconds per row * 1e6
    first_frame_s: float = 0.0                                 # first camera stamp after the IMU start


@dataclass(frozen=True)
class FeatureConfig:
    """Feature-track mode (a simulated KLT tracker)."""

    target_per_frame: int = 150          # tracks maintained; new landmarks spawn where tracks are lost
    min_distance_px: float = 25.0        # spawn only this far from existing tracks
    border_px: float = 2.0               # observations closer to the image edge are lost
    spawn_margin_px: float = 0.0         # new landmarks only at pixels this far inside the edge (the front
                                         # end's detection_margin_px; 0 = anywhere, the published tables)
    max_track_length_frames: int = 60    # a track ends after this many frames
    drop_probability: float = 0.02       # per frame, a track is lost at random (occlusion, tracker)
    min_depth_m: float = 0.4
    depth_fraction_range: tuple = (0.25, 1.0)   # landmark depth = U(range) * distance to the wall
    pixel_noise_px: float = 0.5          # isotropic Gaussian sigma on u and v
    outlier_jump_px: tuple = (5.0, 30.0)  # outlier tracks jump by U(range) px in a random direction


@dataclass(frozen=True)
class ImageConfig:
    """Image mode: the room's textured walls rendered row by row."""

    texel_m: float = 0.005               # texture resolution on the walls
    texture_px: int = 2048               # square texture tile (wraps)
    image_noise_grey: float = 1.5        # Gaussian sigma, 8-bit grey levels
    blur_samples: int = 8                # sub-samples per row when exposure_blur > 0
    png_compression: int = 1             # cv2 IMWRITE_PNG_COMPRESSION (0..9)


@dataclass(frozen=True)
class EffectsConfig:
    """Injectable effects, all zero (off) by default. Model of the measurements:

    ``omega_meas = M_g omega_B + G f_B + b_g + n_g + c_g``,
    ``a_meas = M_a f_B + b_a + n_a + c_a``, ``f_B = R_W_B^T (acc_W - g_W)``, with
    ``M = (I + diag(s)) (I + L)``, ``s`` the scale errors (``imu_scale`` + the sensor's own),
    ``L`` strictly lower triangular with ``L[1,0] = a, L[2,0] = -a, L[2,1] = a`` (``imu_misalignment``),
    ``G = gyro_g_sensitivity * I``, and ``c`` the coloured vibration: a resonant AR(2) process with
    poles ``r exp(+-i theta)``, ``theta = 2 pi f0 / rate``, ``r = exp(-pi f0 / (Q rate))`` (a peak at
    ``f0`` of width ``f0 / Q``), scaled to RMS ``colored_imu_noise`` per accel axis and
    ``colored_imu_noise * gyroscope_noise_density / accelerometer_noise_density`` per gyro axis.
    """

    time_offset: float = 0.0
    imu_scale: float = 0.0
    gyro_scale: float = 0.0
    acc_scale: float = 0.0
    imu_misalignment: float = 0.0
    gyro_g_sensitivity: float = 0.0
    colored_imu_noise: float = 0.0
    colored_imu_noise_center_hz: float = 20.0
    colored_imu_noise_q: float = 4.0
    outlier_tracks: float = 0.0
    line_delay_mismatch: float = 0.0
    distortion_mismatch: float = 0.0
    exposure_blur: float = 0.0

    def active(self) -> dict:
        """The effects switched on (non-zero magnitude), name -> value."""
        skip = {"colored_imu_noise_center_hz", "colored_imu_noise_q"}
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name not in skip and getattr(self, f.name) != 0.0}


@dataclass(frozen=True)
class SimConfig:
    """Everything one simulated sequence needs."""

    profile: str = "medium-1"
    duration_s: float = 60.0
    seed: int = 0
    mode: str = "features"               # "features" or "images"
    gravity_m_s2: float = 9.81
    t0_ns: int = 1_600_000_000_000_000_000   # absolute time of the first IMU sample
    imu: ImuConfig = ImuConfig()
    camera: CameraConfig = CameraConfig()
    features: FeatureConfig = FeatureConfig()
    images: ImageConfig = ImageConfig()
    effects: EffectsConfig = EffectsConfig()

    def validate(self) -> "SimConfig":
        from gtsam_rsvio.simulation.profiles import PROFILES

        if self.profile not in PROFILES:
            raise ConfigError(f"profile {self.profile!r} unknown; choose one of {sorted(PROFILES)}")
        if not (self.duration_s > 0 and np.isfinite(self.duration_s)):
            raise ConfigError(f"duration_s must be positive, got {self.duration_s}")
        if self.mode not in ("features", "images"):
            raise ConfigError(f"mode must be 'features' or 'images', got {self.mode!r}")
        if not self.imu.rate_hz > 0 or not self.camera.rate_hz > 0:
            raise ConfigError(f"rates must be positive (imu {self.imu.rate_hz} Hz, camera {self.camera.rate_hz} Hz)")
        ld = self.camera.line_delay_us / 1e6 + self.effects.line_delay_mismatch
        if not (0 <= ld < 1e-3 and 0 <= self.camera.line_delay_us < 1e3):
            raise ConfigError(f"line delay must be in [0, 1000) us per row (configured "
                              f"{self.camera.line_delay_us} us, true {ld * 1e6} us)")
        if self.effects.exposure_blur >= 1.0 / self.camera.rate_hz:
            raise ConfigError(f"exposure_blur {self.effects.exposure_blur} s exceeds the frame period")
        # a readout longer than the frame period (no vertical blanking, e.g. WHU-like 480 rows x
        # 69.44 us at 30 Hz plus a mismatch) is allowed: frames then overlap in time, harmlessly
        if not 0.0 <= self.effects.outlier_tracks <= 1.0:
            raise ConfigError(f"outlier_tracks is a fraction in [0, 1], got {self.effects.outlier_tracks}")
        if self.effects.exposure_blur < 0:
            raise ConfigError(f"exposure_blur must be >= 0 s, got {self.effects.exposure_blur}")
        if abs(self.effects.time_offset) > 0.5:
            raise ConfigError(f"|time_offset| must be <= 0.5 s, got {self.effects.time_offset}")
        T = np.asarray(self.camera.T_B_C, dtype=float)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
            raise ConfigError("camera.T_B_C must be a 4x4 rigid transform")
        return replace(self, duration_s=float(self.duration_s))

    def to_dict(self) -> dict:
        return _plain(dataclasses.asdict(self))


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _coerce(default, value, where: str):
    """Convert a YAML / CLI value to the type of the field's default."""
    try:
        if isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if isinstance(default, int):
            return int(value)
        if isinstance(default, float):
            v = float(value)
            if not np.isfinite(v):
                raise ValueError(value)
            return v
        if isinstance(default, tuple):
            if isinstance(value, str):
                value = [float(s) for s in value.split(",")]
            return tuple(tuple(float(a) for a in v) if isinstance(v, (list, tuple)) else float(v) for v in value)
        if isinstance(default, str):
            return str(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: cannot read {value!r} as {type(default).__name__}") from None
    raise ConfigError(f"{where}: unsupported field type")


def _update(obj, overrides: dict, where: str):
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where}: expected a mapping, got {overrides!r}")
    names = {f.name for f in fields(obj)}
    kw = {}
    for key, value in overrides.items():
        if key not in names:
            raise ConfigError(f"{where}: unknown field {key!r} (fields: {sorted(names)})")
        cur = getattr(obj, key)
        if dataclasses.is_dataclass(cur):
            kw[key] = _update(cur, value, f"{where}.{key}")
        else:
            kw[key] = _coerce(cur, value, f"{where}.{key}")
    return replace(obj, **kw)


def config_from_dict(data: dict, base: SimConfig | None = None, where: str = "config") -> SimConfig:
    """A :class:`SimConfig` from a nested mapping (unknown keys raise :class:`ConfigError`)."""
    return _update(base or SimConfig(), data or {}, where)


def load_config(path: str | Path, preset: str = "default") -> SimConfig:
    """Read ``preset`` from a simulator YAML file (top-level keys are preset names)."""
    import yaml

    from gtsam_rsvio.errors import InputError

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise InputError(f"cannot read: {err}", path) from None
    except yaml.YAMLError as err:
        raise InputError(f"not valid YAML: {err}", path) from None
    if not isinstance(data, dict) or preset not in data:
        raise ConfigError(f"{path}: no preset {preset!r} (found {sorted(data) if isinstance(data, dict) else data})")
    return config_from_dict(data[preset], where=f"{path}:{preset}")


def parse_effects(items, base: EffectsConfig | None = None) -> EffectsConfig:
    """``["time_offset=0.003", ...]`` -> :class:`EffectsConfig` (bad names/values raise ConfigError)."""
    over = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--effect expects NAME=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        over[name.strip()] = value.strip()
    return _update(base or EffectsConfig(), over, "effect")


# Magnitudes of real devices, for tests that hide an effect (issue 7): name -> (unit, low, high,
# signed). A drawn magnitude is U(low, high), with a random sign when ``signed``. Sources: the
# issue's acceptance figures (time offsets >= 3 ms, gyro scale errors >= 0.5 %, line-delay
# mismatches >= 5 us), MEMS datasheets (BMI160 / ICM-20602 class: misalignment ~1-5 mrad,
# g-sensitivity ~0.1 deg/s/g = 1.8e-4 rad/s per m/s^2), phone auto-exposure times (5-15 ms).
EFFECT_RANGES = {
    "time_offset": ("s", 0.003, 0.010, True),
    "imu_scale": ("1", 0.005, 0.02, True),
    "imu_misalignment": ("rad", 0.001, 0.005, True),
    "gyro_g_sensitivity": ("rad s^-1 / (m s^-2)", 2e-4, 1e-3, True),
    "colored_imu_noise": ("m s^-2", 0.05, 0.3, False),
    "outlier_tracks": ("1", 0.05, 0.2, False),
    "line_delay_mismatch": ("s", 5e-6, 15e-6, True),
    "distortion_mismatch": ("1", 0.01, 0.05, True),
    "exposure_blur": ("s", 0.005, 0.015, False),
}


def draw_effect(rng: np.random.Generator, names=None) -> tuple[str, float]:
    """One effect of :data:`EFFECT_RANGES` (or of ``names``) and a magnitude drawn from its range."""
    names = sorted(EFFECT_RANGES) if names is None else list(names)
    unknown = [n for n in names if n not in EFFECT_RANGES]
    if unknown or not names:
        raise ConfigError(f"unknown effects {unknown} (catalogue: {sorted(EFFECT_RANGES)})")
    name = names[int(rng.integers(len(names)))]
    _, lo, hi, signed = EFFECT_RANGES[name]
    value = float(rng.uniform(lo, hi))
    if signed and rng.uniform() < 0.5:
        value = -value
    return name, value
