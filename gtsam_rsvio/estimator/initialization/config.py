"""Settings of the discrete-time initialization (one frozen dataclass, every field with its unit)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from gtsam_rsvio.errors import ConfigError


@dataclass(frozen=True)
class InitConfig:
    # ---- window and visual structure from motion ----
    window_size: int = 11                 # frames in the initialization window (VINS-Mono: 11)
    min_frames: int = 5                   # fewer frames in the window -> "not yet"
    keyframe_parallax_px: float = 15.0    # Initializer: keyframe above this mean parallax, px at the 460 px
                                          # REFERENCE focal length (estimator.keyframes), i.e. 15 / 460 rad on
                                          # any camera (VINS: 10; 15 gives longer windows: tests/test_init_synthetic.py)
    keyframe_parallax_rad: float | None = None  # the same threshold as an angle (normalized plane); overrides _px
    min_tracked_fraction: float = 0.5     # ... or when fewer than this fraction of its tracks continue
    require_full_window: bool = True      # Initializer: try only once window_size frames are held
    min_correspondences: int = 20         # shared tracks between reference and newest frame
    min_parallax_px: float = 20.0         # mean rotation-compensated parallax, px at focal length
    ransac_threshold_px: float = 1.0      # essential matrix / PnP RANSAC threshold, px at focal
    min_essential_inliers: int = 15
    min_pnp_points: int = 10
    min_landmarks: int = 20               # triangulated tracks needed after bundle adjustment
    max_reprojection_px: float = 3.0      # landmarks above this after BA are dropped
    visual_sigma_px: float = 1.0          # measurement sigma of a normalized observation, px
    huber_k: float = 1.345                # Huber threshold in sigmas (BA and VI refinement)
    ba_max_iterations: int = 50
    # ---- visual-inertial alignment ----
    gyro_bias_iterations: int = 2         # re-preintegrate and re-solve (first-order model)
    gravity_tolerance_rel: float = 0.3    # | |g_lin| / g - 1 | above this -> alignment failed
    gravity_refine_iterations: int = 4
    max_scale_rel_std: float = 0.3        # relative std of the aligned scale above this -> not yet
    min_imu_excitation_m_s2: float = 0.1  # std of |acc| over the window below: not excited enough
    # ---- visual-inertial refinement (gtsam ImuFactor + projection factors) ----
    vi_refine: bool = True
    vi_max_tilt_change_rad: float = 0.035 # refinement rejected if it moves gravity more than this (2 deg)
    rs_max_line_delay_s: float = 35e-6    # unknown line delay bound: its image motion is noise in
                                          # the VI refinement (not used when line_delay_s == 0: GS)
    use_calibrated_line_delay: bool = False  # rotate each observation to its frame's first-row
                                          # time with the gyro and calibration.line_delay_s (off:
                                          # the paper's setting, line delay unknown at start)
    gyro_bias_prior_sigma_rad_s: float = 0.05
    acc_bias_prior_sigma_m_s2: float = 0.2
    acc_bias_max_std_m_s2: float = 0.05   # acc bias reported (else zero) if its marginal std is below
    # ---- static initialization ----
    allow_static: bool = True
    static_window_s: float = 0.8
    static_gyro_std_max_rad_s: float = 0.01    # floor of the threshold (raised to 5 x sensor noise)
    static_acc_std_max_m_s2: float = 0.05      # floor of the threshold (raised to 5 x sensor noise)
    static_max_parallax_px: float = 2.0        # median track motion, px at focal (frames given)
    static_require_quiet_imu: bool = False     # False: still images over static_window_s suffice
                                               # (rotor vibration makes the IMU noisy at rest: EuRoC)
    static_max_acc_vibration_m_s2: float = 3.0 # even then, per-axis acc std must stay below this
    static_landmark_depth_m: float = 5.0       # inverse depth 1/this for tracks at rest
    # ---- physical ----
    gravity_m_s2: float = 9.81

    def keyframe_parallax_norm(self) -> float:
        """The Initializer's keyframe threshold on the mean normalized-plane parallax (radians)."""
        from gtsam_rsvio.estimator.keyframes import REFERENCE_FOCAL_PX

        if self.keyframe_parallax_rad is not None:
            return self.keyframe_parallax_rad
        return self.keyframe_parallax_px / REFERENCE_FOCAL_PX

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if isinstance(v, (int, float)) and not v > 0:
                raise ConfigError(f"InitConfig.{f.name} must be positive, got {v!r}")
        if not isinstance(self.gyro_bias_prior_sigma_rad_s, (int, float)) or isinstance(self.gyro_bias_prior_sigma_rad_s, bool):
            raise ConfigError("InitConfig.gyro_bias_prior_sigma_rad_s must be a positive number (the sensor's bias "
                              f"range), got {self.gyro_bias_prior_sigma_rad_s!r}")
        if self.min_correspondences < 8 or self.min_essential_inliers < 8 or self.min_pnp_points < 6:
            raise ConfigError("InitConfig needs min_correspondences >= 8, min_essential_inliers >= 8 and "
                              f"min_pnp_points >= 6 (got {self.min_correspondences}, "
                              f"{self.min_essential_inliers}, {self.min_pnp_points})")
        if self.min_frames < 3 or self.window_size < self.min_frames:
            raise ConfigError(
                f"InitConfig needs 3 <= min_frames <= window_size, got {self.min_frames}, {self.window_size}"
            )
