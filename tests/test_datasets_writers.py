"""Writers of tiny, valid files in each dataset layout (exact formats of the loaders'
docstrings), used by the dataset tests; plus a check that each writes what it says.

Values are synthetic and seeded; times are chosen so that the int64 ns <-> text conversions
are exact.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

T0_NS = 1_403_715_273_262_142_976          # EuRoC V1_01's first IMU stamp
IMU_DT_NS = 5_000_000                      # 200 Hz
CAM_DT_NS = 50_000_000                     # 20 Hz
W, H = 64, 48                              # tiny images

EUROC_CAM_YAML = """%YAML:1.0
sensor_type: camera
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [{w}, {h}]
camera_model: pinhole
intrinsics: [45.8654, 45.7296, 31.5, 23.5] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""

EUROC_IMU_YAML = """%YAML:1.0
sensor_type: imu
rate_hz: 200
gyroscope_noise_density: 1.6968e-04
gyroscope_random_walk: 1.9393e-05
accelerometer_noise_density: 2.0000e-3
accelerometer_random_walk: 3.0000e-3
"""

CAMCHAIN_YAML = """cam0:
  T_cam_imu:
  - [0.0, 1.0, 0.0, 0.1]
  - [-1.0, 0.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, -0.05]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [0.02, 0.007, -0.009, 0.005]
  distortion_model: equidistant
  intrinsics: [50.0, 50.0, 31.5, 23.5]
  resolution: [{w}, {h}]
  rostopic: /cam0/image_raw
  timeshift_cam_imu: 0.0021
  line_delay: 2.9e-05
"""


def rng(seed=0):
    return np.random.default_rng(seed)


def imu_rows(n=40, seed=0):
    r = rng(seed)
    t = T0_NS + IMU_DT_NS * np.arange(n, dtype=np.int64)
    gyro = r.normal(0, 0.1, (n, 3))
    acc = r.normal(0, 0.1, (n, 3)) + [0, 0, 9.81]
    return t, gyro, acc


def write_image(path: Path, seed: int):
    img = (rng(seed).random((H, W)) * 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


def write_euroc(root: Path, n_imu=40, n_cam=4, camera="cam0", groundtruth=True, camchain=False,
                features=False, images=True) -> Path:
    """An ASL folder ``root/mav0`` (EuRoC; with ``camchain`` + ``features`` the simulator's layout)."""
    mav0 = root / "mav0"
    (mav0 / "imu0").mkdir(parents=True, exist_ok=True)
    t, g, a = imu_rows(n_imu)
    with open(mav0 / "imu0" / "data.csv", "w") as fh:
        fh.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                 "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n")
        for i in range(n_imu):
            fh.write(f"{t[i]}," + ",".join(repr(float(x)) for x in (*g[i], *a[i])) + "\n")
    (mav0 / "imu0" / "sensor.yaml").write_text(EUROC_IMU_YAML)
    cam = mav0 / camera
    (cam / "data").mkdir(parents=True, exist_ok=True)
    (cam / "sensor.yaml").write_text(EUROC_CAM_YAML.format(w=W, h=H))
    tc = [T0_NS + CAM_DT_NS * k for k in range(n_cam)]
    with open(cam / "data.csv", "w") as fh:
        fh.write("#timestamp [ns],filename\n")
        for k, tk in enumerate(tc):
            fh.write(f"{tk},{tk}.png\n")
            if images:
                write_image(cam / "data" / f"{tk}.png", k)
    if groundtruth:
        gt = mav0 / "state_groundtruth_estimate0"
        gt.mkdir(parents=True, exist_ok=True)
        with open(gt / "data.csv", "w") as fh:
            fh.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
                     "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                     "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                     "b_a_RS_S_z [m s^-2]\n")
            for i in range(0, n_imu, 2):
                c, s = float(np.cos(0.01 * i)), float(np.sin(0.01 * i))
                row = [0.1 * i, 0.2, 1.0, c, 0.0, 0.0, s, 0.5, 0.0, 0.0, 0.001, 0.002, 0.003, 0.01, 0.02, 0.03]
                fh.write(f"{t[i]}," + ",".join(repr(x) for x in row) + "\n")
    if camchain:
        (root / "camchain.yaml").write_text(CAMCHAIN_YAML.format(w=W, h=H))
    if features:
        fdir = mav0 / "features"
        fdir.mkdir(parents=True, exist_ok=True)
        with open(fdir / "data.csv", "w") as fh:
            fh.write("#timestamp [ns],feature_id,u [px],v [px]\n")
            for k, tk in enumerate(tc):
                for fid in range(k, k + 5):
                    fh.write(f"{tk},{fid},{10.0 + 2 * fid + 0.5 * k},{8.0 + fid}\n")
    return root


def write_zju(root: Path, n_imu=40, n_cam=4) -> Path:
    (root / "camera" / "images").mkdir(parents=True, exist_ok=True)
    (root / "imu").mkdir(parents=True, exist_ok=True)
    (root / "groundtruth").mkdir(parents=True, exist_ok=True)
    t0_s = 1543985427.5
    with open(root / "imu" / "data.csv", "w") as fh:
        fh.write("#t[s:double],w.x[rad/s:double],w.y[rad/s:double],w.z[rad/s:double],"
                 "a.x[m/s^2:double],a.y[m/s^2:double],a.z[m/s^2:double]\n")
        _, g, a = imu_rows(n_imu)
        for i in range(n_imu):
            fh.write(f"{t0_s + 0.0025 * i:.14e}," + ",".join(f"{x:.9e}" for x in (*g[i], *a[i])) + "\n")
    (root / "imu" / "sensor.yaml").write_text(
        "%YAML 1.0\n# sense-slam sensor.yaml\ntype: imu\nfrequency: 400 # [hz]\n\n# noise parameters\nintrinsic:\n"
        "  sigma_w: 0.0025 # [rad/s/sqrt(hz)]\n  sigma_bw: 0.0008\n  sigma_a: 0.025\n  sigma_ba: 0.02\n"
        "extrinsic:\n  q: [0, 0, 0, 1]\n  p: [0, 0, 0]\n  t: 0\n")
    (root / "camera" / "sensor.yaml").write_text(
        "%YAML 1.0\n# sense-slam sensor.yaml\ntype: camera\nfrequency: 30 # [hz]\ncamera_model: pinhole\n"
        "distortion_model: radtan\n\n# intrinsic parameters\nintrinsic:\n"
        "  camera: [49.30167, 49.155953, 31.797856, 24.2392] # fx fy cx cy\n  distortion: [0, 0, 0, 0] # k1 k2 r1 r2\n\n"
        "# sensor to body transform\nextrinsic:\n  q: [0.7071067811865476, 0, 0, 0.7071067811865476] # x y z w\n"
        "  p: [0.1, 0.02, -0.03] # [m]\n  t: 0 # [s]\n")
    with open(root / "camera" / "data.csv", "w") as fh:
        fh.write("#t[s:double],filename[string]\n")
        for k in range(n_cam):
            name = f"{k:06d}.png"
            fh.write(f"{t0_s + k / 30.0:.14e},{name}\n")
            write_image(root / "camera" / "images" / name, k)
    with open(root / "groundtruth" / "data.csv", "w") as fh:
        fh.write("#t[s:double],q.x[double],q.y[double],q.z[double],q.w[double],p.x[m:double],p.y[m:double],p.z[m:double]\n")
        for i in range(10):
            fh.write(f"{t0_s + 0.01 * i:.14e},0.0,0.0,0.6,0.8,{0.1 * i:.9e},2.0,3.0\n")
    return root


def write_whu(root: Path, n_imu=30, n_cam=3) -> Path:
    """The default WhuLayout (imu.csv, images.csv, images/, groundtruth.csv), times in s."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    _, g, a = imu_rows(n_imu)
    with open(root / "imu.csv", "w") as fh:
        fh.write("# t [s], wx, wy, wz [rad/s], ax, ay, az [m/s^2]\n")
        for i in range(n_imu):
            fh.write(f"{100 + i / 90.0:.9f}," + ",".join(repr(float(x)) for x in (*g[i], *a[i])) + "\n")
    with open(root / "images.csv", "w") as fh:
        for k in range(n_cam):
            fh.write(f"{100 + k / 30.0:.9f},{k}.png\n")
            write_image(root / "images" / f"{k}.png", k)
    with open(root / "groundtruth.csv", "w") as fh:
        for i in range(5):
            fh.write(f"{100 + i / 100.0:.9f},{i},0,0,0,0,0,1\n")
    return root


def test_writers_make_the_documented_files(tmp_path):
    write_euroc(tmp_path / "e", camchain=True, features=True)
    for p in ("camchain.yaml", "mav0/imu0/data.csv", "mav0/cam0/sensor.yaml", "mav0/features/data.csv",
              "mav0/state_groundtruth_estimate0/data.csv"):
        assert (tmp_path / "e" / p).is_file(), p
    write_zju(tmp_path / "z")
    assert len(list((tmp_path / "z" / "camera" / "images").glob("*.png"))) == 4
    write_whu(tmp_path / "w")
    assert (tmp_path / "w" / "imu.csv").read_text().count("\n") == 31
