"""The paper's comparison as a batch of independent jobs: methods x sequences x runs.

A job is plain data (:class:`Job`, picklable): each worker simulates or loads its own sequence
(GTSAM CustomFactors cannot be pickled, and a sequence is cheap to rebuild), runs one method
(:func:`~gtsam_rsvio.estimator.runner.run_sequence`), evaluates it and returns a plain
``dict`` (:func:`run_job`). Nothing a worker returns refers to files the caller must read: the
line-delay series and the aligned trajectory travel in the result, so a cluster without a shared
file system works too (the run folders stay on the worker).

Two studies share the machinery:

- ``main``: every method on every sequence, ``runs`` times (run ``r`` simulates with seed
  ``seed + r``; all methods of a run see the same data). Tables I-V come from it.
- ``line-delay``: Ctrl-VIO on one sequence from several initial line delays (Figures 4-6).

Execution (:func:`execute`): a local ``concurrent.futures.ProcessPoolExecutor`` (spawned
workers, BLAS/numba threads pinned to 1 each), or an existing Dask distributed cluster given its
scheduler address. A job that raises is a failed result; a worker that dies takes its pool with
it, so the unfinished jobs are resubmitted once to a fresh pool and a job that kills a worker
twice is reported failed. Either way the others go on.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from gtsam_rsvio.errors import ConfigError, InputError
from gtsam_rsvio.evaluation.paper import LAST_WINDOW_S

BENCH_METHODS = ("gs", "rs-constvel", "ctrl-vio", "ctrl-vio-margimu")
DEFAULT_PROFILES = ("fast-1", "medium-1", "slow-1", "fast-2", "medium-2", "slow-2")
DATASET_CONFIGS = {"tum-rsvi": "tum_rsvi", "zju": "sensetime", "whu": "whu_rsvi", "euroc": "euroc"}


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of the benchmark: a simulated profile or a dataset on disk."""

    name: str                            # row label (paper name where one applies)
    kind: str                            # "sim" | "dataset"
    profile: str | None = None           # sim: profile name
    duration_s: float | None = None      # sim: seconds of data
    path: str | None = None              # dataset: file or folder
    format: str = "auto"                 # dataset: loader layout
    config: str | None = None            # dataset: config name or path (calibration, noise)
    # spline knot spacing on this sequence, s (None: the dataset config's, else measured from
    # the IMU, estimator/knot_spacing.py; the run's summary.json says which)
    knot_dt_s: float | None = None
    family: str = "sim"                  # sim | whu | tum | sensetime | other: which paper table


@dataclass(frozen=True)
class Job:
    sequence: SequenceSpec
    method: str
    run: int
    seed: int
    out_dir: str
    study: str = "main"                  # "main" | "line-delay"
    line_delay_init_s: float = 0.0
    align: str = "se3"


@dataclass(frozen=True)
class BenchmarkConfig:
    """What ``gtsam-rsvio benchmark`` runs; every field with its unit."""

    out_dir: str = "out/benchmark"
    profiles: tuple = DEFAULT_PROFILES
    duration_s: float = 60.0             # seconds of simulated data per profile
    datasets: tuple = ()                 # dataset paths (TUM-RSVI, SenseTime, WHU-RSVI, ...)
    dataset_config: str | None = None    # config for every dataset (default: by its layout)
    methods: tuple = BENCH_METHODS
    runs: int = 1                        # the paper: 6 runs per sequence, averaged
    seed: int = 0                        # run r simulates with seed + r
    knot_dt_s: dict = field(default_factory=dict)   # sequence name -> knot spacing (s), overrides
    line_delay_inits_us: tuple = ()      # initial values for the convergence study (us)
    line_delay_sequence: str | None = None   # its sequence (default: the first one)
    line_delay_duration_s: float | None = None  # its length for a sim (default: duration_s)
    align: str = "se3"

    def __post_init__(self):
        for m in self.methods:
            if m not in BENCH_METHODS:
                raise ConfigError(f"method must be among {BENCH_METHODS}, not {m!r}")
        if self.runs < 1:
            raise ConfigError(f"runs must be >= 1, got {self.runs}")
        if not self.duration_s > 0:
            raise ConfigError(f"duration_s must be positive, got {self.duration_s}")


def paper_name(path) -> tuple[str, str]:
    """``(family, name)`` of a dataset path in the paper's naming, from its folder or file name.

    ``dataset-seq1`` / ``seq01`` -> ``("tum", "seq01")``; ``A0`` .. ``A7`` -> ``("sensetime", "A0")``;
    ``fast-1`` .. ``slow-2`` -> ``("whu", ...)``; anything else -> ``("other", stem)``.
    """
    p = Path(path)
    stem = p.name if p.is_dir() or not p.suffix else p.stem
    if stem == "mav0":
        stem = p.parent.name
    m = re.search(r"seq(?:uence)?[-_]?0*(\d{1,2})$", stem, re.IGNORECASE)
    if m and 1 <= int(m.group(1)) <= 10:
        return "tum", f"seq{int(m.group(1)):02d}"
    m = re.search(r"(?:^|[^A-Za-z0-9])A([0-7])$", stem) or re.fullmatch(r"A([0-7])", stem)
    if m:
        return "sensetime", f"A{m.group(1)}"
    m = re.search(r"(fast|medium|slow)[-_]?([12])$", stem, re.IGNORECASE)
    if m:
        return "whu", f"{m.group(1).lower()}-{m.group(2)}"
    return "other", stem


def dataset_spec(path, config: str | None = None, fmt: str = "auto", knot_dt_s: float | None = None) -> SequenceSpec:
    """A dataset on disk as a benchmark sequence; its config by its layout."""
    from gtsam_rsvio.datasets.detect import detect_format

    fmt_found = detect_format(path) if fmt == "auto" else fmt
    family, name = paper_name(path)
    cfg = config if config is not None else DATASET_CONFIGS.get(fmt_found)
    return SequenceSpec(name=name, kind="dataset", path=str(path), format=fmt_found, config=cfg,
                        knot_dt_s=None if knot_dt_s is None else float(knot_dt_s), family=family)


def sequences(cfg: BenchmarkConfig) -> list[SequenceSpec]:
    out = [SequenceSpec(name=p, kind="sim", profile=p, duration_s=cfg.duration_s,
                        knot_dt_s=cfg.knot_dt_s.get(p), family="sim")
           for p in cfg.profiles]
    for path in cfg.datasets:
        s = dataset_spec(path, cfg.dataset_config)
        if s.name in cfg.knot_dt_s:
            s = dataclasses.replace(s, knot_dt_s=float(cfg.knot_dt_s[s.name]))
        out.append(s)
    names = [s.name for s in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError(f"two sequences share the name(s) {sorted(dup)}")
    return out


def plan_jobs(cfg: BenchmarkConfig) -> list[Job]:
    """All jobs of ``cfg``: the main study, then the line-delay study."""
    seqs = sequences(cfg)
    out = Path(cfg.out_dir)
    jobs = [Job(sequence=s, method=m, run=r, seed=cfg.seed + r, align=cfg.align,
                out_dir=str(out / "runs" / s.name / m / f"run{r}"))
            for r in range(cfg.runs) for s in seqs for m in cfg.methods]
    if cfg.line_delay_inits_us:
        if not seqs:
            raise ConfigError("the line-delay study needs a sequence")
        by_name = {s.name: s for s in seqs}
        name = cfg.line_delay_sequence or seqs[0].name
        if name not in by_name:
            raise ConfigError(f"line-delay sequence {name!r} is not among {sorted(by_name)}")
        s = by_name[name]
        if s.kind == "sim" and cfg.line_delay_duration_s is not None:
            s = dataclasses.replace(s, duration_s=float(cfg.line_delay_duration_s))
        for init_us in cfg.line_delay_inits_us:
            jobs.append(Job(sequence=s, method="ctrl-vio", run=0, seed=cfg.seed, study="line-delay",
                            line_delay_init_s=float(init_us) * 1e-6, align=cfg.align,
                            out_dir=str(out / "line_delay" / s.name / f"init{float(init_us):g}us")))
    return jobs


# ---------------------------------------------------------------- one job (runs in a worker)

def _load(spec: SequenceSpec, seed: int):
    """``(sequence, true line delay s or None, dataset config or None)``."""
    if spec.kind == "sim":
        from gtsam_rsvio.simulation import SimConfig, simulate

        sim = simulate(SimConfig(profile=spec.profile, duration_s=spec.duration_s, seed=seed))
        return sim.sequence, float(sim.line_delay_true_s), None
    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.datasets.detect import load_sequence

    cfg = load_config(spec.config) if spec.config is not None else None
    seq = load_sequence(spec.path, spec.format, cfg)
    ref = None if seq.calibration is None else seq.calibration.line_delay_s
    return seq, (None if ref is None else float(ref)), cfg


def _read_csv(path):
    """The rows of a CSV file as a float array (numpy imported here, on use)."""
    import numpy as np

    if not Path(path).is_file():
        return np.zeros((0, 0))
    rows = [line.split(",") for line in Path(path).read_text().splitlines()[1:] if line.strip()]
    if not rows:
        return np.zeros((0, 0))
    return np.array([[float(x) for x in r] for r in rows])


def _moments(x) -> dict:
    import numpy as np

    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"n": 0, "mean": None, "std": None}
    return {"n": int(x.size), "mean": float(x.mean()), "std": float(x.std())}


def line_delay_series(run_dir, t0_ns: int) -> tuple[list, list]:
    """``(t_s since t0, line delay us)`` from ``line_delay.csv`` (``t_ns,line_delay_us,...``)."""
    path = Path(run_dir) / "line_delay.csv"
    if not path.is_file():
        return [], []
    t_s, v_us = [], []
    for line in path.read_text().splitlines()[1:]:
        if line.strip():
            t, v = line.split(",")[:2]
            t_s.append((int(t) - t0_ns) * 1e-9)   # integer ns first: no float epoch times
            v_us.append(float(v))
    return t_s, v_us


def last_window(t_s, v, window_s: float = LAST_WINDOW_S) -> dict:
    """Moments of ``v`` over the last ``window_s`` seconds of ``t_s``."""
    import numpy as np

    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        return _moments([])
    return _moments(np.asarray(v, dtype=float)[t >= t[-1] - window_s])


def _downsample(n: int, keep: int = 600) -> slice:
    return slice(None, None, max(1, n // keep))


def run_job(job: Job) -> dict:
    """Run one job; never raises (a failure is ``ok: False`` with the error and traceback)."""
    t_start = time.perf_counter()
    cpu_start = time.process_time()   # this process's CPU time: the cost without other load
    res: dict = {"job": dataclasses.asdict(job), "ok": False, "error": None}
    try:
        import numpy as np

        from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
        from gtsam_rsvio.estimator.outputs import write_tum
        from gtsam_rsvio.estimator.runner import estimator_config_from_dict, run_sequence
        from gtsam_rsvio.evaluation.ape import associate_align, evaluate_run, read_tum_ns

        out = Path(job.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        seq, ld_true, ds_cfg = _load(job.sequence, job.seed)
        if seq.groundtruth is None:
            raise InputError("the sequence has no ground truth", job.sequence.path)
        focal = None if seq.calibration is None else 0.5 * (seq.calibration.camera.fx + seq.calibration.camera.fy)
        est_cfg = estimator_config_from_dict(ds_cfg.estimator if ds_cfg else None, EstimatorConfig(), focal)
        est_cfg = dataclasses.replace(est_cfg, method=job.method, line_delay_init_s=job.line_delay_init_s)
        if job.sequence.knot_dt_s is not None:
            est_cfg = dataclasses.replace(est_cfg, knot_dt_s=job.sequence.knot_dt_s)
        res["line_delay_true_us"] = None if ld_true is None else ld_true * 1e6
        (out / "result.json").unlink(missing_ok=True)   # the job's folder: an earlier attempt is replaced
        summary = run_sequence(seq, est_cfg, out, progress=False, frontend=ds_cfg.frontend if ds_cfg else None,
                               overwrite=True)
        res["summary"] = summary
        gt = seq.groundtruth
        gt_path = out / "groundtruth.tum"
        write_tum(gt_path, gt.t_ns, gt.p_W_B, gt.q_W_B_wxyz)
        t0_ns = int(seq.imu.t_ns[0])
        t_ld, v_ld = line_delay_series(out, t0_ns)
        res["line_delay_t_s"], res["line_delay_us"] = t_ld, v_ld
        res["line_delay_last"] = last_window(t_ld, v_ld)
        tim = _read_csv(out / "timing.csv")
        res["timing_ms"] = {name: _moments(tim[:, k + 1] if tim.size else [])
                            for k, name in enumerate(("frontend", "optimization", "marginalization"))}
        res["wall_s_estimator"] = summary.get("wall_s")
        res["data_s"] = summary.get("data_s")
        res["ape"] = evaluate_run(out, gt_path, job.align, "keyframes")
        ref, est = associate_align(read_tum_ns(out / "keyframes.tum"), gt, job.align)
        sl = _downsample(est.num_poses)
        # plotting data only (the APE above is computed at full precision): 0.1 mm
        res["traj_est_xyz"] = np.round(np.asarray(est.positions_xyz)[sl], 4).tolist()
        res["traj_gt_xyz"] = np.round(np.asarray(gt.p_W_B)[_downsample(len(gt.t_ns))], 4).tolist()
        res["ok"] = True
    except Exception as err:  # a failed job is a result, never an abort of the batch
        res["error"] = " ".join(f"{type(err).__name__}: {err}".split())   # one line, for the tables
        res["traceback"] = traceback.format_exc()
        summary_path = Path(job.out_dir) / "summary.json"
        if "summary" not in res and summary_path.is_file():   # run_sequence records how far it got
            try:
                res["summary"] = json.loads(summary_path.read_text())
                res["data_s"] = res["summary"].get("data_s")
            except (OSError, ValueError):
                pass
    res["wall_s"] = time.perf_counter() - t_start
    res["cpu_s"] = time.process_time() - cpu_start
    try:
        Path(job.out_dir).mkdir(parents=True, exist_ok=True)
        (Path(job.out_dir) / "result.json").write_text(json.dumps(res))
    except OSError:
        pass
    return res


def _failed(job: Job, message: str) -> dict:
    return {"job": dataclasses.asdict(job), "ok": False, "error": message, "wall_s": None}


# ---------------------------------------------------------------- execution

_SINGLE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _bar(total: int, progress: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc="jobs", unit="job", disable=not progress)


def _run_local(jobs: list[Job], n_workers: int, bar, results: dict) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    for name in _SINGLE_THREAD:  # inherited by the spawned workers: one core per job
        os.environ.setdefault(name, "1")
    pending = list(range(len(jobs)))
    crashes = {i: 0 for i in pending}
    ctx = multiprocessing.get_context("spawn")
    while pending:
        broken = []
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx) as pool:
            futures = {pool.submit(run_job, jobs[i]): i for i in pending}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    results[i] = fut.result()
                except BrokenProcessPool:
                    broken.append(i)
                    continue
                except Exception as err:  # pickling or other transport errors
                    results[i] = _failed(jobs[i], f"{type(err).__name__}: {err}")
                _tick(bar, results)
        pending = []
        for i in broken:
            crashes[i] += 1
            if crashes[i] >= 2:
                results[i] = _failed(jobs[i], "worker process died (twice)")
                _tick(bar, results)
            else:
                pending.append(i)


def _run_dask(jobs: list[Job], address: str, bar, results: dict) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError as err:
        raise ConfigError("--scheduler needs Dask distributed (pip install 'gtsam-rsvio[cluster]')") from err
    with Client(address) as client:
        futures = client.map(run_job, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            i = index[fut.key]
            try:
                results[i] = fut.result()
            except Exception as err:  # the worker died or the job could not be sent
                results[i] = _failed(jobs[i], f"{type(err).__name__}: {err}")
            _tick(bar, results)


def _tick(bar, results: dict) -> None:
    bar.update(1)
    bar.set_postfix(failed=sum(1 for r in results.values() if not r["ok"]))


def execute(jobs: list[Job], n_workers: int = 2, scheduler: str | None = None, progress: bool = True) -> list[dict]:
    """Results of ``jobs`` in job order: local processes, or the Dask cluster at ``scheduler``."""
    results: dict = {}
    with _bar(len(jobs), progress) as bar:
        if scheduler:
            _run_dask(jobs, scheduler, bar, results)
        elif n_workers <= 1:
            for i, job in enumerate(jobs):
                results[i] = run_job(job)
                _tick(bar, results)
        else:
            _run_local(jobs, n_workers, bar, results)
    return [results[i] for i in range(len(jobs))]


def _load_avg() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def code_version() -> str | None:
    """``git describe --always --dirty`` of the package's repository (None outside a checkout)."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def saved_result(job: Job) -> dict | None:
    """The ``result.json`` an earlier run of ``job`` left in its folder, if it is this job's."""
    path = Path(job.out_dir) / "result.json"
    try:
        r = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return r if r.get("job") == json.loads(json.dumps(dataclasses.asdict(job))) else None


def run_benchmark(cfg: BenchmarkConfig, n_workers: int = 2, scheduler: str | None = None,
                  progress: bool = True, plots: bool = True, command: str | None = None,
                  resume: bool = False, collect_only: bool = False) -> dict:
    """Plan, execute, write ``results.json``, ``tables.md`` and the plots; returns paths and tables.

    ``resume``: reuse the results earlier runs left in the job folders, run only the others.
    ``collect_only``: run nothing; jobs without a saved result are reported as not run.
    """
    from gtsam_rsvio.evaluation.tables import all_tables

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(cfg)
    t0 = time.perf_counter()
    load0 = _load_avg()
    saved = [saved_result(j) if (resume or collect_only) else None for j in jobs]
    todo = [j for j, r in zip(jobs, saved) if r is None]
    if collect_only:
        fresh = [_failed(j, "not run") for j in todo]
    else:
        fresh = execute(todo, n_workers, scheduler, progress)
    it = iter(fresh)
    results = [r if r is not None else next(it) for r in saved]
    wall = time.perf_counter() - t0
    meta = {"config": dataclasses.asdict(cfg), "workers": n_workers, "scheduler": scheduler,
            "wall_s": wall, "command": command, "cpu_count": os.cpu_count(), "code": code_version(),
            "reused": sum(r is not None for r in saved), "load_avg": [load0, _load_avg()]}
    (out / "results.json").write_text(json.dumps({"meta": meta, "results": results}))
    text = all_tables(results, meta)
    (out / "tables.md").write_text(text)
    written = []
    if plots:
        from gtsam_rsvio.evaluation.plots import write_plots

        written = write_plots(results, out)
    return {"tables": text, "results": results, "plots": written, "wall_s": wall, "out_dir": str(out)}
