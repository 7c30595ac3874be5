"""``gtsam-rsvio evaluate RUN_DIR --gt PATH``: APE of a run against ground truth (evo)."""

from __future__ import annotations

import click


@click.command()
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--gt", "gt_path", required=True, type=click.Path(),
              help="Ground truth: TUM file, EuRoC/ASL or ZJU csv, or a dataset folder.")
@click.option("--align", type=click.Choice(["se3", "posyaw", "sim3"]), default="se3", show_default=True)
@click.option("--which", type=click.Choice(["keyframes", "frames"]), default="keyframes", show_default=True)
def evaluate(run_dir: str, gt_path: str, align: str, which: str):
    """APE RMSE, mean, median and max of RUN_DIR/<which>.tum; writes RUN_DIR/ape.json."""
    from gtsam_rsvio.evaluation.ape import evaluate_run

    r = evaluate_run(run_dir, gt_path, align, which)
    click.echo(f"APE ({r['align']}, {r['n_poses']} poses): rmse {r['rmse_m']:.4f} m, mean {r['mean_m']:.4f} m, "
               f"median {r['median_m']:.4f} m, max {r['max_m']:.4f} m")
    for seg in r.get("segments", []):
        rmse = "-" if seg["rmse_m"] is None else f"{seg['rmse_m']:.4f} m"
        click.echo(f"  segment {seg['segment']} aligned on its own ({seg['n_poses']} poses): rmse {rmse}")
