"""Microseconds per linearize() for each factor kind, and one full window's linearization.

Window (issue 4): 11 frames at 20 Hz, 150 features (one RS track factor each, Cauchy, ~8.5
target observations per track, ~29 keys), 0.05 s knots, 200 Hz IMU (one stacked factor per
segment and bias), bias walks, gauge and line-delay priors. Data: the noise-free
``factors.synthetic.make_window`` at the truth (the cost of linearize() does not depend on the
state). Bar: the window's full linearization <= 50 ms on this
machine. Run: ``python benchmarks/factors.py`` (``--profile`` prints a cProfile of the window).
"""

from __future__ import annotations

import argparse
import json
import time

import gtsam
import numpy as np

from gtsam_rsvio.factors import (
    ImuNoise,
    RobustKernel,
    SplineLayout,
    bias_random_walk_factor,
    cv_track_factor,
    gauge_prior_factors,
    gs_track_factor,
    line_delay_bounds_factor,
    line_delay_prior_factor,
    preintegrate,
    rs_reprojection_factor,
    rs_track_factor,
    spline_imu_factors,
    spline_preintegration_factor,
)
from gtsam_rsvio.factors.synthetic import make_window, window_track, window_values
from gtsam_rsvio.keys import bias_key, inv_depth_key

NOISE = ImuNoise(gyroscope_noise_density=1.7e-4, gyroscope_random_walk=1.9e-5,
                 accelerometer_noise_density=2e-3, accelerometer_random_walk=3e-3, rate_hz=200.0)
SIGMA = 1.0 / 460.0


def best_of(fn, repeats: int, inner: int = 1, clock=time.perf_counter) -> float:
    """Best time of ``repeats`` runs. ``clock=time.process_time`` counts this process's CPU
    only, which stays meaningful when other jobs share the cores (gtsam here is single-threaded)."""
    best = np.inf
    for _ in range(repeats):
        t0 = clock()
        for _ in range(inner):
            fn()
        best = min(best, (clock() - t0) / inner)
    return best


def per_factor_us(factors, values, repeats=7):
    for f in factors[:3]:
        f.linearize(values)  # compile / load numba caches

    def run():
        for f in factors:
            f.linearize(values)

    return best_of(run, repeats) / len(factors) * 1e6


def build_window(win, robust=RobustKernel("cauchy", 2.0)):
    layout = SplineLayout(win.spline.dt_s, win.spline.t_origin_s)
    T_B_C = (win.R_B_C, win.p_B_C)
    visual = [rs_track_factor(layout, T_B_C, inv_depth_key(j), window_track(win, j), SIGMA, robust=robust)
              for j in win.tracks]
    n = len(win.frame_times_s)
    imu = spline_imu_factors(layout, win.imu.t_s, win.imu.gyro, win.imu.acc, win.frame_times_s,
                             [bias_key(k) for k in range(n)], NOISE)
    walks = [bias_random_walk_factor(bias_key(k), bias_key(k + 1),
                                     win.frame_times_s[k + 1] - win.frame_times_s[k], NOISE)
             for k in range(n - 1)]
    i0 = int(layout.first_cp(win.frame_times_s[0])[0])
    priors = gauge_prior_factors(i0, win.spline.R_cp[i0], win.spline.p_cp[i0]) + [
        line_delay_prior_factor(win.line_delay_s, 1e-5), line_delay_bounds_factor()]
    return visual, imu, walks, priors


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()

    win = make_window(seed=0)
    values = window_values(win)
    layout = SplineLayout(win.spline.dt_s, win.spline.t_origin_s)
    T_B_C = (win.R_B_C, win.p_B_C)
    visual, imu, walks, priors = build_window(win)
    n_obs = sum(len(o) - 1 for o in win.tracks.values())

    rows = []
    rows.append(("RS track factor (1 landmark, all its observations, Cauchy)",
                 per_factor_us(visual, values), f"{n_obs / len(visual):.1f} obs, ~{np.mean([len(f.keys()) for f in visual]):.0f} keys"))
    gs = [gs_track_factor(layout, T_B_C, inv_depth_key(j), window_track(win, j), SIGMA) for j in win.tracks]
    rows.append(("GS track factor", per_factor_us(gs, values), ""))
    cv = [cv_track_factor(layout, T_B_C, inv_depth_key(j), window_track(win, j), SIGMA, win.line_delay_s)
          for j in win.tracks]
    rows.append(("CV track factor", per_factor_us(cv, values), ""))
    singles = []
    for j in list(win.tracks)[:40]:
        tr = window_track(win, j)
        for m in range(tr.size):
            singles.append(rs_reprojection_factor(
                layout, T_B_C, inv_depth_key(j), (tr.anchor_t_frame_s, tr.anchor_xy, tr.anchor_row_px),
                (tr.t_frame_s[m], tr.meas[m], tr.row_px[m]), SIGMA,
                robust=RobustKernel("cauchy", 2.0)))
    rows.append(("RS single-observation factor (gtsam Cauchy)", per_factor_us(singles, values), "2 rows"))
    rows.append(("spline IMU factor (1 segment x 1 bias)", per_factor_us(imu, values),
                 f"{len(win.imu.t_s) / len(imu):.1f} samples"))
    pims = []
    for k in range(len(win.frame_times_s) - 1):
        ti, tj = win.frame_times_s[k], win.frame_times_s[k + 1]
        sel = (win.imu.t_s >= ti - 1e-9) & (win.imu.t_s <= tj + 1e-9)
        pim = preintegrate(ti, tj, win.imu.t_s[sel], win.imu.gyro[sel], win.imu.acc[sel], NOISE)
        pims.append(spline_preintegration_factor(layout, ti, tj, pim, bias_key(k)))
    rows.append(("spline preintegration factor", per_factor_us(pims, values), ""))
    rows.append(("bias random walk (C++ between)", per_factor_us(walks, values), ""))
    rows.append(("gauge yaw prior", per_factor_us(priors[1:2], values), ""))
    rows.append(("line-delay bounds", per_factor_us(priors[3:4], values), ""))

    graph = gtsam.NonlinearFactorGraph()
    for f in visual + imu + walks + priors:
        graph.add(f)
    graph.linearize(values)
    window_ms = best_of(lambda: graph.linearize(values), 30) * 1e3
    window_cpu_ms = best_of(lambda: graph.linearize(values), 30, clock=time.process_time) * 1e3
    visual_graph = gtsam.NonlinearFactorGraph()
    for f in visual:
        visual_graph.add(f)
    visual_ms = best_of(lambda: visual_graph.linearize(values), 15) * 1e3

    print("| factor | us per linearize() | note |")
    print("|---|---|---|")
    for name, us, note in rows:
        print(f"| {name} | {us:.1f} | {note} |")
    print()
    print(f"window: {len(visual)} track factors ({n_obs} observations), {len(imu)} IMU factors "
          f"({len(win.imu.t_s)} samples), {len(walks)} bias walks, {len(priors)} priors; "
          f"{graph.size()} factors, {len(values.keys())} variables")
    print(f"| window linearization (wall, best of 30) | {window_ms:.2f} ms | bar 50 ms |")
    print(f"| window linearization (process CPU, best of 30) | {window_cpu_ms:.2f} ms | |")
    print(f"| of which visual | {visual_ms:.2f} ms | |")

    # the estimator's form of the same window: the tracks in one VisualBatch call, the other
    # factors through gtsam, assembled into the window's dense system (estimator/window.py)
    from gtsam_rsvio.estimator.window import FactorWindow
    from gtsam_rsvio.factors.visual_batch import VisualBatch

    batch = VisualBatch("rs", layout, T_B_C, SIGMA, RobustKernel("cauchy", 2.0))
    for j in win.tracks:
        batch.set_track(inv_depth_key(j), window_track(win, j))
    fw = FactorWindow(batch)
    fw.values = values
    for f in imu + walks + priors:
        fw.add(f, "f")
    cols = fw.columns()
    nonvisual = fw.graph()
    fw.system(nonvisual, cols, values)
    batch_ms = best_of(lambda: fw.system(nonvisual, cols, values), 30) * 1e3
    batch_visual_ms = best_of(lambda: batch.linearize(values, fw.control_points(values, cols), np.zeros((cols.n, cols.n)),
                                                      np.zeros(cols.n)), 30) * 1e3
    print(f"| window system as the estimator builds it (VisualBatch + dense assembly, wall, best of 30) | {batch_ms:.2f} ms | |")
    print(f"| of which the batched tracks | {batch_visual_ms:.2f} ms | |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"factors_us": {name: us for name, us, _ in rows}, "window_wall_ms": window_ms,
                       "window_cpu_ms": window_cpu_ms, "window_visual_ms": visual_ms,
                       "estimator_system_ms": batch_ms, "estimator_tracks_ms": batch_visual_ms,
                       "bar_window_ms": 50.0, "track_factors": len(visual), "observations": n_obs}, fh, indent=1)

    if args.profile:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
        for _ in range(10):
            graph.linearize(values)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
