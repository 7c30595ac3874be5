"""Discrete-time initialization of Ctrl-VIO (paper sec. III-D; VINS-Mono's procedure).

:func:`initialize` takes the frames of the window (oldest first), the IMU samples covering them
and the calibration, and returns :class:`InitResult` or :class:`NotYet`:

1. static check (:mod:`.static`): IMU at rest over the last ``static_window_s`` and no image
   motion -> gravity from the mean accelerometer, gyro bias from the mean gyroscope, zero
   velocity;
2. otherwise visual SfM up to scale (:mod:`.sfm`: reference frame by rotation-compensated
   parallax, essential matrix, triangulation, PnP, bundle adjustment);
3. visual-inertial alignment (:mod:`.alignment`: gyro bias, velocities, gravity and metric
   scale, gravity refined on the sphere);
4. rotation into the gravity-aligned world W, ``R_W_c0 g_c0 = (0, 0, -g)`` with zero yaw of
   the first body frame and ``p_W_B0 = 0``:
   ``R_W_Bk = R_W_c0 R_c0_Bk``, ``p_W_Bk = R_W_c0 (p_c0_Bk - p_c0_B0)``, ``v_W_Bk = R_W_c0 v_c0_Bk``;
5. optional visual-inertial bundle adjustment (:mod:`.vi_refine`), accepted when it lowers the
   cost, moves gravity by less than ``vi_max_tilt_change_rad + | |g_lin| / g - 1 |`` and leaves
   the gyro bias inside its prior (``|b_g / s_p|^2`` below ``CHI2_3DOF_99``; else the
   alignment's states are kept: on the independent sequence at 1.4x speed the refinement took
   the gyro bias to 0.28 rad/s, 5.6 s_p, truth 0.014, and the window never recovered). Measured on the simulated rolling-shutter profiles (line
   delay 29.47 us, unknown to the initialization): where the linear alignment was consistent
   (|g_lin| within 0.6 % of g) the refinement moved gravity by up to 0.13 rad *away* from truth
   (the global-shutter model explaining rolling-shutter motion), while on 0.5 s noisy windows
   whose |g_lin| was 10 % low it had to move gravity by 0.04-0.05 rad *towards* truth.

Rolling shutter is ignored throughout (each frame is treated as exposed at its timestamp, the
first row's time): the paper (III-D) finds the discrete-time initialization good enough as the
starting point of the continuous-time window, which models the row times and the line delay.
Two mitigations: the visual-inertial refinement treats the image motion an unknown line delay
(<= ``rs_max_line_delay_s``) can cause as extra noise (:func:`vi_refine.rs_sigma_px`), and
``use_calibrated_line_delay`` (off by default) rotates each observation to its frame's
first-row pose with the gyro and ``calibration.line_delay_s``
(:func:`compensate_rolling_shutter`). Measured on the six simulated profiles (29.47 us,
480 rows): without compensation scale 0.84-1.06 and tilt 0.009-0.032 rad; on fast-1 the
compensation takes the scale from 0.84 to 0.99.

:class:`Initializer` keeps a VINS-Mono-style window: the newest frame always enters; the
second-newest stays only if it is a keyframe (mean normalized-plane parallax to the frame before
it at least :meth:`InitConfig.keyframe_parallax_norm`, ``keyframe_parallax_px`` at the 460 px
reference focal length, or fewer than ``min_tracked_fraction`` of that frame's tracks still
seen); at most ``window_size`` frames, the oldest leaving first; with ``require_full_window``
initialization is tried only once the window is full (as VINS-Mono), so that it spans about
``window_size * keyframe_parallax_px`` of parallax rather than the first 20 px.

Not enough frames, parallax, tracks, or an alignment that fails its checks -> :class:`NotYet`
(the caller retries with later frames). Inconsistent input (unsorted frames, no calibration,
IMU gaps) -> :class:`EstimationError`.
"""

from __future__ import annotations

import logging
from typing import Sequence as Seq

import gtsam
import numpy as np

from gtsam_rsvio.datasets.sequence import CameraCalibration, FrameObservations, ImuNoise, ImuSamples
from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.estimator.initialization import alignment, sfm, static, vi_refine
from gtsam_rsvio.estimator.initialization import imu as imu_mod
from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.initialization.imu import Preintegrator, imu_params
from gtsam_rsvio.estimator.initialization.types import InitResult, LandmarkInit, NotYet

log = logging.getLogger(__name__)

#: Chi-square 99 % quantile, 3 degrees of freedom (the refined gyro bias against its prior).
CHI2_3DOF_99 = 11.34


def _check_inputs(frames, imu, calibration):
    if calibration is None:
        raise EstimationError("initialization needs the camera calibration (T_B_C, intrinsics)")
    T = np.asarray(calibration.T_B_C, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise EstimationError(f"T_B_C must be a finite 4x4 matrix, got shape {T.shape}")
    t = np.array([f.t_ns for f in frames], dtype=np.int64)
    if len(t) and not np.all(np.diff(t) > 0):
        raise EstimationError("frames must be strictly increasing in time")
    if len(imu) < 2 or not np.all(np.diff(imu.t_ns) > 0):
        raise EstimationError("IMU samples must be at least 2, strictly increasing in time")
    for f in frames:
        if f.xy_norm.shape != (len(f.feature_ids), 2):
            raise EstimationError(f"frame {f.t_ns}: xy_norm shape {f.xy_norm.shape} does not "
                                  f"match {len(f.feature_ids)} feature ids")


def _landmarks(ids, points_W, seen, R_W_B, p_W_B, T_B_C) -> LandmarkInit:
    """Triangulated tracks with their anchor (first window frame that sees them) and inverse
    depth ``1 / z`` in the anchor camera, ``p_C = R_W_C^T (p_W - p_W_C)``, ``T_W_C = T_W_B T_B_C``."""
    rows = np.nonzero(np.isfinite(points_W).all(axis=1))[0]
    anchor = np.argmax(seen[rows], axis=1)
    R_W_C = R_W_B[anchor] @ T_B_C[:3, :3]
    p_W_C = p_W_B[anchor] + np.einsum("kij,j->ki", R_W_B[anchor], T_B_C[:3, 3])
    p_C = np.einsum("kji,kj->ki", R_W_C, points_W[rows] - p_W_C)
    return LandmarkInit(ids[rows].copy(), points_W[rows].copy(), anchor.astype(np.int64), 1.0 / p_C[:, 2])


def compensate_rolling_shutter(frames, imu: ImuSamples, R_B_C: np.ndarray, line_delay_s: float,
                               off_ns: int) -> list[FrameObservations]:
    """Rotate each observation's bearing to its frame's first-row camera pose (rotation only).

    Row v of frame k is exposed at ``t_k + v l``; with the gyro ``omega_B`` at mid-readout taken
    constant over the readout, ``R_Ck(t_k)^T R_Ck(t_k + v l) = R_B_C^T Exp(omega_B v l) R_B_C``,
    so the bearing ``f = [x, y, 1]`` becomes ``R_B_C^T Exp(omega_B v l) R_B_C f`` (re-normalized
    to z = 1). The translation during the readout (depth-dependent) is left, and so is the gyro
    bias (0.01 rad/s over a 15 ms readout: 0.15 mrad)."""
    out = []
    for f in frames:
        if len(f) == 0:
            out.append(f)
            continue
        v = np.asarray(f.uv_raw, dtype=float)[:, 1]
        t_mid = int(f.t_ns + off_ns + round(0.5 * np.nanmax(v) * line_delay_s * 1e9))
        w_C = R_B_C.T @ imu_mod.gyro_at(imu, t_mid)
        phi = np.outer(v * line_delay_s, w_C)                       # (M,3) rotation vectors, C frame
        ray = np.hstack([f.xy_norm, np.ones((len(f), 1))])
        ray = imu_mod._rotate(phi, ray)
        with np.errstate(invalid="ignore", divide="ignore"):
            xy = ray[:, :2] / ray[:, 2:3]
        out.append(FrameObservations(f.t_ns, f.feature_ids, f.uv_raw, xy))
    return out


def _static_result(frames, imu, calibration, config, g, t_imu, time_offset_s, info) -> InitResult:
    """At rest (:mod:`.static`): every window frame gets the resting pose, zero velocity; each
    track a point at ``static_landmark_depth_m`` along its ray in its anchor camera."""
    R_W_B0, bg, acc_mean = static.static_states(imu, int(t_imu[-1]), config)
    K = len(frames)
    R_W_B = np.repeat(R_W_B0[None], K, axis=0)
    p_W_B = np.zeros((K, 3))
    tracks = sfm.Tracks.from_frames(list(frames))
    seen = tracks.seen()
    rows = np.nonzero(seen.any(axis=1))[0]
    anchor = np.argmax(seen[rows], axis=1)
    d = config.static_landmark_depth_m
    xy = tracks.xy[rows, anchor]
    p_C = d * np.hstack([xy, np.ones((len(rows), 1))])
    T_B_C = np.asarray(calibration.T_B_C, dtype=float)
    R_W_C = R_W_B0 @ T_B_C[:3, :3]
    p_W = p_C @ R_W_C.T + R_W_B0 @ T_B_C[:3, 3]
    lm = LandmarkInit(tracks.ids[rows].copy(), p_W, anchor.astype(np.int64), np.full(len(rows), 1.0 / d))
    log.info("static initialization: gyro bias %s rad/s, tilt from |acc| %.3f m/s^2",
             np.round(bg, 5), np.linalg.norm(acc_mean))
    return InitResult("static", np.array([f.t_ns for f in frames], dtype=np.int64), R_W_B, p_W_B,
                      np.zeros((K, 3)), bg, np.zeros(3), False, g, float("nan"), lm,
                      time_offset_s, {"static": info})


def initialize(frames: Seq[FrameObservations], imu: ImuSamples, calibration: CameraCalibration,
               imu_noise: ImuNoise | None = None, config: InitConfig = InitConfig(),
               gravity_m_s2: float | None = None, static_only: bool = False) -> InitResult | NotYet:
    """Initialize from the window ``frames`` (oldest first; the last ``window_size`` are used for
    structure from motion, all of them for the test of rest).
    See the module docstring for the steps and the frames of the outputs. ``static_only``:
    try only the static initialization (the window is not full yet)."""
    g = float(config.gravity_m_s2 if gravity_m_s2 is None else gravity_m_s2)
    frames = list(frames)
    _check_inputs(frames, imu, calibration)
    off_ns = int(round(calibration.time_offset_s * 1e9))
    # frames the IMU does not cover: before its start they are dropped, after its end we wait
    frames = [f for f in frames if f.t_ns + off_ns >= imu.t_ns[0]]
    if not frames:
        return NotYet("no frame inside the IMU's time range yet")
    if frames[-1].t_ns + off_ns > imu.t_ns[-1]:
        return NotYet("waiting for IMU samples up to the newest frame")
    all_frames = frames  # the rest test may look further back than the window
    frames = frames[-config.window_size:]
    t_imu = np.array([f.t_ns + off_ns for f in frames], dtype=np.int64)
    cam = calibration.camera
    focal = 0.5 * (cam.fx + cam.fy)
    T_B_C = np.asarray(calibration.T_B_C, dtype=float)
    R_B_C = T_B_C[:3, :3]

    if config.allow_static:
        at_rest, info = static.at_rest(imu, all_frames, int(t_imu[-1]), imu_noise, config, g, focal)
        if at_rest:
            return _static_result(frames, imu, calibration, config, g, t_imu, calibration.time_offset_s, info)

    if static_only:
        return NotYet(f"not at rest, and {len(frames)} frames are not a full window yet")
    if len(frames) < config.min_frames:
        return NotYet(f"{len(frames)} frames in the window (< {config.min_frames})")
    ld_cal = calibration.line_delay_s
    rs_compensated = bool(config.use_calibrated_line_delay and ld_cal)
    if rs_compensated:
        frames = compensate_rolling_shutter(frames, imu, R_B_C, float(ld_cal), off_ns)
    pre = Preintegrator(imu, t_imu, imu_params(g, imu_noise))
    tracks = sfm.Tracks.from_frames(frames)
    # gyro-only rotation of every frame relative to the newest (bias neglected), for parallax
    pims0 = pre.integrate(gtsam.imuBias.ConstantBias())
    K = len(frames)
    R_Bk_Bn = [np.eye(3)] * K
    for k in range(K - 2, -1, -1):
        R_Bk_Bn[k] = pims0[k].deltaRij().matrix() @ R_Bk_Bn[k + 1]
    R_Ck_Cn = [R_B_C.T @ R @ R_B_C for R in R_Bk_Bn]
    l, par = sfm.select_reference(tracks, R_Ck_Cn, focal, config)
    if l is None:
        best = max(par.values()) if par else 0.0
        return NotYet(f"not enough parallax: best {best:.1f} px (< {config.min_parallax_px} px)",
                      {"parallax_px": par})
    s = sfm.run_sfm(tracks, l, focal, config)
    if isinstance(s, str):
        return NotYet("structure from motion: " + s, {"reference_frame": l})
    a = alignment.align(s.R_c0_C, s.p_c0_C, T_B_C, pre, g, config.gyro_bias_iterations,
                        config.gravity_refine_iterations, config.gravity_tolerance_rel,
                        config.max_scale_rel_std, config.gyro_bias_prior_sigma_rad_s)
    if isinstance(a, str):
        return NotYet(a, {"reference_frame": l, **s.diagnostics})

    # ---- into the gravity-aligned world W ----
    R_c0_B = s.R_c0_C @ R_B_C.T
    p_C_B = -R_B_C.T @ T_B_C[:3, 3]
    p_c0_B = a.scale * s.p_c0_C + np.einsum("kij,j->ki", s.R_c0_C, p_C_B)
    R_W_c0 = static.rotation_between(a.g_c0, np.array([0.0, 0.0, -1.0]))
    R_W_c0 = static.rot_z(-static.yaw_of(R_W_c0 @ R_c0_B[0])) @ R_W_c0
    R_W_B = np.einsum("ij,kjl->kil", R_W_c0, R_c0_B)
    p_W_B = (p_c0_B - p_c0_B[0]) @ R_W_c0.T
    v_W_B = a.v_c0_B @ R_W_c0.T
    points_W = (a.scale * s.points_c0 - p_c0_B[0]) @ R_W_c0.T
    bias_gyro, bias_acc, acc_est = a.bias_gyro_rad_s, np.zeros(3), False
    diag = {"reference_frame": l, "parallax_px": par[l], **s.diagnostics, **a.diagnostics,
            "acc_norm_std_m_s2": float(np.std(np.linalg.norm(np.vstack([sg[1] for sg in pre.segments]), axis=1)))}
    if diag["acc_norm_std_m_s2"] < config.min_imu_excitation_m_s2:
        log.warning("initialization window barely excites the accelerometer (std |a| %.3f m/s^2): "
                    "scale may be poor", diag["acc_norm_std_m_s2"])

    if config.vi_refine:
        # rolling shutter: unknown line delay (<= rs_max_line_delay_s) -> extra visual noise
        ld = 0.0 if calibration.line_delay_s == 0.0 else config.rs_max_line_delay_s
        if calibration.line_delay_s is not None and calibration.line_delay_s > ld:
            ld = float(calibration.line_delay_s)
        rs_sig = None
        if ld > 0:
            w_frames = np.stack([np.mean(sg[2], axis=0) for sg in pre.segments] + [pre.segments[-1][2][-1]])
            w_frames = w_frames - a.bias_gyro_rad_s
            if rs_compensated:  # rotation compensated: only the translation part is left
                w_frames = np.zeros_like(w_frames)
            d_med = float(np.nanmedian(np.linalg.norm(points_W - p_W_B[0], axis=1)))
            rs_sig = vi_refine.rs_sigma_px(w_frames, v_W_B, d_med, ld, cam.height, focal)
            diag["rs_sigma_px_max"] = float(rs_sig.max())
        r = vi_refine.refine(R_W_B, p_W_B, v_W_B, a.bias_gyro_rad_s, points_W, tracks.xy,
                             tracks.seen(), a.pims, T_B_C, focal, config, rs_sig)
        # tilt change of the first frame = gravity change
        z_old, z_new = R_W_B[0].T[:, 2], r["R_W_B"][0].T[:, 2]
        dtilt = float(np.arccos(np.clip(z_old @ z_new, -1, 1)))
        diag.update({"vi_error_before": r["error_before"], "vi_error_after": r["error_after"],
                     "vi_tilt_change_rad": dtilt, "acc_bias_std_m_s2": r["acc_std"].tolist()})
        # how far gravity may move: the gate, plus the alignment's own inconsistency (a linear
        # |g| 10 % off goes with gravity directions ~0.1 rad off, which the refinement must fix)
        allowed = config.vi_max_tilt_change_rad + abs(diag["g_linear_norm"] / g - 1.0)
        diag["vi_allowed_tilt_change_rad"] = allowed
        # the refined gyro bias against its prior N(0, s_p^2 I): far out, the global-shutter
        # model misfits the rolling-shutter images (fast rotation) and the bias absorbs it
        bias_chi2 = float(np.sum((r["bias_gyro"] / config.gyro_bias_prior_sigma_rad_s) ** 2))
        diag["vi_gyro_bias_chi2"] = bias_chi2
        if r["error_after"] < r["error_before"] and dtilt < allowed and bias_chi2 < CHI2_3DOF_99:
            R_W_B, p_W_B, v_W_B, points_W = r["R_W_B"], r["p_W_B"], r["v_W_B"], r["points_W"]
            # W stays gravity-aligned (ImuFactor's g_W); the prior holds yaw and position of
            # frame 0 only softly: restore the gauge exactly (a rotation about z and a shift)
            R_fix = static.rot_z(-static.yaw_of(R_W_B[0]))
            R_W_B = np.einsum("ij,kjl->kil", R_fix, R_W_B)
            p0 = p_W_B[0].copy()
            p_W_B = (p_W_B - p0) @ R_fix.T
            v_W_B = v_W_B @ R_fix.T
            points_W = (points_W - p0) @ R_fix.T
            bias_gyro = r["bias_gyro"]
            if np.max(r["acc_std"]) < config.acc_bias_max_std_m_s2:
                bias_acc, acc_est = r["bias_acc"], True
            diag["scale_refined"] = float(a.scale * np.linalg.norm(p_W_B[-1] - p_W_B[0]) /
                                          max(np.linalg.norm(p_c0_B[-1] - p_c0_B[0]), 1e-12))
        else:
            log.warning("visual-inertial refinement rejected (cost %.3g -> %.3g, tilt change %.2f deg, "
                        "gyro bias %s rad/s, chi2 %.1f against its prior)", r["error_before"], r["error_after"],
                        np.rad2deg(dtilt), np.round(r["bias_gyro"], 3), bias_chi2)

    lm = _landmarks(tracks.ids, points_W, tracks.seen(), R_W_B, p_W_B, T_B_C)
    log.info("visual-inertial initialization: ref frame %d, parallax %.1f px, %d landmarks, scale %.4f, "
             "gyro bias %s rad/s", l, par[l], len(lm), a.scale, np.round(bias_gyro, 5))
    return InitResult("visual-inertial", np.array([f.t_ns for f in frames], dtype=np.int64), R_W_B, p_W_B,
                      v_W_B, bias_gyro, bias_acc, acc_est, g, float(a.scale), lm,
                      calibration.time_offset_s, diag)


def _raw_parallax_px(a: FrameObservations, b: FrameObservations, focal_px: float) -> tuple[float, int]:
    """Mean ``f |xy_a - xy_b|`` over shared finite tracks, and their number."""
    common, ia, ib = np.intersect1d(a.feature_ids, b.feature_ids, return_indices=True)
    d = np.linalg.norm(a.xy_norm[ia] - b.xy_norm[ib], axis=1)
    d = d[np.isfinite(d)]
    return (float(focal_px * d.mean()) if d.size else 0.0), int(d.size)


class Initializer:
    """Feeds frames one by one into a VINS-Mono-style keyframe window and initializes from it.

    ``add_frame`` keeps the window (module docstring); ``try_initialize(imu)`` runs
    :func:`initialize` on it. Usage::

        init = Initializer(calibration, imu_noise)
        for frame in frames:
            init.add_frame(frame)
            res = init.try_initialize(imu)
            if res.ok:
                break
    """

    def __init__(self, calibration: CameraCalibration, imu_noise: ImuNoise | None = None,
                 config: InitConfig = InitConfig(), gravity_m_s2: float | None = None):
        if calibration is None:
            raise EstimationError("initialization needs the camera calibration")
        self.calibration = calibration
        self.imu_noise = imu_noise
        self.config = config
        self.gravity_m_s2 = gravity_m_s2
        self.frames: list[FrameObservations] = []
        self.attempts = 0

    def add_frame(self, frame: FrameObservations) -> None:
        if self.frames and frame.t_ns <= self.frames[-1].t_ns:
            raise EstimationError(f"frame {frame.t_ns} ns is not after {self.frames[-1].t_ns} ns")
        self.frames.append(frame)
        if len(self.frames) >= 3:
            par_norm, n = _raw_parallax_px(self.frames[-3], self.frames[-2], 1.0)    # angle, any camera
            n_old = max(len(self.frames[-3]), 1)
            keyframe = (par_norm >= self.config.keyframe_parallax_norm()
                        or n < self.config.min_tracked_fraction * n_old)
            if not keyframe:
                del self.frames[-2]
        if len(self.frames) > self.config.window_size:
            del self.frames[0]

    def try_initialize(self, imu: ImuSamples) -> InitResult | NotYet:
        self.attempts += 1
        static_only = self.config.require_full_window and len(self.frames) < self.config.window_size
        res = initialize(self.frames, imu, self.calibration, self.imu_noise, self.config,
                         self.gravity_m_s2, static_only=static_only)
        if not res.ok:
            log.debug("initialization attempt %d with %d frames: not yet (%s)",
                      self.attempts, len(self.frames), res.reason)
        return res
