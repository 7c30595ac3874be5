"""Feature tracker of Ctrl-VIO section III-B.

Per frame: CLAHE, pyramidal Lucas-Kanade tracking of the previous frame's features, then a
forward-backward cross-check (track back to the previous frame; keep a feature only if it
returns within ``fb_threshold_px`` of where it started) instead of a homography or
fundamental-matrix RANSAC, which a rolling-shutter image breaks (its rows are taken at
different poses). Survivors outside the border or the mask are dropped. The survivors are
thinned to ``min_distance_px`` (longest tracks first) and Shi-Tomasi corners fill up to
``max_features``, at least ``min_distance_px`` from every kept feature. Ids are stable and
never reused; each feature's track length (frames seen, this one included) is kept.

Each observation carries the raw distorted pixel ``uv_raw`` (its row ``v`` fixes its time,
``t_frame + v * line_delay_s``) and ``xy_norm``, its undistortion through the camera model.

Downscaled tracking (``downscale`` < 1, for high-resolution cameras): each image is resized by
``s`` (``cv2.INTER_AREA``) before CLAHE, and detection, KLT and the checks run on it; the tracker
keeps its points in that image's pixels and returns them in full-resolution raw pixels, so the
camera model, the row time and the estimator never see the scale. Pixel centres map as
``u_full = (u_small + 0.5) / s_u - 0.5`` (``s_u = round(W s) / W``, the same for rows), the
convention of an area-averaging resize (pixel ``i`` of the small image covers full-resolution
``[i / s_u, (i + 1) / s_u)`` in edge coordinates). Distance settings are full-resolution pixels
scaled by ``s`` internally; window sizes are patches of the small image.

Re-acquisition after an outage (``reacquire_max_s``, on by default; the paper's front end loses
every track): a frame on which fewer than ``REACQUIRE_BELOW`` of ``max_features`` tracks carried
on from the previous frame is an outage frame (black, textureless, covered, blurred); the last
frame on which at least that many did is the reference. On an outage frame whose previous frame
was one too, the reference's features not tracked now are tracked from the reference image into
this one (KLT started at the gyro-predicted positions when every frame since gave its rotation,
the same cross-check), and those found keep their ids: the estimator sees its landmarks again
and the IMU's drift over the outage is measured instead of kept. A sequence without outages is
tracked exactly as without it.

Two optional additions, off by default (the paper's front end has neither): a gyro-predicted
KLT start (``process(..., R_Cprev_Ccur)``, see :mod:`gtsam_rsvio.frontend.prediction`) for fast
rotations, and re-tracking from an anchor frame (``anchor_refresh_frames``) against the random-
walk drift of frame-to-frame KLT. ``benchmarks/frontend_sim.py`` measures what each buys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from multiprocessing import context as mp_context
from typing import Iterable, Iterator

import cv2
import numpy as np

from gtsam_rsvio.camera.models import CameraModel
from gtsam_rsvio.errors import InputError
from gtsam_rsvio.frontend.config import FrontendConfig
from gtsam_rsvio.sensors import FrameObservations, ImageFrame

#: fraction of ``max_features`` carried on from the previous frame below which a frame is an
#: outage frame (module docstring); 150 features: 50
REACQUIRE_BELOW = 1.0 / 3.0


@dataclass
class TrackerStats:
    """Counters over the frames processed so far (for logs and tests)."""

    frames: int = 0
    tracked: int = 0          # features carried over from the previous frame
    lost_klt: int = 0         # KLT status 0 (forward or backward)
    rejected_fb: int = 0      # forward-backward error above the threshold
    rejected_border: int = 0  # left the image border or the mask
    thinned: int = 0          # dropped for being closer than min_distance_px to a longer track
    detected: int = 0         # new Shi-Tomasi corners
    anchor_refined: int = 0   # positions corrected from the anchor frame (anchor_refresh_frames > 0)
    reacquired: int = 0       # tracks found again after an outage (reacquire_max_s > 0)
    undistort_failed: int = 0


@dataclass
class FeatureTracker:
    """Stateful tracker: call :meth:`process` with consecutive frames of one camera."""

    camera: CameraModel
    config: FrontendConfig = field(default_factory=FrontendConfig)

    def __post_init__(self):
        c = self.config
        W, H = self.camera.width, self.camera.height
        self._s = float(c.downscale)                           # full-resolution px -> tracked-image px
        self._w, self._h = (W, H) if c.downscale == 1 else (max(8, int(round(W * c.downscale))),
                                                            max(8, int(round(H * c.downscale))))
        self._s_uv = np.array([self._w / W, self._h / H])      # per-axis scale of the resize
        self._clahe = cv2.createCLAHE(clipLimit=c.clahe_clip_limit, tileGridSize=(c.clahe_tiles, c.clahe_tiles)) \
            if c.clahe else None
        self._mask = None
        if c.mask_path:
            m = cv2.imread(c.mask_path, cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise InputError("front-end mask image missing or unreadable", c.mask_path)
            if m.shape != (self.camera.height, self.camera.width):
                raise InputError(f"mask is {m.shape[1]}x{m.shape[0]}, camera is {self.camera.width}x{self.camera.height}",
                                 c.mask_path)
            if (self._w, self._h) != (W, H):
                m = cv2.resize(m, (self._w, self._h), interpolation=cv2.INTER_NEAREST)
            self._mask = np.where(m > 0, 255, 0).astype(np.uint8)
        # where new corners may start, in tracked-image pixels
        self._detect_border_px = max(c.border_px, c.detection_margin_px) * self._s
        self._base_mask = self._make_base_mask()
        w = c.anchor_window_px or c.klt_window_px
        self._anchor_win = (w, w)
        self._lk = dict(winSize=(c.klt_window_px, c.klt_window_px), maxLevel=c.klt_pyramid_levels,
                        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, c.klt_max_iterations, c.klt_epsilon_px))
        self.reset()

    def reset(self):
        self._prev_img = None
        self._prev_t_ns = None
        self.pts = np.zeros((0, 2), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.track_lengths = np.zeros(0, np.int64)
        self._anchor_uv = np.zeros((0, 2), np.float32)   # per feature: its pixel in its anchor frame
        self._anchor_frame = np.zeros(0, np.int64)       # per feature: index of its anchor frame
        self._anchor_imgs: dict[int, np.ndarray] = {}
        self._frame_index = -1
        self._flow_px = np.zeros(2)                      # median image motion of the last KLT step
        self._next_id = 0
        self._reference = None                           # (image, pts, ids, track lengths, t_ns): see reacquire
        self._R_ref_prev = None                          # rotation of the previous frame's camera in the reference's
        self._prev_was_outage = False
        self.stats = TrackerStats()

    def _to_full(self, pts: np.ndarray) -> np.ndarray:
        """Tracked-image pixels -> full-resolution raw pixels (float64; identity at downscale 1)."""
        p = np.asarray(pts, dtype=np.float64)
        return p.copy() if self.config.downscale == 1 else (p + 0.5) / self._s_uv - 0.5

    def _to_tracked(self, uv: np.ndarray) -> np.ndarray:
        """Full-resolution raw pixels -> tracked-image pixels (inverse of :meth:`_to_full`)."""
        p = np.asarray(uv, dtype=np.float64)
        return p.copy() if self.config.downscale == 1 else (p + 0.5) * self._s_uv - 0.5

    def _make_base_mask(self) -> np.ndarray:
        h, w = self._h, self._w
        m = np.zeros((h, w), np.uint8) if self._mask is None else self._mask.copy()
        if self._mask is None:
            m[:] = 255
        b = int(np.ceil(self._detect_border_px))
        if b:
            m[:b] = 0
            m[-b:] = 0
            m[:, :b] = 0
            m[:, -b:] = 0
        return m

    def _inside(self, pts: np.ndarray) -> np.ndarray:
        b = self.config.border_px * self._s
        h, w = self._h, self._w
        ok = (np.isfinite(pts).all(axis=1) & (pts[:, 0] >= b) & (pts[:, 0] <= w - 1 - b)
              & (pts[:, 1] >= b) & (pts[:, 1] <= h - 1 - b))
        if self._mask is not None and ok.any():
            iu = np.clip(np.rint(pts[ok, 0]).astype(int), 0, w - 1)
            iv = np.clip(np.rint(pts[ok, 1]).astype(int), 0, h - 1)
            sub = self._mask[iv, iu] > 0
            ok[np.flatnonzero(ok)[~sub]] = False
        return ok

    def predict(self, R_Cprev_Ccur: np.ndarray, pts: np.ndarray | None = None) -> np.ndarray:
        """Where the current features (or ``pts``, tracked-image pixels of the previous frame)
        should appear after a pure camera rotation ``R_Cprev_Ccur`` (the current camera frame's
        orientation in the previous one, e.g. from the gyro): the bearings rotate as
        ``f_cur = R_Cprev_Ccur^T f_prev`` (points at infinity). NaN where the prediction leaves
        the front of the camera."""
        pts = self.pts if pts is None else pts
        if not len(pts):
            return pts.copy()
        xy = self.camera.undistort(self._to_full(pts))
        f = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(R_Cprev_Ccur, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            xy_cur = f[:, :2] / np.where(f[:, 2] > 0.1, f[:, 2], np.nan)[:, None]
        return self._to_tracked(self.camera.distort(xy_cur))

    def process(self, image: np.ndarray, t_ns: int, R_Cprev_Ccur: np.ndarray | None = None) -> FrameObservations:
        """Track into ``image`` (8-bit grey, the camera's size) taken at ``t_ns`` (first row).

        ``R_Cprev_Ccur``: optional rotation of this frame's camera in the previous frame's
        camera (3x3, e.g. integrated gyro through ``T_B_C``); when given, KLT starts from the
        rotation-predicted positions (:meth:`predict`) instead of the previous ones, which keeps
        fast rotations inside the pyramid's capture range. The cross-check is unchanged.
        """
        c, st = self.config, self.stats
        if image is None or image.ndim != 2 or image.dtype != np.uint8:
            raise InputError(f"front end needs an 8-bit grey image, got {getattr(image, 'dtype', None)} "
                             f"{getattr(image, 'shape', None)}")
        if image.shape != (self.camera.height, self.camera.width):
            raise InputError(f"image is {image.shape[1]}x{image.shape[0]}, camera is "
                             f"{self.camera.width}x{self.camera.height}")
        if self._prev_t_ns is not None and t_ns <= self._prev_t_ns:
            raise InputError(f"frame time {t_ns} ns does not increase (previous {self._prev_t_ns} ns)")
        if (self._w, self._h) != (self.camera.width, self.camera.height):
            image = cv2.resize(image, (self._w, self._h), interpolation=cv2.INTER_AREA)
        img = self._clahe.apply(image) if self._clahe is not None else image
        self._frame_index += 1

        if self._prev_img is not None and len(self.pts):
            p1, ok_klt, ok_fb = self._klt_checked(self._prev_img, img, self.pts, R_Cprev_Ccur)
            ok = ok_fb & self._inside(p1)
            st.lost_klt += int((~ok_klt).sum())
            st.rejected_fb += int((ok_klt & ~ok_fb).sum())
            st.rejected_border += int((ok_fb & ~ok).sum())
            self._flow_px = np.median(p1[ok] - self.pts[ok], axis=0) if ok.any() else np.zeros(2)
            self.pts, self.ids = p1[ok].astype(np.float32), self.ids[ok]
            self.track_lengths = self.track_lengths[ok] + 1
            self._anchor_uv, self._anchor_frame = self._anchor_uv[ok], self._anchor_frame[ok]
            st.tracked += int(ok.sum())
            if c.anchor_refresh_frames > 0:
                self._refine_from_anchors(img)
        else:
            self.pts = np.zeros((0, 2), np.float32)
            self.ids = np.zeros(0, np.int64)
            self.track_lengths = np.zeros(0, np.int64)
            self._anchor_uv = np.zeros((0, 2), np.float32)
            self._anchor_frame = np.zeros(0, np.int64)
        R_ref_cur = None if self._R_ref_prev is None or R_Cprev_Ccur is None else self._R_ref_prev @ R_Cprev_Ccur
        outage = len(self.pts) < REACQUIRE_BELOW * c.max_features
        if outage and self._prev_was_outage and c.reacquire_max_s > 0 and self._reference is not None:
            self._reacquire(img, t_ns, R_ref_cur)
            outage = len(self.pts) < REACQUIRE_BELOW * c.max_features
        self._prev_was_outage = outage
        if not outage:
            self._reference = (img, self.pts.copy(), self.ids.copy(), self.track_lengths.copy(), int(t_ns))
            R_ref_cur = np.eye(3)
        self._R_ref_prev = R_ref_cur

        mask = self._thin_and_mask()
        n_new = c.max_features - len(self.pts)
        if n_new > 0:
            corners = cv2.goodFeaturesToTrack(img, maxCorners=n_new, qualityLevel=c.quality_level,
                                              minDistance=c.min_distance_px * self._s, mask=mask, blockSize=c.corner_block_size_px)
            if corners is not None:
                new = corners.reshape(-1, 2).astype(np.float32)
                new = new[self._inside(new)]
                self.pts = np.vstack([self.pts, new])
                self.ids = np.concatenate([self.ids, np.arange(self._next_id, self._next_id + len(new))])
                self.track_lengths = np.concatenate([self.track_lengths, np.ones(len(new), np.int64)])
                self._anchor_uv = np.vstack([self._anchor_uv, new])
                self._anchor_frame = np.concatenate([self._anchor_frame, np.full(len(new), self._frame_index)])
                self._next_id += len(new)
                st.detected += len(new)

        self._prev_img, self._prev_t_ns = img, t_ns
        if c.anchor_refresh_frames > 0:
            self._anchor_imgs[self._frame_index] = img
            live = set(self._anchor_frame.tolist())
            for k in [k for k in self._anchor_imgs if k not in live]:
                del self._anchor_imgs[k]
        st.frames += 1
        uv = self._to_full(self.pts)
        xy = self.camera.undistort(uv) if len(uv) else uv.copy()
        st.undistort_failed += int((~np.isfinite(xy).all(axis=1)).sum())
        return FrameObservations(t_ns=int(t_ns), feature_ids=self.ids.copy(), uv_raw=uv, xy_norm=xy)

    def _klt_checked(self, img0: np.ndarray, img1: np.ndarray, pts0: np.ndarray, R_C0_C1: np.ndarray | None):
        """KLT of ``pts0`` (N,2) from ``img0`` into ``img1`` (started at the rotation-predicted
        positions when ``R_C0_C1`` is given, :meth:`predict`), then back: ``(p1 (N,2), ok_klt,
        ok_fb)``, ``ok_klt`` both directions found, ``ok_fb`` that and the forward-backward
        error within ``fb_threshold_px``. The border and the mask are the caller's."""
        p0 = pts0.reshape(-1, 1, 2)
        if R_C0_C1 is not None:
            guess = self.predict(R_C0_C1, pts0)
            guess = np.where(np.isfinite(guess), guess, pts0).astype(np.float32).reshape(-1, 1, 2)
            p1, s1, _ = cv2.calcOpticalFlowPyrLK(img0, img1, p0, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self._lk)
        else:
            p1, s1, _ = cv2.calcOpticalFlowPyrLK(img0, img1, p0, None, **self._lk)
        p0b, s0, _ = cv2.calcOpticalFlowPyrLK(img1, img0, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self._lk)
        p1 = p1.reshape(-1, 2)
        ok_klt = (s1.ravel() == 1) & (s0.ravel() == 1)
        fb = np.linalg.norm(p0b.reshape(-1, 2) - pts0, axis=1)
        return p1, ok_klt, ok_klt & (fb <= self.config.fb_threshold_px * self._s)

    def _reacquire(self, img: np.ndarray, t_ns: int, R_ref_cur: np.ndarray | None) -> None:
        """The reference frame's features not tracked now, tracked from the reference image into
        ``img`` (module docstring): KLT from their reference positions (or the gyro-predicted ones
        with ``R_ref_cur``, this camera in the reference's), the forward-backward check, the
        border; the survivors join with their ids and track lengths."""
        c, st = self.config, self.stats
        ref_img, ref_pts, ref_ids, ref_len, ref_t_ns = self._reference
        if t_ns - ref_t_ns > c.reacquire_max_s * 1e9:
            self._reference = None
            return
        want = ~np.isin(ref_ids, self.ids)
        if not want.any():
            return
        p1, _, ok_fb = self._klt_checked(ref_img, img, ref_pts[want], R_ref_cur)
        ok = ok_fb & self._inside(p1)
        if not ok.any():
            return
        n = int(ok.sum())
        self.pts = np.vstack([self.pts, p1[ok].astype(np.float32)])
        self.ids = np.concatenate([self.ids, ref_ids[want][ok]])
        self.track_lengths = np.concatenate([self.track_lengths, ref_len[want][ok] + 1])
        self._anchor_uv = np.vstack([self._anchor_uv, p1[ok].astype(np.float32)])
        self._anchor_frame = np.concatenate([self._anchor_frame, np.full(n, self._frame_index)])
        st.reacquired += n

    def _refine_from_anchors(self, img: np.ndarray):
        """Drift control: re-track each feature from its anchor frame (where it was detected or
        last re-anchored) into this frame, starting at the frame-to-frame result, at full
        resolution. A refinement that moves the point by more than ``anchor_max_shift_px`` (or
        fails) is not applied. Features whose anchor is ``anchor_refresh_frames`` old are
        re-anchored to this frame. Frame-to-frame KLT drifts like a random walk (about 2 px
        over 50-100 frames on the simulator's images); measuring from the anchor bounds it."""
        c, st = self.config, self.stats
        lk = dict(self._lk, maxLevel=1, winSize=self._anchor_win)
        pad = 2 * self._anchor_win[0] + 4
        h, w = img.shape
        for k in np.unique(self._anchor_frame):
            idx = np.flatnonzero(self._anchor_frame == k)
            ref = self._anchor_imgs.get(int(k))
            if ref is None or not len(idx):
                continue
            a, g = self._anchor_uv[idx], self.pts[idx]
            # work on the bounding box of the group only (cost ~ its area, not the image's)
            both = np.vstack([a, g])
            x0, y0 = (max(0, int(np.floor(v)) - pad) for v in both.min(axis=0))
            x1, y1 = (min(m, int(np.ceil(v)) + pad + 1) for v, m in zip(both.max(axis=0), (w, h)))
            off = np.array([x0, y0], np.float32)
            p, s_, _ = cv2.calcOpticalFlowPyrLK(np.ascontiguousarray(ref[y0:y1, x0:x1]),
                                                 np.ascontiguousarray(img[y0:y1, x0:x1]),
                                                 (a - off).reshape(-1, 1, 2), (g - off).reshape(-1, 1, 2).copy(),
                                                 flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
            p = p.reshape(-1, 2) + off
            good = (s_.ravel() == 1) & (np.linalg.norm(p - self.pts[idx], axis=1)
                                        <= c.anchor_max_shift_px * self._s)
            self.pts[idx[good]] = p[good]
            st.anchor_refined += int(good.sum())
        old = (self._frame_index - self._anchor_frame) >= c.anchor_refresh_frames
        self._anchor_uv[old] = self.pts[old]
        self._anchor_frame[old] = self._frame_index

    def _motion_margin(self, mask: np.ndarray) -> None:
        """Blank, on each side, the band the image content will cross in the next
        ``detection_horizon_frames`` frames if it keeps the last frame's median motion: a corner
        born there would leave the image within that many frames."""
        n = self.config.detection_horizon_frames
        if n <= 0:
            return
        b = self._detect_border_px
        du, dv = n * self._flow_px
        h, w = mask.shape
        if du > 0:
            mask[:, max(0, w - int(np.ceil(b + du))):] = 0
        elif du < 0:
            mask[:, :int(np.ceil(b - du))] = 0
        if dv > 0:
            mask[max(0, h - int(np.ceil(b + dv))):] = 0
        elif dv < 0:
            mask[:int(np.ceil(b - dv))] = 0

    def _thin_and_mask(self) -> np.ndarray:
        """Keep the longest tracks at least ``min_distance_px`` apart; return the detection
        mask: the base mask (border or ``detection_margin_px``, user mask) with a disc of that
        radius blanked around each kept feature. Tracked features are already inside the
        border and the user mask (:meth:`_inside`); the detection margin does not thin them."""
        mask = self._base_mask.copy()
        self._motion_margin(mask)
        if not len(self.pts):
            return mask
        order = np.argsort(-self.track_lengths, kind="stable")
        r = int(round(self.config.min_distance_px * self._s))
        taken = np.zeros_like(mask)
        keep = np.zeros(len(self.pts), bool)
        for i in order:
            u, v = int(round(self.pts[i, 0])), int(round(self.pts[i, 1]))
            if r > 0 and taken[v, u]:
                continue
            keep[i] = True
            if r > 0:
                cv2.circle(taken, (u, v), r, 255, -1)
        mask[taken > 0] = 0
        self.stats.thinned += int((~keep).sum())
        self.pts, self.ids, self.track_lengths = self.pts[keep], self.ids[keep], self.track_lengths[keep]
        self._anchor_uv, self._anchor_frame = self._anchor_uv[keep], self._anchor_frame[keep]
        return mask


def track_images(frames: Iterable[ImageFrame], camera: CameraModel, config: FrontendConfig | None = None,
                 rotations: Iterable[np.ndarray | None] | None = None) -> Iterator[FrameObservations]:
    """Run a fresh tracker over lazily read frames, one :class:`FrameObservations` each.
    ``rotations``: optional ``R_Cprev_Ccur`` per frame (None for the first) for the KLT start."""
    tracker = FeatureTracker(camera, config or FrontendConfig())
    rot = iter(rotations) if rotations is not None else None
    for f in frames:
        yield tracker.process(f.read(), f.t_ns, next(rot) if rot is not None else None)


class TrackedFeatures:
    """Re-iterable feature source for ``Sequence.features``: every iteration re-runs the front
    end over the images (nothing is cached, images are read one at a time).

    With ``imu`` and ``T_B_C`` the KLT of each frame starts from the gyro-predicted rotation
    between the previous and this frame's mid-row times (``line_delay_s``, ``time_offset_s``:
    ``t_imu = t_cam + offset``). :meth:`use_time_offset` replaces the offset from a given frame
    on (the run's offset search found another one): a prediction 20 ms off the IMU clock turned
    fast-1's tracks into others, and the same images with their stamps moved by 20 ms gave 0.83 and
    1.93 cm APE (seed 31) with the offset itself found to 3 us."""

    def __init__(self, frames: list[ImageFrame], camera: CameraModel, config: FrontendConfig | None = None,
                 imu=None, T_B_C: np.ndarray | None = None, line_delay_s: float | None = None,
                 time_offset_s: float = 0.0):
        self.frames, self.camera, self.config = frames, camera, config or FrontendConfig()
        self.imu, self.T_B_C = imu, T_B_C
        self.mid_row_ns = int(round(0.5 * (camera.height - 1) * (line_delay_s or 0.0) * 1e9))
        self.mid_ns = self.mid_row_ns + int(round(time_offset_s * 1e9))
        self._switch: tuple[int, int] | None = None    # (first frame index, mid_ns from it on)
        self._shared = None   # the switch in shared memory, [index (-1: none), mid_ns], for a worker process

    def use_time_offset(self, time_offset_s: float, from_index: int) -> None:
        """Predict with ``time_offset_s`` from frame ``from_index`` on (a frame the worker has not
        tracked yet: the caller picks it past the feed's depth, so every run switches at the same
        frame whatever the threads' timing). A front end already running in a child process
        (:meth:`share_with_process`) reads it from shared memory."""
        self._switch = (int(from_index), self.mid_row_ns + int(round(time_offset_s * 1e9)))
        if self._shared is not None:
            with self._shared.get_lock():
                self._shared[1] = self._switch[1]
                self._shared[0] = self._switch[0]

    def share_with_process(self, ctx) -> None:
        """Keep the switch in shared memory from now on (called by a process worker's feed before
        it starts the child, which gets this object pickled with the array)."""
        sw = self._switch
        self._shared = ctx.Array("q", [-1, 0] if sw is None else [sw[0], sw[1]])

    def __getstate__(self) -> dict:
        # an array outlives a plain pickle.dumps only while a process is being spawned
        d = dict(self.__dict__)
        if d.get("_shared") is not None and mp_context.get_spawning_popen() is None:
            d["_shared"] = None
        return d

    def _current_switch(self) -> tuple[int, int] | None:
        if self._shared is None:
            return self._switch
        with self._shared.get_lock():
            i, mid = self._shared[0], self._shared[1]
        return None if i < 0 else (int(i), int(mid))

    def _rotations(self):
        from gtsam_rsvio.frontend.prediction import gyro_rotation

        yield None
        for i, (a, b) in enumerate(zip(self.frames[:-1], self.frames[1:]), start=1):
            sw = self._current_switch()
            mid = sw[1] if sw is not None and i >= sw[0] else self.mid_ns
            yield gyro_rotation(self.imu, a.t_ns + mid, b.t_ns + mid, self.T_B_C[:3, :3])

    def __iter__(self) -> Iterator[FrameObservations]:
        rot = self._rotations() if self.imu is not None and self.T_B_C is not None else None
        return track_images(self.frames, self.camera, self.config, rot)

    def __len__(self) -> int:
        return len(self.frames)


def with_tracks(seq, config: FrontendConfig | None = None, gyro_prediction: bool = False):
    """``seq`` with ``features`` set to a lazy :class:`TrackedFeatures` over its images (the
    sequence object is modified and returned). Needs ``seq.images`` and ``seq.calibration``."""
    if seq.images is None or seq.calibration is None:
        raise InputError("the front end needs images and a camera calibration", seq.source or None)
    c = seq.calibration
    seq.features = TrackedFeatures(seq.images, c.camera, config, imu=seq.imu if gyro_prediction else None,
                                   T_B_C=c.T_B_C, line_delay_s=c.line_delay_s, time_offset_s=c.time_offset_s)
    return seq


def track_length_stats(observations: Iterable[FrameObservations]) -> dict:
    """Per-frame counts and per-track lengths (frames in which each id appears)."""
    counts, lengths = [], {}
    for ob in observations:
        counts.append(len(ob))
        for i in ob.feature_ids.tolist():
            lengths[i] = lengths.get(i, 0) + 1
    L = np.array(list(lengths.values()), dtype=np.int64)
    cnt = np.array(counts, dtype=np.int64)
    return {"frames": len(counts), "tracks": int(L.size),
            "mean_per_frame": float(cnt.mean()) if cnt.size else 0.0,
            "median_track_length": float(np.median(L)) if L.size else 0.0,
            "mean_track_length": float(L.mean()) if L.size else 0.0,
            "counts": cnt, "lengths": L}
