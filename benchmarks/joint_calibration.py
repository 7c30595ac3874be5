"""Issue 16 item 1: hidden pairs of effects, the joint estimate vs the truth vs one-at-a-time.

    python benchmarks/joint_calibration.py                                   # ground-truth reference
    python benchmarks/joint_calibration.py --reference estimator --pairs offset+line_delay
    python benchmarks/joint_calibration.py --profiles medium-1 fast-1 --seeds 3

For each pair, profile and seed s: the magnitudes are drawn with
``draw_effect(np.random.default_rng([1600, s, k]), [name])`` (k = the effect's place in the pair)
from the real-device ranges, the sequence simulated (``--seconds`` + 0.5 s, simulator seed
520 + s: held out from the catalogue's 100-109 / 200-209 and the tests' 510-515) and diagnosed
once with ``--joint``. One-at-a-time is diagnose's own answer for each effect of the pair (the
effect it found refined by its re-run, the other its first-pass estimate). The joint estimate of
``imu_scale`` is the gyro's ``trace(E_g) / 3``, of ``imu_misalignment`` the gyro's
``(E_yx - E_zx + E_zy) / 3`` divided by ``1 + scale`` (the simulator's ``diag(1 + s)(I + L)``),
of ``distortion_mismatch`` the change of k1. Writes docs/figures/joint_calibration.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAIRS = {"offset+line_delay": ("time_offset", "line_delay_mismatch"),
         "scale+misalignment": ("imu_scale", "imu_misalignment"),
         "offset+distortion": ("time_offset", "distortion_mismatch")}


def _joint_value(j: dict, name: str):
    p = {e["name"]: e for e in j["parameters"]}
    d = j["derived"]
    if name == "time_offset":
        return p["time_offset"]["estimate"], p["time_offset"]["std"], p["time_offset"]["separable"]
    if name == "line_delay_mismatch":
        return p["line_delay"]["estimate"], p["line_delay"]["std"], p["line_delay"]["separable"]
    if name == "distortion_mismatch":
        return p["k1"]["estimate"], p["k1"]["std"], p["k1"]["separable"]
    if name == "imu_scale":
        return d["gyro_scale"]["estimate"], d["gyro_scale"]["std"], p["gyro_E_xx"]["separable"]
    if name == "imu_misalignment":
        s = d["gyro_scale"]["estimate"]
        m = d["gyro_misalignment_lower_pattern"]
        return m["estimate"] / (1 + s), m["std"] / (1 + s), p["gyro_E_zy"]["separable"]
    raise KeyError(name)


def run_case(pair: str, profile: str, s: int, seconds: float, reference: str) -> dict:
    from gtsam_rsvio.diagnose import DiagnoseConfig, diagnose_sequence
    from gtsam_rsvio.simulation import EffectsConfig, SimConfig, simulate
    from gtsam_rsvio.simulation.config import draw_effect

    names = PAIRS[pair]
    truth = {n: draw_effect(np.random.default_rng([1600, s, k]), [n])[1] for k, n in enumerate(names)}
    r = simulate(SimConfig(profile=profile, duration_s=seconds + 0.5, seed=520 + s, effects=EffectsConfig(**truth)))
    cfg = DiagnoseConfig(reference=reference, max_seconds=seconds, rerun=True, joint=True)
    t = time.perf_counter()
    try:
        rep = diagnose_sequence(r.sequence, cfg, reference_spline=r.spline if reference == "groundtruth" else None)
    except Exception as err:   # an estimator failure is a row, not the end of the table
        return {"pair": pair, "profile": profile, "seed": s, "truth": truth, "error": str(err).splitlines()[0]}
    one = {e["name"]: e["estimate"] for e in rep["effects"]}
    row = {"pair": pair, "profile": profile, "seed": s, "truth": truth, "found": rep["found"],
           "wall_s": time.perf_counter() - t, "joint_wall_s": rep["joint"]["wall_s"],
           "not_separable": rep["joint"]["not_separable"], "joint_converged": rep["joint"]["converged"],
           "joint_visual_sigma_px": rep["joint"]["residual_sigma"].get("visual_px"),
           "reference_ape_m": (rep["before"]["ape"] or {}).get("rmse_m"), "effects": {}}
    for n in names:
        est, std, sep = _joint_value(rep["joint"], n)
        row["effects"][n] = {"truth": truth[n], "joint": est, "joint_std": std, "joint_separable": sep,
                             "one_at_a_time": one[n],
                             "joint_ok": abs(est - truth[n]) <= 0.2 * abs(truth[n]),
                             "one_at_a_time_ok": abs(one[n] - truth[n]) <= 0.2 * abs(truth[n])}
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", nargs="*", default=list(PAIRS), choices=list(PAIRS))
    ap.add_argument("--profiles", nargs="*", default=["medium-1", "fast-1"])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--reference", choices=["groundtruth", "estimator"], default="groundtruth")
    ap.add_argument("--json", default=str(ROOT / "docs" / "figures" / "joint_calibration.json"))
    a = ap.parse_args(argv)
    rows = []
    print("pair | profile | seed | effect | truth | joint (std) | one-at-a-time | joint / one-at-a-time within 20 %")
    for pair in a.pairs:
        for prof in a.profiles:
            for s in range(a.seeds):
                row = run_case(pair, prof, s, a.seconds, a.reference)
                rows.append(row)
                if "error" in row:
                    print(f"{pair} | {prof} | {s} | error: {row['error']}", flush=True)
                    continue
                for n, e in row["effects"].items():
                    print(f"{pair} | {prof} | {s} | {n} | {e['truth']:+.4g} | {e['joint']:+.4g} ({e['joint_std']:.2g})"
                          f"{'' if e['joint_separable'] else ' not separable'} | {e['one_at_a_time']:+.4g} | "
                          f"{'yes' if e['joint_ok'] else 'NO'} / {'yes' if e['one_at_a_time_ok'] else 'NO'}", flush=True)
                ape = row["reference_ape_m"]
                print(f"    found {row['found']}, joint {row['joint_wall_s']:.1f} s of {row['wall_s']:.1f} s, "
                      f"{'converged' if row['joint_converged'] else 'NOT converged'}, visual sigma "
                      f"{row['joint_visual_sigma_px']:.2f} px, reference APE "
                      f"{'-' if ape is None else f'{ape * 100:.1f} cm'}; "
                      f"not separable: {', '.join(row['not_separable']) or 'none'}", flush=True)
    ok = [r for r in rows if "error" not in r]
    print(f"\nSummary ({a.reference} reference, {a.seconds} s): effect | joint within 20 % | one-at-a-time within 20 % | n")
    for pair in a.pairs:
        for prof in a.profiles:
            for n in PAIRS[pair]:
                es = [r["effects"][n] for r in ok if r["pair"] == pair and r["profile"] == prof]
                print(f"  {pair:20s} {prof:9s} {n:20s} {sum(e['joint_ok'] for e in es)} / "
                      f"{sum(e['one_at_a_time_ok'] for e in es)} / {len(es)}")
    walls = [r["joint_wall_s"] for r in ok]
    if walls:
        print(f"  joint refinement wall: median {np.median(walls):.1f} s, max {max(walls):.1f} s")
    path = Path(a.json)
    old = json.loads(path.read_text()) if path.exists() else {}
    old[a.reference] = {"seconds": a.seconds, "rows": rows}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(old, indent=1, default=float))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
