"""Offline batch estimation of a whole simulated fast rolling-shutter sequence with the factors
of ``gtsam_rsvio.factors`` in a plain gtsam graph and ``gtsam.LevenbergMarquardtOptimizer``.

Estimated: all spline control points (rotation + position, 0.05 s knots), the inverse depth of
every landmark (anchored at its first observation), one IMU bias per frame, and the line delay.
Factors: one rolling-shutter track factor per landmark (eq. 6, 7, 9; Cauchy, on the normalized
plane), stacked spline IMU factors (eq. 10), bias random walks (eq. 11), the gauge (position and
yaw of the first control point that supports the first frame, at the truth, so no alignment
is needed), soft line-delay bounds [0, 100] us/row, and weak priors (1 rad, 1 m) on every
control point so those that only negative line delays would reach are not singular.

Data: :func:`gtsam_rsvio.simulation.simulate` (profile ``fast-1`` by default: peak 5.5 rad/s,
IMU and pixel noise on, 0.5 px). Initial values: the truth fitted at 0.05 s knots, then
perturbed by a smooth random drift (correlated over ~0.5 s, like an initializer's error) of
10 cm and 3 degrees RMS, inverse depths off by 10 % RMS, biases zero, line delay 0.

Success (issue 4): |line delay - truth| < 1 us and trajectory position RMS < 2 cm (at the
frame times, between the first and last frame). Run::

    python examples/batch_rs_calibration.py              # fast-1, 5 s (about 25 s)
    python examples/batch_rs_calibration.py --duration 12 --profile fast-2
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import gtsam
import numpy as np

from gtsam_rsvio.evaluation.ape import posyaw_alignment
from gtsam_rsvio.factors import (
    RobustKernel,
    SplineLayout,
    Track,
    bias_random_walk_factor,
    gauge_prior_factors,
    line_delay_bounds_factor,
    rs_track_factor,
    spline_imu_factors,
)
from gtsam_rsvio.keys import DEFAULT_KEYS, bias_key, inv_depth_key, line_delay_key, pos_key, rot_key
from gtsam_rsvio.simulation import SimConfig, simulate
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.fit import fit_spline
from gtsam_rsvio.trajectory.so3 import exp_np, log_np
from gtsam_rsvio.trajectory.spline import SplitSpline


TD_RANGE_S = (-1e-4, 2e-4)  # line delays the visual factors' keys cover, s/row


def smooth_noise(rng, n, rms, corr_cp=10):
    """(n,3) smooth random drift: white noise low-passed over ~corr_cp control points, scaled
    to the given RMS per 3-vector."""
    w = rng.normal(size=(n + 4 * corr_cp, 3))
    kern = np.exp(-0.5 * (np.arange(-2 * corr_cp, 2 * corr_cp + 1) / corr_cp) ** 2)
    s = np.stack([np.convolve(w[:, c], kern, mode="valid")[:n] for c in range(3)], axis=1)
    return s * rms / np.sqrt(np.mean(np.sum(s ** 2, axis=1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="fast-1")
    ap.add_argument("--duration", type=float, default=5.0, help="sequence length, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--knot", type=float, default=0.05, help="estimator knot spacing, s")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--init-scale", type=float, default=1.0,
                    help="multiplies the initial perturbation (0: start at the fitted truth)")
    ap.add_argument("--td-init-us", type=float, default=0.0, help="initial line delay, us/row")
    ap.add_argument("--robust", default="cauchy", choices=["cauchy", "huber", "none"])
    ap.add_argument("--diagonal-damping", action="store_true",
                    help="lambda diag(H) instead of gtsam's default lambda I")
    ap.add_argument("--verbose", action="store_true", help="print gtsam's LM summary per iteration")
    args = ap.parse_args()

    t_wall = time.perf_counter()
    sim = simulate(SimConfig(profile=args.profile, duration_s=args.duration, seed=args.seed))
    seq = sim.sequence
    cam = sim.camera_configured
    td_true = sim.line_delay_true_s
    R_BC, p_BC = sim.T_B_C[:3, :3], sim.T_B_C[:3, 3]
    frames = list(seq.iter_features())
    t_frame = np.array([sim.frame_time_imu_s(k) for k in range(len(frames))])
    print(f"simulated {args.profile}, {args.duration} s: {len(frames)} frames, "
          f"{len(seq.imu)} IMU samples, line delay {td_true * 1e6:.3f} us/row "
          f"({time.perf_counter() - t_wall:.1f} s)")

    # ---- tracks: landmark id -> observations (frame, xy_norm, uv_raw)
    obs = defaultdict(list)
    for k, fr in enumerate(frames):
        for i, fid in enumerate(fr.feature_ids):
            obs[int(fid)].append((k, fr.xy_norm[i], fr.uv_raw[i]))
    obs = {j: o for j, o in obs.items() if len(o) >= 2}

    # ---- spline layout and initial values
    dt = args.knot
    # The factors' support covers line delays in TD_RANGE_S, wider than the physical bounds
    # [0, 100 us]: LM's trial steps can overshoot the soft bounds (seen: -13 us in the first
    # step), and a row time outside a factor's keys raises rather than using wrong control points.
    # The first frame lies in segment n_pre (negative line delays reach back before it); the
    # gauge prior goes on control point n_pre, which supports the first frame (a prior on a
    # control point that no measurement touches would fix nothing).
    n_pre = int(np.ceil(cam.height * -TD_RANGE_S[0] / dt)) + 1
    layout = SplineLayout(dt, t_frame[0] - n_pre * dt)
    t_end = t_frame[-1] + cam.height * TD_RANGE_S[1] + dt
    n_cp = int(np.floor((t_end - layout.t_origin_s) / dt)) + 4
    t_fit = np.arange(layout.t_origin_s, layout.t_origin_s + (n_cp - 3) * dt, 0.005)
    t_fit = t_fit[(t_fit >= sim.spline.t_min) & (t_fit < sim.spline.t_max)]
    ev = sim.spline.evaluate(t_fit)
    fitted = fit_spline(t_fit, ev.R_W_B, ev.p_W_B, dt, omega_B=ev.omega_B, t_origin_s=layout.t_origin_s)
    assert fitted.n >= n_cp - 1, (fitted.n, n_cp)
    rng = np.random.default_rng(args.seed + 7)
    n = fitted.n
    d_rot = smooth_noise(rng, n, np.deg2rad(3.0)) * args.init_scale
    d_pos = smooth_noise(rng, n, 0.10) * args.init_scale
    R0 = np.array([fitted.R_cp[k] @ exp_np(d_rot[k]) for k in range(n)])
    p0 = fitted.p_cp + d_pos
    init = SplitSpline(dt, layout.t_origin_s, R0, p0)

    values = gtsam.Values()
    init.insert_into(values)
    values.insert(line_delay_key(), DEFAULT_KEYS.line_delay_value(args.td_init_us * 1e-6))  # key in us/row
    for k in range(len(frames)):
        values.insert(bias_key(k), gtsam.imuBias.ConstantBias())

    # ---- factors
    graph = gtsam.NonlinearFactorGraph()
    sigma = 0.5 / cam.fx  # the simulated 0.5 px pixel noise, on the normalized plane
    robust = None if args.robust == "none" else RobustKernel(args.robust, 3.0)
    n_obs = 0
    for j, o in obs.items():
        f0, xy0, uv0 = o[0]
        # true inverse depth in the anchor camera, perturbed by 10 %
        te = sim.spline.evaluate(t_frame[f0] + uv0[1] * td_true)
        p_C = R_BC.T @ (te.R_W_B[0].T @ (sim.landmarks_W[j] - te.p_W_B[0]) - p_BC)
        values.insert(inv_depth_key(j), float(1.0 / p_C[2] * (1.0 + 0.1 * args.init_scale * rng.normal())))
        tr = Track(t_frame[f0], xy0, uv0[1], t_frame[[k for k, _, _ in o[1:]]],
                   np.array([xy for _, xy, _ in o[1:]]), np.array([uv[1] for _, _, uv in o[1:]]))
        graph.add(rs_track_factor(layout, (R_BC, p_BC), inv_depth_key(j), tr, sigma, robust=robust,
                                  line_delay_range_s=TD_RANGE_S))
        n_obs += tr.size
    noise = seq.imu_noise
    t_imu = to_rel_s(seq.imu.t_ns, sim.t0_ns)
    sel = (t_imu >= t_frame[0]) & (t_imu < init.t_max)
    imu_factors = spline_imu_factors(layout, t_imu[sel], seq.imu.gyro_rad_s[sel], seq.imu.acc_m_s2[sel],
                                     t_frame, [bias_key(k) for k in range(len(frames))], noise,
                                     g=seq.gravity_m_s2)
    for f in imu_factors:
        graph.add(f)
    for k in range(len(frames) - 1):
        graph.add(bias_random_walk_factor(bias_key(k), bias_key(k + 1), t_frame[k + 1] - t_frame[k], noise))
    for f in gauge_prior_factors(n_pre, fitted.R_cp[n_pre], fitted.p_cp[n_pre], 1e-4, 1e-4):
        graph.add(f)
    # control points that only support times outside the data (before the first frame, after
    # the last IMU sample) get weak priors (1 rad, 1 m) so the system is never singular; their
    # information is ~1e-8 of the data's on supported points
    for k in range(n):
        graph.add(gtsam.PriorFactorRot3(rot_key(k), gtsam.Rot3(R0[k]), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
        graph.add(gtsam.PriorFactorPoint3(pos_key(k), p0[k], gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    graph.add(line_delay_bounds_factor(0.0, 1e-4, 1e-7))
    print(f"graph: {len(obs)} landmarks ({n_obs} observations), {n} control points, "
          f"{len(imu_factors)} IMU factors ({int(sel.sum())} samples), {graph.size()} factors, "
          f"{values.size()} variables")

    def report(vals, label):
        est = SplitSpline.from_values(vals, dt, layout.t_origin_s, 0, n - 1)
        ee, tt = est.evaluate(t_frame), sim.spline.evaluate(t_frame)
        rms_p = np.sqrt(np.mean(np.sum((ee.p_W_B - tt.p_W_B) ** 2, axis=1)))
        T = posyaw_alignment(ee.p_W_B, tt.p_W_B)  # 4-dof (VIO gauge) aligned, as evo's posyaw
        p_al = ee.p_W_B @ T[:3, :3].T + T[:3, 3]
        rms_al = np.sqrt(np.mean(np.sum((p_al - tt.p_W_B) ** 2, axis=1)))
        rot = [np.linalg.norm(log_np(a.T @ b)) for a, b in zip(tt.R_W_B, ee.R_W_B)]
        err_t = np.linalg.norm(ee.p_W_B - tt.p_W_B, axis=1)
        q = np.linspace(0, len(t_frame) - 1, 6).astype(int)
        print("    position error at t = " + ", ".join(f"{t_frame[i]:.1f}s: {err_t[i] * 100:.1f}" for i in q) + " cm")
        td = DEFAULT_KEYS.line_delay_s(vals)
        print(f"{label}: line delay {td * 1e6:8.3f} us/row (error {(td - td_true) * 1e6:+.3f} us), "
              f"position RMS {rms_p * 100:.2f} cm ({rms_al * 100:.2f} cm posyaw-aligned), rotation RMS {np.degrees(np.sqrt(np.mean(np.square(rot)))):.3f} deg, "
              f"cost {graph.error(vals):.4g}")
        return td, rms_p

    report(values, "initial")
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(args.iterations)
    params.setRelativeErrorTol(1e-5)  # the cost reaches its floor in ~5 iterations
    # gtsam's default lambda I damping converged in ~10 iterations with the line delay key in
    # s/row (measured: 9, against 20 with --diagonal-damping); lambda I is not invariant to the
    # key's unit: with it in us/row, fast-2 4 s seed 3 took 19 iterations (0.091 us, 0.28 cm)
    params.setDiagonalDamping(args.diagonal_damping)
    if args.verbose:
        params.setVerbosityLM("SUMMARY")
    params.setAbsoluteErrorTol(0.0)
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = opt.optimize()
    print(f"LM: {opt.iterations()} iterations in {time.perf_counter() - t0:.1f} s")
    td, rms_p = report(result, "final  ")
    ok = abs(td - td_true) < 1e-6 and rms_p < 0.02
    print(f"line delay within 1 us: {abs(td - td_true) < 1e-6}; trajectory within 2 cm RMS: {rms_p < 0.02}"
          f" -> {'PASS' if ok else 'FAIL'} (total {time.perf_counter() - t_wall:.0f} s)")
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
