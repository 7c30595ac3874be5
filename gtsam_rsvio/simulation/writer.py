"""Writes a simulated sequence in the EuRoC / ASL layout (plus Kalibr camchain and truth files).

Layout under ``OUT/`` (all times int64 nanoseconds; ``t0_ns`` is the first IMU stamp):

``mav0/imu0/data.csv``
    ``#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]``
    one row per IMU sample, IMU clock, body (= IMU) frame, ``%.9g``.
``mav0/imu0/sensor.yaml``
    ``sensor_type: imu``, ``T_BS`` (identity, ``{rows: 4, cols: 4, data: [16, row-major]}``),
    ``rate_hz``, ``gyroscope_noise_density`` [rad s^-1 Hz^-1/2], ``gyroscope_random_walk``
    [rad s^-2 Hz^-1/2], ``accelerometer_noise_density`` [m s^-2 Hz^-1/2],
    ``accelerometer_random_walk`` [m s^-3 Hz^-1/2] (the white-noise model the estimator is told).
``mav0/cam0/data.csv``
    ``#timestamp [ns],filename``: camera stamps (camera clock, time of the FIRST row), filename
    ``<ns>.png``; written in both modes (in feature mode no PNG exists; the stamps still list the frames).
``mav0/cam0/data/<ns>.png``
    image mode only: 8-bit grey, ``width x height``.
``mav0/cam0/sensor.yaml``
    EuRoC fields: ``sensor_type: camera``, ``T_BS`` (camera -> body, ``T_B_C``), ``rate_hz``,
    ``resolution: [w, h]``, ``camera_model: pinhole``, ``intrinsics: [fu, fv, cu, cv]``,
    ``distortion_model: radial-tangential | equidistant``, ``distortion_coefficients``
    (radtan ``[k1, k2, p1, p2]``, equidistant ``[k1, k2, k3, k4]``); plus ``line_delay_s``
    (configured). CONFIGURED values (what the estimator is told), not the true ones.
``mav0/state_groundtruth_estimate0/data.csv``
    ``#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]``
    at every IMU stamp: ``T_W_B`` (Hamilton quaternion w, x, y, z, w >= 0), ``v_W_B``, and the
    true biases at that instant.
``mav0/features/data.csv`` (feature mode)
    ``#timestamp [ns],feature_id,u [px],v [px]``: one row per observation, the frame's camera
    stamp, a track id stable across frames (never reused), RAW distorted pixel (u column, v row,
    ``%.9f``; its row fixes the exposure time), sorted by time then id.
``camchain.yaml`` (beside ``mav0``, Kalibr style)
    ``cam0: {camera_model: pinhole, intrinsics: [fu, fv, cu, cv], distortion_model: radtan |
    equidistant, distortion_coeffs, resolution: [w, h], T_cam_imu (4x4 nested rows, = T_B_C^-1),
    timeshift_cam_imu (s, t_imu = t_cam + shift: the CONFIGURED 0), line_delay (s per row,
    CONFIGURED), rostopic: /cam0/image_raw}``.
``truth.yaml``
    every injected parameter: profile, seed, duration, true vs configured line delay, time
    offset, distortion, exposure; initial biases; the IMU matrices ``M_gyro``, ``M_acc``,
    ``G_gyro``; all effect magnitudes; outlier track ids and fraction; the resolved config.
``truth/spline.npz``
    the truth spline: ``dt_s``, ``t_origin_s`` (seconds since ``t0_ns``), ``R_cp`` (n,3,3),
    ``p_cp`` (n,3), ``t0_ns``. ``truth/landmarks.csv`` (feature mode): ``#id,x [m],y [m],z [m]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from gtsam_rsvio.errors import RsvioError
from gtsam_rsvio.simulation.simulate import SimResult

_DIST_EUROC = {"radtan": "radial-tangential", "equidistant": "equidistant", "pinhole": "radial-tangential"}
_DIST_KALIBR = {"radtan": "radtan", "equidistant": "equidistant", "pinhole": "radtan"}


def _T_yaml(T: np.ndarray) -> dict:
    return {"cols": 4, "rows": 4, "data": [float(x) for x in np.asarray(T).ravel()]}


def _dump(path: Path, data: dict, comment: str = "") -> None:
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    path.write_text((f"# {comment}\n" if comment else "") + text)


def write_sequence(result: SimResult, out_dir: str | Path, overwrite: bool = False,
                   progress: bool = False) -> Path:
    """Write ``result`` under ``out_dir`` (see the module docstring); renders images in image mode."""
    import cv2

    out = Path(out_dir)
    if (out / "mav0").exists() and not overwrite:
        raise RsvioError(f"{out / 'mav0'} exists; choose another --out or pass overwrite")
    cfg = result.config
    seq = result.sequence
    mav = out / "mav0"
    for sub in ("imu0", "cam0", "state_groundtruth_estimate0"):
        (mav / sub).mkdir(parents=True, exist_ok=True)

    # --- IMU
    imu = seq.imu
    data = np.column_stack([imu.gyro_rad_s, imu.acc_m_s2])
    _write_rows(mav / "imu0" / "data.csv",
                "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]", imu.t_ns, data, "%.9g")
    n = seq.imu_noise
    _dump(mav / "imu0" / "sensor.yaml", {
        "sensor_type": "imu", "comment": "simulated IMU (gtsam_rsvio.simulation)",
        "T_BS": _T_yaml(np.eye(4)), "rate_hz": float(n.rate_hz),
        "gyroscope_noise_density": n.gyroscope_noise_density, "gyroscope_random_walk": n.gyroscope_random_walk,
        "accelerometer_noise_density": n.accelerometer_noise_density,
        "accelerometer_random_walk": n.accelerometer_random_walk,
    }, "IMU noise: continuous densities (units in the field names of the EuRoC convention)")

    # --- camera
    cam = result.camera_configured
    ld_conf = cfg.camera.line_delay_us / 1e6
    t_cam = result.frame_t_cam_ns
    names = [f"{int(t)}.png" for t in t_cam]
    (mav / "cam0" / "data.csv").write_text(
        "#timestamp [ns],filename\n" + "".join(f"{int(t)},{nm}\n" for t, nm in zip(t_cam, names)))
    dist = [float(x) for x in cam.opencv_distortion()]
    _dump(mav / "cam0" / "sensor.yaml", {
        "sensor_type": "camera", "comment": "simulated rolling-shutter camera (configured calibration)",
        "T_BS": _T_yaml(result.T_B_C), "rate_hz": float(cfg.camera.rate_hz),
        "resolution": [int(cam.width), int(cam.height)], "camera_model": "pinhole",
        "intrinsics": [float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)],
        "distortion_model": _DIST_EUROC[cam.name], "distortion_coefficients": dist,
        "line_delay_s": ld_conf,
    })
    T_cam_imu = np.linalg.inv(result.T_B_C)
    _dump(out / "camchain.yaml", {"cam0": {
        "camera_model": "pinhole", "intrinsics": [float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)],
        "distortion_model": _DIST_KALIBR[cam.name], "distortion_coeffs": dist,
        "resolution": [int(cam.width), int(cam.height)],
        "T_cam_imu": [[float(x) for x in row] for row in T_cam_imu],
        "timeshift_cam_imu": 0.0, "line_delay": ld_conf, "rostopic": "/cam0/image_raw",
    }}, "Kalibr-style camchain: T_cam_imu maps IMU to camera coordinates; timeshift_cam_imu [s] "
        "with t_imu = t_cam + shift; line_delay [s per row] (configured values)")

    # --- ground truth
    gt = seq.groundtruth
    _write_rows(mav / "state_groundtruth_estimate0" / "data.csv",
                "#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],"
                "v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],"
                "b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],"
                "b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]",
                gt.t_ns, np.column_stack([gt.p_W_B, gt.q_W_B_wxyz, gt.v_W_B, gt.bias_gyro_rad_s, gt.bias_acc_m_s2]),
                "%.12g")

    # --- observations
    if cfg.mode == "features":
        (mav / "features").mkdir(exist_ok=True)
        rows_t, rows_id, rows_uv = [], [], []
        for f in seq.features:
            rows_t.append(np.full(len(f), f.t_ns, np.int64))
            rows_id.append(f.feature_ids)
            rows_uv.append(f.uv_raw)
        t_all = np.concatenate(rows_t) if rows_t else np.zeros(0, np.int64)
        id_all = np.concatenate(rows_id) if rows_id else np.zeros(0, np.int64)
        uv_all = np.concatenate(rows_uv) if rows_uv else np.zeros((0, 2))
        with open(mav / "features" / "data.csv", "w") as fh:
            fh.write("#timestamp [ns],feature_id,u [px],v [px]\n")
            lines = [f"{t},{i},{u:.9f},{v:.9f}\n" for t, i, (u, v) in zip(t_all.tolist(), id_all.tolist(), uv_all.tolist())]
            fh.write("".join(lines))
    else:
        from gtsam_rsvio.simulation.render import pixel_bearings

        img_dir = mav / "cam0" / "data"
        img_dir.mkdir(exist_ok=True)
        room = result._room()
        bearings = pixel_bearings(result.camera_true)
        it = range(len(t_cam))
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc="images", unit="frame")
        # Huffman-only zlib: as small as the default strategy for these noisy images, ~2x faster
        params = [cv2.IMWRITE_PNG_COMPRESSION, int(cfg.images.png_compression),
                  cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        for k in it:
            img = result.render(k, room, bearings)
            if not cv2.imwrite(str(img_dir / names[k]), img, params):
                raise RsvioError(f"could not write {img_dir / names[k]}")
        from gtsam_rsvio.datasets.sequence import ImageFrame

        seq.images = [ImageFrame(int(t), img_dir / nm) for t, nm in zip(t_cam, names)]

    # --- truth
    (out / "truth").mkdir(exist_ok=True)
    sp = result.spline
    np.savez(out / "truth" / "spline.npz", dt_s=sp.dt_s, t_origin_s=sp.t_origin_s, R_cp=np.asarray(sp.R_cp),
             p_cp=np.asarray(sp.p_cp), t0_ns=np.int64(result.t0_ns))
    if result.landmarks_W:
        ids = sorted(result.landmarks_W)
        L = np.array([result.landmarks_W[i] for i in ids])
        _write_rows(out / "truth" / "landmarks.csv", "#id,x [m],y [m],z [m]", np.array(ids, np.int64), L, "%.12g")
    _dump(out / "truth.yaml", result.truth, "every injected parameter of this simulated sequence (SI units)")
    seq.source = str(out)
    return out


def _write_rows(path: Path, header: str, t_ns: np.ndarray, data: np.ndarray, fmt: str) -> None:
    """int64 first column (exact), then float columns with ``fmt``."""
    t = np.asarray(t_ns, dtype=np.int64)
    body = np.char.add(t.astype(str), "")
    cols = [np.char.mod(fmt, data[:, j]) for j in range(data.shape[1])]
    lines = body
    for c in cols:
        lines = np.char.add(np.char.add(lines, ","), c)
    path.write_text(header + "\n" + ("\n".join(lines.tolist()) + "\n" if len(t) else ""))


def load_truth_spline(out_dir: str | Path):
    """The truth spline and t0_ns written by :func:`write_sequence`."""
    from gtsam_rsvio.trajectory.spline import SplitSpline

    z = np.load(Path(out_dir) / "truth" / "spline.npz")
    return SplitSpline(float(z["dt_s"]), float(z["t_origin_s"]), z["R_cp"], z["p_cp"]), int(z["t0_ns"])
