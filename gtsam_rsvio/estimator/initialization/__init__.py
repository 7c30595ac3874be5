"""Discrete-time visual-inertial and static initialization of the Ctrl-VIO window (paper III-D).

Entry points: :func:`initialize` (one window of frames), :class:`Initializer` (a VINS-Mono-style
keyframe window fed frame by frame) and :func:`initial_spline` (the SplitSpline that starts the
continuous-time window from the initial states). See :mod:`.initializer` for the method::

    init = Initializer(seq.calibration, seq.imu_noise, InitConfig())
    for frame in seq.iter_features():
        init.add_frame(frame)
        res = init.try_initialize(seq.imu)      # InitResult (res.ok) or NotYet (res.reason)
        if res.ok:
            break
    spline = initial_spline(res, t0_ns, dt_s=0.05, imu=seq.imu)   # T_W_B(t), t in s since t0_ns
    # res.R_W_B / p_W_B / v_W_B per window frame (res.t_ns), res.bias_gyro_rad_s,
    # res.bias_acc_m_s2 (zero unless res.acc_bias_estimated), res.landmarks (p_W, inv_depth
    # in the anchor frame), res.diagnostics

An inconsistent input raises :class:`gtsam_rsvio.errors.EstimationError`.
"""

from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.initialization.initializer import Initializer, initialize
from gtsam_rsvio.estimator.initialization.spline_init import initial_spline
from gtsam_rsvio.estimator.initialization.types import InitResult, LandmarkInit, NotYet

__all__ = ["InitConfig", "Initializer", "initialize", "initial_spline", "InitResult",
           "LandmarkInit", "NotYet"]
