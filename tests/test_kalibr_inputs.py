"""``run --camchain FILE --imu-yaml FILE --camera NAME`` (issue 14, item 4): Kalibr files as the
calibration of any dataset, including ROS1 bags that carry none.

The acceptance test simulates 3 s of rendered rolling-shutter images, converts the ASL folder into
a bag (images mono8, IMU, header stamps = the ASL nanosecond stamps) with only Kalibr's
``camchain.yaml`` and an ``imu.yaml`` written from ``imu0/sensor.yaml`` beside it, and runs both:
``frames.tum`` must be identical (the same bytes in, the same arithmetic)."""

from __future__ import annotations


import numpy as np
import pytest
from click.testing import CliRunner

from gtsam_rsvio.cli import main
from gtsam_rsvio.datasets import load_sequence
from gtsam_rsvio.datasets.kalibr import read_kalibr_imu, select_camera
from gtsam_rsvio.errors import InputError

IMU_YAML = """#Accelerometers
accelerometer_noise_density: {an}   #Noise density (continuous-time)
accelerometer_random_walk: {aw}   #Bias random walk
#Gyroscopes
gyroscope_noise_density: {gn}   #Noise density (continuous-time)
gyroscope_random_walk: {gw}   #Bias random walk
rostopic: /imu0
update_rate: {rate}
"""


def write_imu_yaml(path, noise):
    path.write_text(IMU_YAML.format(an=noise.accelerometer_noise_density, aw=noise.accelerometer_random_walk,
                                    gn=noise.gyroscope_noise_density, gw=noise.gyroscope_random_walk,
                                    rate=noise.rate_hz))
    return path


def asl_to_bag(seq, bag_path, image_topic="/cam0/image_raw", imu_topic="/imu0"):
    """Write a loaded ASL sequence as a ROS1 bag (header stamps and record times = the ns stamps)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    Imu, Image = ts.types["sensor_msgs/msg/Imu"], ts.types["sensor_msgs/msg/Image"]
    V3, Q = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    cov = np.zeros(9)
    events = [(int(t), 0, i) for i, t in enumerate(seq.imu.t_ns)] + [(f.t_ns, 1, k) for k, f in enumerate(seq.images)]
    with Writer(bag_path) as w:
        c_imu = w.add_connection(imu_topic, Imu.__msgtype__, typestore=ts)
        c_img = w.add_connection(image_topic, Image.__msgtype__, typestore=ts)
        for t, kind, i in sorted(events):
            hdr = Header(seq=i, stamp=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), frame_id="x")
            if kind == 0:
                g, a = seq.imu.gyro_rad_s[i], seq.imu.acc_m_s2[i]
                msg = Imu(header=hdr, orientation=Q(x=0, y=0, z=0, w=1), orientation_covariance=cov,
                          angular_velocity=V3(x=g[0], y=g[1], z=g[2]), angular_velocity_covariance=cov,
                          linear_acceleration=V3(x=a[0], y=a[1], z=a[2]), linear_acceleration_covariance=cov)
                w.write(c_imu, t, ts.serialize_ros1(msg, Imu.__msgtype__))
            else:
                px = seq.images[i].read()
                msg = Image(header=hdr, height=px.shape[0], width=px.shape[1], encoding="mono8", is_bigendian=0,
                            step=px.shape[1], data=np.ascontiguousarray(px).ravel())
                w.write(c_img, t, ts.serialize_ros1(msg, Image.__msgtype__))


@pytest.fixture(scope="module")
def sim_images(tmp_path_factory):
    from gtsam_rsvio.simulation import simulate, write_sequence
    from gtsam_rsvio.simulation.config import config_from_dict

    out = tmp_path_factory.mktemp("sim") / "fast-1"
    write_sequence(simulate(config_from_dict({"profile": "fast-1", "duration_s": 3.0, "mode": "images"})), out)
    return out


def test_bag_with_kalibr_files_gives_the_asl_trajectory(sim_images, tmp_path):
    pytest.importorskip("rosbags", reason="rosbags not installed (pip install 'gtsam-rsvio[bags]')")
    from gtsam_rsvio.datasets.rosbag import _BagHandle

    seq = load_sequence(sim_images)
    folder = tmp_path / "bagdir"
    folder.mkdir()
    asl_to_bag(seq, folder / "dataset.bag")
    (folder / "camchain.yaml").write_text((sim_images / "camchain.yaml").read_text())
    write_imu_yaml(folder / "imu.yaml", seq.imu_noise)
    assert sorted(p.name for p in folder.iterdir()) == ["camchain.yaml", "dataset.bag", "imu.yaml"]

    # the same settings for both: the simulator's front end (configs/sim_images.yaml) and
    # 9.81 m/s^2 (the config's default; a bag alone would default to TUM-RSVI's 9.80766)
    common = ["--config", "sim_images", "--max-frames", "30", "--no-progress"]
    r_asl = CliRunner().invoke(main, ["run", str(sim_images), "--out", str(tmp_path / "asl")] + common)
    assert r_asl.exit_code == 0, r_asl.output
    r_bag = CliRunner().invoke(main, ["run", str(folder / "dataset.bag"), "--camchain", str(folder / "camchain.yaml"),
                                      "--imu-yaml", str(folder / "imu.yaml"), "--out", str(tmp_path / "bag")] + common)
    _BagHandle.close_all()
    assert r_bag.exit_code == 0, r_bag.output
    asl = (tmp_path / "asl" / "frames.tum").read_text().splitlines()
    bag = (tmp_path / "bag" / "frames.tum").read_text().splitlines()
    assert len(asl) >= 10                     # initialized and estimated (30 frames in, 15 measured)
    assert bag == asl                         # exactly: same pixels, stamps, calibration and noise


def test_camchain_overrides_a_config_and_sensor_yaml(sim_images, tmp_path):
    chain = tmp_path / "camchain-imucam-x.yaml"
    text = (sim_images / "camchain.yaml").read_text()
    chain.write_text(text.replace("intrinsics: [458.654, 457.296,", "intrinsics: [470.0, 471.0,")
                     .replace("line_delay: 2.9469999999999997e-05", "line_delay: 3.0e-05"))
    imu = write_imu_yaml(tmp_path / "imu.yaml", load_sequence(sim_images).imu_noise)
    imu.write_text(imu.read_text().replace("gyroscope_noise_density: 0.00016968", "gyroscope_noise_density: 0.004"))
    seq = load_sequence(sim_images, config="tum_rsvi", camera="cam0", camchain=chain, imu_yaml=imu)
    c = seq.calibration
    assert (c.camera.fx, c.camera.fy, c.line_delay_s) == (470.0, 471.0, 3.0e-05)      # the camchain's
    assert c.rate_hz == 20.0                                   # the rest from cam0/sensor.yaml
    assert seq.imu_noise.gyroscope_noise_density == 0.004 and seq.imu_noise.rate_hz == 200.0
    assert seq.extras["camchain"] == str(chain)


def _two_camera_chain(path, sim_images):
    one = (sim_images / "camchain.yaml").read_text()
    path.write_text(one + one.split("\n", 1)[1].replace("cam0:", "cam1:").replace("/cam0/image_raw", "/cam1/image_raw"))
    return path


def test_camera_is_picked_by_name_topic_or_the_only_entry(sim_images, tmp_path):
    chain = _two_camera_chain(tmp_path / "camchain.yaml", sim_images)
    assert select_camera(chain, "cam1") == "cam1"
    assert select_camera(chain, "/cam1/image_raw") == "cam1"
    assert select_camera(chain, None, image_topic="/cam0/image_raw") == "cam0"
    assert select_camera(sim_images / "camchain.yaml") == "cam0"
    with pytest.raises(InputError, match=r"camchain.yaml: 2 cameras in this camchain: pick one with --camera .*"
                                         r"entries: cam0 \(/cam0/image_raw\), cam1 \(/cam1/image_raw\)"):
        select_camera(chain)
    with pytest.raises(InputError, match=r"camchain.yaml: no camera 'cam7'"):
        select_camera(chain, "cam7")


def test_cli_lists_the_cameras_of_an_ambiguous_camchain(sim_images, tmp_path):
    chain = _two_camera_chain(tmp_path / "camchain.yaml", sim_images)
    r = CliRunner().invoke(main, ["run", str(sim_images), "--camchain", str(chain), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "cam0 (/cam0/image_raw), cam1 (/cam1/image_raw)" in r.output, r.output


def test_bag_topic_comes_from_the_picked_entry(tmp_path):
    pytest.importorskip("rosbags")
    from test_datasets_bag import write_bag
    from test_datasets_writers import CAMCHAIN_YAML

    from gtsam_rsvio.datasets.rosbag import _BagHandle

    bag = tmp_path / "b.bag"
    write_bag(bag)                                        # topic /cam1/image_raw, 32x24
    chain = tmp_path / "camchain.yaml"
    text = CAMCHAIN_YAML.format(w=32, h=24)
    chain.write_text(text + text.replace("cam0:", "cam1:").replace("/cam0/image_raw", "/cam1/image_raw")
                     .replace("line_delay: 2.9e-05", "line_delay: 3.1e-05"))
    seq = load_sequence(bag, camchain=chain, camera="cam1")
    assert seq.calibration.line_delay_s == 3.1e-05 and seq.calibration.rate_hz == pytest.approx(20.0)
    with pytest.raises(InputError, match="topic /cam0/image_raw not in the bag"):
        load_sequence(bag, camchain=chain, camera="cam0")
    _BagHandle.close_all()


def test_kalibr_imu_yaml_forms_and_errors(tmp_path, caplog):
    from gtsam_rsvio.sensors import ImuNoise

    noise = ImuNoise(1.87e-4, 2.66e-5, 1.86e-3, 4.33e-4, 200.0)
    flat = write_imu_yaml(tmp_path / "imu.yaml", noise)
    assert read_kalibr_imu(flat) == noise
    nested = tmp_path / "imu-x.yaml"                      # Kalibr's result file: one imuN entry
    nested.write_text("imu0:\n" + "".join(f"  {ln}\n" for ln in flat.read_text().splitlines()))
    assert read_kalibr_imu(nested) == noise
    bad = tmp_path / "bad.yaml"
    bad.write_text(flat.read_text().replace("update_rate: 200.0", "update_rate: -1"))
    with pytest.raises(InputError, match="bad.yaml: update_rate = -1.0 must be positive"):
        read_kalibr_imu(bad)
    bad.write_text(flat.read_text().replace("gyroscope_random_walk", "gyro_walk"))
    with pytest.raises(InputError, match="bad.yaml: missing key 'gyroscope_random_walk'"):
        read_kalibr_imu(bad)
    bad.write_text("cam0: {}\n")
    with pytest.raises(InputError, match="bad.yaml: expected the Kalibr IMU keys"):
        read_kalibr_imu(bad)


def test_kalibr_files_given_as_config_say_which_option_takes_them(sim_images, tmp_path):
    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.errors import ConfigError

    chain = _two_camera_chain(tmp_path / "camchain.yaml", sim_images)
    with pytest.raises(ConfigError, match=r"camchain.yaml is a Kalibr camchain \(entries \['cam0', 'cam1'\]\), not a "
                                          r"dataset config: pass it with --camchain"):
        load_config(chain)
    imu = write_imu_yaml(tmp_path / "imu.yaml", load_sequence(sim_images).imu_noise)
    with pytest.raises(ConfigError, match=r"imu.yaml is a Kalibr imu.yaml, not a dataset config: pass it with --imu-yaml"):
        load_config(imu)
