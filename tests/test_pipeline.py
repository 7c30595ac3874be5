"""The pipelined runner (issue 17, item 1): the front end one thread ahead of the window gives the
same run folder, bit for bit, as the sequential runner; a signal or a front-end error with the
thread running ends the run as it does without it (window written, exit 130 / 143; the error
propagated and recorded) and the worker thread stops."""

import dataclasses
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from gtsam_rsvio.errors import InputError, Interrupted
from gtsam_rsvio.estimator.ctrl_vio import CtrlVio, EstimatorConfig
from gtsam_rsvio.estimator.interrupt import signals_raise
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.frontend.pipeline import JOIN_TIMEOUT_S, WORKERS, FrameFeed, camera_clock

#: the files of a run that do not hold measured times (timing.csv and summary.json do)
SAME_FILES = ("frames.tum", "keyframes.tum", "line_delay.csv", "segments.csv", "events.log")


# ---------------------------------------------------------------- FrameFeed alone

class SlowSource:
    """``n`` items, each after ``ms`` of sleep, item ``fail_at`` raising InputError; picklable
    (module level) for the process worker."""

    def __init__(self, n, ms=2.0, fail_at=None):
        self.n, self.ms, self.fail_at = n, ms, fail_at

    def __iter__(self):
        for k in range(self.n):
            if k == self.fail_at:
                raise InputError(f"item {k} unreadable")
            time.sleep(self.ms * 1e-3)
            yield np.full(3, k)


class Endless:
    def __iter__(self):
        k = 0
        while True:
            yield k
            k += 1


@pytest.mark.parametrize("worker", WORKERS)
def test_the_feed_delivers_every_item_in_order_with_its_costs(worker):
    with FrameFeed(SlowSource(20), worker) as feed:
        got = list(feed)
    assert [int(f.item[0]) for f in got] == list(range(20)) and [f.index for f in got] == list(range(20))
    assert all(f.compute_ms >= 1.5 for f in got)   # each item sleeps 2 ms in the source (sleep overshoots, never under)
    if worker == "none":
        assert all(abs(f.wait_ms - f.compute_ms) < 1.0 for f in got)   # the caller waits for the source itself
    assert not feed.worker_alive


@pytest.mark.parametrize("worker", WORKERS)
def test_a_source_error_comes_at_its_item_after_the_items_before_it(worker):
    feed = FrameFeed(SlowSource(20, fail_at=7), worker)
    seen = []
    with pytest.raises(InputError, match="item 7 unreadable"):
        for f in feed:
            seen.append(int(f.item[0]))
    assert seen == list(range(7))
    with pytest.raises(StopIteration):   # and the feed is over
        next(feed)
    feed.close()
    assert not feed.worker_alive


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_close_stops_a_worker_blocked_on_the_full_queue(worker):
    feed = FrameFeed(Endless(), worker, depth=2)
    assert next(feed).item == 0
    time.sleep(0.2)                       # the worker fills the queue and blocks in put()
    assert feed.worker_alive
    t = time.perf_counter()
    feed.close()
    # put() polls the flag every 50 ms; a child process's exit took 1.6 s at load 15: within the
    # join timeout, so it stopped by itself rather than being terminated
    assert not feed.worker_alive and time.perf_counter() - t < (1.0 if worker == "thread" else JOIN_TIMEOUT_S)


@pytest.mark.parametrize("worker", WORKERS)
def test_paced_items_start_no_earlier_than_their_camera_arrival(worker):
    t_ns = np.arange(6) * 20_000_000            # a 50 Hz camera
    clock = camera_clock(t_ns, time.perf_counter() + (1.5 if worker == "process" else 0.0))  # after the child's start
    with FrameFeed(SlowSource(6, ms=0.0), worker, release_at=clock) as feed:
        got = [(f, time.perf_counter()) for f in feed]
    for f, t_got in got:
        assert f.released_s == pytest.approx(clock(f.index), abs=1e-9)
        assert t_got >= clock(f.index)           # never delivered before it was taken
    assert np.allclose(np.diff([f.released_s for f, _ in got]), 0.02, atol=1e-9)   # the camera's 50 Hz


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_latest_only_drops_what_a_slow_consumer_missed_and_keeps_the_last(worker):
    """A consumer 3x slower than a 100 Hz camera gets the newest frame each time; the ones it
    missed are counted, the last one is always delivered (how many depends on the machine's
    load: a late worker start leaves every frame ready at once)."""
    clock = camera_clock(np.arange(30) * 10_000_000, time.perf_counter() + (1.5 if worker == "process" else 0.0))
    with FrameFeed(SlowSource(30, ms=0.0), worker, release_at=clock, latest_only=True) as feed:
        got = []
        for f in feed:
            got.append(f.index)
            time.sleep(0.03)
    assert got[-1] == 29 and got == sorted(set(got))
    assert feed.dropped == 30 - len(got) and len(got) <= 20     # at least a third missed (30 ms per 10 ms frame)


def test_latest_only_drops_at_most_max_drop_run_in_a_row():
    clock = camera_clock(np.arange(30) * 10_000_000)
    with FrameFeed(SlowSource(30, ms=0.0), "thread", depth=64, release_at=clock, latest_only=True,
                   max_drop_run=2) as feed:
        got = []
        for f in feed:
            got.append(f.index)
            time.sleep(0.05)            # 5 frames arrive per delivered one
    assert np.diff(got).max() <= 3 and feed.dropped == 30 - len(got) and feed.dropped > 0


def test_a_signal_interrupts_the_wait_for_the_worker():
    """The main thread blocked in the queue's get (the worker is slow) still gets SIGTERM."""
    feed = FrameFeed(SlowSource(3, ms=3000.0), "thread")
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
    t = time.perf_counter()
    with pytest.raises(Interrupted):
        with signals_raise():
            timer.start()
            next(feed)
    assert time.perf_counter() - t < 2.0        # not after the worker's 3 s item
    feed.close()


# ---------------------------------------------------------------- the runner on images

@pytest.fixture(scope="module")
def images_3s(tmp_path_factory):
    """3 s of medium-1 rendered to disk (60 frames) and loaded as a user's image sequence."""
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate
    from gtsam_rsvio.simulation.writer import write_sequence

    sim = simulate(SimConfig(profile="medium-1", duration_s=3.0, seed=0, mode="images"))
    folder = write_sequence(sim, tmp_path_factory.mktemp("img") / "medium-1")
    return folder


def _load(folder):
    from gtsam_rsvio.datasets.detect import load_sequence

    return load_sequence(str(folder), "auto", None)


def _frontend_and_config(seq, search=False):
    """The shipped front end and window for simulated images. ``search=False``: no camera-IMU
    offset search, which on 3 s of data holds every frame until the data end (it first tries at
    3 s), so the worker tracks ahead while the window solves, the case the thread is for."""
    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict

    dc = load_config("sim_images")
    cam = seq.calibration.camera
    cfg = estimator_config_from_dict(dc.estimator, EstimatorConfig(knot_dt_s=0.05), 0.5 * (cam.fx + cam.fy))
    return dc.frontend, dataclasses.replace(cfg, calibrate_time_offset=search)


def _frontend_threads():
    """Front-end workers still running: threads, or child processes."""
    import multiprocessing

    return ([t for t in threading.enumerate() if t.name == "frontend" and t.is_alive()]
            + [p for p in multiprocessing.active_children() if p.name == "frontend"])


@pytest.mark.parametrize("search", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_pipelined_and_sequential_runs_write_the_same_files_bit_for_bit(images_3s, tmp_path, search):
    """Without the offset search, 40 frames (the window starts at frame 16): the worker runs ahead
    of the window. With it (slow: every frame of the 3 s is held, then fed), the default path."""
    seq = _load(images_3s)
    frontend, cfg = _frontend_and_config(seq, search)
    outs = {}
    for mode in WORKERS:
        outs[mode] = tmp_path / f"pipeline-{mode}"
        s = run_sequence(_load(images_3s), cfg, outs[mode], frontend=frontend, pipeline=mode,
                         max_frames=None if search else 40)
        assert s["status"] == "completed" and s["pipeline"] == mode
        assert s["frames"] >= 30 and s["keyframes"] >= 3   # measured 39 frames / 3 keyframes (40 frames), 58 / 16 (all)
    for mode in ("thread", "process"):
        for name in SAME_FILES:
            assert (outs[mode] / name).read_bytes() == (outs["none"] / name).read_bytes(), (mode, name)
        # timing.csv: the same frames and iteration counts; only the measured times differ
        a, b = (np.loadtxt(outs[m] / "timing.csv", delimiter=",", skiprows=1) for m in ("none", mode))
        assert a.shape == b.shape and np.array_equal(a[:, 0], b[:, 0]) and np.array_equal(a[:, 4], b[:, 4])
    assert not _frontend_threads()


def _signal_at_frame(monkeypatch, signum, n):
    real = CtrlVio.process
    count = [0]

    def process(self, obs):
        count[0] += 1
        if count[0] == n:
            os.kill(os.getpid(), signum)
        return real(self, obs)

    monkeypatch.setattr(CtrlVio, "process", process)


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_a_signal_with_the_worker_running_writes_the_window_and_stops_it(images_3s, tmp_path, monkeypatch, worker):
    seq = _load(images_3s)
    frontend, cfg = _frontend_and_config(seq)
    _signal_at_frame(monkeypatch, signal.SIGTERM, 40)
    with pytest.raises(Interrupted) as stop:
        run_sequence(seq, cfg, tmp_path, frontend=frontend, pipeline=worker)
    assert stop.value.exit_code == 143
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["reason"] == "SIGTERM" and s["frames_processed"] == 39
    # the window's keyframes were written at the end (not only those marginalized before)
    assert s["keyframes"] == len((tmp_path / "keyframes.tum").read_text().splitlines()) > 0
    assert not _frontend_threads()


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_a_front_end_error_in_the_worker_fails_the_run_at_its_frame(images_3s, tmp_path, worker):
    seq = _load(images_3s)
    frontend, cfg = _frontend_and_config(seq)
    bad = seq.images[45].path
    assert bad.is_file()
    seq.images[45] = type(seq.images[45])(seq.images[45].t_ns, bad.with_name("missing.png"))
    with pytest.raises(InputError, match="missing.png"):
        run_sequence(seq, cfg, tmp_path, frontend=frontend, pipeline=worker)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "failed" and "missing.png" in s["reason"]
    assert s["frames_processed"] == 45            # every frame before the bad one was processed
    assert not _frontend_threads()


def test_a_process_worker_falls_back_to_a_thread_for_frames_it_cannot_get(images_3s):
    from gtsam_rsvio.estimator.runner import IMAGE_WORKER, _worker
    from gtsam_rsvio.frontend.tracker import with_tracks

    seq = with_tracks(_load(images_3s))
    assert _worker(seq, True) == IMAGE_WORKER and _worker(seq, False) == "none"
    assert _worker(seq, "process") == "process" and _worker(seq, "thread") == "thread"
    seq.features.frames = [lambda: None] + seq.features.frames     # like an open decoder: not picklable
    assert _worker(seq, "process") == "thread"


class Dies:
    """A source whose worker process dies at once, sending nothing (as a script without a main
    guard does: its child re-runs the script and fails to start another process)."""

    def __iter__(self):
        os._exit(3)
        yield  # pragma: no cover


def test_a_front_end_process_that_dies_silently_is_an_error_not_a_hang():
    from gtsam_rsvio.errors import RsvioError

    feed = FrameFeed(Dies(), "process")
    t = time.perf_counter()
    with pytest.raises(RsvioError, match=r"exited \(code 3\).*main__"):
        next(feed)
    assert time.perf_counter() - t < 60.0      # the child's start (a second or more under load), then 50 ms polls
    feed.close()
