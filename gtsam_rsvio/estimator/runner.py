"""Run the estimator over a whole sequence and write its outputs as they are produced.

:func:`run_sequence` is what ``gtsam-rsvio run`` calls: features come from the sequence (feature
tracks) or from the front end over its images; every processed frame's pose goes to
``frames.tum``, each keyframe's final pose to ``keyframes.tum`` when it leaves the window (the
keyframes still in the window at the end are written last), the line delay to
``line_delay.csv``, the per-frame timing to ``timing.csv`` (:mod:`.outputs`). An exception in
the middle leaves everything written up to that frame; ``summary.json`` then records the error.

``summary.json``'s ``status`` says how the run ended, ``reason`` why: ``completed`` (the data
ended, or ``max_frames``), ``interrupted`` (SIGINT / SIGTERM: the keyframes still in the window
are written as at a normal end, then :class:`~gtsam_rsvio.errors.Interrupted` propagates; the
CLI exits 130 / 143), ``failed`` (an error, which propagates; an output error names the file).
``wall_s`` is the whole loop; ``compile_s`` the part of it numba spent compiling kernels (first
run only, :mod:`gtsam_rsvio.compilation`); ``realtime_factor`` = ``data_s / (wall_s - compile_s)``
excludes it.

Pipelined (``pipeline=True``, the default; ``run --no-pipeline`` for debugging): the front end
runs one worker (for images a child process, :data:`IMAGE_WORKER`; ``pipeline="thread"`` a thread) ahead of the window (:class:`~gtsam_rsvio.frontend.pipeline.FrameFeed`,
a bounded queue): it tracks frame k+1 on the second core while the window solves frame k. The
outputs are the same files, bit for bit, except the measured times (``timing.csv``,
``summary.json``); a front-end error is raised at its frame, as sequentially, and a signal or an
error stops the worker before the window is written. ``timing.csv``'s ``frontend_ms`` is the
front end's own time for the frame, ``frontend_wait_ms`` how long the window waited for it.

Real time (``realtime=True``, ``run --realtime``): frames are released at the camera's pace and
every solve has a deadline (:mod:`.realtime`); ``timing.csv`` says per frame how many
iterations ran, whether the deadline cut them (``deadline_hit``) and the lag behind the camera
(``lag_ms``; in every run, virtual without pacing). ``summary.json`` has ``lag_ms`` (median,
p90, max), ``lag_frames_max`` (the max in camera periods), ``deadline_hits`` and
``peak_rss_mib``; ``rss_mib`` per frame is in ``timing.csv``.

:func:`estimator_config_from_dict` reads the ``estimator:`` section of ``configs/*.yaml``
(names with units: ``knot_spacing_s``, ``window_frames``, ``keyframe_parallax_px`` (px at the 460 px
reference focal length, :mod:`~gtsam_rsvio.estimator.keyframes`) or ``keyframe_parallax_rad``,
``visual_weight_norm`` = 1 / sigma on the normalized plane, ``visual_loss``,
``line_delay_init_s``, ``line_delay_bounds_s``; any field of :class:`EstimatorConfig` by its own
name too).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import time

import numpy as np

from gtsam_rsvio.compilation import watch_compilation
from gtsam_rsvio.datasets.sequence import Sequence
from gtsam_rsvio.errors import ConfigError, EstimationError, InputError, Interrupted, OutputError
from gtsam_rsvio.estimator.ctrl_vio import CtrlVio, EstimatorConfig, ImuExhausted
from gtsam_rsvio.estimator.interrupt import interruption_in, signals_raise
from gtsam_rsvio.estimator.knot_spacing import parse_knot_spacing
from gtsam_rsvio.estimator.preflight import TimeOffsetSearch, check_imu
from gtsam_rsvio.estimator.outputs import RunWriter
from gtsam_rsvio.estimator.realtime import RealtimeBudget, RealtimeConfig, peak_rss_mib, rss_mib
from gtsam_rsvio.estimator.window import SolveDeadline
from gtsam_rsvio.frontend.pipeline import LATEST_ONLY_DEPTH, WORKERS, FrameFeed, camera_clock

log = logging.getLogger(__name__)

#: the worker that runs the image front end when pipelined (``frontend/pipeline.py``): a child
#: process. Measured (benchmarks/realtime.py, 30 s rendered images, one run each, load 1.3-2.0):
#: the front end took 73-97 ms a frame in a thread (the GIL shared with the window) and 17-27 ms
#: in a process; pipelined 0.59 -> 0.64x real time on fast-1 and 0.65 -> 0.89x on medium-1;
#: real time 0.53 -> 0.94x and 0.85 -> 1.00x, the lag after the catch-up 522 -> 70 and 108 ->
#: 3.1 camera periods. The price: a script that runs it needs an ``if __name__ == "__main__":``
#: guard (spawn imports the script again; without it the run fails with a message saying so),
#: and a second of start-up. ``pipeline="thread"`` keeps the thread.
IMAGE_WORKER = "process"

_ALIASES = {"knot_spacing_s": "knot_dt_s", "window_frames": "window_size", "visual_loss": "robust_kind"}


def estimator_config_from_dict(d: dict | None, base: EstimatorConfig | None = None, focal_px: float | None = None,
                               where: str = "estimator") -> EstimatorConfig:
    """Overlay a config section on ``base`` (default: the defaults); unknown keys are errors."""
    cfg = base or EstimatorConfig()
    if not d:
        return cfg
    fields = {f.name for f in dataclasses.fields(EstimatorConfig)}
    top: dict = {}
    keyframe = dict(dataclasses.asdict(cfg.keyframe))
    for key, value in d.items():
        if key == "keyframe_parallax_px":
            keyframe["min_parallax_px"] = float(value)         # px at the 460 px reference focal length
        elif key == "keyframe_parallax_rad":
            keyframe["min_parallax_rad"] = float(value)
        elif key == "visual_weight_norm":
            if focal_px is None:
                raise ConfigError(f"{where}.visual_weight_norm needs the camera's focal length")
            top["visual_sigma_px"] = focal_px / float(value)
        elif _ALIASES.get(key, key) == "knot_dt_s":
            top["knot_dt_s"] = parse_knot_spacing(value, f"{where}.{key}")
        elif _ALIASES.get(key, key) in fields:
            name = _ALIASES.get(key, key)
            top[name] = tuple(value) if isinstance(value, list) else value
        else:
            raise ConfigError(f"{where}.{key} is not an estimator setting")
    top["keyframe"] = dataclasses.replace(cfg.keyframe, **keyframe)
    try:
        return dataclasses.replace(cfg, **top)
    except TypeError as err:
        raise ConfigError(f"{where}: {err}") from err


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"mean": None, "std": None, "median": None, "p90": None}
    return {"mean": float(x.mean()), "std": float(x.std()), "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90))}


def _write_window(est: CtrlVio | None, w: RunWriter) -> None:
    """The keyframes still in the window (all but the newest frame), as the run ends."""
    if est is not None and est.initialized:
        for t_ns, R, p in est.window_keyframes()[:-1]:
            w.keyframe(est.imu_stamp_ns(t_ns), R, p)


def _write_window_interrupted(est: CtrlVio, w: RunWriter) -> None:
    """:func:`_write_window` after a signal that may have stopped the estimator mid-frame: a
    window that cannot give its poses any more is logged, not raised (the summary comes next)."""
    try:
        _write_window(est, w)
    except Exception as err:  # noqa: BLE001 - the interruption is what propagates
        log.warning("the window's keyframes could not be written after the interruption: %s", err)


#: a searched correction beyond both of these says the calibration's offset is wrong (a warning)
CONTRADICTED_OFFSET_S = 1e-3
CONTRADICTED_OFFSET_SIGMAS = 5.0


def _search_time_offset(frames, calib, imu, cfg: EstimatorConfig, w: RunWriter, summary: dict):
    """Hold frames back until the camera-IMU offset is found (:class:`.preflight.TimeOffsetSearch`);
    returns the frames to feed (the held ones first), the calibration with the offset, the
    source index of the last frame the search took (-1: none) and the search.
    ``frames``: :class:`~gtsam_rsvio.frontend.pipeline.Fed` items, returned as such."""
    search = TimeOffsetSearch(calib, imu, cfg.time_offset_search_s, cfg.time_offset_init_s, cfg.line_delay_init_s)
    held = []
    for fed in frames:
        held.append(fed)
        if search.add(fed.item):
            break
    corr = search.correction_s()
    rep = search.report()
    summary["time_offset_search"] = rep
    t_ns = int(search.frames[-1].t_ns) if search.frames else 0
    if corr is None:
        msg = (f"time offset search: not found ({rep['reason']}); the window starts from the calibrated "
               f"{(calib.time_offset_s + cfg.time_offset_init_s) * 1e3:.2f} ms")
        log.warning("%s", msg)
    else:
        msg = (f"time offset search: {corr * 1e3:+.2f} ms on top of the calibrated "
               f"{(calib.time_offset_s + cfg.time_offset_init_s) * 1e3:.2f} ms (std {rep['std_s'] * 1e3:.2f} ms, "
               f"{rep['frames_used']} frames)")
        if abs(corr) > max(CONTRADICTED_OFFSET_S, CONTRADICTED_OFFSET_SIGMAS * rep["std_s"]):
            msg += "; the data contradict the calibration's offset"
            if rep["line_delay_estimated"] and rep["mean_row_px"] > 0:
                # the rows' readout moves the mean row's time as an offset does: with a line
                # delay of l the first row's offset is corr - mean_row * l
                msg += (f" (or the rolling shutter does: it is the mean row {rep['mean_row_px']:.0f}'s time, which a "
                        f"line delay of {corr / rep['mean_row_px'] * 1e6:.1f} us/row explains as well; "
                        "the window separates the two)")
            log.warning("%s", msg)
        else:
            log.info("%s", msg)
        calib = dataclasses.replace(calib, time_offset_s=calib.time_offset_s + corr)
    _event(w, summary, t_ns, msg)
    return itertools.chain(held, frames), calib, (held[-1].index if held else -1), search


def _predict_with_offset(source, calib, realtime: bool, from_index: int, summary: dict) -> bool:
    """Give the front end's gyro prediction the searched offset; True: track from frame 0 again.

    The frames the search held back were tracked with the calibration's offset. A prediction
    20 ms off the IMU clock makes other tracks: fast-1 (seed 31, images) with its stamps moved by
    20 ms gave 1.93 cm APE against 0.83 cm, the offset itself found to 3 us; predicting with the
    true offset from the first frame gave 0.83 cm. So a run that is not real time tracks the held
    frames again (their cost is the front end's for the search's few seconds). A real-time run
    cannot go back: it switches from ``from_index``, the first frame the worker cannot have
    tracked yet (the feed's depth past the last frame the search took, and one in progress).
    A front end in another process gets its source pickled when the feed starts (tracking again
    from frame 0 starts a new one, with the offset) and reads the switch from shared memory
    (:meth:`~gtsam_rsvio.frontend.tracker.TrackedFeatures.share_with_process`: a real-time run's
    running child switches too)."""
    if not (summary["time_offset_search"]["ok"] and hasattr(source, "use_time_offset")):
        return False
    if realtime:
        source.use_time_offset(calib.time_offset_s, from_index)
        summary["frontend_offset_from_frame"] = int(from_index)
        return False
    source.use_time_offset(calib.time_offset_s, 0)
    summary["frontend_offset_from_frame"] = 0
    return True


#: |correlation| of line delay and time offset above which the motion does not separate them
INSEPARABLE_CORRELATION = 0.95


def _uncertainty(est: CtrlVio) -> dict | None:
    """The final window's marginal uncertainty of the line delay and the offset; a warning when
    the two are not separated by the motion (an interrupted window may not give it)."""
    try:
        u = est.calibration_uncertainty()
    except Exception as err:  # noqa: BLE001 - the summary must still be written
        log.warning("no calibration uncertainty from the final window: %s", err)
        return None
    if abs(u["correlation"]) > INSEPARABLE_CORRELATION:
        u["warning"] = (f"line delay and time offset are correlated {u['correlation']:+.3f} in the final window: "
                        "the motion does not separate them")
        log.warning("%s", u["warning"])
    return u


def _end(summary: dict, status: str, reason: str) -> None:
    summary["status"], summary["reason"] = status, reason


@contextlib.contextmanager
def _summary_if_escaped(w: RunWriter, summary: dict):
    """A signal or an error in the preparations before the loop's ``try`` (which writes the
    summary in its ``finally``) still leaves ``summary.json`` with its status and reason."""
    try:
        yield
    except BaseException as err:
        if not w.summary_written:
            stop = interruption_in(err)
            _end(summary, "interrupted" if stop else "failed",
                 stop.signal_name if stop else f"{type(err).__name__}: {err}")
            summary.update({"frames": w.lines["frames"], "keyframes": w.lines["keyframes"]})
            _write_summary(w, summary)
        raise


def _never_initialized(est: CtrlVio, summary: dict) -> bool:
    return (est is None or not est.initialized) and summary["initialized_at_ns"] is None


def _frame_times_ns(seq: Sequence) -> np.ndarray | None:
    """The frames' stamps before they are tracked (images, or a sized feature list), for pacing."""
    if seq.images is not None:
        return np.array([f.t_ns for f in seq.images], dtype=np.int64)
    if hasattr(seq.features, "__len__") and hasattr(seq.features, "__getitem__"):
        return np.array([f.t_ns for f in seq.features], dtype=np.int64)
    return None


def _camera_period_s(seq: Sequence, times_ns: np.ndarray | None) -> float:
    if times_ns is not None and len(times_ns) > 1:
        return float(np.median(np.diff(times_ns))) * 1e-9
    return 1.0 / seq.calibration.rate_hz


def _with_deadline(cfg: EstimatorConfig, deadline: SolveDeadline, min_iterations: int) -> EstimatorConfig:
    """The window's steady solver under the deadline (:mod:`.realtime`); the warm-up solver of
    the first frames after each (re-)initialization keeps its iterations (part of the start-up
    catch-up: one iteration per frame there diverged, medium-1 10 s)."""
    return dataclasses.replace(cfg, solver=dataclasses.replace(cfg.solver, deadline=deadline,
                                                               min_iterations=min_iterations))


def _lag_summary(lag_ms: list, period_s: float) -> dict:
    s = _stats(lag_ms)
    s["max"] = float(np.max(lag_ms)) if lag_ms else None
    s["max_frames"] = float(np.max(lag_ms)) * 1e-3 / period_s if lag_ms else None
    return s


def _worker(seq: Sequence, pipeline: bool | str) -> str:
    """The front end's worker (:class:`~gtsam_rsvio.frontend.pipeline.FrameFeed`): ``pipeline``
    names one, or True picks ``IMAGE_WORKER`` for images and a thread for feature tracks held in
    memory (nothing to compute; a process would copy them all), False none. A process for a
    source that cannot be pickled to it (an open video decoder) becomes a thread."""
    from gtsam_rsvio.frontend.tracker import TrackedFeatures

    if isinstance(pipeline, str):
        if pipeline not in WORKERS:
            raise ConfigError(f"pipeline must be one of {WORKERS} (or true / false), not {pipeline!r}")
        worker = pipeline
    elif not pipeline:
        return "none"
    else:
        worker = IMAGE_WORKER if isinstance(seq.features, TrackedFeatures) else "thread"
    if worker == "process":
        import pickle

        try:    # the process gets the tracker's inputs pickled; a frame source that holds an open
            pickle.dumps(seq.features)   # decoder or bag cannot go there: a thread then
        except Exception as err:  # noqa: BLE001
            log.info("front end in a thread: its frames cannot be sent to a process (%s)", err)
            return "thread"
    return worker


def run_sequence(seq: Sequence, config: EstimatorConfig, out_dir, progress: bool = False,
                 max_frames: int | None = None, frontend=None, overwrite: bool = False,
                 pipeline: bool | str = True, realtime: bool | RealtimeConfig = False) -> dict:
    """Run Ctrl-VIO over ``seq``; returns (and writes) the summary. ``frontend``: the
    :class:`~gtsam_rsvio.frontend.config.FrontendConfig` for a sequence of images (the dataset
    config's ``frontend:`` section; None = the paper's settings); unused on feature tracks.
    ``out_dir`` must be empty or absent unless ``overwrite`` (:func:`.outputs.prepare_run_dir`).
    ``pipeline``: the front end one worker ahead (module docstring; False: sequential; or a
    worker's name, :data:`~gtsam_rsvio.frontend.pipeline.WORKERS`).
    ``realtime``: camera pace and a deadline per solve (True, or a :class:`.realtime.RealtimeConfig`)."""
    if seq.calibration is None:
        raise InputError("the sequence has no camera calibration (give one with --config)", seq.source or None)
    if seq.imu_noise is None:
        raise InputError("the sequence has no IMU noise densities (give them with --config)", seq.source or None)
    if seq.features is None:
        if seq.images is None:
            raise InputError("the sequence has neither feature tracks nor images", seq.source or None)
        from gtsam_rsvio.frontend.tracker import with_tracks

        with_tracks(seq, frontend, gyro_prediction=True)
    cfg = dataclasses.replace(config, gravity_m_s2=seq.gravity_m_s2) if config.gravity_m_s2 != seq.gravity_m_s2 else config
    rt_cfg = (realtime if isinstance(realtime, RealtimeConfig) else RealtimeConfig()) if realtime else None
    times_ns = _frame_times_ns(seq)
    if rt_cfg is not None and times_ns is None:
        raise InputError("a real-time run needs the frames' times before tracking (images or a feature list)",
                         seq.source or None)
    period_s = _camera_period_s(seq, times_ns)
    worker = _worker(seq, pipeline)
    budget = RealtimeBudget(period_s, rt_cfg) if rt_cfg is not None else None
    if budget is not None:
        cfg = _with_deadline(cfg, budget.deadline, rt_cfg.min_iterations)
    t0_ns = int(seq.imu.t_ns[0])
    imu, imu_noise, imu_report, imu_events = check_imu(seq.imu, seq.imu_noise, cfg.imu_noise_policy)
    calib = seq.calibration
    resolved = {"sequence": seq.name, "source": seq.source, "estimator": dataclasses.asdict(cfg),
                "calibration": {"camera": dataclasses.asdict(seq.calibration.camera),
                                "T_B_C": np.asarray(seq.calibration.T_B_C).tolist(),
                                "line_delay_s": seq.calibration.line_delay_s,
                                "time_offset_s": seq.calibration.time_offset_s},
                "imu_noise": dataclasses.asdict(seq.imu_noise),
                "frontend": (dataclasses.asdict(seq.features.config)          # tracks from the front end
                             if getattr(seq.features, "config", None) is not None else None),
                "run": {"pipeline": worker,
                        "realtime": dataclasses.asdict(rt_cfg) if rt_cfg is not None else None}}
    t_total = time.perf_counter()
    summary: dict = {"sequence": seq.name, "method": cfg.method, "status": "failed", "reason": None,
                     "frames": 0, "initialized_at_ns": None, "keyframes": 0, "events": [], "error": None}
    timing = {"frontend": [], "frontend_wait": [], "optimization": [], "marginalization": [], "lag": []}
    iterations: list[int] = []
    deadline_hits = 0
    est = None   # made once the time offset search has run, inside the writer (events, signals)
    feed = None
    rss_start = rss_mib()
    with (RunWriter(out_dir, resolved, overwrite=overwrite) as w, _summary_if_escaped(w, summary), signals_raise(),
          watch_compilation() as compiling):
        t_camera = time.perf_counter()    # frame 0 arrives now (the camera clock, :mod:`.realtime`)
        clock = camera_clock(times_ns, t_camera) if times_ns is not None else None
        may_drop = rt_cfg is not None and rt_cfg.drop_late_frames and worker != "none"
        def new_feed():
            return FrameFeed(seq.features, worker, release_at=clock if rt_cfg is not None else None,
                             depth=LATEST_ONLY_DEPTH if may_drop else None,
                             max_drop_run=rt_cfg.max_dropped_in_a_row if rt_cfg is not None else None)

        feed = new_feed()
        try:
            frames = iter(feed)
            t_first = int(seq.imu.t_ns[0])
            for msg in imu_events:
                _event(w, summary, t_first, msg)
            summary["imu_check"] = imu_report
            if cfg.calibrate_time_offset:
                frames, calib, last, search = _search_time_offset(frames, calib, imu, cfg, w, summary)
                if _predict_with_offset(seq.features, calib, rt_cfg is not None, feed.depth + last + 2, summary):
                    feed.close()          # the held frames are tracked again, from frame 0
                    feed = new_feed()
                    frames = iter(feed)
                if cfg.uses_time_offset:
                    cfg = dataclasses.replace(cfg, **search.window_overrides(cfg.time_offset_prior_sigma_s))
            est = CtrlVio(cfg, calib, imu, imu_noise, t0_ns)
            summary["knot_dt_s"] = est.config.knot_dt_s
            if est.knot_choice is not None:
                summary["knot_spacing"] = est.knot_choice.as_dict()
                _event(w, summary, t_first, est.knot_choice.message())
        except BaseException:
            feed.close()
            raise
        n_total = len(seq.features) if hasattr(seq.features, "__len__") else None
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_total, desc=seq.name, unit="frame")
        k = 0
        t_first_frame_ns = None
        segment, settled = None, 0    # frames of this segment's window past its warm-up
        try:
            while max_frames is None or k < max_frames:
                t_fe = time.perf_counter()
                try:
                    fed = next(frames)
                except StopIteration:
                    break
                fe_wait_ms = (time.perf_counter() - t_fe) * 1e3
                obs = fed.item
                if t_first_frame_ns is None:
                    t_first_frame_ns = int(obs.t_ns)
                # when the camera delivered it (paced: when the front end could start on it)
                arrival_s = t_camera + (int(obs.t_ns) - t_first_frame_ns) * 1e-9
                if budget is not None:
                    budget.start_frame(arrival_s)
                t_process = time.perf_counter()
                try:
                    r = est.process(obs)
                except ImuExhausted as end:
                    # the IMU stream ends before this frame's rows: the end of the usable data
                    _event(w, summary, obs.t_ns, f"stopped: {end}")
                    break
                k += 1
                if bar is not None:
                    bar.update(1)
                    if k % 20 == 0 and est.initialized:   # what the window holds, as it goes
                        bar.set_postfix(segment=est.segment, line_delay_us=f"{est.line_delay_s() * 1e6:.2f}",
                                        offset_ms=f"{(est.offset_s + est.time_offset_s()) * 1e3:.2f}", refresh=False)
                for t_ns, R, p in r.marginalized_keyframes:
                    w.keyframe(est.imu_stamp_ns(t_ns), R, p)
                if est.imu_residuals.due():
                    _imu_residual_event(est, w, summary, obs.t_ns)
                if r.event:
                    _event(w, summary, obs.t_ns, r.event)
                    if summary["initialized_at_ns"] is None and r.initialized:
                        summary["initialized_at_ns"] = int(obs.t_ns)
                for t_ns, R, p in r.recovered_frames:   # seen while (re-)initializing
                    w.frame(est.imu_stamp_ns(t_ns), R, p, r.segment)
                if r.initialized and r.R_W_B is not None:
                    w.frame(est.imu_stamp_ns(obs.t_ns), r.R_W_B, r.p_W_B, r.segment)
                    w.line_delay(obs.t_ns, r.line_delay_s, est.offset_s + est.time_offset_s())
                    solve = _this_frames_solve(est, t_process)
                    finish_s = time.perf_counter()
                    lag_ms = (finish_s - arrival_s) * 1e3
                    hit = bool(solve is not None and solve.deadline_hit)
                    w.timing(obs.t_ns, fed.compute_ms, r.optimization_ms, r.marginalization_ms,
                             iterations=solve.iterations if solve is not None else 0, deadline_hit=hit,
                             frontend_wait_ms=fe_wait_ms, lag_ms=lag_ms, rss_mib=rss_mib())
                    if budget is not None:
                        budget.end_frame(solve.t_end_s if solve is not None else None, finish_s)
                    timing["frontend"].append(fed.compute_ms)
                    timing["frontend_wait"].append(fe_wait_ms)
                    timing["optimization"].append(r.optimization_ms)
                    timing["marginalization"].append(r.marginalization_ms)
                    timing["lag"].append(lag_ms)
                    iterations.append(solve.iterations if solve is not None else 0)
                    deadline_hits += hit
                    settled = settled + 1 if r.segment == segment else 0
                    segment = r.segment
                # real time: late frames are dropped once the window is past its warm-up
                feed.latest_only = may_drop and settled > cfg.warmup_frames
            feed.close()
            if _never_initialized(est, summary):
                raise EstimationError(f"the estimator never initialized in the {k} frames it was given "
                                      "(too short, too little motion, or too few features)")
            _write_window(est, w)
            if est.imu_residuals.samples:
                _imu_residual_event(est, w, summary, obs.t_ns)
            _end(summary, "completed", "max_frames" if max_frames is not None and k >= max_frames else "end of data")
        except (Exception, Interrupted) as err:   # Interrupted is a KeyboardInterrupt
            feed.close()     # the worker stops before the window is written
            stop = interruption_in(err)   # Interrupted, or raised inside a numba callback
            if stop is None:
                summary["error"] = str(err)
                _end(summary, "failed", f"{type(err).__name__}: {err}")
                log.error("run stopped at frame %d: %s", k, err)
                raise
            _end(summary, "interrupted", stop.signal_name)
            log.warning("run interrupted by %s at frame %d: writing the window", stop.signal_name, k)
            _write_window_interrupted(est, w)
            if stop is err:
                raise
            raise stop from err
        finally:
            feed.close()
            if bar is not None:
                bar.close()
            wall = time.perf_counter() - t_total
            live = est is not None and est.initialized
            data_s = float((obs.t_ns - int(seq.imu.t_ns[0])) * 1e-9) if k else 0.0
            summary.update({
                "frames": w.lines["frames"], "keyframes": w.lines["keyframes"],   # as the files hold them
                "frames_processed": k, "wall_s": wall, "data_s": data_s, "compile_s": compiling.wall_s,
                "realtime_factor": (data_s / (wall - compiling.wall_s)) if wall > compiling.wall_s else None,
                "line_delay_final_s": est.line_delay_s() if live else None,
                # t_imu = t_cam + offset: the calibrated, the search's correction and the online part
                "time_offset_final_s": est.offset_s + est.time_offset_s() if live else None,
                "time_offset_online_s": est.time_offset_s() if live and cfg.uses_time_offset else None,
                "segments": est.segment + 1 if est is not None else 0,
                # marginal standard deviations (and correlation) from the final window
                "calibration_uncertainty": _uncertainty(est) if live else None,
                "skipped_observations": est.skipped_observations if est is not None else 0,
                "imu_residuals": est.imu_residuals.report() if est is not None else None,
                # the knots the adaptive policy placed (None: uniform at knot_dt_s)
                "knots": est.knots.summary() if est is not None and est.knots is not None else None,
                "control_points": est.control_points_made if est is not None else 0,
                "skipped_input": dict(seq.extras.get("skipped") or {}),   # the loader's documented skips
                "timing_ms": {name: _stats(v) for name, v in timing.items() if name != "lag"},
                "pipeline": worker, "realtime": rt_cfg is not None, "frames_dropped": feed.dropped,
                "camera_period_s": period_s,
                "lag_ms": _lag_summary(timing["lag"], period_s),
                "iterations": _stats(iterations), "deadline_hits": int(deadline_hits),
                "rss_start_mib": rss_start, "rss_end_mib": rss_mib(), "peak_rss_mib": peak_rss_mib(),
                "peak_rss_children_mib": peak_rss_mib(children=True),
            })
            _write_summary(w, summary)
    return summary


def _imu_residual_event(est: CtrlVio, w: RunWriter, summary: dict, t_ns: int) -> None:
    """The window's IMU residual check (:mod:`.imu_residuals`) into ``events.log``: a warning
    when it disagrees with the noise model in use."""
    msg = est.imu_residuals.message()
    (log.warning if any(est.imu_residuals.disagrees()) else log.info)("%s", msg)
    _event(w, summary, t_ns, msg)


def _event(w: RunWriter, summary: dict, t_ns: int, msg: str) -> None:
    """One event: a line of ``events.log`` and an entry of ``summary.json``'s ``events``."""
    w.event(int(t_ns), msg)
    summary["events"].append(f"{int(t_ns)}: {msg}")


def _this_frames_solve(est: CtrlVio, t_process_s: float):
    """The window's solve stats if it solved during this frame's ``process`` (it may not have:
    a frame that re-initializes may end without one), else None."""
    st = getattr(est.window, "last_solve", None) if getattr(est, "window", None) is not None else None
    return st if st is not None and st.t_end_s >= t_process_s else None


def _write_summary(w: RunWriter, summary: dict) -> None:
    """The last write of a run; when the run already fails on an output error (a full disk), a
    second one for ``summary.json`` is logged so the first, which names its file, propagates."""
    try:
        w.summary(summary)
    except OutputError as err:
        if summary["status"] != "failed":
            raise
        log.error("%s", err)
