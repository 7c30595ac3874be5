"""Front end (paper III-B): Shi-Tomasi corners, pyramidal KLT, forward-backward cross-check."""

from gtsam_rsvio.frontend.config import FrontendConfig  # noqa: F401
from gtsam_rsvio.frontend.tracker import (  # noqa: F401
    FeatureTracker,
    TrackedFeatures,
    TrackerStats,
    track_images,
    track_length_stats,
    with_tracks,
)
from gtsam_rsvio.frontend.prediction import gyro_rotation  # noqa: F401
