"""Issue 8's acceptance table: Ctrl-VIO on the six simulated profiles.

Per profile: a 60 s simulated sequence (feature mode, camera 20 Hz, IMU 200 Hz, 150 features,
true line delay 29.47 us, IMU noise as generated), Ctrl-VIO with the line delay started at 0
and the GS method on the same data. Printed: keyframe APE RMSE (SE(3) alignment, evo), the
line delay's mean and std over the last 5 s and its error, the time it took to stay within
0.5 us of truth, the GS / Ctrl-VIO APE ratio, the real-time factor and the per-frame median and
90th percentile of front end, optimization and marginalization.

Bars (issue 8): APE <= 0.03 m on every profile; line delay within 0.5 us (mean of the last 5 s),
converged within 2 s on the fast profiles; Ctrl-VIO >= 3x better than GS on the fast profiles;
>= 0.3x real time. Knot spacing: measured from the IMU (``estimator/knot_spacing.py``: 0.03 s
on the fast profiles, 0.05 s otherwise, as the paper's settings were hard-coded before);
``benchmarks/knots.py`` compares fixed spacings.

Run: ``python benchmarks/estimator.py [--duration 60] [--profiles fast-1 ...] [--jobs 2]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor

import numpy as np

PROFILES = ("fast-1", "medium-1", "slow-1", "fast-2", "medium-2", "slow-2")


def one_job(profile: str, method: str, duration_s: float, seed: int) -> dict:
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    sim = simulate(SimConfig(profile=profile, duration_s=duration_s, seed=seed))
    out = tempfile.mkdtemp(prefix=f"est-{profile}-{method}-")
    row = {"profile": profile, "method": method, "out": out, "truth_us": sim.line_delay_true_s * 1e6}
    try:
        s = run_sequence(sim.sequence, EstimatorConfig(method=method), out)
        g = sim.sequence.groundtruth
        write_tum(f"{out}/gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        row["ape_m"] = evaluate_run(out, f"{out}/gt.tum", "se3")["rmse_m"]
        row["summary"] = s
        ld = np.loadtxt(f"{out}/line_delay.csv", delimiter=",", skiprows=1, ndmin=2)
        if method != "gs" and len(ld):
            t_s = (ld[:, 0] - ld[-1, 0]) * 1e-9
            last = ld[t_s > -5.0, 1]
            row["ld_mean_us"], row["ld_std_us"] = float(last.mean()), float(last.std())
            bad = np.abs(ld[:, 1] - row["truth_us"]) > 0.5
            t_rel = (ld[:, 0] - ld[0, 0]) * 1e-9
            row["ld_converged_s"] = 0.0 if not bad.any() else (
                float(t_rel[np.nonzero(bad)[0][-1] + 1]) if np.nonzero(bad)[0][-1] + 1 < len(t_rel) else None)
    except Exception as err:  # a failed job is reported, never stops the others
        row["error"] = " ".join(str(err).split())[:200]
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--profiles", nargs="*", default=list(PROFILES))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--no-gs", action="store_true", help="skip the GS comparison runs")
    a = ap.parse_args()
    methods = ("ctrl-vio",) if a.no_gs else ("ctrl-vio", "gs")
    jobs = [(p, m) for p in a.profiles for m in methods]
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        futs = {jm: ex.submit(one_job, jm[0], jm[1], a.duration, a.seed) for jm in jobs}
        rows = {jm: f.result() for jm, f in futs.items()}
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({f"{p}/{m}": r for (p, m), r in rows.items()}, fh, indent=2, default=str)
    print(f"Ctrl-VIO on simulated sequences, {a.duration:.0f} s each (seed {a.seed})\n")
    print("| profile | APE Ctrl-VIO (m) | APE GS (m) | GS / Ctrl-VIO | line delay last 5 s (us) | error (us) "
          "| converged (s) | real time | front end ms med/p90 | optimization ms med/p90 | marg. ms med/p90 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for p in a.profiles:
        r, g = rows[(p, "ctrl-vio")], rows.get((p, "gs"), {})
        if "error" in r:
            print(f"| {p} | - ({r['error']}) | | | | | | | | | |")
            continue
        ape_gs = g.get("ape_m")
        ratio = f"{ape_gs / r['ape_m']:.1f}" if ape_gs else "-"
        t = r["summary"]["timing_ms"]
        fmt = lambda k: f"{t[k]['median']:.1f} / {t[k]['p90']:.1f}" if t[k]["median"] is not None else "-"  # noqa: E731
        conv = r.get("ld_converged_s")
        print(f"| {p} | {r['ape_m']:.4f} | {'-' if ape_gs is None else f'{ape_gs:.4f}'} | {ratio} "
              f"| {r.get('ld_mean_us', float('nan')):.2f} ± {r.get('ld_std_us', float('nan')):.2f} "
              f"| {r.get('ld_mean_us', float('nan')) - r['truth_us']:+.2f} | {'-' if conv is None else f'{conv:.1f}'} "
              f"| {r['summary']['realtime_factor']:.2f}x | {fmt('frontend')} | {fmt('optimization')} | {fmt('marginalization')} |")


if __name__ == "__main__":
    main()
