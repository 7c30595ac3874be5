"""Phone clips: a rolling-shutter video and a gyroscope, no ground truth.

Two recorders' layouts, both read into a :class:`GyroVideo` (frames read lazily, times as int64
ns on the recorder's clock, gyro in its own frame, rad/s):

``gyro-frames`` (github.com/lhaippp/gyro-video-stabilization, one recording folder)::

    gyro.txt          gx,gy,gz,t        rad/s, t in s (decimal) of the device clock, increasing
    framestamp.txt    t                 s, one line per frame: line n is frame number n (1-based),
                                        the start of the frame's readout (SOF)
    frames/ or reshape/  *-N.jpg|png    frame number N (e.g. RE_frame-100.jpg); any subset

  No calibration is stored: pass ``camera``. The repository's script uses, for its 800x600
  frames, fx 573.8534, fy 575.0448, cx 406.0101, cy 309.0112 px (skew -0.6974 px, not modelled:
  a 0.12 % shear) and a readout of 33.312 ms (15.139 ms commented out).

``mars`` (the MARS logger for Android, github.com/JzHuai0108/vio_common)::

    movie.mp4             H.264, frames in stamp order
    movie_metadata.csv    Timestamp[nanosec], fx[px], fy[px], Frame No., Exposure time[nanosec],
                          Sensor frame duration[nanosec], Frame readout time[nanosec], ... (one
                          header line, one line per frame of the movie)
    gyro_accel.csv        Timestamp[nanosec], gx, gy, gz [rad/s], ax, ay, az [m/s^2], Unix time[nanosec]

  The stamps are Android's ``SENSOR_TIMESTAMP`` (start of the first row's exposure), on the
  IMU's clock when the recorder says so (``edge_epochs.txt``). The principal point is not
  recorded: the image centre is used unless ``cx``, ``cy`` are given.

Bad input (a missing file, a malformed or non-finite value, unsorted or repeated stamps, a
frame number beyond the stamps, a movie with a different frame count) is an
:class:`~gtsam_rsvio.errors.InputError` naming the file and the line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import CameraModel, PinholeCamera
from gtsam_rsvio.datasets._io import read_time_table
from gtsam_rsvio.datasets.sequence import ImageFrame
from gtsam_rsvio.errors import InputError

_FRAME_NAME = re.compile(r"(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)


@dataclass
class GyroVideo:
    """A clip: ``frames`` (objects with ``t_ns`` and ``read()`` -> 8-bit grey), ``gyro_t_ns``
    (N,) int64 and ``gyro_rad_s`` (N,3) in the gyro frame, the ``camera`` (None if unknown), the
    recorder's ``readout_s`` and per-frame ``exposure_s`` when it gives them."""

    name: str
    source: str
    frames: list
    gyro_t_ns: np.ndarray
    gyro_rad_s: np.ndarray
    camera: CameraModel | None = None
    readout_s: float | None = None
    exposure_s: np.ndarray | None = None

    def within_gyro(self, margin_s: float) -> "GyroVideo":
        """The frames whose whole readout, widened by ``margin_s`` on both sides, has gyro data."""
        lo, hi = int(self.gyro_t_ns[0]), int(self.gyro_t_ns[-1])
        m = int(round(margin_s * 1e9))
        keep = [i for i, f in enumerate(self.frames) if f.t_ns - m >= lo and f.t_ns + m <= hi]
        frames = [self.frames[i] for i in keep]
        exp = None if self.exposure_s is None else self.exposure_s[keep]
        return GyroVideo(self.name, self.source, frames, self.gyro_t_ns, self.gyro_rad_s, self.camera,
                         self.readout_s, exp)


def load_gyro_frames(root, camera: CameraModel | None = None) -> GyroVideo:
    """Load a ``gyro-frames`` folder (layout in the module docstring)."""
    root = Path(root)
    t_g, w, _ = read_time_table(root / "gyro.txt", 3, time_unit="s", time_col=3, value_cols=[0, 1, 2])
    t_f, _, _ = read_time_table(root / "framestamp.txt", 0, time_unit="s", n_fields=1)
    img_dir = next((d for d in (root / "frames", root / "reshape") if d.is_dir()), None)
    if img_dir is None:
        raise InputError("no frames/ or reshape/ folder of frame images", root)
    numbered = []
    for p in sorted(img_dir.iterdir()):
        m = _FRAME_NAME.search(p.name)
        if m and p.is_file():
            numbered.append((int(m.group(1)), p))
    if not numbered:
        raise InputError("no *-N.jpg / *-N.png frame images", img_dir)
    numbered.sort()
    frames = []
    for n, p in numbered:
        if not 1 <= n <= len(t_f):
            raise InputError(f"frame number {n} has no stamp (framestamp.txt has {len(t_f)} lines)", p)
        frames.append(ImageFrame(int(t_f[n - 1]), p))
    if any(b.t_ns - a.t_ns <= 0 for a, b in zip(frames[:-1], frames[1:])):
        raise InputError("two frame images share a frame number", img_dir)
    return GyroVideo(name=root.name, source=str(root), frames=frames, gyro_t_ns=t_g, gyro_rad_s=w, camera=camera)


class VideoFrame:
    """Frame ``index`` of a video, decoded on ``read()``; frames are decoded in order through
    one shared decoder (re-opened only to go back), so a long video is never held in memory."""

    def __init__(self, decoder: "_Decoder", index: int, t_ns: int):
        self.decoder, self.index, self.t_ns = decoder, index, int(t_ns)

    def read(self) -> np.ndarray:
        return self.decoder.frame(self.index)


class _Decoder:
    def __init__(self, path: Path):
        self.path = path
        self._cap = None
        self._next = 0

    def _open(self):
        import cv2

        if self._cap is not None:
            self._cap.release()
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise InputError("video can not be opened (missing, truncated or an unsupported codec)", self.path)
        self._next = 0

    def frame(self, index: int) -> np.ndarray:
        import cv2

        if self._cap is None or index < self._next:
            self._open()
        img = None
        while self._next <= index:
            ok, img = self._cap.read()
            if not ok:
                raise InputError(f"video ends before frame {index} (decoded {self._next})", self.path)
            self._next += 1
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img

    def count(self) -> int:
        """Frames in the video, from its container (no decoding; a container that claims more
        frames than it holds fails on ``read()`` of the missing frame, naming it)."""
        import cv2

        self._open()
        return int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))


def load_mars_logger(root, cx: float | None = None, cy: float | None = None) -> GyroVideo:
    """Load a MARS logger folder (layout in the module docstring)."""
    root = Path(root)
    movie = root / "movie.mp4"
    if not movie.is_file():
        raise InputError("movie missing", movie)
    meta_path = root / "movie_metadata.csv"
    # fx, fy, exposure [ns], readout [ns] (fields 1, 2, 4, 6 of at least 7)
    t_f, meta, lines = read_time_table(meta_path, 4, value_cols=[1, 2, 4, 6], n_fields=7, min_fields=True,
                                       header="Timestamp")
    bad = np.flatnonzero((meta[:, 0] <= 0) | (meta[:, 1] <= 0))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"focal length {meta[i, 0]}, {meta[i, 1]} must be positive", meta_path, int(lines[i]))
    t_g, v, _ = read_time_table(root / "gyro_accel.csv", 3, value_cols=[1, 2, 3], n_fields=8, header="Timestamp")
    if len(t_g) < 2:
        raise InputError("fewer than 2 gyro samples", root / "gyro_accel.csv")
    dec = _Decoder(movie)
    n = dec.count()
    if n != len(t_f):
        raise InputError(f"the movie has {n} frames, movie_metadata.csv {len(t_f)} lines", movie)
    h, w = dec.frame(0).shape
    cam = PinholeCamera(fx=float(meta[0, 0]), fy=float(meta[0, 1]), cx=(w - 1) / 2 if cx is None else cx,
                        cy=(h - 1) / 2 if cy is None else cy, width=w, height=h)
    readout = np.unique(meta[:, 3])
    return GyroVideo(name=root.name, source=str(root), frames=[VideoFrame(dec, i, t) for i, t in enumerate(t_f)],
                     gyro_t_ns=t_g, gyro_rad_s=v, camera=cam,
                     readout_s=float(readout[0]) * 1e-9 if readout.size == 1 else None,
                     exposure_s=meta[:, 2] * 1e-9)
