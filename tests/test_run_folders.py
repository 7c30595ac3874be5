"""Run folders a user can trust (issue 14, item 5): a non-empty ``--out`` is refused unless
``--overwrite`` (which removes the earlier run's files), the JSON files are replaced atomically,
the text files hold whole lines, ``summary.json`` says how the run ended (``status``,
``reason``), SIGINT / SIGTERM write the window and the summary and exit 130 / 143, and an output
error is one line naming the file."""

import errno
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from gtsam_rsvio.cli import main
from gtsam_rsvio.errors import EstimationError, Interrupted, OutputError
from gtsam_rsvio.estimator import outputs
from gtsam_rsvio.estimator.ctrl_vio import CtrlVio, EstimatorConfig
from gtsam_rsvio.estimator.outputs import RunWriter, prepare_run_dir, write_atomic
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.simulate import simulate


@pytest.fixture(scope="module")
def medium_4s():
    """4 s of medium-1: initializes at 0.75 s, 79 frames (measured), about 8 s of estimation."""
    return simulate(SimConfig(profile="medium-1", duration_s=4.0, seed=0))


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    """The same 4 s written to disk (EuRoC/ASL layout with feature tracks) for the CLI."""
    out = tmp_path_factory.mktemp("sim") / "medium-1"
    r = CliRunner().invoke(main, ["simulate", "medium-1", "--duration", "4", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def _lines(path):
    return path.read_text().splitlines()


def _summary(out):
    return json.loads((out / "summary.json").read_text())


# ---------------------------------------------------------------- --out and --overwrite

def test_a_non_empty_out_is_refused_and_overwrite_clears_the_earlier_run(tmp_path, sim_dir):
    out = tmp_path / "run"
    out.mkdir()
    (out / "ape.json").write_text("{}")            # stale file of an earlier run ...
    (out / "config.json").write_text("{}")         # ... which is a run folder
    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(out), "--no-progress", "--max-frames", "30"])
    assert r.exit_code == 1 and "not empty" in r.output and "--overwrite" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1 and (out / "ape.json").exists()

    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(out), "--no-progress", "--max-frames", "30",
                                  "--overwrite"])
    assert r.exit_code == 0, r.output
    assert not (out / "ape.json").exists()
    assert _summary(out)["status"] == "completed" and _summary(out)["reason"] == "max_frames"


def test_overwrite_refuses_to_clear_a_folder_that_holds_no_run(tmp_path):
    (tmp_path / "thesis.tex").write_text("precious")
    with pytest.raises(OutputError, match="holds no earlier run"):
        prepare_run_dir(tmp_path, overwrite=True)
    assert (tmp_path / "thesis.tex").read_text() == "precious"


# ---------------------------------------------------------------- atomic and line-complete

def test_summary_is_replaced_atomically_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "summary.json"
    write_atomic(path, '{"status": "completed"}')

    def full_disk(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "fsync", full_disk)
    with pytest.raises(OutputError) as err:
        write_atomic(path, '{"status": "interrupted"}')
    assert str(path) in str(err.value) and "No space left" in str(err.value)
    assert json.loads(path.read_text()) == {"status": "completed"}     # the old one, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]   # no tmp file left


def test_text_outputs_hold_whole_lines_as_they_are_written(tmp_path):
    w = RunWriter(tmp_path)
    w.frame(1_600_000_000_050_000_000, np.eye(3), [1.0, 2.0, 3.0])
    w.event(5, "two\nlines")                       # an event is one line whatever its text
    assert _lines(tmp_path / "frames.tum") == [
        "1600000000.050000000 1.000000000 2.000000000 3.000000000 0.000000000 0.000000000 0.000000000 1.000000000"]
    assert _lines(tmp_path / "events.log") == ["5 two lines"]
    assert w.lines["frames"] == 1 and w.lines["line_delay"] == 0     # headers are not counted
    w.close()


# ---------------------------------------------------------------- output errors

def _open_failing(monkeypatch, name, target=None, error=None):
    """``RunWriter`` opens ``name`` on ``target`` (/dev/full: every write fails with ENOSPC, a
    real kernel error) or raises ``error`` when opening it (a read-only folder as root, where
    chmod does not stop writes)."""
    real = outputs._open_lines

    def fake(path):
        if path.name != name:
            return real(path)
        if error is not None:
            raise error
        return open(target, "w", buffering=1)

    monkeypatch.setattr(outputs, "_open_lines", fake)


def test_a_full_disk_is_one_line_naming_the_file_and_the_summary_says_failed(tmp_path, sim_dir, monkeypatch):
    out = tmp_path / "run"
    _open_failing(monkeypatch, "frames.tum", target="/dev/full")
    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(out), "--no-progress"])
    assert r.exit_code == 1 and r.exc_info[0] is SystemExit
    assert r.output.strip().splitlines() == [
        f"gtsam-rsvio: error: {out / 'frames.tum'}: cannot write (No space left on device)"]
    s = _summary(out)
    assert s["status"] == "failed" and "frames.tum" in s["reason"] and s["frames"] == 0


def test_a_read_only_folder_is_one_line_naming_the_file(tmp_path, sim_dir, monkeypatch):
    out = tmp_path / "run"
    _open_failing(monkeypatch, "keyframes.tum", error=PermissionError(errno.EACCES, "Permission denied",
                                                                       str(out / "keyframes.tum")))
    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(out), "--no-progress"])
    assert r.exit_code == 1
    assert r.output.strip().splitlines() == [
        f"gtsam-rsvio: error: {out / 'keyframes.tum'}: cannot write (Permission denied)"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a chmod 555 folder; the monkeypatched test covers it")
def test_a_chmod_read_only_folder_is_one_line(tmp_path, sim_dir):
    out = tmp_path / "run"
    out.mkdir()
    out.chmod(0o555)
    try:
        r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(out), "--no-progress"])
    finally:
        out.chmod(0o755)
    assert r.exit_code == 1 and "config.json" in r.output and len(r.output.strip().splitlines()) == 1


# ---------------------------------------------------------------- signals

def _signal_at_frame(monkeypatch, signum, n):
    """A real signal to this process while the estimator processes its ``n``-th frame."""
    real = CtrlVio.process
    count = [0]

    def process(self, obs):
        count[0] += 1
        if count[0] == n:
            os.kill(os.getpid(), signum)
        return real(self, obs)

    monkeypatch.setattr(CtrlVio, "process", process)


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_writes_the_window_and_the_summary_and_exits_128_plus_signum(signum, code, tmp_path, sim_dir,
                                                                              monkeypatch):
    out = tmp_path / "run"
    before = signal.getsignal(signum)
    _signal_at_frame(monkeypatch, signum, 40)       # initialized at frame 16: a full window by 40
    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(out), "--no-progress"])
    assert r.exit_code == code, r.output
    assert f"interrupted by {signal.Signals(signum).name}" in r.output
    s = _summary(out)
    assert s["status"] == "interrupted" and s["reason"] == signal.Signals(signum).name
    kf, fr = _lines(out / "keyframes.tum"), _lines(out / "frames.tum")
    assert s["keyframes"] == len(kf) and s["frames"] == len(fr) and s["frames_processed"] == 39
    # the window was written: the last keyframe is one of the last frames, not the last one to
    # leave the window 10 keyframes earlier (window 11 frames: at most 10 frames behind); matched
    # within a quarter frame spacing, as stamps carry the online camera-IMU offset of their time
    from gtsam_rsvio.evaluation.ape import read_tum_ns

    last_kf_ns = read_tum_ns(out / "keyframes.tum").t_ns[-1]
    assert np.abs(read_tum_ns(out / "frames.tum").t_ns[-11:] - last_kf_ns).min() < 12_500_000
    assert signal.getsignal(signum) is before       # the handlers are put back


def test_sigterm_from_outside_in_a_subprocess(tmp_path, sim_dir):
    """The user's case: ``kill PID`` on a running ``gtsam-rsvio run``."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "gtsam_rsvio.cli", "run", str(sim_dir), "--out", str(out),
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None and not (out / "config.json").is_file():
        time.sleep(0.02)
    time.sleep(1.0)       # config.json is written as the run loop starts; the 4 s sequence takes longer
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "gtsam-rsvio: interrupted by SIGTERM; the outputs so far are written"
    s = _summary(out)
    assert s["status"] == "interrupted" and s["keyframes"] == len(_lines(out / "keyframes.tum"))


def test_run_sequence_raises_interrupted_after_writing(medium_4s, tmp_path, monkeypatch):
    _signal_at_frame(monkeypatch, signal.SIGTERM, 30)
    with pytest.raises(Interrupted) as stop:
        run_sequence(medium_4s.sequence, EstimatorConfig(), tmp_path)
    assert stop.value.exit_code == 143 and _summary(tmp_path)["status"] == "interrupted"


# ---------------------------------------------------------------- status and counts

def test_a_completed_run_counts_what_its_files_hold(medium_4s, tmp_path):
    s = run_sequence(medium_4s.sequence, EstimatorConfig(), tmp_path)
    assert s == _summary(tmp_path)
    assert s["status"] == "completed" and s["reason"] == "end of data" and s["error"] is None
    assert s["frames"] == len(_lines(tmp_path / "frames.tum")) < s["frames_processed"]   # before init: none
    assert s["keyframes"] == len(_lines(tmp_path / "keyframes.tum"))


def test_a_run_that_never_initializes_fails_and_says_so(medium_4s, tmp_path):
    with pytest.raises(EstimationError, match="never initialized in the 5 frames"):
        run_sequence(medium_4s.sequence, EstimatorConfig(), tmp_path, max_frames=5)
    s = _summary(tmp_path)
    assert s["status"] == "failed" and "never initialized" in s["reason"] and s["frames"] == 0


def test_the_cli_exits_1_when_the_run_never_initializes(tmp_path, sim_dir):
    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(tmp_path / "r"), "--max-frames", "5",
                                  "--no-progress"])
    assert r.exit_code == 1 and "never initialized" in r.output and len(r.output.strip().splitlines()) == 1


def test_every_keyframe_is_a_written_frame_none_before_the_first(medium_4s, tmp_path):
    """keyframes.tum once began with the static initialization's first window frame (the
    sequence's t = 0) while frames.tum began at the initializing frame (0.75 s later): frames seen
    while initializing were not written. Now every keyframe is a frame of frames.tum. The stamps
    are on the IMU clock, image stamp + the online camera-IMU offset as it stood when the line was
    written (a keyframe's and its frame's differed by up to 8.4 ms on this sequence), so a keyframe
    is matched to the nearest frame within a quarter of the 50 ms frame spacing."""
    run_sequence(medium_4s.sequence, EstimatorConfig(), tmp_path)
    from gtsam_rsvio.evaluation.ape import read_tum_ns

    kf = read_tum_ns(tmp_path / "keyframes.tum").t_ns
    fr = read_tum_ns(tmp_path / "frames.tum").t_ns
    tol_ns = 12_500_000                                   # a quarter of the 50 ms frame spacing
    nearest_ns = np.abs(kf[:, None] - fr[None, :]).min(axis=1)
    assert kf.size and nearest_ns.max() < tol_ns, nearest_ns.max()
    assert kf[0] > fr[0] - tol_ns and fr[0] > medium_4s.sequence.features[0].t_ns - 150_000_000


@pytest.mark.parametrize("option,value,message", [
    # the knot spacing's message is the config file's (one parser: estimator.knot_spacing)
    ("--knot-spacing-s", "0", "must be seconds > 0 or auto, not '0'"),
    ("--knot-spacing-s", "nan", "must be seconds > 0 or auto, not 'nan'"),
    ("--knot-spacing-s", "-1", "must be seconds > 0 or auto, not '-1'"),
    ("--knot-spacing-s", "inf", "must be seconds > 0 or auto, not 'inf'"),
    ("--line-delay-init-us", "-30", "must be >= 0"), ("--max-frames", "-5", "x>=1"),
    ("--max-frames", "0", "x>=1")])
def test_bad_numbers_are_refused_at_parse_time_naming_the_option(option, value, message, tmp_path, sim_dir):
    r = CliRunner().invoke(main, ["run", str(sim_dir), "--out", str(tmp_path / "r"), option, value])
    assert r.exit_code == 2 and f"Invalid value for '{option}'" in r.output and message in r.output, r.output
    assert not (tmp_path / "r").exists()             # refused before anything ran


@pytest.mark.parametrize("argv", [["demo", "--duration", "nan"], ["simulate", "medium-1", "--out", "x", "--duration", "0"],
                                  ["simulate", "medium-1", "--out", "x", "--line-delay-us", "-1"],
                                  ["benchmark", "--runs", "0"], ["diagnose", ".", "--out", "x", "--max-seconds", "-2"]])
def test_the_other_commands_refuse_bad_numbers_too(argv):
    r = CliRunner().invoke(main, argv)
    assert r.exit_code == 2 and "Invalid value for" in r.output, r.output


def test_a_signal_before_the_loop_still_leaves_a_summary(medium_4s, tmp_path, monkeypatch):
    """The preparations inside the run folder (IMU events, time offset search, the estimator's
    construction) come before the loop's try: a signal there is recorded too."""
    real = CtrlVio.__init__

    def init(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        real(self, *args, **kwargs)

    monkeypatch.setattr(CtrlVio, "__init__", init)
    with pytest.raises(Interrupted):
        run_sequence(medium_4s.sequence, EstimatorConfig(), tmp_path)
    s = _summary(tmp_path)
    assert s["status"] == "interrupted" and s["reason"] == "SIGTERM" and s["frames"] == 0


def test_a_signal_inside_a_compiled_callback_still_interrupts(monkeypatch, tmp_path, medium_4s):
    """SIGTERM handled while compiled code calls back into Python (numba's ``_numba_unpickle``,
    seen in CI) surfaces as a ``SystemError`` caused by the Interrupted; it must end the run as
    interrupted, not failed (`.ci/run` once saw exit 1, "run stopped at frame 17")."""
    real = CtrlVio.process
    count = [0]

    def process(self, obs):
        count[0] += 1
        if count[0] == 30:
            try:
                raise Interrupted(signal.SIGTERM)
            except Interrupted as stop:
                raise SystemError("<function _numba_unpickle> returned a result with an exception set") from stop
        return real(self, obs)

    monkeypatch.setattr(CtrlVio, "process", process)
    with pytest.raises(Interrupted) as stop:
        run_sequence(medium_4s.sequence, EstimatorConfig(), tmp_path)
    assert stop.value.exit_code == 143
    s = _summary(tmp_path)
    assert s["status"] == "interrupted" and s["reason"] == "SIGTERM"
    assert s["keyframes"] == len(_lines(tmp_path / "keyframes.tum")) > 0
