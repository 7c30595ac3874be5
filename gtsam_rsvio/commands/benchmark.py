"""``gtsam-rsvio benchmark``: the paper's comparison (Tables I-V, Figures 3-6) in parallel jobs."""

from __future__ import annotations

import shlex
import sys

import click

from gtsam_rsvio.commands._types import POSITIVE, POSITIVE_INT
from gtsam_rsvio.errors import ConfigError


def parse_inits_us(text: str | None) -> tuple:
    """``"0:55:5"`` (start:stop:step, stop included) or ``"0,10,30"`` -> initial values in us."""
    if not text:
        return ()
    try:
        if ":" in text:
            a, b, c = (float(x) for x in text.split(":"))
            if c <= 0 or b < a:
                raise ValueError
            n = int(round((b - a) / c))
            return tuple(round(a + k * c, 9) for k in range(n + 1) if a + k * c <= b + 1e-9)
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"--line-delay-inits takes start:stop:step or a comma list (us), not {text!r}") from None


def parse_knots(items) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
            if not sep or out[name.strip()] <= 0:
                raise ValueError
        except ValueError:
            raise ConfigError(f"--knot-spacing takes SEQUENCE=SECONDS, not {item!r}") from None
    return out


def _csv(text: str) -> tuple:
    return tuple(x.strip() for x in text.split(",") if x.strip() and x.strip().lower() != "none")


@click.command()
@click.option("--out", "out_dir", default="out/benchmark", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: tables.md, results.json, plots, runs/.")
@click.option("--profiles", default="fast-1,medium-1,slow-1,fast-2,medium-2,slow-2", show_default=True,
              help="Simulated profiles, comma-separated ('none' for datasets only).")
@click.option("--duration", "duration_s", type=POSITIVE, default=60.0, show_default=True,
              help="Seconds of simulated data per profile.")
@click.option("--dataset", "datasets", multiple=True, type=click.Path(exists=True),
              help="A dataset sequence (TUM-RSVI dataset-seqN, SenseTime A0..A7, WHU-RSVI ...); repeatable.")
@click.option("--dataset-config", default=None, help="Config for the datasets (default: by layout).")
@click.option("--methods", default="gs,rs-constvel,ctrl-vio,ctrl-vio-margimu", show_default=True)
@click.option("--runs", type=POSITIVE_INT, default=1, show_default=True, help="Runs per sequence (paper: 6).")
@click.option("--seed", type=int, default=0, show_default=True, help="Run r simulates with seed + r.")
@click.option("--jobs", "n_jobs", type=POSITIVE_INT, default=2, show_default=True, help="Local worker processes.")
@click.option("--scheduler", default=None,
              help="Address of an existing Dask distributed scheduler (e.g. tcp://host:8786) instead of local processes.")
@click.option("--knot-spacing", "knots", multiple=True,
              help="SEQUENCE=SECONDS knot spacing (default: the dataset config's, else measured from the IMU).")
@click.option("--line-delay-inits", default=None,
              help="Convergence study: initial line delays in us, start:stop:step (e.g. 0:55:5) or a list.")
@click.option("--line-delay-sequence", default=None, help="Its sequence (default: the first).")
@click.option("--line-delay-duration", type=POSITIVE, default=None, help="Its simulated length (default: --duration).")
@click.option("--align", type=click.Choice(["se3", "posyaw", "sim3"]), default="se3", show_default=True)
@click.option("--no-plots", is_flag=True)
@click.option("--no-progress", is_flag=True)
@click.option("--resume", is_flag=True, help="Reuse the results earlier runs left in --out; run the rest.")
@click.option("--collect-only", is_flag=True,
              help="Run nothing: tables from the results left in --out (missing jobs shown as not run).")
@click.option("--from-results", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Only rebuild tables and plots from a results.json.")
def benchmark(out_dir, profiles, duration_s, datasets, dataset_config, methods, runs, seed, n_jobs, scheduler,
              knots, line_delay_inits, line_delay_sequence, line_delay_duration, align, no_plots, no_progress,
              resume, collect_only, from_results):
    """Run GS, RS constant velocity, Ctrl-VIO and Ctrl-VIO-margIMU over sequences x runs in parallel;
    print Tables I/II/V (and III/IV for datasets) with the paper's figures beside; write PNG plots."""
    from pathlib import Path

    if from_results:
        import json

        from gtsam_rsvio.evaluation.plots import write_plots
        from gtsam_rsvio.evaluation.tables import all_tables

        d = json.loads(Path(from_results).read_text())
        text = all_tables(d["results"], d.get("meta"))
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "tables.md").write_text(text)
        if not no_plots:
            write_plots(d["results"], out_dir)
        click.echo(text)
        return
    from gtsam_rsvio.evaluation.benchmark import BenchmarkConfig, run_benchmark

    cfg = BenchmarkConfig(out_dir=out_dir, profiles=_csv(profiles), duration_s=duration_s, datasets=tuple(datasets),
                          dataset_config=dataset_config, methods=_csv(methods), runs=runs, seed=seed,
                          knot_dt_s=parse_knots(knots), line_delay_inits_us=parse_inits_us(line_delay_inits),
                          line_delay_sequence=line_delay_sequence, line_delay_duration_s=line_delay_duration,
                          align=align)
    prog = "gtsam-rsvio" if Path(sys.argv[0]).name == "gtsam-rsvio" else f"python {sys.argv[0]}"
    command = " ".join([prog] + [shlex.quote(a) for a in sys.argv[1:]])
    r = run_benchmark(cfg, n_workers=n_jobs, scheduler=scheduler, progress=not no_progress, plots=not no_plots,
                      command=command, resume=resume, collect_only=collect_only)
    click.echo(r["tables"])
    click.echo(f"tables, results.json and {len(r['plots'])} plot(s) in {r['out_dir']}")
