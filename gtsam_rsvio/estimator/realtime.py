"""Real-time accounting of a run: the per-frame solve deadline, each frame's lag behind the
camera, and the process's memory.

The camera clock. Frame k arrives ``t_k - t_0`` after the first frame was asked for
(:func:`gtsam_rsvio.frontend.pipeline.camera_clock`); with ``run --realtime`` the front end
waits for that arrival, as a live camera delivers a frame only once taken. A frame's *lag* is
``finish_k - arrival_k``, where ``finish_k`` is when its pose was written: at most one camera
period means no frame was waiting when it finished; between one and two periods, one frame was
waiting ("one frame behind"). Without pacing the arrival is virtual and a fast run shows
negative lags (slack a live camera would not give); the figure to judge is the paced one.

The deadline (:class:`RealtimeBudget`). Before frame k is processed, the window's solve gets
the deadline

    deadline_k = arrival_k + lag_frames * period - reserve,

``reserve`` the 90th percentile of the last ``RESERVE_FRAMES`` frames' time between the end of
their solve and the written pose (marginalization, health checks, outputs), so what follows the
solve fits too. The solver (:class:`~gtsam_rsvio.estimator.window.SolverConfig`'s ``deadline``)
stops before an iteration predicted to end after it, never before the first: a frame that comes
in late gets one iteration, and the slack of fast frames goes to the next one's iterations.

Iterations or frames? Measured on medium-1 10 s rendered images (all frames, sequential,
keyframe APE): the window's 4 iterations per frame 0.43 cm; 3 iterations 0.50 cm; 2 iterations
6.25 cm; 1 iteration 36.6 cm; 4 iterations with 2 of every 3 frames dropped after frame 100,
0.25 cm; 1 iteration with the same drops 47.6 cm. So the budget gives each solve two periods (a
frame waits at most one behind the one being solved), never cuts below ``min_iterations`` (3),
and keeps up by dropping frames rather than by cutting the solve. On an overloaded machine
(load 10 on 2 cores, 0.15x real time) fast-1 at one iteration per frame diverged (66 m).

The start-up is not budgeted: the time offset search holds its frames (3 s or more), and the
initialization and the warm-up frames after it (``EstimatorConfig.warmup_frames``) keep their
solver's iterations (one iteration each there diverged: medium-1 10 s, 2.8 m APE). Past the
warm-up, a frame that finished tracking while the window was busy is dropped when a newer one
is ready (``drop_late_frames``, at most ``max_dropped_in_a_row`` in a row), so the window
catches up and then stays within about one frame of the camera as long as it can solve a frame
in ``max_dropped_in_a_row + 1`` periods; the lag is reported over the run and after the catch-up.

Memory: :func:`rss_mib` (resident now, from ``/proc/self/statm``) and :func:`peak_rss_mib` (the
process's peak, ``getrusage``; a front end in its own process is counted apart, as the largest
joined child): ``timing.csv`` has the first per frame, ``summary.json`` both.
"""

from __future__ import annotations

import collections
import os
import resource
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.estimator.window import SolveDeadline

RESERVE_FRAMES = 20
RESERVE_INITIAL_S = 0.025   # before any frame is measured: the marginalization's median on medium-1 (timing.csv)

_PAGE_MIB = os.sysconf("SC_PAGE_SIZE") / 2 ** 20


@dataclass(frozen=True)
class RealtimeConfig:
    """``run --realtime``: pace the frames to the camera and give each solve a deadline."""

    # the deadline: this many camera periods after the frame's arrival (1 = before the next
    # frame arrives; 2 = before the one after, i.e. at most one frame waiting). 2, as fewer
    # iterations cost far more than fewer frames (module docstring)
    lag_frames: float = 2.0
    # a frame that finished tracking while the window was busy with an older one is dropped when
    # a newer one is ready (a live camera's latest frame wins; :class:`~gtsam_rsvio.frontend.pipeline.FrameFeed`'s
    # ``latest_only``); counted in summary.json's ``frames_dropped``. Needs a pipelined front end.
    drop_late_frames: bool = True
    # at most this many frames dropped in a row: the window's frames stay at most this + 1
    # camera periods apart (an overloaded machine that dropped 9 of 10 frames on medium-1 lost
    # the track: 2.9 m APE); a window slower than that falls behind instead
    max_dropped_in_a_row: int = 2
    # the deadline never cuts a solve below this many iterations (the steady solver has 4);
    # measured in the module docstring: 3 costs 15 % of APE, 2 and 1 far more
    min_iterations: int = 3

    def __post_init__(self):
        if not self.lag_frames > 0:
            raise ConfigError(f"realtime lag_frames must be > 0, got {self.lag_frames}")
        if self.min_iterations < 1:
            raise ConfigError(f"realtime min_iterations must be >= 1, got {self.min_iterations}")
        if self.max_dropped_in_a_row < 0:
            raise ConfigError(f"realtime max_dropped_in_a_row must be >= 0, got {self.max_dropped_in_a_row}")


class RealtimeBudget:
    """Moves ``deadline`` before each frame (module docstring)."""

    def __init__(self, period_s: float, config: RealtimeConfig = RealtimeConfig(),
                 deadline: SolveDeadline | None = None):
        if not period_s > 0:
            raise ConfigError(f"the camera period must be > 0 s, got {period_s}")
        self.period_s = float(period_s)
        self.config = config
        self.deadline = deadline if deadline is not None else SolveDeadline()
        self._after_solve_s: collections.deque = collections.deque(maxlen=RESERVE_FRAMES)

    @property
    def reserve_s(self) -> float:
        if not self._after_solve_s:
            return RESERVE_INITIAL_S
        return float(np.percentile(np.asarray(self._after_solve_s), 90))

    def start_frame(self, arrival_s: float) -> float:
        """Set (and return) the deadline of the frame that arrived at ``arrival_s``."""
        self.deadline.t_s = arrival_s + self.config.lag_frames * self.period_s - self.reserve_s
        return self.deadline.t_s

    def end_frame(self, solve_end_s: float | None, finish_s: float) -> None:
        """After the frame's pose is written at ``finish_s``; ``solve_end_s`` when its solve
        ended (None: the frame had no solve)."""
        if solve_end_s is not None and finish_s >= solve_end_s:
            self._after_solve_s.append(finish_s - solve_end_s)


def rss_mib() -> float:
    """Resident memory of this process now, MiB (Linux ``/proc/self/statm``; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * _PAGE_MIB
    except (OSError, IndexError, ValueError):
        return float("nan")


def peak_rss_mib(children: bool = False) -> float:
    """The process's peak resident memory so far, MiB (``ru_maxrss`` is KiB on Linux); with
    ``children``, the largest of its finished (joined) child processes' (the front end's)."""
    return resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF).ru_maxrss / 1024.0
