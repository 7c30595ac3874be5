"""Bad input: each case names the file and the line (InputError), or is a documented, counted
skip; plus a seeded fuzz test over random corruptions of valid files of every layout."""

from __future__ import annotations

import contextlib
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from gtsam_rsvio.datasets import detect_format, load_sequence
from gtsam_rsvio.datasets.eqvio import default_eqvio_path, load_eqvio
from gtsam_rsvio.datasets.euroc import load_euroc
from gtsam_rsvio.datasets.zju import load_zju
from gtsam_rsvio.errors import ConfigError, InputError, RsvioError
from test_datasets_writers import write_euroc, write_whu, write_zju


def _edit_line(path: Path, lineno: int, new: str | None):
    """Replace (or with None delete) 1-based line ``lineno``."""
    lines = path.read_text().splitlines()
    if new is None:
        del lines[lineno - 1]
    else:
        lines[lineno - 1] = new
    path.write_text("\n".join(lines) + "\n")


def _line(path: Path, lineno: int) -> str:
    return path.read_text().splitlines()[lineno - 1]


@pytest.fixture
def euroc(tmp_path):
    return write_euroc(tmp_path / "seq")


def imu_csv(root):
    return root / "mav0" / "imu0" / "data.csv"


def test_malformed_line_names_file_and_line(euroc):
    f = imu_csv(euroc)
    _edit_line(f, 5, _line(f, 5).replace(",", ";", 2))
    with pytest.raises(InputError, match=r"imu0/data.csv:5: expected 7 columns, found 5") as e:
        load_euroc(euroc)
    assert e.value.line == 5 and e.value.path.endswith("imu0/data.csv")


def test_junk_number(euroc):
    f = imu_csv(euroc)
    parts = _line(f, 7).split(",")
    parts[3] = "0.1x"
    _edit_line(f, 7, ",".join(parts))
    with pytest.raises(InputError, match=r"data.csv:7: column 4 '0.1x' is not a number"):
        load_euroc(euroc)


def test_float_timestamp_in_ns_file(euroc):
    f = imu_csv(euroc)
    parts = _line(f, 3).split(",")
    parts[0] = "1.4037152732621e18"
    _edit_line(f, 3, ",".join(parts))
    with pytest.raises(InputError, match=r"data.csv:3: timestamp .* is not an integer number of nanoseconds"):
        load_euroc(euroc)


def test_missing_column(euroc):
    f = imu_csv(euroc)
    _edit_line(f, 10, ",".join(_line(f, 10).split(",")[:-1]))
    with pytest.raises(InputError, match=r"data.csv:10: expected 7 columns, found 6"):
        load_euroc(euroc)


def test_unsorted_timestamps(euroc):
    f = imu_csv(euroc)
    a, b = _line(f, 8), _line(f, 9)
    _edit_line(f, 8, b)
    _edit_line(f, 9, a)
    with pytest.raises(InputError, match=r"data.csv:9: timestamp .* earlier than the previous line's"):
        load_euroc(euroc)


def test_duplicate_timestamps(euroc):
    f = euroc / "mav0" / "cam0" / "data.csv"
    t2 = _line(f, 2).split(",")[0]
    _edit_line(f, 3, f"{t2},{t2}.png")
    with pytest.raises(InputError, match=r"cam0/data.csv:3: duplicate timestamp"):
        load_euroc(euroc)


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-inf", "1e400"])
def test_nan_and_inf(euroc, bad):
    f = imu_csv(euroc)
    parts = _line(f, 4).split(",")
    parts[5] = bad
    _edit_line(f, 4, ",".join(parts))
    with pytest.raises(InputError, match=r"data.csv:4: column 6 .* is not finite"):
        load_euroc(euroc)


def test_missing_image_error_and_counted_skip(euroc):
    cam = euroc / "mav0" / "cam0"
    victim = sorted((cam / "data").glob("*.png"))[1]
    victim.unlink()
    with pytest.raises(InputError, match=rf"cam0/data.csv:3: image .*{victim.name} is missing"):
        load_euroc(euroc)
    seq = load_euroc(euroc, on_missing_image="skip")
    assert len(seq.images) == 3 and seq.extras["skipped"] == {"missing_image": 1}


def test_unreadable_image_on_read(euroc):
    victim = sorted((euroc / "mav0" / "cam0" / "data").glob("*.png"))[0]
    victim.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    seq = load_euroc(euroc)
    with pytest.raises(InputError, match=victim.name):
        seq.images[0].read()


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty"):
        detect_format(tmp_path / "empty")
    with pytest.raises(InputError, match="folder is empty"):
        load_sequence(tmp_path / "empty")
    (tmp_path / "e2" / "mav0" / "imu0").mkdir(parents=True)
    with pytest.raises(InputError, match=r"imu0/data.csv: file missing"):
        load_euroc(tmp_path / "e2")


def test_empty_image_list_and_header_only_imu(euroc):
    (euroc / "mav0" / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n")
    with pytest.raises(InputError, match=r"cam0/data.csv: no images listed"):
        load_euroc(euroc)
    imu_csv(euroc).write_text("#timestamp [ns],w,w,w,a,a,a\n")
    with pytest.raises(InputError, match=r"imu0/data.csv: no data lines"):
        load_euroc(euroc)


def test_bad_yaml(euroc):
    y = euroc / "mav0" / "cam0" / "sensor.yaml"
    y.write_text(y.read_text().replace("intrinsics: [45.8654, 45.7296, 31.5, 23.5]", "intrinsics: [45.8654, 45.7296]"))
    with pytest.raises(InputError, match=r"sensor.yaml: key 'intrinsics': expected 4 numbers, found 2"):
        load_euroc(euroc)
    y.write_text("T_BS: [1, 2\nrate_hz: 3\n")
    with pytest.raises(InputError, match=r"sensor.yaml:\d+: invalid YAML"):
        load_euroc(euroc)


def test_non_rotation_extrinsic(euroc):
    y = euroc / "mav0" / "cam0" / "sensor.yaml"
    y.write_text(y.read_text().replace("0.999557249008", "0.5"))
    with pytest.raises(InputError, match="T_BS: rotation block is not a rotation matrix"):
        load_euroc(euroc)


def test_feature_file_cases(tmp_path):
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    f = root / "mav0" / "features" / "data.csv"
    good = f.read_text()
    _edit_line(f, 3, _line(f, 2))                       # the same (time, id) twice
    with pytest.raises(InputError, match=r"features/data.csv:3: duplicate feature id 0"):
        load_euroc(root)
    f.write_text(good)
    t, fid, u, v = _line(f, 4).split(",")
    _edit_line(f, 4, f"{t},{fid},{u},nan")
    with pytest.raises(InputError, match=r"features/data.csv:4: v \[px\] 'nan' is not finite"):
        load_euroc(root)
    f.write_text(good)
    _edit_line(f, 2, "1403715273262142977,0,1.0,2.0")   # not a camera frame time; also out of order
    with pytest.raises(InputError, match="features/data.csv"):
        load_euroc(root)


def test_zju_bad_groundtruth_quaternion(tmp_path):
    root = write_zju(tmp_path / "A1")
    g = root / "groundtruth" / "data.csv"
    _edit_line(g, 4, _line(g, 4).replace("0.0,0.0,0.6,0.8", "0.0,0.0,0.6,0.2"))
    with pytest.raises(InputError, match=r"groundtruth/data.csv:4: quaternion norm"):
        load_zju(root)


# ----------------------------------------------------------------------------------------
# fuzz

def _corrupt(data: bytes, r: np.random.Generator) -> bytes:
    lines = data.split(b"\n")
    k = int(r.integers(0, 8))
    i = int(r.integers(0, max(1, len(lines))))
    junk = [b"nan", b"inf", b"", b"x", b"1e400", b"-", b"99999999999999999999999", b"0x1F", b"\xff\xfe", b"\x00",
            b"1,2", b"#", b" ", b"1.5", b"-1"]
    if k == 0 and len(data) > 1:                                   # truncate anywhere
        return data[: int(r.integers(0, len(data)))]
    if k == 1 and len(data) > 0:                                   # delete a byte
        j = int(r.integers(0, len(data)))
        return data[:j] + data[j + 1:]
    if k == 2:                                                     # insert junk bytes
        j = int(r.integers(0, len(data) + 1))
        return data[:j] + junk[int(r.integers(0, len(junk)))] + data[j:]
    if k == 3:                                                     # replace a field
        f = lines[i].split(b",")
        f[int(r.integers(0, len(f)))] = junk[int(r.integers(0, len(junk)))]
        lines[i] = b",".join(f)
    elif k == 4 and len(lines) > 2:                                # swap two lines
        j = int(r.integers(0, len(lines)))
        lines[i], lines[j] = lines[j], lines[i]
    elif k == 5:                                                   # duplicate a line
        lines.insert(i, lines[i])
    elif k == 6:                                                   # delete a line
        del lines[i]
    else:                                                          # random bytes
        j = int(r.integers(0, len(data) + 1))
        return data[:j] + r.integers(0, 256, int(r.integers(1, 12))).astype(np.uint8).tobytes() + data[j:]
    return b"\n".join(lines)


@contextlib.contextmanager
def deadline(seconds: float, what: str):
    """Fail (TimeoutError, not a package error) if the block runs longer than ``seconds``: a
    hang in a loader fails the fuzz test instead of stalling the suite."""
    if not hasattr(signal, "setitimer"):
        yield
        return

    def _boom(signum, frame):
        raise TimeoutError(f"{what}: still running after {seconds} s (hang?)")

    old = signal.signal(signal.SIGALRM, _boom)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _data_lines(path: Path) -> int:
    n = 0
    for raw in path.read_bytes().split(b"\n"):
        s = raw.strip()
        if s and not s.startswith(b"#"):
            n += 1
    return n


def _check_complete(seq, root: Path, fmt: str):
    """A load that succeeded must have kept every data line (no silent partial result)."""
    assert np.all(np.diff(seq.imu.t_ns) > 0)
    assert np.isfinite(seq.imu.gyro_rad_s).all() and np.isfinite(seq.imu.acc_m_s2).all()
    if fmt == "euroc":
        assert len(seq.imu) == _data_lines(root / "mav0/imu0/data.csv")
        assert len(seq.images) == _data_lines(root / "mav0/cam0/data.csv")
        if (root / "mav0/features/data.csv").is_file():
            n_obs = sum(len(f) for f in seq.features)
            assert n_obs == _data_lines(root / "mav0/features/data.csv")
            for f in seq.features:
                assert np.isfinite(f.uv_raw).all()
        if seq.groundtruth is not None:
            assert len(seq.groundtruth.t_ns) == _data_lines(root / "mav0/state_groundtruth_estimate0/data.csv")
    elif fmt == "zju":
        assert len(seq.imu) == _data_lines(root / "imu/data.csv")
        assert len(seq.images) == _data_lines(root / "camera/data.csv")
        assert len(seq.groundtruth.t_ns) == _data_lines(root / "groundtruth/data.csv")
    elif fmt == "whu":
        assert len(seq.imu) == _data_lines(root / "imu.csv")
        assert len(seq.images) == _data_lines(root / "images.csv")
    for f in seq.images or []:
        try:
            f.read()
        except InputError:
            pass


def _targets(root: Path, fmt: str) -> list[Path]:
    files = [p for p in root.rglob("*") if p.is_file() and p.suffix in (".csv", ".yaml", ".png")]
    return sorted(files)


@pytest.mark.parametrize("fmt", ["euroc", "sim", "zju", "whu"])
def test_fuzz_every_failure_is_ours(tmp_path, fmt):
    r = np.random.default_rng({"euroc": 11, "sim": 12, "zju": 13, "whu": 14}[fmt])
    writer = {"euroc": lambda p: write_euroc(p), "sim": lambda p: write_euroc(p, camchain=True, features=True),
              "zju": write_zju, "whu": write_whu}[fmt]
    clean = writer(tmp_path / "clean")
    files = _targets(clean, fmt)
    text_files = [f for f in files if f.suffix != ".png"]
    outcomes = {"ok": 0, "error": 0}
    for case in range(60):
        work = tmp_path / f"c{case}"
        shutil.copytree(clean, work)
        pool = text_files if r.random() < 0.8 else files      # mostly the text files
        victim = work / pool[int(r.integers(0, len(pool)))].relative_to(clean)
        victim.write_bytes(_corrupt(victim.read_bytes(), r))
        try:
            with deadline(10.0, f"case {case} on {victim}"):
                seq = load_sequence(work, format={"sim": "euroc"}.get(fmt, fmt),
                                    config="whu_rsvi" if fmt == "whu" else None)
        except RsvioError:
            outcomes["error"] += 1
        else:
            outcomes["ok"] += 1
            with deadline(10.0, f"reading case {case}"):
                _check_complete(seq, work, "euroc" if fmt == "sim" else fmt)
        shutil.rmtree(work)
    assert outcomes["error"] >= 20, outcomes          # the corruptions do bite


def test_fuzz_eqvio(tmp_path):
    lines = default_eqvio_path().read_bytes().split(b"\n")
    # meta + first 300 IMU rows + the first 3 frames' features, in file order
    head = [ln for ln in lines if not ln.startswith((b"imu", b"vision"))]
    imu = [ln for ln in lines if ln.startswith(b"imu")][:300]
    vis = [ln for ln in lines if ln.startswith(b"vision_feature")][:40]
    clean = b"\n".join([ln for ln in head if ln] + imu + vis) + b"\n"
    p = tmp_path / "eqvio.csv"
    p.write_bytes(clean)
    base = load_eqvio(p, groundtruth=False)
    assert len(base.imu) == 300
    r = np.random.default_rng(21)
    errors = 0
    for case in range(80):
        p.write_bytes(_corrupt(clean, r))
        try:
            with deadline(10.0, f"eqvio case {case}"):
                seq = load_eqvio(p, groundtruth=False)
        except RsvioError:
            errors += 1
            continue
        text = p.read_bytes().split(b"\n")
        assert len(seq.imu) == sum(1 for ln in text if ln.startswith(b"imu,"))
        assert sum(len(f) for f in seq.features) == sum(1 for ln in text if ln.startswith(b"vision_feature,"))
    assert errors >= 20


def test_huge_exponent_time(tmp_path):
    """Found by the eqvio fuzz (seed 5): ``1e999999999`` overflowed decimal.Decimal."""
    root = write_zju(tmp_path / "A2")
    f = root / "imu" / "data.csv"
    _edit_line(f, 3, "1e999999999" + _line(f, 3)[_line(f, 3).index(","):])
    with pytest.raises(InputError, match=r"imu/data.csv:3: time '1e999999999' s does not fit int64"):
        load_zju(root)


@pytest.mark.parametrize("name", ["tum_rsvi", "sensetime", "whu_rsvi", "euroc"])
def test_fuzz_configs(tmp_path, name):
    """Random corruptions of each dataset config: load_config raises only the package's errors
    (found 4 ValueError/TypeError leaks before the numbers were checked one by one)."""
    from gtsam_rsvio.datasets.config import config_path, load_config

    clean = config_path(name).read_bytes()
    r = np.random.default_rng(3)
    errors = 0
    for case in range(80):
        p = tmp_path / "c.yaml"
        p.write_bytes(_corrupt(clean, r))
        try:
            with deadline(10.0, f"config case {case}"):
                load_config(p)
        except RsvioError:
            errors += 1
    assert errors >= 10


def test_fuzz_whu_layouts(tmp_path):
    """Random WHU maps (column indices, field counts, delimiters, units, quaternion orders, file
    names) on a valid folder: a result or the package's own error, never IndexError & co."""
    from gtsam_rsvio.datasets.whu import WhuLayout, load_whu

    root = write_whu(tmp_path / "w")
    r = np.random.default_rng(41)
    choices = {"delimiter": [",", " ", "whitespace", "", ";", "\t"],
               "imu_time_unit": ["s", "ns", "ms", "us", "h"], "groundtruth_quat_order": ["xyzw", "wxyz", "q"],
               "imu_file": ["imu.csv", "images.csv", "nope.csv", "images"], "image_dir": ["images", ".", "x"],
               "image_list_file": ["images.csv", "imu.csv", "groundtruth.csv"],
               "groundtruth_file": ["groundtruth.csv", "", "imu.csv"], "calibration_file": ["", "imu.csv", "x.yaml"]}
    int_keys = [f for f in WhuLayout.__dataclass_fields__ if f.endswith(("_col", "_n_fields"))]
    col_keys = [f for f in WhuLayout.__dataclass_fields__ if f.endswith("_cols")]
    errors = 0
    for case in range(150):
        d = {}
        for k in r.choice(sorted(choices) + int_keys + col_keys, size=int(r.integers(1, 4)), replace=False):
            if k in choices:
                d[k] = choices[k][int(r.integers(0, len(choices[k])))]
            elif k in int_keys:
                d[k] = int(r.integers(-1, 9))
            else:
                n = 4 if "quat" in k else 3
                d[k] = [int(c) for c in r.integers(-1, 9, int(r.integers(n - 1, n + 2)))]
        try:
            with deadline(10.0, f"layout {d}"):
                seq = load_whu(root, d)
        except RsvioError:
            errors += 1
        else:
            assert np.all(np.diff(seq.imu.t_ns) > 0) and len(seq.images) == 3
    assert errors >= 30


# ----------------------------------------------------------------------------------------
# audit of issue #5: cases that escaped as raw exceptions or lacked the line

def test_whu_layout_bad_delimiter_and_columns(tmp_path):
    """An empty delimiter crashed str.split (ValueError); a name column beyond the field count
    crashed with IndexError. Both are now ConfigErrors of the layout."""
    from gtsam_rsvio.datasets.whu import WhuLayout, load_whu

    root = write_whu(tmp_path / "w")
    with pytest.raises(ConfigError, match="delimiter"):
        load_whu(root, {"delimiter": ""})
    with pytest.raises(ConfigError, match="image_name_col = 4"):
        load_whu(root, {"image_name_col": 4})
    with pytest.raises(ConfigError, match="image_time_col"):
        WhuLayout(image_time_col=2, image_n_fields=2)


def test_feature_time_not_a_frame_names_the_line(tmp_path):
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    f = root / "mav0" / "features" / "data.csv"
    lines = f.read_text().splitlines()
    t_half = int(lines[1].split(",")[0]) + 25_000_000               # between frames 0 and 1
    lines.insert(6, f"{t_half},0,10.0,8.0")
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=rf"features/data.csv:7: feature timestamp {t_half} is not a frame time"):
        load_euroc(root)


@pytest.mark.parametrize("u, v", [("1e30", "8.0"), ("-5000", "8.0"), ("10.0", "480")])
def test_feature_pixel_outside_the_image_names_the_line(tmp_path, u, v):
    """A raw pixel far outside the 64x48 image is corrupt data, not an observation (before: it
    was kept, with NaN xy_norm and only a count)."""
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    f = root / "mav0" / "features" / "data.csv"
    t, fid, _, _ = _line(f, 4).split(",")
    _edit_line(f, 4, f"{t},{fid},{u},{v}")
    with pytest.raises(InputError, match=r"features/data.csv:4: pixel .* outside the 64x48 image"):
        load_euroc(root)


def test_groundtruth_column_count_and_header_only_name_file_and_line(euroc):
    g = euroc / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    good = g.read_text()
    _edit_line(g, 2, _line(g, 2) + ",1.0")
    with pytest.raises(InputError, match=r"state_groundtruth_estimate0/data.csv:2: ground truth must have 8 or 17 "
                                         r"columns, found 18"):
        load_euroc(euroc)
    g.write_text(good.splitlines()[0] + "\n")
    with pytest.raises(InputError, match=r"state_groundtruth_estimate0/data.csv: no data lines"):
        load_euroc(euroc)


def test_partially_missing_images_of_a_feature_sequence_name_the_line(tmp_path):
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    victim = sorted((root / "mav0" / "cam0" / "data").glob("*.png"))[2]
    victim.unlink()
    with pytest.raises(InputError, match=rf"cam0/data.csv:4: image .*{victim.name} is missing"):
        load_euroc(root)


@pytest.mark.parametrize("old, new, match", [
    # found by the fuzz test (seed 1000): a key with no value crashed with TypeError
    ("line_delay: 2.9e-05", "line_delay:", r"camchain.yaml: key 'cam0.line_delay' has no value"),
    # ``none`` with non-zero coefficients silently dropped the distortion
    ("distortion_model: equidistant", "distortion_model: none",
     r"camchain.yaml: distortion model 'none' with non-zero coefficients"),
])
def test_camchain_corruptions_name_the_file(tmp_path, old, new, match):
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    c = root / "camchain.yaml"
    assert old in c.read_text()
    c.write_text(c.read_text().replace(old, new))
    with pytest.raises(InputError, match=match):
        load_euroc(root)


def test_camchain_two_disagreeing_extrinsics(tmp_path):
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    c = root / "camchain.yaml"
    c.write_text(c.read_text().replace("  camera_model:", "  T_imu_cam: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], "
                                                          "[0, 0, 0, 1]]\n  camera_model:"))
    with pytest.raises(InputError, match=r"camchain.yaml: cam0.T_cam_imu and cam0.T_imu_cam disagree"):
        load_euroc(root)


def test_zju_non_positive_rates_and_focal_length(tmp_path):
    """Before: a negative camera frequency or focal length was accepted; an IMU frequency of 0 was
    a ConfigError that did not name the file."""
    root = write_zju(tmp_path / "A0")
    cy, iy = root / "camera" / "sensor.yaml", root / "imu" / "sensor.yaml"
    cam_good, imu_good = cy.read_text(), iy.read_text()
    cy.write_text(cam_good.replace("frequency: 30", "frequency: -30"))
    with pytest.raises(InputError, match=r"camera/sensor.yaml: frequency = -30.0 must be positive"):
        load_zju(root)
    cy.write_text(cam_good.replace("camera: [49.30167", "camera: [-49.30167"))
    with pytest.raises(InputError, match=r"camera/sensor.yaml: focal lengths"):
        load_zju(root)
    cy.write_text(cam_good)
    iy.write_text(imu_good.replace("frequency: 400", "frequency: 0"))
    with pytest.raises(InputError, match=r"imu/sensor.yaml: frequency = 0.0 must be positive"):
        load_zju(root)


def test_config_bad_values_name_the_file(tmp_path):
    from gtsam_rsvio.datasets.config import config_path, load_config

    tum = config_path("tum_rsvi").read_text()
    p = tmp_path / "c.yaml"
    for old, new, match in [("model: equidistant", "model: orthographic", "unknown camera model"),
                            ("rate_hz: 20.0", "rate_hz: -20.0", "camera.rate_hz = -20.0 must be positive"),
                            ("intrinsics_px: [739.1654756101043", "intrinsics_px: [-739.1654756101043", "focal"),
                            ("rate_hz: 200.0", "rate_hz: 0.0", "imu.rate_hz = 0.0 must be positive")]:
        p.write_text(tum.replace(old, new))
        with pytest.raises(ConfigError, match=rf"c.yaml: .*{match}"):
            load_config(p)
    whu = config_path("whu_rsvi").read_text()
    p.write_text(whu.replace("imu_time_col: 0", "imu_time_col: x"))
    with pytest.raises(ConfigError, match=r"c.yaml: layout: WhuLayout.imu_time_col = 'x'"):   # at load, not later
        load_config(p)


def test_iter_features_of_an_image_sequence_is_ours(euroc):
    seq = load_euroc(euroc)
    with pytest.raises(InputError, match="no feature tracks"):
        seq.iter_features()


def test_utf8_bom_on_the_first_line(euroc):
    """A csv saved with a byte-order mark (spreadsheet tools) reads like one without."""
    f = imu_csv(euroc)
    f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    assert len(load_euroc(euroc).imu) == 40


def _eqvio_small(tmp_path) -> Path:
    lines = default_eqvio_path().read_bytes().split(b"\n")
    head = [ln for ln in lines if ln and not ln.startswith((b"imu", b"vision"))]
    imu = [ln for ln in lines if ln.startswith(b"imu")][:50]
    vis = [ln for ln in lines if ln.startswith(b"vision_feature")][:20]
    p = tmp_path / "eqvio.csv"
    p.write_bytes(b"\n".join(head + imu + vis) + b"\n")
    return p


def test_eqvio_meta_errors_name_the_line(tmp_path):
    """Bad meta values named only the file; a repeated key silently replaced the first; a
    negative focal length was accepted."""
    p = _eqvio_small(tmp_path)
    text = p.read_text().splitlines()
    ln = next(i for i, t in enumerate(text, 1) if ",camera_fx," in t)
    good = text[ln - 1]
    for new, match in [(good.rsplit(",", 1)[0] + ",abc", rf"eqvio.csv:{ln}: camera_fx 'abc' is not a number"),
                       (good.rsplit(",", 1)[0] + ",-458.654", rf"eqvio.csv:{ln}: camera_fx = -458.654 must be positive")]:
        text[ln - 1] = new
        p.write_text("\n".join(text) + "\n")
        with pytest.raises(InputError, match=match):
            load_eqvio(p, groundtruth=False)
    text[ln - 1] = good
    text.insert(ln, good)
    p.write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match=rf"eqvio.csv:{ln + 1}: meta key 'camera_fx' repeated \(first on line {ln}\)"):
        load_eqvio(p, groundtruth=False)


def test_euroc_camera_rate_must_be_positive(euroc):
    y = euroc / "mav0" / "cam0" / "sensor.yaml"
    y.write_text(y.read_text().replace("rate_hz: 20", "rate_hz: -20"))
    with pytest.raises(InputError, match=r"cam0/sensor.yaml: rate_hz = -20.0 must be positive"):
        load_euroc(euroc)
