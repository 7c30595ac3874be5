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
from pathlib import Path

import numpy as np

from gtsam_rsvio.compilation import watch_compilation
from gtsam_rsvio.datasets.sequence import Sequence
from gtsam_rsvio.errors import ConfigError, EstimationError, InputError, Interrupted, OutputError
from gtsam_rsvio.estimator.ctrl_vio import CtrlVio, EstimatorConfig, ImuExhausted
from gtsam_rsvio.estimator.interrupt import signals_raise
from gtsam_rsvio.estimator.preflight import TimeOffsetSearch, check_imu
from gtsam_rsvio.estimator.outputs import RunWriter

log = logging.getLogger(__name__)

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


#: the online offset's prior after a successful search: this many of its standard errors, at least
#: the floor (the search's errors on slow-1 reached 1.2 ms for a stated 0.33 ms)
SEARCH_PRIOR_SIGMAS = 3.0
SEARCH_PRIOR_FLOOR_S = 1.5e-3

#: a searched correction beyond both of these says the calibration's offset is wrong (a warning)
CONTRADICTED_OFFSET_S = 1e-3
CONTRADICTED_OFFSET_SIGMAS = 5.0


def _search_time_offset(frames, calib, imu, cfg: EstimatorConfig, w: RunWriter, summary: dict):
    """Hold frames back until the camera-IMU offset is found (:class:`.preflight.TimeOffsetSearch`);
    returns the frames to feed (the held ones first) and the calibration with the offset."""
    search = TimeOffsetSearch(calib, imu, cfg.time_offset_search_s, cfg.time_offset_init_s)
    for obs in frames:
        if search.add(obs):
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
            log.warning("%s", msg)
        else:
            log.info("%s", msg)
        calib = dataclasses.replace(calib, time_offset_s=calib.time_offset_s + corr)
    w.event(t_ns, msg)
    summary["events"].append(f"{t_ns}: {msg}")
    return itertools.chain(search.frames, frames), calib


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
            stop = isinstance(err, Interrupted)
            _end(summary, "interrupted" if stop else "failed",
                 err.signal_name if stop else f"{type(err).__name__}: {err}")
            summary.update({"frames": w.lines["frames"], "keyframes": w.lines["keyframes"]})
            _write_summary(w, summary)
        raise


def _never_initialized(est: CtrlVio, summary: dict) -> bool:
    return (est is None or not est.initialized) and summary["initialized_at_ns"] is None


def run_sequence(seq: Sequence, config: EstimatorConfig, out_dir, progress: bool = False,
                 max_frames: int | None = None, frontend=None, overwrite: bool = False) -> dict:
    """Run Ctrl-VIO over ``seq``; returns (and writes) the summary. ``frontend``: the
    :class:`~gtsam_rsvio.frontend.config.FrontendConfig` for a sequence of images (the dataset
    config's ``frontend:`` section; None = the paper's settings); unused on feature tracks.
    ``out_dir`` must be empty or absent unless ``overwrite`` (:func:`.outputs.prepare_run_dir`)."""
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
                             if getattr(seq.features, "config", None) is not None else None)}
    t_total = time.perf_counter()
    summary: dict = {"sequence": seq.name, "method": cfg.method, "status": "failed", "reason": None,
                     "frames": 0, "initialized_at_ns": None, "keyframes": 0, "events": [], "error": None}
    timing = {"frontend": [], "optimization": [], "marginalization": []}
    est = None   # made once the time offset search has run, inside the writer (events, signals)
    with (RunWriter(out_dir, resolved, overwrite=overwrite) as w, _summary_if_escaped(w, summary), signals_raise(),
          watch_compilation() as compiling):
        frames = iter(seq.features)
        t_first = int(seq.imu.t_ns[0])
        for msg in imu_events:
            w.event(t_first, msg)
            summary["events"].append(f"{t_first}: {msg}")
        summary["imu_check"] = imu_report
        if cfg.calibrate_time_offset:
            frames, calib = _search_time_offset(frames, calib, imu, cfg, w, summary)
            search = summary["time_offset_search"]
            if search["ok"] and cfg.uses_time_offset:
                # the online offset's prior says what the search measured: without it, the
                # window at rest let the offset wander to its 20 ms bound (slow-1) before motion
                # determined it
                cfg = dataclasses.replace(cfg, time_offset_prior_sigma_s=min(
                    cfg.time_offset_prior_sigma_s, max(SEARCH_PRIOR_SIGMAS * search["std_s"], SEARCH_PRIOR_FLOOR_S)))
        est = CtrlVio(cfg, calib, imu, imu_noise, t0_ns)
        n_total = len(seq.features) if hasattr(seq.features, "__len__") else None
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_total, desc=seq.name, unit="frame")
        k = 0
        try:
            while max_frames is None or k < max_frames:
                t_fe = time.perf_counter()
                try:
                    obs = next(frames)
                except StopIteration:
                    break
                fe_ms = (time.perf_counter() - t_fe) * 1e3
                try:
                    r = est.process(obs)
                except ImuExhausted as end:
                    # the IMU stream ends before this frame's rows: the end of the usable data
                    w.event(obs.t_ns, f"stopped: {end}")
                    summary["events"].append(f"{obs.t_ns}: stopped: {end}")
                    break
                k += 1
                if bar is not None:
                    bar.update(1)
                    if k % 20 == 0 and est.initialized:   # what the window holds, as it goes
                        bar.set_postfix(segment=est.segment, line_delay_us=f"{est.line_delay_s() * 1e6:.2f}",
                                        offset_ms=f"{(est.offset_s + est.time_offset_s()) * 1e3:.2f}", refresh=False)
                for t_ns, R, p in r.marginalized_keyframes:
                    w.keyframe(est.imu_stamp_ns(t_ns), R, p)
                if r.event:
                    w.event(obs.t_ns, r.event)
                    summary["events"].append(f"{obs.t_ns}: {r.event}")
                    if summary["initialized_at_ns"] is None and r.initialized:
                        summary["initialized_at_ns"] = int(obs.t_ns)
                for t_ns, R, p in r.recovered_frames:   # seen while (re-)initializing
                    w.frame(est.imu_stamp_ns(t_ns), R, p, r.segment)
                if r.initialized and r.R_W_B is not None:
                    w.frame(est.imu_stamp_ns(obs.t_ns), r.R_W_B, r.p_W_B, r.segment)
                    w.line_delay(obs.t_ns, r.line_delay_s)
                    w.timing(obs.t_ns, fe_ms, r.optimization_ms, r.marginalization_ms)
                    timing["frontend"].append(fe_ms)
                    timing["optimization"].append(r.optimization_ms)
                    timing["marginalization"].append(r.marginalization_ms)
            if _never_initialized(est, summary):
                raise EstimationError(f"the estimator never initialized in the {k} frames it was given "
                                      "(too short, too little motion, or too few features)")
            _write_window(est, w)
            _end(summary, "completed", "max_frames" if max_frames is not None and k >= max_frames else "end of data")
        except Interrupted as stop:
            _end(summary, "interrupted", stop.signal_name)
            log.warning("run interrupted by %s at frame %d: writing the window", stop.signal_name, k)
            _write_window_interrupted(est, w)
            raise
        except Exception as err:
            summary["error"] = str(err)
            _end(summary, "failed", f"{type(err).__name__}: {err}")
            log.error("run stopped at frame %d: %s", k, err)
            raise
        finally:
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
                "skipped_input": dict(seq.extras.get("skipped") or {}),   # the loader's documented skips
                "timing_ms": {name: _stats(v) for name, v in timing.items()},
            })
            _write_summary(w, summary)
    return summary


def _write_summary(w: RunWriter, summary: dict) -> None:
    """The last write of a run; when the run already fails on an output error (a full disk), a
    second one for ``summary.json`` is logged so the first, which names its file, propagates."""
    try:
        w.summary(summary)
    except OutputError as err:
        if summary["status"] != "failed":
            raise
        log.error("%s", err)
