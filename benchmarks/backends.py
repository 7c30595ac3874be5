"""Issue 15's acceptance table: the dense window against gtsam's fixed-lag smoother.

Per profile and seed: one simulated sequence (feature mode, ``gtsam_rsvio.simulation``, true
line delay 29.47 us), Ctrl-VIO with the line delay started at 0 and the knot spacing measured
from the IMU (``estimator/knot_spacing.py``), run twice on the same data: ``backend="dense"``
(our LM and Schur-complement marginalization, ``estimator/window.py``) and ``backend="gtsam"``
(``BatchFixedLagSmoother``, ``estimator/smoother_window.py``). Printed: keyframe APE RMSE
(SE(3) alignment), gtsam / dense APE ratio, the line delay's mean over the last 5 s and its
error, segments (a failure re-initializes), wall time and real-time factor of each backend.

Bars (issue 15): gtsam APE <= 1.5x dense, line delay within 0.5 us, no exception; speed is
reported, not a bar.

Measured at 2d0d6d2 (gtsam backend defaults as committed: line delay in us/row, offset in ms,
Cholesky with a QR fallback, lambda upper bound 10x the initial), 12 s sequences, not 60 s: the
gtsam backend ran at 0.01-0.08x real time on a 2-core machine at load 7-17 (60 s x 3 profiles
would have taken about 3 h); seed 0 is the seed the backend was developed on (medium-1), seed 1
was not used for tuning:

| profile | seed | APE dense (cm) | APE gtsam (cm) | gtsam / dense | line delay dense / gtsam (us) | segments | wall dense / gtsam (s) | real time dense / gtsam |
|---|---|---|---|---|---|---|---|---|
| fast-1 | 0 | 2.725 | 0.933 | 0.34 | 29.56 / 29.67 | 1 / 1 | 99 / 1115 | 0.12x / 0.01x |
| medium-1 | 0 | 0.325 | 1.262 | 3.88 | 29.70 / 29.88 | 1 / 1 | 86 / 418 | 0.14x / 0.03x |
| slow-1 | 0 | 1.341 | 2.314 | 1.73 | 31.03 / 29.66 | 1 / 1 | 29 / 392 | 0.41x / 0.03x |
| fast-1 | 1 | 0.871 | 1.319 | 1.51 | 29.60 / 29.41 | 1 / 1 | 91 / 527 | 0.13x / 0.02x |
| medium-1 | 1 | 2.329 | 3.217 | 1.38 | 29.77 / 29.85 | 1 / 1 | 24 / 229 | 0.49x / 0.05x |
| slow-1 | 1 | 1.931 | 8.927 | 4.62 | 30.93 / 30.48 | 1 / 1 | 23 / 146 | 0.52x / 0.08x |

(truth 29.47 us; medium-1 seed 1 ran twice, in two processes, with the same APEs to the last
digit.) Against the bars: no exception and one segment on every run; line delay within 0.5 us
on five of six gtsam runs (-0.06 to +0.41 us; slow-1 seed 1 +1.01 us; the dense window's slow-1
runs are +1.46 to +1.56 us); APE within 1.5x on medium-1 seed 1 only, borderline on fast-1
seed 1 (1.51x), better than dense on fast-1 seed 0 (0.34x), worse on medium-1 seed 0 (3.9x),
slow-1 seed 0 (1.7x) and slow-1 seed 1 (4.6x). The gtsam backend does not meet the APE bar.
On 12 s both backends scatter widely (dense 0.3-2.7 cm); the 60 s rows are still to be run.
Speed: the gtsam backend takes 4.7-11x the dense window's wall time.

Run: ``nice python benchmarks/backends.py [--duration 60] [--profiles fast-1 medium-1 slow-1]
[--seeds 0 1] [--backends dense gtsam]``; runs one job at a time (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

PROFILES = ("fast-1", "medium-1", "slow-1")


def one_job(profile: str, backend: str, duration_s: float, seed: int) -> dict:
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    sim = simulate(SimConfig(profile=profile, duration_s=duration_s, seed=seed))
    out = tempfile.mkdtemp(prefix=f"backend-{profile}-{backend}-{seed}-")
    row = {"profile": profile, "backend": backend, "seed": seed, "duration_s": duration_s, "out": out,
           "truth_us": sim.line_delay_true_s * 1e6}
    try:
        cfg = EstimatorConfig(line_delay_init_s=0.0, backend=backend)
        t0 = time.perf_counter()
        s = run_sequence(sim.sequence, cfg, out)
        row["wall_s"] = time.perf_counter() - t0
        g = sim.sequence.groundtruth
        write_tum(f"{out}/gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        row["ape_m"] = evaluate_run(out, f"{out}/gt.tum", "se3")["rmse_m"]
        row["segments"] = s.get("segments")
        row["realtime_factor"] = s.get("realtime_factor")
        row["status"] = s.get("status")
        ld = np.loadtxt(f"{out}/line_delay.csv", delimiter=",", skiprows=1, ndmin=2)
        if len(ld):
            t_s = (ld[:, 0] - ld[-1, 0]) * 1e-9
            row["ld_mean_us"] = float(ld[t_s > -5.0, 1].mean())
    except Exception as err:  # a failed job is reported, never stops the others
        row["error"] = f"{type(err).__name__}: " + " ".join(str(err).split())[:200]
    return row


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--profiles", nargs="*", default=list(PROFILES))
    ap.add_argument("--seeds", nargs="*", type=int, default=[0])
    ap.add_argument("--backends", nargs="*", default=["dense", "gtsam"])
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--table", nargs="*", default=None,
                    help="only print the table from the JSON lines earlier runs printed (files)")
    a = ap.parse_args()
    rows = {}
    if a.table is not None:
        for path in a.table:
            with open(path) as fh:
                for line in fh:
                    if line.startswith("{"):
                        r = json.loads(line)
                        rows[(r["profile"], r["seed"], r["backend"])] = r
        a.seeds = sorted({k[1] for k in rows})
        a.profiles = [p for p in PROFILES if any(k[0] == p for k in rows)]
    else:
        for seed in a.seeds:
            for p in a.profiles:
                for b in a.backends:
                    rows[(p, seed, b)] = r = one_job(p, b, a.duration, seed)
                    print(json.dumps({k: v for k, v in r.items() if k != "out"}), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({f"{p}/{s}/{b}": r for (p, s, b), r in rows.items()}, fh, indent=2, default=str)
    print("\nDense window vs gtsam BatchFixedLagSmoother, simulated, line delay from 0\n")
    print("| profile | seed | s | APE dense (cm) | APE gtsam (cm) | gtsam / dense | line delay dense / gtsam (us) "
          "| error gtsam (us) | segments dense / gtsam | wall dense / gtsam (s) | real time dense / gtsam |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for seed in a.seeds:
        for p in a.profiles:
            d, g = rows.get((p, seed, "dense"), {}), rows.get((p, seed, "gtsam"), {})
            if not d and not g:
                continue
            if "error" in g or "error" in d:
                print(f"| {p} | {seed} | | {d.get('error', '')} | {g.get('error', '')} | | | | | | |")
                continue
            ad, ag = d.get("ape_m"), g.get("ape_m")
            ratio = ag / ad if ad and ag else None
            err = g["ld_mean_us"] - g["truth_us"] if "ld_mean_us" in g else None
            print(f"| {p} | {seed} | {_f(d.get('duration_s', g.get('duration_s')), '.0f')} | {_f(ad and ad * 100, '.3f')} | {_f(ag and ag * 100, '.3f')} | {_f(ratio, '.2f')} "
                  f"| {_f(d.get('ld_mean_us'), '.2f')} / {_f(g.get('ld_mean_us'), '.2f')} | {_f(err, '+.2f')} "
                  f"| {d.get('segments')} / {g.get('segments')} | {_f(d.get('wall_s'), '.0f')} / {_f(g.get('wall_s'), '.0f')} "
                  f"| {_f(d.get('realtime_factor'), '.2f')}x / {_f(g.get('realtime_factor'), '.2f')}x |")


if __name__ == "__main__":
    main()
