"""A user's own incremental pipeline: gtsam's iSAM2, frame by frame, with this package's
rolling-shutter visual factors and spline IMU factors in a graph of its own.

Nothing of the package's estimator is used: the script keeps its own graph and keyframe-free
bookkeeping, and takes from :mod:`gtsam_rsvio.factors` only the factors and helpers a GTSAM user
would pick up:

- keys: a :class:`~gtsam_rsvio.keys.KeyScheme` (``R``/``P`` control points, ``B`` biases, ``L``
  inverse depths, ``D`` line delay in us/row: the scheme converts, so the line delay's Hessian
  entry is O(1) and iSAM2's relinearization threshold sees it move), leaving the default
  ``r``/``p`` characters free for the user's own keys;
- per new frame: control points up to the frame's last row at the largest line delay (initial
  values by constant velocity from the spline's state at the previous frame time, the newest the
  IMU determines, with :func:`~gtsam_rsvio.factors.weak_priors`), the stacked spline IMU factors
  (eq. 10) of the IMU samples since the previous frame, a bias random walk (eq. 11), and one
  :func:`~gtsam_rsvio.factors.rs_reprojection_factor` (eq. 6, 7, 9; Cauchy) per observation of
  every landmark that is in the graph; a landmark enters with ``MIN_OBS`` observations,
  ``MIN_PARALLAX_RAD`` of parallax and a triangulation from the current estimate that reprojects
  within ``GATE_PX``;
- once, at the first frame: :func:`~gtsam_rsvio.factors.minimal_priors` (gauge at the first frame
  time, first bias, a weak line-delay prior) and soft line-delay bounds [0, 100] us/row;
- until ``BOOT_LANDMARKS`` landmarks are in, the graph is solved by Levenberg-Marquardt each
  frame (damped: while the line delay is barely observable, iSAM2's undamped Gauss-Newton jumped
  it to 135 us and diverged); then ``isam.update(new_factors, new_values)`` per frame, QR
  (gtsam's Cholesky declared the early window indeterminate), relinearization checked every
  update with thresholds per key type (``ISAM2ThresholdMap``: 0.01 rad, 1 cm, 0.005 1/m,
  5 us/row, bias 0.01).

Measured (fast-1, 4 s, seed 0, this 2-core machine shared with other jobs): line delay 29.513
us/row against 29.470, position RMS 0.35 cm, 122 s wall / 62 s CPU, median 0.9 s per iSAM2
update at ~100 landmarks (every relinearization of the line delay relinearizes every visual
factor, hence its 5 us/row threshold; at 0.5 us/row: 1.7 s per update, +0.101 us, 0.60 cm).
The settings are the measured working point, not a robust recipe: handing over to iSAM2 at 30
landmarks diverged, with Gauss-Newton and with iSAM2's Dogleg (``--dogleg``).

The initial state at the first frame (pose, velocity, angular velocity) comes from the
simulator's truth, standing in for the user's initializer; the line delay starts at 0.
Data: :func:`gtsam_rsvio.simulation.simulate`, profile ``fast-1`` by default (IMU and pixel noise
on, 0.5 px). Success: the final line delay within 1 us of the truth. Run::

    python examples/isam2_rs_pipeline.py                      # fast-1, 4 s
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import gtsam
import numpy as np

from gtsam_rsvio import factors as fx
from gtsam_rsvio.keys import KeyScheme
from gtsam_rsvio.simulation import SimConfig, simulate
from gtsam_rsvio.timeutil import to_rel_s
from gtsam_rsvio.trajectory.so3 import exp_np

KEYS = KeyScheme(rot="R", pos="P", bias="B", inv_depth="L", line_delay="D", time_offset="O", imu_intrinsics="K")
TD_RANGE_S = (-2e-5, 1.5e-4)   # line delays the visual factors' keys cover (clamped outside), s/row
TD_BOUNDS_S = (0.0, 1e-4)      # soft physical bounds, s/row
MIN_OBS = 4                    # observations before a landmark enters the graph
MIN_PARALLAX_RAD = np.deg2rad(0.5)  # between its first and last ray
MAX_NEW_PER_FRAME = 8          # landmarks entering per frame
GATE_PX = 10.0                 # triangulation gate (the RS error at line delay 0 is ~10 px)
MAX_LANDMARKS = 150            # landmarks in the graph (no landmark ever leaves)
BOOT_LANDMARKS = 40            # batch LM until this many landmarks are in, then iSAM2
PIXEL_SIGMA_PX = 0.5           # the simulator's pixel noise
LINE_DELAY_RELIN_US = 5.0      # iSAM2 relinearizes every visual factor when the line delay moves this far


def relinearization_thresholds(scale: float = 1.0) -> gtsam.ISAM2ThresholdMap:
    """Per key type (the scheme's characters): rad, m, bias, 1/m, us/row."""
    m = gtsam.ISAM2ThresholdMap()
    for c, th in ((KEYS.rot, [0.01] * 3), (KEYS.pos, [0.01] * 3), (KEYS.bias, [0.01] * 6),
                  (KEYS.inv_depth, [0.005]), (KEYS.line_delay, [LINE_DELAY_RELIN_US])):
        th = [x * scale for x in th]
        m.insert((c, np.array(th, dtype=np.float64)))
    return m


def triangulate_inv_depth(spline, obs, td_s, R_BC, p_BC, gate):
    """Inverse depth along the anchor's ray (anchor camera z) from all observations of a landmark
    (rays from the current estimate, rows at the current line delay): least squares on the rays'
    perpendicular distances. None without MIN_PARALLAX_RAD between the anchor's and the last
    ray, behind the camera, or when a reprojection misses by more than ``gate`` (normalized)."""
    rays = []
    for t_f, xy, row in obs:
        ev = spline.evaluate(t_f + row * td_s)
        R_WC = ev.R_W_B[0] @ R_BC
        rays.append((ev.R_W_B[0] @ p_BC + ev.p_W_B[0], R_WC, np.array([xy[0], xy[1], 1.0])))
    if len(rays) < 2:
        return None
    c_a, R_a, f_a = rays[0]
    w_a = R_a @ f_a
    u_last = rays[-1][1] @ rays[-1][2]
    cos = w_a @ u_last / (np.linalg.norm(w_a) * np.linalg.norm(u_last))
    num = den = 0.0
    for c_n, R_n, f_n in rays[1:]:
        u = R_n @ f_n
        u /= np.linalg.norm(u)
        P = np.eye(3) - np.outer(u, u)
        num -= w_a @ P @ (c_a - c_n)
        den += w_a @ P @ w_a
    if np.arccos(min(cos, 1.0)) < MIN_PARALLAX_RAD or den <= 0.0:
        return None
    depth = num / den
    if not 0.3 < depth < 60.0:
        return None
    p_W = c_a + depth * w_a
    for c_n, R_n, f_n in rays:
        p_C = R_n.T @ (p_W - c_n)
        if p_C[2] <= 0 or np.linalg.norm(p_C[:2] / p_C[2] - f_n[:2]) > gate:
            return None
    return 1.0 / depth


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="fast-1")
    ap.add_argument("--duration", type=float, default=4.0, help="sequence length, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--knot", type=float, default=0.05, help="knot spacing, s")
    ap.add_argument("--robust", default="cauchy", choices=["cauchy", "huber"])
    ap.add_argument("--robust-k", type=float, default=3.0, help="kernel threshold, sigmas")
    ap.add_argument("--dogleg", action="store_true", help="iSAM2's Dogleg instead of Gauss-Newton")
    ap.add_argument("--delta", type=float, default=0.1, help="Dogleg's initial trust region")
    ap.add_argument("--relin-skip", type=int, default=1, help="iSAM2 relinearizeSkip")
    ap.add_argument("--relin-scale", type=float, default=1.0, help="multiplies the relinearization thresholds")
    ap.add_argument("--boot", type=int, default=BOOT_LANDMARKS, help="landmarks before iSAM2 takes over")
    ap.add_argument("--min-obs", type=int, default=MIN_OBS, help="observations before a landmark enters")
    ap.add_argument("--factorization", default="QR", choices=["CHOLESKY", "QR"])
    args = ap.parse_args(argv)

    t_wall = time.perf_counter()
    sim = simulate(SimConfig(profile=args.profile, duration_s=args.duration, seed=args.seed))
    seq, cam = sim.sequence, sim.camera_configured
    R_BC, p_BC = sim.T_B_C[:3, :3], sim.T_B_C[:3, 3]
    frames = list(seq.iter_features())
    t_frame = np.array([sim.frame_time_imu_s(k) for k in range(len(frames))])
    t_imu = to_rel_s(seq.imu.t_ns, sim.t0_ns)
    td_true = sim.line_delay_true_s
    sigma = PIXEL_SIGMA_PX / cam.fx
    robust = fx.RobustKernel(args.robust, args.robust_k)
    print(f"simulated {args.profile}, {args.duration} s: {len(frames)} frames, line delay "
          f"{td_true * 1e6:.3f} us/row ({time.perf_counter() - t_wall:.1f} s)")

    dt = args.knot
    n_pre = int(np.ceil(cam.height * -TD_RANGE_S[0] / dt)) + 1
    layout = fx.SplineLayout(dt, t_frame[0] - n_pre * dt)

    # the user's initializer: truth state at the first frame, constant velocity around it
    ev0 = sim.spline.evaluate(t_frame[0])
    R0, p0, v0, w0 = ev0.R_W_B[0], ev0.p_W_B[0], ev0.v_W_B[0], ev0.omega_B[0]

    def cv_initial(k):  # control point k sits near knot k - 1
        tau = layout.t_origin_s + (k - 1) * dt - t_frame[0]
        return R0 @ exp_np(w0 * tau), p0 + v0 * tau

    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearization_thresholds(args.relin_scale))
    params.relinearizeSkip = args.relin_skip
    if args.dogleg:
        dogleg = gtsam.ISAM2DoglegParams()
        dogleg.setInitialDelta(args.delta)
        params.setOptimizationParams(dogleg)
    params.findUnusedFactorSlots = True
    params.setFactorization(args.factorization)
    isam = None                               # created at the bootstrap
    pending = gtsam.NonlinearFactorGraph()    # the graph until then
    lm_params = gtsam.LevenbergMarquardtParams()
    lm_params.setMaxIterations(8)
    estimate = gtsam.Values()
    n_cp = 0                                  # control points 0 .. n_cp - 1 exist
    obs = defaultdict(list)                   # landmark id -> [(t_frame, xy, row)]
    in_graph: set[int] = set()
    update_ms = []

    for k, fr in enumerate(frames):
        new_f, new_v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        # control points up to the last row at the largest line delay of the range
        t_need = t_frame[k] + cam.height * TD_RANGE_S[1]
        need = int(layout.segment(t_need)[0][0]) + 4
        if k > 0 and need > n_cp:  # the newest state the IMU determines: the previous frame time
            seg = int(layout.segment(t_frame[k - 1])[0][0])
            ev_k = fx.spline_from_values(estimate, layout, seg, seg + 3, KEYS).evaluate(t_frame[k - 1])
            state = (t_frame[k - 1], ev_k.R_W_B[0], ev_k.p_W_B[0], ev_k.v_W_B[0], ev_k.omega_B[0])
        for c in range(n_cp, need):
            if k == 0:
                R_c, p_c = cv_initial(c)
            else:  # constant velocity from that state (control point c sits near knot c - 1)
                tau = layout.t_origin_s + (c - 1) * dt - state[0]
                R_c, p_c = state[1] @ exp_np(state[4] * tau), state[2] + state[3] * tau
            new_v.insert(KEYS.rot_key(c), gtsam.Rot3(R_c))
            new_v.insert(KEYS.pos_key(c), gtsam.Point3(p_c))
        n_cp = max(n_cp, need)
        new_f.push_back(fx.weak_priors(new_v, KEYS))
        # bias of this frame, its random walk and the IMU samples since the previous frame
        b_prev = estimate.atConstantBias(KEYS.bias_key(k - 1)) if k > 0 else gtsam.imuBias.ConstantBias()
        new_v.insert(KEYS.bias_key(k), b_prev)
        if k == 0:
            new_v.insert(KEYS.line_delay_key(), KEYS.line_delay_value(0.0))
        else:
            sel = (t_imu >= t_frame[k - 1]) & (t_imu < t_frame[k])
            for f in fx.spline_imu_factors(layout, t_imu[sel], seq.imu.gyro_rad_s[sel], seq.imu.acc_m_s2[sel],
                                           [t_frame[k - 1]], [KEYS.bias_key(k - 1)], seq.imu_noise,
                                           g=seq.gravity_m_s2, keys=KEYS):
                new_f.add(f)
            new_f.add(fx.bias_random_walk_factor(KEYS.bias_key(k - 1), KEYS.bias_key(k),
                                                 t_frame[k] - t_frame[k - 1], seq.imu_noise))
        # visual factors: landmarks in the graph get one factor per new observation
        td_est = KEYS.line_delay_s(estimate) if k > 0 else 0.0
        current = None
        n_new = 0
        for i, j in enumerate(fr.feature_ids):
            j = int(j)
            if not np.isfinite(fr.xy_norm[i]).all():
                continue
            obs[j].append((t_frame[k], fr.xy_norm[i], fr.uv_raw[i, 1]))
            o = obs[j]
            targets = []
            if j in in_graph:
                targets = [o[-1]]
            elif (len(o) >= args.min_obs and k > 0 and n_new < MAX_NEW_PER_FRAME
                  and len(in_graph) < MAX_LANDMARKS):
                if current is None:
                    current = fx.spline_from_values(estimate, layout, 0, n_cp_prev - 1, KEYS)
                lam = triangulate_inv_depth(current, [x for x in o if x[0] + x[2] * max(td_est, 0) < current.t_max],
                                            max(td_est, 0.0), R_BC, p_BC, GATE_PX / cam.fx)
                if lam is None:
                    continue
                n_new += 1
                new_v.insert(KEYS.inv_depth_key(j), float(lam))
                new_f.add(gtsam.PriorFactorDouble(KEYS.inv_depth_key(j), float(lam),
                                                  gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
                in_graph.add(j)
                targets = o[1:]
            for t_b, xy_b, row_b in targets:
                new_f.add(fx.rs_reprojection_factor(layout, (R_BC, p_BC), KEYS.inv_depth_key(j), o[0],
                                                    (t_b, xy_b, row_b), sigma, robust=robust,
                                                    line_delay_range_s=TD_RANGE_S, keys=KEYS))
        if k == 0:
            everything = gtsam.Values(new_v)
            new_f.push_back(fx.minimal_priors(everything, layout, t_frame[0], keys=KEYS, weak=False))
            new_f.add(fx.line_delay_bounds_factor(*TD_BOUNDS_S, sigma_s=1e-7, keys=KEYS))
        t0 = time.perf_counter()
        if isam is None:  # bootstrap: batch LM (damped) on the graph so far, warm-started
            pending.push_back(new_f)
            start = gtsam.Values(estimate)
            start.insert(new_v)
            estimate = gtsam.LevenbergMarquardtOptimizer(pending, start, lm_params).optimize()
            if len(in_graph) >= args.boot:
                isam = gtsam.ISAM2(params)
                isam.update(pending, estimate)
                print(f"  frame {k:3d}: bootstrap done ({len(in_graph)} landmarks), iSAM2 from here")
        else:
            isam.update(new_f, new_v)
            estimate = isam.calculateEstimate()
        update_ms.append(1e3 * (time.perf_counter() - t0))
        n_cp_prev = n_cp
        if k % 10 == 0 or k == len(frames) - 1:
            seg = int(layout.segment(t_frame[k])[0][0])
            p_err = np.linalg.norm(fx.spline_from_values(estimate, layout, seg, seg + 3, KEYS).evaluate(t_frame[k]).p_W_B[0]
                                   - sim.spline.evaluate(t_frame[k]).p_W_B[0])
            print(f"  frame {k:3d} t={t_frame[k]:5.2f} s: line delay {KEYS.line_delay_s(estimate) * 1e6:7.3f} us/row, "
                  f"position error {p_err * 100:5.2f} cm, {len(in_graph)} landmarks, update {update_ms[-1]:.0f} ms")

    if isam is None:
        print("never bootstrapped: too few landmarks")
        return 1
    for _ in range(3):  # a few more relinearizations at the end
        isam.update()
    estimate = isam.calculateEstimate()
    spline = fx.spline_from_values(estimate, layout, 0, n_cp - 1, KEYS)
    t_eval = t_frame[t_frame < spline.t_max]
    err = np.linalg.norm(spline.evaluate(t_eval).p_W_B - sim.spline.evaluate(t_eval).p_W_B, axis=1)
    td = KEYS.line_delay_s(estimate)
    ok = abs(td - td_true) < 1e-6
    print(f"line delay {td * 1e6:.3f} us/row (truth {td_true * 1e6:.3f}, error {(td - td_true) * 1e6:+.3f} us); "
          f"position RMS {np.sqrt(np.mean(err ** 2)) * 100:.2f} cm over {len(t_eval)} frames; "
          f"iSAM2 update median {np.median(update_ms):.0f} ms, max {np.max(update_ms):.0f} ms; "
          f"{isam.getFactorsUnsafe().size()} factors")
    print(f"line delay within 1 us: {ok} -> {'PASS' if ok else 'FAIL'} (total {time.perf_counter() - t_wall:.0f} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
