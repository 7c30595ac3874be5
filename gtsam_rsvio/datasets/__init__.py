"""Dataset loaders and the in-memory sequence every loader returns."""

from gtsam_rsvio.datasets.sequence import (  # noqa: F401
    CameraCalibration,
    FrameObservations,
    GroundTruth,
    ImageFrame,
    ImuNoise,
    ImuSamples,
    Sequence,
)
