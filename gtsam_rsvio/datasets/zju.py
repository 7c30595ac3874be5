"""ZJU / SenseTime VISLAM benchmark loader (sequences A0-A7, B0-B7; Xiaomi Mi 8 by default).

Layout (one folder per sequence; all times are SECONDS written as doubles)::

    seq/
      camera/data.csv        #t[s:double],filename[string]     (file under camera/images/)
      camera/images/*.png    640x480 rolling-shutter frames, read lazily
      camera/sensor.yaml     %YAML 1.0 first line; type: camera, frequency [Hz],
                             camera_model: pinhole, distortion_model: radtan,
                             intrinsic: {camera: [fx, fy, cx, cy] [px], distortion: [k1, k2, r1, r2]},
                             extrinsic: {q: [x, y, z, w], p: [x, y, z] [m], t [s]}  (sensor -> body)
      imu/data.csv           #t[s],w.x,w.y,w.z [rad/s],a.x,a.y,a.z [m/s^2]
      imu/sensor.yaml        intrinsic: {sigma_w [rad/s/sqrt(Hz)], sigma_bw [rad/s^2/sqrt(Hz)],
                             sigma_a [m/s^2/sqrt(Hz)], sigma_ba [m/s^3/sqrt(Hz)]}, frequency [Hz]
      groundtruth/data.csv   #t[s],q.x,q.y,q.z,q.w,p.x,p.y,p.z   (QUATERNION FIRST, x y z w; optional)

(Field names as written and read by the benchmark's own evaluation tool, ``sensor.yaml`` /
``data.csv`` structs of ZJU's eval-vislam.) Traps handled here: seconds as doubles (parsed from
their text exactly to int64 ns; the benchmark's own writer prints ``%.14e``, i.e. 15 significant
digits, a 10 us resolution at 1.5e9 s), and the quaternion before the position in x, y, z, w order
(converted to ``q_wxyz``). No line delay is given: ``line_delay_s = None`` (the paper calibrates
about 30 us). ``extrinsic.t`` is taken as the camera-IMU offset with the convention
``t_imu = t_cam + t`` (an assumption: the files do not say; zero in the published sequences).
The ground truth's own ``sensor.yaml`` extrinsic (marker -> body) is kept in
``Sequence.extras["groundtruth_extrinsic"]`` and not applied.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import make_camera
from gtsam_rsvio.datasets._io import (normalize_quats_wxyz, pose_from_quat_xyzw, read_time_table, read_yaml,
                                      yaml_float, yaml_floats, yaml_get)
from gtsam_rsvio.datasets.common import read_image_list, read_imu
from gtsam_rsvio.datasets.sequence import CameraCalibration, GroundTruth, ImuNoise, Sequence
from gtsam_rsvio.errors import ConfigError, InputError


def read_zju_groundtruth(path) -> GroundTruth:
    """``t [s], qx, qy, qz, qw, px, py, pz`` -> GroundTruth (q converted to w, x, y, z)."""
    t, v, lines = read_time_table(path, 7, time_unit="s")
    q_wxyz = normalize_quats_wxyz(v[:, [3, 0, 1, 2]], lines, path)  # file order x y z w -> w x y z
    return GroundTruth(t_ns=t, p_W_B=v[:, 4:7].copy(), q_W_B_wxyz=q_wxyz)


def _positive(y: dict, key: str, path, default):
    """An optional positive number (a rate in Hz) of a sensor.yaml."""
    v = yaml_float(y, key, path, required=False, default=default)
    if v is not None and not v > 0:
        raise InputError(f"{key} = {v} must be positive", path)
    return v


def _image_size(frames) -> tuple[int, int]:
    img = frames[0].read()
    return int(img.shape[1]), int(img.shape[0])


def load_zju(root, *, on_missing_image: str = "error", name: str | None = None,
             gravity_m_s2: float = 9.81) -> Sequence:
    """Load one ZJU/SenseTime sequence folder (layout in the module docstring)."""
    root = Path(root)
    if not (root / "camera").is_dir() or not (root / "imu").is_dir():
        raise InputError("no camera/ and imu/ folders (not a ZJU/SenseTime sequence)", root)
    skipped: Counter = Counter()
    imu = read_imu(root / "imu" / "data.csv", time_unit="s")
    frames = read_image_list(root / "camera" / "data.csv", root / "camera" / "images", time_unit="s",
                             on_missing_image=on_missing_image, skipped=skipped)

    cy_path = root / "camera" / "sensor.yaml"
    y = read_yaml(cy_path)
    model = str(yaml_get(y, "camera_model", cy_path, required=False, default="pinhole")).lower()
    if model != "pinhole":
        raise InputError(f"camera_model {model!r} is not supported (pinhole only)", cy_path)
    intr = yaml_floats(y, "intrinsic.camera", cy_path, 4)
    dist = yaml_floats(y, "intrinsic.distortion", cy_path, required=False) or []
    dist_model = str(yaml_get(y, "distortion_model", cy_path, required=False, default="radtan")).lower()
    if "resolution" in y:
        w, h = (int(v) for v in yaml_floats(y, "resolution", cy_path, 2))
    else:
        w, h = _image_size(frames)
    try:
        cam = make_camera("pinhole" if not any(dist) else dist_model, intr, dist, w, h)
    except ConfigError as err:
        raise InputError(str(err), cy_path) from None
    q = yaml_floats(y, "extrinsic.q", cy_path, 4)
    p = yaml_floats(y, "extrinsic.p", cy_path, 3)
    try:
        T_B_C = pose_from_quat_xyzw(q, p)
    except ValueError as err:
        raise InputError(f"extrinsic.q: {err}", cy_path) from None
    calib = CameraCalibration(camera=cam, T_B_C=T_B_C, rate_hz=_positive(y, "frequency", cy_path, 30.0),
                              line_delay_s=None,
                              time_offset_s=yaml_float(y, "extrinsic.t", cy_path, required=False, default=0.0))

    noise = None
    iy_path = root / "imu" / "sensor.yaml"
    if iy_path.is_file():
        iy = read_yaml(iy_path)
        vals = [yaml_float(iy, f"intrinsic.{k}", iy_path) for k in ("sigma_w", "sigma_bw", "sigma_a", "sigma_ba")]
        if min(vals) <= 0:
            raise InputError(f"IMU noise {vals} must be positive", iy_path)
        rate = _positive(iy, "frequency", iy_path, None)
        if rate is None:
            rate = 1e9 / float(np.median(np.diff(imu.t_ns)))
        noise = ImuNoise(*vals, rate_hz=rate)

    gt = None
    extras: dict = {"format": "zju", "skipped": dict(skipped)}
    if (root / "groundtruth" / "data.csv").is_file():
        gt = read_zju_groundtruth(root / "groundtruth" / "data.csv")
        gy_path = root / "groundtruth" / "sensor.yaml"
        if gy_path.is_file():
            gy = read_yaml(gy_path)
            if "extrinsic" in gy:
                extras["groundtruth_extrinsic"] = {"q_xyzw": yaml_floats(gy, "extrinsic.q", gy_path, 4),
                                                   "p_m": yaml_floats(gy, "extrinsic.p", gy_path, 3)}
    return Sequence(name=name or root.name, imu=imu, imu_noise=noise, calibration=calib, images=frames,
                    groundtruth=gt, gravity_m_s2=gravity_m_s2, source=str(root), extras=extras)
