"""Reference trajectories the residual tests run on.

- :func:`run_estimator`: Ctrl-VIO with the current model (the estimator is driven frame by frame,
  as :func:`gtsam_rsvio.estimator.runner.run_sequence` does, without writing files). Every control
  point's last value before it leaves the window is recorded, so the result is one spline over
  the whole run (each part as the window last saw it), plus the frame poses for APE.
- :func:`groundtruth_spline`: a spline fitted to the sequence's ground truth (an oracle
  reference: tests of the residual statistics themselves, and the IMU study on real data).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.datasets.sequence import GroundTruth, Sequence
from gtsam_rsvio.errors import EstimationError, RsvioError
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.spline import SplitSpline

log = logging.getLogger(__name__)


@dataclass
class Reference:
    spline: SplitSpline
    source: str                      # "estimator" or "groundtruth"
    line_delay_s: float | None       # the estimator's final line delay (None for ground truth)
    frames: GroundTruth | None       # estimated frame poses (for APE), None for ground truth
    wall_s: float = 0.0
    events: tuple = ()
    time_offset_s: float | None = None   # the estimator's online offset (when it estimates one)


def run_estimator(seq: Sequence, config, max_seconds: float | None = None) -> Reference:
    """Run Ctrl-VIO over ``seq`` (the first ``max_seconds`` of camera frames) and collect its spline."""
    from gtsam_rsvio.estimator.ctrl_vio import CtrlVio
    from gtsam_rsvio.simulation.simulate import rot_to_quat_wxyz

    cfg = dataclasses.replace(config, gravity_m_s2=seq.gravity_m_s2)
    t0_ns = int(seq.imu.t_ns[0])
    est = CtrlVio(cfg, seq.calibration, seq.imu, seq.imu_noise, t0_ns)
    cps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    frames_t, frames_R, frames_p, events = [], [], [], []
    dt = origin = None
    t_start = time.perf_counter()
    for obs in seq.features:
        if max_seconds is not None and to_rel_s(obs.t_ns, t0_ns) > max_seconds:
            break
        try:
            r = est.process(obs)
        except (EstimationError, RuntimeError) as err:  # RuntimeError: gtsam (indeterminate system)
            events.append(f"{obs.t_ns}: stopped: {str(err).strip().splitlines()[0]}")
            log.warning("estimator stopped: %s", err)
            break
        if r.event:
            events.append(f"{obs.t_ns}: {r.event}")
            if r.event.startswith("re") or "reset" in r.event:
                cps.clear(); frames_t.clear(); frames_R.clear(); frames_p.clear()
        if r.initialized and est.spline is not None:
            s = est.spline
            if dt is None or s.dt_s != dt or s.t_origin_s != origin:
                cps.clear()
                dt, origin = s.dt_s, s.t_origin_s
            for j in range(s.n):
                cps[s.first_index + j] = (s.R_cp[j].copy(), s.p_cp[j].copy())
            if r.R_W_B is not None:
                frames_t.append(int(obs.t_ns)); frames_R.append(r.R_W_B); frames_p.append(r.p_W_B)
    if len(cps) < 4:
        raise EstimationError(f"the estimator did not initialize ({'; '.join(events) or 'no event'})")
    ks = sorted(cps)
    ks = ks[: next((i for i in range(1, len(ks)) if ks[i] != ks[i - 1] + 1), len(ks))]  # contiguous run
    spline = SplitSpline(dt, origin, np.array([cps[k][0] for k in ks]), np.array([cps[k][1] for k in ks]), ks[0])
    # poses for APE: the final spline sampled at about 20 Hz over the frames it covers (IMU clock)
    ts = np.arange(spline.t_min, spline.t_max, 0.05)
    ft = np.array(frames_t, dtype=np.int64)
    if len(ft):
        fs = to_rel_s(ft, t0_ns) + seq.calibration.time_offset_s + est.time_offset_s()
        ts = ts[(ts >= fs.min()) & (ts <= fs.max())]
    ev = spline.evaluate(ts)
    gt = GroundTruth(t0_ns + np.round(ts * 1e9).astype(np.int64), ev.p_W_B, rot_to_quat_wxyz(ev.R_W_B))
    return Reference(spline, "estimator", est.line_delay_s(), gt, time.perf_counter() - t_start, tuple(events),
                     est.time_offset_s() if cfg.estimate_time_offset else None)


def groundtruth_spline(seq: Sequence, dt_s: float | None = None) -> Reference:
    """Fit a spline to ``seq.groundtruth`` (IMU clock). Raises if there is none. Default knot
    spacing: 0.02 s, or two ground-truth sample intervals if that is longer (20 Hz -> 0.1 s)."""
    from gtsam_rsvio.trajectory.fit import fit_spline

    gt = seq.groundtruth
    if gt is None:
        raise RsvioError(f"{seq.name}: no ground truth for a ground-truth reference")
    t0_ns = int(seq.imu.t_ns[0])
    t = to_rel_s(gt.t_ns, t0_ns)
    if dt_s is None:
        dt_s = max(0.02, 2.0 * float(np.median(np.diff(t))))
    q = np.asarray(gt.q_W_B_wxyz, float)
    import gtsam

    R = np.array([gtsam.Rot3.Quaternion(*qi).matrix() for qi in q])
    step = max(1, int(round(dt_s / max(np.median(np.diff(t)), 1e-9) / 4)))  # >= 4 samples per knot
    sp = fit_spline(t[::step], R[::step], np.asarray(gt.p_W_B)[::step], dt_s)
    return Reference(sp, "groundtruth", None, None)


def apply_ape(ref: Reference, seq: Sequence) -> dict | None:
    """APE (SE(3)-aligned) of the estimated frame poses, when ground truth exists."""
    if ref.frames is None or seq.groundtruth is None or len(ref.frames.t_ns) < 3:
        return None
    from gtsam_rsvio.evaluation.ape import compute_ape

    try:
        return compute_ape(ref.frames, seq.groundtruth, "se3")
    except RsvioError as err:
        log.warning("APE failed: %s", err)
        return None
