"""Feed frames to the estimator: in order, optionally one worker ahead, optionally at camera pace.

:class:`FrameFeed` iterates a frame source (a :class:`~gtsam_rsvio.frontend.tracker.TrackedFeatures`:
read each image and KLT-track it, or any iterable of feature frames) and hands the consumer one
:class:`Fed` per item: the item, its index, and what it cost (``compute_ms``: the source's time
to produce it; ``wait_ms``: how long the consumer waited for it).

Workers (``worker``):

- ``"thread"``: a daemon thread iterates the source into a bounded queue of ``depth`` items, so
  while the window solves frame k on the main thread the worker tracks frame k+1 on the second
  core. OpenCV's KLT, corner detection, CLAHE and image decoding release the GIL, but about a
  quarter of the tracker's time is Python and numpy glue that holds it (cProfile, medium-1
  images: 6 of 24 ms per frame), and each of its ~20 GIL requests per frame can wait a switch
  interval for the solver's thread.
- ``"process"``: the same loop in a child process (``spawn``; the source is pickled to it, the
  items pickled back through a ``multiprocessing`` queue of ``depth`` items; a source with a
  ``share_with_process(ctx)`` method moves the state its consumer may change during the run into
  shared memory first, :meth:`~gtsam_rsvio.frontend.tracker.TrackedFeatures.use_time_offset`): no GIL shared with
  the solver, at the cost of about a second of start-up (the child imports OpenCV and the
  tracker) and the pickling of each frame's tracks (kilobytes). The child ignores SIGINT and
  SIGTERM (the parent stops it) and stops by itself when its parent is gone; a child that dies
  without a word is an error in the consumer, not a hang. As with any ``spawn`` process, a
  script that starts one needs an ``if __name__ == "__main__":`` guard (the child imports the
  script again; without the guard it runs the script's run a second time and dies).
- ``"none"``: the caller's thread calls the source (sequential, for debugging and profiling):
  the same items and ``Fed`` fields, ``wait_ms == compute_ms``.

The items are the same in every mode, bit for bit: one worker iterates the source, in order,
and nothing is shared with the consumer (the tracker's input is the images, the IMU and the
calibration, never the estimate). The bounded queue caps what is held ahead.

Errors and signals. An exception raised by the source in a worker is delivered in its place:
the items before it first, then ``__next__`` raises it (from a process, re-raised as the same
class with the same message), so the runner's error path does not change. Signals reach the
main thread only; a ``queue.get`` blocked there is interrupted by them (lock waits are
interruptible on POSIX), and :meth:`FrameFeed.close` (also when a ``with`` block is left by the
exception) stops the worker: it sets a flag the worker reads between items (and every 50 ms
while it waits to put one), empties the queue and joins it, at most ``join_timeout_s`` (a
process is then terminated).

Pacing (``release_at``, for ``run --realtime``): item k is not started before the
``time.perf_counter()`` time ``release_at(k)`` (a :class:`CameraClock`), as a live camera
delivers frame k only once it is taken. The wait is not in ``compute_ms``; ``released_s`` is when
the item could start (its arrival). ``latest_only`` (real time): the consumer gets the newest
item the worker has finished and the older ones are dropped (:attr:`FrameFeed.dropped`), as a
live pipeline that cannot keep up takes the latest frame; the worker still produces every item
(KLT needs consecutive frames), and ``max_drop_run`` bounds how many are dropped in a row
(the gap between two delivered items). Items are dropped only when the consumer is behind; the
consumer may switch ``latest_only`` between items (the runner does once the window is past its
warm-up), and should then give the queue room (``depth=LATEST_ONLY_DEPTH``).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import queue
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from gtsam_rsvio.errors import RsvioError

#: items the worker may hold ahead of the consumer (1 = track k+1 while k is solved; 2 absorbs a
#: slow frame on either side)
DEFAULT_DEPTH = 2
#: with ``latest_only`` the worker must never wait for the consumer: room for this many
LATEST_ONLY_DEPTH = 64
JOIN_TIMEOUT_S = 5.0
POLL_S = 0.05
WORKERS = ("thread", "process", "none")


@dataclass(frozen=True)
class Fed:
    """One item of the source with its index and costs (perf_counter seconds, ms)."""

    item: Any
    index: int
    released_s: float     # when the item could start: its camera arrival when paced, else when produced
    compute_ms: float     # the source's time to produce it (reading and tracking)
    wait_ms: float        # the consumer's wait for it in __next__


@dataclass(frozen=True)
class CameraClock:
    """A live camera's delivery: frame k arrives ``offsets_s[k]`` after ``start_s`` (a
    ``perf_counter`` time, comparable across processes on Linux: CLOCK_MONOTONIC)."""

    start_s: float
    offsets_s: np.ndarray

    def __call__(self, k: int) -> float:
        if not len(self.offsets_s):
            return self.start_s
        return self.start_s + float(self.offsets_s[min(k, len(self.offsets_s) - 1)])


def camera_clock(frame_t_ns, start_s: float | None = None) -> CameraClock:
    """The :class:`CameraClock` of frames stamped ``frame_t_ns``, frame 0 arriving at ``start_s``
    (default: now)."""
    t = np.asarray(frame_t_ns, dtype=np.int64)
    offsets = (t - t[0]).astype(np.float64) * 1e-9 if len(t) else np.zeros(0)
    return CameraClock(time.perf_counter() if start_s is None else float(start_s), offsets)


class _End:
    """The source is exhausted."""


@dataclass(frozen=True)
class _Failed:
    error: BaseException


def _sleep_until(t_s: float, stop) -> None:
    while True:
        dt = t_s - time.perf_counter()
        if dt <= 0 or (stop is not None and stop.is_set()):
            return
        time.sleep(min(dt, POLL_S))


def _produce(it, k: int, release_at, stop):
    """(item or _End, released_s, compute_ms) of item ``k``; the source's exception propagates."""
    if release_at is not None:
        released = release_at(k)
        _sleep_until(released, stop)
    t = time.perf_counter()
    try:
        item = next(it)
    except StopIteration:
        item = _End()
    t_end = time.perf_counter()
    return item, released if release_at is not None else t_end, (t_end - t) * 1e3


def _loop(source, put, stop, release_at) -> None:
    """The worker's loop (thread or process): every item, then _End or _Failed."""
    it = iter(source)
    k = 0
    while not stop.is_set():
        try:
            item, released, ms = _produce(it, k, release_at, stop)
        except BaseException as err:  # noqa: BLE001 - delivered to the consumer
            put(_Failed(err))
            return
        if stop.is_set():
            return
        if isinstance(item, _End):
            put(item)
            return
        if not put((item, released, ms)):
            return
        k += 1


def _put_until_stopped(q, x, stop, alive=lambda: True) -> bool:
    while not stop.is_set() and alive():
        try:
            q.put(x, timeout=POLL_S)
            return True
        except queue.Full:
            continue
    return False


def _process_main(source, q, stop, release_at, parent_pid: int) -> None:
    """The child process: no signals of its own (the parent stops it), items pickled here so a
    failure to pickle is delivered as an error, not lost in the queue's feeder thread."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)

    def put(x) -> bool:
        try:
            payload = pickle.dumps(x)
        except Exception as err:  # noqa: BLE001
            payload = pickle.dumps(_Failed(RuntimeError(f"front-end item cannot be sent: {err}")))
        return _put_until_stopped(q, payload, stop, lambda: os.getppid() == parent_pid)

    _loop(source, put, stop, release_at)


class FrameFeed:
    """Iterate ``source`` for a consumer through a worker (module docstring); use as an iterator
    and close it (or use it as a context manager)."""

    def __init__(self, source: Iterable, worker: str = "thread", depth: int | None = None,
                 release_at: CameraClock | None = None, latest_only: bool = False,
                 max_drop_run: int | None = None, join_timeout_s: float = JOIN_TIMEOUT_S):
        if worker not in WORKERS:
            raise ValueError(f"worker must be one of {WORKERS}, not {worker!r}")
        depth = depth if depth is not None else (LATEST_ONLY_DEPTH if latest_only else DEFAULT_DEPTH)
        self.depth = depth      # items the worker may have produced ahead of the consumer
        if depth < 1:
            raise ValueError(f"depth must be at least 1, got {depth}")
        self.worker = worker
        self.release_at = release_at
        self.latest_only = latest_only
        self.max_drop_run = max_drop_run
        self.join_timeout_s = join_timeout_s
        self.dropped = 0
        self._pending = None    # an _End / _Failed that came behind the item delivered with it
        self._index = 0
        self._done = False
        self._it = None
        self._thread = None
        self._proc = None
        if worker == "none":
            self._it = iter(source)
        elif worker == "thread":
            self._stop = threading.Event()
            self._queue = queue.Queue(maxsize=depth)
            self._thread = threading.Thread(
                target=_loop, name="frontend", daemon=True,
                args=(source, lambda x: _put_until_stopped(self._queue, x, self._stop), self._stop, release_at))
            self._thread.start()
        else:
            ctx = multiprocessing.get_context("spawn")   # the parent runs threads (numba, OpenCV): no fork
            self._stop = ctx.Event()
            self._queue = ctx.Queue(maxsize=depth)
            if hasattr(source, "share_with_process"):   # state the consumer may change mid-run
                source.share_with_process(ctx)
            self._proc = ctx.Process(target=_process_main, name="frontend", daemon=True,
                                     args=(source, self._queue, self._stop, release_at, os.getpid()))
            self._proc.start()

    # ---- the consumer's side -----------------------------------------------------------------
    def __iter__(self) -> "FrameFeed":
        return self

    def _get(self, block: bool = True):
        if self._proc is None:
            return self._queue.get() if block else self._queue.get_nowait()
        if not block:
            return pickle.loads(self._queue.get_nowait())
        while True:   # a child that died without a word (killed, or a script without a main guard)
            try:
                return pickle.loads(self._queue.get(timeout=POLL_S))
            except queue.Empty:
                if not self._proc.is_alive():
                    try:
                        return pickle.loads(self._queue.get_nowait())
                    except queue.Empty:
                        raise RsvioError(
                            f"the front-end process exited (code {self._proc.exitcode}) without sending a frame; "
                            "a script that starts it needs an `if __name__ == '__main__':` guard (multiprocessing "
                            "spawn imports the script again), or use the thread worker") from None

    def __next__(self) -> Fed:
        if self._done:
            raise StopIteration
        t = time.perf_counter()
        if self._it is not None:
            try:
                got = _produce(self._it, self._index, self.release_at, None)
            except BaseException:
                self._done = True
                raise
            got = got[0] if isinstance(got[0], _End) else got
        elif self._pending is not None:
            got, self._pending = self._pending, None
        else:
            got = self._get()
            run = 0
            while self.latest_only and isinstance(got, tuple):   # the newest finished item wins
                if self.max_drop_run is not None and run >= self.max_drop_run:
                    break
                try:
                    newer = self._get(block=False)
                except queue.Empty:
                    break
                if not isinstance(newer, tuple):   # _End / _Failed: deliver the item first
                    self._pending = newer
                    break
                got = newer
                self.dropped += 1
                self._index += 1
                run += 1
        wait_ms = (time.perf_counter() - t) * 1e3
        if isinstance(got, _End):
            self._done = True
            raise StopIteration
        if isinstance(got, _Failed):
            self._done = True
            raise got.error
        item, released, ms = got
        fed = Fed(item, self._index, released, ms, wait_ms)
        self._index += 1
        return fed

    def close(self) -> None:
        """Stop the worker (module docstring); idempotent."""
        self._done = True
        if self._thread is None and self._proc is None:
            return
        self._stop.set()
        try:
            while True:   # a worker blocked in put() sees the room, then the flag
                self._queue.get_nowait()
        except (queue.Empty, OSError, ValueError):
            pass
        if self._thread is not None:
            self._thread.join(self.join_timeout_s)
        else:
            self._proc.join(self.join_timeout_s)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(self.join_timeout_s)
            self._queue.close()
            self._queue.cancel_join_thread()

    @property
    def worker_alive(self) -> bool:
        w = self._thread if self._thread is not None else self._proc
        return w is not None and w.is_alive()

    def __enter__(self) -> "FrameFeed":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
