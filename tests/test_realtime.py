"""The real-time budget (issue 17, items 3 and 5): the window's Levenberg-Marquardt stops at a
deadline (never before its first iteration) and says so; the runner's real-time mode writes
the iterations, deadline hits, lag and memory per frame and in the summary."""

import json
import time

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.estimator.realtime import RESERVE_INITIAL_S, RealtimeBudget, RealtimeConfig, peak_rss_mib, rss_mib
from gtsam_rsvio.estimator.window import FactorWindow, SolveDeadline, SolverConfig
from test_pipeline import _frontend_and_config, _load, images_3s  # noqa: F401 (the fixture)
from test_window import _chain_problem


def _window():
    factors, init = _chain_problem(n=8, seed=0)
    w = FactorWindow()
    for f in factors:
        w.add(f, ("f",))
    w.values = gtsam.Values(init)
    return w


def test_without_a_deadline_the_solve_runs_to_its_criteria():
    w = _window()
    e0, e1, it = w.optimize(SolverConfig(max_iterations=10, relative_error_tol=1e-10))
    assert it >= 3 and e1 < e0                      # the perturbed chain needs several steps
    assert w.last_solve.iterations == it and not w.last_solve.deadline_hit


def test_a_passed_deadline_still_gives_one_iteration_and_says_it_was_cut():
    w = _window()
    e0, e1, it = w.optimize(SolverConfig(max_iterations=10, relative_error_tol=1e-10,
                                         deadline=SolveDeadline(time.perf_counter() - 1.0)))
    assert it == 1 and e1 < e0 and w.last_solve.deadline_hit


def test_a_passed_deadline_gives_min_iterations():
    w = _window()
    w.optimize(SolverConfig(max_iterations=10, relative_error_tol=1e-10, min_iterations=3,
                            deadline=SolveDeadline(time.perf_counter() - 1.0)))
    assert w.last_solve.iterations == 3 and w.last_solve.deadline_hit


def test_a_distant_deadline_changes_nothing():
    free, late = _window(), _window()
    free.optimize(SolverConfig(max_iterations=10))
    late.optimize(SolverConfig(max_iterations=10, deadline=SolveDeadline(time.perf_counter() + 3600.0)))
    assert late.last_solve.iterations == free.last_solve.iterations and not late.last_solve.deadline_hit
    for k in free.values.keys():
        assert np.array_equal(np.asarray(free.values.atPoint3(k)) if gtsam.Symbol(k).chr() == ord("p")
                              else free.values.atRot3(k).matrix(),
                              np.asarray(late.values.atPoint3(k)) if gtsam.Symbol(k).chr() == ord("p")
                              else late.values.atRot3(k).matrix())


def test_the_budget_ends_a_period_after_arrival_less_what_follows_the_solve():
    b = RealtimeBudget(0.05, RealtimeConfig(lag_frames=1.0))
    assert b.start_frame(10.0) == pytest.approx(10.05 - RESERVE_INITIAL_S)   # nothing measured yet
    for k in range(20):            # 10 ms after the solve on 18 frames, 30 ms on 2: p90 between them
        b.end_frame(1.0, 1.0 + (0.03 if k in (3, 11) else 0.01))
    assert b.deadline.t_s == pytest.approx(10.05 - RESERVE_INITIAL_S)         # moved only by start_frame
    assert 0.01 < b.reserve_s <= 0.03
    assert b.start_frame(20.0) == pytest.approx(20.05 - b.reserve_s)
    with pytest.raises(ConfigError):
        RealtimeConfig(lag_frames=0.0)


def test_memory_readings_are_in_mib():
    now, peak = rss_mib(), peak_rss_mib()
    assert 10.0 < now <= peak + 1.0 and peak < 64 * 1024      # python + numpy + gtsam: tens of MiB at least


def test_a_realtime_run_writes_iterations_deadline_hits_lag_and_memory(images_3s, tmp_path):  # noqa: F811
    from gtsam_rsvio.estimator.runner import run_sequence

    seq = _load(images_3s)
    frontend, cfg = _frontend_and_config(seq)
    t = time.perf_counter()
    s = run_sequence(seq, cfg, tmp_path, frontend=frontend, pipeline="thread", realtime=True)
    wall = time.perf_counter() - t
    assert s["status"] == "completed" and s["realtime"] and wall >= 2.9    # paced: 60 frames at 20 Hz take 2.95 s
    assert s["frames_processed"] + s["frames_dropped"] <= 60 and s["frames_dropped"] >= 0
    tim = np.loadtxt(tmp_path / "timing.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "timing.csv").read_text().splitlines()[0].split(",")
    assert header[4:] == ["iterations", "deadline_hit", "frontend_wait_ms", "lag_ms", "rss_mib"]
    col = {name: tim[:, i] for i, name in enumerate(header)}
    assert (col["iterations"] >= 1).all() and set(np.unique(col["deadline_hit"])) <= {0.0, 1.0}
    assert (col["iterations"][col["deadline_hit"] == 1] >= 3).all()     # never cut below min_iterations
    assert int(col["deadline_hit"].sum()) == s["deadline_hits"]
    assert np.isfinite(col["lag_ms"]).all() and s["lag_ms"]["max"] == pytest.approx(col["lag_ms"].max(), abs=1e-3)
    assert s["lag_ms"]["max_frames"] == pytest.approx(s["lag_ms"]["max"] * 1e-3 / 0.05, rel=1e-6)
    assert s["camera_period_s"] == pytest.approx(0.05)
    assert (col["rss_mib"] > 10.0).all() and s["peak_rss_mib"] >= col["rss_mib"].max() - 1.0
    cfg_json = json.loads((tmp_path / "config.json").read_text())
    assert cfg_json["run"] == {"pipeline": "thread", "realtime": {"lag_frames": 2.0, "drop_late_frames": True,
                                                                  "max_dropped_in_a_row": 2,
                                                                  "min_iterations": 3}}
