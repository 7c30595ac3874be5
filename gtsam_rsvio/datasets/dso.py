"""``dso/`` layout of the TUM-VI and TUM-RSVI exports (the folder DSO-style readers take).

Layout (``root`` is the ``dso`` folder itself, or a folder holding ``dso/`` and no ``mav0/``)::

    dso/
      camN/images/<stem>.png|.jpg|.jpeg   8-bit grey (JPEG allowed), read lazily; N = 0, 1
      camN/times.txt      whitespace-separated, ``#`` lines skipped, one row per frame:
                              <stem> [<time_s> [<exposure_ms>]]
                          ``stem``: the image file name without extension; TUM-VI writes the
                          frame's nanosecond stamp there (``1520530308199447626
                          1520530308.199447626 7.9``). The frame time is the stem as int64 ns
                          when it is an integer within 1 ms of ``time_s`` (or the only column);
                          otherwise (a DSO frame id such as ``00042``) ``time_s``, parsed exactly
                          from its decimal text. Exposure [ms] is kept in
                          ``Sequence.extras["exposure_ms"]`` (not used by the estimator). Times
                          must strictly increase; the rate may be uneven.
      camN/camera.txt     DSO geometric calibration (relative intrinsics): not read; the
                          camchain holds the same calibration in pixels
      imu.txt             ``timestamp_ns gx gy gz [rad/s] ax ay az [m/s^2]`` (whitespace or commas)
      camchain.yaml       Kalibr camchain (entries cam0, cam1: T_cam_imu, intrinsics, ...;
                          :func:`~gtsam_rsvio.datasets.euroc.read_kalibr_camchain`); optional when
                          the calibration comes from ``--camchain`` / ``--config``
      imu_config.yaml or imu.yaml   optional Kalibr IMU noise (:func:`~gtsam_rsvio.datasets.kalibr.read_kalibr_imu`)
      gt_imu.csv          optional ground truth ``timestamp_ns, tx, ty, tz, qw, qx, qy, qz`` (IMU pose)

Camera: ``camera`` (``cam0`` / ``cam1``), else the only ``camN`` with a ``times.txt``; several
are an :class:`InputError` listing them (TUM-VI: cam0 and cam1 are both global shutter;
TUM-RSVI: cam1 is the rolling-shutter camera). Every bad line is an :class:`InputError` naming
the file and the line; a listed image with no file is an error or, with
``on_missing_image="skip"``, a skipped frame counted in ``extras["skipped"]["missing_image"]``.
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets._io import iter_records, parse_float, parse_ns, parse_time_ns, read_time_table
from gtsam_rsvio.datasets.common import MISSING_IMAGE_POLICIES, read_groundtruth_euroc
from gtsam_rsvio.datasets.sequence import ImageFrame, ImuSamples, Sequence
from gtsam_rsvio.errors import InputError

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
#: a stem and ``time_s`` this close are the same stamp (the stem is then the exact ns time)
_STEM_AGREES_NS = 1_000_000


def find_dso(root) -> Path:
    """The ``dso`` folder of ``root`` (``root`` itself when named ``dso``)."""
    root = Path(root)
    if root.name == "dso" and root.is_dir():
        return root
    if (root / "dso").is_dir():
        return root / "dso"
    raise InputError("no dso/ folder", root)


def dso_cameras(dso: Path) -> list[str]:
    return sorted(p.name for p in dso.glob("cam*") if (p / "times.txt").is_file())


def is_dso(path) -> bool:
    """``--format auto``: a ``dso`` folder (or a folder holding one and no ``mav0``) with
    ``imu.txt`` and at least one ``camN/times.txt``."""
    p = Path(path)
    d = p if p.name == "dso" else p / "dso"
    if p.name != "dso" and (p / "mav0").is_dir():
        return False
    return d.is_dir() and (d / "imu.txt").is_file() and bool(dso_cameras(d))


def _frame_time_ns(fields: list[str], path, line: int) -> int:
    stem = fields[0]
    if len(fields) == 1:
        return parse_ns(stem, path, line)
    t_s = parse_time_ns(fields[1], "s", path, line)
    if re.fullmatch(r"\d{1,19}", stem) and abs(int(stem) - t_s) <= _STEM_AGREES_NS:
        return int(stem)
    return t_s


def _image_file(images: Path, stem: str) -> Path | None:
    for ext in IMAGE_EXTENSIONS:
        p = images / (stem + ext)
        if p.is_file():
            return p
    return None


def read_times(times_txt, images_dir, *, on_missing_image: str = "error",
               skipped: Counter | None = None) -> tuple[list[ImageFrame], np.ndarray]:
    """``camN/times.txt`` (rows in the module docstring) -> frames and exposures [ms] (NaN where
    not given)."""
    if on_missing_image not in MISSING_IMAGE_POLICIES:
        raise ValueError(f"on_missing_image must be one of {MISSING_IMAGE_POLICIES}")
    frames: list[ImageFrame] = []
    exposure: list[float] = []
    last = None
    for ln, f in iter_records(times_txt, None):
        if not 1 <= len(f) <= 3:
            raise InputError(f"expected 1-3 columns (image stem, time [s], exposure [ms]), found {len(f)}",
                             times_txt, ln)
        t = _frame_time_ns(f, times_txt, ln)
        if last is not None and t <= last:
            what = "duplicate frame time" if t == last else "frame time earlier than the previous line's"
            raise InputError(f"{what} ({t} ns)", times_txt, ln)
        last = t
        exp = parse_float(f[2], times_txt, ln, "exposure [ms]") if len(f) == 3 else float("nan")
        if exp < 0:
            raise InputError(f"exposure {f[2]} ms is negative", times_txt, ln)
        img = _image_file(Path(images_dir), f[0])
        if img is None:
            if on_missing_image == "error":
                raise InputError(f"no image {f[0]}{{{','.join(IMAGE_EXTENSIONS)}}} in {images_dir}", times_txt, ln)
            if skipped is not None:
                skipped["missing_image"] += 1
            log.warning("%s:%d: image %s missing, frame skipped", times_txt, ln, f[0])
            continue
        frames.append(ImageFrame(t_ns=t, path=img))
        exposure.append(exp)
    if not frames:
        raise InputError("no frames listed", times_txt)
    return frames, np.array(exposure)


def read_dso_imu(imu_txt) -> ImuSamples:
    """``imu.txt``: ``timestamp_ns gx gy gz ax ay az`` (whitespace; commas accepted too)."""
    first = next((f[0] for _, f in iter_records(imu_txt, "\n")), "")
    t, v, _ = read_time_table(imu_txt, 6, delimiter="," if "," in first else None)
    if len(t) < 2:
        raise InputError("fewer than 2 IMU samples", imu_txt)
    return ImuSamples(t_ns=t, gyro_rad_s=v[:, 0:3].copy(), acc_m_s2=v[:, 3:6].copy())


def _pick_camera(dso: Path, camera: str | None) -> str:
    cams = dso_cameras(dso)
    if camera is not None:
        if camera not in cams:
            raise InputError(f"no {camera}/times.txt (cameras here: {', '.join(cams) or 'none'})", dso)
        return camera
    if len(cams) == 1:
        return cams[0]
    raise InputError(f"{len(cams)} cameras ({', '.join(cams)}): pick one with --camera (TUM-RSVI's rolling "
                     "shutter camera is cam1)", dso)


def load_dso(root, camera: str | None = None, *, on_missing_image: str = "error", name: str | None = None,
             gravity_m_s2: float = 9.81) -> Sequence:
    """Load a ``dso/`` folder (layout in the module docstring) into a :class:`Sequence`."""
    from gtsam_rsvio.datasets.euroc import camchain_calibration
    from gtsam_rsvio.datasets.kalibr import check_imu_rate, frame_rate_hz, read_kalibr_imu

    dso = find_dso(root)
    cam = _pick_camera(dso, camera)
    skipped: Counter = Counter()
    frames, exposure = read_times(dso / cam / "times.txt", dso / cam / "images", on_missing_image=on_missing_image,
                                  skipped=skipped)
    imu = read_dso_imu(dso / "imu.txt")
    frame_t = np.array([f.t_ns for f in frames], dtype=np.int64)
    calib = None
    if (dso / "camchain.yaml").is_file():
        calib = camchain_calibration(dso / "camchain.yaml", cam, rate_hz=frame_rate_hz(frame_t))
    noise = None
    for nm in ("imu_config.yaml", "imu.yaml"):
        if (dso / nm).is_file():
            noise = read_kalibr_imu(dso / nm)
            check_imu_rate(noise, imu.t_ns, dso / nm)
            break
    gt = read_groundtruth_euroc(dso / "gt_imu.csv") if (dso / "gt_imu.csv").is_file() else None
    top = dso.parent
    return Sequence(name=name or top.name, imu=imu, imu_noise=noise, calibration=calib, images=frames,
                    groundtruth=gt, gravity_m_s2=gravity_m_s2, source=str(dso),
                    extras={"format": "dso", "camera": cam, "skipped": dict(skipped), "exposure_ms": exposure,
                            "camchain": str(dso / "camchain.yaml") if calib is not None else None})
