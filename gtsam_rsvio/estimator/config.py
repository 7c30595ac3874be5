"""The estimator's settings (:class:`EstimatorConfig`): every field with its unit, checked once
when the configuration is made."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.keyframes import KeyframeConfig
from gtsam_rsvio.estimator.landmarks import TriangulationConfig
from gtsam_rsvio.estimator.methods import METHODS
from gtsam_rsvio.estimator.window import SolverConfig


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the window; every field with its unit."""

    method: str = "ctrl-vio"
    # who solves and marginalizes the window: "dense" (our LM and Schur complement,
    # estimator/window.py) or "gtsam" (gtsam's BatchFixedLagSmoother, estimator/smoother_window.py)
    backend: str = "dense"
    window_size: int = 11                      # frames in the window (N)
    # spline knot spacing, s; None ("auto" in a config file or on the command line): the
    # coarsest spacing that holds the recording's motion, measured from its IMU when the
    # estimator is made (estimator/knot_spacing.py; 0.03 s on the fast profiles, 0.05 s on
    # medium, slow and real EuRoC V1_01)
    knot_dt_s: float | None = None
    # "uniform": every knot at knot_dt_s; "adaptive": the first knots at knot_dt_s (or the
    # measured one), each later knot spaced by the motion the IMU shows as the window extends
    # (estimator/knot_spacing.py AdaptiveKnots, the non-uniform spline of trajectory/knots.py)
    knot_policy: str = "uniform"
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
    # the offset search's result as a prior on the mean row's time instead (rows, the line delay
    # the calibrated offset was set for s/row, sigma s): set by the runner when the search had
    # to estimate the line delay itself (the calibration gives none), since then the data fix
    # the mean row's time and not the first row's (factors/priors.py mean_row_time_prior_factor)
    mean_row_time_prior: tuple | None = None
    time_offset_bounds_s: tuple = (-0.02, 0.02)
    # the online offset as a random walk of this density, s/sqrt(s) (0: a constant, the
    # default): each marginalization lets the window's prior forget that much of the offset
    # (FactorWindow.marginalize's process noise; the dense backend), for clocks that drift
    # apart during a run. 3e-4 was the default (bae474f) while it masked the strategy-1
    # marginalization fault (7eb612b) on slow-1's line delay; with that fixed a constant is as
    # good or better (measured at ff86552, 60 s feature table, 3e-4 -> 0: APE fast-1 0.91 ->
    # 0.87, medium-1 1.05 -> 0.98, slow-1 2.27 -> 2.21, fast-2 0.46 -> 0.50, medium-2 0.70 ->
    # 0.65, slow-2 1.12 -> 1.14 cm; line delay error unchanged within 0.03 us, slow-1 +0.73
    # both; fast-1 images 20 s, held-out seeds 31/32, offsets 0/-5 ms: 1.02/1.73/3.13/1.66 ->
    # 0.94/1.50/2.70/1.50 cm)
    time_offset_random_walk_s_per_sqrt_s: float = 0.0
    # prior on the first window frame's bias around the initializer's estimate (None: none)
    init_bias_sigma_acc_m_s2: float | None = 0.3
    init_bias_sigma_gyro_rad_s: float | None = 0.05
    gauge_sigma_pos_m: float = 1e-4
    gauge_sigma_yaw_rad: float = 1e-4
    min_landmarks: int = 8                     # fewer tracked features: a visual outage
    # at rest (the IMU and the images, initialization/static.py's test over init.static_window_s)
    # the window states v_W_B = 0 at the frame with this sigma, m/s (None: never;
    # factors/zero_velocity.py says why: real EuRoC diverged at rest with 0.03-0.04 s knots)
    zero_velocity_sigma_m_s: float | None = 0.01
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
    # the window fails when the newest frame's observations of the graph's landmarks misfit
    # (median reprojection error after the solve, px) by more than visual_misfit_px on
    # visual_misfit_frames frames in a row (None: never; health.py gives the measurements)
    visual_misfit_px: float | None = 3.0
    visual_misfit_frames: int = 10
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
        if self.backend not in ("dense", "gtsam"):
            raise ConfigError(f"backend must be 'dense' or 'gtsam', not {self.backend!r}")
        if self.knot_policy not in ("uniform", "adaptive"):
            raise ConfigError(f"knot_policy must be uniform or adaptive, got {self.knot_policy!r}")
        if self.knot_dt_s is not None and not (math.isfinite(self.knot_dt_s) and self.knot_dt_s > 0):
            raise ConfigError(f"knot_dt_s must be > 0 (or None: chosen from the IMU), got {self.knot_dt_s}")
        if self.window_size < 4:
            raise ConfigError(f"window_size must be at least 4, got {self.window_size}")
        lo, hi = self.line_delay_bounds_s
        if not (0.0 <= lo <= hi):
            raise ConfigError(f"line_delay_bounds_s must satisfy 0 <= lo <= hi, got {self.line_delay_bounds_s}")
        lo, hi = self.time_offset_bounds_s
        if not (lo <= 0.0 <= hi):
            raise ConfigError(f"time_offset_bounds_s must satisfy lo <= 0 <= hi, got {self.time_offset_bounds_s}")
        if self.visual_misfit_px is not None and not (math.isfinite(self.visual_misfit_px) and self.visual_misfit_px > 0):
            raise ConfigError(f"visual_misfit_px must be > 0 (or null: no check), got {self.visual_misfit_px}")
        if self.visual_misfit_frames < 1:
            raise ConfigError(f"visual_misfit_frames must be >= 1, got {self.visual_misfit_frames}")
        if self.max_visual_outage_s < 0 or self.max_propagation_s < 0:
            raise ConfigError("max_visual_outage_s and max_propagation_s must be >= 0")
        if self.max_imu_bridge_s is not None and not self.max_imu_bridge_s > 0:
            raise ConfigError(f"max_imu_bridge_s must be > 0, got {self.max_imu_bridge_s}")
        if self.imu_noise_policy not in ("measured", "given", "bounded"):
            raise ConfigError(f"imu_noise_policy must be measured, given or bounded, not {self.imu_noise_policy!r}")
        if not (math.isfinite(self.time_offset_random_walk_s_per_sqrt_s) and self.time_offset_random_walk_s_per_sqrt_s >= 0):
            raise ConfigError(f"time_offset_random_walk_s_per_sqrt_s must be >= 0, got {self.time_offset_random_walk_s_per_sqrt_s}")
        zv = self.zero_velocity_sigma_m_s
        if zv is not None and not (math.isfinite(zv) and zv > 0):
            raise ConfigError(f"zero_velocity_sigma_m_s must be > 0 (or null: no prior at rest), got {zv}")
        lo, hi = self.time_offset_search_s
        if not (0.0 < lo <= hi):
            raise ConfigError(f"time_offset_search_s must satisfy 0 < first <= last, got {self.time_offset_search_s}")

    @property
    def uses_time_offset(self) -> bool:
        """The window estimates the online offset (rs-constvel keeps the calibrated one)."""
        return self.estimate_time_offset and self.method != "rs-constvel"
