"""TUM-RSVI ROS1 bag loader through the ``rosbags`` package (no ROS install; extra ``bags``).

Layout (``dataset-seqN.bag``, ROS1 bag v2.0)::

    /cam1/image_raw   sensor_msgs/Image     rolling-shutter camera (``/cam0/image_raw`` global shutter)
                                            header.stamp = time of the FIRST row; mono8, mono16,
                                            rgb8/bgr8 (converted to 8-bit grey); or
                                            sensor_msgs/CompressedImage
    /imu0             sensor_msgs/Imu       header.stamp, angular_velocity [rad/s],
                                            linear_acceleration [m/s^2]
    mocap topic       geometry_msgs/TransformStamped or PoseStamped (optional; the first such
                                            topic unless ``groundtruth_topic`` names one; pose of
                                            the mocap marker, not of the IMU)

Streaming: one pass over the bag's IMU and ground-truth messages (small); images are NOT read
at load time: each :class:`BagImageFrame` remembers its record time and decodes its one message
on ``read()`` through the bag's index, so a 4 GB bag is never loaded whole. Message times are
the header stamps; they must strictly increase per topic (else :class:`InputError` naming the
bag, the topic and the message index). A truncated or corrupt bag is an :class:`InputError`.
Calibration is not stored in the bags: pass ``calibration`` (``configs/tum_rsvi.yaml``), or
``camchain``, a Kalibr camchain whose entry with ``rostopic: <image_topic>`` (else ``cam1`` for
``/cam1/image_raw``) gives intrinsics, ``T_cam_imu``, ``line_delay`` and ``timeshift_cam_imu``.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets.sequence import CameraCalibration, GroundTruth, ImageFrame, ImuNoise, ImuSamples, Sequence
from gtsam_rsvio.errors import InputError

_GT_TYPES = ("geometry_msgs/msg/TransformStamped", "geometry_msgs/msg/PoseStamped")
_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


def _rosbags():
    try:
        from rosbags.rosbag1 import Reader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise InputError("reading ROS bags needs the 'rosbags' package: pip install 'gtsam-rsvio[bags]'") from None
    return Reader, get_typestore(Stores.ROS1_NOETIC)


def _stamp_ns(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def decode_image(msg, msgtype: str) -> np.ndarray:
    """sensor_msgs Image / CompressedImage -> 8-bit grey (H, W)."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError("compressed image does not decode")
        return img
    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding).lower()
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or data.size < h * step:
        raise ValueError(f"image {w}x{h} step {step} but {data.size} bytes")
    rows = data[: h * step].reshape(h, step)
    if enc in ("mono8", "8uc1"):
        return np.ascontiguousarray(rows[:, :w])
    if enc in ("mono16", "16uc1"):
        v = rows[:, : 2 * w].copy().view(">u2" if msg.is_bigendian else "<u2")
        return (v >> 8).astype(np.uint8)
    if enc in ("rgb8", "bgr8"):
        c = rows[:, : 3 * w].reshape(h, w, 3)
        return cv2.cvtColor(np.ascontiguousarray(c), cv2.COLOR_RGB2GRAY if enc == "rgb8" else cv2.COLOR_BGR2GRAY)
    raise ValueError(f"image encoding {enc!r} is not supported")


class _BagHandle:
    """One open reader per bag, shared by its frames (opened on first ``read``)."""

    _open: dict[str, "_BagHandle"] = {}
    _lock = threading.Lock()

    def __init__(self, path: str):
        Reader, self.typestore = _rosbags()
        self.reader = Reader(path)
        self.reader.open()

    @classmethod
    def get(cls, path: str) -> "_BagHandle":
        with cls._lock:
            h = cls._open.get(path)
            if h is None:
                h = cls._open[path] = cls(path)
            return h

    @classmethod
    def close_all(cls):
        with cls._lock:
            for h in cls._open.values():
                h.reader.close()
            cls._open.clear()


@dataclass(frozen=True)
class BagImageFrame(ImageFrame):
    """A frame stored in a bag: ``path`` is the bag, ``topic`` and ``record_t_ns`` (the bag's
    own record time, used to seek through the index) locate the message."""

    topic: str = ""
    record_t_ns: int = 0

    def read(self) -> np.ndarray:
        try:
            h = _BagHandle.get(str(self.path))
            conns = [c for c in h.reader.connections if c.topic == self.topic]
            for conn, _, raw in h.reader.messages(connections=conns, start=self.record_t_ns, stop=self.record_t_ns + 1):
                msg = h.typestore.deserialize_ros1(raw, conn.msgtype)
                if _stamp_ns(msg) == self.t_ns:
                    return decode_image(msg, conn.msgtype)
        except InputError:
            raise
        except Exception as err:  # rosbags raises several types for corrupt data: one boundary
            raise InputError(f"{self.topic} frame at {self.t_ns} ns unreadable: {err}", self.path) from None
        raise InputError(f"{self.topic} frame at {self.t_ns} ns not found", self.path)


def load_rosbag(path, *, image_topic: str = "/cam1/image_raw", imu_topic: str = "/imu0",
                groundtruth_topic: str | None = None, calibration: CameraCalibration | None = None,
                imu_noise: ImuNoise | None = None, name: str | None = None, gravity_m_s2: float = 9.80766,
                camchain=None) -> Sequence:
    """Load a TUM-RSVI bag (layout in the module docstring) into a :class:`Sequence`.

    ``camchain``: a Kalibr camchain for the calibration (used when ``calibration`` is None)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("bag file missing", path)
    Reader, typestore = _rosbags()
    imu_t, imu_v, frames, gt_t, gt_v = [], [], [], [], []
    counts: dict[str, int] = {}
    try:
        with Reader(path) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            for topic, allowed in ((image_topic, _IMAGE_TYPES), (imu_topic, ("sensor_msgs/msg/Imu",))):
                if topic not in topics:
                    raise InputError(f"topic {topic} not in the bag (topics: {sorted(topics)})", path)
                if topics[topic] not in allowed:
                    raise InputError(f"topic {topic} has type {topics[topic]}, expected one of {allowed}", path)
            if groundtruth_topic is None:
                groundtruth_topic = next((t for t, ty in sorted(topics.items()) if ty in _GT_TYPES), None)
            elif groundtruth_topic not in topics or topics[groundtruth_topic] not in _GT_TYPES:
                raise InputError(f"ground-truth topic {groundtruth_topic} missing or not a pose type", path)
            wanted = [c for c in reader.connections if c.topic in (image_topic, imu_topic, groundtruth_topic)]
            last: dict[str, int] = {}
            for conn, rec_t, raw in reader.messages(connections=wanted):
                k = counts.get(conn.topic, 0)
                counts[conn.topic] = k + 1
                try:
                    if conn.topic == image_topic:
                        # only the header: ROS1 std_msgs/Header starts with uint32 seq, uint32
                        # sec, uint32 nsec (little endian); the pixels are decoded on read()
                        if len(raw) < 16:
                            raise ValueError(f"{len(raw)} bytes")
                        sec, nsec = struct.unpack_from("<II", raw, 4)
                        if nsec >= 1_000_000_000:
                            raise ValueError(f"header nsec {nsec}")
                        t = sec * 1_000_000_000 + nsec
                    else:
                        msg = typestore.deserialize_ros1(raw, conn.msgtype)
                        t = _stamp_ns(msg)
                except Exception as err:
                    raise InputError(f"{conn.topic} message {k} does not deserialize: {err}", path) from None
                if conn.topic in last and t <= last[conn.topic]:
                    what = "duplicate" if t == last[conn.topic] else "decreasing"
                    raise InputError(f"{conn.topic} message {k}: {what} header stamp {t} ns", path)
                last[conn.topic] = t
                if conn.topic == imu_topic:
                    w, a = msg.angular_velocity, msg.linear_acceleration
                    vals = [w.x, w.y, w.z, a.x, a.y, a.z]
                    if not np.all(np.isfinite(vals)):
                        raise InputError(f"{imu_topic} message {k}: non-finite value {vals}", path)
                    imu_t.append(t)
                    imu_v.append(vals)
                elif conn.topic == image_topic:
                    frames.append(BagImageFrame(t_ns=t, path=path, topic=image_topic, record_t_ns=int(rec_t)))
                else:
                    if conn.msgtype.endswith("TransformStamped"):
                        p, q = msg.transform.translation, msg.transform.rotation
                    else:
                        p, q = msg.pose.position, msg.pose.orientation
                    vals = [p.x, p.y, p.z, q.w, q.x, q.y, q.z]
                    if not np.all(np.isfinite(vals)):
                        raise InputError(f"{groundtruth_topic} message {k}: non-finite value {vals}", path)
                    gt_t.append(t)
                    gt_v.append(vals)
    except InputError:
        raise
    except Exception as err:  # rosbags' ReaderError, struct errors on truncated chunks, ...
        raise InputError(f"bag unreadable (truncated or corrupt?): {type(err).__name__}: {err}", path) from None
    if len(imu_t) < 2:
        raise InputError(f"{imu_topic}: {len(imu_t)} messages, need at least 2", path)
    if not frames:
        raise InputError(f"{image_topic}: no images", path)
    if calibration is None and camchain is not None:
        from gtsam_rsvio.datasets.euroc import camchain_calibration

        dt = np.diff([f.t_ns for f in frames])
        calibration = camchain_calibration(camchain, topic=image_topic,
                                           rate_hz=1e9 / float(np.median(dt)) if dt.size else 0.0)
    v = np.array(imu_v, dtype=np.float64)
    imu = ImuSamples(t_ns=np.array(imu_t, dtype=np.int64), gyro_rad_s=v[:, :3].copy(), acc_m_s2=v[:, 3:].copy())
    gt = None
    if gt_t:
        g = np.array(gt_v, dtype=np.float64)
        n = np.linalg.norm(g[:, 3:], axis=1)
        bad = np.flatnonzero(~(np.abs(n - 1) < 1e-2))
        if bad.size:
            raise InputError(f"{groundtruth_topic} message {bad[0]}: quaternion norm {n[bad[0]]:.4g}", path)
        gt = GroundTruth(t_ns=np.array(gt_t, dtype=np.int64), p_W_B=g[:, :3].copy(), q_W_B_wxyz=g[:, 3:] / n[:, None])
    return Sequence(name=name or path.stem, imu=imu, imu_noise=imu_noise, calibration=calibration, images=frames,
                    groundtruth=gt, gravity_m_s2=gravity_m_s2, source=str(path),
                    extras={"format": "rosbag", "message_counts": counts, "groundtruth_topic": groundtruth_topic,
                            "skipped": {}})
