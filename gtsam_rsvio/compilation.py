"""First-run compilation of the numba kernels: announced, timed, kept out of real-time factors.

The kernels are compiled on their first call and cached on disk (:func:`gtsam_rsvio.numba_cache_dir`),
so only the first run after an install (or after a source change) compiles. numba fires a
``numba:compile`` event around each compilation that misses the disk cache, and only then;
:class:`CompileWatch` listens to it: on the first one it calls ``announce`` (the CLI prints
"compiling kernels (first run only)..."), and it sums the wall and CPU seconds of the outermost
compilations (a kernel compiles the kernels it calls inside its own event). Loading from the cache
is not counted (milliseconds per kernel).

Cutting the first run's wall time (issue 14): numba spends its compilation time in Python
(type inference and lowering, not LLVM: ``NUMBA_OPT=0`` saves under 10 %), and it holds one
global compiler lock per process, so one process compiles on one core. :func:`warm_kernels`
compiles the estimator's kernels with a cold cache in two worker processes, one per core, for
the exact argument types the run passes (``KERNELS``; a test runs a short estimation after the
warm-up and requires that it compiles nothing), and the run then loads them from the cache.
Both workers need the spline kernel ``evaluate`` (the visual kernel calls it), so worker 0
compiles it first and tells the parent, which lets worker 1 go on to ``_accumulate`` only then;
worker 1 compiles meanwhile the kernels that do not need it, among them the leaves of
``_accumulate``'s ``project_track`` (so ``_accumulate`` loads them from the cache), and worker 0
goes on with the rest. Measured kernel by kernel (cold cache, quiet 2-core machine, after so3's
helpers became ``forceinline``): worker 1 is done with its share at 3.6 s and waits for
``evaluate`` (5.0 s), then ``_accumulate`` takes 6.4 s more (11.4-11.9 s); worker 0 ends at
11.3-12.0 s; the warm-up 12.4-12.5 s, where it was 14.6-14.7 s with numba's IR inlining and the
earlier split (``evaluate`` 7.0 s, ``_accumulate`` done at 14.4 s). The two workers' CPU
adds up to about 24 s, so 12 s is what two cores can give without compiling less. With one
spline kernel for every knot layout (issue 19, ``kernels_nonuniform``), compiled one by one on
the quiet machine: ``evaluate`` 4.2 s, ``_accumulate`` 6.9 s; the warm-up 14.4-15.5 s against
14.7 s before. One array assignment in ``project_track`` (a basis row copied by slice) had
doubled ``_accumulate``'s compilation to 12.9 s (numba's generic copy); element loops replace it.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from numba.core import event

ANNOUNCEMENT = "compiling kernels (first run only; cached in {dir})..."
LOG = logging.getLogger(__name__)

_C1, _C2, _C3 = "float64[::1]", "float64[:, ::1]", "float64[:, :, ::1]"
_I1, _I2 = "int64[::1]", "int64[:, ::1]"
_RO1 = "Array(float64, 1, 'C', True)"          # a read-only view: gtsam's bias vectors, KnotTable
_RO3 = "Array(float64, 3, 'C', True)"          # KnotTable.Mc
#: The estimator's top-level kernels, in the order each worker compiles them, with the argument
#: types the run calls them with (``(worker, module, function, argument types)``). The kernels
#: they call compile (and are cached) with them.
KERNELS: tuple[tuple[int, str, str, tuple[str, ...]], ...] = (
    (0, "gtsam_rsvio.trajectory.kernels_nonuniform", "evaluate",
     (_C3, _C2, _C2, _C3, _I1, _C1, _C3, _C1, "boolean", "boolean")),
    (0, "gtsam_rsvio.trajectory.kernels_nonuniform", "evaluate_local", (_C3, _C2, _C1, _C3, _C1, "boolean", "boolean")),
    (0, "gtsam_rsvio.factors._imu_kernel", "imu_segment",
     (_C3, _C2, _C1, _C3, _C1, _C2, _C2, _RO1, _RO1, _C1, "boolean")),
    (0, "gtsam_rsvio.estimator.landmarks", "_points_W",
     (_C3, _C2, _C2, _I1, "boolean[::1]", "int64", "float64", "float64")),
    (0, "gtsam_rsvio.trajectory.fit", "_rot_residuals", (_C3, _C3)),
    (0, "gtsam_rsvio.estimator.landmarks", "_triangulate_many",
     (_C3, _C2, _C2, _I1, "float64", "float64", "float64", "float64")),
    (1, "gtsam_rsvio.trajectory.kernels", "pair_deltas", (_C3,)),
    (1, "gtsam_rsvio.factors.visual_batch", "schur_reduce", (_C2, _C1, _C1, _C1, _I2, _C2, _I1)),
    (1, "gtsam_rsvio.factors.visual_batch", "back_substitute", (_C1, _C1, _C1, _I2, _C2, _I1)),
    # the leaves of _accumulate's project_track that do not call evaluate: compiled while
    # worker 0 compiles evaluate, so _accumulate loads them from the cache
    (1, "gtsam_rsvio.factors._visual_kernel", "row_times", (_C1, _C1, "float64", "float64", "int64")),
    (1, "gtsam_rsvio.trajectory.kernels_nonuniform", "locate", (_RO1, "int64", _RO1, "float64")),
    (1, "gtsam_rsvio.factors._visual_kernel", "world_to_camera", (_C2, _C1, _C1, _C2, _C1, _C1, _C1, _C1)),
    (1, "gtsam_rsvio.factors._visual_kernel", "robust_rows", (_C2, "float64", "int64", "float64", _C3, _C2, "boolean")),
    (1, "gtsam_rsvio.factors.visual_batch", "_accumulate",
     (_C3, _C2, "int64", _RO1, "int64", _RO3, _RO1, "float64", "float64", "float64", "float64", "int64", "float64", _I1, _C1,
      _C1, _C2,
      _C1, _C2, _C1, "float64", "int64", "float64", _I1, _I1, "int64", "int64", "boolean", _C2, _C1, _C1, _C1,
      _I2, _C2, _I1, _C1)),
)
#: Worker 1 waits for this kernel of worker 0 before compiling what calls it.
_SHARED = ("gtsam_rsvio.trajectory.kernels_nonuniform", "evaluate")
_WAITS_FOR_SHARED = {("gtsam_rsvio.factors.visual_batch", "_accumulate")}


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


def _argument_types(spec: tuple[str, ...]) -> tuple:
    """numba types of a ``KERNELS`` entry (a tuple of types, the key numba's cache is indexed by;
    a signature string would be cached under the string)."""
    from numba.core import sigutils

    args, _ = sigutils.normalize_signature("(" + ", ".join(spec) + ",)")
    return tuple(args)


def _dispatcher(module: str, name: str):
    return getattr(importlib.import_module(module), name)


def cold_kernels() -> list[str]:
    """``module.function`` of each ``KERNELS`` entry the disk cache cannot serve."""
    cold = []
    for _, module, name, spec in KERNELS:
        disp = _dispatcher(module, name)
        try:
            hit = disp._cache.load_overload(_argument_types(spec), disp.targetctx) is not None
        except Exception:          # numba internals moved: treat as cold, compile as before
            hit = False
        if not hit:
            cold.append(f"{module}.{name}")
    return cold


def _warm_worker(worker: int) -> None:
    """Compile worker ``worker``'s share of ``KERNELS`` into the cache (run in a subprocess by
    :func:`warm_kernels`; talks to it on stdin / stdout)."""
    for w, module, name, spec in KERNELS:
        if w != worker:
            continue
        if (module, name) in _WAITS_FOR_SHARED:
            sys.stdin.readline()                       # the parent: the shared kernel is cached
        _dispatcher(module, name).compile(_argument_types(spec))
        print(f"{module}.{name}", flush=True)


def _idle_jiffies() -> tuple[int, int] | None:
    """(idle, total) jiffies of all cores from ``/proc/stat`` (None where there is none)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    if len(fields) < 4:
        return None
    # user nice system idle iowait irq softirq steal; guest and guest_nice are inside user/nice
    return fields[3] + (fields[4] if len(fields) > 4 else 0), sum(fields[:8])


def _worker_command(worker: int) -> list[str]:
    """The command of warm-up worker ``worker``: it imports the package this process imported
    (that package's folder first on ``sys.path``). ``python -c`` puts the working folder first:
    run from a folder holding another copy (``.ci/run``'s demo runs in the source tree beside
    the installed package), the workers compiled that copy's kernels, which numba caches under
    that copy's paths, and the run compiled all 18 again (39.2 s, then 38.3 s)."""
    root = str(Path(__file__).resolve().parents[1])
    return [sys.executable, "-c", f"import sys; sys.path.insert(0, {root!r}); "
                                  f"from gtsam_rsvio.compilation import _warm_worker; _warm_worker({worker})"]


def _free_cores(sample_s: float = 0.25) -> float:
    """Cores idle right now: the idle share of ``/proc/stat`` over ``sample_s`` times the core
    count. The 1-minute load average lags a minute behind: after ``pip install`` or a test
    suite it still reads about 2 on an idle 2-core machine, which made the first ``demo`` of
    ``.ci/run`` skip the warm-up (18 kernels compiled lazily, 39 s). Without ``/proc/stat``:
    cores minus the 1-minute load average (os.getloadavg), or all of them."""
    cores = os.cpu_count() or 1
    first = _idle_jiffies()
    if first is not None:
        time.sleep(sample_s)
        second = _idle_jiffies()
        if second is not None and second[1] > first[1]:
            return cores * (second[0] - first[0]) / (second[1] - first[1])
    try:
        return cores - os.getloadavg()[0]
    except (AttributeError, OSError):
        return float(cores)


def warm_kernels(watch: CompileWatch | None = None, workers: int = 2,
                 min_free_cores: float | None = 0.5) -> float:
    """Compile the cold ``KERNELS`` in two worker processes (see the module docstring); the wall
    seconds it took, added to ``watch`` (which announces the compilation). Nothing to do when the
    cache serves them all, and nothing when ``workers < 2`` or the machine has fewer than
    ``min_free_cores`` idle (:func:`_free_cores`): the two workers would share
    one core's worth of CPU (measured at load 5-8 on the 2 cores: 70-93 s, where one process
    compiled in 46-60 s), so the kernels compile lazily in this process, as without the
    warm-up (``min_free_cores=None``: warm up however busy the machine is). A worker that fails is logged and its kernels compile lazily too."""
    if workers < 2 or not cold_kernels():
        return 0.0
    if min_free_cores is not None and _free_cores() < min_free_cores:   # after: it waits 0.25 s
        return 0.0
    if watch is not None and watch.announce is not None and watch.compilations == 0:
        from gtsam_rsvio import numba_cache_dir

        watch.announce(ANNOUNCEMENT.format(dir=numba_cache_dir()))
    t0, c0 = time.perf_counter(), time.process_time()
    procs = [subprocess.Popen(_worker_command(w), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for w in range(2)]
    shared = ".".join(_SHARED)
    n_kernels = 0                                  # each worker prints a kernel once it is cached
    for line in procs[0].stdout:
        n_kernels += 1
        if line.strip() == shared:
            break
    try:
        procs[1].stdin.write("go\n")
        procs[1].stdin.flush()
    except BrokenPipeError:
        pass
    for proc in procs:
        out, err = proc.communicate()
        n_kernels += len(out.split())
        if proc.returncode != 0:
            LOG.warning("kernel warm-up worker failed (exit %s); compiling on first use instead: %s",
                        proc.returncode, (err.strip().splitlines() or ["no message"])[-1])
    wall = time.perf_counter() - t0
    if watch is not None:
        watch.wall_s += wall
        watch.cpu_s += time.process_time() - c0
        watch.compilations += n_kernels
    return wall
