"""Keyframe decision in the manner of VINS-Mono (``FeatureManager::addFeatureCheckParallax``).

The newest frame j decides what happens to the second-newest frame j-1:

- keyframe if fewer than ``min_tracked`` of frame j's features were already tracked, or if the
  mean parallax between frames j-2 and j-1 over features seen in both (and still tracked in j)
  is at least :meth:`KeyframeConfig.min_parallax_norm`;
- otherwise frame j-1 is not a keyframe: its visual factors leave the window (sec. III-E).

One rule before those (not in VINS-Mono): a frame j-1 with fewer than ``outage_features``
observations (the estimator passes ``EstimatorConfig.min_landmarks``, its definition of a visual
outage) is never a keyframe. Such a frame is a visual outage (black, textureless): with
VINS-Mono's first rule every outage frame became a keyframe (frame j tracks none of its none),
and 11 of them (0.55 s at 20 Hz) pushed every keyframe that held the scene out of the window,
so the tracks the front end re-acquires after the outage (``FrontendConfig.reacquire_max_s``)
met no landmark and the IMU's drift over the outage stayed (slow-1 images, seed 31, 1 s outage:
whole-file APE 4.2x the clean run). Dropped instead, the outage frames give their IMU to the
interval between the keyframes around the outage. The bound is the outage's, not
``min_tracked``: real EuRoC's KLT tracks (``eqvio_processed_30s.csv``) have frames with fewer
than 20 features, and with ``min_tracked`` as the bound they never became keyframes and the
run diverged (15 s APE 1.05 m, 2.2 cm without the rule).

Like VINS-Mono, the parallax is the plain distance of the normalized observations (no rotation
compensation), ``|xy_a - xy_b|``: an angle in radians for small angles, the same on every
camera. The threshold is that angle. Its config key ``keyframe_parallax_px`` (VINS-Mono's
``MIN_PARALLAX``, the paper's "10 px") is in pixels at the REFERENCE focal length of 460 px
(VINS-Mono's ``FOCAL_LENGTH``), not at the camera's: 10 px means 10 / 460 = 0.0217 rad on any
camera (about 16 px on TUM-RSVI's 739 px camera, 20 px at 906 px). ``keyframe_parallax_rad``
gives the angle directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.datasets.sequence import FrameObservations


#: focal length [px] at which pixel parallax thresholds are stated (VINS-Mono's FOCAL_LENGTH)
REFERENCE_FOCAL_PX = 460.0


@dataclass(frozen=True)
class KeyframeConfig:
    min_parallax_px: float = 10.0          # px at focal_px (the 460 px reference, not the camera's)
    min_tracked: int = 20                  # count of features of frame j already tracked
    focal_px: float = REFERENCE_FOCAL_PX   # the focal length min_parallax_px is counted at
    min_parallax_rad: float | None = None  # the threshold as an angle (normalized plane); overrides min_parallax_px

    def min_parallax_norm(self) -> float:
        """The threshold on the mean normalized-plane parallax (radians for small angles)."""
        return self.min_parallax_rad if self.min_parallax_rad is not None else self.min_parallax_px / self.focal_px


def _common(a: FrameObservations, b: FrameObservations):
    _, ia, ib = np.intersect1d(a.feature_ids, b.feature_ids, assume_unique=True, return_indices=True)
    return ia, ib


def mean_parallax_px(a: FrameObservations, b: FrameObservations, focal_px: float) -> tuple[float, int]:
    """Mean normalized-plane displacement (times focal) of features seen in both frames."""
    ia, ib = _common(a, b)
    if len(ia) == 0:
        return 0.0, 0
    d = a.xy_norm[ia] - b.xy_norm[ib]
    ok = np.isfinite(d).all(axis=1)
    if not ok.any():
        return 0.0, 0
    return float(np.linalg.norm(d[ok], axis=1).mean() * focal_px), int(ok.sum())


def second_newest_is_keyframe(
    frames: list[FrameObservations], config: KeyframeConfig = KeyframeConfig(), outage_features: int = 0
) -> bool:
    """Decide for ``frames[-2]`` given the window's frames in time order (newest last); a frame
    with fewer than ``outage_features`` observations is an outage frame (module docstring; 0:
    VINS-Mono's rules alone)."""
    if len(frames) < 3:
        return True
    newest, second, third = frames[-1], frames[-2], frames[-3]
    if len(second.feature_ids) < outage_features:
        return False                       # a visual outage frame (module docstring)
    tracked = len(_common(newest, second)[0])
    if tracked < config.min_tracked:
        return True
    parallax_norm, count = mean_parallax_px(third, second, 1.0)
    if count == 0:
        return True
    return parallax_norm >= config.min_parallax_norm()
