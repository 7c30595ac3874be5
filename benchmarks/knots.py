"""Issue 19's table: the knot spacing measured from the IMU against fixed spacings.

Per profile (the six and ``mixed-1``: slow, fast from 20 to 40 s, slow; 60 s, feature mode
unless ``--mode images``, seed ``--seed``): Ctrl-VIO with the line delay started at 0, run with
no knot setting (the spacing measured from the IMU, ``estimator/knot_spacing.py``: "auto") and
with each fixed spacing of ``--spacings``. Printed per run: keyframe APE RMSE (SE(3)), the line
delay's mean over the last 5 s and its error, the spline's control points over the run, wall
time and real-time factor; per profile the best fixed spacing and auto's APE as a ratio to it.

Bars (issue 19): auto's APE at least as good as the best fixed spacing per profile (within
noise); on ``mixed-1`` better than any single fixed spacing. The policy here is uniform per
run (one spacing for the recording, its fastest sustained motion): on ``mixed-1`` it can match
the best fixed spacing, not beat it; knots placed by the motion within a run (the non-uniform
spline of ``trajectory/knots.py`` in the window) are what would.

Run: ``python benchmarks/knots.py [--duration 60] [--profiles ...] [--spacings 0.05 0.03 0.02]
[--mode features|images] [--seed 31] [--jobs 2] [--json OUT.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

import numpy as np

from gtsam_rsvio.simulation.profiles import PROFILES as _SIM_PROFILES

PROFILES = tuple(_SIM_PROFILES)          # the simulator's order: the six profiles, then mixed-1
SPACINGS_S = (0.05, 0.03, 0.02)


def one_job(profile: str, knot_dt_s: float | None, duration_s: float, seed: int, mode: str) -> dict:
    import dataclasses

    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict, run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    sim = simulate(SimConfig(profile=profile, duration_s=duration_s, seed=seed, mode=mode).validate())
    seq, frontend, cfg = sim.sequence, None, EstimatorConfig()
    if mode == "images":
        from gtsam_rsvio.datasets.detect import load_sequence
        from gtsam_rsvio.simulation.writer import write_sequence

        seq = load_sequence(str(write_sequence(sim, tempfile.mkdtemp(prefix=f"knots-seq-{profile}-"),
                                               progress=False)), "auto", None)
        dc = load_config("sim_images")
        cam = seq.calibration.camera
        cfg, frontend = estimator_config_from_dict(dc.estimator, cfg, 0.5 * (cam.fx + cam.fy)), dc.frontend
    cfg = dataclasses.replace(cfg, knot_dt_s=knot_dt_s)
    out = tempfile.mkdtemp(prefix=f"knots-{profile}-{knot_dt_s or 'auto'}-")
    row = {"profile": profile, "knot_dt_s": knot_dt_s, "out": out, "truth_us": sim.line_delay_true_s * 1e6}
    t0 = time.perf_counter()
    try:
        s = run_sequence(seq, cfg, out, frontend=frontend)
        g = sim.sequence.groundtruth
        write_tum(f"{out}/gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        row.update(ape_m=evaluate_run(out, f"{out}/gt.tum", "se3")["rmse_m"], used_dt_s=s["knot_dt_s"],
                   realtime_factor=s["realtime_factor"], segments=s["segments"], status=s["status"],
                   choice=s.get("knot_spacing"))
        ld = np.loadtxt(f"{out}/line_delay.csv", delimiter=",", skiprows=1, ndmin=2)
        if len(ld):
            last = ld[(ld[:, 0] - ld[-1, 0]) * 1e-9 > -5.0, 1]
            row["ld_mean_us"] = float(last.mean())
        # the spline's control points over the run: one per knot interval and the three of the cubic
        row["control_points"] = int(math.ceil(duration_s / s["knot_dt_s"])) + 3
    except Exception as err:  # a failed job is reported, never stops the others
        row["error"] = " ".join(f"{type(err).__name__}: {err}".split())[:200]
    row["wall_s"] = time.perf_counter() - t0
    return row


def _fmt(x, nd=2, scale=1.0):
    return "-" if x is None else f"{x * scale:.{nd}f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--profiles", nargs="*", default=list(PROFILES))
    ap.add_argument("--spacings", nargs="*", type=float, default=list(SPACINGS_S))
    ap.add_argument("--mode", choices=("features", "images"), default="features")
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args()
    knots = [None] + list(a.spacings)
    rows = {}
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        # auto first; the fixed spacing it chose is not run again: the run is the same (the
        # estimator is deterministic: at 75f68bb fast-1, medium-1 and slow-1 gave bit-identical
        # APE both ways, and in two separate runs), its row says so
        pending = {ex.submit(one_job, p, None, a.duration, a.seed, a.mode): (p, None) for p in a.profiles}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                p, k = pending.pop(f)
                rows[(p, k)] = f.result()
                if k is None:
                    chosen = rows[(p, None)].get("used_dt_s")
                    for kk in a.spacings:
                        if chosen is not None and abs(kk - chosen) < 1e-12:
                            rows[(p, kk)] = dict(rows[(p, None)], knot_dt_s=kk, same_as_auto=True)
                        else:
                            pending[ex.submit(one_job, p, kk, a.duration, a.seed, a.mode)] = (p, kk)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({f"{p}/{k or 'auto'}": r for (p, k), r in rows.items()}, fh, indent=2, default=str)
    print(f"Knot spacing: measured from the IMU (auto) against fixed spacings; {a.duration:.0f} s, {a.mode}, "
          f"seed {a.seed}, line delay started at 0\n")
    print("| profile | knots | spacing used (s) | APE (cm) | x best fixed | line delay last 5 s (us) | error (us) "
          "| control points | wall (s) | real time |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for p in a.profiles:
        fixed = [rows[(p, k)] for k in a.spacings if rows[(p, k)].get("ape_m") is not None]
        best = min((r["ape_m"] for r in fixed), default=None)
        for k in knots:
            r = rows[(p, k)]
            if "error" in r:
                print(f"| {p} | {k or 'auto'} | - | - ({r['error']}) | | | | | {r['wall_s']:.0f} | |")
                continue
            ratio = "-" if best is None else f"{r['ape_m'] / best:.2f}"
            err = None if r.get("ld_mean_us") is None else r["ld_mean_us"] - r["truth_us"]
            label = f"{k:g} (the auto run)" if r.get("same_as_auto") else (k or "auto")
            print(f"| {p} | {label} | {r['used_dt_s']:g} | {_fmt(r['ape_m'], 2, 100)} | {ratio} "
                  f"| {_fmt(r.get('ld_mean_us'))} | {'-' if err is None else f'{err:+.2f}'} | {r['control_points']} "
                  f"| {r['wall_s']:.0f} | {r['realtime_factor']:.2f}x |")


if __name__ == "__main__":
    main()
