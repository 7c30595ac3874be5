"""Front-end settings: one frozen dataclass, every field with its unit (paper III-B defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from gtsam_rsvio.errors import ConfigError


@dataclass(frozen=True)
class FrontendConfig:
    """Shi-Tomasi + pyramidal KLT with forward-backward cross-check (Ctrl-VIO section III-B).

    Defaults are the settings the original implementation uses on TUM-RSVI
    (``ctrlvio_cam_tumrs.yaml``: ``max_cnt 150``, ``min_dist 25``, ``equalize 1``,
    ``flow_back 1``, ``fb_threshold 0.5``); the rest are OpenCV / VINS-Mono's usual values.
    """

    max_features: int = 150              # count: tracked + new corners kept per frame
    min_distance_px: float = 25.0        # minimum distance between features
    quality_level: float = 0.01          # dimensionless: Shi-Tomasi min eigenvalue relative to the best corner
    corner_block_size_px: int = 3        # Shi-Tomasi structure-tensor window
    clahe: bool = True                   # CLAHE equalization before detection and tracking
    clahe_clip_limit: float = 3.0        # dimensionless (OpenCV clipLimit)
    clahe_tiles: int = 8                 # count per image side
    klt_window_px: int = 21              # KLT window side
    klt_pyramid_levels: int = 3          # count of levels above the base (OpenCV maxLevel)
    klt_max_iterations: int = 30         # count per level
    klt_epsilon_px: float = 0.01         # KLT convergence threshold
    fb_threshold_px: float = 0.5         # forward-backward cross-check: max |p - back(forward(p))|
    anchor_refresh_frames: int = 0       # >0: drift control, re-track from the anchor frame, re-anchor
                                         # after this many frames (0 = off: plain frame-to-frame, paper)
    anchor_max_shift_px: float = 1.0     # an anchor correction larger than this is not applied
    anchor_window_px: int = 0            # KLT window of the anchor re-tracking (0: klt_window_px)
    border_px: float = 2.0               # features closer than this to the image edge are dropped
    detection_margin_px: float = 0.0     # new corners only this far inside the image edge (0 = border_px,
                                         # paper); tracked features may still go out to border_px
    detection_horizon_frames: float = 0.0  # frames: widen the margin on each side by this many frames of the
                                         # last frame's median image motion towards it (0 = off, paper)
    reacquire_max_s: float = 2.0         # s: after an outage (frames where fewer than a third of max_features
                                         # tracked on: black, textureless, covered), re-track the last frame
                                         # that tracked them, at most this old, into the frame, keeping their
                                         # ids (0 = off: every track is lost in an outage)
    mask_path: str | None = None         # optional 8-bit mask image, nonzero = usable pixel
    downscale: float = 1.0               # dimensionless, (0, 1]: detect and track on the image resized by this
                                         # factor (0.5: a quarter of the pixels); observations are returned in
                                         # full-resolution raw pixels. Distances above (min_distance_px, border_px,
                                         # detection_margin_px, fb_threshold_px, anchor_max_shift_px) stay in
                                         # full-resolution pixels; window sizes (klt_window_px, anchor_window_px,
                                         # corner_block_size_px) are patches of the tracked image

    def __post_init__(self):
        checks = [("max_features", self.max_features >= 1), ("min_distance_px", self.min_distance_px >= 0),
                  ("quality_level", 0 < self.quality_level < 1), ("corner_block_size_px", self.corner_block_size_px >= 1),
                  ("clahe_clip_limit", self.clahe_clip_limit > 0), ("clahe_tiles", self.clahe_tiles >= 1),
                  ("klt_window_px", self.klt_window_px >= 3 and self.klt_window_px % 2 == 1),
                  ("klt_pyramid_levels", 0 <= self.klt_pyramid_levels <= 8),
                  ("klt_max_iterations", self.klt_max_iterations >= 1), ("klt_epsilon_px", self.klt_epsilon_px > 0),
                  ("fb_threshold_px", self.fb_threshold_px > 0), ("border_px", self.border_px >= 0),
                  ("detection_margin_px", self.detection_margin_px >= 0),
                  ("detection_horizon_frames", self.detection_horizon_frames >= 0),
                  ("anchor_refresh_frames", self.anchor_refresh_frames >= 0),
                  ("anchor_max_shift_px", self.anchor_max_shift_px > 0),
                  ("reacquire_max_s", self.reacquire_max_s >= 0),
                  ("downscale", 0 < self.downscale <= 1),
                  ("anchor_window_px", self.anchor_window_px == 0 or (self.anchor_window_px >= 3 and self.anchor_window_px % 2 == 1))]
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"FrontendConfig.{name} = {getattr(self, name)!r} is out of range")

    @classmethod
    def from_dict(cls, d: dict | None) -> "FrontendConfig":
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown frontend keys {sorted(unknown)} (known: {sorted(known)})")
        try:
            return cls(**d)
        except TypeError as err:
            raise ConfigError(f"frontend: {err}") from None

    def as_dict(self) -> dict:
        return asdict(self)
