"""TUM-RSVI ROS1 bags through rosbags: a tiny bag written with rosbags' own writer."""

from __future__ import annotations

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags", reason="rosbags not installed (pip install 'gtsam-rsvio[bags]')")

from gtsam_rsvio.datasets import detect_format, load_sequence  # noqa: E402
from gtsam_rsvio.datasets.rosbag import BagImageFrame, _BagHandle, load_rosbag  # noqa: E402
from gtsam_rsvio.errors import InputError  # noqa: E402

T0_NS = 1_520_000_000_123_456_789
W, H = 32, 24


def _stamp(ts, t_ns):
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def write_bag(path, n_imu=20, n_img=3, imu_times=None, encoding="mono8", nan_imu=None):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    Header = ts.types["std_msgs/msg/Header"]
    Imu, Image = ts.types["sensor_msgs/msg/Imu"], ts.types["sensor_msgs/msg/Image"]
    V3, Q = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    TfS, Tf = ts.types["geometry_msgs/msg/TransformStamped"], ts.types["geometry_msgs/msg/Transform"]
    imu_times = imu_times if imu_times is not None else [T0_NS + 5_000_000 * i for i in range(n_imu)]
    rng = np.random.default_rng(0)
    images = []
    with Writer(path) as w:
        c_imu = w.add_connection("/imu0", Imu.__msgtype__, typestore=ts)
        c_img = w.add_connection("/cam1/image_raw", Image.__msgtype__, typestore=ts)
        c_gt = w.add_connection("/vrpn_client/raw_transform", TfS.__msgtype__, typestore=ts)
        cov = np.zeros(9)
        # record time in index order; the header stamp is imu_times[i] (may be out of order)
        events = [(T0_NS + 5_000_000 * i, "imu", i) for i in range(len(imu_times))]
        events += [(T0_NS + 50_000_000 * k + 1, "img", k) for k in range(n_img)]
        events += [(T0_NS + 8_333_333 * k + 2, "gt", k) for k in range(4)]
        for t, kind, k in sorted(events):
            hdr = Header(seq=k, stamp=_stamp(ts, imu_times[k] if kind == "imu" else t), frame_id="x")
            if kind == "imu":
                msg = Imu(header=hdr, orientation=Q(x=0, y=0, z=0, w=1), orientation_covariance=cov,
                          angular_velocity=V3(x=0.1 * k, y=float("nan") if k == nan_imu else 0.2, z=0.3),
                          angular_velocity_covariance=cov,
                          linear_acceleration=V3(x=1.0, y=2.0, z=9.8 + k), linear_acceleration_covariance=cov)
                w.write(c_imu, t, ts.serialize_ros1(msg, Imu.__msgtype__))
            elif kind == "img":
                px = (rng.random((H, W)) * 255).astype(np.uint8)
                images.append(px)
                if encoding == "mono16":
                    data = (px.astype("<u2") << 8).tobytes()
                    step = 2 * W
                else:
                    data, step = px.tobytes(), W
                msg = Image(header=hdr, height=H, width=W, encoding=encoding, is_bigendian=0, step=step,
                            data=np.frombuffer(data, np.uint8))
                w.write(c_img, t + 7, ts.serialize_ros1(msg, Image.__msgtype__))   # record time != stamp
            else:
                msg = TfS(header=hdr, child_frame_id="rig",
                          transform=Tf(translation=V3(x=k, y=0, z=1), rotation=Q(x=0, y=0, z=0.6, w=0.8)))
                w.write(c_gt, t, ts.serialize_ros1(msg, TfS.__msgtype__))
    return images


def test_bag_loads_streaming_and_images_decode_lazily(tmp_path):
    bag = tmp_path / "dataset-seq1.bag"
    images = write_bag(bag)
    assert detect_format(bag) == "rosbag"
    seq = load_sequence(bag, config="tum_rsvi")
    assert len(seq.imu) == 20 and seq.imu.t_ns[0] == T0_NS
    np.testing.assert_allclose(seq.imu.gyro_rad_s[3], [0.3, 0.2, 0.3])
    np.testing.assert_allclose(seq.imu.acc_m_s2[2], [1.0, 2.0, 11.8])
    assert [f.t_ns for f in seq.images] == [T0_NS + 50_000_000 * k + 1 for k in range(3)]
    assert all(isinstance(f, BagImageFrame) for f in seq.images)
    np.testing.assert_array_equal(seq.images[1].read(), images[1])
    np.testing.assert_array_equal(seq.images[2].read(), images[2])
    np.testing.assert_allclose(seq.groundtruth.q_W_B_wxyz[0], [0.8, 0, 0, 0.6])
    assert seq.calibration.camera.fx == 739.1654756101043      # from the config: bags carry none
    assert seq.extras["message_counts"]["/cam1/image_raw"] == 3
    _BagHandle.close_all()


def test_bag_mono16(tmp_path):
    bag = tmp_path / "b.bag"
    images = write_bag(bag, encoding="mono16")
    np.testing.assert_array_equal(load_rosbag(bag).images[0].read(), images[0])
    _BagHandle.close_all()


@pytest.mark.parametrize("keep", [0.3, 0.6, 0.9])
def test_truncated_bag_is_input_error(tmp_path, keep):
    bag = tmp_path / "full.bag"
    write_bag(bag, n_imu=200, n_img=5)
    data = bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(InputError, match="cut.bag"):
        seq = load_rosbag(cut)
        for f in seq.images:          # a bag whose index survived must still fail on the missing data
            f.read()
    _BagHandle.close_all()


def test_bag_unsorted_imu_stamps_and_missing_topic(tmp_path):
    t = [T0_NS + 5_000_000 * i for i in range(10)]
    t[6], t[7] = t[7], t[6]
    bag = tmp_path / "u.bag"
    write_bag(bag, imu_times=t)
    with pytest.raises(InputError, match=r"/imu0 message 7: decreasing header stamp"):
        load_rosbag(bag)
    bag2 = tmp_path / "ok.bag"
    write_bag(bag2)
    with pytest.raises(InputError, match="topic /cam0/image_raw not in the bag"):
        load_rosbag(bag2, image_topic="/cam0/image_raw")


def test_fuzz_corrupted_bags_raise_only_input_error(tmp_path):
    """Seeded random byte corruptions of a valid bag: loading and reading every image either
    works or raises InputError, never another exception; a load that works keeps every IMU message."""
    from gtsam_rsvio.errors import RsvioError
    from test_datasets_bad_input import deadline

    clean_path = tmp_path / "clean.bag"
    write_bag(clean_path, n_imu=30, n_img=3)
    clean = clean_path.read_bytes()
    r = np.random.default_rng(31)
    errors = 0
    for case in range(60):
        data = bytearray(clean)
        kind = case % 3
        if kind == 0:                                   # flip a few bytes
            for j in r.integers(0, len(data), int(r.integers(1, 8))):
                data[int(j)] = int(r.integers(0, 256))
        elif kind == 1:                                 # cut a slice out
            a = int(r.integers(0, len(data)))
            del data[a:a + int(r.integers(1, 64))]
        else:                                           # truncate
            data = data[: int(r.integers(1, len(data)))]
        p = tmp_path / f"c{case}.bag"
        p.write_bytes(bytes(data))
        try:
            with deadline(10.0, f"bag case {case}"):
                seq = load_rosbag(p)
                for f in seq.images:
                    f.read()
        except RsvioError:
            errors += 1
        else:
            assert len(seq.imu) == 30 and np.isfinite(seq.imu.acc_m_s2).all()
        finally:
            _BagHandle.close_all()
    assert errors >= 20


def test_bag_calibration_from_a_kalibr_camchain(tmp_path):
    """The entry whose rostopic is the image topic, with line_delay and timeshift_cam_imu."""
    from test_datasets_writers import CAMCHAIN_YAML

    bag = tmp_path / "b.bag"
    write_bag(bag)
    chain = tmp_path / "camchain-imucam.yaml"
    text = CAMCHAIN_YAML.format(w=W, h=H)
    chain.write_text(text + text.replace("cam0:", "camX:").replace("/cam0/image_raw", "/cam1/image_raw")
                     .replace("line_delay: 2.9e-05", "line_delay: 29.4737e-6"))
    c = load_rosbag(bag, camchain=chain).calibration
    assert c.line_delay_s == 29.4737e-6 and c.time_offset_s == 0.0021 and c.camera.k1 == 0.02
    assert c.rate_hz == pytest.approx(20.0)
    chain.write_text(text)            # no entry for /cam1/image_raw, and no cam1
    with pytest.raises(InputError, match="camchain-imucam.yaml: no entry 'cam1'"):
        load_rosbag(bag, camchain=chain)
    _BagHandle.close_all()


def test_bag_duplicate_stamp_and_nan_imu(tmp_path):
    t = [T0_NS + 5_000_000 * i for i in range(10)]
    t[4] = t[3]
    bag = tmp_path / "d.bag"
    write_bag(bag, imu_times=t)
    with pytest.raises(InputError, match=r"d.bag: /imu0 message 4: duplicate header stamp"):
        load_rosbag(bag)
    bag2 = tmp_path / "n.bag"
    write_bag(bag2, nan_imu=5)
    with pytest.raises(InputError, match=r"n.bag: /imu0 message 5: non-finite value"):
        load_rosbag(bag2)
