"""The embedded default job behind ``gtsam-rsvio demo`` (no download needed).

Simulates a rolling-shutter visual-inertial sequence (profile ``medium-1`` by default: a
handheld loop through a room, 20 Hz camera with a 29.47 us line delay, 200 Hz IMU, feature
tracks), runs Ctrl-VIO on it with the line delay started at 0, and reports the APE of the
keyframe poses (SE(3) alignment, evo) and the calibrated line delay against the truth. The run
folder holds the usual outputs (``keyframes.tum``, ``frames.tum``, ``line_delay.csv``, ...).
"""

from __future__ import annotations

from pathlib import Path

from gtsam_rsvio.errors import InputError


def run_demo(out_dir: str, seed: int = 0, profile: str = "medium-1", duration_s: float = 10.0,
             announce=None) -> list[str]:
    """The demo's report lines. ``announce(text)`` is told when numba starts compiling kernels
    (the first run after an install); the report then says how long that took."""
    from gtsam_rsvio.compilation import realtime_text, warm_kernels, watch_compilation
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.outputs import write_tum
    from gtsam_rsvio.estimator.runner import run_sequence
    from gtsam_rsvio.evaluation.ape import evaluate_run
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create the output folder: {err.strerror}", out) from err
    with watch_compilation(announce) as compiling:
        warm_kernels(compiling)
        sim = simulate(SimConfig(profile=profile, duration_s=duration_s, seed=seed))
        seq = sim.sequence
        # the demo replaces its own earlier run (prepare_run_dir refuses a folder that holds no run)
        summary = run_sequence(seq, EstimatorConfig(), out,
                               progress=True, overwrite=True)
    gt_path = out / "groundtruth.tum"
    gt = seq.groundtruth
    write_tum(gt_path, gt.t_ns, gt.p_W_B, gt.q_W_B_wxyz)
    ape = evaluate_run(out, gt_path, "se3")
    ld = summary["line_delay_final_s"]
    lines = [
        f"simulated {profile}: {duration_s:.0f} s, {len(seq.features)} frames, true line delay "
        f"{sim.line_delay_true_s * 1e6:.2f} us",
        f"Ctrl-VIO: {summary['frames']} frames, {summary['keyframes']} keyframes, {realtime_text(summary)}",
        f"keyframe APE (se3): rmse {ape['rmse_m'] * 100:.2f} cm over {ape['n_poses']} poses",
        f"line delay: {'-' if ld is None else f'{ld * 1e6:.2f} us'} (started at 0)",
        f"outputs in {out}",
    ]
    if compiling.report():
        lines.insert(0, compiling.report())
    return lines
