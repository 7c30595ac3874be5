"""Issue 19's table: knots placed by the motion (adaptive) against the uniform spacings.

Per profile (the six and ``mixed-1``: slow, fast from 20 to 40 s, slow; 60 s, feature mode
unless ``--mode images``, seeds ``--seeds``): Ctrl-VIO with the line delay started at 0, run
with ``knot_policy="adaptive"`` (each new knot spaced by the IMU of the last 0.6 s,
``estimator/knot_spacing.py`` AdaptiveKnots, on the non-uniform spline of ``trajectory/knots.py``),
with no knot setting (``auto``: one uniform spacing measured from the whole recording's IMU)
and with each fixed spacing of ``--spacings``. Printed per run: keyframe APE RMSE (SE(3)), the
line delay's mean over the last 5 s and its error, the spline's control points over the run,
wall time and real-time factor; per profile the median APE over the seeds of each knot setting
and adaptive's as a ratio to the best uniform one.

Bars (issue 19): adaptive's APE at least as good as the best fixed spacing per profile (within
noise: the seeds' spread is printed beside it); on ``mixed-1`` better than any single fixed
spacing.

Run: ``python benchmarks/knots.py [--duration 60] [--profiles ...] [--spacings 0.05 0.03 0.02]
[--mode features|images] [--seeds 31] [--jobs 2] [--json OUT.json]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

import numpy as np

from gtsam_rsvio.simulation.profiles import PROFILES as _SIM_PROFILES

PROFILES = tuple(_SIM_PROFILES)          # the simulator's order: the six profiles, then mixed-1
SPACINGS_S = (0.05, 0.03, 0.02)


def label(policy: str, knot_dt_s: float | None) -> str:
    """A run's knot setting as the table names it: adaptive, auto or the fixed spacing."""
    return "adaptive" if policy == "adaptive" else ("auto" if knot_dt_s is None else f"{knot_dt_s:g}")


def one_job(profile: str, policy: str, knot_dt_s: float | None, duration_s: float, seed: int, mode: str) -> dict:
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
    cfg = dataclasses.replace(cfg, knot_dt_s=knot_dt_s, knot_policy=policy)
    out = tempfile.mkdtemp(prefix=f"knots-{profile}-{label(policy, knot_dt_s)}-{seed}-")
    row = {"profile": profile, "policy": policy, "knot_dt_s": knot_dt_s, "seed": seed, "out": out,
           "truth_us": sim.line_delay_true_s * 1e6}
    t0 = time.perf_counter()
    try:
        s = run_sequence(seq, cfg, out, frontend=frontend)
        g = sim.sequence.groundtruth
        write_tum(f"{out}/gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        row.update(ape_m=evaluate_run(out, f"{out}/gt.tum", "se3")["rmse_m"], used_dt_s=s["knot_dt_s"],
                   realtime_factor=s["realtime_factor"], segments=s["segments"], status=s["status"],
                   choice=s.get("knot_spacing"), knots=s.get("knots"), control_points=s["control_points"])
        ld = np.loadtxt(f"{out}/line_delay.csv", delimiter=",", skiprows=1, ndmin=2)
        if len(ld):
            last = ld[(ld[:, 0] - ld[-1, 0]) * 1e-9 > -5.0, 1]
            row["ld_mean_us"] = float(last.mean())
    except Exception as err:  # a failed job is reported, never stops the others
        row["error"] = " ".join(f"{type(err).__name__}: {err}".split())[:200]
    row["wall_s"] = time.perf_counter() - t0
    return row


def _fmt(x, nd=2, scale=1.0):
    return "-" if x is None else f"{x * scale:.{nd}f}"


def _median(xs):
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--profiles", nargs="*", default=list(PROFILES))
    ap.add_argument("--spacings", nargs="*", type=float, default=list(SPACINGS_S))
    ap.add_argument("--mode", choices=("features", "images"), default="features")
    ap.add_argument("--seeds", nargs="*", type=int, default=[31])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args()
    specs = [("adaptive", None), ("uniform", None)] + [("uniform", k) for k in a.spacings]
    rows = {}
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        # every run once: the estimator is deterministic (at 75f68bb fast-1, medium-1 and slow-1
        # gave bit-identical APE in two separate runs), so auto's chosen fixed spacing is the auto
        # run itself and is not run again (its row says so)
        pending = {ex.submit(one_job, p, pol, k, a.duration, sd, a.mode): (p, label(pol, k), sd)
                   for p in a.profiles for sd in a.seeds for pol, k in specs[:2]}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                p, lab, sd = pending.pop(f)
                rows[(p, lab, sd)] = f.result()
                if lab == "auto":
                    chosen = rows[(p, lab, sd)].get("used_dt_s")
                    for kk in a.spacings:
                        if chosen is not None and abs(kk - chosen) < 1e-12:
                            rows[(p, f"{kk:g}", sd)] = dict(rows[(p, lab, sd)], knot_dt_s=kk, same_as_auto=True)
                        else:
                            pending[ex.submit(one_job, p, "uniform", kk, a.duration, sd, a.mode)] = (p, f"{kk:g}", sd)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({f"{p}/{lab}/{sd}": r for (p, lab, sd), r in rows.items()}, fh, indent=2, default=str)
    labels = [label(pol, k) for pol, k in specs]
    fixed_labels = [f"{k:g}" for k in a.spacings]
    print(f"Knot placement: adaptive (by the motion, within the run) against uniform spacings (auto: measured "
          f"from the IMU; fixed); {a.duration:.0f} s, {a.mode}, seeds {a.seeds}, line delay started at 0\n")
    print("| profile | seed | knots | spacing (s) | APE (cm) | line delay last 5 s (us) | error (us) "
          "| control points | wall (s) | real time |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for p in a.profiles:
        for sd in a.seeds:
            for lab in labels:
                r = rows[(p, lab, sd)]
                if "error" in r:
                    print(f"| {p} | {sd} | {lab} | - | - ({r['error']}) | | | | {r['wall_s']:.0f} | |")
                    continue
                kn = r.get("knots") or {}
                used = (f"{kn['spacing_min_s']:g}-{kn['spacing_max_s']:g} (median {kn['spacing_median_s']:g})"
                        if kn.get("knots_placed") else f"{r['used_dt_s']:g}")
                err = None if r.get("ld_mean_us") is None else r["ld_mean_us"] - r["truth_us"]
                name = f"{lab} (the auto run)" if r.get("same_as_auto") else lab
                print(f"| {p} | {sd} | {name} | {used} | {_fmt(r['ape_m'], 2, 100)} | {_fmt(r.get('ld_mean_us'))} "
                      f"| {'-' if err is None else f'{err:+.2f}'} | {r['control_points']} | {r['wall_s']:.0f} "
                      f"| {r['realtime_factor']:.2f}x |")
    print(f"\nmedian APE over seeds {a.seeds} (cm; range min-max); x best fixed: adaptive's median over the best "
          "fixed spacing's median")
    print("| profile | " + " | ".join(labels) + " | best fixed | adaptive x best fixed |")
    print("|---|" + "---|" * (len(labels) + 2))
    for p in a.profiles:
        med = {lab: _median([rows[(p, lab, sd)].get("ape_m") for sd in a.seeds]) for lab in labels}
        cells = []
        for lab in labels:
            v = [rows[(p, lab, sd)].get("ape_m") for sd in a.seeds if rows[(p, lab, sd)].get("ape_m") is not None]
            cells.append("-" if not v else (f"{med[lab] * 100:.2f}" if len(v) == 1 else
                                            f"{med[lab] * 100:.2f} ({min(v) * 100:.2f}-{max(v) * 100:.2f})"))
        fx = {lab: med[lab] for lab in fixed_labels if med[lab] is not None}
        best = min(fx, key=fx.get) if fx else None
        x = "-" if best is None or med["adaptive"] is None else f"{med['adaptive'] / fx[best]:.2f}"
        print(f"| {p} | " + " | ".join(cells) + f" | {best or '-'} | {x} |")


if __name__ == "__main__":
    main()
