"""Discrete-time visual-inertial and static initialization of the Ctrl-VIO window.

Entry points: :func:`initialize` (one window of frames), :class:`Initializer` (a VINS-Mono-style
keyframe window fed frame by frame) and :func:`initial_spline` (the SplitSpline that starts the
continuous-time window from the initial states). See :mod:`.initializer` for the method.
"""

from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.initialization.initializer import Initializer, initialize
from gtsam_rsvio.estimator.initialization.spline_init import initial_spline
from gtsam_rsvio.estimator.initialization.types import InitResult, LandmarkInit, NotYet

__all__ = ["InitConfig", "Initializer", "initialize", "initial_spline", "InitResult",
           "LandmarkInit", "NotYet"]
