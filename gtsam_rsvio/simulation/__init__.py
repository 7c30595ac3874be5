"""Simulator of rolling-shutter visual-inertial sequences with known truth and injectable effects.

- :mod:`~gtsam_rsvio.simulation.profiles`: the six truth trajectories ``fast-1 .. slow-2``
  (each a SplitSpline) and their measured statistics.
- :mod:`~gtsam_rsvio.simulation.imu`: IMU synthesis (noise discretisation, bias walk, effects).
- :mod:`~gtsam_rsvio.simulation.features`: landmarks, rolling-shutter projection, tracker model.
- :mod:`~gtsam_rsvio.simulation.scene` / :mod:`~gtsam_rsvio.simulation.render`: the textured
  room and its row-by-row rendering.
- :mod:`~gtsam_rsvio.simulation.simulate`: :func:`simulate` (in memory: a ``Sequence`` plus truth).
- :mod:`~gtsam_rsvio.simulation.writer`: :func:`write_sequence` (EuRoC/ASL layout; the file
  formats are documented there).
- :mod:`~gtsam_rsvio.simulation.config`: the configuration and the effect catalogue.

Example::

    from gtsam_rsvio.simulation import SimConfig, simulate, write_sequence, parse_effects
    cfg = SimConfig(profile="fast-1", duration_s=10, effects=parse_effects(["time_offset=0.003"]))
    result = simulate(cfg)              # result.sequence, result.spline, result.truth
    write_sequence(result, "out/fast-1")
"""

from gtsam_rsvio.simulation.config import (  # noqa: F401
    EFFECT_RANGES,
    CameraConfig,
    EffectsConfig,
    FeatureConfig,
    ImageConfig,
    ImuConfig,
    SimConfig,
    config_from_dict,
    draw_effect,
    load_config,
    parse_effects,
)
from gtsam_rsvio.simulation.profiles import PROFILES, profile_statistics, truth_spline  # noqa: F401
from gtsam_rsvio.simulation.simulate import SimResult, simulate  # noqa: F401
from gtsam_rsvio.simulation.writer import load_truth_spline, write_sequence  # noqa: F401
