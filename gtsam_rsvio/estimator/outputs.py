"""Run outputs, written as they are produced so an interrupted run keeps everything so far.

Files in the run folder (``conventions.md``):

- ``keyframes.tum`` / ``frames.tum``: ``t x y z qx qy qz qw``, t in seconds with 9 decimals
  (formatted from int64 ns exactly, never through a float), the IMU (body) pose in world, t on
  the IMU clock: the image stamp plus the camera-IMU offset (``CtrlVio.imu_stamp_ns``, the
  time the pose is of);
- ``line_delay.csv``: ``t_ns,line_delay_us,time_offset_ms``: the window's line delay and the
  camera-IMU time offset it uses (the calibration's, the search's correction and the online
  estimate together; t_imu = t_cam + offset) after the frame; and ``timing.csv``:
  ``t_ns,frontend_ms,optimization_ms,marginalization_ms,iterations,deadline_hit,frontend_wait_ms,lag_ms,rss_mib``,
  t_ns the image stamp (camera clock): the front end's time for the frame, the window's
  (spline, factors and solve) and the marginalization's; the solve's Levenberg-Marquardt
  iterations and whether a real-time deadline cut them (0/1); how long the window waited for
  the front end; the frame's lag behind the camera (``estimator/realtime.py``) and the resident
  memory, MiB, as the frame was written;
- ``events.log``: one line per logged event (re-initialization, failure detection, the end of
  a trajectory segment and why);
- ``segments.csv``: ``t_ns,segment``, one row per pose of ``frames.tum`` (``keyframes.tum``
  rows share those times): the trajectory segment the pose belongs to. A segment starts at each
  (re-)initialization; all segments are in one world frame (yaw and position carried from the
  last healthy state, ``estimator/segments.py``), so one alignment fits the whole file, but a
  segment after a long IMU gap may be offset by the motion the gap hid;
- ``config.json`` (the resolved configuration, written first) and ``summary.json`` (last, with
  ``status``: ``completed``, ``interrupted`` or ``failed``, and its ``reason``).

Every line is flushed whole when written; the two JSON files are replaced atomically; a folder
that is not empty is refused unless ``overwrite`` (an earlier run's files are then removed).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from gtsam_rsvio.errors import OutputError
from gtsam_rsvio.rotations import rot_to_quat_wxyz


def format_time_s(t_ns: int) -> str:
    """int64 ns -> seconds with 9 decimals, exactly (no float rounding)."""
    t_ns = int(t_ns)
    sign = "-" if t_ns < 0 else ""
    t_ns = abs(t_ns)
    return f"{sign}{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}"



def write_tum(path, t_ns, p_W_B, q_W_B_wxyz) -> None:
    """A whole trajectory as a TUM file (quaternions given w, x, y, z; written x, y, z, w),
    replaced atomically (:func:`write_atomic`)."""
    lines = [f"{format_time_s(int(t))} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f} {q[0]:.9f}\n"
             for t, p, q in zip(t_ns, np.asarray(p_W_B, dtype=float), np.asarray(q_W_B_wxyz, dtype=float))]
    write_atomic(path, "".join(lines))


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` so a reader sees the old file or the whole new one, never a part.

    The text goes to ``<path>.tmp`` in the same folder, is flushed and fsync'ed, then replaces
    ``path`` (``os.replace`` is atomic on one filesystem); a failed write removes the tmp file and
    raises :class:`OutputError` naming ``path``.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as err:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise OutputError(f"cannot write ({err.strerror or err})", path) from err


def check_run_dir(out_dir: str | Path, overwrite: bool = False) -> list[Path]:
    """The entries of ``out_dir`` that :func:`prepare_run_dir` would remove; raises
    :class:`OutputError` if it would refuse. Changes nothing (the CLI calls it before loading)."""
    out = Path(out_dir)
    if not out.exists():
        return []
    try:
        entries = sorted(out.iterdir())
    except OSError as err:
        raise OutputError(f"cannot read the output folder ({err.strerror or err})", out) from err
    if entries and not overwrite:
        raise OutputError(f"the output folder is not empty ({len(entries)} entries, e.g. {entries[0].name}); "
                          "use --overwrite to replace an earlier run or choose another --out", out)
    if entries and not (out / "config.json").is_file():
        raise OutputError("the output folder is not empty and holds no earlier run (no config.json); "
                          "refusing to clear it", out)
    return entries


def prepare_run_dir(out_dir: str | Path, overwrite: bool = False) -> Path:
    """Create ``out_dir`` or make an earlier run's folder empty; return it.

    A folder that does not exist or is empty is used as is. A non-empty one is refused unless
    ``overwrite``; with it, everything inside is removed, but only from a run folder (one holding
    the ``config.json`` every run writes first), so ``--out ~ --overwrite`` cannot clear a home.
    """
    out = Path(out_dir)
    entries = check_run_dir(out, overwrite)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create the output folder ({err.strerror or err})", out) from err
    for entry in entries:
        try:
            shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
        except OSError as err:
            raise OutputError(f"cannot remove an earlier run's file ({err.strerror or err})", entry) from err
    return out


def _open_lines(path: Path):
    """A line-buffered text file: each ``write`` of a whole line reaches the OS at once."""
    return open(path, "w", buffering=1)


class RunWriter:
    """Writes a run folder as the run goes; use as a context manager.

    The folder is prepared by :func:`prepare_run_dir` (refused if not empty, unless
    ``overwrite``). ``config.json`` and ``summary.json`` are replaced atomically
    (:func:`write_atomic`); the text files are appended one whole line per write and flushed at
    its newline, so a killed run leaves complete lines. Every failed write raises
    :class:`OutputError` naming the file.
    """

    _NAMES = {"keyframes": "keyframes.tum", "frames": "frames.tum", "line_delay": "line_delay.csv",
              "timing": "timing.csv", "events": "events.log", "segments": "segments.csv"}

    def __init__(self, out_dir: str | Path, config: dict | None = None, overwrite: bool = False):
        self.dir = prepare_run_dir(out_dir, overwrite)
        write_atomic(self.dir / "config.json", json.dumps(config if config is not None else {}, indent=2,
                                                          default=str))
        self._files = {}
        self.lines = {key: 0 for key in self._NAMES}   # data lines written (headers not counted)
        self.summary_written = False
        try:
            for key, name in self._NAMES.items():
                self._files[key] = _open_lines(self.dir / name)
        except OSError as err:
            self.close()
            raise OutputError(f"cannot write ({err.strerror or err})", self.dir / self._NAMES[key]) from err
        self._write("line_delay", "t_ns,line_delay_us,time_offset_ms\n", header=True)
        self._write("timing", "t_ns,frontend_ms,optimization_ms,marginalization_ms,iterations,deadline_hit,"
                              "frontend_wait_ms,lag_ms,rss_mib\n", header=True)
        self._write("segments", "t_ns,segment\n", header=True)

    def _write(self, key: str, line: str, header: bool = False) -> None:
        try:
            self._files[key].write(line)
        except OSError as err:
            raise OutputError(f"cannot write ({err.strerror or err})", self.dir / self._NAMES[key]) from err
        self.lines[key] += 0 if header else 1

    def _pose_line(self, t_ns: int, R_W_B: np.ndarray, p_W_B: np.ndarray) -> str:
        q = rot_to_quat_wxyz(R_W_B)[0][[1, 2, 3, 0]]  # TUM order x, y, z, w
        p = np.asarray(p_W_B, dtype=np.float64)
        return f"{format_time_s(t_ns)} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"

    def frame(self, t_ns: int, R_W_B, p_W_B, segment: int = 0) -> None:
        """A processed frame's pose, and its trajectory segment in ``segments.csv`` (a keyframe
        has the time of a frame, so ``segments.csv`` maps every pose row of both files)."""
        self._write("frames", self._pose_line(t_ns, R_W_B, p_W_B))
        self._write("segments", f"{int(t_ns)},{int(segment)}\n")

    def keyframe(self, t_ns: int, R_W_B, p_W_B) -> None:
        self._write("keyframes", self._pose_line(t_ns, R_W_B, p_W_B))

    def line_delay(self, t_ns: int, line_delay_s: float, time_offset_s: float) -> None:
        self._write("line_delay", f"{int(t_ns)},{line_delay_s * 1e6:.6f},{time_offset_s * 1e3:.6f}\n")

    def timing(self, t_ns: int, frontend_ms: float, optimization_ms: float, marginalization_ms: float,
               iterations: int = 0, deadline_hit: bool = False, frontend_wait_ms: float = float("nan"),
               lag_ms: float = float("nan"), rss_mib: float = float("nan")) -> None:
        self._write("timing", f"{int(t_ns)},{frontend_ms:.3f},{optimization_ms:.3f},{marginalization_ms:.3f},"
                              f"{int(iterations)},{int(bool(deadline_hit))},{frontend_wait_ms:.3f},{lag_ms:.3f},"
                              f"{rss_mib:.1f}\n")

    def event(self, t_ns: int, message: str) -> None:
        self._write("events", f"{int(t_ns)} {' '.join(str(message).split())}\n")

    def summary(self, summary: dict) -> None:
        write_atomic(self.dir / "summary.json", json.dumps(summary, indent=2, default=float))
        self.summary_written = True

    def close(self) -> None:
        """Close every file; a close that fails (data still buffered on a full disk) is ignored:
        the write that failed has already raised."""
        for f in self._files.values():
            try:
                f.close()
            except OSError:
                pass

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
