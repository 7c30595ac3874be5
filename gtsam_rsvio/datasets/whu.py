"""WHU-RSVI loader (Cao, Ling, Xiao, IEEE Access 2020) with a configurable file and column map.

The dataset's real layout is not known to this project, so nothing is hard-wired: a
:class:`WhuLayout` names every file and every column (0-based field indices), the delimiter,
the time unit and the quaternion order. ``configs/whu_rsvi.yaml`` holds the default map in its
``layout:`` section; edit it (or pass a dict/``WhuLayout``) once the real files are at hand.

Default map (all paths relative to the sequence folder)::

    imu.csv         t, wx, wy, wz [rad/s], ax, ay, az [m/s^2]          time in s (decimal)
    images.csv      t, filename       (file under images/)             time in s (decimal)
    images/*.png    rolling-shutter frames, read lazily
    groundtruth.csv t, px, py, pz [m], qx, qy, qz, qw                  (optional)
    (calibration_file)  a Kalibr camchain, entry ``calibration_camera``  (optional, off by default)

Every record goes through the same strict readers as the other loaders (bad lines raise
:class:`~gtsam_rsvio.errors.InputError` naming file and line); an impossible map (an empty
delimiter, a column beyond the line's field count) is a :class:`~gtsam_rsvio.errors.ConfigError`.
Calibration: with ``calibration_file`` set, read from that Kalibr camchain (``T_cam_imu`` or
``T_imu_cam``, intrinsics, distortion, ``line_delay``, ``timeshift_cam_imu``; camera rate from
the image times); else pass ``calibration`` (a config's ``camera`` section,
``gtsam_rsvio.datasets.config``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets._io import TIME_UNITS, normalize_quats_wxyz, read_time_table
from gtsam_rsvio.datasets.common import read_image_list
from gtsam_rsvio.datasets.sequence import CameraCalibration, GroundTruth, ImuNoise, ImuSamples, Sequence
from gtsam_rsvio.errors import ConfigError


@dataclass(frozen=True)
class WhuLayout:
    """File and column map of a WHU-RSVI sequence (column indices are 0-based fields)."""

    delimiter: str = ","                 # ",", "\t", ... or "whitespace" (runs of blanks)
    imu_file: str = "imu.csv"
    imu_time_unit: str = "s"             # ns | us | ms | s
    imu_time_col: int = 0
    imu_gyro_cols: tuple = (1, 2, 3)     # rad/s, body frame
    imu_acc_cols: tuple = (4, 5, 6)      # m/s^2, specific force
    image_list_file: str = "images.csv"
    image_dir: str = "images"
    image_time_unit: str = "s"
    image_time_col: int = 0
    image_name_col: int = 1
    image_n_fields: int = 2
    groundtruth_file: str = "groundtruth.csv"   # "" when there is none
    groundtruth_time_unit: str = "s"
    groundtruth_time_col: int = 0
    groundtruth_pos_cols: tuple = (1, 2, 3)     # m
    groundtruth_quat_cols: tuple = (4, 5, 6, 7)
    groundtruth_quat_order: str = "xyzw"        # xyzw | wxyz: order of the columns above
    calibration_file: str = ""                  # Kalibr camchain in the folder; "" = none
    calibration_camera: str = "cam0"            # its entry

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("int", int) and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ConfigError(f"WhuLayout.{f.name} = {v!r}: need a non-negative integer")
            if f.type in ("str", str) and not isinstance(v, str):
                raise ConfigError(f"WhuLayout.{f.name} = {v!r}: need a string")
        for f in ("imu_time_unit", "image_time_unit", "groundtruth_time_unit"):
            if getattr(self, f) not in TIME_UNITS:
                raise ConfigError(f"WhuLayout.{f} = {getattr(self, f)!r}: must be one of {TIME_UNITS}")
        if self.delimiter == "":
            raise ConfigError("WhuLayout.delimiter is empty: give a character (\",\", \"\\t\"), or \"whitespace\"")
        for f in ("image_time_col", "image_name_col"):
            if getattr(self, f) >= self.image_n_fields:
                raise ConfigError(f"WhuLayout.{f} = {getattr(self, f)} is beyond image_n_fields = "
                                  f"{self.image_n_fields} (0-based field indices)")
        if self.image_time_col == self.image_name_col:
            raise ConfigError(f"WhuLayout.image_time_col and image_name_col are both {self.image_name_col}")
        if self.groundtruth_quat_order not in ("xyzw", "wxyz"):
            raise ConfigError(f"WhuLayout.groundtruth_quat_order = {self.groundtruth_quat_order!r}")
        for f, n in (("imu_gyro_cols", 3), ("imu_acc_cols", 3), ("groundtruth_pos_cols", 3), ("groundtruth_quat_cols", 4)):
            v = getattr(self, f)
            v = tuple(v) if isinstance(v, (list, tuple)) else (v,)
            if len(v) != n or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in v):
                raise ConfigError(f"WhuLayout.{f} = {v!r}: need {n} non-negative field indices")
            object.__setattr__(self, f, v)

    @classmethod
    def from_dict(cls, d: dict) -> "WhuLayout":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown WHU layout keys {sorted(unknown)} (known: {sorted(known)})")
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
        except TypeError as err:
            raise ConfigError(f"WHU layout: {err}") from None

    @property
    def _delim(self):
        return None if self.delimiter == "whitespace" else self.delimiter


def load_whu(root, layout: WhuLayout | dict | None = None, *, calibration: CameraCalibration | None = None,
             imu_noise: ImuNoise | None = None, on_missing_image: str = "error", name: str | None = None,
             gravity_m_s2: float = 9.81) -> Sequence:
    """Load a WHU-RSVI sequence folder through ``layout`` (defaults: see the module docstring)."""
    root = Path(root)
    lay = layout if isinstance(layout, WhuLayout) else WhuLayout.from_dict(layout or {})
    skipped: Counter = Counter()
    imu_cols = list(lay.imu_gyro_cols) + list(lay.imu_acc_cols)
    n_imu = max(imu_cols + [lay.imu_time_col]) + 1
    t, v, _ = read_time_table(root / lay.imu_file, 6, time_unit=lay.imu_time_unit, delimiter=lay._delim,
                              time_col=lay.imu_time_col, value_cols=imu_cols, n_fields=n_imu, min_fields=True)
    imu = ImuSamples(t_ns=t, gyro_rad_s=v[:, :3].copy(), acc_m_s2=v[:, 3:].copy())
    frames = read_image_list(root / lay.image_list_file, root / lay.image_dir, time_unit=lay.image_time_unit,
                             on_missing_image=on_missing_image, skipped=skipped, delimiter=lay._delim,
                             time_col=lay.image_time_col, name_col=lay.image_name_col, n_fields=lay.image_n_fields)
    gt = None
    if lay.groundtruth_file and (root / lay.groundtruth_file).is_file():
        cols = list(lay.groundtruth_pos_cols) + list(lay.groundtruth_quat_cols)
        gt_path = root / lay.groundtruth_file
        tg, vg, lines = read_time_table(gt_path, 7, time_unit=lay.groundtruth_time_unit, delimiter=lay._delim,
                                        time_col=lay.groundtruth_time_col, value_cols=cols,
                                        n_fields=max(cols + [lay.groundtruth_time_col]) + 1, min_fields=True)
        q = vg[:, 3:7] if lay.groundtruth_quat_order == "wxyz" else vg[:, [6, 3, 4, 5]]
        gt = GroundTruth(t_ns=tg, p_W_B=vg[:, :3].copy(), q_W_B_wxyz=normalize_quats_wxyz(q, lines, gt_path))
    if calibration is None and lay.calibration_file:
        from gtsam_rsvio.datasets.euroc import camchain_calibration

        t_img = np.array([f.t_ns for f in frames], dtype=np.int64)
        rate = 1e9 / float(np.median(np.diff(t_img))) if len(t_img) > 1 else 0.0
        calibration = camchain_calibration(root / lay.calibration_file, lay.calibration_camera, rate_hz=rate)
    return Sequence(name=name or root.name, imu=imu, imu_noise=imu_noise, calibration=calibration, images=frames,
                    groundtruth=gt, gravity_m_s2=gravity_m_s2, source=str(root),
                    extras={"format": "whu", "layout": lay, "skipped": dict(skipped)})
