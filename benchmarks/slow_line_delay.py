"""Why the line delay ends off on slow motion: the online offset against the pixel noise.

The 60 s estimator table (``benchmarks/estimator.py``) finds the line delay 0.7-1.0 us off on
slow-1 / slow-2 with the offset estimated online, and within 0.25 us with it held at the truth.
This benchmark separates the causes on 60 s of a slow profile (feature mode), one run per
variant, the same simulated sequence (seed) for all but the noise variants:

- ``defaults``: ``run``'s defaults (offset searched, then refined online as a constant);
- ``random walk 3e-4`` / ``random walk 1e-4``: the defaults with the online offset a random walk
  (``time_offset_random_walk_s_per_sqrt_s``; 3e-4 was the default from bae474f to this file's
  next regeneration);
- ``online from 0``: no search, the online offset from 0 (the truth);
- ``held at truth``: the offset fixed at 0 (no search, no online offset);
- ``line delay held``: the line delay fixed at the truth, the offset as ``online from 0``;
- ``pixel noise 0.01``: the tracks with 0.01 px noise instead of 0.5 px (``online from 0``);
- ``noise u only`` / ``noise v only``: noise-free tracks with 0.5 px Gaussian noise added to
  the column (u) or the row (v) alone, re-undistorted (``online from 0``);

Printed per variant: keyframe APE, the line delay's error (mean of the last 5 s minus the
truth), the final offset (truth 0) and its course (the whole offset in use at 3, 10, 30 and
59 s after the first IMU sample, from ``line_delay.csv``). The row-0 offset error δ and the
line delay error move along δtd ≈ -δ / 320 rows: the least-squares shear that best mimics a
uniform time shift over rows 0..479 with row 0 held (-δ Σr / Σr² = -δ / 320).

Run: ``python benchmarks/slow_line_delay.py [--profile slow-1] [--seed 5] [--jobs 2] [--variants ...] [--json F]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor

import numpy as np

ONLINE_FROM_0 = {"calibrate_time_offset": False}
TRUTH = "truth"   # a field set to the simulated sequence's true line delay
VARIANTS: dict[str, tuple[dict, dict]] = {   # name -> (EstimatorConfig fields, track noise)
    "defaults": ({}, {}),
    "random walk 3e-4": ({"time_offset_random_walk_s_per_sqrt_s": 3e-4}, {}),
    "random walk 1e-4": ({"time_offset_random_walk_s_per_sqrt_s": 1e-4}, {}),
    "online from 0": (ONLINE_FROM_0, {}),
    "held at truth": ({"calibrate_time_offset": False, "estimate_time_offset": False}, {}),
    "line delay held": ({**ONLINE_FROM_0, "line_delay_init_s": TRUTH, "line_delay_prior_sigma_s": 1e-9}, {}),
    "pixel noise 0.01": (ONLINE_FROM_0, {"pixel_noise_px": 0.01}),
    "noise u only": (ONLINE_FROM_0, {"pixel_noise_px": 0.0, "added_uv_px": (0.5, 0.0)}),
    "noise v only": (ONLINE_FROM_0, {"pixel_noise_px": 0.0, "added_uv_px": (0.0, 0.5)}),
}
COURSE_S = (3.0, 10.0, 30.0, 59.0)


def _noisy(sim, sigma_uv_px, seed: int) -> None:
    """Add Gaussian noise of ``sigma_uv_px`` (u, v) to every track observation, in place."""
    from gtsam_rsvio.sensors import FrameObservations

    rng = np.random.default_rng([seed, 77])
    sig = np.asarray(sigma_uv_px, dtype=float)
    frames = []
    for f in sim.sequence.features:
        uv = f.uv_raw + rng.standard_normal(f.uv_raw.shape) * sig
        xy = sim.camera_configured.undistort(uv) if len(uv) else f.xy_norm
        frames.append(FrameObservations(f.t_ns, f.feature_ids, uv, xy))
    sim.sequence.features = frames


def one_job(profile: str, seed: int, duration_s: float, name: str) -> dict:
    from gtsam_rsvio.estimator.config import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    fields, noise = VARIANTS[name]
    sc = SimConfig(profile=profile, duration_s=duration_s, seed=seed)
    if "pixel_noise_px" in noise:
        sc = dataclasses.replace(sc, features=dataclasses.replace(sc.features, pixel_noise_px=noise["pixel_noise_px"]))
    sim = simulate(sc)
    fields = {k: (sim.line_delay_true_s if v == TRUTH else v) for k, v in fields.items()}
    if "added_uv_px" in noise:
        _noisy(sim, noise["added_uv_px"], seed)
    out = tempfile.mkdtemp(prefix=f"sld-{profile}-")
    try:
        s = run_sequence(sim.sequence, EstimatorConfig(**fields), out,
                         progress=False)
        g = sim.sequence.groundtruth
        write_tum(f"{out}/gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        ape = evaluate_run(out, f"{out}/gt.tum", "se3")["rmse_m"]
        ld = np.loadtxt(f"{out}/line_delay.csv", delimiter=",", skiprows=1, ndmin=2)
        t_s = (ld[:, 0] - int(sim.sequence.imu.t_ns[0])) * 1e-9      # since the sequence's start
        last = ld[t_s > t_s[-1] - 5.0, 1].mean()
        course = [float(ld[min(np.searchsorted(t_s, c), len(ld) - 1), 2]) for c in COURSE_S]
        return {"name": name, "ape_cm": ape * 100, "ld_err_us": last - sim.line_delay_true_s * 1e6,
                "offset_ms": None if s["time_offset_final_s"] is None else s["time_offset_final_s"] * 1e3, "course_ms": course, "status": s["status"]}
    except Exception as err:  # one failed variant is reported, never stops the others
        return {"name": name, "error": " ".join(str(err).split())[:160]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="slow-1")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args()
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        futs = [ex.submit(one_job, a.profile, a.seed, a.duration, v) for v in a.variants]
        rows = [f.result() for f in futs]
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"profile": a.profile, "seed": a.seed, "duration_s": a.duration, "rows": rows}, fh, indent=2)
    print(f"{a.profile}, seed {a.seed}, {a.duration:.0f} s, feature mode; truth: offset 0, line delay 29.47 us\n")
    print("| variant | APE (cm) | line delay error (us) | final offset (ms) | offset at "
          + " / ".join(f"{c:.0f}" for c in COURSE_S) + " s (ms) |")
    print("|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['name']} | - ({r['error']}) | | | |")
            continue
        off = "-" if r["offset_ms"] is None else f"{r['offset_ms']:+.2f}"
        print(f"| {r['name']} | {r['ape_cm']:.2f} | {r['ld_err_us']:+.2f} | {off} | "
              + " / ".join(f"{c:+.2f}" for c in r["course_ms"]) + " |")


if __name__ == "__main__":
    main()
