"""Pieces shared by the loaders: image lists, feature-track tables, ground-truth tables,
and the ``skipped`` counter that documents every record a loader drops on purpose."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import CameraModel
from gtsam_rsvio.datasets._io import iter_records, normalize_quats_wxyz, parse_ns, parse_time_ns, read_time_table
from gtsam_rsvio.datasets.sequence import FrameObservations, GroundTruth, ImageFrame, ImuSamples
from gtsam_rsvio.errors import InputError

log = logging.getLogger(__name__)

MISSING_IMAGE_POLICIES = ("error", "skip")
#: how far outside the image [px] a feature's raw pixel may lie (sub-pixel trackers at the border)
PIXEL_MARGIN_PX = 2.0


def read_image_list(csv_path, image_dir, *, time_unit: str = "ns", on_missing_image: str = "error",
                    skipped: Counter | None = None, check_files: bool = True, delimiter: str | None = ",",
                    time_col: int = 0, name_col: int = 1, n_fields: int = 2) -> list[ImageFrame]:
    """``t,filename`` lines -> :class:`ImageFrame` list (files are only stat-ed, never read).

    ``on_missing_image``: ``"error"`` (default) raises naming the csv line; ``"skip"`` drops the
    frame and counts it in ``skipped["missing_image"]`` (reported in ``Sequence.extras``).
    """
    if on_missing_image not in MISSING_IMAGE_POLICIES:
        raise ValueError(f"on_missing_image must be one of {MISSING_IMAGE_POLICIES}")
    image_dir = Path(image_dir)
    frames: list[ImageFrame] = []
    last = None
    for ln, f in iter_records(csv_path, delimiter):
        if len(f) != n_fields:
            raise InputError(f"expected {n_fields} columns (timestamp, filename), found {len(f)}", csv_path, ln)
        t = parse_time_ns(f[time_col], time_unit, csv_path, ln)
        if last is not None and t <= last:
            what = "duplicate timestamp" if t == last else "timestamp earlier than the previous line's"
            raise InputError(f"{what} {f[time_col]}", csv_path, ln)
        last = t
        if not f[name_col]:
            raise InputError("empty filename", csv_path, ln)
        p = image_dir / f[name_col]
        if check_files and not p.is_file():
            if on_missing_image == "error":
                raise InputError(f"image {p} is missing", csv_path, ln)
            if skipped is not None:
                skipped["missing_image"] += 1
            log.warning("%s:%d: image %s missing, frame skipped", csv_path, ln, p)
            continue
        frames.append(ImageFrame(t_ns=t, path=p))
    if not frames:
        raise InputError("no images listed (empty camera folder?)", csv_path)
    return frames


def read_imu(csv_path, *, time_unit: str = "ns") -> ImuSamples:
    """``t, wx, wy, wz [rad/s], ax, ay, az [m/s^2]`` (EuRoC and ZJU column order)."""
    t, v, _ = read_time_table(csv_path, 6, time_unit=time_unit)
    if len(t) < 2:
        raise InputError("fewer than 2 IMU samples", csv_path)
    return ImuSamples(t_ns=t, gyro_rad_s=v[:, 0:3].copy(), acc_m_s2=v[:, 3:6].copy())


def read_groundtruth_euroc(csv_path) -> GroundTruth:
    """EuRoC ``state_groundtruth_estimate0/data.csv`` (17 columns: t [ns], p xyz [m], q wxyz,
    v xyz [m/s], b_w xyz [rad/s], b_a xyz [m/s^2]) or ``mocap0/data.csv`` (8 columns: t, p, q wxyz).
    The column count of the first data line decides which; any other count is an error naming
    the line."""
    n = first = None
    for first, f in iter_records(csv_path):
        n = len(f)
        break
    if n is None:
        raise InputError("no data lines", csv_path)
    if n not in (8, 17):
        raise InputError(f"ground truth must have 8 or 17 columns, found {n}", csv_path, first)
    t, v, lines = read_time_table(csv_path, n - 1)
    q = normalize_quats_wxyz(v[:, 3:7], lines, csv_path)
    if n == 17:
        return GroundTruth(t_ns=t, p_W_B=v[:, 0:3].copy(), q_W_B_wxyz=q, v_W_B=v[:, 7:10].copy(),
                           bias_gyro_rad_s=v[:, 10:13].copy(), bias_acc_m_s2=v[:, 13:16].copy())
    return GroundTruth(t_ns=t, p_W_B=v[:, 0:3].copy(), q_W_B_wxyz=q)


def read_feature_tracks(csv_path, camera: CameraModel, frame_times_ns: np.ndarray | None = None,
                        skipped: Counter | None = None) -> list[FrameObservations]:
    """Simulator feature tracks: ``#timestamp [ns],feature_id,u [px],v [px]``, raw distorted
    pixels, sorted by time then by id (a repeated (time, id) pair is an error).

    ``frame_times_ns``: the camera's frame list; every feature time must be one of them (else an
    error naming the line), and a frame without features yields an empty
    :class:`FrameObservations`. Without it, the frames are the distinct feature times. A pixel
    more than :data:`PIXEL_MARGIN_PX` outside the ``width x height`` image is an error naming the
    line (corrupt data, not an observation). ``xy_norm`` comes from ``camera.undistort``; a pixel
    whose undistortion fails keeps NaN there, is counted in ``skipped["undistort_failed"]`` and
    logged.
    """
    ts: list[int] = []
    ids: list[int] = []
    uv: list[tuple[float, float]] = []
    lines: list[int] = []
    from gtsam_rsvio.datasets._io import parse_float

    lo = -0.5 - PIXEL_MARGIN_PX
    hi_u, hi_v = camera.width - 0.5 + PIXEL_MARGIN_PX, camera.height - 0.5 + PIXEL_MARGIN_PX
    for ln, f in iter_records(csv_path):
        if len(f) != 4:
            raise InputError(f"expected 4 columns (timestamp, feature_id, u, v), found {len(f)}", csv_path, ln)
        t = parse_ns(f[0], csv_path, ln)
        try:
            fid = int(f[1])
        except ValueError:
            raise InputError(f"feature id {f[1]!r} is not an integer", csv_path, ln) from None
        if fid < 0:
            raise InputError(f"feature id {fid} is negative", csv_path, ln)
        u = parse_float(f[2], csv_path, ln, "u [px]")
        v = parse_float(f[3], csv_path, ln, "v [px]")
        if not (lo <= u <= hi_u and lo <= v <= hi_v):
            raise InputError(f"pixel ({f[2]}, {f[3]}) is outside the {camera.width}x{camera.height} image "
                             f"(by more than {PIXEL_MARGIN_PX} px)", csv_path, ln)
        if ts:
            if t < ts[-1]:
                raise InputError("timestamp earlier than the previous line's (must be sorted by time)", csv_path, ln)
            if t == ts[-1] and fid <= ids[-1]:
                what = "duplicate feature id" if fid == ids[-1] else "feature ids not increasing within a frame"
                raise InputError(f"{what} {fid} at timestamp {t}", csv_path, ln)
        ts.append(t)
        ids.append(fid)
        uv.append((u, v))
        lines.append(ln)
    t_arr = np.array(ts, dtype=np.int64)
    id_arr = np.array(ids, dtype=np.int64)
    uv_arr = np.array(uv, dtype=np.float64).reshape(-1, 2)
    if frame_times_ns is None:
        if t_arr.size == 0:
            raise InputError("no feature lines", csv_path)
        frame_times_ns = np.unique(t_arr)
    frame_times_ns = np.asarray(frame_times_ns, dtype=np.int64)
    unknown = ~np.isin(t_arr, frame_times_ns)
    if unknown.any():
        k = int(np.flatnonzero(unknown)[0])
        raise InputError(f"feature timestamp {t_arr[k]} is not a frame time of the camera", csv_path, lines[k])
    xy = camera.undistort(uv_arr) if uv_arr.size else uv_arr.copy()
    n_bad = int((~np.isfinite(xy).all(axis=1)).sum())
    if n_bad:
        log.warning("%s: %d observations do not undistort (xy_norm NaN), first at line %d", csv_path, n_bad,
                    lines[int(np.flatnonzero(~np.isfinite(xy).all(axis=1))[0])])
        if skipped is not None:
            skipped["undistort_failed"] += n_bad
    bounds = np.searchsorted(t_arr, frame_times_ns, side="left")
    ends = np.searchsorted(t_arr, frame_times_ns, side="right")
    return [FrameObservations(t_ns=int(tf), feature_ids=id_arr[a:b].copy(), uv_raw=uv_arr[a:b].copy(),
                              xy_norm=xy[a:b].copy())
            for tf, a, b in zip(frame_times_ns, bounds, ends)]


def write_feature_tracks(csv_path, observations) -> int:
    """Write observations in the feature-track layout :func:`read_feature_tracks` reads
    (``#timestamp [ns],feature_id,u [px],v [px]``, raw pixels with 9 decimals, sorted by time
    then id), e.g. to keep the front end's tracks of an image sequence. Returns the line count."""
    from pathlib import Path

    path = Path(csv_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    last_t = None
    with open(path, "w") as fh:
        fh.write("#timestamp [ns],feature_id,u [px],v [px]\n")
        for ob in observations:
            if last_t is not None and ob.t_ns <= last_t:
                raise ValueError(f"frame times must increase ({ob.t_ns} after {last_t})")
            last_t = ob.t_ns
            order = np.argsort(ob.feature_ids, kind="stable")
            for i in order:
                u, v = ob.uv_raw[i]
                fh.write(f"{ob.t_ns},{int(ob.feature_ids[i])},{u:.9f},{v:.9f}\n")
                n += 1
    return n
