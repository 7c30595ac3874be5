"""The simulator's in-memory API: :func:`simulate` returns a :class:`SimResult` (a ``Sequence``,
the truth spline and every injected parameter) without touching the disk.

Clocks. The truth spline ``T_W_B(t)`` is in the IMU clock, ``t`` = float seconds since
``t0_ns`` (the first IMU stamp). Camera stamp k (camera clock, the time of row 0) is
``t_cam_k = first_frame_s + k / rate``; its row v is exposed at IMU time
``t_cam_k + time_offset + v * line_delay_true`` (``conventions.md``: ``t_imu = t_cam + offset``).
Frames are kept while their whole exposure lies inside [0, duration) of the IMU clock.

In memory, image mode holds no pixels: ``SimResult.render(k)`` renders frame k on demand
(``Sequence.images`` is filled by :func:`~gtsam_rsvio.simulation.writer.write_sequence`).

Random streams (so that one change does not reshuffle the others): IMU ``default_rng([seed, 0])``,
feature tracker ``[seed, 1]``, image noise of frame k keyed by ``[seed, 2, k]``, texture ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtsam_rsvio.camera.models import CameraModel, make_camera
from gtsam_rsvio.datasets.sequence import (
    CameraCalibration,
    FrameObservations,
    GroundTruth,
    ImuNoise,
    ImuSamples,
    Sequence,
)
from gtsam_rsvio.rotations import rot_to_quat_wxyz
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.features import FeatureTracker, FrameTruth
from gtsam_rsvio.simulation.imu import ImuTruth, imu_times_ns, synthesize_imu
from gtsam_rsvio.simulation.profiles import truth_spline
from gtsam_rsvio.timeutil import NS_PER_S, to_rel_s
from gtsam_rsvio.trajectory.spline import SplitSpline

SPLINE_MARGIN_S = 1.0



def cameras(cfg: SimConfig) -> tuple[CameraModel, CameraModel]:
    """(configured, true) camera models; the true one differs by ``distortion_mismatch`` on k1."""
    c = cfg.camera
    configured = make_camera(c.distortion_model, c.intrinsics_px, c.distortion_coefficients, c.width_px, c.height_px)
    dk = cfg.effects.distortion_mismatch
    if dk == 0.0:
        return configured, configured
    model = c.distortion_model
    coeffs = list(c.distortion_coefficients) or [0.0, 0.0, 0.0, 0.0]
    if configured.name == "pinhole":
        model, coeffs = "radial-tangential", [0.0, 0.0, 0.0, 0.0]
    coeffs[0] += dk
    return configured, make_camera(model, c.intrinsics_px, coeffs, c.width_px, c.height_px)


@dataclass
class SimResult:
    """A simulated sequence in memory with all its truth."""

    config: SimConfig
    sequence: Sequence
    spline: SplitSpline                 # T_W_B(t), IMU clock, seconds since t0_ns
    t0_ns: int
    frame_t_cam_ns: np.ndarray          # camera stamps (camera clock, row 0)
    camera_configured: CameraModel
    camera_true: CameraModel
    T_B_C: np.ndarray
    line_delay_true_s: float
    imu_truth: ImuTruth
    landmarks_W: dict = field(default_factory=dict)   # id -> (3,) world point (feature mode)
    frame_truth: list = field(default_factory=list)   # FrameTruth per frame (feature mode)
    outlier_ids: set = field(default_factory=set)
    truth: dict = field(default_factory=dict)          # the content of truth.yaml

    def frame_time_imu_s(self, k: int) -> float:
        """IMU-clock time (s since t0) of frame k's row 0."""
        return float(to_rel_s(self.frame_t_cam_ns[k], self.t0_ns)) + self.config.effects.time_offset

    def render(self, k: int, room=None, bearings=None) -> np.ndarray:
        """Frame k as uint8 (image mode; also works in feature mode for inspection)."""
        from gtsam_rsvio.simulation.render import noise_key, pixel_bearings, render_frame

        room = room or self._room()
        bearings = pixel_bearings(self.camera_true) if bearings is None else bearings
        return render_frame(room, bearings, self.spline, self.T_B_C, self.frame_time_imu_s(k),
                            self.line_delay_true_s, self.config.effects.exposure_blur,
                            self.config.images.blur_samples, noise_grey=self.config.images.image_noise_grey,
                            noise_key=noise_key(self.config.seed, k))

    def _room(self):
        from gtsam_rsvio.simulation.scene import make_room

        if getattr(self, "_room_cache", None) is None:
            self._room_cache = make_room(self.config.seed, self.config.images.texel_m, self.config.images.texture_px)
        return self._room_cache


def frame_stamps_ns(cfg: SimConfig, line_delay_true_s: float) -> np.ndarray:
    """Camera stamps whose full exposure (IMU clock) lies inside [0, duration)."""
    c, e = cfg.camera, cfg.effects
    n = int(np.floor(cfg.duration_s * c.rate_hz)) + 2
    t_cam = c.first_frame_s + np.arange(n) / c.rate_hz
    t_ns = np.int64(cfg.t0_ns) + np.rint(t_cam * NS_PER_S).astype(np.int64)
    t_rel = to_rel_s(t_ns, cfg.t0_ns) + e.time_offset
    readout = (c.height_px - 1) * line_delay_true_s
    keep = (t_rel - e.exposure_blur / 2 >= 0.0) & (t_rel + readout + e.exposure_blur / 2 < cfg.duration_s)
    return t_ns[keep]


def simulate(cfg: SimConfig, progress: bool = False, observations: bool = True, time_warp=None) -> SimResult:
    """Simulate one sequence in memory (feature tracks computed; images rendered on demand).

    ``observations=False`` skips the feature tracker (IMU, ground truth and frame stamps only).
    ``time_warp``: passed to :func:`~gtsam_rsvio.simulation.profiles.truth_spline` (the ``rest``
    fault; sensor faults are applied afterwards by :func:`gtsam_rsvio.simulation.faults.simulate_with_faults`).
    """
    cfg = cfg.validate()
    e = cfg.effects
    spline = truth_spline(cfg.profile, -SPLINE_MARGIN_S, cfg.duration_s + SPLINE_MARGIN_S, time_warp=time_warp)
    t_imu_ns = imu_times_ns(cfg.t0_ns, cfg.duration_s, cfg.imu.rate_hz)
    gyro, acc, imu_truth = synthesize_imu(spline, t_imu_ns, cfg.t0_ns, cfg.imu, e, cfg.gravity_m_s2,
                                          np.random.default_rng([cfg.seed, 0]))
    cam_cfg, cam_true = cameras(cfg)
    T_B_C = np.asarray(cfg.camera.T_B_C, dtype=float)
    ld_conf = cfg.camera.line_delay_us / 1e6
    ld_true = ld_conf + e.line_delay_mismatch
    t_cam_ns = frame_stamps_ns(cfg, ld_true)

    ev = spline.evaluate(to_rel_s(t_imu_ns, cfg.t0_ns))
    gt = GroundTruth(t_imu_ns, ev.p_W_B, rot_to_quat_wxyz(ev.R_W_B), ev.v_W_B,
                     imu_truth.bias_gyro_rad_s, imu_truth.bias_acc_m_s2)
    noise = ImuNoise(cfg.imu.gyroscope_noise_density, cfg.imu.gyroscope_random_walk,
                     cfg.imu.accelerometer_noise_density, cfg.imu.accelerometer_random_walk, cfg.imu.rate_hz)
    calib = CameraCalibration(cam_cfg, T_B_C, cfg.camera.rate_hz, ld_conf, 0.0)
    seq = Sequence(name=f"sim-{cfg.profile}-seed{cfg.seed}", imu=ImuSamples(t_imu_ns, gyro, acc),
                   imu_noise=noise, calibration=calib, groundtruth=gt, gravity_m_s2=cfg.gravity_m_s2,
                   source=f"simulated ({cfg.profile}, seed {cfg.seed}, {cfg.mode})")
    result = SimResult(cfg, seq, spline, cfg.t0_ns, t_cam_ns, cam_cfg, cam_true, T_B_C, ld_true, imu_truth)

    if cfg.mode == "features" and observations:
        from gtsam_rsvio.simulation.profiles import ROOM_MAX_M, ROOM_MIN_M

        tracker = FeatureTracker(cfg.features, e.outlier_tracks, cam_true, T_B_C, ROOM_MIN_M, ROOM_MAX_M,
                                 np.random.default_rng([cfg.seed, 1]))
        frames: list[FrameObservations] = []
        it = range(len(t_cam_ns))
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc="features", unit="frame")
        for k in it:
            ids, uv, ftruth = tracker.step(k, spline, result.frame_time_imu_s(k), ld_true, e.exposure_blur,
                                           cfg.images.blur_samples)
            xy = cam_cfg.undistort(uv) if len(uv) else np.zeros((0, 2))
            frames.append(FrameObservations(int(t_cam_ns[k]), ids, uv, xy))
            result.frame_truth.append(ftruth)
        seq.features = frames
        result.landmarks_W = tracker.landmarks
        result.outlier_ids = tracker.outlier_ids
    result.truth = truth_dict(result)
    seq.extras["truth"] = result.truth
    return result


def truth_dict(r: SimResult) -> dict:
    """Every injected parameter (the content of ``truth.yaml``), SI units."""
    cfg, e = r.config, r.config.effects
    n_obs_per_track: dict[int, int] = {}
    for ft in r.frame_truth:
        for i in ft.feature_ids:
            n_obs_per_track[int(i)] = n_obs_per_track.get(int(i), 0) + 1
    multi = [i for i, n in n_obs_per_track.items() if n >= 2]
    outl = sorted(i for i in r.outlier_ids if i in n_obs_per_track)
    d = {
        "profile": cfg.profile,
        "seed": cfg.seed,
        "mode": cfg.mode,
        "duration_s": cfg.duration_s,
        "t0_ns": int(cfg.t0_ns),
        "gravity_m_s2": cfg.gravity_m_s2,
        "line_delay_s_configured": cfg.camera.line_delay_us / 1e6,
        "line_delay_s_true": r.line_delay_true_s,
        "time_offset_s_configured": 0.0,
        "time_offset_s_true": e.time_offset,
        "exposure_s": e.exposure_blur,
        "distortion_model_true": r.camera_true.name,
        "distortion_coefficients_configured": [float(x) for x in r.camera_configured.opencv_distortion()],
        "distortion_coefficients_true": [float(x) for x in r.camera_true.opencv_distortion()],
        "bias_gyro_init_rad_s": [float(x) for x in r.imu_truth.bias_gyro_rad_s[0]],
        "bias_acc_init_m_s2": [float(x) for x in r.imu_truth.bias_acc_m_s2[0]],
        "imu_M_gyro": r.imu_truth.M_gyro.tolist(),
        "imu_M_acc": r.imu_truth.M_acc.tolist(),
        "imu_G_gyro_rad_s_per_m_s2": r.imu_truth.G_gyro.tolist(),
        "effects": {k: float(v) for k, v in e.__dict__.items()},
        "effects_active": sorted(e.active()),
        "frames": int(len(r.frame_t_cam_ns)),
        "imu_samples": int(len(r.sequence.imu)),
        "truth_knot_dt_s": r.spline.dt_s,
        "config": cfg.to_dict(),
    }
    if cfg.mode == "features":
        d["landmarks"] = len(r.landmarks_W)
        d["tracks_with_2plus_observations"] = len(multi)
        d["outlier_track_ids"] = outl
        d["outlier_fraction_true"] = (len([i for i in outl if i in set(multi)]) / len(multi)) if multi else 0.0
        d["observations"] = int(sum(len(ft.feature_ids) for ft in r.frame_truth))
    return d


def with_overrides(cfg: SimConfig, **kw) -> SimConfig:
    """Convenience: ``replace`` on nested fields, e.g. ``with_overrides(cfg, imu=dict(noise=False))``."""
    from gtsam_rsvio.simulation.config import config_from_dict

    return config_from_dict(kw, base=cfg)


__all__ = ["SimResult", "simulate", "truth_dict", "frame_stamps_ns", "cameras", "with_overrides",
           "FrameTruth"]
