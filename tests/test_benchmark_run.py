"""The benchmark's execution paths: 2 local worker processes, failures isolated, a Dask cluster,
and (slow) a tiny end-to-end run on a simulated profile plus a simulated dataset on disk named
like a TUM-RSVI sequence."""

import json
from pathlib import Path

import pytest

from gtsam_rsvio.evaluation.benchmark import BenchmarkConfig, Job, SequenceSpec, execute, run_benchmark


def _missing_dataset_job(tmp_path, k):
    spec = SequenceSpec(name=f"missing{k}", kind="dataset", path=str(tmp_path / f"nowhere{k}"), format="euroc",
                        family="other")
    return Job(sequence=spec, method="ctrl-vio", run=0, seed=0, out_dir=str(tmp_path / f"job{k}"))


def test_two_workers_return_failures_in_job_order(tmp_path):
    jobs = [_missing_dataset_job(tmp_path, k) for k in range(3)]
    res = execute(jobs, n_workers=2, progress=False)
    assert [r["job"]["sequence"]["name"] for r in res] == ["missing0", "missing1", "missing2"]
    for k, r in enumerate(res):
        assert not r["ok"]
        assert f"nowhere{k}" in r["error"] and "\n" not in r["error"]
        assert json.loads((tmp_path / f"job{k}" / "result.json").read_text())["error"] == r["error"]


def test_dask_cluster_path(tmp_path):
    """``benchmark --scheduler``: a real local Dask cluster (one worker process; ``distributed`` is
    in the test extra, so this runs, never skips): a 2 s simulated Ctrl-VIO job that succeeds and
    a failing one, returned in job order."""
    import distributed

    ok = Job(sequence=SequenceSpec(name="medium-1", kind="sim", profile="medium-1", duration_s=2.0),
             method="ctrl-vio", run=0, seed=0, out_dir=str(tmp_path / "ok"))
    jobs = [ok, _missing_dataset_job(tmp_path, 1)]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = execute(jobs, scheduler=cluster.scheduler_address, progress=False)
    assert [r["job"]["sequence"]["name"] for r in res] == ["medium-1", "missing1"]
    assert res[0]["ok"], res[0].get("traceback")
    assert res[0]["summary"]["status"] == "completed" and res[0]["summary"]["keyframes"] > 0
    assert (tmp_path / "ok" / "result.json").is_file()      # written by the worker process
    assert not res[1]["ok"] and "nowhere1" in res[1]["error"]


@pytest.mark.slow
def test_tiny_benchmark_end_to_end(tmp_path):
    """Ctrl-VIO and GS on 6 s of medium-1 and on the same kind of data written to disk as
    ``dataset-seq1`` (read back by the loaders, reported as seq01 beside the paper's Table III),
    two worker processes."""
    from gtsam_rsvio.simulation import SimConfig, simulate, write_sequence

    ds = tmp_path / "dataset-seq1"
    write_sequence(simulate(SimConfig(profile="medium-2", duration_s=6.0, seed=5)), ds)
    cfg = BenchmarkConfig(out_dir=str(tmp_path / "bench"), profiles=("medium-1",), duration_s=6.0,
                          datasets=(str(ds),), methods=("gs", "ctrl-vio"), runs=1, seed=1)
    out = run_benchmark(cfg, n_workers=2, progress=False, plots=True, command="test")
    by = {(r["job"]["sequence"]["name"], r["job"]["method"]): r for r in out["results"]}
    assert set(by) == {("medium-1", "gs"), ("medium-1", "ctrl-vio"), ("seq01", "gs"), ("seq01", "ctrl-vio")}
    for seq in ("medium-1", "seq01"):
        r = by[(seq, "ctrl-vio")]
        assert r["ok"], r.get("traceback")
        assert r["ape"]["rmse_m"] < 0.05          # demo-level accuracy: 7 mm on 10-15 s of medium-1
        assert r["line_delay_true_us"] == pytest.approx(29.47, abs=0.01)
        # started from 0; a 6 s medium-1 run (seed 0) settled within 0.5 us of the truth by 3.2 s
        assert abs(r["line_delay_us"][-1] - 29.47) < 2.0
    assert by[("seq01", "ctrl-vio")]["job"]["sequence"]["family"] == "tum"
    text = (tmp_path / "bench" / "tables.md").read_text()
    assert "Table III" in text and "| seq01 |" in text and "| medium-1 |" in text
    for r in out["results"]:
        if not r["ok"]:
            assert r["error"] in text                # a failure is listed, the others still ran
    assert {p.name for p in out["plots"]} >= {"trajectories.png", "line_delay_sequences.png"}
    saved = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert len(saved["results"]) == 4 and saved["meta"]["command"] == "test"


def test_collect_and_resume_reuse_only_matching_saved_results(tmp_path):
    import dataclasses

    from gtsam_rsvio.evaluation.benchmark import plan_jobs

    cfg = BenchmarkConfig(out_dir=str(tmp_path), profiles=("slow-1",), duration_s=3.0, methods=("gs", "ctrl-vio"))
    gs, cv = plan_jobs(cfg)
    saved = {"job": dataclasses.asdict(gs), "ok": True, "ape": {"rmse_m": 0.123}, "wall_s": 1.0, "data_s": 3.0,
             "timing_ms": {k: {"n": 1, "mean": 1.0, "std": 0.0} for k in ("frontend", "optimization", "marginalization")}}
    Path(gs.out_dir).mkdir(parents=True)
    Path(gs.out_dir, "result.json").write_text(json.dumps(saved))
    # a result of another job (other duration) in the Ctrl-VIO folder is not this job's
    other = dict(saved, job=dataclasses.asdict(dataclasses.replace(cv, sequence=dataclasses.replace(cv.sequence, duration_s=9.0))))
    Path(cv.out_dir).mkdir(parents=True)
    Path(cv.out_dir, "result.json").write_text(json.dumps(other))
    out = run_benchmark(cfg, progress=False, plots=False, collect_only=True)
    assert out["results"][0]["ape"]["rmse_m"] == 0.123
    assert not out["results"][1]["ok"] and out["results"][1]["error"] == "not run"
    assert "0.123" in (tmp_path / "tables.md").read_text()


def test_dataset_layouts_are_named_and_configured_like_the_paper(tmp_path):
    """The loaders' tiny fixtures in the SenseTime (ZJU), WHU and TUM-RSVI layouts: each becomes a
    sequence with the paper's name and its family's config; too short to estimate, each job fails
    and is reported as '-' beside the published figures of its table."""
    from test_datasets_writers import write_euroc, write_whu, write_zju

    from gtsam_rsvio.evaluation import paper
    from gtsam_rsvio.evaluation.benchmark import dataset_spec

    a6 = write_zju(tmp_path / "A6")
    fast2 = write_whu(tmp_path / "fast-2")
    write_euroc(tmp_path / "dataset-seq3", camera="cam1")
    specs = {s.name: s for s in (dataset_spec(a6), dataset_spec(fast2), dataset_spec(tmp_path / "dataset-seq3"))}
    assert {n: (s.family, s.format, s.config) for n, s in specs.items()} == {
        "A6": ("sensetime", "zju", "sensetime"), "fast-2": ("whu", "whu", "whu_rsvi"),
        "seq03": ("tum", "tum-rsvi", "tum_rsvi")}
    assert all(s.knot_dt_s is None for s in specs.values())   # the config's (auto): measured from the IMU
    cfg = BenchmarkConfig(out_dir=str(tmp_path / "bench"), profiles=(), datasets=(str(a6),), methods=("ctrl-vio",))
    out = run_benchmark(cfg, n_workers=1, progress=False, plots=False)
    assert not out["results"][0]["ok"]
    text = out["tables"]
    k = paper.WHU_METHODS.index("Ctrl-VIO")
    assert f"| A6 | - | {paper.TABLE_IV['A6'][k]:.3f} |" in text
