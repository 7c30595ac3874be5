"""Microseconds per spline evaluation of pose + omega_B + acc_W with all Jacobians.

Bars (issue 2, 2-core machine): <= 5 us per time vectorized over 1000 times, <= 60 us per
single-time call. Run: ``python benchmarks/spline.py``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from gtsam_rsvio.trajectory.so3 import exp_np
from gtsam_rsvio.trajectory.spline import SplitSpline


def best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = 64
    R = np.array([exp_np(rng.normal(size=3)) for _ in range(n)])
    p = rng.normal(size=(n, 3))
    spline = SplitSpline(0.05, 0.0, R, p)
    times = rng.uniform(spline.t_min, spline.t_max, 1000)
    spline.evaluate(times[:2], jacobians=True)  # compile / load the numba cache

    vec = best_of(lambda: spline.evaluate(times, jacobians=True), 20) / len(times) * 1e6
    singles = times[:200]

    def one_by_one():
        for t in singles:
            spline.evaluate(float(t), jacobians=True)

    single = best_of(one_by_one, 5) / len(singles) * 1e6
    vec_alpha = best_of(lambda: spline.evaluate(times, jacobians=True, alpha=True), 20) / len(times) * 1e6
    print("| evaluation (pose + omega_B + acc_W + all Jacobians) | us per time | bar |")
    print("|---|---|---|")
    print(f"| vectorized, 1000 times | {vec:.2f} | 5 |")
    print(f"| single time per call | {single:.2f} | 60 |")
    print(f"| vectorized, also alpha_B and its Jacobians | {vec_alpha:.2f} | - |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"vectorized_us": vec, "single_us": single, "vectorized_alpha_us": vec_alpha,
                       "bar_vectorized_us": 5.0, "bar_single_us": 60.0}, fh, indent=1)


if __name__ == "__main__":
    main()
