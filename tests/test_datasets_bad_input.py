"""Bad input: each case names the file and the line (InputError), or is a documented, counted
skip; plus a seeded fuzz test over random corruptions of valid files of every layout."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from gtsam_rsvio.datasets import detect_format, load_sequence
from gtsam_rsvio.datasets.eqvio import default_eqvio_path, load_eqvio
from gtsam_rsvio.datasets.euroc import load_euroc
from gtsam_rsvio.datasets.zju import load_zju
from gtsam_rsvio.errors import InputError, RsvioError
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
        t0 = time.perf_counter()
        try:
            seq = load_sequence(work, format={"sim": "euroc"}.get(fmt, fmt),
                                config="whu_rsvi" if fmt == "whu" else None)
        except RsvioError:
            outcomes["error"] += 1
        else:
            outcomes["ok"] += 1
            _check_complete(seq, work, "euroc" if fmt == "sim" else fmt)
        assert time.perf_counter() - t0 < 5.0, f"case {case} on {victim} took too long"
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
            seq = load_eqvio(p, groundtruth=False)
        except RsvioError:
            errors += 1
            continue
        text = p.read_bytes().split(b"\n")
        assert len(seq.imu) == sum(1 for ln in text if ln.startswith(b"imu,"))
        assert sum(len(f) for f in seq.features) == sum(1 for ln in text if ln.startswith(b"vision_feature,"))
    assert errors >= 20


def test_camchain_key_without_value(tmp_path):
    """Found by the fuzz test (seed 1000): ``line_delay:`` with no value crashed with TypeError."""
    root = write_euroc(tmp_path / "s", camchain=True, features=True)
    c = root / "camchain.yaml"
    c.write_text(c.read_text().replace("line_delay: 2.9e-05", "line_delay:"))
    with pytest.raises(InputError, match=r"camchain.yaml: key 'cam0.line_delay' has no value"):
        load_euroc(root)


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
    from gtsam_rsvio.datasets.config import CONFIG_DIR, load_config

    clean = (CONFIG_DIR / f"{name}.yaml").read_bytes()
    r = np.random.default_rng(3)
    errors = 0
    for case in range(80):
        p = tmp_path / "c.yaml"
        p.write_bytes(_corrupt(clean, r))
        try:
            load_config(p)
        except RsvioError:
            errors += 1
    assert errors >= 10
