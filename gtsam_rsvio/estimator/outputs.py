"""Run outputs, written as they are produced so an interrupted run keeps everything so far.

Files in the run folder (``conventions.md``):

- ``keyframes.tum`` / ``frames.tum``: ``t x y z qx qy qz qw``, t in seconds with 9 decimals
  (formatted from int64 ns exactly, never through a float), the IMU (body) pose in world;
- ``line_delay.csv``: ``t_ns,line_delay_us``;
- ``timing.csv``: ``t_ns,frontend_ms,optimization_ms,marginalization_ms``;
- ``events.log``: one line per logged event (re-initialization, failure detection);
- ``config.json`` (the resolved configuration, written first) and ``summary.json`` (last).

Every line is flushed when written.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gtsam_rsvio.errors import InputError
from gtsam_rsvio.rotations import rot_to_quat_wxyz


def format_time_s(t_ns: int) -> str:
    """int64 ns -> seconds with 9 decimals, exactly (no float rounding)."""
    t_ns = int(t_ns)
    sign = "-" if t_ns < 0 else ""
    t_ns = abs(t_ns)
    return f"{sign}{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}"



def write_tum(path, t_ns, p_W_B, q_W_B_wxyz) -> None:
    """A whole trajectory as a TUM file (quaternions given w, x, y, z; written x, y, z, w)."""
    with open(path, "w") as fh:
        for t, p, q in zip(t_ns, np.asarray(p_W_B, dtype=float), np.asarray(q_W_B_wxyz, dtype=float)):
            fh.write(f"{format_time_s(int(t))} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} "
                     f"{q[1]:.9f} {q[2]:.9f} {q[3]:.9f} {q[0]:.9f}\n")


class RunWriter:
    """Appends run outputs line by line; use as a context manager."""

    def __init__(self, out_dir: str | Path, config: dict | None = None):
        self.dir = Path(out_dir)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"cannot create the output folder: {err}", self.dir) from err
        if config is not None:
            (self.dir / "config.json").write_text(json.dumps(config, indent=2, default=str))
        self._files = {
            "keyframes": open(self.dir / "keyframes.tum", "w", buffering=1),
            "frames": open(self.dir / "frames.tum", "w", buffering=1),
            "line_delay": open(self.dir / "line_delay.csv", "w", buffering=1),
            "timing": open(self.dir / "timing.csv", "w", buffering=1),
            "events": open(self.dir / "events.log", "w", buffering=1),
        }
        self._files["line_delay"].write("t_ns,line_delay_us\n")
        self._files["timing"].write("t_ns,frontend_ms,optimization_ms,marginalization_ms\n")

    def _pose_line(self, t_ns: int, R_W_B: np.ndarray, p_W_B: np.ndarray) -> str:
        q = rot_to_quat_wxyz(R_W_B)[0][[1, 2, 3, 0]]  # TUM order x, y, z, w
        p = np.asarray(p_W_B, dtype=np.float64)
        return f"{format_time_s(t_ns)} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"

    def frame(self, t_ns: int, R_W_B, p_W_B) -> None:
        self._files["frames"].write(self._pose_line(t_ns, R_W_B, p_W_B))

    def keyframe(self, t_ns: int, R_W_B, p_W_B) -> None:
        self._files["keyframes"].write(self._pose_line(t_ns, R_W_B, p_W_B))

    def line_delay(self, t_ns: int, line_delay_s: float) -> None:
        self._files["line_delay"].write(f"{int(t_ns)},{line_delay_s * 1e6:.6f}\n")

    def timing(self, t_ns: int, frontend_ms: float, optimization_ms: float, marginalization_ms: float) -> None:
        self._files["timing"].write(f"{int(t_ns)},{frontend_ms:.3f},{optimization_ms:.3f},{marginalization_ms:.3f}\n")

    def event(self, t_ns: int, message: str) -> None:
        self._files["events"].write(f"{int(t_ns)} {message}\n")

    def summary(self, summary: dict) -> None:
        (self.dir / "summary.json").write_text(json.dumps(summary, indent=2, default=float))

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
