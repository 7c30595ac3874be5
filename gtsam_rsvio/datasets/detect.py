"""``--format auto``: recognise a dataset layout, and one entry point for every loader.

Rules, first match wins (``path`` is a file or a folder):

=================  ==================================================================
``rosbag``         a file whose first bytes are ``#ROSBAG V2.0``
``eqvio``          a file whose first line is the eqvio_processed header (``row_type,t_abs,...``)
``sim``            an ASL folder (``mav0/`` or the folder holding it) with ``mav0/features/data.csv``
``dso``            a ``dso`` folder (or one holding ``dso/`` and no ``mav0/``) with ``imu.txt`` and a
                   ``camN/times.txt`` (TUM-VI / TUM-RSVI exports)
``tum-rsvi``       an ASL folder with ``cam1`` and ``mocap0`` but no ``state_groundtruth_estimate0``,
                   or named ``dataset-seqN``
``euroc``          any other ASL folder
``zju``            a folder with ``camera/`` and ``imu/`` sub-folders
``whu``            a folder with the WHU layout's IMU and image-list files (defaults ``imu.csv``
                   and ``images.csv``; ``whu_layout``, e.g. a config's ``layout`` section, renames them)
=================  ==================================================================

:func:`load_sequence` detects with the ``layout`` of its config, so a WHU config that renames
the files is recognised by ``--format auto`` too.
"""

from __future__ import annotations

import re
from pathlib import Path

from gtsam_rsvio.datasets.sequence import Sequence
from gtsam_rsvio.errors import InputError

FORMATS = ("euroc", "tum-rsvi", "sim", "eqvio", "zju", "whu", "rosbag", "dso")


def detect_format(path, whu_layout=None) -> str:
    """The layout name of ``path`` (see the module table); :class:`InputError` if none fits.

    ``whu_layout``: a :class:`~gtsam_rsvio.datasets.whu.WhuLayout` or its dict, whose file names
    are looked for instead of the defaults."""
    from gtsam_rsvio.datasets.whu import WhuLayout

    p = Path(path)
    if not p.exists():
        raise InputError("path does not exist", p)
    if p.is_file():
        with open(p, "rb") as fh:
            head = fh.read(256)
        if head.startswith(b"#ROSBAG V2.0"):
            return "rosbag"
        if head.startswith(b"row_type,t_abs,t_rel,"):
            return "eqvio"
        raise InputError("file is neither a ROS1 bag nor an eqvio_processed csv", p)
    from gtsam_rsvio.datasets.dso import is_dso

    if is_dso(p):
        return "dso"
    mav0 = p if p.name == "mav0" else p / "mav0"
    if mav0.is_dir():
        top = mav0.parent
        if (mav0 / "features" / "data.csv").is_file():
            return "sim"
        if re.fullmatch(r"dataset-seq\d+", top.name) or (
                (mav0 / "cam1").is_dir() and (mav0 / "mocap0").is_dir()
                and not (mav0 / "state_groundtruth_estimate0").is_dir()):
            return "tum-rsvi"
        return "euroc"
    if (p / "camera").is_dir() and (p / "imu").is_dir():
        return "zju"
    lay = whu_layout if isinstance(whu_layout, WhuLayout) else WhuLayout.from_dict(whu_layout or {})
    if (p / lay.imu_file).is_file() and (p / lay.image_list_file).is_file():
        return "whu"
    if p.is_dir() and not any(p.iterdir()):
        raise InputError("folder is empty", p)
    raise InputError(f"no known dataset layout here (looked for mav0/, dso/, camera/+imu/, {lay.imu_file}+"
                     f"{lay.image_list_file}, a .bag or an eqvio csv)", p)


def load_sequence(path, format: str = "auto", config=None, *, camchain=None, imu_yaml=None, camera=None,
                  **kwargs) -> Sequence:
    """Load ``path`` with the loader of ``format`` (``auto``: :func:`detect_format`).

    ``config``: a :class:`~gtsam_rsvio.datasets.config.DatasetConfig`, a path or a config name
    (``"tum_rsvi"``); its calibration and IMU noise, where it gives them, override the dataset's
    own files (the user asked for them: e.g. noise densities inflated for a vibrating platform),
    and fill what those files do not give; its ``layout`` drives the WHU loader and its ``dataset`` section
    the camera / topics. Other keyword arguments go to the loader.

    ``camchain`` / ``imu_yaml``: Kalibr files (:mod:`~gtsam_rsvio.datasets.kalibr`) that override
    both the dataset's files and the config's ``camera`` / ``imu`` sections. ``camera``: the
    camera by name (``cam1``) or, with a camchain, by its ``rostopic``; without it the config's
    ``dataset.camera``, else (with a camchain) its only entry, else the layout's default. With a
    camchain, an ASL folder merges it over ``camN/sensor.yaml`` (``load_euroc(camchain=)``); every
    other layout takes the entry whole, the frame rate from the median frame interval, and a bag's
    image topic from the entry's ``rostopic`` unless the config names one.
    """
    from gtsam_rsvio.datasets.config import DatasetConfig, load_config

    if config is not None and not isinstance(config, DatasetConfig):
        config = load_config(config)
    fmt = detect_format(path, config.layout if config is not None else None) if format == "auto" else format
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})", path)
    ds = config.dataset if config is not None else {}
    cam_name = camera if camera is not None else ds.get("camera")
    if camchain is not None:
        from gtsam_rsvio.datasets.kalibr import camchain_entries, camchain_path, select_camera

        camchain = camchain_path(camchain)
        cam_name = select_camera(camchain, cam_name, kwargs.get("image_topic", ds.get("image_topic")))
        if fmt == "rosbag" and "image_topic" not in kwargs and "image_topic" not in ds:
            topic = camchain_entries(camchain)[cam_name]
            if topic:
                kwargs["image_topic"] = topic
    if fmt in ("euroc", "tum-rsvi", "sim"):
        from gtsam_rsvio.datasets.euroc import load_euroc

        cam = cam_name or ("cam1" if fmt == "tum-rsvi" else "cam0")
        seq = load_euroc(path, camera=cam, camchain=camchain, **kwargs)
        seq.extras["format"] = fmt
    elif fmt == "dso":
        from gtsam_rsvio.datasets.dso import load_dso

        seq = load_dso(path, cam_name, **kwargs)
    elif fmt == "eqvio":
        from gtsam_rsvio.datasets.eqvio import load_eqvio

        kwargs.pop("on_missing_image", None)     # no image files to miss
        seq = load_eqvio(path, **kwargs)
    elif fmt == "zju":
        from gtsam_rsvio.datasets.zju import load_zju

        seq = load_zju(path, **kwargs)
    elif fmt == "whu":
        from gtsam_rsvio.datasets.whu import load_whu

        seq = load_whu(path, kwargs.pop("layout", config.layout if config is not None else None), **kwargs)
    else:
        from gtsam_rsvio.datasets.rosbag import load_rosbag

        for k in ("image_topic", "imu_topic", "groundtruth_topic"):
            if k in ds and k not in kwargs:
                kwargs[k] = ds[k]
        kwargs.pop("on_missing_image", None)     # images are inside the bag
        seq = load_rosbag(path, **kwargs)
    if config is not None:
        if config.calibration is not None and camchain is None:
            seq.calibration = config.calibration
        if config.imu_noise is not None and imu_yaml is None:
            seq.imu_noise = config.imu_noise
        if "gravity_m_s2" not in kwargs:
            seq.gravity_m_s2 = config.gravity_m_s2
        seq.extras["config"] = config.path
    _apply_kalibr(seq, fmt, camchain, cam_name, imu_yaml)
    return seq


def _apply_kalibr(seq: Sequence, fmt: str, camchain, cam_name, imu_yaml) -> None:
    """The ``camchain`` / ``imu_yaml`` overrides of :func:`load_sequence` (ASL folders have merged
    the camchain already)."""
    if camchain is not None:
        seq.extras["camchain"] = str(camchain)
        seq.extras["camera"] = cam_name
        if fmt not in ("euroc", "tum-rsvi", "sim"):
            from gtsam_rsvio.datasets.euroc import camchain_calibration
            from gtsam_rsvio.datasets.kalibr import frame_rate_hz

            seq.calibration = camchain_calibration(camchain, cam_name, rate_hz=frame_rate_hz(seq.frame_times_ns()))
    if imu_yaml is not None:
        from gtsam_rsvio.datasets.kalibr import check_imu_rate, read_kalibr_imu

        seq.imu_noise = read_kalibr_imu(imu_yaml)
        check_imu_rate(seq.imu_noise, seq.imu.t_ns, imu_yaml)
        seq.extras["imu_yaml"] = str(imu_yaml)
