"""Keyframe decision in the manner of VINS-Mono (``FeatureManager::addFeatureCheckParallax``).

The newest frame j decides what happens to the second-newest frame j-1:

- keyframe if fewer than ``min_tracked`` of frame j's features were already tracked, or if the
  mean parallax between frames j-2 and j-1 over features seen in both (and still tracked in j)
  is at least ``min_parallax_px`` (parallax in normalized coordinates times the focal length);
- otherwise frame j-1 is not a keyframe: its visual factors leave the window (sec. III-E).

Like VINS-Mono, the parallax is the plain distance of the normalized observations (no rotation
compensation); with features on the normalized plane it is measured in pixels via ``focal_px``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.datasets.sequence import FrameObservations


@dataclass(frozen=True)
class KeyframeConfig:
    min_parallax_px: float = 10.0
    min_tracked: int = 20
    focal_px: float = 460.0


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
    frames: list[FrameObservations], config: KeyframeConfig = KeyframeConfig()
) -> bool:
    """Decide for ``frames[-2]`` given the window's frames in time order (newest last)."""
    if len(frames) < 3:
        return True
    newest, second, third = frames[-1], frames[-2], frames[-3]
    tracked = len(_common(newest, second)[0])
    if tracked < config.min_tracked:
        return True
    parallax, count = mean_parallax_px(third, second, config.focal_px)
    if count == 0:
        return True
    return parallax >= config.min_parallax_px
