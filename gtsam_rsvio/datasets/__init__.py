"""Dataset loaders and the in-memory sequence every loader returns.

One loader per layout, each documenting its layout in its module docstring:
:mod:`~gtsam_rsvio.datasets.euroc` (EuRoC, TUM-RSVI export, simulator), :mod:`~.eqvio`
(gtsam's eqvio_processed_30s.csv), :mod:`~.zju` (ZJU/SenseTime), :mod:`~.whu` (WHU-RSVI,
configurable), :mod:`~.rosbag` (TUM-RSVI bags), :mod:`~.dso` (the ``dso/`` folder of TUM-VI /
TUM-RSVI exports). :func:`load_sequence` dispatches, with ``format="auto"`` through
:func:`detect_format`; Kalibr files given by the user (``camchain``, ``imu_yaml``) are read by
:mod:`~.kalibr`.
"""

from gtsam_rsvio.datasets.detect import FORMATS, detect_format, load_sequence  # noqa: F401
from gtsam_rsvio.datasets.sequence import (  # noqa: F401
    CameraCalibration,
    FrameObservations,
    GroundTruth,
    ImageFrame,
    ImuNoise,
    ImuSamples,
    Sequence,
)
