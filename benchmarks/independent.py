"""The estimator's defaults on sequences the project's simulator did not make (issues 13, 19).

Each sequence comes from ``benchmarks/independent_sequence.py`` (its own motion model, a
1280x720 radial-tangential camera at 25 Hz with a 20 us line delay, a 400 Hz IMU, another noise
model; no code shared with ``gtsam_rsvio.simulation``), per seed, speed and hidden camera-IMU
offset. ``run``'s defaults are used as a user would: the dataset's stated IMU noise, the
offset searched from 0, the line delay from 0, the knot spacing measured from the IMU. Per
sequence with an offset, the same sequence with the true offset given and held is run too
(``x known``: what not knowing it costs, with the sequence's own difficulty left out).

Printed per run: status, keyframe APE (SE(3)), offset error, line delay error, knot spacing
chosen, segments, wall time. Bars (issue 13 on independent data): APE within 1.3x of the
offset-free run, offset within 0.3 ms, line delay within 0.3 us.

Seeds 101-103 were not used to build or calibrate anything. Run: ``python
benchmarks/independent.py [--seeds 101 102 103] [--speeds 0.6 1.0 1.4] [--offsets-ms 0 -6]
[--seconds 30] [--jobs 2] [--json OUT.json]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def one_job(seed: int, speed: float, offset_ms: float, seconds: float, known: bool) -> dict:
    import dataclasses
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from independent_sequence import Setup, generate

    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run

    su = Setup(seconds=seconds, seed=seed, speed=speed, offset_s=offset_ms * 1e-3)
    folder = generate(tempfile.mkdtemp(prefix=f"ind-{seed}-{speed:g}-{offset_ms:+g}-"), su)
    seq = load_sequence(str(folder), "auto", None)
    cfg = EstimatorConfig()
    if known:
        cfg = dataclasses.replace(cfg, calibrate_time_offset=False, estimate_time_offset=False,
                                  time_offset_init_s=su.offset_s)
    out = Path(tempfile.mkdtemp(prefix="ind-run-"))
    row = dict(seed=seed, speed=speed, offset_ms=offset_ms, known=known, out=str(out))
    t0 = time.perf_counter()
    try:
        s = run_sequence(seq, cfg, out)
        g = seq.groundtruth
        write_tum(out / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
        ape = evaluate_run(out, out / "gt.tum", "se3")
        row.update(status=s["status"], ape_m=ape["rmse_m"], segments=s["segments"], knot_dt_s=s.get("knot_dt_s"),
                   offset_err_ms=None if s["time_offset_final_s"] is None else (s["time_offset_final_s"] - su.offset_s) * 1e3,
                   line_delay_err_us=None if s["line_delay_final_s"] is None
                   else (s["line_delay_final_s"] - su.line_delay_s) * 1e6,
                   events=s["events"])
    except Exception as err:  # noqa: BLE001 - a row records any failure
        row.update(status="exception", error=" ".join(f"{type(err).__name__}: {err}".split())[:300])
    row["wall_s"] = time.perf_counter() - t0
    return row


def _f(x, fmt="{:+.3f}"):
    return "-" if x is None else fmt.format(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", nargs="*", type=int, default=[101, 102, 103])
    ap.add_argument("--speeds", nargs="*", type=float, default=[0.6, 1.0, 1.4])
    ap.add_argument("--offsets-ms", nargs="*", type=float, default=[0.0, -6.0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    offsets = [0.0] + [o for o in a.offsets_ms if o != 0.0]
    cases = [(sd, sp, o, False) for sp in a.speeds for sd in a.seeds for o in offsets]
    cases += [(sd, sp, o, True) for sp in a.speeds for sd in a.seeds for o in offsets if o != 0.0]
    with ProcessPoolExecutor(a.jobs) as ex:
        futs = {c: ex.submit(one_job, c[0], c[1], c[2], a.seconds, c[3]) for c in cases}
        rows = {c: f.result() for c, f in futs.items()}
    if a.json:
        Path(a.json).write_text(json.dumps([dict(r) for r in rows.values()], indent=1, default=str))
    print(f"Independent sequences (benchmarks/independent_sequence.py), {a.seconds:g} s, run's defaults; "
          "x clean: APE / the same seed and speed without an offset; x known: / the same sequence with the "
          "true offset given and held\n")
    print("| speed | seed | offset ms | status | APE cm | x clean | x known | offset err ms | line delay err us "
          "| knots s | segments | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sp in a.speeds:
        for sd in a.seeds:
            for o in offsets:
                r = rows[(sd, sp, o, False)]
                if r["status"] == "exception":
                    print(f"| {sp:g} | {sd} | {o:+g} | {r['error']} | | | | | | | | {r['wall_s']:.0f} |")
                    continue
                clean = rows[(sd, sp, 0.0, False)].get("ape_m")
                known = rows.get((sd, sp, o, True), {}).get("ape_m")
                xc = r["ape_m"] / clean if clean else None
                xk = r["ape_m"] / known if known else None
                print(f"| {sp:g} | {sd} | {o:+g} | {r['status']} | {r['ape_m'] * 100:.2f} | {_f(xc, '{:.2f}')} "
                      f"| {_f(xk, '{:.2f}')} | {_f(r['offset_err_ms'])} | {_f(r['line_delay_err_us'], '{:+.2f}')} "
                      f"| {r['knot_dt_s']:g} | {r['segments']} | {r['wall_s']:.0f} |")
    print("\nmedians over the seeds")
    print("| speed | offset ms | median APE cm | x clean | median known cm | x known | max offset err ms "
          "| max line delay err us |")
    print("|---|---|---|---|---|---|---|---|")
    for sp in a.speeds:
        med0 = None
        for o in offsets:
            rs = [rows[(sd, sp, o, False)] for sd in a.seeds if rows[(sd, sp, o, False)].get("ape_m") is not None]
            ks = [rows[(sd, sp, o, True)]["ape_m"] for sd in a.seeds
                  if rows.get((sd, sp, o, True), {}).get("ape_m") is not None]
            if not rs:
                print(f"| {sp:g} | {o:+g} | all failed | | | | | |")
                continue
            med = statistics.median(r["ape_m"] for r in rs)
            med0 = med if o == 0.0 else med0
            mk = statistics.median(ks) if ks else None
            oe = [abs(r["offset_err_ms"]) for r in rs if r.get("offset_err_ms") is not None]
            le = [abs(r["line_delay_err_us"]) for r in rs if r.get("line_delay_err_us") is not None]
            print(f"| {sp:g} | {o:+g} | {med * 100:.2f} | {_f(med / med0 if med0 else None, '{:.2f}')} "
                  f"| {_f(None if mk is None else mk * 100, '{:.2f}')} | {_f(med / mk if mk else None, '{:.2f}')} "
                  f"| {_f(max(oe) if oe else None, '{:.3f}')} | {_f(max(le) if le else None, '{:.2f}')} |")


if __name__ == "__main__":
    main()
