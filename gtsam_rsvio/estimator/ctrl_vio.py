"""The Ctrl-VIO estimator: a keyframe sliding window over the continuous-time trajectory.

Per frame (paper sec. III-D, III-E):

1. extend the spline past the new frame's last row time ``t_j + H * td_max`` with control points
   predicted from the IMU (:mod:`.prediction`), insert the new frame's bias ``b_j`` (starting at
   ``b_{j-1}``), the raw IMU factors of ``[t_{j-1}, t_j)`` on ``b_{j-1}`` (eq. 10) and the bias
   random walk ``b_{j-1} -> b_j`` (eq. 11);
2. add the frame's observations: landmarks in the graph get the new target in their track of
   the window's :class:`~gtsam_rsvio.factors.visual_batch.VisualBatch` (eq. 6, all tracks
   evaluated in one compiled call); others are triangulated from their row poses when possible;
3. solve the window (eq. 13) with Levenberg-Marquardt (:mod:`.window`), then a chi-square test
   per observation and a depth check per landmark;
4. the second-newest frame j-1: not a keyframe -> its visual observations leave, its IMU factors
   move onto ``b_{j-2}`` (its bias key goes, ``b_{j-2} -> b_j`` replaces the two walks), its
   control points stay; a keyframe and more than N frames -> the oldest keyframe s is
   marginalized: its control points older than the first control point of keyframe s+1,
   ``b_s`` and the inverse depths of landmarks anchored in s (sec. III-E). Strategy 1
   (``ctrl-vio``): the raw IMU factors of ``[t_s, t_{s+1})`` are first replaced by one
   preintegration factor (eq. 12) plus the bias walk, except those of the last segments, which
   reach the control points kept (they are marginalized raw, or nothing would hold the first
   kept control point: :meth:`.WindowImu.preintegrate_leaving`); strategy 2
   (``ctrl-vio-margimu``): they are all marginalized as they are.

Methods on the same front end and back end: ``ctrl-vio``, ``ctrl-vio-margimu``, ``gs`` (every
row at the frame time, no line delay), ``rs-constvel`` (RS-VINS-Mono-style constant-velocity
correction with the known line delay).

Landmarks anchored in a marginalized keyframe are marginalized with all their observations;
by default (as VINS-Mono) the track then lives on from its next observation, re-triangulated
there, which uses its later observations a second time but measured clearly better than
forgetting the feature (``EstimatorConfig.reanchor_marginalized_landmarks``).

The parts, each in its own module: the settings (:mod:`.config`), the per-frame records
(:mod:`.frames`), the landmarks and their tracks (:mod:`.landmark_map`), the IMU factors and
their moves (:mod:`.imu_window`), the health checks (:mod:`.health`), the solver and its
marginalization (:mod:`.window`), trajectory segments (:mod:`.segments`). :class:`CtrlVio`
holds the state that joins them: the spline, the window's frames and the segment's life cycle.

Times: float seconds since ``t0_ns`` on the IMU clock; a frame's IMU-clock time is its image
timestamp plus the calibrated ``time_offset_s``. The estimator never reads ground truth.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import gtsam
import numpy as np

from gtsam_rsvio import factors as fx
from gtsam_rsvio.datasets.sequence import CameraCalibration, FrameObservations, ImuSamples
from gtsam_rsvio.errors import ConfigError, EstimationError, SplineRangeError
from gtsam_rsvio.estimator.config import EstimatorConfig
from gtsam_rsvio.estimator.frames import FrameResult, ImuExhausted, WindowFrame
from gtsam_rsvio.estimator.health import HealthMonitor
from gtsam_rsvio.estimator.imu_residuals import ImuResidualCheck
from gtsam_rsvio.estimator.imu_window import WindowImu
from gtsam_rsvio.estimator.initialization import static
from gtsam_rsvio.estimator.initialization.initializer import Initializer
from gtsam_rsvio.estimator.initialization.spline_init import initial_spline
from gtsam_rsvio.estimator.initialization.types import InitResult
from gtsam_rsvio.estimator.keyframes import second_newest_is_keyframe
from gtsam_rsvio.estimator.knot_spacing import AdaptiveKnots, choose_knot_spacing
from gtsam_rsvio.estimator.landmark_map import LandmarkMap
from gtsam_rsvio.estimator.prediction import ImuPredictor
from gtsam_rsvio.estimator.gap_map import GapMap
from gtsam_rsvio.estimator.segments import CarriedState, ImuBreaks, align_to_carried, bridge_result, carried_offset_s
from gtsam_rsvio.estimator.smoother_window import make_window
from gtsam_rsvio.factors.gauge import spline_gauge_prior_factor
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.keys import DEFAULT_KEYS, bias_key, line_delay_key, pos_key, rot_key, time_offset_key
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.spline import SplitSpline

__all__ = ["CtrlVio", "EstimatorConfig", "FrameResult", "ImuExhausted", "WindowFrame"]

log = logging.getLogger(__name__)

BRIDGE_FRAMES = 3          # frames after an IMU gap that start the next window from the map
BRIDGE_TRIES_FRAMES = 20   # frames after the gap during which the map is tried (then the initializer)


def offset_process_noise(config: EstimatorConfig, dt_s: float) -> dict[int, float] | None:
    """``{offset key: variance}`` the online offset's random walk adds over ``dt_s`` seconds,
    in the key's unit (ms^2): ``time_offset_random_walk_s_per_sqrt_s``^2 x ``dt_s``; None when
    the offset is a constant or not estimated (:meth:`FactorWindow.marginalize`)."""
    rw = config.time_offset_random_walk_s_per_sqrt_s
    if not (config.uses_time_offset and rw > 0.0):
        return None
    return {time_offset_key(): DEFAULT_KEYS.time_offset_value(rw) ** 2 * dt_s}


class CtrlVio:
    """Feed frames in time order with :meth:`process`; read poses from the results."""

    def __init__(self, config: EstimatorConfig, calibration: CameraCalibration, imu: ImuSamples,
                 imu_noise, t0_ns: int):
        if calibration is None:
            raise EstimationError("the estimator needs a camera calibration")
        if imu_noise is None:
            raise EstimationError("the estimator needs the IMU noise densities")
        # the knot spacing, measured from the IMU unless the config fixes it (None if fixed)
        self.knot_choice = choose_knot_spacing(imu) if config.knot_dt_s is None else None
        if self.knot_choice is not None:
            config = dataclasses.replace(config, knot_dt_s=self.knot_choice.dt_s)
        self.config = config
        self.calib = calibration
        self.imu = imu
        self.imu_noise = imu_noise
        self.t0_ns = int(t0_ns)
        self.imu_t_s = to_rel_s(imu.t_ns, self.t0_ns)
        self.control_points_made = 0          # over the run, every segment's (summary.json)
        self.knots = (AdaptiveKnots(self.imu_t_s, imu.gyro_rad_s, imu.acc_m_s2)
                      if config.knot_policy == "adaptive" else None)
        self.g_W = np.array([0.0, 0.0, -config.gravity_m_s2])
        cam = calibration.camera
        self.height_px = cam.height
        self.focal_px = 0.5 * (cam.fx + cam.fy)
        self.sigma_norm = config.visual_sigma_px / self.focal_px
        self.robust = fx.RobustKernel(config.robust_kind, config.robust_k)
        self.offset_s = float(calibration.time_offset_s) + float(config.time_offset_init_s)
        self.extrinsics = fx.Extrinsics.from_any(calibration.T_B_C)  # validated once, reused per factor
        if config.method == "rs-constvel":
            td = config.known_line_delay_s if config.known_line_delay_s is not None else calibration.line_delay_s
            if td is None:
                raise ConfigError("rs-constvel needs a known line delay (config known_line_delay_s or calibration)")
            self.known_td = float(td)
        else:
            self.known_td = 0.0
        # row times are supported for td in a range a little wider than the soft bounds, so an
        # LM step slightly past a bound never reaches a control point the factor does not have
        lo, hi = config.line_delay_bounds_s
        margin = 0.1 * (hi - lo) + 1e-7
        self.td_range = (lo - margin, hi + margin) if self.uses_line_delay else (self.known_td, self.known_td)
        if config.uses_time_offset:
            lo, hi = config.time_offset_bounds_s
            margin = 0.1 * (hi - lo) + 1e-4
            self.off_range = (lo - margin, hi + margin)
        else:
            self.off_range = (0.0, 0.0)
        self._next_fid = 0
        self.map = LandmarkMap(calibration.T_B_C, cam.height, config.triangulation)
        self.health = HealthMonitor(config)
        self._healthy_calibration: tuple | None = None   # (online offset, line delay) of the last healthy frame
        self._line_delay_start_s: float | None = None    # a new segment's first line delay (None: the config's)
        self._frames_since_init = 0
        self.max_bridge_s = config.max_imu_bridge_s if config.max_imu_bridge_s is not None else 2.0 * config.knot_dt_s
        self.imu_factors = WindowImu(self.imu_t_s, imu.gyro_rad_s, imu.acc_m_s2, imu_noise, config.gravity_m_s2,
                                     self.max_bridge_s)
        self.breaks = ImuBreaks.find(self.imu_t_s, self.max_bridge_s)
        # the leaving keyframes' solved IMU residuals against the noise model (one per run)
        self.imu_residuals = ImuResidualCheck.for_noise(imu_noise, config.knot_dt_s)
        self.segment = -1                       # index of the current segment (-1: none yet)
        self._carry: CarriedState | None = None  # last healthy state (segments.py)
        self._pending: list[tuple] = []   # (t_ns, t_s, obs) seen since the segment ended
        self._gap_map: GapMap | None = None   # the ended segment's map, kept through an IMU gap
        self._gap_poses: dict = {}            # image stamp -> (R_W_B, p_W_B) the gap map gave
        self._reset()

    # ---- state -----------------------------------------------------------------------------
    def _reset(self) -> None:
        self.initialized = False
        self.window = make_window(self.config.backend, self.config.first_estimate_jacobians)
        self.frames: list[WindowFrame] = []
        self._recent: list[FrameObservations] = []   # the last frames, for the rest test
        self._healthy_keyframes: list = []
        self.health.reset()
        self.map.clear()
        self.spline: SplitSpline | None = None
        self.layout: fx.SplineLayout | None = None
        self.initializer = self._new_initializer()

    def _new_initializer(self) -> Initializer:
        """An initializer at the offset the window's frames use (``offset_s``: the calibration's,
        ``time_offset_init_s`` and what earlier segments estimated), so the initial spline and the
        window's rows share one clock."""
        calib = dataclasses.replace(self.calib, time_offset_s=self.offset_s)
        return Initializer(calib, self.imu_noise, self.config.init, self.config.gravity_m_s2)

    @property
    def landmarks(self) -> dict:
        """The window's landmarks by feature id (:class:`~.landmark_map.LandmarkMap`)."""
        return self.map.landmarks

    @property
    def skipped_observations(self) -> int:
        return self.map.skipped_observations

    @property
    def uses_line_delay(self) -> bool:
        return self.config.method in ("ctrl-vio", "ctrl-vio-margimu")

    def line_delay_s(self) -> float:
        if self.uses_line_delay and self.window.values.exists(line_delay_key()):
            return DEFAULT_KEYS.line_delay_s(self.window.values)  # the key holds us/row
        return self.known_td if self.config.method == "rs-constvel" else 0.0

    def _row_line_delay_s(self) -> float:
        """The line delay row times use (0 for the global-shutter method)."""
        return self.line_delay_s() if self.config.method != "gs" else 0.0

    def _frame_time_s(self, t_ns: int) -> float:
        return float(to_rel_s(t_ns, self.t0_ns)) + self.offset_s

    def imu_stamp_ns(self, t_cam_ns: int) -> int:
        """The IMU-clock time of an image stamp, ``t_cam + offset`` (calibrated, searched and
        online parts), int64 ns: the stamp of the body pose the estimator gives for that frame
        (the pose is evaluated at that time, so a trajectory file compares with an IMU-clock
        ground truth; a 20 ms offset stamped on the camera clock cost 1.4-1.8x the APE)."""
        return int(t_cam_ns) + int(round((self.offset_s + self.time_offset_s()) * 1e9))

    def time_offset_s(self) -> float:
        """The online time offset (added to the calibrated one); 0 when not estimated."""
        if self.config.uses_time_offset and self.window.values.exists(time_offset_key()):
            return DEFAULT_KEYS.time_offset_s(self.window.values)  # the key holds ms
        return 0.0

    def calibration_uncertainty(self) -> dict:
        """Marginal standard deviations of the estimated line delay and time offset, and their
        correlation (the window's information at the current estimate: ``FactorWindow.
        marginal_covariance``); NaN for what is not estimated or not determined."""
        keys = [k for k, on in ((line_delay_key(), self.uses_line_delay), (time_offset_key(), self.config.uses_time_offset))
                if on and self.initialized and self.window.values.exists(k)]
        C = self.window.marginal_covariance(keys) if keys else None
        out = {"line_delay_std_s": float("nan"), "time_offset_std_s": float("nan"), "correlation": float("nan")}
        if C is None:
            return out
        sd = np.sqrt(np.maximum(np.diag(C), 0.0))
        for k, v in zip(keys, sd):
            if k == line_delay_key():  # key units (us/row, ms) -> s
                out["line_delay_std_s"] = DEFAULT_KEYS.line_delay_s(v)
            else:
                out["time_offset_std_s"] = DEFAULT_KEYS.time_offset_s(v)
        if len(keys) == 2 and sd.min() > 0:
            out["correlation"] = float(C[0, 1] / (sd[0] * sd[1]))
        return out

    def _max_row_time_s(self, t_s: float) -> float:
        return t_s + max(self.off_range[1], 0.0) + self.height_px * max(self.td_range[1], 0.0)

    @property
    def _reach_back_s(self) -> float:
        """How far before its timestamp a frame's rows can lie (>= 0): a negative online offset
        over ``off_range`` and a negative td over ``td_range``."""
        return -(min(self.off_range[0], 0.0) + self.height_px * min(self.td_range[0], 0.0))

    def _first_cp_of_frame(self, t_s: float) -> int:
        """First control point any row of a frame at ``t_s`` can need (td over ``td_range``,
        the online offset over ``off_range``)."""
        return int(self.layout.first_cp(t_s - self._reach_back_s)[0])

    # ---- public ----------------------------------------------------------------------------
    def process(self, obs: FrameObservations) -> FrameResult:
        if self.frames and obs.t_ns <= self.frames[-1].t_ns:
            raise EstimationError(f"frame {obs.t_ns} ns is not after the previous frame {self.frames[-1].t_ns} ns")
        if not self.initialized:
            return self._try_initialize(obs)
        return self._track(obs)

    def pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ev = self.spline.evaluate(t_s)
        return ev.R_W_B[0].copy(), ev.p_W_B[0].copy(), ev.v_W_B[0].copy()

    def window_keyframes(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(t_ns, R_W_B, p_W_B) of the frames in the window (all keyframes but the newest)."""
        out = []
        for f in self.frames:
            R, p, _ = self.pose_at(f.t_s + self.time_offset_s())
            out.append((f.t_ns, R, p))
        return out

    def start_from(self, res: InitResult, frames: list[FrameObservations]) -> None:
        """Start the window from a given initialization (``frames``: the observations of the
        frames ``res`` holds), as the initializer's would, then solve it once: for an external
        initializer, or a test starting from the truth."""
        self._start_window(res, frames)
        self.window.optimize(self.config.warmup_solver)
        self._after_solve()

    # ---- initialization --------------------------------------------------------------------
    def _try_initialize(self, obs: FrameObservations) -> FrameResult:
        t_s = self._frame_time_s(int(obs.t_ns))
        if t_s + min(self.off_range[0], 0.0) < self.imu_t_s[0]:
            # rows before the IMU's first sample: nothing to integrate from (the initializer
            # would drop the frame, and at rest keep it as its oldest and never initialize)
            return FrameResult(obs.t_ns, False, segment=self.segment)
        brk = self.breaks.overlapping(t_s + min(self.off_range[0], 0.0) - 1.0 / self.imu_noise.rate_hz,
                                      self._max_row_time_s(t_s))
        if brk is not None:
            # rows inside an IMU gap: no state to give them; a gap in the initializer's
            # frames is one it cannot integrate over, so it starts again after the gap; the
            # ended segment's map follows the frames by vision alone (gap_map.GapMap)
            self._restart_initializer()
            self._follow_gap(obs, t_s)
            return FrameResult(obs.t_ns, False, segment=self.segment)
        if self._pending and self.breaks.overlapping(self._pending[0][1], t_s) is not None:
            self._restart_initializer()
        self._pending.append((int(obs.t_ns), t_s, obs))
        self._follow_gap(obs, t_s)
        try:
            self.initializer.add_frame(obs)
            res = self._bridge_after_gap()
            if res is None:
                res = self.initializer.try_initialize(self.imu)
        except EstimationError as err:
            # inconsistent data around these frames (the initializer's own IMU checks): try
            # again from the next frame on rather than ending the run
            log.warning("initialization at %d ns failed (%s): starting it again", obs.t_ns, err)
            self._restart_initializer()
            return FrameResult(obs.t_ns, False, segment=self.segment)
        if not res.ok or len(res) < 2:  # a window needs two frames (a static start may give one)
            return FrameResult(obs.t_ns, False, segment=self.segment)
        t0 = time.perf_counter()
        how = ""
        if self._carry is not None and res.method != "map-bridge":
            t_first = self._frame_time_s(int(res.t_ns[0]))
            R_c, p_c, how = self._carry.moved_to(t_first, self.imu_t_s, self.imu.gyro_rad_s, self.imu.acc_m_s2,
                                                 self.g_W, self.breaks, self.config.max_propagation_s)
            if int(res.t_ns[0]) in self._gap_poses:      # the gap map posed that very frame
                R_c, p_c = self._gap_poses[int(res.t_ns[0])]
                how = "from the gap map's pose of that frame"
            res = align_to_carried(res, R_c, p_c)
            how = f"; yaw and position carried ({how})"
        self._start_window(res, list(self.initializer.frames) if res.method != "map-bridge"
                           else [f[2] for f in self._pending[-len(res):]])
        self._gap_map = None
        self._gap_poses = {}
        e0, e1, it = self.window.optimize(self.config.warmup_solver)
        self._after_solve()
        self._frames_since_init = 0
        self.segment += 1
        opt_ms = (time.perf_counter() - t0) * 1e3
        log.info("initialized (%s) with %d frames, %d landmarks; window error %.3g -> %.3g",
                 res.method, len(self.frames), sum(l.in_graph for l in self.landmarks.values()), e0, e1)
        recovered = self._recovered_frames(int(obs.t_ns))
        self._pending = []
        R, p, v = self.pose_at(self.frames[-1].t_s + self.time_offset_s())
        self._keep_healthy(self.frames[-1], R, p, v)
        return FrameResult(obs.t_ns, True, R, p, v, self.line_delay_s(), opt_ms, 0.0, (),
                           f"initialized ({res.method}), segment {self.segment}{how}", self.segment, recovered)

    def _bridge_after_gap(self) -> InitResult | None:
        """After an IMU gap, the new window from the last segment's map (segments.py): the
        last ``BRIDGE_FRAMES`` frames, tried while they still see the map."""
        gm = self._gap_map
        if gm is None or self._carry is None or len(self._pending) < BRIDGE_FRAMES:
            return None
        if gm.lost or len(self._pending) > BRIDGE_TRIES_FRAMES:
            self._gap_map = None        # the map has left the view: the initializer takes over
            return None
        frames = [f[2] for f in self._pending[-BRIDGE_FRAMES:]]
        c = self._carry
        return bridge_result(frames, gm, self.calib.T_B_C, c.bias_gyro_rad_s, c.bias_acc_m_s2,
                             self.config.gravity_m_s2, time_offset_s=self.offset_s)

    def _follow_gap(self, obs: FrameObservations, t_s: float) -> None:
        """The gap map poses the frame (IMU-clock ``t_s``); its state becomes the carried one and
        its pose is kept, so an initialization that does not bridge starts from the gap map's
        pose of its first frame, or else from the last pose vision gave, not from the segment's
        end (fast-1 3 s gap: the map lost 2 s in, a position held over 3.6 s)."""
        if self._gap_map is None or self._gap_map.track(obs, t_s) is None or self._carry is None:
            return
        f = self._gap_map.frames[-1]
        self._gap_poses[int(obs.t_ns)] = (f.R_W_B.copy(), f.p_W_B.copy())
        self._carry = dataclasses.replace(self._carry, t_s=t_s, R_W_B=f.R_W_B.copy(), p_W_B=f.p_W_B.copy(),
                                          v_W_B=f.v_W_B.copy())

    def _new_gap_map(self) -> GapMap:
        """The window's map as the gap map starts it (gap_map.py): its points, the line delay
        its rows are exposed with, the newest frame's velocity."""
        off, td = self.time_offset_s(), self._row_line_delay_s()
        ev = self.spline.evaluate(self.frames[-1].t_s + off)
        return GapMap(self.map.points_W(self.window, self.spline, td, off), self.calib.T_B_C,
                      self.config.triangulation, line_delay_s=td, sigma_norm=self.sigma_norm,
                      v_W_B=ev.v_W_B[0], omega_B=ev.omega_B[0])

    def _restart_initializer(self) -> None:
        self.initializer = self._new_initializer()
        self._pending = []

    def _recovered_frames(self, t_now_ns: int) -> tuple:
        """Poses of the frames seen while initializing, from the new spline where it holds them."""
        off = self.time_offset_s()
        out = []
        for t_ns, t_s, _ in self._pending:
            if t_ns >= t_now_ns:
                continue
            t = t_s + off
            if self.spline.t_min <= t < self.spline.t_max:
                R, p, _ = self.pose_at(t)
                out.append((t_ns, R, p))
        return tuple(out)

    def _start_window(self, res: InitResult, init_frames: list[FrameObservations]) -> None:
        cfg = self.config
        # the spline starts before the first frame by as many knots as its rows can reach back
        # (a negative offset or td within their ranges; at least one): with one knot, 0.02 s
        # knots did not cover the offset's -24 ms reach and the run stopped (real EuRoC)
        lead = max(1, math.ceil(self._reach_back_s / cfg.knot_dt_s + 1e-9))
        spline = initial_spline(res, self.t0_ns, cfg.knot_dt_s, self.imu, lead_knots=lead)
        if self.knots is not None:
            spline = spline.on_knot_layout()
        self.control_points_made += spline.n
        self.layout = spline.layout
        self.spline = spline
        self._recent = list(init_frames)   # the rest test looks back over the initializer's frames too
        mode = {"ctrl-vio": "rs", "ctrl-vio-margimu": "rs", "gs": "gs", "rs-constvel": "cv"}[cfg.method]
        self.window.batch = VisualBatch(mode, self.layout, self.extrinsics, self.sigma_norm, self.robust,
                                        td_known_s=self.known_td, line_delay_range_s=self.td_range,
                                        off_key=time_offset_key() if cfg.uses_time_offset else None,
                                        time_offset_range_s=self.off_range)
        vals = self.window.values
        frames_by_t = {f.t_ns: f for f in init_frames}
        bias0 = gtsam.imuBias.ConstantBias(res.bias_acc_m_s2, res.bias_gyro_rad_s)
        for t_ns in res.t_ns:
            o = frames_by_t[int(t_ns)]
            wf = WindowFrame(self._next_fid, int(t_ns), self._frame_time_s(int(t_ns)), o)
            self._next_fid += 1
            self.frames.append(wf)
        # the spline must cover the last frame's rows
        self._extend_spline(self.frames[-1].t_s, bias0)
        spline.insert_into(vals)
        for wf in self.frames:
            vals.insert(bias_key(wf.fid), bias0)
        if cfg.init_bias_sigma_acc_m_s2 is not None and cfg.init_bias_sigma_gyro_rad_s is not None:
            # After a static start the accelerometer bias trades against tilt until the device
            # rotates; without a prior it drifted to 2.8-3.5 m/s^2 (truth 0.09) in the first
            # 0.25 s of motion on fast-2 and triggered a re-initialization.
            sig = np.array([cfg.init_bias_sigma_acc_m_s2] * 3 + [cfg.init_bias_sigma_gyro_rad_s] * 3)
            self.window.add(gtsam.PriorFactorConstantBias(bias_key(self.frames[0].fid), bias0,
                                                          gtsam.noiseModel.Diagonal.Sigmas(sig)), ("bias_prior",))
        if self.uses_line_delay:
            td0 = cfg.line_delay_init_s if self._line_delay_start_s is None else self._line_delay_start_s
            vals.insert(line_delay_key(), DEFAULT_KEYS.line_delay_value(td0))
            self.window.add(fx.line_delay_prior_factor(td0, cfg.line_delay_prior_sigma_s), ("ld",))
            lo, hi = cfg.line_delay_bounds_s
            self.window.add(fx.line_delay_bounds_factor(lo, hi, sigma_s=1e-9), ("ld",))
        if cfg.uses_time_offset:
            vals.insert(time_offset_key(), 0.0)
            self.window.add(fx.time_offset_prior_factor(0.0, cfg.time_offset_prior_sigma_s), ("off",))
            if cfg.mean_row_time_prior is not None and self.uses_line_delay:
                self.window.add(fx.mean_row_time_prior_factor(*cfg.mean_row_time_prior), ("off",))
            self.window.add(fx.time_offset_bounds_factor(*cfg.time_offset_bounds_s, sigma_s=1e-6), ("off",))
        # gauge: position and yaw of the pose at the first frame's time (not of a control
        # point: see factors.gauge for why that matters with preintegration marginalization)
        ev0 = spline.evaluate(self.frames[0].t_s)
        self.window.add(spline_gauge_prior_factor(self.layout, self.frames[0].t_s, ev0.R_W_B[0], ev0.p_W_B[0],
                                                  cfg.gauge_sigma_pos_m, cfg.gauge_sigma_yaw_rad), ("gauge",))
        # control points before the first frame's support carry nothing: drop them
        k_first = self._first_cp_of_frame(self.frames[0].t_s)
        if k_first > spline.first_index:
            for k in range(spline.first_index, k_first):
                vals.erase(rot_key(k))
                vals.erase(pos_key(k))
            spline.drop_front(k_first)
        imu = self.imu_factors
        for a, b in zip(self.frames[:-1], self.frames[1:]):
            imu.add_interval(self.window, self.layout, a, b)
        imu.add_head(self.window, self.layout, self.frames[0], self.spline.t_min)
        imu.add_tail(self.window, self.layout, self.frames[-1], self.spline.t_max)
        # landmarks: every feature of the window frames; triangulated ones enter the graph
        for wf in self.frames:
            self.map.add_observations(self.window, wf, build=False)
        lm_init = res.landmarks
        for fid_idx, feat, lam in zip(lm_init.anchor_frame, lm_init.feature_ids, lm_init.inv_depth):
            lm = self.landmarks.get(int(feat))
            if lm is None or len(lm.obs) < 2 or not (lam > 0):
                continue
            if lm.anchor != self.frames[int(fid_idx)].fid:
                continue  # the initializer anchored it elsewhere; triangulate below instead
            self.map.enter(self.window, lm, lam)
        self._triangulate_new()
        self.initialized = True

    # ---- per frame -------------------------------------------------------------------------
    def _track(self, obs: FrameObservations) -> FrameResult:
        try:
            return self._track_frame(obs)
        except ImuExhausted:
            raise
        except (EstimationError, RuntimeError, SplineRangeError) as err:
            # a solve or marginalization that fails (gtsam: indeterminate system; a factor
            # outside its support), an IMU gap the spline cannot bridge: the segment ends
            reason = " ".join(str(err).split())[:200]
            return self._end_segment(obs, reason)

    def _end_segment(self, obs: FrameObservations, reason: str, gap: bool = False) -> FrameResult:
        """Write nothing lost: the window's keyframes as they stood at the last healthy frame
        leave as marginalized keyframes; the window starts over (in the same world frame, from
        the carried state) with this frame as the new initializer's first."""
        log.warning("segment %d ended at %d ns (%s): re-initializing", self.segment, obs.t_ns, reason)
        flushed = tuple(self._healthy_keyframes)
        if self._healthy_calibration is not None:
            # the online time offset and line delay carry over: the next window starts from them
            off, td = self._healthy_calibration
            start_s = self.calib.time_offset_s + self.config.time_offset_init_s   # the first segment's
            self.offset_s = carried_offset_s(start_s, self.offset_s, off, self.config.time_offset_bounds_s)
            self._line_delay_start_s = td if self.uses_line_delay else None
        # after an IMU gap the window was healthy: its map can start the next one
        self._gap_map = self._new_gap_map() if gap else None
        self._frames_since_init = 0
        self._reset()
        self._pending = []
        r = self._try_initialize(obs)
        event = f"segment {self.segment} ended: {reason}; re-initializing"
        if r.event:
            event += f"; {r.event}"
        return dataclasses.replace(r, marginalized_keyframes=flushed + r.marginalized_keyframes, event=event)

    def _keep_healthy(self, newest: WindowFrame, R, p, v) -> None:
        """After a frame that passed the health checks: its state is the one a new segment
        carries, the window's keyframes (all but the newest) the ones a failure writes."""
        b = self.window.values.atConstantBias(bias_key(newest.fid))
        self._carry = CarriedState(newest.t_s + self.time_offset_s(), R, p, v, b.gyroscope(), b.accelerometer())
        self._healthy_keyframes = self.window_keyframes()[:-1]
        self._healthy_calibration = (self.time_offset_s(), self.line_delay_s())

    def _track_frame(self, obs: FrameObservations) -> FrameResult:
        t_start = time.perf_counter()
        prev = self.frames[-1]
        wf = WindowFrame(self._next_fid, int(obs.t_ns), self._frame_time_s(int(obs.t_ns)), obs)
        self._next_fid += 1
        if self._max_row_time_s(wf.t_s) >= self.imu_t_s[-1]:
            raise ImuExhausted(f"frame {obs.t_ns} ns: its rows reach past the last IMU sample")
        brk = self.breaks.overlapping(prev.t_s, self._max_row_time_s(wf.t_s))
        if brk is not None:
            return self._end_segment(obs, self.breaks.describe(brk), gap=True)
        b_prev = self.window.values.atConstantBias(bias_key(prev.fid))
        new_cps = self._extend_spline(wf.t_s, b_prev)
        for k in new_cps:
            j = self.spline.local(k)
            self.window.values.insert(rot_key(k), gtsam.Rot3(self.spline.R_cp[j]))
            self.window.values.insert(pos_key(k), gtsam.Point3(self.spline.p_cp[j]))
        self.window.values.insert(bias_key(wf.fid), b_prev)
        self.frames.append(wf)
        self.imu_factors.new_frame(self.window, self.layout, prev, wf, self.spline.t_max)
        self.map.add_observations(self.window, wf, build=True)
        self._triangulate_new()
        self._hold_if_at_rest(wf)
        self._frames_since_init += 1
        solver = self.config.warmup_solver if self._frames_since_init <= self.config.warmup_frames else self.config.solver
        e0, e1, it = self.window.optimize(solver)
        newest_chi2 = self._after_solve()
        opt_ms = (time.perf_counter() - t_start) * 1e3

        t_m = time.perf_counter()
        marginalized = ()
        if len(self.frames) >= 3:
            if second_newest_is_keyframe([f.obs for f in self.frames[-3:]], self.config.keyframe,
                                         self.config.min_landmarks):
                if len(self.frames) > self.config.window_size:
                    marginalized = (self._marginalize_oldest(),)
            else:
                self._drop_second_newest()
        marg_ms = (time.perf_counter() - t_m) * 1e3
        R, p, v = self.pose_at(wf.t_s + self.time_offset_s())
        reason = self.health.failure(wf.t_s, len(wf.obs), self.window.values.atConstantBias(bias_key(wf.fid)), v,
                                     newest_chi2)
        if reason is not None:
            # the keyframe marginalized on this frame is also in the healthy snapshot: once
            gone = {m[0] for m in marginalized}
            self._healthy_keyframes = [k for k in self._healthy_keyframes if k[0] not in gone]
            r = self._end_segment(obs, f"failure: {reason}")
            return dataclasses.replace(r, marginalized_keyframes=marginalized + r.marginalized_keyframes)
        self._keep_healthy(wf, R, p, v)
        return FrameResult(obs.t_ns, True, R, p, v, self.line_delay_s(), opt_ms, marg_ms, marginalized,
                           self.health.bound_warning(self.line_delay_s() if self.uses_line_delay else None,
                                                     self.time_offset_s() if self.config.uses_time_offset else None,
                                                     self._frames_since_init), self.segment)

    def _hold_if_at_rest(self, wf: WindowFrame) -> None:
        """At rest over the last ``init.static_window_s`` (the IMU and the recent images,
        :func:`.static.at_rest`): a zero-velocity prior in the middle of that interval
        (:mod:`gtsam_rsvio.factors.zero_velocity`), tagged with the frame. It stays when the
        frame leaves as a non-keyframe (it is on the spline, not the frame) and is marginalized
        with its control points."""
        sigma = self.config.zero_velocity_sigma_m_s
        if sigma is None:
            return
        # the image test needs frames over the whole static window; the window may hold fewer
        # (11 frames at 20 Hz are 0.55 s): the recent frames are kept apart for it
        span_ns = int(round(self.config.init.static_window_s * 1e9))
        self._recent = [o for o in self._recent if o.t_ns >= wf.t_ns - span_ns - span_ns // 2] + [wf.obs]
        rest, _ = static.at_rest(self.imu, self._recent, self.imu_stamp_ns(wf.t_ns),
                                 self.imu_noise, self.config.init, self.config.gravity_m_s2, self.focal_px)
        if rest:
            # at the middle of the still interval, not at its newest end: at the onset of a slow
            # start the test still passes for a few frames while the newest already move
            # (slow-1: 3 cm/s at 1.5 s, 1.2 s after the start)
            t_mid_s = max(wf.t_s + self.time_offset_s() - 0.5 * self.config.init.static_window_s, self.spline.t_min)
            self.window.add(fx.spline_zero_velocity_factor(self.layout, t_mid_s, sigma), ("rest", wf.fid))

    def _extend_spline(self, t_frame_s: float, bias: gtsam.imuBias.ConstantBias) -> list[int]:
        t_end = self._max_row_time_s(t_frame_s) + 1e-6
        if t_end < self.spline.t_max:
            return []
        t_ref = min(self.frames[-1].t_s if self.frames else self.spline.t_min, self.spline.t_max - 1e-9)
        pred = ImuPredictor(self.imu_t_s, self.imu.gyro_rad_s, self.imu.acc_m_s2, bias.gyroscope(),
                            bias.accelerometer(), self.g_W, t_ref)
        added = self.spline.extend_to(t_end, pred, None if self.knots is None else self.knots.rule(t_end))
        self.control_points_made += len(added)
        return added

    def _triangulate_new(self) -> None:
        self.map.triangulate_new(self.window, self.spline, self._row_line_delay_s(), self.time_offset_s())

    def _after_solve(self) -> np.ndarray:
        """Read the spline back; outliers and bad depths out (:meth:`.LandmarkMap.reject_outliers`).
        Returns the chi-square of the newest frame's observations before the rejection (the
        health monitor's visual check)."""
        self.spline.read_from(self.window.values)
        chi2 = self.window.observation_chi2()
        newest = self.map.newest_chi2(chi2, self.frames[-1].fid)
        self.map.reject_outliers(self.window, chi2)
        return newest

    # ---- marginalization --------------------------------------------------------------------
    def _drop_second_newest(self) -> None:
        """Frame j-1 is not a keyframe: its observations go, its IMU joins b_{j-2} (sec. III-E)."""
        a, b, c = self.frames[-3], self.frames[-2], self.frames[-1]
        self.map.drop_frame(self.window, b.fid)
        self.imu_factors.join_intervals(self.window, self.layout, a, b, c)
        self.window.values.erase(bias_key(b.fid))
        self.frames.remove(b)

    def _mean_knot_spacing_s(self, t_a_s: float, t_b_s: float) -> float:
        """Mean spacing of the knots of the segments holding frame times [t_a, t_b] (IMU clock
        after the offset), s: the spacing the raw IMU factors of that interval were solved at."""
        off = self.time_offset_s()
        i, j = (int(x) for x in self.spline.segment([t_a_s + off, min(t_b_s + off, self.spline.t_max - 1e-9)])[0])
        return (float(self.spline.knot_time(j + 1)) - float(self.spline.knot_time(i))) / (j + 1 - i)

    def _marginalize_oldest(self):
        """The oldest keyframe s leaves (sec. III-E): its control points older than keyframe
        s+1's first, ``b_s`` and the inverse depths anchored in s are marginalized into the
        window's prior; strategy 1 first replaces its raw IMU by a preintegration factor, but for
        the samples that reach the kept control points (:meth:`.WindowImu.preintegrate_leaving`)."""
        s, s1 = self.frames[0], self.frames[1]
        R_s, p_s, _ = self.pose_at(s.t_s + self.time_offset_s())
        c1 = self._first_cp_of_frame(s1.t_s)
        self.imu_residuals.add(self.window.factors(lambda tag: tag == ("imu", s.fid)), self.window.values,
                               self._mean_knot_spacing_s(s.t_s, s1.t_s))
        if self.config.method != "ctrl-vio-margimu":
            self.imu_factors.preintegrate_leaving(self.window, self.layout, s, s1,
                                                  self.window.values.atConstantBias(bias_key(s.fid)), c1)
        drop = []
        for k in range(self.spline.first_index, c1):
            drop += [rot_key(k), pos_key(k)]
        drop.append(bias_key(s.fid))
        lm_keys, reanchored = self.map.leave_with_keyframe(self.window, self.spline, s.fid,
                                                           self.config.reanchor_marginalized_landmarks,
                                                           self._row_line_delay_s(), self.time_offset_s())
        self.window.marginalize(drop + lm_keys, process_noise=offset_process_noise(self.config, s1.t_s - s.t_s))
        self.map.prune_reanchored(reanchored)
        self.spline.drop_front(c1)
        self.frames.pop(0)
        return (s.t_ns, R_s, p_s)
