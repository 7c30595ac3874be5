"""The benchmark's table builder on synthetic job results: bold best, '-' for failures, partial
counts, exact pooling, the published figures beside (read from paper.py, not retyped here)."""

import numpy as np
import pytest

from gtsam_rsvio.commands.benchmark import parse_inits_us, parse_knots
from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.evaluation import paper
from gtsam_rsvio.evaluation.benchmark import BenchmarkConfig, last_window, paper_name, plan_jobs
from gtsam_rsvio.evaluation.tables import (all_tables, bold_best, pooled, settle_time, table_ape,
                                           table_line_delay, table_runtime)


def _result(seq, method, rmse=None, run=0, family="sim", ld=None, truth_us=29.47, timing=None, study="main",
            init_s=0.0):
    job = {"sequence": {"name": seq, "family": family, "knot_dt_s": 0.05}, "method": method, "run": run,
           "study": study, "line_delay_init_s": init_s, "align": "se3"}
    if rmse is None:
        return {"job": job, "ok": False, "error": "EstimationError: diverged", "wall_s": 3.0}
    r = {"job": job, "ok": True, "ape": {"rmse_m": rmse}, "line_delay_true_us": truth_us,
         "wall_s": 10.0, "data_s": 5.0,
         "timing_ms": timing or {k: {"n": 10, "mean": 1.0, "std": 0.5}
                                 for k in ("frontend", "optimization", "marginalization")}}
    if ld is not None:
        t = np.arange(len(ld)) * 0.05
        r["line_delay_t_s"], r["line_delay_us"] = t.tolist(), list(ld)
        r["line_delay_last"] = last_window(t, ld)
    return r


def _rows(text, first):
    """The cells of the Markdown row whose first cell is ``first``."""
    out = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == first:
            out.append(cells)
    return out


def test_bold_marks_the_smallest_printed_value_only():
    cells = ["0.120", "-", "0.031", "0.031 (2/3)", "0.045"]
    out = bold_best(cells, [0.12, None, 0.0311, 0.0309, 0.045])
    assert out == ["0.120", "-", "**0.031**", "**0.031 (2/3)**", "0.045"]
    assert bold_best(["-", "-"], [None, None]) == ["-", "-"]


def test_table_i_bold_best_failures_partial_runs_and_paper_beside():
    res = [_result("fast-1", "gs", 0.21), _result("fast-1", "rs-constvel", None),
           _result("fast-1", "ctrl-vio", 0.030), _result("fast-1", "ctrl-vio", 0.040, run=1),
           _result("fast-1", "ctrl-vio-margimu", 0.050), _result("fast-1", "ctrl-vio-margimu", None, run=1),
           _result("fast-1", "gs", 0.19, run=1), _result("fast-1", "rs-constvel", None, run=1)]
    text = table_ape(res)
    header = _rows(text, "Sequence")[0]
    row = dict(zip(header, _rows(text, "fast-1")[0]))
    assert row["GS"] == "0.200"                       # mean of the two runs
    assert row["RS const-vel"] == "-"                 # every run failed
    assert row["Ctrl-VIO"] == "**0.035**"             # best, mean of 0.030 and 0.040
    assert row["Ctrl-VIO-margIMU"] == "0.050 (1/2)"   # one of two runs
    whu = paper.TABLE_I["fast-1"]
    for ours, theirs in (("GS", "VINS-Mono"), ("RS const-vel", "RS-VINS-Mono"), ("Ctrl-VIO", "Ctrl-VIO"),
                         ("Ctrl-VIO-margIMU", "Ctrl-VIO-margIMU")):
        assert row[f"paper {theirs}"] == f"{whu[paper.WHU_METHODS.index(theirs)]:.3f}"


def test_dataset_families_get_their_own_paper_table():
    res = [_result("seq03", "ctrl-vio", 0.05, family="tum"), _result("A6", "ctrl-vio", 0.02, family="sensetime"),
           _result("mylab", "ctrl-vio", 0.07, family="other")]
    text = table_ape(res)
    assert "Table III" in text and "Table IV" in text
    k = paper.TUM_SEQUENCES.index("seq03")
    assert _rows(text, "seq03")[0][2] == f"{paper.TABLE_III_RS['Ctrl-VIO'][k]:.3f}"
    assert _rows(text, "A6")[0][2] == f"{paper.TABLE_IV['A6'][paper.WHU_METHODS.index('Ctrl-VIO')]:.3f}"
    assert len(_rows(text, "mylab")[0]) == 2          # no published column for unknown sequences


def test_pooled_moments_equal_those_of_the_concatenation():
    rng = np.random.default_rng(3)
    parts = [rng.normal(loc, 1 + loc, size=n) for loc, n in ((0.0, 7), (2.0, 30), (5.0, 1))]
    p = pooled([{"n": x.size, "mean": x.mean(), "std": x.std()} for x in parts] + [{"n": 0}])
    allx = np.concatenate(parts)
    assert p["n"] == allx.size
    assert p["mean"] == pytest.approx(allx.mean(), rel=1e-12)
    assert p["std"] == pytest.approx(allx.std(), rel=1e-12)


def test_table_ii_last_window_error_and_paper():
    # 0.05 s steps: the last 5 s are the last 101 samples (t >= t_end - 5)
    ld = np.r_[np.zeros(50), np.full(101, 30.0)]
    ld[-1] = 31.0
    res = [_result("medium-1", "ctrl-vio", 0.01, ld=ld), _result("medium-1", "ctrl-vio-margimu", None)]
    row = _rows(table_line_delay(res), "medium-1")[0]
    tail = ld[-101:]
    assert row[1] == "29.47"
    assert row[2] == f"{tail.mean():.2f} ± {tail.std():.2f}"
    assert row[3] == f"{tail.mean() - 29.47:.2f}"
    assert row[4:6] == ["-", "-"]                     # margIMU failed
    pub = paper.TABLE_II["medium-1"]
    assert row[6] == f"{pub[0]:.2f} ± {pub[1]:.2f}"


def test_table_v_pools_frames_and_shows_paper():
    a = {"frontend": {"n": 4, "mean": 1.0, "std": 0.0}, "optimization": {"n": 4, "mean": 10.0, "std": 0.0},
         "marginalization": {"n": 4, "mean": 2.0, "std": 0.0}}
    b = {"frontend": {"n": 4, "mean": 3.0, "std": 0.0}, "optimization": {"n": 4, "mean": 30.0, "std": 0.0},
         "marginalization": {"n": 4, "mean": 4.0, "std": 0.0}}
    res = [_result("s1", "ctrl-vio", 0.1, timing=a), _result("s2", "ctrl-vio", 0.1, timing=b),
           _result("s1", "gs", None)]
    text = table_runtime(res)
    assert _rows(text, "Ctrl-VIO")[0][1:] == ["8", "2.00 (1.00)", "20.00 (10.00)", "3.00 (1.00)"]
    assert _rows(text, "GS")[0][1:] == ["0", "-", "-", "-"]
    opt = paper.TABLE_V["Ctrl-VIO"]["optimization"]
    assert _rows(text, "paper Ctrl-VIO")[0][3] == f"{opt[0]:.2f} ({opt[1]:.2f})"


def test_settle_time_and_convergence_table():
    t = [0.0, 1.0, 2.0, 3.0, 4.0]
    assert settle_time(t, [0, 40, 29, 30, 29.5], 29.5) == 2.0
    assert settle_time(t, [0, 30, 29, 30, 10], 29.5) is None
    assert settle_time(t, [29.5] * 5, None) is None
    res = [_result("medium-1", "ctrl-vio", 0.01, ld=[0, 15, 29, 29.4, 29.5], study="line-delay", init_s=0.0),
           _result("medium-1", "ctrl-vio", None, study="line-delay", init_s=5e-6)]
    text = all_tables(res)
    assert _rows(text, "0")[0][5] == "0.10"           # within 1 us of 29.47 from the third sample
    assert _rows(text, "5")[0][2:] == ["-", "-", "-", "-"]
    assert "Failed jobs" in text and "EstimationError: diverged" in text


def test_paper_names_of_dataset_folders(tmp_path):
    assert paper_name(tmp_path / "dataset-seq1") == ("tum", "seq01")
    assert paper_name(tmp_path / "seq10") == ("tum", "seq10")
    assert paper_name(tmp_path / "A6") == ("sensetime", "A6")
    assert paper_name(tmp_path / "WHU_fast_2") == ("whu", "fast-2")
    assert paper_name(tmp_path / "seq11") == ("other", "seq11")
    assert paper_name(tmp_path / "kitchen") == ("other", "kitchen")


def test_option_parsing():
    assert parse_inits_us("0:55:5") == tuple(float(x) for x in range(0, 60, 5))
    assert parse_inits_us("0,12.5") == (0.0, 12.5)
    assert parse_knots(["fast-1=0.03"]) == {"fast-1": 0.03}
    for bad in ("0:55", "5:0:5", "a,b"):
        with pytest.raises(ConfigError):
            parse_inits_us(bad)
    with pytest.raises(ConfigError):
        parse_knots(["fast-1"])


def test_plan_seeds_knots_and_study():
    cfg = BenchmarkConfig(out_dir="x", profiles=("fast-1", "slow-2"), duration_s=10, runs=2, seed=7,
                          knot_dt_s={"slow-2": 0.04}, line_delay_inits_us=(0.0, 20.0),
                          line_delay_sequence="slow-2", line_delay_duration_s=5.0)
    jobs = plan_jobs(cfg)
    main = [j for j in jobs if j.study == "main"]
    assert len(main) == 2 * 2 * 4
    assert {j.seed for j in main if j.run == 1} == {8}
    assert {j.sequence.knot_dt_s for j in main if j.sequence.name == "fast-1"} == {None}   # measured
    assert {j.sequence.knot_dt_s for j in main if j.sequence.name == "slow-2"} == {0.04}
    ld = [j for j in jobs if j.study == "line-delay"]
    assert [j.line_delay_init_s for j in ld] == pytest.approx([0.0, 2e-5], abs=1e-15)
    assert {(j.sequence.name, j.sequence.duration_s, j.method) for j in ld} == {("slow-2", 5.0, "ctrl-vio")}
    assert len({j.out_dir for j in jobs}) == len(jobs)
    with pytest.raises(ConfigError):
        BenchmarkConfig(methods=("okvis",))


def test_not_run_cells_differ_from_failures():
    res = [_result("slow-1", "gs", None), _result("slow-1", "ctrl-vio", 0.02)]
    res.append(dict(_result("slow-1", "ctrl-vio-margimu", None), error="not run"))
    header = _rows(table_ape(res), "Sequence")[0]
    row = dict(zip(header, _rows(table_ape(res), "slow-1")[0]))
    assert (row["GS"], row["Ctrl-VIO"], row["Ctrl-VIO-margIMU"]) == ("-", "**0.020**", "n/r")


def test_projection_scales_successes_and_counts_failures_both_ways():
    from gtsam_rsvio.evaluation.tables import projection

    ok = dict(_result("fast-1", "ctrl-vio", 0.02), wall_s=150.0, data_s=5.0)     # 150 x 60/5 = 1800 s
    bad = dict(_result("fast-1", "gs", None), wall_s=120.0, data_s=2.0)           # stops early
    text = projection([ok, bad], {"workers": 2, "wall_s": 300.0, "cpu_count": 2, "load_avg": [1.0, 2.0]})
    assert "32 min of job time with the failed jobs at their measured time, about 16 min on 2" in text
    assert "60 min of job time, about 30 min on 2 worker(s), if every job ran to the end" in text
    assert "load average 1.0 at the start and 2.0 at the end" in text
    assert "CPU time" not in text                     # not measured in these results
    text = projection([dict(ok, cpu_s=50.0)], {"workers": 2, "wall_s": 300.0})   # 50 x 60/5 = 600 s
    assert "CPU time of the successful jobs, scaled the same way: 10 min, about 5 min on 2" in text
