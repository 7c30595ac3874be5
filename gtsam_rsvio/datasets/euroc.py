"""EuRoC / ASL layout loader: EuRoC itself, TUM-RSVI's EuRoC export, and the simulator's output.

Layout (``root`` is the folder that holds ``mav0/``, or ``mav0/`` itself)::

    root/
      camchain.yaml                     optional Kalibr camchain (overrides sensor.yaml, see below)
      mav0/
        imu0/data.csv                   #timestamp [ns],w_RS_S_x,w_RS_S_y,w_RS_S_z [rad s^-1],
                                        #  a_RS_S_x,a_RS_S_y,a_RS_S_z [m s^-2]
        imu0/sensor.yaml                gyroscope_noise_density [rad/s/sqrt(Hz)], gyroscope_random_walk
                                        [rad/s^2/sqrt(Hz)], accelerometer_noise_density [m/s^2/sqrt(Hz)],
                                        accelerometer_random_walk [m/s^3/sqrt(Hz)], rate_hz
        camN/data.csv                   #timestamp [ns],filename   (time of the FIRST image row)
        camN/data/<ns>.png              8-bit grey, read lazily
        camN/sensor.yaml                T_BS (4x4 camera -> body, row-major ``data``), rate_hz,
                                        resolution [w, h], camera_model: pinhole, intrinsics
                                        [fu, fv, cu, cv] [px], distortion_model (radial-tangential |
                                        equidistant | none), distortion_coefficients,
                                        optional line_delay_s [s per row] (written by the simulator)
        state_groundtruth_estimate0/data.csv   #timestamp [ns], p_RS_R xyz [m], q_RS wxyz,
                                        v_RS_R xyz [m/s], b_w xyz [rad/s], b_a xyz [m/s^2]   (optional)
        mocap0/data.csv                 #timestamp [ns], p xyz [m], q wxyz   (optional; used when
                                        there is no state_groundtruth_estimate0; TUM-RSVI: the mocap
                                        marker frame, not the IMU)
        features/data.csv               optional (simulator): #timestamp [ns],feature_id,u [px],v [px]
                                        raw distorted pixels (inside the image, 2 px margin), sorted
                                        by time then id; with camN/data.csv, each time must be
                                        one of its frame times

Kalibr camchain, the first found of: the ``camchain`` argument, ``root/camchain.yaml``,
``mav0/camchain.yaml``, ``root/dso/camchain.yaml`` (TUM-style export), the one
``root/camchain-imucam*.yaml`` (Kalibr's own output name; several are an error). Per camera
``camN``: ``T_cam_imu`` (4x4, IMU -> camera; inverted here into ``T_B_C``) or ``T_imu_cam``
(camera -> IMU, OpenVINS' form; both given must agree), ``camera_model`` (pinhole),
``intrinsics`` [fu, fv, pu, pv], ``distortion_model`` (radtan | equidistant | none; none with
non-zero coefficients is an error), ``distortion_coeffs``, ``resolution`` [w, h],
``timeshift_cam_imu`` [s] (Kalibr: ``t_imu = t_cam + timeshift_cam_imu``, the convention of
``time_offset_s``), and the rolling-shutter ``line_delay`` [s per row] (also read as
``line_delay_s``, or ``line_delay_ns`` / ``line_delay_us`` scaled). Keys present in the camchain win
over ``sensor.yaml``.

TUM-RSVI's export uses ``cam1`` as the rolling-shutter camera (``camera="cam1"``); EuRoC's
cameras are global shutter (``line_delay_s = 0``). Where no line delay is given the calibration
carries ``None`` (estimate it).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import make_camera
from gtsam_rsvio.datasets._io import check_rotation, read_yaml, yaml_float, yaml_floats, yaml_get
from gtsam_rsvio.datasets.common import read_feature_tracks, read_groundtruth_euroc, read_image_list, read_imu
from gtsam_rsvio.datasets.sequence import CameraCalibration, ImuNoise, Sequence
from gtsam_rsvio.errors import ConfigError, InputError

_DIST_MODELS = {"radial-tangential": "radtan", "radtan": "radtan", "plumb_bob": "radtan",
                "equidistant": "equidistant", "equi": "equidistant", "fisheye": "equidistant",
                "kannala-brandt": "equidistant", "none": "pinhole", "": "pinhole"}


def find_mav0(root) -> Path:
    root = Path(root)
    if root.name == "mav0" and root.is_dir():
        return root
    if (root / "mav0").is_dir():
        return root / "mav0"
    raise InputError("no mav0/ folder (not an EuRoC/ASL layout)", root)


def _camera_model(model: str, dist_model: str, intr, dist, wh, path):
    if str(model).strip().lower() not in ("pinhole", ""):
        raise InputError(f"camera_model {model!r} is not supported (pinhole only)", path)
    key = _DIST_MODELS.get(str(dist_model).strip().lower())
    if key is None:
        raise InputError(f"distortion model {dist_model!r} is not supported", path)
    if key == "pinhole" and any(dist):
        raise InputError(f"distortion model {dist_model!r} with non-zero coefficients {list(dist)}", path)
    if len(wh) != 2 or min(wh) <= 0 or any(v != int(v) for v in wh):
        raise InputError(f"resolution {wh} is not [width, height] in pixels", path)
    if min(intr[0], intr[1]) <= 0:
        raise InputError(f"focal lengths {intr[:2]} must be positive", path)
    try:
        return make_camera(key, intr, dist if key != "pinhole" else [], int(wh[0]), int(wh[1]))
    except ConfigError as err:
        raise InputError(str(err), path) from None


def read_euroc_camera_yaml(path) -> dict:
    """EuRoC ``camN/sensor.yaml`` -> dict(camera, T_B_C, rate_hz)."""
    y = read_yaml(path)
    T = np.array(yaml_floats(y, "T_BS", path, 16)).reshape(4, 4)
    T = check_rotation(T, "T_BS", path)
    cam = _camera_model(yaml_get(y, "camera_model", path), yaml_get(y, "distortion_model", path, required=False,
                                                                      default="none") or "none",
                        yaml_floats(y, "intrinsics", path, 4),
                        yaml_floats(y, "distortion_coefficients", path, required=False) or [],
                        yaml_floats(y, "resolution", path, 2), path)
    out = dict(camera=cam, T_B_C=T, rate_hz=yaml_float(y, "rate_hz", path))
    if not out["rate_hz"] > 0:
        raise InputError(f"rate_hz = {out['rate_hz']} must be positive", path)
    ld = yaml_float(y, "line_delay_s", path, required=False)   # the simulator also writes it here
    if ld is not None:
        if not (0.0 <= ld < 1e-3):
            raise InputError(f"line_delay_s = {ld} is not a line delay in [0, 1 ms) per row", path)
        out["line_delay_s"] = ld
    return out


def read_euroc_imu_yaml(path) -> ImuNoise:
    y = read_yaml(path)
    vals = {k: yaml_float(y, k, path) for k in ("gyroscope_noise_density", "gyroscope_random_walk",
                                                   "accelerometer_noise_density", "accelerometer_random_walk",
                                                   "rate_hz")}
    for k, v in vals.items():
        if v <= 0:
            raise InputError(f"{k} = {v} must be positive", path)
    return ImuNoise(**vals)


def read_kalibr_camchain(path, camera: str, *, required: bool = False) -> dict:
    """One camera of a Kalibr camchain -> dict with the keys it has (camera, T_B_C,
    time_offset_s, line_delay_s). Missing ``camera`` entry -> empty dict (an error if ``required``)."""
    y = read_yaml(path)
    c = y.get(camera)
    if c is None:
        if required:
            raise InputError(f"no entry {camera!r} (entries: {sorted(map(str, y))})", path)
        return {}
    if not isinstance(c, dict):
        raise InputError(f"entry {camera!r} is not a mapping", path)
    out: dict = {}
    sub = {camera: c}
    if "T_cam_imu" in c:
        T_C_B = np.array(yaml_floats(sub, f"{camera}.T_cam_imu", path, 16)).reshape(4, 4)
        T_C_B = check_rotation(T_C_B, f"{camera}.T_cam_imu", path)
        out["T_B_C"] = np.linalg.inv(T_C_B)
    if "T_imu_cam" in c:  # OpenVINS' Kalibr-style files: camera -> IMU as written
        T_B_C = np.array(yaml_floats(sub, f"{camera}.T_imu_cam", path, 16)).reshape(4, 4)
        T_B_C = check_rotation(T_B_C, f"{camera}.T_imu_cam", path)
        if "T_B_C" in out and np.abs(out["T_B_C"] - T_B_C).max() > 1e-6:
            raise InputError(f"{camera}.T_cam_imu and {camera}.T_imu_cam disagree (not inverses)", path)
        out["T_B_C"] = T_B_C
    if "intrinsics" in c:
        out["camera"] = _camera_model(c.get("camera_model", "pinhole"), c.get("distortion_model", "none"),
                                      yaml_floats(sub, f"{camera}.intrinsics", path, 4),
                                      yaml_floats(sub, f"{camera}.distortion_coeffs", path, required=False) or [],
                                      yaml_floats(sub, f"{camera}.resolution", path, 2), path)
    if "timeshift_cam_imu" in c:
        out["time_offset_s"] = yaml_float(sub, f"{camera}.timeshift_cam_imu", path)
    for key, scale in (("line_delay", 1.0), ("line_delay_s", 1.0), ("line_delay_us", 1e-6), ("line_delay_ns", 1e-9)):
        if key in c:
            ld = yaml_float(sub, f"{camera}.{key}", path) * scale
            if not (0.0 <= ld < 1e-3):
                raise InputError(f"{camera}.{key} = {c[key]} is not a line delay in [0, 1 ms) per row", path)
            out["line_delay_s"] = ld
    return out


def camchain_calibration(path, camera: str | None = None, *, topic: str | None = None,
                         rate_hz: float = 0.0) -> CameraCalibration:
    """A full :class:`CameraCalibration` from one camchain entry: ``camera`` by name, or the entry
    whose ``rostopic`` is ``topic`` (else the topic's first component, ``/cam1/image_raw`` -> ``cam1``).
    The entry must give the intrinsics and an extrinsic; no line delay means unknown (None)."""
    if camera is None:
        y = read_yaml(path)
        camera = next((k for k, v in y.items() if isinstance(v, dict) and v.get("rostopic") == topic),
                      (topic or "").strip("/").split("/")[0] or "cam0")
    f = read_kalibr_camchain(path, camera, required=True)
    for k, what in (("camera", "intrinsics"), ("T_B_C", "T_cam_imu or T_imu_cam")):
        if k not in f:
            raise InputError(f"entry {camera!r} has no {what}", path)
    return CameraCalibration(camera=f["camera"], T_B_C=f["T_B_C"], rate_hz=rate_hz,
                             line_delay_s=f.get("line_delay_s"), time_offset_s=f.get("time_offset_s", 0.0))


def find_camchain(top: Path, mav0: Path) -> Path | None:
    """The Kalibr camchain of an ASL folder (search order in the module docstring), or None."""
    for p in (top / "camchain.yaml", mav0 / "camchain.yaml", top / "dso" / "camchain.yaml"):
        if p.is_file():
            return p
    kalibr = sorted(p for p in top.glob("camchain-imucam*.yaml") if p.is_file())
    if len(kalibr) > 1:
        raise InputError(f"several Kalibr camchain files ({', '.join(p.name for p in kalibr)}): keep one, "
                         "or pass camchain=", top)
    return kalibr[0] if kalibr else None


def load_euroc(root, camera: str = "cam0", *, on_missing_image: str = "error", images: bool | None = None,
               name: str | None = None, gravity_m_s2: float = 9.81, rolling_shutter: bool | None = None,
               camchain=None) -> Sequence:
    """Load an EuRoC/ASL folder (layout in the module docstring) into a :class:`Sequence`.

    ``camera``: ``cam0`` (EuRoC), ``cam1`` (TUM-RSVI's rolling-shutter camera). ``camchain``: a
    Kalibr camchain to use instead of the one found beside the folder.
    ``images``: ``None`` reads the image list when the camera has one (with a features file, only
    if its images exist on disk), ``False`` never. ``rolling_shutter``: ``False`` sets the line
    delay to 0 when no file gives one (EuRoC's global-shutter cameras); default: 0 for EuRoC
    (a ``state_groundtruth_estimate0`` folder and no camchain line delay), else unknown (None).
    """
    mav0 = find_mav0(root)
    top = mav0.parent
    skipped: Counter = Counter()
    imu = read_imu(mav0 / "imu0" / "data.csv")
    noise = read_euroc_imu_yaml(mav0 / "imu0" / "sensor.yaml") if (mav0 / "imu0" / "sensor.yaml").is_file() else None

    cam_dir = mav0 / camera
    calib = None
    fields: dict = {}
    if (cam_dir / "sensor.yaml").is_file():
        fields.update(read_euroc_camera_yaml(cam_dir / "sensor.yaml"))
    chain_path = Path(camchain) if camchain is not None else find_camchain(top, mav0)
    if chain_path is not None:
        fields.update(read_kalibr_camchain(chain_path, camera))
    if "camera" in fields and "T_B_C" in fields:
        if "line_delay_s" not in fields:
            # EuRoC itself (its state_groundtruth_estimate0 folder, no camchain): global shutter
            gs = rolling_shutter is False or (rolling_shutter is None and chain_path is None
                                              and (mav0 / "state_groundtruth_estimate0").is_dir())
            fields["line_delay_s"] = 0.0 if gs else None
        calib = CameraCalibration(camera=fields["camera"], T_B_C=fields["T_B_C"],
                                  rate_hz=float(fields.get("rate_hz") or 0.0),
                                  line_delay_s=fields["line_delay_s"], time_offset_s=fields.get("time_offset_s", 0.0))

    feat_csv = mav0 / "features" / "data.csv"
    cam_csv = cam_dir / "data.csv"
    frames = None
    frame_times = None
    if cam_csv.is_file() and images is not False:
        if feat_csv.is_file():
            # feature-track sequences may list frames whose images were not written
            frames = read_image_list(cam_csv, cam_dir / "data", check_files=False)
            have = [f.path.is_file() for f in frames]
            frame_times = np.array([f.t_ns for f in frames], dtype=np.int64)
            if not all(have):
                if any(have):  # some images exist, some do not: the strict reader names the line
                    read_image_list(cam_csv, cam_dir / "data", on_missing_image="error")
                frames = None
        else:
            frames = read_image_list(cam_csv, cam_dir / "data", on_missing_image=on_missing_image, skipped=skipped)
    elif cam_csv.is_file():
        frame_times = read_image_list(cam_csv, cam_dir / "data", check_files=False)
        frame_times = np.array([f.t_ns for f in frame_times], dtype=np.int64)
    elif not feat_csv.is_file():
        raise InputError(f"no {camera}/data.csv and no features/data.csv: nothing visual in this sequence", mav0)

    features = None
    if feat_csv.is_file():
        if calib is None:
            raise InputError(f"features need the camera calibration ({camera}/sensor.yaml or camchain.yaml)", feat_csv)
        features = read_feature_tracks(feat_csv, calib.camera, frame_times, skipped)

    gt = None
    for sub in ("state_groundtruth_estimate0", "mocap0"):
        if (mav0 / sub / "data.csv").is_file():
            gt = read_groundtruth_euroc(mav0 / sub / "data.csv")
            break

    return Sequence(name=name or top.name, imu=imu, imu_noise=noise, calibration=calib, images=frames,
                    features=features, groundtruth=gt, gravity_m_s2=gravity_m_s2, source=str(top),
                    extras={"format": "euroc", "camera": camera, "skipped": dict(skipped),
                            "camchain": None if chain_path is None else str(chain_path)})
