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
   preintegration factor (eq. 12) plus the bias walk; strategy 2 (``ctrl-vio-margimu``): they
   are marginalized as they are.

Methods on the same front end and back end: ``ctrl-vio``, ``ctrl-vio-margimu``, ``gs`` (every
row at the frame time, no line delay), ``rs-constvel`` (RS-VINS-Mono-style constant-velocity
correction with the known line delay).

Landmarks anchored in a marginalized keyframe are marginalized with all their observations;
by default (as VINS-Mono) the track then lives on from its next observation, re-triangulated
there, which uses its later observations a second time but measured clearly better than
forgetting the feature (``EstimatorConfig.reanchor_marginalized_landmarks``).

Times: float seconds since ``t0_ns`` on the IMU clock; a frame's IMU-clock time is its image
timestamp plus the calibrated ``time_offset_s``. The estimator never reads ground truth.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from gtsam_rsvio import factors as fx
from gtsam_rsvio.datasets.sequence import CameraCalibration, FrameObservations, ImuSamples
from gtsam_rsvio.errors import ConfigError, EstimationError, SplineRangeError
from gtsam_rsvio.factors.gauge import spline_gauge_prior_factor
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.initialization.initializer import Initializer
from gtsam_rsvio.estimator.initialization.spline_init import initial_spline
from gtsam_rsvio.estimator.initialization.types import InitResult
from gtsam_rsvio.estimator.keyframes import KeyframeConfig, second_newest_is_keyframe
from gtsam_rsvio.estimator.landmarks import Landmark, Observation, TriangulationConfig, triangulate_on_spline
from gtsam_rsvio.estimator.prediction import ImuPredictor
from gtsam_rsvio.estimator.segments import CarriedState, GapMap, ImuBreaks, align_to_carried, bridge_result
from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig
from gtsam_rsvio.keys import bias_key, inv_depth_key, line_delay_key, pos_key, rot_key, time_offset_key
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.spline import SplitSpline

log = logging.getLogger(__name__)

from gtsam_rsvio.estimator.methods import METHODS  # noqa: E402,F401
CHI2_2DOF_99 = 9.21  # chi-square 99 % quantile, 2 degrees of freedom
BRIDGE_FRAMES = 3          # frames after an IMU gap that start the next window from the map
BRIDGE_TRIES_FRAMES = 20   # frames after the gap during which the map is tried (then the initializer)


class ImuExhausted(EstimationError):
    """A frame whose rows need IMU data beyond the end of the IMU stream (the end of the data)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the window; every field with its unit."""

    method: str = "ctrl-vio"
    window_size: int = 11                      # frames in the window (N)
    knot_dt_s: float = 0.05                    # spline knot spacing (paper: 0.05 real, 0.03 sim)
    gravity_m_s2: float = 9.81
    visual_sigma_px: float = 1.0               # reprojection sigma at the focal length
    robust_kind: str = "cauchy"
    robust_k: float = 1.0                      # robust threshold, sigmas
    line_delay_init_s: float = 0.0             # initial line delay, s per row
    line_delay_bounds_s: tuple = (0.0, 1e-4)   # soft bounds, s per row
    line_delay_prior_sigma_s: float = 1e-4     # weak prior around the initial value
    known_line_delay_s: float | None = None    # for rs-constvel (RS-VINS-Mono needs it known)
    # camera-IMU time offset (t_imu = t_cam + offset). calibrate_time_offset: before the window
    # starts, the gyro is matched against the tracks' rotations over +-150 ms
    # (initialization/time_offset.py, the runner calls it); estimate_time_offset: the window
    # refines it online (key o0, on top of the calibrated one, a prior around 0 and soft
    # bounds; rs-constvel keeps it fixed). Both off: a hardware-synchronized clock, the
    # calibration's offset plus time_offset_init_s is used as it is.
    estimate_time_offset: bool = True
    calibrate_time_offset: bool = True
    time_offset_init_s: float = 0.0            # added to the calibration's offset, s
    time_offset_search_s: tuple = (3.0, 20.0)  # first try after / give up after this much data, s
    # the IMU noise the window uses: "measured" from the data (static stretch, else the
    # high-frequency residual: datasets/imu_quality.py), or "given" (the calibration's)
    imu_noise_policy: str = "measured"
    time_offset_prior_sigma_s: float = 5e-3
    time_offset_bounds_s: tuple = (-0.02, 0.02)
    # prior on the first window frame's bias around the initializer's estimate (None: none)
    init_bias_sigma_acc_m_s2: float | None = 0.3
    init_bias_sigma_gyro_rad_s: float | None = 0.05
    gauge_sigma_pos_m: float = 1e-4
    gauge_sigma_yaw_rad: float = 1e-4
    min_landmarks: int = 8                     # fewer tracked features: a visual outage
    # a visual outage (fewer than min_landmarks features) is bridged on the IMU for this long,
    # then the segment ends and the window re-initializes (segments.py)
    max_visual_outage_s: float = 2.0
    # IMU gaps up to this long are bridged by the spline (None: 2 knot spacings, segments.py);
    # longer ones end the segment and the estimator resumes after the gap
    max_imu_bridge_s: float | None = None
    # a new segment's yaw and position come from the last healthy state, IMU-integrated up to
    # this long (longer, or across an IMU gap: held)
    max_propagation_s: float = 3.0
    max_gyro_bias_rad_s: float = 0.5
    max_acc_bias_m_s2: float = 3.0
    max_speed_m_s: float = 30.0
    # a landmark anchored in a marginalized keyframe: re-anchor it at its next observation
    # (VINS-Mono; its later observations then also sit in the prior) or forget its feature id
    # (no double counting). Measured, keyframe APE forget -> re-anchor: fast-2 30 s 3.99 ->
    # 1.77 cm, slow-1 40 s 3.85 -> 2.40 cm, at 1.6-2x the compute (more landmarks stay).
    reanchor_marginalized_landmarks: bool = True
    # keys of a marginal prior keep their first estimate as every factor's linearization point
    # (FactorWindow.first_estimates). Off by default, measured: keyframe APE on 20 s, without ->
    # with: medium-1 0.83 -> 1.78 cm (line delay 29.61 -> 30.04 us, truth 29.47), fast-1
    # 0.77 -> 1.50 cm; with the line delay and offset excluded, medium-1 1.92 cm. The prior's
    # own Jacobian is always its first estimate (a LinearContainerFactor).
    first_estimate_jacobians: bool = False
    keyframe: KeyframeConfig = field(default_factory=KeyframeConfig)
    # per-frame solve; the first ``warmup_frames`` after (re-)initialization use ``warmup_solver``
    # (measured on medium-1, 15 s: 4 iterations everywhere 1.41 cm APE, 10 everywhere 0.73 cm
    # at 2.2x the time; see benchmarks/estimator.py)
    solver: SolverConfig = field(default_factory=lambda: SolverConfig(max_iterations=4, relative_error_tol=1e-4))
    warmup_solver: SolverConfig = field(default_factory=lambda: SolverConfig(max_iterations=10, relative_error_tol=1e-6))
    warmup_frames: int = 20
    triangulation: TriangulationConfig = field(default_factory=TriangulationConfig)
    init: InitConfig = field(default_factory=InitConfig)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {METHODS}, not {self.method!r}")
        if self.window_size < 4:
            raise ConfigError(f"window_size must be at least 4, got {self.window_size}")
        lo, hi = self.line_delay_bounds_s
        if not (0.0 <= lo <= hi):
            raise ConfigError(f"line_delay_bounds_s must satisfy 0 <= lo <= hi, got {self.line_delay_bounds_s}")
        lo, hi = self.time_offset_bounds_s
        if not (lo <= 0.0 <= hi):
            raise ConfigError(f"time_offset_bounds_s must satisfy lo <= 0 <= hi, got {self.time_offset_bounds_s}")
        if self.max_visual_outage_s < 0 or self.max_propagation_s < 0:
            raise ConfigError("max_visual_outage_s and max_propagation_s must be >= 0")
        if self.max_imu_bridge_s is not None and not self.max_imu_bridge_s > 0:
            raise ConfigError(f"max_imu_bridge_s must be > 0, got {self.max_imu_bridge_s}")
        if self.imu_noise_policy not in ("measured", "given", "bounded"):
            raise ConfigError(f"imu_noise_policy must be measured, given or bounded, not {self.imu_noise_policy!r}")
        lo, hi = self.time_offset_search_s
        if not (0.0 < lo <= hi):
            raise ConfigError(f"time_offset_search_s must satisfy 0 < first <= last, got {self.time_offset_search_s}")

    @property
    def uses_time_offset(self) -> bool:
        """The window estimates the online offset (rs-constvel keeps the calibrated one)."""
        return self.estimate_time_offset and self.method != "rs-constvel"


@dataclass
class WindowFrame:
    fid: int                      # frame id (bias key index)
    t_ns: int                     # image timestamp (first row), camera clock
    t_s: float                    # IMU-clock seconds since t0_ns
    obs: FrameObservations


@dataclass(frozen=True)
class FrameResult:
    t_ns: int
    initialized: bool
    R_W_B: np.ndarray | None = None
    p_W_B: np.ndarray | None = None
    v_W_B: np.ndarray | None = None
    line_delay_s: float | None = None
    optimization_ms: float = 0.0
    marginalization_ms: float = 0.0
    marginalized_keyframes: tuple = ()     # (t_ns, R_W_B, p_W_B) of keyframes that left the window
    event: str | None = None
    segment: int = -1                      # trajectory segment of this frame (segments.py)
    # (t_ns, R_W_B, p_W_B) of frames seen before this (re-)initialization whose poses the new
    # window's spline now holds: written before this frame, so that no frame is lost
    recovered_frames: tuple = ()


class CtrlVio:
    """Feed frames in time order with :meth:`process`; read poses from the results."""

    def __init__(self, config: EstimatorConfig, calibration: CameraCalibration, imu: ImuSamples,
                 imu_noise, t0_ns: int):
        if calibration is None:
            raise EstimationError("the estimator needs a camera calibration")
        if imu_noise is None:
            raise EstimationError("the estimator needs the IMU noise densities")
        self.config = config
        self.calib = calibration
        self.imu = imu
        self.imu_noise = imu_noise
        self.t0_ns = int(t0_ns)
        self.imu_t_s = to_rel_s(imu.t_ns, self.t0_ns)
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
        self.skipped_observations = 0
        self._blacklist: set[int] = set()
        self._outage_start_s: float | None = None
        self._healthy_calibration: tuple | None = None   # (online offset, line delay) of the last healthy frame
        self._line_delay_start_s: float | None = None    # a new segment's first line delay (None: the config's)
        self._frames_since_init = 0
        self.max_bridge_s = config.max_imu_bridge_s if config.max_imu_bridge_s is not None else 2.0 * config.knot_dt_s
        self.breaks = ImuBreaks.find(self.imu_t_s, self.max_bridge_s)
        self.segment = -1                       # index of the current segment (-1: none yet)
        self._carry: CarriedState | None = None  # last healthy state (segments.py)
        self._pending: list[tuple] = []   # (t_ns, t_s, obs) seen since the segment ended
        self._gap_map: GapMap | None = None   # the ended segment's map, kept through an IMU gap
        self._reset()

    # ---- state -----------------------------------------------------------------------------
    def _reset(self) -> None:
        self.initialized = False
        self.window = FactorWindow(first_estimates=self.config.first_estimate_jacobians)
        self.frames: list[WindowFrame] = []
        self._healthy_keyframes: list = []
        self._bound_warned = False
        self.landmarks: dict[int, Landmark] = {}
        self.spline: SplitSpline | None = None
        self.layout: fx.SplineLayout | None = None
        self.initializer = Initializer(self.calib, self.imu_noise, self.config.init, self.config.gravity_m_s2)

    @property
    def uses_line_delay(self) -> bool:
        return self.config.method in ("ctrl-vio", "ctrl-vio-margimu")

    def line_delay_s(self) -> float:
        if self.uses_line_delay and self.window.values.exists(line_delay_key()):
            return self.window.values.atDouble(line_delay_key())
        return self.known_td if self.config.method == "rs-constvel" else 0.0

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
            return self.window.values.atDouble(time_offset_key())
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
            out["line_delay_std_s" if k == line_delay_key() else "time_offset_std_s"] = float(v)
        if len(keys) == 2 and sd.min() > 0:
            out["correlation"] = float(C[0, 1] / (sd[0] * sd[1]))
        return out

    def _max_row_time_s(self, t_s: float) -> float:
        return t_s + max(self.off_range[1], 0.0) + self.height_px * max(self.td_range[1], 0.0)

    def _first_cp_of_frame(self, t_s: float) -> int:
        """First control point any row of a frame at ``t_s`` can need (td over ``td_range``,
        the online offset over ``off_range``)."""
        return int(self.layout.first_cp(t_s + min(self.off_range[0], 0.0) + self.height_px * min(self.td_range[0], 0.0))[0])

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
            # ended segment's map follows the frames by vision alone (segments.GapMap)
            self._restart_initializer()
            if self._gap_map is not None:
                self._gap_map.track(obs)
            return FrameResult(obs.t_ns, False, segment=self.segment)
        if self._pending and self.breaks.overlapping(self._pending[0][1], t_s) is not None:
            self._restart_initializer()
        self._pending.append((int(obs.t_ns), t_s, obs))
        if self._gap_map is not None:
            self._gap_map.track(obs)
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
            res = align_to_carried(res, R_c, p_c)
            how = f"; yaw and position carried ({how})"
        self._start_window(res, list(self.initializer.frames) if res.method != "map-bridge"
                           else [f[2] for f in self._pending[-len(res):]])
        self._gap_map = None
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
        return bridge_result(frames, gm.points_W, self.calib.T_B_C, c.bias_gyro_rad_s, c.bias_acc_m_s2,
                             self.config.gravity_m_s2, [f[1] for f in self._pending[-BRIDGE_FRAMES:]])

    def _map_points_W(self) -> dict:
        """World points of the window's landmarks (at a healthy window's end)."""
        out = {}
        for lm in self.landmarks.values():
            if lm.in_graph:
                p_W = self._landmark_point_W(lm)
                if p_W is not None:
                    out[lm.id] = p_W
        return out

    def _restart_initializer(self) -> None:
        self.initializer = Initializer(self.calib, self.imu_noise, self.config.init, self.config.gravity_m_s2)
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
        # the spline starts one knot before the first frame, so rows at a td slightly below 0
        # have control points too
        spline = initial_spline(res, self.t0_ns, cfg.knot_dt_s, self.imu, lead_knots=1)
        self.layout = spline.layout
        self.spline = spline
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
            vals.insert(line_delay_key(), float(td0))
            self.window.add(fx.line_delay_prior_factor(td0, cfg.line_delay_prior_sigma_s), ("ld",))
            lo, hi = cfg.line_delay_bounds_s
            self.window.add(fx.line_delay_bounds_factor(lo, hi, sigma_s=1e-9), ("ld",))
        if cfg.uses_time_offset:
            vals.insert(time_offset_key(), 0.0)
            self.window.add(gtsam.PriorFactorDouble(time_offset_key(), 0.0, gtsam.noiseModel.Isotropic.Sigma(
                1, cfg.time_offset_prior_sigma_s)), ("off",))
            self.window.add(fx.bounds_factor(time_offset_key(), *cfg.time_offset_bounds_s, sigma=1e-6), ("off",))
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
        for a, b in zip(self.frames[:-1], self.frames[1:]):
            self._add_imu_interval(a, b)
        self._add_imu_head(self.frames[0])
        self._add_imu_tail(self.frames[-1])
        # landmarks: every feature of the window frames; triangulated ones enter the graph
        for wf in self.frames:
            self._add_observations(wf, build=False)
        lm_init = res.landmarks
        for fid_idx, feat, lam in zip(lm_init.anchor_frame, lm_init.feature_ids, lm_init.inv_depth):
            lm = self.landmarks.get(int(feat))
            if lm is None or len(lm.obs) < 2 or not (lam > 0):
                continue
            if lm.anchor != self.frames[int(fid_idx)].fid:
                continue  # the initializer anchored it elsewhere; triangulate below instead
            vals.insert(inv_depth_key(lm.id), float(lam))
            lm.in_graph = True
            self._rebuild_track(lm)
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
            self.offset_s += off
            self._line_delay_start_s = td if self.uses_line_delay else None
        # after an IMU gap the window was healthy: its map can start the next one
        self._gap_map = (GapMap(self._map_points_W(), self.calib.T_B_C, self.config.triangulation)
                         if gap else None)
        self._outage_start_s = None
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
        self.window.remove_tag(("imu_tail",))
        self._add_imu_interval(prev, wf)
        self._add_imu_tail(wf)
        self._add_observations(wf, build=True)
        self._triangulate_new()
        self._frames_since_init += 1
        solver = self.config.warmup_solver if self._frames_since_init <= self.config.warmup_frames else self.config.solver
        e0, e1, it = self.window.optimize(solver)
        self._after_solve()
        opt_ms = (time.perf_counter() - t_start) * 1e3

        t_m = time.perf_counter()
        marginalized = ()
        if len(self.frames) >= 3:
            if second_newest_is_keyframe([f.obs for f in self.frames[-3:]], self.config.keyframe):
                if len(self.frames) > self.config.window_size:
                    marginalized = (self._marginalize_oldest(),)
            else:
                self._drop_second_newest()
        marg_ms = (time.perf_counter() - t_m) * 1e3
        R, p, v = self.pose_at(wf.t_s + self.time_offset_s())
        reason = self._check_health(wf, v)
        if reason is not None:
            # the keyframe marginalized on this frame is also in the healthy snapshot: once
            gone = {m[0] for m in marginalized}
            self._healthy_keyframes = [k for k in self._healthy_keyframes if k[0] not in gone]
            r = self._end_segment(obs, f"failure: {reason}")
            return dataclasses.replace(r, marginalized_keyframes=marginalized + r.marginalized_keyframes)
        self._keep_healthy(wf, R, p, v)
        return FrameResult(obs.t_ns, True, R, p, v, self.line_delay_s(), opt_ms, marg_ms, marginalized,
                           self._calibration_warning(), self.segment)

    def _extend_spline(self, t_frame_s: float, bias: gtsam.imuBias.ConstantBias) -> list[int]:
        t_end = self._max_row_time_s(t_frame_s) + 1e-6
        if t_end < self.spline.t_max:
            return []
        t_ref = min(self.frames[-1].t_s if self.frames else self.spline.t_min, self.spline.t_max - 1e-9)
        pred = ImuPredictor(self.imu_t_s, self.imu.gyro_rad_s, self.imu.acc_m_s2, bias.gyroscope(),
                            bias.accelerometer(), self.g_W, t_ref)
        return self.spline.extend_to(t_end, pred)

    def _imu_between(self, t_a: float, t_b: float):
        a, b = np.searchsorted(self.imu_t_s, [t_a, t_b], side="left")
        return self.imu_t_s[a:b], self.imu.gyro_rad_s[a:b], self.imu.acc_m_s2[a:b]

    def _add_imu_interval(self, a: WindowFrame, b: WindowFrame) -> None:
        t, w, acc = self._imu_between(a.t_s, b.t_s)
        gap = np.diff(np.concatenate([[a.t_s], t, [b.t_s]])).max()
        if gap > self.max_bridge_s:  # breaks are caught before; this guards the invariant
            raise EstimationError(f"IMU gap of {gap * 1e3:.1f} ms between frames {a.t_ns} and {b.t_ns} ns")
        if len(t):  # none: the interval lies in a bridged gap, the spline holds it (segments.py)
            facs = fx.spline_imu_factors(self.layout, t, w, acc, [a.t_s], [bias_key(a.fid)], self.imu_noise,
                                         self.config.gravity_m_s2)
            self.window.add_all(facs, ("imu", a.fid))
        self.window.add(fx.bias_random_walk_factor(bias_key(a.fid), bias_key(b.fid), b.t_s - a.t_s, self.imu_noise),
                        ("bias", a.fid))

    def _add_imu_head(self, first: WindowFrame) -> None:
        """IMU samples from the spline's start to the first frame, on the first frame's bias.

        The first frame's rows can reach before its timestamp (a negative time offset or line
        delay within their ranges), so the window keeps control points whose segments start
        before it; only these samples constrain them. Without them, a -4 ms offset left the
        first control point free and the first keyframe 5 m off (medium-1). They are
        marginalized with the first keyframe (tag ``("imu_head",)``).
        """
        t, w, acc = self._imu_between(self.spline.t_min, first.t_s)
        if len(t) == 0:
            return
        facs = fx.spline_imu_factors(self.layout, t, w, acc, [float(t[0])], [bias_key(first.fid)], self.imu_noise,
                                     self.config.gravity_m_s2)
        self.window.add_all(facs, ("imu_head",))

    def _add_imu_tail(self, newest: WindowFrame) -> None:
        """IMU samples from the newest frame to the spline's end, on the newest bias.

        The newest frame's rows reach past its timestamp (up to ``H * td``), so control points
        beyond it are in the window; without these samples only a few late rows would hold
        them and the IMU prediction of the next frame would start from an unconstrained state.
        They are replaced at every frame (tag ``("imu_tail",)``).
        """
        t, w, acc = self._imu_between(newest.t_s, self.spline.t_max - 1e-9)
        if len(t) == 0:
            return
        facs = fx.spline_imu_factors(self.layout, t, w, acc, [newest.t_s], [bias_key(newest.fid)], self.imu_noise,
                                     self.config.gravity_m_s2)
        self.window.add_all(facs, ("imu_tail",))

    # ---- landmarks --------------------------------------------------------------------------
    def _add_observations(self, wf: WindowFrame, build: bool) -> None:
        o = wf.obs
        # an observation needs a finite normalized coordinate and a raw row inside the image
        # (its exposure time); others are skipped and counted
        ok = (np.isfinite(o.xy_norm).all(axis=1) & np.isfinite(o.uv_raw).all(axis=1)
              & (o.uv_raw[:, 1] >= 0.0) & (o.uv_raw[:, 1] <= self.height_px - 1))
        self.skipped_observations += int((~ok).sum())
        for fid_, xy, uv in zip(o.feature_ids[ok], o.xy_norm[ok], o.uv_raw[ok]):
            fid_ = int(fid_)
            if fid_ in self._blacklist:
                continue
            lm = self.landmarks.get(fid_)
            if lm is None:
                lm = self.landmarks[fid_] = Landmark(fid_)
            lm.obs[wf.fid] = Observation(wf.t_s, xy.copy(), float(uv[1]), uv.copy())
            if build and lm.in_graph:
                self._rebuild_track(lm)

    def _track_data(self, lm: Landmark) -> fx.Track:
        a = lm.obs[lm.anchor]
        tg = [lm.obs[f] for f in lm.targets()]
        return fx.Track(a.t_frame_s, a.xy, a.row_px, np.array([o.t_frame_s for o in tg]),
                        np.array([o.xy for o in tg]), np.array([o.row_px for o in tg]))

    def _rebuild_track(self, lm: Landmark) -> None:
        """The landmark's track in the window's visual batch follows its observations."""
        lam = inv_depth_key(lm.id)
        if len(lm.obs) < 2:
            self.window.batch.remove(lam)
            return
        self.window.batch.set_track(lam, self._track_data(lm))

    def _take_out(self, lm: Landmark) -> None:
        """Remove a landmark's track and inverse depth from the graph (it may re-enter later)."""
        if lm.in_graph:
            self.window.batch.remove(inv_depth_key(lm.id))
            self.window.values.erase(inv_depth_key(lm.id))
            lm.in_graph = False

    def _triangulate_new(self) -> None:
        """Triangulate every landmark not yet in the graph from its row poses (one spline
        evaluation and one compiled triangulation for all of them)."""
        cands = [lm for lm in self.landmarks.values() if not lm.in_graph and len(lm.obs) >= 2]
        if not cands:
            return
        td = self.line_delay_s() if self.config.method != "gs" else 0.0
        off = self.time_offset_s()
        lo, hi = self.spline.t_min, self.spline.t_max
        sel, t, xy, ptr = [], [], [], [0]
        for lm in cands:
            order = [lm.anchor] + lm.targets()
            tl = [lm.obs[f].t_frame_s + off + lm.obs[f].row_px * td for f in order]
            if min(tl) < lo or max(tl) >= hi:
                continue
            sel.append(lm)
            t.extend(tl)
            xy.extend(lm.obs[f].xy for f in order)
            ptr.append(len(t))
        if not sel:
            return
        lam = triangulate_on_spline(self.spline, self.calib.T_B_C, np.array(t), np.array(xy), np.array(ptr),
                                    self.config.triangulation)
        for k, (lm, lam_i) in enumerate(zip(sel, lam)):
            if np.isnan(lam_i) and lm.p_W_hint is not None:
                # too little parallax (at rest): a re-anchored track keeps the depth it had
                lam_i = self._inverse_depth_from(lm.p_W_hint, t[ptr[k]], lm.obs[lm.anchor].xy)
            if np.isnan(lam_i):
                continue
            self.window.values.insert(inv_depth_key(lm.id), float(lam_i))
            lm.in_graph = True
            self._rebuild_track(lm)

    def _landmark_point_W(self, lm: Landmark) -> np.ndarray | None:
        """World point of an in-graph landmark: its anchor ray at its inverse depth."""
        a = lm.obs[lm.anchor]
        lam = self.window.values.atDouble(inv_depth_key(lm.id))
        if not lam > 0:
            return None
        td = self.line_delay_s() if self.config.method != "gs" else 0.0
        R, p, _ = self.pose_at(a.t_frame_s + self.time_offset_s() + a.row_px * td)
        T = np.asarray(self.calib.T_B_C)
        return R @ (T[:3, :3] @ (np.array([a.xy[0], a.xy[1], 1.0]) / lam) + T[:3, 3]) + p

    def _inverse_depth_from(self, p_W: np.ndarray, t_row_s: float, xy: np.ndarray) -> float:
        """Inverse depth along the anchor ray ``xy`` at row time ``t_row_s`` that best places
        ``p_W`` (its camera z, if in the depth range; else NaN)."""
        R, p, _ = self.pose_at(t_row_s)
        T = np.asarray(self.calib.T_B_C)
        p_C = T[:3, :3].T @ (R.T @ (p_W - p) - T[:3, 3])
        tri = self.config.triangulation
        return 1.0 / p_C[2] if tri.min_depth_m < p_C[2] < tri.max_depth_m else float("nan")

    def _after_solve(self) -> None:
        """Read the spline back; chi-square test per observation; bad depths out."""
        self.spline.read_from(self.window.values)
        chi2 = self.window.observation_chi2()
        for lm in list(self.landmarks.values()):
            if not lm.in_graph:
                continue
            lam = self.window.values.atDouble(inv_depth_key(lm.id))
            if not (1.0 / self.config.triangulation.max_depth_m < lam < 1.0 / self.config.triangulation.min_depth_m):
                self._take_out(lm)
                continue
            x2 = chi2.get(inv_depth_key(lm.id))
            if x2 is None:
                continue
            bad = np.nonzero(x2 > CHI2_2DOF_99)[0]
            if len(bad) == 0:
                continue
            targets = lm.targets()
            for b in bad:
                del lm.obs[targets[b]]
            if len(lm.obs) < 2:
                self._take_out(lm)
            else:
                self._rebuild_track(lm)

    # ---- marginalization --------------------------------------------------------------------
    def _drop_second_newest(self) -> None:
        """Frame j-1 is not a keyframe: its observations go, its IMU joins b_{j-2} (sec. III-E)."""
        a, b, c = self.frames[-3], self.frames[-2], self.frames[-1]
        for lm in list(self.landmarks.values()):
            if b.fid not in lm.obs:
                continue
            was_anchor = lm.anchor == b.fid
            del lm.obs[b.fid]
            if not lm.obs:
                del self.landmarks[lm.id]
                continue
            if was_anchor:
                self._take_out(lm)
            elif lm.in_graph:
                self._rebuild_track(lm)
        for tag in (("imu", a.fid), ("imu", b.fid), ("bias", a.fid), ("bias", b.fid)):
            self.window.remove_tag(tag)
        self.window.values.erase(bias_key(b.fid))
        self.frames.remove(b)
        self._add_imu_interval(a, c)

    def _marginalize_oldest(self):
        s, s1 = self.frames[0], self.frames[1]
        R_s, p_s, _ = self.pose_at(s.t_s + self.time_offset_s())
        c1 = self._first_cp_of_frame(s1.t_s)
        if self.config.method != "ctrl-vio-margimu":
            # strategy 1: raw IMU of [t_s, t_s1) -> one preintegration factor + bias walk
            b_s = self.window.values.atConstantBias(bias_key(s.fid))
            # samples beyond both ends, so that a bridged IMU gap at an end is still covered
            t, w, acc = self._imu_between(s.t_s - 2.0 / self.imu_noise.rate_hz - self.max_bridge_s,
                                          s1.t_s + self.max_bridge_s)
            pim = fx.preintegrate(s.t_s, s1.t_s, t, w, acc, self.imu_noise, b_s, self.config.gravity_m_s2)
            self.window.remove_tag(("imu", s.fid))
            self.window.add(fx.spline_preintegration_factor(self.layout, s.t_s, s1.t_s, pim, bias_key(s.fid)),
                            ("preint", s.fid))
        drop = []
        for k in range(self.spline.first_index, c1):
            drop += [rot_key(k), pos_key(k)]
        drop.append(bias_key(s.fid))
        reanchor: list[int] = []
        for lm in list(self.landmarks.values()):
            if s.fid not in lm.obs:
                continue
            if lm.anchor == s.fid and lm.in_graph:
                drop.append(inv_depth_key(lm.id))
                if self.config.reanchor_marginalized_landmarks:
                    # VINS-Mono: the track lives on from its next observation (re-triangulated
                    # there); its later observations are then used twice, once in the prior
                    lm.p_W_hint = self._landmark_point_W(lm)
                    del lm.obs[s.fid]
                    lm.in_graph = False
                    reanchor.append(lm.id)
                else:
                    self._blacklist.add(lm.id)
                    del self.landmarks[lm.id]
            else:
                del lm.obs[s.fid]
                if not lm.obs:
                    del self.landmarks[lm.id]
        self.window.marginalize(drop)
        for lid in reanchor:  # the marginalized track factor's tag is gone with it
            if len(self.landmarks[lid].obs) < 2:
                del self.landmarks[lid]
        self.spline.drop_front(c1)
        self.frames.pop(0)
        return (s.t_ns, R_s, p_s)

    # ---- health ------------------------------------------------------------------------------
    def _check_health(self, wf: WindowFrame, v_W_B: np.ndarray) -> str | None:
        """Why the window is failing, or None. A visual outage (the front end delivers fewer
        than ``min_landmarks`` features) is bridged on the IMU for ``max_visual_outage_s``.
        Few landmarks in the graph alone is no failure: at rest nothing new can be triangulated
        (tried as a check, it ended EuRoC's first segment at rest)."""
        b = self.window.values.atConstantBias(bias_key(wf.fid))
        if len(wf.obs) < self.config.min_landmarks:
            if self._outage_start_s is None:
                self._outage_start_s = wf.t_s
        else:
            self._outage_start_s = None
        if np.linalg.norm(b.gyroscope()) > self.config.max_gyro_bias_rad_s:
            return f"gyro bias {np.linalg.norm(b.gyroscope()):.3f} rad/s"
        if np.linalg.norm(b.accelerometer()) > self.config.max_acc_bias_m_s2:
            return f"accelerometer bias {np.linalg.norm(b.accelerometer()):.3f} m/s^2"
        if np.linalg.norm(v_W_B) > self.config.max_speed_m_s or not np.isfinite(v_W_B).all():
            return f"speed {np.linalg.norm(v_W_B):.1f} m/s"
        if self._outage_start_s is not None and wf.t_s - self._outage_start_s > self.config.max_visual_outage_s:
            return (f"visual outage: fewer than {self.config.min_landmarks} features for "
                    f"{wf.t_s - self._outage_start_s:.2f} s")
        return None

    def _calibration_warning(self) -> str | None:
        """Once per segment: the online line delay or time offset at its soft bound (the
        estimate is then the bound's, not the data's)."""
        if self._bound_warned:
            return None
        checks = []
        if self.uses_line_delay:
            checks.append(("line delay", self.line_delay_s(), self.config.line_delay_bounds_s, 1e6, "us"))
        if self.config.uses_time_offset:
            checks.append(("online time offset", self.time_offset_s(), self.config.time_offset_bounds_s, 1e3, "ms"))
        for name, x, (lo, hi), scale, unit in checks:
            tol = 0.01 * (hi - lo)
            # a line delay of 0 is a global shutter, a physical limit and not a setting's
            at_lo = x <= lo + tol and not (name == "line delay" and lo == 0.0)
            if hi > lo and (at_lo or x >= hi - tol) and self._frames_since_init > self.config.warmup_frames:
                self._bound_warned = True
                msg = (f"warning: {name} {x * scale:.3f} {unit} is at its bound [{lo * scale:g}, {hi * scale:g}] {unit}; "
                       "widen the bounds or check the calibration")
                log.warning("%s", msg)
                return msg
        return None
