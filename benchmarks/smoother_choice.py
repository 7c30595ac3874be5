"""Why the window is solved with Levenberg-Marquardt and not on IncrementalFixedLagSmoother.

iSAM2 (inside gtsam's IncrementalFixedLagSmoother) applies Gauss-Newton updates: no damping,
no step rejection. This script runs the same Ctrl-VIO window on the same simulated sequence
twice, once with Levenberg-Marquardt steps and once with plain Gauss-Newton steps (the update
iSAM2 makes), and prints APE, line delay and failures. Run:
``python benchmarks/smoother_choice.py [--profile medium-1] [--duration 15]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile

from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
from gtsam_rsvio.estimator.outputs import write_tum
from gtsam_rsvio.estimator.runner import run_sequence
from gtsam_rsvio.evaluation.ape import evaluate_run
from gtsam_rsvio.evaluation.benchmark import default_knot_dt_s
from gtsam_rsvio.simulation.config import SimConfig
from gtsam_rsvio.simulation.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="medium-1")
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    sim = simulate(SimConfig(profile=a.profile, duration_s=a.duration, seed=a.seed))
    base = EstimatorConfig(knot_dt_s=default_knot_dt_s(a.profile))
    print(f"| solver ({a.profile}, {a.duration:.0f} s) | keyframe APE (m) | line delay (us) | events |")
    print("|---|---|---|---|")
    for name in ("lm", "gn"):
        cfg = dataclasses.replace(base, solver=dataclasses.replace(base.solver, optimizer=name),
                                  warmup_solver=dataclasses.replace(base.warmup_solver, optimizer=name))
        out = tempfile.mkdtemp(prefix=f"smoother-{name}-")
        try:
            s = run_sequence(sim.sequence, cfg, out)
        except EstimationError as err:
            print(f"| {name} | - | - | failed: {' '.join(str(err).split())[:160]} |")
            continue
        g = sim.sequence.groundtruth
        write_tum(f"{out}/gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        try:
            ape = f"{evaluate_run(out, f'{out}/gt.tum', 'se3')['rmse_m']:.4f}"
        except Exception as err:  # too few keyframes to associate
            ape = f"- ({err})"
        ld = s["line_delay_final_s"]
        events = "; ".join(e.split(": ", 1)[1] for e in s["events"]) or "none"
        print(f"| {name} | {ape} | {'-' if ld is None else f'{ld * 1e6:.2f}'} | {events} |")


if __name__ == "__main__":
    main()
