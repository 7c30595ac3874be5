"""Issue 17's acceptance: the image pipeline against the clock, on this 2-core machine.

Simulated rendered images (``--mode images``, written to disk and loaded as a user's sequence,
the front end of ``configs/sim_images.yaml``, knot spacing measured from the IMU as the other benchmarks),
fast-1 and medium-1, 30 s, seed 0; each mode run ``--runs`` times (median reported), one run at a
time, each in a fresh process (so its peak RSS is its own):

- ``sequential``: ``run --no-pipeline`` (front end and window on one thread);
- ``pipelined``: ``run`` (the front end one worker ahead, the outputs bit for bit the same);
- ``realtime``: ``run --realtime`` (camera pace, a deadline per solve, late frames dropped);
- ``thread``, ``process``, ``realtime-process`` (not by default): pipelined (and real time)
  with the front end in a thread or a child process whatever the default worker
  (``runner.IMAGE_WORKER``; a thread shares the GIL with the window, ``frontend/pipeline.py``),
  to choose the default worker.

Printed per profile and mode: wall, real-time factor (data / wall, compilation excluded), ms per
frame per stage (medians of ``timing.csv``: front end compute, the window's wait for it, window
solve, marginalization), peak RSS (the run's process; the front end's child process apart),
keyframe APE (SE(3) alignment) and its ratio to the sequential run's, the lag behind the camera
(max over the run, and max after the start-up catch-up: from the first frame after
initialization that is within a period of its arrival), frames dropped, deadline hits. Bars:
pipelined or realtime at >= 1.0x real time on both profiles with APE within 10 % of sequential;
realtime never more than one frame behind (lag < 2 periods) after the catch-up.

Memory (item 5): one ``--memory-seconds`` (60) pipelined run on medium-1: the resident memory
per frame (``timing.csv``) at each quarter of the run and its slope over the second half,
MiB per minute; and the peak.

The machine is shared: the load average is printed before and after every run; figures taken
under load are not the quiet machine's.

Measured while this was built (2026-12-18, one run each, the machine shared with 6-20 other
jobs: every figure is a loaded machine's, to be re-run quiet). 30 s, keyframe APE:

  profile   mode (commit)              load   RTF    APE cm  dropped  lag max
  fast-1    sequential (d8c02d4)       14/11  0.12   2.05      0      226 s
  fast-1    pipelined, process (d8c02d4) 11/10 0.14  2.05      0      185 s
  fast-1    pipelined, thread (59b1f40) 9/8   0.33   2.05      0       61 s
  fast-1    realtime (59b1f40)         9/9    0.44   5.09    359       38 s
  medium-1  sequential (d8c02d4)       12/9   0.28   1.70      0       76 s
  medium-1  pipelined, process (d8c02d4) 9/9  0.26   1.70      0       85 s
  medium-1  pipelined, thread (59b1f40) 8/8   0.31   1.70      0       65 s
  medium-1  realtime (59b1f40)         8/8    0.39   1.57    359       47 s

Pipelined APE equals sequential to the last digit (the outputs are the same files). No run kept
up with the camera: at 0.3x of real time even one frame in three (``max_dropped_in_a_row`` 2)
is too many, so --realtime's lag grew over the run (on fast-1 it cost 2.5x the APE, on medium-1
nothing). Before the machine filled (load 1-2, 08:05), medium-1 sequential ran at 0.47x: front
end 19 ms, window 59 ms, marginalization 25 ms per frame (means), so the pipeline can at best
reach about 0.6x there and --realtime would drop about half the frames. Memory, medium-1 60 s
pipelined (load 13-16): resident 257 MiB at the first frame, 268 MiB from 5 s to the end
(+0.5 MiB/min over 5-60 s), peak 268 MiB. Run: ``python benchmarks/realtime.py [--runs 3]
[--profiles fast-1 medium-1] [--seconds 30] [--modes sequential pipelined realtime]
[--memory-seconds 60] [--data DIR]``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
import os
import tempfile
import time
from pathlib import Path

import numpy as np

MODES = {"sequential": dict(pipeline=False), "pipelined": dict(pipeline=True),
         "realtime": dict(pipeline=True, realtime=True), "thread": dict(pipeline="thread"),
         "process": dict(pipeline="process"), "realtime-process": dict(pipeline="process", realtime=True)}
DEFAULT_MODES = ("sequential", "pipelined", "realtime")
SEED = 0


def _sequence_dir(data: Path, profile: str, seconds: float) -> Path:
    """Rendered images of ``profile`` under ``data`` (made once, reused)."""
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate
    from gtsam_rsvio.simulation.writer import write_sequence

    folder = data / f"{profile}-{seconds:g}s-seed{SEED}"
    if not (folder / "mav0").is_dir():
        sim = simulate(SimConfig(profile=profile, duration_s=seconds, seed=SEED, mode="images").validate())
        write_sequence(sim, folder, overwrite=True)
    return folder


def _one_run(folder: str, profile: str, mode: str, out: str) -> dict:
    """One run in this (fresh) process; the row of the table."""

    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict, run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run

    load_before = os.getloadavg()[0]
    seq = load_sequence(folder, "auto", None)
    dc = load_config("sim_images")
    cam = seq.calibration.camera
    cfg = estimator_config_from_dict(dc.estimator, EstimatorConfig(), 0.5 * (cam.fx + cam.fy))
    s = run_sequence(seq, cfg, out, frontend=dc.frontend, overwrite=True, **MODES[mode])
    g = seq.groundtruth
    write_tum(Path(out) / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
    ape = evaluate_run(out, Path(out) / "gt.tum", "se3")["rmse_m"]
    tim = _timing(Path(out) / "timing.csv")
    period_ms = s["camera_period_s"] * 1e3
    lag = tim["lag_ms"]
    ok = np.nonzero(lag <= period_ms)[0]
    steady = lag[ok[0]:] if len(ok) else lag
    return {"profile": profile, "mode": mode, "wall_s": s["wall_s"], "data_s": s["data_s"],
            "rtf": s["realtime_factor"], "compile_s": s["compile_s"], "ape_cm": ape * 100.0,
            "frontend_ms": float(np.median(tim["frontend_ms"])),
            "wait_ms": float(np.median(tim["frontend_wait_ms"])),
            "optimization_ms": float(np.median(tim["optimization_ms"])),
            "marginalization_ms": float(np.median(tim["marginalization_ms"])),
            "iterations_mean": float(np.mean(tim["iterations"])),
            "deadline_hits": s["deadline_hits"], "frames_dropped": s["frames_dropped"],
            "frames": s["frames"], "keyframes": s["keyframes"],
            "lag_max_ms": float(lag.max()), "lag_steady_max_ms": float(steady.max()),
            "catchup_frames": int(ok[0]) if len(ok) else None, "period_ms": period_ms,
            "peak_rss_mib": s["peak_rss_mib"], "peak_rss_children_mib": s.get("peak_rss_children_mib"),
            "rss_t_s": ((tim["t_ns"] - tim["t_ns"][0]) * 1e-9).tolist(), "rss_mib": tim["rss_mib"].tolist(),
            "load_before": load_before, "load_after": os.getloadavg()[0]}


def _timing(path: Path) -> dict:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    a = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:] if ln.strip()])
    return {name: a[:, i] for i, name in enumerate(header)}


def _in_fresh_process(fn, *args):
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(fn, *args).result()


def _median(rows: list, key: str):
    v = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(v)) if v else None


def _print_table(results: dict) -> None:
    print(f"\n{'profile':9s} {'mode':10s} {'wall s':>7s} {'RTF':>5s} {'fe ms':>6s} {'wait':>5s} {'opt ms':>6s} "
          f"{'marg':>5s} {'it':>4s} {'RSS MiB':>7s} {'APE cm':>6s} {'ratio':>5s} {'lag max':>8s} {'steady':>7s} "
          f"{'drop':>4s} {'hits':>4s} {'load':>9s}")
    for profile, modes in results.items():
        ref = _median(modes.get("sequential", []), "ape_cm")
        for mode, rows in modes.items():
            if not rows:
                continue
            m = {k: _median(rows, k) for k in rows[0] if isinstance(rows[0][k], (int, float))}
            ratio = m["ape_cm"] / ref if ref else float("nan")
            lag_f = m["lag_max_ms"] / m["period_ms"]
            st_f = m["lag_steady_max_ms"] / m["period_ms"]
            print(f"{profile:9s} {mode:10s} {m['wall_s']:7.1f} {m['rtf']:5.2f} {m['frontend_ms']:6.1f} "
                  f"{m['wait_ms']:5.1f} {m['optimization_ms']:6.1f} {m['marginalization_ms']:5.1f} "
                  f"{m['iterations_mean']:4.1f} {m['peak_rss_mib']:7.0f} {m['ape_cm']:6.2f} {ratio:5.2f} "
                  f"{lag_f:7.1f}f {st_f:6.1f}f {m['frames_dropped']:4.0f} {m['deadline_hits']:4.0f} "
                  f"{m['load_before']:4.1f}/{m['load_after']:4.1f}")
    print("(medians over the runs; RTF = data / (wall - compilation); lag in camera periods, 'steady' after the "
          "start-up catch-up; load = 1-min load average before / after)")


def _memory(rows: dict) -> None:
    t, rss = np.asarray(rows["rss_t_s"]), np.asarray(rows["rss_mib"])
    span = t[-1]
    at = [float(np.interp(q * span, t, rss)) for q in (0.25, 0.5, 0.75, 1.0)]
    half = t >= 0.5 * span
    slope = np.polyfit(t[half] / 60.0, rss[half], 1)[0] if half.sum() > 2 else float("nan")
    print(f"\nmemory, medium-1 {span:.0f} s pipelined: RSS at 1/4, 1/2, 3/4, end of the run "
          + ", ".join(f"{x:.0f}" for x in at) + f" MiB; second half slope {slope:+.1f} MiB/min; "
          f"peak {rows['peak_rss_mib']:.0f} MiB (front-end process {rows['peak_rss_children_mib'] or 0:.0f} MiB)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profiles", nargs="+", default=["fast-1", "medium-1"])
    ap.add_argument("--modes", nargs="+", default=list(DEFAULT_MODES), choices=list(MODES))
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--memory-seconds", type=float, default=60.0, help="0: no memory run")
    ap.add_argument("--data", default=None, help="where the rendered sequences are kept (default: a temp folder)")
    ap.add_argument("--json", default=None, help="write every run's row here")
    a = ap.parse_args(argv)
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    print(f"commit {commit}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f} at start, "
          f"{time.strftime('%Y-%m-%d %H:%M:%S')}")
    data = Path(a.data) if a.data else Path(tempfile.mkdtemp(prefix="realtime-bench-"))
    data.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    for profile in a.profiles if a.runs > 0 else ():
        folder = _sequence_dir(data, profile, a.seconds)
        results[profile] = {m: [] for m in a.modes}
        for run in range(a.runs):
            for mode in a.modes:     # modes interleaved, so a change of load hits each alike
                out = tempfile.mkdtemp(prefix=f"rt-{profile}-{mode}-")
                row = _in_fresh_process(_one_run, str(folder), profile, mode, out)
                results[profile][mode].append(row)
                print(f"{profile} {mode} run {run + 1}: wall {row['wall_s']:.1f} s, RTF {row['rtf']:.2f}, "
                      f"APE {row['ape_cm']:.2f} cm, lag max {row['lag_max_ms']:.0f} ms (steady "
                      f"{row['lag_steady_max_ms']:.0f}), dropped {row['frames_dropped']}, peak RSS "
                      f"{row['peak_rss_mib']:.0f} MiB, load {row['load_before']:.1f}/{row['load_after']:.1f}",
                      flush=True)
    if results:
        _print_table(results)
    mem = None
    if a.memory_seconds > 0:
        folder = _sequence_dir(data, "medium-1", a.memory_seconds)
        mem = _in_fresh_process(_one_run, str(folder), "medium-1", "pipelined",
                                tempfile.mkdtemp(prefix="rt-memory-"))
        _memory(mem)
    if a.json:
        Path(a.json).write_text(json.dumps({"commit": commit, "runs": results, "memory": mem}, indent=1))


if __name__ == "__main__":
    main()
