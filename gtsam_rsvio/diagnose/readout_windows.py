"""The readout fit of :mod:`.gyro_readout` over a long clip, window by window.

One fit over a whole sequence is slow and silent: its cost grows with the observation pairs and
the gyro samples of every residual evaluation (a 60 s sequence ran 47 minutes). Here the clip's
frames are split into consecutive windows of ``window_s`` seconds (:func:`split_windows`; a clip
shorter than 1.5 windows stays one window, the single fit of before); each window is fitted on
its own (its frame and gyro times re-based to its first frame), the first from the offset
starts, every later one from its predecessor's solution in one solve (warm start: the offset,
rotation and bias change little from window to window). Each window's result is reported as it
ends. A window whose rolling-shutter sensitivity (``rs_px_per_ms``) is below
``min_sensitivity_px_per_ms`` rotated too little to measure the readout: it is reported, kept
out of the summary, and does not seed the next window.

A measurable window whose fit is implausible (:mod:`.readout_checks`: a gyro bias no gyroscope
has, a rotation far from the calibration's or from the other windows', a held hypothesis that
fits better) is set aside with its reasons (``ReadoutWindow.flags``), reported, kept out of the
summary, and does not seed the next window.

Summary over the windows kept (:meth:`WindowedReadout.summary`): the median readout, the
inverse-variance weighted mean with its formal standard error ``(sum 1/se_i^2)^-1/2`` and the
error that covers the windows' spread (the formal one times the Birge ratio,
:func:`.readout_checks.spread_check`: ``readout_mean_se_s``), the standard deviation across
windows and the median absolute deviation.

Measured (simulator fast-1, seed 3, 12 s of feature tracks from t = 2 s, 3 s windows, rotation
searched; one job on the shared 2 cores): the four windows 14.17 / 14.50 / 14.12 / 14.38 ms for
the true 14.15 ms (formal errors 0.07-0.08 ms), median 14.28 ms, spread 0.18 ms (std); CPU 111 s
for the first window (cold: rotation search, five offset starts, the global-shutter test from
each), 8-32 s for each warm-started one: about 7 CPU minutes for 60 s, with a line per window,
where one fit over the whole clip ran 47 minutes without a word.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtsam_rsvio.diagnose.gyro_readout import ReadoutFit, fit_readout
from gtsam_rsvio.diagnose.readout_checks import rotation_outliers, spread_check, window_flags
from gtsam_rsvio.errors import InputError, RsvioError

MIN_FRAMES_PER_WINDOW = 4
MIN_SENSITIVITY_PX_PER_MS = 0.1     # below: the Honor clip's 0.04 px/ms, readout not measurable


def split_windows(frame_t_s: np.ndarray, window_s: float) -> list[tuple[int, int]]:
    """``[(a, b), ...]`` frame index ranges (``b`` exclusive) of consecutive windows of
    ``window_s`` seconds from the first frame; the last window takes the remainder when it is
    shorter than half a window; ``window_s <= 0`` or a clip up to 1.5 windows: one window."""
    t = np.asarray(frame_t_s, dtype=np.float64)
    span = float(t[-1] - t[0]) if len(t) else 0.0
    if window_s <= 0 or span <= 1.5 * window_s:
        return [(0, len(t))]
    n = max(1, int(np.floor(span / window_s + 0.5)))
    edges = np.searchsorted(t, t[0] + window_s * np.arange(1, n))
    bounds = [0, *edges.tolist(), len(t)]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


@dataclass
class ReadoutWindow:
    """One window: frames ``[first_frame, end_frame)``, times from the clip's first frame [s]."""

    first_frame: int
    end_frame: int
    t_start_s: float
    t_end_s: float
    fit: ReadoutFit | None = None
    error: str | None = None              # why there is no fit (too few frames, no pairs, ...)
    measurable: bool = False
    flags: list = field(default_factory=list)   # why a measurable fit is implausible (readout_checks)

    @property
    def kept(self) -> bool:
        """Measurable and plausible: a window the summary uses."""
        return self.measurable and not self.flags

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("first_frame", "end_frame", "t_start_s", "t_end_s", "error", "measurable",
                                           "flags", "kept")}
        d["fit"] = None if self.fit is None else self.fit.as_dict()
        return d


@dataclass
class WindowedReadout:
    windows: list[ReadoutWindow]
    window_s: float
    settings: dict = field(default_factory=dict)

    def measurable(self) -> list[ReadoutWindow]:
        return [w for w in self.windows if w.measurable]

    def kept(self) -> list[ReadoutWindow]:
        return [w for w in self.windows if w.kept]

    def summary(self) -> dict:
        """Median, weighted mean with its formal error and the error that covers the spread, and
        the spread of the readout over the windows kept (module docstring)."""
        ok = self.kept()
        out = {"windows": len(self.windows), "measurable_windows": len(self.measurable()), "kept_windows": len(ok),
               "set_aside": [{"t_start_s": w.t_start_s, "flags": list(w.flags)} for w in self.windows if w.flags],
               "window_s": self.window_s}
        if not ok:
            return {**out, "readout_median_s": None, "readout_mean_s": None, "readout_mean_se_s": None,
                    "readout_mean_formal_se_s": None, "readout_birge_ratio": None, "spread_understated": None,
                    "spread_note": None,
                    "readout_spread_std_s": None, "readout_mad_s": None, "time_offset_median_s": None}
        r = np.array([w.fit.readout_s for w in ok])
        sc = spread_check(r, np.array([w.fit.readout_se_s for w in ok]))
        return {**out, "readout_median_s": float(np.median(r)),
                "readout_mean_s": sc["mean"] if sc["mean"] is not None else float(np.mean(r)),
                "readout_mean_se_s": sc["se"], "readout_mean_formal_se_s": sc["formal_se"],
                "readout_birge_ratio": sc["birge_ratio"], "spread_understated": sc["understated"],
                "spread_note": sc["note"],
                "readout_spread_std_s": float(np.std(r, ddof=1)) if len(r) > 1 else None,
                "readout_mad_s": float(np.median(np.abs(r - np.median(r)))),
                "time_offset_median_s": float(np.median([w.fit.time_offset_s for w in ok]))}

    def as_dict(self) -> dict:
        return {"summary": self.summary(), "windows": [w.as_dict() for w in self.windows], **self.settings}


def fit_readout_windows(observations, frame_t_s, gyro_t_s, gyro_rad_s, camera, window_s: float, *,
                        readout_axis: str = "v", R_G_C: np.ndarray | None = None, hold_rotation: bool = False,
                        hypotheses: dict | None = None, min_sensitivity_px_per_ms: float = MIN_SENSITIVITY_PX_PER_MS,
                        progress=None) -> WindowedReadout:
    """Fit every window of ``window_s`` seconds (module docstring); arguments as
    :func:`~.gyro_readout.fit_readout` (``R_G_C``: the known camera-to-gyro rotation, the start
    of every window, held with ``hold_rotation``). ``progress`` gets one line per window as it
    ends (and the fit's own lines)."""
    say = progress or (lambda msg: None)
    frame_t_s = np.asarray(frame_t_s, dtype=np.float64)
    gyro_t_s = np.asarray(gyro_t_s, dtype=np.float64)
    if len(frame_t_s) != len(observations):
        raise InputError(f"{len(frame_t_s)} frame times for {len(observations)} frames")
    ranges = split_windows(frame_t_s, window_s)
    out = WindowedReadout([], float(window_s),
                          {"readout_axis": readout_axis, "hold_rotation": hold_rotation,
                           "rotation_given": R_G_C is not None, "min_sensitivity_px_per_ms": min_sensitivity_px_per_ms})
    say(f"{len(ranges)} window(s) of {window_s:g} s over {frame_t_s[-1] - frame_t_s[0]:.1f} s, {len(frame_t_s)} frames")
    prev: ReadoutFit | None = None
    for i, (a, b) in enumerate(ranges):
        w = ReadoutWindow(a, b, float(frame_t_s[a] - frame_t_s[0]), float(frame_t_s[b - 1] - frame_t_s[0]))
        out.windows.append(w)
        tag = f"window {i + 1}/{len(ranges)} ({w.t_start_s:.1f}-{w.t_end_s:.1f} s, {b - a} frames)"
        if b - a < MIN_FRAMES_PER_WINDOW:
            w.error = f"{b - a} frames, fewer than {MIN_FRAMES_PER_WINDOW}"
            say(f"{tag}: skipped, {w.error}")
            continue
        t0 = frame_t_s[a]
        try:
            w.fit = fit_readout(observations[a:b], frame_t_s[a:b] - t0, gyro_t_s - t0, gyro_rad_s, camera,
                                readout_axis=readout_axis, R_G_C_init=R_G_C, hypotheses=hypotheses,
                                hold_rotation=hold_rotation, start=prev,
                                progress=(lambda m: say(f"  {m}")) if progress is not None else None)
        except RsvioError as err:
            w.error = str(err)
            say(f"{tag}: no fit ({err})")
            continue
        f = w.fit
        w.measurable = bool(f.rs_px_per_ms >= min_sensitivity_px_per_ms)
        if w.measurable:
            w.flags = window_flags(f, R_G_C, hold_rotation)
        if w.kept:
            prev = f
        say(f"{tag}: readout {f.readout_s * 1e3:.2f} +- {f.readout_se_s * 1e3:.2f} ms, offset "
            f"{f.time_offset_s * 1e3:.2f} ms, median residual {f.median_residual_px:.3f} px, sensitivity "
            f"{f.rs_px_per_ms:.2f} px/ms{'' if w.measurable else ' (below the bar: not measurable)'}"
            + (f"; set aside: {'; '.join(w.flags)}" if w.flags else ""))
    if not hold_rotation:
        # one rigid mount, one rotation: the windows kept so far against each other
        ok = out.kept()
        for w, flag in zip(ok, rotation_outliers([w.fit.R_G_C for w in ok])):
            if flag is not None:
                w.flags.append(flag)
                say(f"window at {w.t_start_s:.1f} s set aside: {flag}")
    return out


def readout_windows_from_clip(clip, frontend_config=None, window_s: float = 3.0, *, readout_axis: str = "v",
                              R_G_C: np.ndarray | None = None, hold_rotation: bool = False,
                              hypotheses: dict | None = None, margin_s: float = 0.06, progress=None):
    """Track a :class:`~gtsam_rsvio.datasets.phone.GyroVideo` once and fit its windows; the
    recorder's readout, when the clip has one, is tested as ``"recorder"`` in every window.
    Returns ``(WindowedReadout, observations)``."""
    from gtsam_rsvio.diagnose.gyro_readout import clip_fit_inputs

    obs, frame_t_s, gyro_t_s, hyp = clip_fit_inputs(clip, frontend_config, readout_axis, margin_s, hypotheses,
                                                    progress)
    res = fit_readout_windows(obs, frame_t_s, gyro_t_s,
                              clip.gyro_rad_s, clip.camera, window_s, readout_axis=readout_axis, R_G_C=R_G_C,
                              hold_rotation=hold_rotation, hypotheses=hyp, progress=progress)
    return res, obs
