"""Loader for the gtsam wheel's ``eqvio_processed_30s.csv``: 30 s of real EuRoC V1_01_easy.

Layout (one CSV, 22 columns, header line first)::

    row_type,t_abs,t_rel,seq,frame_idx,landmark_id,gx,gy,gz,ax,ay,az,bgx,bgy,bgz,bax,bay,baz,u_norm,v_norm,key,value

- ``meta`` rows: only ``key,value`` set. Used here: ``measurement_space`` (must be
  ``normalized``), ``t0_abs`` [s], ``camera_fx, camera_fy, camera_cx, camera_cy`` [px] and
  ``T_ci_tx..tz`` [m], ``T_ci_qw..qz``: the camera -> IMU transform (it equals EuRoC cam0's
  ``T_BS``, checked in the tests), so ``T_B_C = T_ci``. The ``eqf.*`` keys are the EqVIO filter's
  tuning, kept in ``Sequence.extras["meta"]``.
- ``imu`` rows: ``t_abs`` [s, decimal], ``seq``, ``gx gy gz`` [rad/s], ``ax ay az`` [m/s^2]
  (raw ADIS16448 samples, bit-identical to EuRoC's ``imu0/data.csv``), ``bg*``/``ba*`` (zero).
- ``vision_feature`` rows: ``t_abs`` [s] of the frame, ``frame_idx``, ``landmark_id``,
  ``u_norm, v_norm``: the KLT track's undistorted normalized coordinates (z = 1 plane).

GTSAM's own reader (``gtsam_unstable/examples/EqVIOFilterExample.cpp`` with
``EqVIOReplayHelper.h``) feeds ``u_norm, v_norm`` through a unit ``Cal3_S2(1, 1, 0, 0, 0)`` and
the ``T_ci_*`` metadata as the camera extrinsic; ``t_abs`` is its event clock.

Time: ``t_abs`` is written with ~7 decimals (0.1 us); it is parsed from its text exactly to
int64 ns. It differs from EuRoC's own nanosecond stamps by up to ~0.2 us (for example the first
frame: 1403715273.2621431 s here, 1403715273262142976 ns in EuRoC).

The file has no distortion coefficients: each observation's raw pixel ``uv_raw`` is obtained
by distorting ``xy_norm`` with EuRoC cam0's radial-tangential coefficients, embedded in
``gtsam_rsvio/data/euroc_v1_01/cam0_sensor.yaml`` (cam0 is global shutter: ``line_delay_s = 0``).
IMU noise: EuRoC's ``imu0/sensor.yaml`` (embedded). Ground truth: the OpenVINS 20 Hz
re-computed ground truth for this window (``gtsam_rsvio/data/euroc_v1_01/``, see its SOURCE.txt).
"""

from __future__ import annotations

from collections import defaultdict
from importlib import resources
from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import RadTanCamera
from gtsam_rsvio.datasets._io import iter_records, parse_float, parse_seconds_ns, pose_from_quat_xyzw
from gtsam_rsvio.datasets.common import read_groundtruth_euroc
from gtsam_rsvio.datasets.euroc import read_euroc_camera_yaml, read_euroc_imu_yaml
from gtsam_rsvio.datasets.sequence import CameraCalibration, FrameObservations, ImuSamples, Sequence
from gtsam_rsvio.errors import InputError

HEADER = ("row_type,t_abs,t_rel,seq,frame_idx,landmark_id,gx,gy,gz,ax,ay,az,bgx,bgy,bgz,bax,bay,baz,"
          "u_norm,v_norm,key,value").split(",")
_COL = {name: i for i, name in enumerate(HEADER)}


def embedded_data_dir() -> Path:
    """``gtsam_rsvio/data/euroc_v1_01`` (packaged)."""
    return Path(str(resources.files("gtsam_rsvio") / "data" / "euroc_v1_01"))


def default_eqvio_path() -> Path:
    """The file inside the installed gtsam wheel."""
    import gtsam

    try:
        return Path(gtsam.findExampleDataFile("eqvio_processed_30s.csv"))
    except (RuntimeError, IndexError, OSError):
        raise InputError("eqvio_processed_30s.csv is not in this gtsam installation") from None


def load_eqvio(path=None, *, groundtruth: bool = True) -> Sequence:
    """Load ``eqvio_processed_30s.csv`` (layout in the module docstring) into a :class:`Sequence`
    with ``features`` (601 frames at 20 Hz), IMU, calibration, and ground truth."""
    path = Path(path) if path is not None else default_eqvio_path()
    meta: dict[str, str] = {}
    meta_line: dict[str, int] = {}
    imu_t: list[int] = []
    imu_v: list[list[float]] = []
    feats: dict[int, list] = defaultdict(list)  # t_ns -> [(id, x, y, line)]
    frame_t: list[int] = []
    saw_header = False
    for ln, f in iter_records(path):
        if not saw_header:
            if f != HEADER:
                raise InputError("header is not the eqvio_processed format", path, ln)
            saw_header = True
            continue
        if len(f) != len(HEADER):
            raise InputError(f"expected {len(HEADER)} columns, found {len(f)}", path, ln)
        kind = f[0]
        if kind == "meta":
            key = f[_COL["key"]]
            if key in meta:
                raise InputError(f"meta key {key!r} repeated (first on line {meta_line[key]})", path, ln)
            meta[key], meta_line[key] = f[_COL["value"]], ln
        elif kind == "imu":
            t = parse_seconds_ns(f[1], path, ln)
            if imu_t and t <= imu_t[-1]:
                raise InputError(("duplicate" if t == imu_t[-1] else "decreasing") + f" IMU time {f[1]}", path, ln)
            imu_t.append(t)
            imu_v.append([parse_float(f[_COL[c]], path, ln, c) for c in ("gx", "gy", "gz", "ax", "ay", "az")])
        elif kind == "vision_feature":
            t = parse_seconds_ns(f[1], path, ln)
            if frame_t and t < frame_t[-1]:
                raise InputError(f"frame time {f[1]} earlier than the previous frame's", path, ln)
            if not frame_t or t != frame_t[-1]:
                frame_t.append(t)
            try:
                lid = int(f[_COL["landmark_id"]])
            except ValueError:
                raise InputError(f"landmark_id {f[_COL['landmark_id']]!r} is not an integer", path, ln) from None
            x = parse_float(f[_COL["u_norm"]], path, ln, "u_norm")
            y = parse_float(f[_COL["v_norm"]], path, ln, "v_norm")
            feats[t].append((lid, x, y, ln))
        else:
            raise InputError(f"unknown row_type {kind!r}", path, ln)
    if not saw_header:
        raise InputError("empty file", path)
    if meta.get("measurement_space") != "normalized":
        raise InputError(f"measurement_space is {meta.get('measurement_space')!r}, expected 'normalized'", path,
                         meta_line.get("measurement_space"))
    if len(imu_t) < 2 or not frame_t:
        raise InputError(f"{len(imu_t)} IMU rows and {len(frame_t)} frames: not a usable sequence", path)

    def meta_f(key):
        if key not in meta:
            raise InputError(f"meta key {key!r} missing", path)
        return parse_float(meta[key], path, meta_line[key], key)

    for key in ("camera_fx", "camera_fy"):
        if not meta_f(key) > 0:
            raise InputError(f"{key} = {meta[key]} must be positive", path, meta_line[key])

    emb = embedded_data_dir()
    cam0 = read_euroc_camera_yaml(emb / "cam0_sensor.yaml")
    d = cam0["camera"]
    camera = RadTanCamera(fx=meta_f("camera_fx"), fy=meta_f("camera_fy"), cx=meta_f("camera_cx"),
                          cy=meta_f("camera_cy"), width=d.width, height=d.height, k1=d.k1, k2=d.k2, p1=d.p1, p2=d.p2)
    q_wxyz = [meta_f(f"T_ci_q{c}") for c in "wxyz"]
    try:
        T_B_C = pose_from_quat_xyzw(q_wxyz[1:] + q_wxyz[:1], [meta_f(f"T_ci_t{c}") for c in "xyz"])
    except ValueError as err:
        raise InputError(f"T_ci: {err}", path) from None
    calib = CameraCalibration(camera=camera, T_B_C=T_B_C, rate_hz=cam0["rate_hz"], line_delay_s=0.0)

    frames = []
    for t in frame_t:
        rows = sorted(feats[t])
        ids = np.array([r[0] for r in rows], dtype=np.int64)
        dup = np.flatnonzero(np.diff(ids) == 0)
        if dup.size:
            raise InputError(f"landmark {ids[dup[0]]} twice in one frame", path, rows[dup[0] + 1][3])
        xy = np.array([[r[1], r[2]] for r in rows], dtype=np.float64).reshape(-1, 2)
        frames.append(FrameObservations(t_ns=int(t), feature_ids=ids, uv_raw=camera.distort(xy) if len(xy) else xy.copy(),
                                        xy_norm=xy))
    v = np.array(imu_v)
    imu = ImuSamples(t_ns=np.array(imu_t, dtype=np.int64), gyro_rad_s=v[:, :3].copy(), acc_m_s2=v[:, 3:].copy())
    gt = read_groundtruth_euroc(emb / "groundtruth_eqvio_window.csv") if groundtruth else None
    return Sequence(name="eqvio_V1_01_30s", imu=imu, imu_noise=read_euroc_imu_yaml(emb / "imu0_sensor.yaml"),
                    calibration=calib, features=frames, groundtruth=gt, gravity_m_s2=9.81, source=str(path),
                    extras={"format": "eqvio", "meta": meta, "skipped": {}})
