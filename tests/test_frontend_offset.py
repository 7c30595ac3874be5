"""The front end's gyro prediction follows the offset the run found (frontend/tracker.py).

The held frames of the offset search are tracked with the calibration's offset; the runner then
gives the front end the found one (``TrackedFeatures.use_time_offset``): from frame 0 when it
tracks again, from a later frame in a real-time run. The rotations it predicts must be those of
a front end made with that offset, frame for frame, and the earlier frames' must not change.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gtsam_rsvio.camera.models import make_camera
from gtsam_rsvio.frontend.tracker import TrackedFeatures
from gtsam_rsvio.sensors import ImageFrame, ImuSamples

T0 = 10**18


def _setup():
    t = np.arange(0, 4000) * 1_000_000 + T0                      # 1 kHz, 4 s
    ts = (t - T0) * 1e-9
    gyro = np.stack([2.0 * np.sin(3.0 * ts), 1.5 * np.cos(2.0 * ts), 0.5 * ts], axis=1)  # changing rate
    imu = ImuSamples(t, gyro, np.zeros((len(t), 3)))
    frames = [ImageFrame(T0 + 500_000_000 + k * 50_000_000, Path(f"{k}.png")) for k in range(40)]
    cam = make_camera("pinhole", [460.0, 460.0, 320.0, 240.0], [], 640, 480)
    return imu, frames, cam, np.eye(4)


def test_prediction_switches_to_the_found_offset_at_the_given_frame():
    imu, frames, cam, T = _setup()
    before = list(TrackedFeatures(frames, cam, imu=imu, T_B_C=T, line_delay_s=3e-5)._rotations())
    after = list(TrackedFeatures(frames, cam, imu=imu, T_B_C=T, line_delay_s=3e-5, time_offset_s=-0.02)._rotations())
    tf = TrackedFeatures(frames, cam, imu=imu, T_B_C=T, line_delay_s=3e-5)
    tf.use_time_offset(-0.02, 10)
    got = list(tf._rotations())
    assert got[0] is None
    for k in range(1, len(frames)):
        want = before[k] if k < 10 else after[k]
        np.testing.assert_array_equal(got[k], want)
    # the offset matters here (the rate changes): 20 ms moves the predicted rotation
    assert max(np.abs(before[k] - after[k]).max() for k in range(1, len(frames))) > 1e-3


def test_the_switch_travels_to_a_front_end_process():
    """A process worker gets the source pickled when its feed starts (frontend/pipeline.py): the
    runner's re-track from frame 0 after the search relies on the switch being part of it."""
    import pickle

    imu, frames, cam, T = _setup()
    tf = TrackedFeatures(frames, cam, imu=imu, T_B_C=T, line_delay_s=3e-5)
    tf.use_time_offset(-0.02, 0)
    want = list(tf._rotations())
    got = list(pickle.loads(pickle.dumps(tf))._rotations())
    assert got[0] is None and want[0] is None
    for a, b in zip(got[1:], want[1:]):
        np.testing.assert_array_equal(a, b)


def _child_reads_the_switch(tf, started, go, out):
    """In the child: report the switch the parent set after this process started."""
    started.set()
    go.wait(30)
    out.put(tf._current_switch())


def test_a_running_front_end_process_sees_the_switch():
    """A real-time run switches the offset of a front end that already runs in a child process
    (runner._predict_with_offset): the child reads it from the shared array."""
    import multiprocessing
    import pickle

    ctx = multiprocessing.get_context("spawn")
    imu, frames, cam, T = _setup()
    tf = TrackedFeatures(frames, cam, imu=imu, T_B_C=T, line_delay_s=3e-5)
    tf.share_with_process(ctx)
    assert tf._current_switch() is None
    started, go, out = ctx.Event(), ctx.Event(), ctx.Queue()
    p = ctx.Process(target=_child_reads_the_switch, args=(tf, started, go, out))
    p.start()
    try:
        assert started.wait(60)
        tf.use_time_offset(-0.02, 7)
        go.set()
        got = out.get(timeout=60)
    finally:
        p.join(60)
    assert got == tf._switch and got[0] == 7
    # a plain pickle (the runner's check that a source can go to a process) leaves the array out
    plain = pickle.loads(pickle.dumps(tf))
    assert plain._shared is None and plain._switch == tf._switch
