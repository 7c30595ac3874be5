"""Regenerate every file under ``results/`` and the README's measured table at the current commit.

Each *generator* runs existing benchmark scripts or CLI commands as subprocesses, one generator at
a time (the timing benchmarks need the cores), and writes

  results/NAME.md    the commands' output, under a stamp header
  results/NAME.json  the stamp and the figures the commands wrote (their ``--json`` files, or
                     what this script measured of the subprocess: wall and CPU time, exit code)

The stamp (first line of every ``.md``, an HTML comment holding JSON; ``"stamp"`` in every
``.json``) gives the commit, whether the tracked files differed from it (refused unless
``--allow-dirty``; the differing files are listed; ``results/`` and ``README.md``, this script's
outputs, are not counted), the UTC date, the load averages at start and
end, and the machine: cores, CPU model, python / gtsam / numba / numpy / opencv versions. The
README's table between ``<!-- measured:begin -->`` and ``<!-- measured:end -->`` is then rebuilt
from the ``.json`` files: one row per generator, its figure computed from the data (bars are data;
"met" / "not met" is computed from the figure and the bar), its command and the commit its figure
came from. A generator without a file yet says so and where its figures were last written.

    python benchmarks/results.py --list                     # generators, expected minutes, stamps
    python benchmarks/results.py                            # all (about 3.5 h on 2 cores)
    python benchmarks/results.py --only spline,factors      # a subset
    python benchmarks/results.py --readme-only              # only rebuild the README table

``--jobs N`` is passed to the generators that run jobs in parallel (estimator, robustness,
benchmark, detection); generators themselves run one after the other.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import re
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
README = ROOT / "README.md"
BEGIN, END = "<!-- measured:begin -->", "<!-- measured:end -->"
STAMP_PREFIX = "<!-- stamp: "
FIGURE_LINE = "Figure (computed by `benchmarks/results.py` from the output below): "


# ------------------------------------------------------------------ stamp

def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    except OSError:
        return ""


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "absent"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def dirty_files() -> list[str]:
    """Tracked files that differ from HEAD (untracked files are not the commit's code)."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                             text=True, cwd=ROOT).stdout
    except OSError:
        return ["(git not found)"]
    files = [line[3:].split(" -> ")[-1] for line in out.splitlines() if line.strip()]
    return [f for f in files if not f.startswith("results/") and f != "README.md"]   # this script's outputs


def machine() -> dict:
    return {"cores": os.cpu_count(), "cpu": _cpu_model(), "python": platform.python_version(),
            "gtsam": _version("gtsam"), "numba": _version("numba"), "numpy": _version("numpy"),
            "opencv": _version("opencv-python-headless") if _version("opencv-python") == "absent"
            else _version("opencv-python")}


def start_stamp(name: str) -> dict:
    files = dirty_files()
    return {"generator": name, "commit": _git("rev-parse", "--short=7", "HEAD"),
            "commit_full": _git("rev-parse", "HEAD"), "dirty": bool(files), "dirty_files": files,
            "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "load_start": [round(x, 2) for x in os.getloadavg()], "machine": machine()}


def commit_label(stamp: dict) -> str:
    return stamp["commit"] + ("-dirty" if stamp.get("dirty") else "")


def read_stamp(md_path: Path) -> dict | None:
    """The stamp of a results ``.md`` (its first line), or None."""
    try:
        first = md_path.read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    if not first.startswith(STAMP_PREFIX) or not first.endswith(" -->"):
        return None
    return json.loads(first[len(STAMP_PREFIX):-4])


# ------------------------------------------------------------------ generators

@dataclasses.dataclass(frozen=True)
class Step:
    """One subprocess. ``argv`` may hold ``{python}``, ``{tmp}`` (the generator's scratch folder),
    ``{json}`` (this step's JSON output, loaded afterwards if the command wrote it), ``{jobs}``."""
    label: str
    argv: tuple[str, ...]
    env: tuple[tuple[str, str], ...] = ()
    writes_json: bool = True
    exit_is_data: bool = False      # a non-zero exit is a result (a failed run), not a failed generator


@dataclasses.dataclass(frozen=True)
class Generator:
    name: str
    what: str                       # the README's "what" cell: what the figure is
    steps: tuple[Step, ...]
    minutes: float                  # expected wall time on this 2-core machine (loaded)
    figure: Callable[[dict], str]   # data -> the README's figure cell
    collect: Callable[[Path, dict], dict] | None = None   # (scratch folder, data) -> extra data
    legacy: tuple[str, ...] = ()    # older hand-assembled files under results/ this one replaces
    last_measured: str = ""         # where the README's figure came from before this script


def _py(script: str, *args: str) -> tuple[str, ...]:
    return ("{python}", f"benchmarks/{script}", *args)


def _met(ok: bool) -> str:
    return "met" if ok else "not met"


def _rng(values, fmt="{:.2f}", sep="-") -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    lo, hi = min(v), max(v)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)}{sep}{fmt.format(hi)}"


def fig_compilation(d: dict) -> str:
    """Issue 14's bar is the compilation the first demo spends and prints ("compiled N kernels in
    X s"), at most 15 s; the whole command's wall (imports, the 4 s run, writing) stands beside it."""
    s = d["steps"]["demo"]
    rep = d.get("compile_report")
    m = re.search(r"in ([0-9.]+) s", rep or "")
    verdict = f"bar 15 s: {_met(float(m.group(1)) <= 15.0)}" if m else "bar 15 s: not measured"
    return (f"the run's own report: {rep or 'no compilation reported'} ({verdict}); the whole command "
            f"{s['wall_s']:.1f} s wall, {s['cpu_s']:.1f} s CPU with an empty cache")


def fig_spline(d: dict) -> str:
    j = d["spline"]
    ok = j["vectorized_us"] <= j["bar_vectorized_us"] and j["single_us"] <= j["bar_single_us"]
    return (f"{j['vectorized_us']:.2f} us/time vectorized, {j['single_us']:.1f} us single call "
            f"(bars {j['bar_vectorized_us']:g} / {j['bar_single_us']:g}: {_met(ok)})")


def fig_factors(d: dict) -> str:
    j = d["factors"]
    return (f"{j['window_cpu_ms']:.1f} ms process CPU, {j['window_wall_ms']:.1f} ms wall as CustomFactors "
            f"({j['track_factors']} track factors; bar {j['bar_window_ms']:g} ms: {_met(j['window_cpu_ms'] <= j['bar_window_ms'])}); "
            f"{j['estimator_system_ms']:.1f} ms wall as the estimator builds it (batched tracks "
            f"{j['estimator_tracks_ms']:.1f} ms of it)")


def fig_frontend(d: dict) -> str:
    j = d["frontend"]
    i = j["inputs"]
    bar_inputs = [k for k in ("moving", "moving*", "euroc") if k in i]
    ok = all(i[k]["cpu_ms"] <= j["bar_ms"] for k in bar_inputs)
    parts = [f"{i['moving']['cpu_ms']:.1f} ms CPU per frame with the paper's settings"]
    if "moving*" in i:
        parts.append(f"{i['moving*']['cpu_ms']:.1f} ms with the simulator's")
    if "euroc" in i:
        parts.append(f"{i['euroc']['cpu_ms']:.1f} ms on real EuRoC frames")
    txt = ", ".join(parts) + f" (bar {j['bar_ms']:g} ms: {_met(ok)})"
    if "moving-720" in i and "moving-720/2" in i:
        txt += (f"; 1280x720: {i['moving-720']['cpu_ms']:.1f} ms full, {i['moving-720/2']['cpu_ms']:.1f} ms "
                "downscaled 0.5 (no bar)")
    return txt + "; best of 5 runs, 1 thread"


def fig_frontend_sim(d: dict) -> str:
    labels = [k for k in ("fast-1", "medium-1", "slow-1") if k in d]
    js = [d[k] for k in labels]

    def col(fmt, key, scale=1.0):
        return " / ".join(fmt.format(scale * j[key]) for j in js)

    b = js[0]["bars"]
    met = [k for k, j in zip(labels, js) if all(j["passes"].values())]
    return (f"{' / '.join(labels)}: features per frame {col('{:.0f}', 'mean_per_frame')}, "
            f"> 2 px from the truth {col('{:.2f}', 'frac_over_2px', 100)} %, median track length "
            f"{col('{:g}', 'median_track_length')} frames (the simulator's feature mode on the same motion: "
            f"{col('{:g}', 'ideal_median_track_length')}); bars {b['mean_per_frame']:g} / {100 * b['frac_over_2px']:g} % / "
            f"{b['median_track_length']:g} frames: met on {', '.join(met) if met else 'none'}")


def fig_frontend_720(d: dict) -> str:
    f, h = d["full"], d["half"]
    return (f"fast-1 rendered at 1280x720, full / downscale 0.5: median error {f['median_error_px']:.2f} / "
            f"{h['median_error_px']:.2f} px, > 2 px {100 * f['frac_over_2px']:.1f} / {100 * h['frac_over_2px']:.1f} %, "
            f"median track length {f['median_track_length']:g} / {h['median_track_length']:g} frames")


def fig_frontend_euroc(d: dict) -> str:
    j = d["frontend_euroc"]
    n, ref, eq, pap = j["frames"], j["eqvio_file"], j["eqvio"], j["paper"]
    txt = (f"at eqvio's budget ({eq['tracks']} tracks found): {eq['ratio_min']:.2f}-{eq['ratio_max']:.2f}x its count per "
           f"frame (bar 0.5-2: {_met(eq['counts_within_2'])}); mean track length {eq['mean_track_length']:.1f} vs "
           f"{ref['mean_track_length']:.1f} frames, tracks spanning all {n} frames {eq['tracks_spanning_clip']} of "
           f"{eq['tracks']} vs {ref['tracks_spanning_clip']} of {ref['tracks']}; with the paper's 150: mean "
           f"{pap['mean_track_length']:.1f}, {pap['tracks_spanning_clip']} of {pap['tracks']} span the clip")
    if eq["median_track_length"] == ref["median_track_length"] == n:
        txt += f" (medians are the clip's {n} frames for both: they cannot discriminate)"
    return txt


def fig_estimator(d: dict) -> str:
    rows = d["estimator"]
    cv = {k.split("/")[0]: r for k, r in rows.items() if k.endswith("/ctrl-vio")}
    gs = {k.split("/")[0]: r for k, r in rows.items() if k.endswith("/gs")}
    failed = [p for p, r in cv.items() if "error" in r]
    good = {p: r for p, r in cv.items() if "error" not in r}
    ape = [r["ape_m"] * 100 for r in good.values()]
    lderr = [abs(r["ld_mean_us"] - r["truth_us"]) for r in good.values() if "ld_mean_us" in r]
    fast = [p for p in good if p.startswith("fast")]
    conv = [good[p].get("ld_converged_s") for p in fast]
    rt = [r["summary"]["realtime_factor"] for r in good.values()]
    ratios = [gs[p]["ape_m"] / good[p]["ape_m"] for p in fast if gs.get(p, {}).get("ape_m")]
    txt = (f"keyframe APE {_rng(ape, '{:.1f}')} cm on {len(good)} of {len(cv)} profiles (bar 3 cm: "
           f"{_met(not failed and max(ape) <= 3.0)}); line delay error at most {max(lderr):.2f} us (bar 0.5: "
           f"{_met(max(lderr) <= 0.5)})")
    if conv:
        ok = all(c is not None and c <= 2.0 for c in conv)
        txt += f", settled in {', '.join('-' if c is None else f'{c:.1f}' for c in conv)} s on the fast profiles (bar 2 s: {_met(ok)})"
    if ratios:
        txt += f"; GS / Ctrl-VIO APE on the fast profiles {_rng(ratios, '{:.0f}')} (bar 3: {_met(min(ratios) >= 3)})"
    txt += f"; {_rng(rt)}x real time (bar 0.3: {_met(min(rt) >= 0.3)})"
    if failed:
        txt += f"; failed: {', '.join(failed)}"
    return txt


def fig_knots(d: dict) -> str:
    import numpy as np

    from gtsam_rsvio.simulation.profiles import PROFILES

    rows = d["knots"]                                   # "profile/knots/seed" -> row (knots.py)
    measured = {k.split("/")[0] for k in rows}
    prof = [p for p in PROFILES if p in measured] + sorted(measured - set(PROFILES))   # knots.py's order

    def med(p, lab):
        v = [r["ape_m"] for k, r in rows.items() if k.split("/")[:2] == [p, lab] and r.get("ape_m") is not None]
        return float(np.median(v)) if v else None

    parts, worst, mixed = [], 0.0, None
    for p in prof:
        labs = {k.split("/")[1] for k in rows if k.startswith(p + "/")}
        fixed = {lab: med(p, lab) for lab in labs if lab not in ("adaptive", "auto") and med(p, lab) is not None}
        ad = med(p, "adaptive")
        if ad is None or not fixed:
            parts.append(f"{p} failed")
            worst = float("inf")
            continue
        best = min(fixed, key=fixed.get)
        x = ad / fixed[best]
        worst = max(worst, x)
        parts.append(f"{p} {x:.2f}x (best fixed {best} s)")
        if p.startswith("mixed"):
            mixed = x
    seeds = sorted({k.split("/")[2] for k in rows})
    txt = (f"adaptive knots, median APE over seed(s) {', '.join(seeds)} x the best fixed spacing's: "
           + "; ".join(parts) + f" (bar: at least as good: {_met(worst <= 1.0)}, worst {worst:.2f}x)")
    if mixed is not None:
        txt += f"; on mixed-1 better than every fixed spacing ({mixed:.2f}x: {_met(mixed < 1.0)})"
    return txt


def fig_independent(d: dict) -> str:
    rows = d["independent"]
    runs = [r for r in rows if not r.get("known")]
    ok = [r for r in runs if r.get("ape_m") is not None]
    searched = {(r["seed"], r["speed"], r["offset_ms"]): r["ape_m"] for r in ok}
    clean = {(r["seed"], r["speed"]): r["ape_m"] for r in ok if r["offset_ms"] == 0.0}

    def broke(r):   # a known-offset run that broke: several segments, or 10x the searched run's APE
        s = searched.get((r["seed"], r["speed"], r["offset_ms"]))
        return (r.get("segments") or 1) > 1 or (s is not None and r["ape_m"] > 10 * s)

    known_rows = [r for r in rows if r.get("known") and r.get("ape_m")]
    known = {(r["seed"], r["speed"], r["offset_ms"]): r["ape_m"] for r in known_rows if not broke(r)}
    x_clean = [r["ape_m"] / clean[(r["seed"], r["speed"])] for r in ok
               if r["offset_ms"] != 0.0 and clean.get((r["seed"], r["speed"]))]
    x_known = [r["ape_m"] / known[(r["seed"], r["speed"], r["offset_ms"])] for r in ok
               if (r["seed"], r["speed"], r["offset_ms"]) in known]
    oe = [abs(r["offset_err_ms"]) for r in ok if r.get("offset_err_ms") is not None]
    le = [abs(r["line_delay_err_us"]) for r in ok if r.get("line_delay_err_us") is not None]
    txt = (f"{len(ok)} of {len(runs)} runs completed; keyframe APE {_rng([r['ape_m'] * 100 for r in ok], '{:.2f}')} cm; "
           f"with a hidden offset {_rng(x_clean)}x the offset-free run (bar 1.3: {_met(bool(x_clean) and max(x_clean) <= 1.3)}), "
           f"{_rng(x_known)}x the known-offset run")
    bad = [f"seed {r['seed']} speed {r['speed']:g}: {r['ape_m'] * 100:.0f} cm, {r.get('segments') or 1} segment(s)"
           for r in known_rows if broke(r)]
    if bad:
        txt += f" where it held; it broke on {'; '.join(bad)}"
    if oe:
        txt += f"; offset within {max(oe):.3f} ms (bar 0.3: {_met(max(oe) <= 0.3)})"
    if le:
        txt += f", line delay within {max(le):.2f} us (bar 0.3: {_met(max(le) <= 0.3)})"
    knots = sorted({r["knot_dt_s"] for r in ok if r.get("knot_dt_s") is not None})
    return txt + "; knots chosen " + ", ".join(f"{k:g}" for k in knots) + " s"


FE_CASES = (("fast-1", 0), ("fast-1", 1), ("fast-1", 2), ("fast-2", 0), ("medium-1", 0))


def collect_frontend_estimator(tmp: Path, data: dict) -> dict:
    out = {}
    for prof, seed in FE_CASES:
        run = tmp / f"run-{prof}-s{seed}"
        row = {}
        for name in ("ape.json", "summary.json"):
            if (run / name).exists():
                row[name.split(".")[0]] = json.loads((run / name).read_text())
        if "summary" in row:
            s = row["summary"]
            row = {"ape_m": row.get("ape", {}).get("rmse_m"), "status": s.get("status"),
                   "line_delay_s": s.get("line_delay_final_s"), "time_offset_s": s.get("time_offset_final_s"),
                   "segments": s.get("segments"), "realtime_factor": s.get("realtime_factor")}
            truth = tmp / f"sim-{prof}-s{seed}" / "truth.yaml"
            if truth.exists():
                import yaml

                row["line_delay_true_s"] = yaml.safe_load(truth.read_text()).get("line_delay_s_true")
        out[f"{prof}/s{seed}"] = row
    return {"runs": out}


def fig_frontend_estimator(d: dict) -> str:
    runs = d["runs"]
    apes = ", ".join(f"{k} " + ("-" if r.get("ape_m") is None else f"{100 * r['ape_m']:.2f}") for k, r in runs.items())
    lderr = [abs(r["line_delay_s"] - r["line_delay_true_s"]) * 1e6 for r in runs.values()
             if r.get("line_delay_s") is not None and r.get("line_delay_true_s") is not None]
    st = sorted({str(r.get("status")) for r in runs.values()})
    return (f"keyframe APE (cm) {apes}; line delay error at most {max(lderr):.2f} us" if lderr else f"keyframe APE (cm) {apes}") + \
        f"; status {', '.join(st)}"


def _fe_steps() -> tuple[Step, ...]:
    steps = []
    for prof, seed in FE_CASES:
        sim, run = f"{{tmp}}/sim-{prof}-s{seed}", f"{{tmp}}/run-{prof}-s{seed}"
        steps += [Step(f"simulate {prof} s{seed}", ("gtsam-rsvio", "simulate", prof, "--mode", "images", "--duration", "20",
                                                    "--seed", str(seed), "--out", sim, "--no-progress"), writes_json=False),
                  Step(f"run {prof} s{seed}", ("gtsam-rsvio", "run", sim, "--config", "sim_images", "--out", run),
                       writes_json=False, exit_is_data=True),
                  Step(f"evaluate {prof} s{seed}", ("gtsam-rsvio", "evaluate", run, "--gt", sim), writes_json=False,
                       exit_is_data=True)]
    return tuple(steps)


def collect_paper_tables(tmp: Path, data: dict) -> dict:
    """Copy the benchmark's tables, plots and results.json under results/ (stamped later)."""
    bench = tmp / "bench"
    d = json.loads((bench / "results.json").read_text())
    rows = [r for r in d["results"] if r.get("ok") and r["job"].get("study") == "main"]
    by = {}
    for r in rows:
        by.setdefault(r["job"]["method"], {})[r["job"]["sequence"]["name"]] = r["ape"]["rmse_m"]
    ld = {}
    for r in rows:
        if r["job"]["method"] in ("ctrl-vio", "ctrl-vio-margimu") and r.get("line_delay_last"):
            ld.setdefault(r["job"]["method"], []).append(abs(r["line_delay_last"]["mean"] - r["line_delay_true_us"]))
    return {"ape_m": by, "line_delay_abs_err_us": {m: max(v) for m, v in ld.items()},
            "_files": {"tables.md": bench / "tables.md", "results.json": bench / "results.json",
                       **{p.name: p for p in bench.glob("*.png")}}}


def fig_paper_tables(d: dict) -> str:
    a = d["ape_m"]
    parts = [f"{m} {_rng([100 * v for v in a[m].values()], '{:.1f}')} cm" for m in ("ctrl-vio", "ctrl-vio-margimu", "rs-constvel")
             if m in a]
    txt = "keyframe APE over the six profiles: " + ", ".join(parts)
    if "gs" in a:
        txt += f", gs {_rng([v for k, v in a['gs'].items() if k.startswith('fast')], '{:.1f}')} m on the fast profiles"
    le = d["line_delay_abs_err_us"]
    if le:
        txt += "; line delay error at most " + ", ".join(f"{v:.2f} us ({m})" for m, v in le.items())
    return txt + "; tables and plots: [results/tables.md](results/tables.md)"


def fig_link(name: str) -> Callable[[dict], str]:
    return lambda d: f"[results/{name}.md](results/{name}.md)"


def fig_detection(d: dict) -> str:
    t = d["detection"]["detection"]["estimator"]["table"]
    eff = {k: v for k, v in t.items() if k != "none"}
    ok = [v["ok"] for v in eff.values()]
    n = max(v["n"] for v in eff.values())
    txt = f"each of {len(eff)} effects named and estimated within 20 % in {_rng(ok, '{:d}')} of {n} seeds"
    if "none" in t:
        c = t["none"]
        txt += f"; {c['n'] - c['ok']} false alarm(s) in {c['n']} clean sequences"
    return txt


def _euroc_row(rows: list) -> dict:
    return next(r for r in rows if r.get("section") == "euroc")


def fig_robustness_euroc(d: dict) -> str:
    r = _euroc_row(d["robustness_euroc"])
    ok = r["ape_m"] is not None and r["ape_m"] <= 0.05
    return (f"keyframe APE {100 * r['ape_m']:.2f} cm (bar 5: {_met(ok)}); camera-IMU offset {1e3 * r['offset_s']:+.2f} ms; "
            f"line delay {1e6 * r['line_delay_s']:.2f} us (global shutter); {r['segments']} segment(s), {r['status']}")


def fig_robustness(d: dict) -> str:
    rows = d["robustness"]
    txt = []
    done = [r for r in rows if r.get("section") == "offsets" and r.get("ape_m") is not None]
    off = [r for r in done if not r.get("known")]
    if off:
        oe = [abs(r["offset_s"] - r["true_offset_s"]) * 1e3 for r in off]
        le = [abs(r["line_delay_s"] - r["true_line_delay_s"]) * 1e6 for r in off]

        def median(sel, known=False):
            x = [r["ape_m"] for r in done if bool(r.get("known")) == known and sel(r)]
            return statistics.median(x) if x else float("nan")

        x_clean, x_known = [], []
        for prof, o in sorted({(r["profile"], r["true_offset_s"]) for r in off if r["true_offset_s"] != 0.0}):
            m = median(lambda r: r["profile"] == prof and r["true_offset_s"] == o)
            x_clean.append(m / median(lambda r: r["profile"] == prof and r["true_offset_s"] == 0.0))
            x_known.append(m / median(lambda r: r["profile"] == prof and r["true_offset_s"] == o, known=True))
        n = len({r.get("seed") for r in off})
        txt.append(f"hidden offsets: found within {max(oe):.2f} ms (bar 0.3: {_met(max(oe) <= 0.3)}), line delay within "
                   f"{max(le):.2f} us (bar 0.3: {_met(max(le) <= 0.3)}), median APE over {n} seed(s) {_rng(x_clean)}x "
                   f"the offset-free run's (bar 1.3: {_met(max(x_clean) <= 1.3)})"
                   + (f", {_rng(x_known)}x the same sequences' with the offset given" if not all(math.isnan(x) for x in x_known) else ""))
    fl = [r for r in rows if r.get("section") == "faults"]
    if fl:
        done = sum(r.get("status") == "completed" for r in fl)
        txt.append(f"faults: {done} of {len(fl)} runs completed, missing frames {sum(int(r.get('missing_frames') or 0) for r in fl)}")
    return "; ".join(txt) + "; tables: [results/robustness.md](results/robustness.md)"


def fig_time_offset(d: dict) -> str:
    groups: dict[str, list] = {}
    for r in d["time_offset"]:
        groups.setdefault(r["name"].split()[0], []).append(r)
    parts = []
    for g, rs in groups.items():
        errs = [abs(r["error_s"]) * 1e3 for r in rs if r.get("error_s") is not None and r.get("true_s") is not None]
        ok = sum(r.get("verdict") == "ok" for r in rs)
        parts.append(f"{g}: {ok} of {len(rs)} ok" + (f", max |error| {max(errs):.2f} ms" if errs else ""))
    return "; ".join(parts) + "; table: [results/time_offset.md](results/time_offset.md)"


def fig_rs_phone(d: dict) -> str:
    return "; ".join(f"{r['name']} {r['readout_ms']:.2f} +- {r['readout_se_ms']:.2f} ms"
                     + (" (implausible: " + "; ".join(r["flags"]) + ")" if r.get("flags") else "")
                     for r in d["rs_phone"]) + \
        "; table: [results/rs_phone.md](results/rs_phone.md)"


def fig_backends(d: dict) -> str:
    rows = d["backends"]
    keys = sorted({k.rsplit("/", 1)[0] for k in rows})
    parts, ratios, lderr, failed = [], [], [], []
    for k in keys:
        dn, gt = rows.get(f"{k}/dense", {}), rows.get(f"{k}/gtsam", {})
        for r in (dn, gt):
            if "error" in r:
                failed.append(f"{r['profile']}/{r['backend']}")
            elif r.get("ld_mean_us") is not None:
                lderr.append(abs(r["ld_mean_us"] - r["truth_us"]))
        if dn.get("ape_m") and gt.get("ape_m"):
            ratios.append(gt["ape_m"] / dn["ape_m"])
            parts.append(f"{k} {100 * dn['ape_m']:.2f} / {100 * gt['ape_m']:.2f} cm "
                         f"({_f1(dn.get('realtime_factor'))} / {_f1(gt.get('realtime_factor'))}x real time)")
    txt = "keyframe APE dense / gtsam: " + ", ".join(parts)
    if ratios:
        txt += f"; gtsam / dense {_rng(ratios)} (bar 1.5: {_met(max(ratios) <= 1.5)})"
    if lderr:
        txt += f"; line delay error at most {max(lderr):.2f} us (bar 0.5: {_met(max(lderr) <= 0.5)})"
    return txt + (f"; failed: {', '.join(failed)}" if failed else "; no exception")


def _f1(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def fig_realtime(d: dict) -> str:
    import statistics

    runs = d["realtime"]["runs"]
    parts, ok = [], True
    for prof, modes in runs.items():
        seq = modes.get("sequential", [])
        ape0 = statistics.median(r["ape_cm"] for r in seq) if seq else None
        cells, prof_ok = [], False
        for mode, rs in modes.items():
            if not rs:
                continue
            rtf = statistics.median(r["rtf"] for r in rs)
            ape = statistics.median(r["ape_cm"] for r in rs)
            cells.append(f"{mode} {rtf:.2f}x, {ape:.2f} cm")
            if mode in ("pipelined", "realtime") and rtf >= 1.0 and (ape0 is None or ape <= 1.1 * ape0):
                prof_ok = True
        ok &= prof_ok
        parts.append(f"{prof}: " + ", ".join(cells))
    txt = "median over runs, real-time factor and keyframe APE: " + "; ".join(parts)
    txt += f" (bar: pipelined or realtime >= 1.0x on every profile with APE within 10 % of sequential: {_met(ok)})"
    # the real-time runs' lag behind the camera after the start-up catch-up, in camera periods
    lags = [r["lag_steady_max_ms"] / r["period_ms"] for modes in runs.values() for m, rs in modes.items()
            if m.startswith("realtime") for r in rs]
    if lags:
        txt += (f"; realtime runs' lag after the catch-up at most {max(lags):.1f} camera periods "
                f"(bar: under 2, one frame behind: {_met(max(lags) < 2.0)})")
    mem = d["realtime"].get("memory")
    if mem and mem.get("peak_rss_mib"):
        txt += f"; peak RSS of a {mem.get('data_s', 0):.0f} s run {mem['peak_rss_mib']:.0f} MiB"
    return txt


def fig_slow_line_delay(d: dict) -> str:
    r = d["slow_line_delay"]
    cells = [f"{x['name']} {x['ld_err_us']:+.2f} / " + ("-" if x["offset_ms"] is None else f"{x['offset_ms']:+.2f}")
             if "error" not in x else f"{x['name']} failed" for x in r["rows"]]
    return (f"{r['profile']} seed {r['seed']}, {r['duration_s']:.0f} s, line delay error (us) / final offset (ms, truth 0): "
            + "; ".join(cells) + " (no bar: a diagnosis)")


GENERATORS: tuple[Generator, ...] = (
    Generator("compilation", "first-run compilation of the kernels (empty numba cache, `gtsam-rsvio demo --duration 4`)",
              (Step("demo", ("gtsam-rsvio", "demo", "--duration", "4", "--out", "{tmp}/demo"),
                    env=(("NUMBA_CACHE_DIR", "{tmp}/numba"),), writes_json=False),),
              1.5, fig_compilation, last_measured="fb57546"),
    Generator("spline", "spline evaluation, pose + omega + acc + all Jacobians",
              (Step("spline", _py("spline.py", "--json", "{json}")),), 0.3, fig_spline, last_measured="48e929e"),
    Generator("factors", "one window's linearization (11 frames, 150 features)",
              (Step("factors", _py("factors.py", "--json", "{json}")),), 1.0, fig_factors, last_measured="8c6b547"),
    Generator("frontend", "front end speed, 640x480 and 1280x720 (`frontend.downscale: 0.5`)",
              (Step("frontend", _py("frontend.py", "--json", "{json}")),), 3.0, fig_frontend, last_measured="4bd361f"),
    Generator("frontend_sim", "front end on the simulator's RS images, 20 s (`configs/sim_images.yaml`)",
              tuple(Step(p, _py("frontend_sim.py", "--profile", p, "--json", "{json}")) for p in ("fast-1", "medium-1", "slow-1")),
              6.0, fig_frontend_sim, last_measured="0479db8"),
    Generator("frontend_720", "front end on fast-1 rendered at 1280x720, 20 s",
              (Step("full", _py("frontend_sim.py", "--resolution", "1280x720", "--json", "{json}")),
               Step("half", _py("frontend_sim.py", "--resolution", "1280x720", "--downscale", "0.5", "--json", "{json}"))),
              6.0, fig_frontend_720, last_measured="4bd361f"),
    Generator("frontend_euroc", "front end on 95 real EuRoC frames vs the eqvio tracks",
              (Step("frontend_euroc", _py("frontend_euroc.py", "--json", "{json}")),), 1.0, fig_frontend_euroc,
              last_measured="0479db8"),
    Generator("estimator", "Ctrl-VIO, six profiles x 60 s, line delay from 0, GS beside",
              (Step("estimator", _py("estimator.py", "--duration", "60", "--jobs", "{jobs}", "--json", "{json}")),),
              12.0, fig_estimator, legacy=("estimator_60s.md",), last_measured="aa07d7c"),
    Generator("knots", "knots placed by the motion (adaptive) against one measured spacing and fixed 0.05 / 0.03 / "
              "0.02 s, six profiles and mixed-1, 60 s, features, seeds 31 and 33",
              (Step("knots", _py("knots.py", "--duration", "60", "--seeds", "31", "33", "--jobs", "{jobs}",
                                 "--json", "{json}")),), 90.0,
              fig_knots, last_measured="never"),
    Generator("independent", "`run`'s defaults on sequences not from the project's simulator "
              "(benchmarks/independent_sequence.py: 1280x720 radtan, 25 Hz, 400 Hz IMU, 20 us), 3 speeds x 3 seeds, "
              "stamps 6 ms late and not, 30 s",
              (Step("independent", _py("independent.py", "--jobs", "{jobs}", "--json", "{json}")),), 20.0,
              fig_independent, last_measured="never"),
    Generator("slow_line_delay", "why the line delay ends off on slow motion: online offset, held offset, pixel noise "
              "(slow-1, 60 s, variants)",
              (Step("slow_line_delay", _py("slow_line_delay.py", "--jobs", "{jobs}", "--json", "{json}")),), 12.0,
              fig_slow_line_delay, last_measured="never"),
    Generator("frontend_estimator", "Ctrl-VIO through the front end, simulated images, 20 s (`run --config sim_images`)",
              _fe_steps(), 12.0, fig_frontend_estimator, collect=collect_frontend_estimator, last_measured="0479db8"),
    Generator("paper_tables", "the paper's Tables I, II, V and Figures 3-6 (`gtsam-rsvio benchmark`)",
              (Step("benchmark", ("gtsam-rsvio", "benchmark", "--out", "{tmp}/bench", "--jobs", "{jobs}", "--no-progress"),
                    writes_json=False),
               Step("convergence", ("gtsam-rsvio", "benchmark", "--out", "{tmp}/bench", "--jobs", "{jobs}", "--no-progress",
                                    "--resume", "--line-delay-inits", "0:55:5", "--line-delay-sequence", "medium-1",
                                    "--line-delay-duration", "10"), writes_json=False)),
              16.0, fig_paper_tables, collect=collect_paper_tables,
              legacy=("tables.md", "results.json", "line_delay_convergence.png", "line_delay_sequences.png",
                      "trajectories.png"), last_measured="b4d9ad4-dirty"),
    Generator("model_study", "EuRoC V1_01 measured vs simulated sensors ([docs/model-study.md](docs/model-study.md); "
              "also rewrites docs/figures/model_study_*.png)",
              (Step("model_study", _py("model_study.py", "--only", "study", "--json", "{json}")),), 10.0,
              fig_link("model_study"), last_measured="a5d3835"),
    Generator("detection", "`diagnose` on the estimator's own trajectory, 7 hidden effects x 10 seeds + 10 clean, 10 s of medium-1",
              (Step("detection", _py("model_study.py", "--only", "detection", "--reference", "estimator", "--seconds", "10",
                                     "--jobs", "{jobs}", "--json", "{json}")),), 25.0, fig_detection, last_measured="c0350c6"),
    Generator("backends", "the dense window against gtsam's BatchFixedLagSmoother, 60 s, line delay from 0",
              (Step("backends", _py("backends.py", "--json", "{json}")),), 20.0, fig_backends, last_measured="never"),
    Generator("realtime", "the image pipeline against the clock: fast-1 and medium-1 30 s rendered, sequential / "
              "pipelined / realtime, 3 runs each, and a 60 s memory run",
              (Step("realtime", _py("realtime.py", "--json", "{json}")),), 30.0, fig_realtime, last_measured="never"),
    Generator("robustness_euroc", "real EuRoC V1_01, 30 s (`eqvio_processed_30s.csv`), `run`'s defaults (offset from 0, "
              "datasheet noise stated)",
              (Step("robustness_euroc", _py("robustness.py", "--only", "euroc", "--jobs", "1", "--json", "{json}")),), 3.0,
              fig_robustness_euroc, last_measured="60114d0"),
    Generator("robustness", "hidden camera-IMU offsets -20..+20 ms found from 0, fault table (IMU gaps, outages, spike, "
              "rest), misstated IMU noise",
              (Step("robustness", _py("robustness.py", "--jobs", "{jobs}", "--seeds", "31", "32", "33", "--json", "{json}")),),
              75.0, fig_robustness,
              legacy=("robustness.md", "robustness_offsets.md"), last_measured="60114d0 (offsets: 26f7519)"),
    Generator("time_offset", "the camera-IMU offset search alone: simulator, real EuRoC, a phone clip",
              (Step("time_offset", _py("time_offset.py", "--data", "{tmp}/toff", "--json", "{json}")),), 8.0,
              fig_time_offset, last_measured="60114d0"),
    Generator("rs_phone", "readout time of real phone cameras from gyro + video (no ground truth)",
              (Step("rs_phone", _py("rs_phone.py", "--json", "{json}")),), 10.0, fig_rs_phone, last_measured="47fab57"),
)
BY_NAME = {g.name: g for g in GENERATORS}


# ------------------------------------------------------------------ running

def _fill(s: str, tmp: Path, json_path: Path, jobs: int) -> str:
    return s.format(python=sys.executable, tmp=tmp, json=json_path, jobs=jobs)


def shown(argv: tuple[str, ...], jobs: int | None = None) -> str:
    """The command as a reader types it (``python``, ``TMP`` for the scratch folder)."""
    out = []
    for a in argv:
        a = a.replace("{python}", "python").replace("{tmp}", "TMP").replace("{json}", "OUT.json")
        out.append(a.replace("{jobs}", str(jobs)) if jobs is not None else a.replace("{jobs}", "2"))
    return " ".join(shlex.quote(a) if " " in a else a for a in out)


def run_step(step: Step, tmp: Path, jobs: int) -> dict:
    json_path = tmp / (re.sub(r"\W+", "_", step.label) + ".json")
    argv = [_fill(a, tmp, json_path, jobs) for a in step.argv]
    env = dict(os.environ, **{k: _fill(v, tmp, json_path, jobs) for k, v in step.env})
    for v in dict(step.env).values():
        if "{tmp}" in v:
            Path(_fill(v, tmp, json_path, jobs)).mkdir(parents=True, exist_ok=True)
    print(f"  $ {shown(step.argv, jobs)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines = []
    for raw in proc.stdout:   # a progress bar redraws its line with \r: keep what it showed last
        lines.append(raw.decode("utf-8", "replace").rstrip("\r\n").rsplit("\r", 1)[-1] + "\n")
    _, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    res = {"command": shown(step.argv, jobs), "exit_code": proc.returncode, "wall_s": round(wall, 2),
           "cpu_s": round(ru.ru_utime + ru.ru_stime, 2), "max_rss_mb": round(ru.ru_maxrss / 1024, 1),
           "output": "".join(lines)}
    if step.writes_json and json_path.exists():
        try:
            res["json"] = json.loads(json_path.read_text())
        except json.JSONDecodeError as err:
            res["output"] += f"\n[results.py: {json_path.name} is not valid JSON: {err}]\n"
    print(f"    exit {proc.returncode}, {wall:.0f} s wall, {res['cpu_s']:.0f} s CPU", flush=True)
    return res


class GeneratorFailed(RuntimeError):
    pass


def run_generator(g: Generator, jobs: int) -> Path:
    """Run ``g``'s steps; write results/NAME.md and NAME.json; remove its legacy files."""
    stamp = start_stamp(g.name)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"results-{g.name}-") as tmp_s:
        tmp = Path(tmp_s)
        steps = {}
        for step in g.steps:
            r = run_step(step, tmp, jobs)
            steps[step.label] = r
            if (step.writes_json and "json" not in r) or (not step.writes_json and r["exit_code"] != 0
                                                          and not step.exit_is_data):
                raise GeneratorFailed(f"{g.name}: step '{step.label}' exit {r['exit_code']}"
                                      f"{'' if not step.writes_json else ', no JSON written'}; last output:\n"
                                      + "".join(r["output"].splitlines(True)[-15:]))
        data = {label: r["json"] for label, r in steps.items() if "json" in r}
        data["printed_table_rows"] = {label: [ln.strip() for ln in r["output"].splitlines()
                                              if ln.startswith("| ") and not ln.startswith("|---")]
                                      for label, r in steps.items() if "json" not in r}
        data["steps"] = {label: {k: v for k, v in r.items() if k not in ("output", "json")} for label, r in steps.items()}
        if g.name == "compilation":
            data["compile_report"] = next((ln.strip() for ln in steps["demo"]["output"].splitlines()
                                           if re.match(r"compiled .* in [0-9.]+ s", ln.strip())), None)
        files = {}
        if g.collect:
            extra = g.collect(tmp, data)
            files = extra.pop("_files", {})
            data.update(extra)
        stamp["load_end"] = [round(x, 2) for x in os.getloadavg()]
        end_commit = _git("rev-parse", "--short=7", "HEAD")
        if end_commit != stamp["commit"]:   # another commit landed while it ran: the code may be mixed
            stamp["dirty"] = True
            stamp["dirty_files"].append(f"(HEAD moved to {end_commit} during the run)")
        stamp["wall_s"] = round(time.perf_counter() - t0, 1)
        stamp["command"] = f"python benchmarks/results.py --only {g.name}"
        figure = figure_of(g, data)
        RESULTS.mkdir(exist_ok=True)
        for name in g.legacy:
            for p in (RESULTS / name, RESULTS / "legacy" / name):
                if p.exists():
                    p.unlink()
        if (RESULTS / "legacy").is_dir() and not any((RESULTS / "legacy").iterdir()):
            (RESULTS / "legacy").rmdir()
        for name, src in files.items():
            dst = RESULTS / name
            if name.endswith(".json"):
                d = json.loads(Path(src).read_text())
                d.setdefault("meta", {})["stamp"] = stamp
                dst.write_text(json.dumps(d))
            elif name.endswith(".md"):
                dst.write_text(stamp_header(stamp, g) + "\n" + Path(src).read_text())
            else:
                shutil.copyfile(src, dst)
        (RESULTS / f"{g.name}.json").write_text(json.dumps({"stamp": stamp, "figure": figure, "data": data},
                                                           indent=1, default=str))
        md = RESULTS / f"{g.name}.md"
        md.write_text(stamp_header(stamp, g) + "\n" + report_body(g, steps, figure, sorted(files)))
    return md


def stamp_header(stamp: dict, g: Generator) -> str:
    m = stamp["machine"]
    n = len(stamp["dirty_files"])
    dirty = (f", with uncommitted changes to {n} tracked file(s) (listed in the stamp line)" if stamp["dirty"]
             else ", clean tree")
    return (f"{STAMP_PREFIX}{json.dumps(stamp, separators=(',', ':'))} -->\n"
            f"# {g.name}: {g.what}\n\n"
            f"Generated by `{stamp['command']}` at commit {stamp['commit']}{dirty}; {stamp['date_utc']}, "
            f"{stamp['wall_s']:.0f} s wall. Load average (1/5/15 min) at the start {' '.join(map(str, stamp['load_start']))}, "
            f"at the end {' '.join(map(str, stamp['load_end']))}. Machine: {m['cores']} cores, {m['cpu']}; python "
            f"{m['python']}, gtsam {m['gtsam']}, numba {m['numba']}, numpy {m['numpy']}, opencv {m['opencv']}.\n")


def report_body(g: Generator, steps: dict, figure: str, files: list[str]) -> str:
    out = [f"{FIGURE_LINE}{figure}\n"]
    if files:
        out.append("Files written by the same run: " + ", ".join(f"`results/{f}`" for f in files) + "\n")
    for label, r in steps.items():
        out.append(f"## `{r['command']}`\n\nexit code {r['exit_code']}, {r['wall_s']:.0f} s wall, {r['cpu_s']:.0f} s CPU "
                   f"(with its child processes), peak resident memory {r['max_rss_mb']:.0f} MB\n\n```\n"
                   f"{r['output'].rstrip()}\n```\n")
    return "\n".join(out)


# ------------------------------------------------------------------ README table

def load_result(name: str) -> dict | None:
    p = RESULTS / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def figure_of(g: Generator, data: dict) -> str:
    try:
        return g.figure(data)
    except (KeyError, TypeError, ValueError, StopIteration, ZeroDivisionError) as err:
        return f"figure not found in the output ({type(err).__name__}: {err}); see results/{g.name}.md"


def refresh_figure(g: Generator, r: dict, write: bool) -> str:
    """The figure computed again from the stored data (the formatting may have changed since the run;
    the data not): rewritten into NAME.json and the Figure line of NAME.md when it differs."""
    figure = figure_of(g, r["data"])
    if write and figure != r["figure"]:
        r["figure"] = figure
        (RESULTS / f"{g.name}.json").write_text(json.dumps(r, indent=1, default=str))
        md = RESULTS / f"{g.name}.md"
        text = md.read_text()
        md.write_text(re.sub(r"^Figure \(computed by .*$", lambda _: FIGURE_LINE + figure, text, count=1, flags=re.M))
    return figure


def table_rows(write: bool = False) -> list[tuple[str, str, str, str]]:
    rows = []
    for g in GENERATORS:
        r = load_result(g.name)
        cmds = "; ".join(f"`{shown(s.argv).replace(' --json OUT.json', '')}`" for s in g.steps[:3]) + ("; ..." if len(g.steps) > 3 else "")
        command = f"`python benchmarks/results.py --only {g.name}` ({cmds})"
        if r is None:
            figure = "not regenerated at this commit"
            old = [f"[results/legacy/{n}](results/legacy/{n})" for n in g.legacy if n.endswith(".md")
                   and (RESULTS / "legacy" / n).exists()]
            commit = ("never measured" if g.last_measured == "never" else f"last measured at {g.last_measured}") + \
                (f" ({', '.join(old)})" if old else "")
        else:
            figure = refresh_figure(g, r, write)
            st = r["stamp"]
            load = [st["load_start"][0], st.get("load_end", st["load_start"])[0]]
            commit = f"{commit_label(st)} (load {_rng(load, '{:.1f}')})"
        rows.append((g.what, figure.replace("|", "/"), command.replace("|", "/"), commit))
    return rows


def readme_table(write: bool = False) -> str:
    lines = ["| what | figure | command | at commit |", "|---|---|---|---|"]
    lines += [f"| {w} | {f} | {c} | {k} |" for w, f, c, k in table_rows(write)]
    return "\n".join(lines)


def write_readme() -> None:
    text = README.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{README}: markers {BEGIN} / {END} not found")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    README.write_text(f"{head}{BEGIN}\n{readme_table(write=True)}\n{END}{tail}")


# ------------------------------------------------------------------ CLI

def list_generators() -> str:
    head = _git("rev-parse", "--short=7", "HEAD")
    out = [f"{'name':20s} {'minutes':>7s}  {'last file':24s} commands"]
    for g in GENERATORS:
        r = load_result(g.name)
        if r is None:
            state, minutes = "none", f"~{g.minutes:g}"
        else:
            state = commit_label(r["stamp"]) + ("" if r["stamp"]["commit"] == head else " (not HEAD)")
            minutes = f"{r['stamp'].get('wall_s', 0) / 60:.1f}"
        out.append(f"{g.name:20s} {minutes:>7s}  {state:24s} " + "; ".join(shown(s.argv) for s in g.steps[:2])
                   + ("; ..." if len(g.steps) > 2 else ""))
    out.append(f"minutes: of the last run (its stamp), else the expected wall time (~) on this 2-core machine; "
               f"total expected ~{sum(g.minutes for g in GENERATORS):.0f} min")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--list", action="store_true", help="list the generators, expected minutes and their last stamps")
    ap.add_argument("--only", default=None, help="comma-separated generator names (default: all)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes given to the parallel benchmarks")
    ap.add_argument("--allow-dirty", action="store_true", help="run on a tree with uncommitted tracked changes (stamped)")
    ap.add_argument("--readme-only", action="store_true", help="only rebuild the README's measured table from results/")
    a = ap.parse_args(argv)
    if a.list:
        print(list_generators())
        return 0
    names = a.only.split(",") if a.only else [g.name for g in GENERATORS]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise SystemExit(f"unknown generator(s) {', '.join(unknown)}; --list shows them")
    if not a.readme_only:
        dirty = dirty_files()
        if dirty and not a.allow_dirty:
            raise SystemExit("the tree differs from HEAD in " + ", ".join(dirty) +
                             "; commit first, or --allow-dirty (the results are then stamped dirty)")
        failed = []
        for n in names:
            print(f"{n}:", flush=True)
            try:
                print(f"  wrote {run_generator(BY_NAME[n], a.jobs).relative_to(ROOT)}", flush=True)
            except GeneratorFailed as err:
                print(f"  FAILED: {err}", flush=True)
                failed.append(n)
            write_readme()
        if failed:
            print(f"failed (their old files kept): {', '.join(failed)}")
            return 1
    write_readme()
    print(f"README table rebuilt from {RESULTS.relative_to(ROOT)}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
