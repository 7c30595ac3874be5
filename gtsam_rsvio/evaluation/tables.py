"""Markdown tables shaped like the paper's, from benchmark job results, the published figures beside.

Input: the list of job result dicts of :func:`gtsam_rsvio.evaluation.benchmark.run_job` (only
their plain fields: ``job``, ``ok``, ``ape.rmse_m``, ``line_delay_last``, ``line_delay_true_us``,
``timing_ms``, ``wall_s``, ``data_s``, ``line_delay_t_s``/``line_delay_us``). A sequence/method
whose runs all failed is "-" (the paper's failure mark); a partial one shows ``(ok/total)``.
APE values are means over the successful runs; line delay and timing moments are pooled over
the frames of all successful runs (exact pooling of per-run n, mean, std).

Published figures (:mod:`.paper`) go beside ours: Table I (WHU-RSVI) for the simulated profiles
and WHU sequences (our profiles follow WHU-RSVI's two trajectory shapes at three speeds, but the
data are not WHU-RSVI's: the paper's numbers are context, not the same experiment), Table III
(TUM-RSVI, RS data) for seq01-seq10, Table IV for SenseTime A0-A7, Table II beside our line
delays, Table V beside our runtimes.
"""

from __future__ import annotations

import math

from gtsam_rsvio.evaluation import paper

METHOD_LABELS = {"gs": "GS", "rs-constvel": "RS const-vel", "ctrl-vio": "Ctrl-VIO",
                 "ctrl-vio-margimu": "Ctrl-VIO-margIMU"}
# the paper's system each of ours stands in for (same role: GS model, RS with known line delay,
# and Ctrl-VIO's two IMU strategies)
PAPER_COUNTERPART = {"gs": "VINS-Mono", "rs-constvel": "RS-VINS-Mono", "ctrl-vio": "Ctrl-VIO",
                     "ctrl-vio-margimu": "Ctrl-VIO-margIMU"}
FAMILY_TITLES = {
    "sim": ("Table I (simulated profiles)", "Table I, WHU-RSVI (not the same data)"),
    "whu": ("Table I (WHU-RSVI)", "Table I"),
    "tum": ("Table III (TUM-RSVI, RS data)", "Table III"),
    "sensetime": ("Table IV (SenseTime-RSVI)", "Table IV"),
    "other": ("APE (other sequences)", None),
}


def fmt(x, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def markdown(header: list, rows: list) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def bold_best(cells: list, values: list) -> list:
    """Bold the cells whose value, as printed, equals the smallest printed value."""
    shown = [float(c.split()[0]) if v is not None else None for c, v in zip(cells, values)]
    finite = [s for s in shown if s is not None]
    if not finite:
        return cells
    best = min(finite)
    return [f"**{c}**" if s is not None and s == best else c for c, s in zip(cells, shown)]


def _main(results):
    return [r for r in results if r["job"].get("study", "main") == "main"]


def _seq_order(results) -> list:
    """``[(name, family)]`` in job order, each once."""
    seen, out = set(), []
    for r in results:
        s = r["job"]["sequence"]
        if s["name"] not in seen:
            seen.add(s["name"])
            out.append((s["name"], s.get("family", "other")))
    return out


def _methods(results) -> list:
    present = {r["job"]["method"] for r in results}
    return [m for m in METHOD_LABELS if m in present]


def _cell_runs(results, seq: str, method: str):
    runs = [r for r in results if r["job"]["sequence"]["name"] == seq and r["job"]["method"] == method]
    ok = [r for r in runs if r["ok"]]
    return runs, ok


def ape_value(results, seq: str, method: str):
    """``(mean RMSE m or None, n ok, n runs)``."""
    runs, ok = _cell_runs(results, seq, method)
    if not ok:
        return None, 0, len(runs)
    return sum(r["ape"]["rmse_m"] for r in ok) / len(ok), len(ok), len(runs)


def _not_run(results, seq: str, method: str) -> bool:
    """Every run of the cell was never executed (``--collect-only`` of an unfinished batch)."""
    runs, _ = _cell_runs(results, seq, method)
    return bool(runs) and all(r.get("error") == "not run" for r in runs)


def _with_count(text: str, n_ok: int, n: int) -> str:
    return text if n_ok == n or text == "-" else f"{text} ({n_ok}/{n})"


def pooled(moments: list) -> dict:
    """Pool ``[{n, mean, std}]`` (population std) exactly into one."""
    ms = [m for m in moments if m and m.get("n")]
    n = sum(m["n"] for m in ms)
    if n == 0:
        return {"n": 0, "mean": None, "std": None}
    mean = sum(m["n"] * m["mean"] for m in ms) / n
    var = sum(m["n"] * (m["std"] ** 2 + (m["mean"] - mean) ** 2) for m in ms) / n
    return {"n": n, "mean": mean, "std": math.sqrt(max(var, 0.0))}


def _published_ape(family: str, seq: str, method: str):
    """The paper's APE (m) of the counterpart of ``method`` on ``seq``, or None."""
    name = PAPER_COUNTERPART[method]
    if family in ("sim", "whu") and seq in paper.TABLE_I:
        return paper.TABLE_I[seq][paper.WHU_METHODS.index(name)]
    if family == "sensetime" and seq in paper.TABLE_IV:
        return paper.TABLE_IV[seq][paper.WHU_METHODS.index(name)]
    if family == "tum" and seq in paper.TUM_SEQUENCES:
        key = "VINS-Mono (RS data)" if name == "VINS-Mono" else name
        return paper.TABLE_III_RS[key][paper.TUM_SEQUENCES.index(seq)]
    return None


def table_ape(results) -> str:
    """Tables I / III / IV: APE RMSE (m) per method per sequence, best of ours bold, paper beside."""
    res = _main(results)
    methods = _methods(res)
    blocks = []
    order = _seq_order(res)
    for family in FAMILY_TITLES:
        seqs = [s for s, f in order if f == family]
        if not seqs:
            continue
        title, source = FAMILY_TITLES[family]
        header = ["Sequence"] + [METHOD_LABELS[m] for m in methods]
        if source:
            header += [f"paper {PAPER_COUNTERPART[m]}" for m in methods]
        rows = []
        for s in seqs:
            vals = [ape_value(res, s, m) for m in methods]
            cells = ["n/r" if _not_run(res, s, m) else _with_count(fmt(v), k, n) for (v, k, n), m in zip(vals, methods)]
            row = [s] + bold_best(cells, [v for v, _, _ in vals])
            if source:
                row += [fmt(_published_ape(family, s, m)) for m in methods]
            rows.append(row)
        note = f"APE RMSE (m) of the keyframe positions, {res[0]['job'].get('align', 'se3')} alignment, " \
               f"mean over runs; best of ours in bold; '-' = failed; 'n/r' = not run."
        if source:
            note += f" Paper columns: {source}, the counterpart system of each method."
        blocks.append(f"### {title}\n\n{note}\n\n" + markdown(header, rows))
    return "\n\n".join(blocks)


def table_line_delay(results) -> str:
    """Table II: calibrated line delay (us), mean +- std over the last 5 s, and its error."""
    res = _main(results)
    methods = [m for m in ("ctrl-vio", "ctrl-vio-margimu") if m in _methods(res)]
    if not methods:
        return ""
    header = ["Sequence", "truth (us)"]
    for m in methods:
        header += [f"{METHOD_LABELS[m]} (us)", "error (us)"]
    header += ["paper Ctrl-VIO (us)", "paper error (us)"]
    rows = []
    for s, family in _seq_order(res):
        truth = next((r.get("line_delay_true_us") for r in res if r["job"]["sequence"]["name"] == s
                      and r.get("line_delay_true_us") is not None), None)
        row = [s, fmt(truth, 2)]
        for m in methods:
            _, ok = _cell_runs(res, s, m)
            p = pooled([r.get("line_delay_last") for r in ok])
            if p["mean"] is None:
                row += ["-", "-"]
            else:
                row += [f"{p['mean']:.2f} ± {p['std']:.2f}", fmt(None if truth is None else p["mean"] - truth, 2)]
        pub = paper.TABLE_II.get(s) if family in ("sim", "whu") else None
        row += ["-", "-"] if pub is None else [f"{pub[0]:.2f} ± {pub[1]:.2f}", f"{pub[2]:.2f}"]
        rows.append(row)
    note = (f"Line delay over the last {_last_s()} s of each run, pooled over runs (mean ± std), started "
            f"from 0. Paper: Table II, WHU-RSVI, truth {paper.TABLE_II_TRUTH_US} us (ours: the truth column).")
    return "### Table II (line delay)\n\n" + note + "\n\n" + markdown(header, rows)


def _last_s():
    return f"{paper.LAST_WINDOW_S:g}"


def _ms(m: dict) -> str:
    return "-" if m["mean"] is None else f"{m['mean']:.2f} ({m['std']:.2f})"


def table_runtime(results) -> str:
    """Table V: front end / optimization / marginalization ms per frame, mean (std), paper beside."""
    res = _main(results)
    parts = ("frontend", "optimization", "marginalization")
    header = ["Method", "frames", "Front end (ms)", "Optimization (ms)", "Marginalization (ms)"]
    rows = []
    for m in _methods(res):
        ok = [r for r in res if r["job"]["method"] == m and r["ok"]]
        pools = {p: pooled([r["timing_ms"][p] for r in ok]) for p in parts}
        rows.append([METHOD_LABELS[m], pools["optimization"]["n"]] + [_ms(pools[p]) for p in parts])
    for name, d in paper.TABLE_V.items():
        rows.append([f"paper {name}", "-"] + [f"{d[p][0]:.2f} ({d[p][1]:.2f})" for p in parts])
    note = ("Per processed frame, pooled over all sequences and runs. Our front end time is the time to "
            "fetch a frame's observations: on simulated feature tracks there is no image processing, so it "
            "is not comparable to the paper's KLT front end. Paper: Table V, TUM-RSVI seq01, i7-8700.")
    return "### Table V (runtime)\n\n" + note + "\n\n" + markdown(header, rows)


def table_jobs(results, meta: dict | None = None) -> str:
    """Wall time per job, real-time factor, and the full-length projection."""
    rows = []
    for r in results:
        j = r["job"]
        data_s = r.get("data_s")
        wall = r.get("wall_s")
        rtf = None if not (data_s and wall) else data_s / wall
        label = j["study"] if j.get("study", "main") == "main" else f"init {j['line_delay_init_s'] * 1e6:g} us"
        rows.append([j["sequence"]["name"], METHOD_LABELS.get(j["method"], j["method"]), j["run"], label,
                     (r.get("summary") or {}).get("knot_dt_s", j["sequence"].get("knot_dt_s")), fmt(wall, 1), fmt(data_s, 1), fmt(rtf, 2),
                     "ok" if r["ok"] else f"failed: {str(r.get('error'))[:80]}"])
    header = ["Sequence", "Method", "run", "study", "knot dt (s)", "wall (s)", "data (s)", "x real time", "status"]
    text = "### Jobs\n\n" + markdown(header, rows)
    if meta:
        text += "\n\n" + projection(results, meta)
    return text


def projection(results, meta: dict, target_s: float = 60.0) -> str:
    """Measured batch time and the linear projection of the main study to ``target_s`` per sequence.

    A successful job is scaled by ``target_s / data_s`` (simulation and estimation are linear in
    the data length). A failed job is counted (a) at its measured wall time, as it stops early
    whatever the length, and (b) at the mean scaled time of the successful jobs of its sequence,
    as it would cost if it ran to the end.
    """
    main = _main(results)
    w = max(1, int(meta.get("workers") or 1))
    load = meta.get("load_avg")
    lines = [f"Batch: {len(results)} jobs in {meta.get('wall_s', float('nan')):.0f} s wall with {w} worker(s) "
             f"on {meta.get('cpu_count')} CPU(s)" + (f", 1-min load average {load[0]:.1f} at the start and "
                                                      f"{load[1]:.1f} at the end." if load and None not in load else ".")]
    ok = [r for r in main if r["ok"] and r.get("data_s") and r.get("wall_s")]
    if not ok:
        return "\n".join(lines)
    scaled = {id(r): r["wall_s"] * target_s / r["data_s"] for r in ok}
    by_seq: dict = {}
    for r in ok:
        by_seq.setdefault(r["job"]["sequence"]["name"], []).append(scaled[id(r)])
    mean_all = sum(scaled.values()) / len(scaled)
    as_is = sum(scaled.values())
    full = sum(scaled.values())
    for r in main:
        if id(r) in scaled:
            continue
        as_is += r.get("wall_s") or 0.0
        seq = by_seq.get(r["job"]["sequence"]["name"])
        full += sum(seq) / len(seq) if seq else mean_all
    lines.append(f"Main study ({len(main)} jobs) projected to {target_s:g} s of data per sequence (per-job wall x "
                 f"{target_s:g} / data s): {as_is / 60:.0f} min of job time with the failed jobs at their "
                 f"measured time, about {as_is / w / 60:.0f} min on {w} worker(s); {full / 60:.0f} min of job "
                 f"time, about {full / w / 60:.0f} min on {w} worker(s), if every job ran to the end.")
    if all(r.get("cpu_s") for r in ok):
        cpu = sum(r["cpu_s"] * target_s / r["data_s"] for r in ok)
        lines.append(f"CPU time of the successful jobs, scaled the same way: {cpu / 60:.0f} min, about "
                     f"{cpu / w / 60:.0f} min on {w} otherwise idle core(s).")
    return "\n".join(lines)


def table_line_delay_study(results) -> str:
    """The convergence study (Figures 4-6): final value and time to settle, per initial value."""
    res = [r for r in results if r["job"].get("study") == "line-delay"]
    if not res:
        return ""
    rows = []
    for r in res:
        init = r["job"]["line_delay_init_s"] * 1e6
        truth = r.get("line_delay_true_us")
        if not r["ok"] or not r.get("line_delay_us"):
            rows.append([f"{init:g}", fmt(truth, 2), "-", "-", "-", "-"])
            continue
        last = r["line_delay_last"]
        rows.append([f"{init:g}", fmt(truth, 2), fmt(r["line_delay_us"][-1], 2),
                     f"{last['mean']:.2f} ± {last['std']:.2f}",
                     fmt(None if truth is None else last["mean"] - truth, 2),
                     fmt(settle_time(r["line_delay_t_s"], r["line_delay_us"], truth), 2)])
    seq = res[0]["job"]["sequence"]["name"]
    header = ["init (us)", "truth (us)", "final (us)", f"last {_last_s()} s (us)", "error (us)",
              "settled (s)"]
    note = (f"Ctrl-VIO on {seq} from several initial line delays. 'settled': the time after which the "
            f"estimate stays within 1 us of the truth ('-' if it never does).")
    return "### Line-delay convergence (Figures 4-6)\n\n" + note + "\n\n" + markdown(header, rows)


def settle_time(t_s, v_us, truth_us, tol_us: float = 1.0):
    """First time after which ``|v - truth| <= tol`` holds to the end; None if never or no truth."""
    if truth_us is None or not v_us:
        return None
    k = len(v_us)
    while k > 0 and abs(v_us[k - 1] - truth_us) <= tol_us:
        k -= 1
    return None if k == len(v_us) else t_s[k]


def failures(results) -> str:
    bad = [r for r in results if not r["ok"]]
    if not bad:
        return ""
    lines = [f"- {r['job']['sequence']['name']} / {r['job']['method']} / run {r['job']['run']}"
             f" ({r['job'].get('study', 'main')}): {r.get('error')}" for r in bad]
    return "### Failed jobs\n\n" + "\n".join(lines)


def all_tables(results, meta: dict | None = None) -> str:
    head = []
    if meta:
        c = meta.get("config", {})
        head.append(f"Command: `{meta.get('command')}`" if meta.get("command") else "")
        head.append(f"Runs per sequence: {c.get('runs')}, seeds {c.get('seed')}..{(c.get('seed') or 0) + (c.get('runs') or 1) - 1}, "
                    f"simulated duration {c.get('duration_s')} s, alignment {c.get('align')}, "
                    f"code {meta.get('code')}.")
    parts = [p for p in head if p]
    parts += [table_ape(results), table_line_delay(results), table_runtime(results),
              table_line_delay_study(results), table_jobs(results, meta), failures(results)]
    return "\n\n".join(p for p in parts if p) + "\n"
