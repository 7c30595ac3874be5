"""Issue 13's acceptance table: temporal calibration from zero and faults survived.

Sections (``--only`` picks one; every row prints as it finishes):

- ``euroc``: real EuRoC V1_01, 30 s (gtsam's ``eqvio_processed_30s.csv``), ``run``'s defaults
  (offset searched from 0, datasheet noise given, line delay from 0). Bars: keyframe APE
  <= 0.05 m, offset within 0.5 ms of the model study's 3.69 ms, line delay within 2 us of 0.
- ``offsets``: simulated sequences (``--mode images`` through the front end with
  ``configs/sim_images.yaml``'s front end, or ``features``) with hidden camera-IMU offsets of
  -20, -5, 0, +5, +20 ms, on fast-1, medium-1, slow-1; the offset starts at 0. ``--hide
  stamps`` (the default since the session of 2026-12-25): the offset-free sequence with its
  camera stamps moved by ``-offset``, the same images; ``--hide simulate``: the simulator's
  ``time_offset`` effect, which exposes the frames at other times (other images). Bars: APE
  within 1.3x of the offset-free run, offset within 0.3 ms, line delay within 0.3 us. One
  sequence per ``--seeds`` seed and offset. One run's APE is not a figure to take a ratio of:
  on fast-1 images (seed 31, offset 0, held) moving the offset by +5 / -5 us, nothing a sensor
  could tell, gave 0.72 / 1.41 cm against 0.83 cm (measured at ff86552). So the table gives,
  per profile and offset, the median over the seeds (and ``--feature-budgets``), as a ratio
  to the offset-free median (the bar's), and ``x known``: to the median of the same sequences
  run with the true offset given and held (``--known``, the default), which leaves out what
  differs between the sequences and keeps what not knowing the offset costs.
- ``faults``: 20 s medium-1 (feature mode; the visual faults also in images mode) with each
  fault of the acceptance (``simulation/faults.py``); ``--faults`` picks some (the clean run
  always comes along), ``--fault-profiles`` other profiles. Bars: exit without an exception; one SE(3)
  alignment of the whole ``keyframes.tum`` gives APE <= 3x the clean run; no frame between the
  first initialization and the end missing from ``frames.tum`` except those inside an IMU gap.
  Beside it, each trajectory segment's APE aligned on its own (``evaluate_run``'s
  ``segments``): the whole file's APE adds to these the offsets between segments.
- ``noise``: a sequence whose stated IMU noise is 4x too low for the gyro and 250x too high for
  the accelerometer: the run must warn and use the measured level; APE within 1.3x of the run
  given the true noise.

Seeds: 31-33 (none of them used while building the estimator, whose tests and calibration
used seeds 0-11 and 21). Run: ``python benchmarks/robustness.py [--only SECTION] [--mode
images|features] [--seconds 20] [--jobs 2]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

OFFSETS_MS = (-20.0, -5.0, 0.0, 5.0, 20.0)
OFFSET_PROFILES = ("fast-1", "medium-1", "slow-1")
FAULTS = {
    "clean": (),
    "imu gap 35 ms": ("imu_gap=8.0:0.035",),
    "imu gap 0.5 s": ("imu_gap=8.0:0.5",),
    "imu gap 3 s": ("imu_gap=8.0:3.0",),
    "imu gap 0.2 s before init": ("imu_gap=0.3:0.2",),
    "1 s without features": ("no_features=8.0:1.0",),
    "1 s of black images": ("black_images=8.0:1.0",),
    "one sample at 1000 rad/s": ("imu_spike=8.0:1000",),
    "3 s rest": ("rest=8.0:3.0",),
}
VISUAL_FAULTS = ("clean", "1 s without features", "1 s of black images", "3 s rest")
SEED = 31


def _run(sim, tag: str, cfg=None, imu_noise=None, frontend_cfg: bool = False, max_features: int | None = None,
         overrides: dict | None = None, stamp_shift_ns: int = 0, true_offset_ns: int = 0) -> dict:
    """Run the estimator on a simulated sequence; APE over the whole keyframes.tum.
    ``max_features``: the front end's feature budget instead of ``sim_images``' (images mode);
    ``overrides``: estimator settings applied last (over ``sim_images``' too);
    ``stamp_shift_ns``: added to every camera stamp (the images and tracks unchanged);
    ``true_offset_ns``: the hidden offset (frames are checked for on the IMU clock)."""
    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict, run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run, read_tum_ns

    seq = sim.sequence
    if sim.config.mode == "images":
        # rendered images reach the front end from files, as a user's sequence would
        from gtsam_rsvio.datasets.detect import load_sequence
        from gtsam_rsvio.simulation.writer import write_sequence

        folder = write_sequence(sim, tempfile.mkdtemp(prefix=f"rob-seq-{sim.config.profile}-"), progress=False)
        if stamp_shift_ns:
            _shift_camera_stamps(Path(folder), stamp_shift_ns)
        seq = load_sequence(str(folder), "auto", None)
    elif stamp_shift_ns:
        seq = dataclasses.replace(seq, features=[dataclasses.replace(f, t_ns=int(f.t_ns) + stamp_shift_ns)
                                                 for f in seq.features])
    if imu_noise is not None:
        seq = dataclasses.replace(seq, imu_noise=imu_noise)
    base = cfg or EstimatorConfig()
    frontend = None
    if frontend_cfg:
        dc = load_config("sim_images")
        cam = seq.calibration.camera
        base = estimator_config_from_dict(dc.estimator, base, 0.5 * (cam.fx + cam.fy))
        frontend = dc.frontend if max_features is None else dataclasses.replace(dc.frontend, max_features=max_features)
    base = dataclasses.replace(base, **(overrides or {}))
    out = Path(tempfile.mkdtemp(prefix="rob-" + "".join(c if c.isalnum() or c in "+-." else "_" for c in tag) + "-"))
    row = {"tag": tag, "out": str(out)}
    try:
        s = run_sequence(seq, base, out, frontend=frontend, overwrite=True)
    except Exception as err:  # noqa: BLE001 - a row records any failure
        row.update(status="exception", error=f"{type(err).__name__}: {err}")
        return row
    g = sim.sequence.groundtruth
    write_tum(out / "gt.tum", g.t_ns, g.p_W_B, g.q_W_B_wxyz)
    ape = evaluate_run(out, out / "gt.tum", "se3")
    row.update(status=s["status"], ape_m=ape["rmse_m"], segment_apes_m=[g["rmse_m"] for g in ape.get("segments", [])],
               offset_s=s["time_offset_final_s"], line_delay_s=s["line_delay_final_s"],
               segments=s["segments"], events=s["events"], imu_check=s.get("imu_check"))
    # frames missing between the first initialization and the end, outside IMU gaps
    written = read_tum_ns(out / "frames.tum").t_ns
    frames_ns = np.array([im.t_ns for im in seq.images] if seq.images is not None else
                         [f.t_ns for f in seq.features], dtype=np.int64) + int(true_offset_ns)   # IMU clock
    gaps = [(f["t_start_ns"], f["t_end_ns"]) for f in sim.truth.get("faults", []) if f.get("name") == "imu_gap"]
    rows_s = seq.calibration.camera.height * 1e-4 + 0.01         # the rows' reach (td bound) + margin
    last = int(seq.imu.t_ns[-1]) - int(rows_s * 1e9)
    inside = np.zeros(len(frames_ns), bool)
    for a, b in gaps:
        inside |= (frames_ns + int(rows_s * 1e9) >= a) & (frames_ns <= b)
    want = frames_ns[(frames_ns >= (written[0] if len(written) else 0)) & ~inside & (frames_ns < last)]
    # rows are stamped on the IMU clock (image stamp + the offset estimate then): match within
    # half a frame period (an offset estimate off by up to 25 ms still matches)
    i = np.clip(np.searchsorted(written, want), 1, max(len(written) - 1, 1))
    near = np.minimum(np.abs(written[i - 1] - want), np.abs(written[np.minimum(i, len(written) - 1)] - want))
    row["missing_frames"] = int((near > 25_000_000).sum()) if len(written) else int(len(want))
    return row


def _shift_camera_stamps(folder: Path, shift_ns: int) -> None:
    """Add ``shift_ns`` to the stamps of ``mav0/cam0/data.csv`` (the image files keep their names)."""
    path = folder / "mav0" / "cam0" / "data.csv"
    lines = path.read_text().splitlines()
    out = [lines[0]] + [f"{int(a) + shift_ns},{b}" for a, b in (ln.split(",", 1) for ln in lines[1:] if ln.strip())]
    path.write_text("\n".join(out) + "\n")


def _offset_job(profile: str, offset_ms: float, mode: str, seconds: float, max_features: int | None = None,
                seed: int = SEED, known: bool = False, hide: str = "stamps") -> dict:
    """One hidden-offset run; ``known``: the same sequence with the true offset given and held
    (no search, no online estimate): the reference that isolates what not knowing it costs.

    ``hide``: ``stamps`` (default) takes the offset-free sequence and moves its camera stamps by
    ``-offset`` (``t_imu = t_cam + offset``): the same images, tracks and IMU, so the APE ratio to
    the offset-free run is what the offset costs; ``simulate`` lets the simulator expose the
    frames ``offset`` after their stamps on the stamp grid, which renders other images at other
    times (a different sequence: fast-1's APE varies 0.8-3.9 cm between such sequences, held at
    the true offset)."""
    from gtsam_rsvio.simulation.config import SimConfig, parse_effects
    from gtsam_rsvio.simulation.simulate import simulate

    if hide not in ("stamps", "simulate"):
        raise ValueError(f"hide must be stamps or simulate, not {hide!r}")
    cfg = SimConfig(profile=profile, duration_s=seconds, seed=seed, mode=mode)
    if offset_ms and hide == "simulate":
        cfg = dataclasses.replace(cfg, effects=parse_effects([f"time_offset={offset_ms * 1e-3}"], cfg.effects))
    sim = simulate(cfg.validate())
    shift_ns = int(round(-offset_ms * 1e6)) if hide == "stamps" else 0
    tag = (f"{profile}-{offset_ms:+g}ms-{mode}-s{seed}" + ("" if max_features is None else f"-{max_features}f")
           + ("-known" if known else ""))
    held = dict(calibrate_time_offset=False, estimate_time_offset=False, time_offset_init_s=offset_ms * 1e-3)
    row = _run(sim, tag, frontend_cfg=(mode == "images"), max_features=max_features, overrides=held if known else None,
               stamp_shift_ns=shift_ns, true_offset_ns=int(round(offset_ms * 1e6)))
    row.update(profile=profile, true_offset_s=offset_ms * 1e-3, true_line_delay_s=sim.line_delay_true_s,
               max_features=max_features, seed=seed, known=known)
    return row


def _fault_job(name: str, mode: str, seconds: float, profile: str = "medium-1") -> dict:
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.faults import simulate_with_faults

    sim = simulate_with_faults(SimConfig(profile=profile, duration_s=seconds, seed=SEED, mode=mode), FAULTS[name])
    row = _run(sim, f"fault-{profile}-{name.replace(' ', '_')}-{mode}", frontend_cfg=(mode == "images"))
    row.update(fault=name, mode=mode, profile=profile)
    return row


def _noise_job(which: str, seconds: float) -> dict:
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    sim = simulate(SimConfig(profile="medium-1", duration_s=seconds, seed=SEED + 1))
    true = sim.sequence.imu_noise
    wrong = dataclasses.replace(true, gyroscope_noise_density=true.gyroscope_noise_density / 4.0,
                                accelerometer_noise_density=true.accelerometer_noise_density * 250.0)
    if which == "true noise given":
        return dict(_run(sim, "noise-true", EstimatorConfig(imu_noise_policy="given")), case=which)
    if which == "wrong noise, kept (policy given)":
        return dict(_run(sim, "noise-wrong-given", EstimatorConfig(imu_noise_policy="given"), wrong), case=which)
    return dict(_run(sim, "noise-wrong-measured", EstimatorConfig(), wrong), case=which)


def _euroc_job() -> dict:
    import gtsam

    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run

    here = Path(__file__).resolve().parents[1]
    seq = load_sequence(gtsam.findExampleDataFile("eqvio_processed_30s.csv"), "auto", None)
    out = Path(tempfile.mkdtemp(prefix="rob-euroc-"))
    s = run_sequence(seq, EstimatorConfig(), out, overwrite=True)
    gt = here / "gtsam_rsvio" / "data" / "euroc_v1_01" / "groundtruth_eqvio_window.csv"
    return {"status": s["status"], "ape_m": evaluate_run(out, gt, "se3")["rmse_m"],
            "offset_s": s["time_offset_final_s"], "line_delay_s": s["line_delay_final_s"],
            "search": s.get("time_offset_search"), "segments": s["segments"], "out": str(out)}


LINES: list[str] = []


def emit(text: str = "", flush: bool = True) -> None:
    """Print a table line and keep it for ``--out``."""
    print(text, flush=flush)
    LINES.append(text)


def _write_report(path: str, argv: list[str]) -> None:
    """The printed tables as a markdown file, stamped with the commit and the machine load."""
    import os
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=Path(__file__).parent).stdout.strip()
        except OSError:
            return "?"

    dirty = "-dirty" if git("status", "--porcelain", "--untracked-files=no") else ""
    head = (f"# Robustness (issue 13)\n\nGenerated by `python benchmarks/robustness.py {' '.join(argv)}` at commit "
            f"{git('rev-parse', '--short', 'HEAD')}{dirty}; load average at the end "
            f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores.\n\n```\n")
    Path(path).write_text(head + "\n".join(LINES).strip("\n") + "\n```\n")


def _fmt(x, scale=1.0, nd=2):
    return "-" if x is None else f"{x * scale:.{nd}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=["euroc", "offsets", "faults", "noise"], default=None)
    ap.add_argument("--mode", choices=["images", "features"], default="images")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--profiles", nargs="*", default=list(OFFSET_PROFILES))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--faults", nargs="*", default=list(FAULTS), choices=list(FAULTS), metavar="FAULT",
                    help="faults section: these faults only (the clean run always; e.g. --faults 'imu gap 3 s')")
    ap.add_argument("--fault-profiles", nargs="*", default=["medium-1"], help="faults section: on these profiles")
    ap.add_argument("--offsets-ms", nargs="*", type=float, default=list(OFFSETS_MS),
                    help="offsets section: these hidden offsets (0 is always run: the ratios' reference)")
    ap.add_argument("--feature-budgets", nargs="*", type=int, default=None,
                    help="offsets section, images mode: run each offset at each of these front-end feature budgets "
                         "and compare the medians over them (the run-to-run spread of one run's APE)")
    ap.add_argument("--seeds", nargs="*", type=int, default=[SEED],
                    help="offsets section: one sequence per seed and offset, and the medians over them")
    ap.add_argument("--known", action=argparse.BooleanOptionalAction, default=True,
                    help="offsets section: also run each sequence with the true offset given and held")
    ap.add_argument("--hide", choices=["stamps", "simulate"], default="stamps",
                    help="offsets section: how the offset is hidden (_offset_job): the offset-free sequence's camera "
                         "stamps moved (default), or the simulator's time_offset effect (other images)")
    ap.add_argument("--json", default=None, help="also write every row to this file")
    ap.add_argument("--out", default=None, help="also write the tables as markdown (e.g. results/robustness.md)")
    a = ap.parse_args()
    rows = []
    with ProcessPoolExecutor(a.jobs) as ex:
        if a.only in (None, "euroc"):
            r = ex.submit(_euroc_job).result()
            rows.append(dict(r, section="euroc"))
            emit(f"EuRoC V1_01 30 s, defaults: APE {_fmt(r['ape_m'], 100)} cm (bar 5), offset "
                  f"{_fmt(r['offset_s'], 1e3)} ms (bar 3.69 +- 0.5), line delay {_fmt(r['line_delay_s'], 1e6)} us "
                  f"(bar 0 +- 2), segments {r['segments']}, {r['status']}", flush=True)
        if a.only in (None, "offsets"):
            offsets = [0.0] + [o for o in a.offsets_ms if o != 0.0]
            budgets = a.feature_budgets or [None]
            seeds = a.seeds
            emit(f"\nhidden offsets ({a.hide}), {a.mode}, {a.seconds:g} s, seeds {seeds}"
                 + ("" if budgets == [None] else f", feature budgets {budgets}")
                 + ("; x known: against the same sequence with the true offset given and held" if a.known else "") + "\n"
                 "profile   | seed | true ms | budget | APE cm | x clean | x known | offset err ms | line delay err us | segments",
                 flush=True)
            cases = [(p, sd, o, b) for p in a.profiles for sd in seeds for o in offsets for b in budgets]
            futs = {c + (False,): ex.submit(_offset_job, c[0], c[2], a.mode, a.seconds, c[3], c[1], hide=a.hide)
                    for c in cases}
            if a.known:
                futs.update({c + (True,): ex.submit(_offset_job, c[0], c[2], a.mode, a.seconds, c[3], c[1], True,
                                                    hide=a.hide) for c in cases})

            def ape(key):
                return futs[key].result().get("ape_m") if key in futs else None

            for c in cases:
                p, sd, o, b = c
                r = futs[c + (False,)].result()
                rows.append(dict(r, section="offsets"))
                if a.known:
                    rows.append(dict(futs[c + (True,)].result(), section="offsets"))
                if r["status"] == "exception":
                    emit(f"{p:9s} | {sd:4d} | {o:+7.1f} | {b or '-':>6} | {r['error']}", flush=True)
                    continue
                clean, known = ape((p, sd, 0.0, b, False)), ape(c + (True,))
                x_clean = r["ape_m"] / clean if clean else float("nan")
                x_known = r["ape_m"] / known if known else float("nan")
                emit(f"{p:9s} | {sd:4d} | {o:+7.1f} | {b or '-':>6} | {r['ape_m'] * 100:6.2f} | {x_clean:7.2f} | "
                     f"{x_known:7.2f} | {(r['offset_s'] - r['true_offset_s']) * 1e3:+13.3f} | "
                     f"{(r['line_delay_s'] - r['true_line_delay_s']) * 1e6:+17.3f} | {r['segments']}", flush=True)
            if len(seeds) * len(budgets) > 1:
                emit("\nmedians over the seeds and budgets (x clean: ratio of the medians; range: min-max APE cm)\n"
                     "profile   | true ms | median APE cm | x clean | median known cm | x known | range")
                for p in a.profiles:
                    med = {}
                    for o in offsets:
                        apes = np.array([x for x in (ape((p, sd, o, b, False)) for sd in seeds for b in budgets)
                                         if x is not None])
                        kn = np.array([x for x in (ape((p, sd, o, b, True)) for sd in seeds for b in budgets)
                                       if x is not None])
                        if not apes.size:
                            continue
                        med[o] = float(np.median(apes))
                        mk = float(np.median(kn)) if kn.size else float("nan")
                        emit(f"{p:9s} | {o:+7.1f} | {med[o] * 100:13.2f} | {med[o] / med.get(0.0, np.nan):7.2f} | "
                             f"{mk * 100:15.2f} | {med[o] / mk:7.2f} | {apes.min() * 100:.2f}-{apes.max() * 100:.2f}",
                             flush=True)
        if a.only in (None, "faults"):
            names = ["clean"] + [n for n in a.faults if n != "clean"]
            for prof in a.fault_profiles:
                emit(f"\nfaults, {prof}, {a.seconds:g} s, seed {SEED}\n"
                      "fault                       | mode     | status    | APE cm | x clean | segments | missing frames "
                      "| APE per segment, each aligned on its own, cm",
                      flush=True)
                jobs = ([(n, "features") for n in names]
                        + [(n, "images") for n in names if n in VISUAL_FAULTS and a.mode == "images"])
                futs = {j: ex.submit(_fault_job, j[0], j[1], a.seconds, prof) for j in jobs}
                clean = {m: futs[("clean", m)].result() for m in {m for _, m in jobs}}
                for j in jobs:
                    r = futs[j].result()
                    rows.append(dict(r, section="faults"))
                    if r["status"] == "exception":
                        emit(f"{j[0]:27s} | {j[1]:8s} | {r['error']}", flush=True)
                        continue
                    ratio = r["ape_m"] / clean[j[1]]["ape_m"]
                    per = " / ".join(_fmt(x, 100) for x in r.get("segment_apes_m") or []) or "-"
                    emit(f"{j[0]:27s} | {j[1]:8s} | {r['status']:9s} | {r['ape_m'] * 100:6.2f} | {ratio:7.2f} | "
                          f"{r['segments']:8d} | {r['missing_frames']:14d} | {per}", flush=True)
        if a.only in (None, "noise"):
            emit(f"\nstated IMU noise: gyro 4x low, accelerometer 250x high (medium-1, {a.seconds:g} s)", flush=True)
            cases = ("true noise given", "wrong noise, kept (policy given)", "wrong noise, measured (default)")
            futs = {c: ex.submit(_noise_job, c, a.seconds) for c in cases}
            ref = futs[cases[0]].result()
            for c in cases:
                r = futs[c].result()
                rows.append(dict(r, section="noise"))
                warned = bool(r.get("imu_check") and r["imu_check"]["given_disagrees"])
                emit(f"{c:34s}: APE {_fmt(r.get('ape_m'), 100)} cm, x true {r['ape_m'] / ref['ape_m']:.2f}, "
                      f"warned {warned}, {r['status']}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=str))
    if a.out:
        import sys

        _write_report(a.out, sys.argv[1:])


if __name__ == "__main__":
    main()
