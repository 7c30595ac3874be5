"""Reference trajectories the residual tests run on.

- :func:`run_estimator`: Ctrl-VIO with the current model (the estimator is driven frame by frame,
  as :func:`gtsam_rsvio.estimator.runner.run_sequence` does, without writing files). Every control
  point's last value before it leaves the window is recorded, so the result is one spline over
  the whole run (each part as the window last saw it), plus the frame poses for APE.
- :func:`refine_reference`: a batch solve over the whole (short) diagnosed stretch, started
  from the estimator's trajectory: a re-fitted spline (0.04 s knots), every track, one bias, the
  line delay, and the IMU sensor matrices; solved again with the tracks only the refined spline
  can triangulate (``REFINE_SOLVES``). The window's spline is stitched from control points
  frozen at different times: on clean medium-1 its gyro residual in the motion band is
  110-350x the white noise, the refined one's 0.03x; IMU-side tests need a reference that
  follows the motion.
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
from gtsam_rsvio.trajectory.knots import KnotLayout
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
    refined: bool = False                # batch-refined (refine_reference)


def run_estimator(seq: Sequence, config, max_seconds: float | None = None) -> Reference:
    """Run Ctrl-VIO over ``seq`` (the first ``max_seconds`` of camera frames) and collect its spline."""
    from gtsam_rsvio.estimator.ctrl_vio import CtrlVio
    from gtsam_rsvio.rotations import rot_to_quat_wxyz

    cfg = dataclasses.replace(config, gravity_m_s2=seq.gravity_m_s2)
    t0_ns = int(seq.imu.t_ns[0])
    est = CtrlVio(cfg, seq.calibration, seq.imu, seq.imu_noise, t0_ns)
    cps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    frames_t, frames_R, frames_p, events = [], [], [], []
    knots: dict[int, float] = {}    # knot index -> time, s (uniform or not: the estimator's layout)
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
                cps.clear(); frames_t.clear(); frames_R.clear(); frames_p.clear(); knots.clear()
        if r.initialized and est.spline is not None:
            s = est.spline
            k_s = range(s.first_index - 2, s.last_index + 1)
            t_k = s.knot_times()
            if any(k in knots and knots[k] != t for k, t in zip(k_s, t_k)):   # a new spline
                cps.clear()
                knots.clear()
            knots.update(zip(k_s, t_k.tolist()))
            for j in range(s.n):
                cps[s.first_index + j] = (s.R_cp[j].copy(), s.p_cp[j].copy())
            if r.R_W_B is not None:
                frames_t.append(int(obs.t_ns)); frames_R.append(r.R_W_B); frames_p.append(r.p_W_B)
    if len(cps) < 4:
        raise EstimationError(f"the estimator did not initialize ({'; '.join(events) or 'no event'})")
    ks = sorted(cps)
    ks = ks[: next((i for i in range(1, len(ks)) if ks[i] != ks[i - 1] + 1), len(ks))]  # contiguous run
    spline = SplitSpline.on_knots(KnotLayout([knots[k] for k in range(ks[0] - 2, ks[-1] + 1)], ks[0] - 2),
                                  np.array([cps[k][0] for k in ks]), np.array([cps[k][1] for k in ks]), ks[0])
    # poses for APE: the final spline sampled over the frames it covers (IMU clock)
    ts = np.arange(spline.t_min, spline.t_max, APE_SAMPLE_DT_S)
    ft = np.array(frames_t, dtype=np.int64)
    if len(ft):
        fs = to_rel_s(ft, t0_ns) + seq.calibration.time_offset_s + est.time_offset_s()
        ts = ts[(ts >= fs.min()) & (ts <= fs.max())]
    ev = spline.evaluate(ts)
    gt = GroundTruth(t0_ns + np.round(ts * 1e9).astype(np.int64), ev.p_W_B, rot_to_quat_wxyz(ev.R_W_B))
    return Reference(spline, "estimator", est.line_delay_s(), gt, time.perf_counter() - t_start, tuple(events),
                     est.time_offset_s() if cfg.uses_time_offset else None)


APE_SAMPLE_DT_S = 0.05          # the estimated trajectory is sampled at 20 Hz for APE
# prior sigmas of the IMU sensor matrices E_g, E_a (I + E scales and misaligns the axes): far
# above real devices. The diagonal of E is a scale error (a fraction), the off-diagonal a
# small-angle axis misalignment (rad)
INTRINSICS_SCALE_PRIOR_SIGMA = 0.05            # 5 %
INTRINSICS_MISALIGNMENT_PRIOR_SIGMA_RAD = 0.05
REFIT_SAMPLE_DT_S = 0.005       # the estimator's spline is sampled this densely for the re-fit
REFIT_EDGE_S = 1e-6             # samples stay this far inside the spline's valid span
OUTLIER_CHI2 = 25.0             # (5 sigma)^2 on one observation: the track leaves the refinement
# solves of the refinement: tracks the estimator's row poses could not triangulate are tried
# again on the refined spline and the problem solved again. The estimator's spline over a static
# start is poorly determined (medium-1 seed 104, 5.5 % outlier tracks: the static initializer's
# tilt is 0.41 deg off, the accelerometer bias unobservable at rest; while the first moving frames
# share the window with the static ones the whole window tilts to 1.8 deg off at 2.25 s, and the
# static control points leave the window together at 2.35 s, frozen 1.2 deg off; 0.02-0.15 deg
# from 2.8 s on). A track seen across that step does not triangulate within ``max_reproj_norm``,
# so the first solve had no vision over the start: 0.12 deg left there, residual sigma 0.82 px
# in its first 0.25 s against 0.57 px at 2.5-3 s, 11 tracks flagged as outliers that the ground
# truth does not flag (the visual tests skipped the first second). The second solve takes in 103
# more tracks: 0.066 deg, 0.58 px, no track flagged that the ground truth does not flag
REFINE_SOLVES = 2


def intrinsics_prior_sigmas() -> np.ndarray:
    """(18,) prior sigmas of ``[E_g, E_a]`` (each 3x3 row-major, as the IMU factors' key holds
    them): :data:`INTRINSICS_SCALE_PRIOR_SIGMA` on the diagonals, the misalignment's elsewhere."""
    one = np.full((3, 3), INTRINSICS_MISALIGNMENT_PRIOR_SIGMA_RAD)
    np.fill_diagonal(one, INTRINSICS_SCALE_PRIOR_SIGMA)
    return np.concatenate([one.ravel(), one.ravel()])


def refine_reference(seq: Sequence, ref: Reference, config, knot_dt_s: float = 0.04,
                     max_iterations: int = 15, imu_intrinsics: bool = True) -> Reference:
    """Batch-refine the estimator's trajectory over its whole span (module docstring).

    The problem is the window's (eq. 13) without marginalization: spline control points at
    ``knot_dt_s``, one IMU bias, the line delay (started at the estimator's) and one inverse
    depth per track of two or more observations, triangulated from the estimator's row poses;
    gauge on the pose at the first time, weak priors on the bias (1 m/s^2, 0.1 rad/s) and the
    line delay (as the estimator's). With ``imu_intrinsics`` the IMU factors carry sensor
    matrices E_g, E_a (key ``k0``, prior :func:`intrinsics_prior_sigmas`): the spline then
    follows the vision where the raw IMU disagrees with it by a scale or misalignment, instead
    of bending to the IMU (measured on medium-1 with a hidden 0.5 % scale: without them the
    refined spline absorbed 90 % of it). Solved by the window's LM
    (:mod:`gtsam_rsvio.estimator.window`).
    """
    import gtsam

    from gtsam_rsvio import factors as fx
    from gtsam_rsvio.estimator.landmarks import triangulate_on_spline
    from gtsam_rsvio.estimator.window import FactorWindow, SolverConfig
    from gtsam_rsvio.factors.gauge import spline_gauge_prior_factor
    from gtsam_rsvio.factors.visual_batch import VisualBatch
    from gtsam_rsvio.keys import DEFAULT_KEYS, bias_key, imu_intrinsics_key, inv_depth_key, line_delay_key
    from gtsam_rsvio.trajectory.fit import fit_spline

    t_wall = time.perf_counter()
    coarse = ref.spline
    cal = seq.calibration
    t0_ns = int(seq.imu.t_ns[0])
    ts = np.arange(coarse.t_min + REFIT_EDGE_S, coarse.t_max - REFIT_EDGE_S, REFIT_SAMPLE_DT_S)
    ev = coarse.evaluate(ts)
    fine = fit_spline(ts, ev.R_W_B, ev.p_W_B, knot_dt_s, omega_B=ev.omega_B)
    layout = fine.layout
    td0 = float(ref.line_delay_s or 0.0)
    lo, hi = config.line_delay_bounds_s
    H_px = cal.camera.height
    focal = 0.5 * (cal.camera.fx + cal.camera.fy)
    batch = VisualBatch("rs", layout, np.asarray(cal.T_B_C), config.visual_sigma_px / focal,
                        fx.RobustKernel(config.robust_kind, config.robust_k),
                        line_delay_range_s=(lo - 0.1 * (hi - lo) - 1e-7, hi + 0.1 * (hi - lo) + 1e-7))
    w = FactorWindow(batch)
    fine.insert_into(w.values)
    w.values.insert(bias_key(0), gtsam.imuBias.ConstantBias())
    w.values.insert(line_delay_key(), DEFAULT_KEYS.line_delay_value(td0))
    w.add(fx.line_delay_prior_factor(config.line_delay_init_s, config.line_delay_prior_sigma_s), "ld")
    w.add(fx.line_delay_bounds_factor(lo, hi, sigma_s=1e-9), "ld")
    w.add(gtsam.PriorFactorConstantBias(bias_key(0), gtsam.imuBias.ConstantBias(),
                                        gtsam.noiseModel.Diagonal.Sigmas(np.array([1.0] * 3 + [0.1] * 3))), "bias")
    t_imu = to_rel_s(seq.imu.t_ns, t0_ns)
    m = (t_imu >= fine.t_min) & (t_imu < fine.t_max)
    k_imu = None
    if imu_intrinsics:
        k_imu = imu_intrinsics_key()
        w.values.insert(k_imu, np.zeros(18))
        w.add(gtsam.PriorFactorVector(k_imu, np.zeros(18), gtsam.noiseModel.Diagonal.Sigmas(intrinsics_prior_sigmas())),
              "intrinsics")
    w.add_all(fx.spline_imu_factors(layout, t_imu[m], seq.imu.gyro_rad_s[m], seq.imu.acc_m_s2[m],
                                    [float(t_imu[m][0])], [bias_key(0)], seq.imu_noise, seq.gravity_m_s2,
                                    intrinsics_key=k_imu), "imu")
    t_g = float(ts[0]) + knot_dt_s
    eg = fine.evaluate(t_g)
    w.add(spline_gauge_prior_factor(layout, t_g, eg.R_W_B[0], eg.p_W_B[0]), "gauge")
    # tracks: every observation whose rows stay inside the spline for td in its range
    off = cal.time_offset_s + (ref.time_offset_s or 0.0)
    obs: dict[int, list] = {}
    for fr in seq.features:
        t_f = float(to_rel_s(fr.t_ns, t0_ns)) + off
        if t_f < fine.t_min + knot_dt_s or t_f + H_px * batch.line_delay_range_s[1] >= fine.t_max - knot_dt_s:
            continue
        ok = (np.isfinite(fr.xy_norm).all(axis=1) & (fr.uv_raw[:, 1] >= 0) & (fr.uv_raw[:, 1] <= H_px - 1))
        for fid, xy, uv in zip(fr.feature_ids[ok], fr.xy_norm[ok], fr.uv_raw[ok]):
            obs.setdefault(int(fid), []).append((t_f, xy, float(uv[1])))
    candidates = [(fid, o) for fid, o in obs.items() if len(o) >= 2]
    e0 = e1 = None
    it = 0
    for solve in range(REFINE_SOLVES):
        if solve > 0:   # triangulate what was rejected again, on the refined spline
            fine.read_from(w.values)
        td = DEFAULT_KEYS.line_delay_s(w.values)
        rejected = []
        if candidates:
            t_all = np.array([t + r * td for _, o in candidates for t, _, r in o])
            xy_all = np.array([xy for _, o in candidates for _, xy, _ in o])
            ptr = np.concatenate([[0], np.cumsum([len(o) for _, o in candidates])])
            lam = triangulate_on_spline(fine, cal.T_B_C, t_all, xy_all, ptr, config.triangulation)
            for (fid, o), l in zip(candidates, lam):
                if np.isnan(l):
                    rejected.append((fid, o))
                    continue
                w.values.insert(inv_depth_key(fid), float(l))
                batch.set_track(inv_depth_key(fid), fx.Track(o[0][0], o[0][1], o[0][2], np.array([x[0] for x in o[1:]]),
                                                             np.array([x[1] for x in o[1:]]),
                                                             np.array([x[2] for x in o[1:]])))
        if solve > 0 and len(rejected) == len(candidates):
            break
        log.info("refined reference, solve %d: %d tracks added, %d not triangulated", solve,
                 len(candidates) - len(rejected), len(rejected))
        candidates = rejected
        e_start, e1, n_it = w.optimize(SolverConfig(max_iterations=max_iterations, relative_error_tol=1e-6))
        e0 = e_start if e0 is None else e0
        it += n_it
        # tracks with an observation beyond 5 sigma pull the spline even through the robust kernel
        # (measured: a hidden 5.5 % of outlier tracks was then counted as 9.5 %): solve again without
        # them; the residual tests still see every track
        drop = [k for k, x2 in w.observation_chi2().items() if x2.size and float(x2.max()) > OUTLIER_CHI2]
        for k in drop:
            batch.remove(k)
            w.values.erase(k)
        if drop:
            _, e1, it2 = w.optimize(SolverConfig(max_iterations=max_iterations, relative_error_tol=1e-6))
            it += it2
    fine.read_from(w.values)
    log.info("refined reference: %d tracks, error %.4g -> %.4g in %d iterations", len(batch), e0, e1, it)
    return Reference(fine, "estimator", DEFAULT_KEYS.line_delay_s(w.values), ref.frames,
                     ref.wall_s + time.perf_counter() - t_wall, ref.events, ref.time_offset_s, True)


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
