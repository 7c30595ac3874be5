"""``gtsam-rsvio diagnose DATASET --out DIR``: test the estimator's residuals for unmodelled effects."""

from __future__ import annotations

import click

from gtsam_rsvio.commands._calibration_options import calibration_options
from gtsam_rsvio.commands._types import POSITIVE
from gtsam_rsvio.configs import config_names
from gtsam_rsvio.datasets.detect import FORMATS


@click.command()
@click.argument("dataset")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--config", "config_path", default=None,
              help=f"Dataset config: a path or the name of a shipped one ({', '.join(config_names())}).")
@click.option("--format", "fmt", type=click.Choice(("auto",) + FORMATS), default="auto", show_default=True,
              help="Dataset layout; auto detects it.")
@calibration_options
@click.option("--max-seconds", type=POSITIVE, default=10.0, show_default=True,
              help="Seconds of data to use (the estimator plus the batch refinement take about 2x this).")
@click.option("--reference", type=click.Choice(["estimator", "groundtruth"]), default="estimator", show_default=True,
              help="Trajectory the residuals are taken on: Ctrl-VIO's, or the dataset's ground truth (oracle).")
@click.option("--no-rerun", is_flag=True, help="Do not re-run with the effect found added to the model.")
@click.option("--joint", is_flag=True,
              help="Also refine every calibration-like parameter jointly (offset, line delay, intrinsics, "
                   "distortion, IMU sensor matrices, gyro g-sensitivity) with their covariance, and report "
                   "which are not separable on this motion (report section 'joint').")
def diagnose(dataset, out_dir, config_path, fmt, camchain, imu_yaml, camera, max_seconds, reference, no_rerun, joint):
    """Run the estimator on DATASET (a folder, or 'eqvio' for the gtsam wheel's EuRoC V1_01 30 s),
    test the residuals for a catalogue of unmodelled effects, name the effect found (or none),
    add it to the model, re-run and report the gain: report.md and report.json in --out."""
    from gtsam_rsvio.diagnose.run import DiagnoseConfig, diagnose_sequence, write_report
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict

    cfg_obj = None
    if dataset == "eqvio":
        from gtsam_rsvio.datasets.eqvio import load_eqvio

        seq = load_eqvio()
    else:
        from gtsam_rsvio.datasets.detect import load_sequence

        if config_path is not None:
            from gtsam_rsvio.datasets.config import load_config

            cfg_obj = load_config(config_path)
        seq = load_sequence(dataset, fmt, cfg_obj, camchain=camchain, imu_yaml=imu_yaml, camera=camera)
    if seq.features is None:
        from gtsam_rsvio.frontend.tracker import with_tracks

        with_tracks(seq, cfg_obj.frontend if cfg_obj else None, gyro_prediction=True)
    focal = None if seq.calibration is None else 0.5 * (seq.calibration.camera.fx + seq.calibration.camera.fy)
    est_cfg = estimator_config_from_dict(cfg_obj.estimator if cfg_obj else None,
                                         EstimatorConfig(estimate_time_offset=False, calibrate_time_offset=False,
                                                         imu_noise_policy="given"), focal)
    cfg = DiagnoseConfig(reference=reference, max_seconds=max_seconds, rerun=not no_rerun, joint=joint)
    report = diagnose_sequence(seq, cfg, est_cfg)
    pj, pm = write_report(report, out_dir)
    if joint:
        ns = report["joint"]["not_separable"]
        imp = report["joint"]["implausible"]
        click.echo(f"joint: {len(report['joint']['parameters'])} parameters, not separable on this motion: "
                   f"{', '.join(ns) if ns else 'none'}; implausible: {', '.join(imp) if imp else 'none'}")
    click.echo(f"found: {report['found']}; {pm} and {pj}")
