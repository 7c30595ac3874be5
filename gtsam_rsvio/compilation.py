"""First-run compilation of the numba kernels: announced, timed, kept out of real-time factors.

The kernels are compiled on their first call and cached on disk (:func:`gtsam_rsvio.numba_cache_dir`),
so only the first run after an install (or after a source change) compiles. numba fires a
``numba:compile`` event around each compilation that misses the disk cache, and only then;
:class:`CompileWatch` listens to it: on the first one it calls ``announce`` (the CLI prints
"compiling kernels (first run only)..."), and it sums the wall and CPU seconds of the outermost
compilations (a kernel compiles the kernels it calls inside its own event). Loading from the cache
is not counted (milliseconds per kernel).
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable

from numba.core import event

ANNOUNCEMENT = "compiling kernels (first run only; cached in {dir})..."


class CompileWatch(event.Listener):
    """Seconds spent compiling numba kernels while installed (see the module docstring)."""

    def __init__(self, announce: Callable[[str], None] | None = None):
        self.announce = announce
        self.wall_s = 0.0
        self.cpu_s = 0.0
        self.compilations = 0          # outermost compilations (one per kernel specialization)
        self._depth = 0
        self._start = (0.0, 0.0)

    def on_start(self, _event) -> None:
        if self._depth == 0:
            if self.compilations == 0 and self.announce is not None:
                from gtsam_rsvio import numba_cache_dir

                self.announce(ANNOUNCEMENT.format(dir=numba_cache_dir()))
            self._start = (time.perf_counter(), time.process_time())
        self._depth += 1

    def on_end(self, _event) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.wall_s += time.perf_counter() - self._start[0]
            self.cpu_s += time.process_time() - self._start[1]
            self.compilations += 1

    def report(self) -> str | None:
        """``"compiled N kernels in X s (first run only)"``, or None when nothing compiled."""
        if not self.compilations:
            return None
        return f"compiled {self.compilations} kernels in {self.wall_s:.1f} s (first run only)"


@contextlib.contextmanager
def watch_compilation(announce: Callable[[str], None] | None = None):
    """Install a :class:`CompileWatch` on numba's compile events for the block; yields it."""
    watch = CompileWatch(announce)
    event.register("numba:compile", watch)
    try:
        yield watch
    finally:
        event.unregister("numba:compile", watch)


def realtime_text(summary: dict) -> str:
    """The run's speed for a person: ``"8.1 s (0.54x real time)"``, and when the run compiled
    kernels ``"(0.54x real time without the 31.2 s of first-run compilation)"``: the factor
    of :func:`~gtsam_rsvio.estimator.runner.run_sequence` always excludes compilation."""
    rt = summary.get("realtime_factor")
    rt_text = "-" if rt is None else f"{rt:.2f}x"
    compile_s = summary.get("compile_s") or 0.0
    tail = f" without the {compile_s:.1f} s of first-run compilation" if compile_s > 0.05 else ""
    return f"{summary['wall_s']:.1f} s ({rt_text} real time{tail})"
