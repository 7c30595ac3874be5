"""``gtsam-rsvio run DATASET --out DIR``: Ctrl-VIO (or a comparison method) over a sequence."""

from __future__ import annotations

import click

from gtsam_rsvio.commands._types import FINITE, KNOT_SPACING, NON_NEGATIVE, POSITIVE_INT
from gtsam_rsvio.configs import config_names
from gtsam_rsvio.commands._calibration_options import calibration_options
from gtsam_rsvio.datasets.detect import FORMATS
from gtsam_rsvio.estimator.methods import METHODS


@click.command()
@click.argument("dataset", type=click.Path(exists=True))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--config", "config_path", default=None,
              help=f"Dataset config: a path or the name of a shipped one ({', '.join(config_names())}).")
@click.option("--format", "fmt", type=click.Choice(("auto",) + FORMATS), default="auto", show_default=True,
              help="Dataset layout; auto detects it.")
@calibration_options
@click.option("--method", type=click.Choice(METHODS), default="ctrl-vio", show_default=True)
@click.option("--backend", type=click.Choice(("dense", "gtsam")), default=None,
              help="Who solves and marginalizes the window: our dense LM (dense, the default) or gtsam's "
                   "BatchFixedLagSmoother (gtsam).")
@click.option("--knot-spacing-s", type=KNOT_SPACING, default=None,
              help="The spline knot spacing (> 0), or auto: the coarsest that holds the IMU's motion (the default).")
@click.option("--knot-policy", type=click.Choice(("uniform", "adaptive")), default=None,
              help="uniform: every knot at the knot spacing (the default); adaptive: each new knot spaced by "
                   "the motion the IMU shows as the window extends (the spacing starts at --knot-spacing-s).")
@click.option("--line-delay-init-us", type=NON_NEGATIVE, default=None, help="Override the initial line delay (>= 0).")
@click.option("--time-offset", "time_offset_mode", type=click.Choice(("estimate", "fixed")), default=None,
              help="Camera-IMU offset: searched from the data and refined online (estimate, the default), or the "
                   "calibration's plus --time-offset-init-ms held fixed (a hardware-synchronized clock).")
@click.option("--time-offset-init-ms", type=FINITE, default=None,
              help="Added to the calibration's camera-IMU offset (t_imu = t_cam + offset), ms.")
@click.option("--imu-noise", "imu_noise_policy", type=click.Choice(("measured", "given")), default=None,
              help="IMU white noise: measured from the data (the default) or the calibration's as given.")
@click.option("--max-frames", type=POSITIVE_INT, default=None, help="Stop after this many frames (>= 1).")
@click.option("--on-missing-image", type=click.Choice(("error", "skip")), default="error", show_default=True,
              help="A listed image file that is missing: an error, or skip the frame (counted in summary.json).")
@click.option("--overwrite", is_flag=True,
              help="Replace the earlier run in a non-empty --out (its files are removed first).")
@click.option("--pipeline/--no-pipeline", default=True, show_default=True,
              help="Track the next frame in a second process while the window solves this one "
                   "(the outputs are the same; --no-pipeline runs both on one thread, for debugging).")
@click.option("--realtime", is_flag=True,
              help="Take the frames at the camera's pace, give every window solve a deadline (two camera periods "
                   "after the frame arrives: fewer iterations when late, timing.csv says which) and drop the "
                   "frames that arrived while the window was busy (summary.json counts them).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def run(dataset, out_dir, config_path, fmt, camchain, imu_yaml, camera, method, backend, knot_spacing_s,
        knot_policy, line_delay_init_us, time_offset_mode, time_offset_init_ms, imu_noise_policy, max_frames, on_missing_image,
        overwrite, pipeline, realtime, no_progress):
    """Estimate the trajectory of DATASET; writes keyframes.tum, frames.tum, line_delay.csv,
    timing.csv, summary.json and the resolved configuration into --out (which must be empty or
    new unless --overwrite). Ctrl-C / SIGTERM write the window and the summary, then exit 130 /
    143; summary.json's status says how the run ended."""
    import dataclasses

    from gtsam_rsvio.compilation import realtime_text, warm_kernels, watch_compilation
    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import check_run_dir
    from gtsam_rsvio.estimator.runner import estimator_config_from_dict, run_sequence

    check_run_dir(out_dir, overwrite)   # refuse before the (possibly long) load
    cfg_obj = None
    if config_path is not None:
        from gtsam_rsvio.datasets.config import load_config

        cfg_obj = load_config(config_path)
    seq = load_sequence(dataset, fmt, cfg_obj, on_missing_image=on_missing_image, camchain=camchain,
                        imu_yaml=imu_yaml, camera=camera)
    focal = None if seq.calibration is None else 0.5 * (seq.calibration.camera.fx + seq.calibration.camera.fy)
    est_cfg = estimator_config_from_dict(cfg_obj.estimator if cfg_obj else None, EstimatorConfig(method=method),
                                         focal)
    over = {}
    if backend is not None:
        over["backend"] = backend
    if knot_spacing_s is not None:
        over["knot_dt_s"] = None if knot_spacing_s == "auto" else knot_spacing_s
    if knot_policy is not None:
        over["knot_policy"] = knot_policy
    if line_delay_init_us is not None:
        over["line_delay_init_s"] = line_delay_init_us * 1e-6
    if time_offset_mode is not None:
        over["calibrate_time_offset"] = over["estimate_time_offset"] = time_offset_mode == "estimate"
    if time_offset_init_ms is not None:
        over["time_offset_init_s"] = time_offset_init_ms * 1e-3
    if imu_noise_policy is not None:
        over["imu_noise_policy"] = imu_noise_policy
    est_cfg = dataclasses.replace(est_cfg, method=method, **over)
    with watch_compilation(announce=lambda text: click.echo(text, err=True)) as compiling:
        warm_kernels(compiling)
        s = run_sequence(seq, est_cfg, out_dir, progress=not no_progress, max_frames=max_frames,
                         frontend=cfg_obj.frontend if cfg_obj else None, overwrite=overwrite, pipeline=pipeline,
                         realtime=realtime)
    if compiling.report():
        click.echo(compiling.report(), err=True)
    ld, off = s["line_delay_final_s"], s["time_offset_final_s"]
    click.echo(f"{s['frames']} frames, {s['keyframes']} keyframes, {s['segments']} segment(s), {realtime_text(s)}; "
               f"line delay {'-' if ld is None else f'{ld * 1e6:.2f} us'}, camera-IMU offset "
               f"{'-' if off is None else f'{off * 1e3:.2f} ms'}; outputs in {out_dir}")
