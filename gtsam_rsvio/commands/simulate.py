"""``gtsam-rsvio simulate PROFILE --out DIR``: write a simulated rolling-shutter VI sequence.

A thin layer over :func:`gtsam_rsvio.simulation.simulate` and
:func:`gtsam_rsvio.simulation.write_sequence`; every option maps to a field of
:class:`gtsam_rsvio.simulation.SimConfig`. Settings are layered: the dataclass defaults, then the
``--preset`` of ``--config`` (default: the shipped ``sim`` config, ``gtsam_rsvio/configs/sim.yaml``),
then the options.
"""

from __future__ import annotations

from pathlib import Path

import click

from gtsam_rsvio.commands._types import NON_NEGATIVE, POSITIVE
from gtsam_rsvio.configs import config_path


@click.command("simulate")
@click.argument("profile")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder (holds mav0/).")
@click.option("--duration", "duration_s", type=POSITIVE, default=None, help="Seconds of data [default 60].")
@click.option("--seed", type=int, default=None, help="Random seed [default 0].")
@click.option("--mode", type=str, default=None, help="features | images [default features].")
@click.option("--line-delay-us", type=NON_NEGATIVE, default=None, help="Configured line delay, us per row.")
@click.option("--effect", "effects", multiple=True, metavar="NAME=VALUE",
              help="Inject an effect (repeatable), e.g. time_offset=0.003; see gtsam_rsvio.simulation.config.")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), default=None,
              help="Simulator YAML (top-level keys are presets) [default: the shipped sim.yaml].")
@click.option("--preset", default="default", show_default=True, help="Preset of the config file (default, whu).")
@click.option("--fault", "faults", multiple=True, metavar="NAME=VALUE",
              help="Inject a fault (repeatable), e.g. imu_gap=8.0:0.5 (T:D s), no_features=T:D, black_images=T:D, "
                   "imu_spike=T:VALUE[:gx|gy|gz|ax|ay|az], rest=T:D[:RAMP]; see gtsam_rsvio.simulation.faults.")
@click.option("--overwrite", is_flag=True, help="Replace an existing mav0/ in --out.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def simulate_command(profile, out_dir, duration_s, seed, mode, line_delay_us, effects, config_file, preset,
                     overwrite, no_progress, faults=()):
    """Simulate PROFILE (fast-1, medium-1, slow-1, fast-2, medium-2, slow-2, mixed-1) into the EuRoC layout."""
    from dataclasses import replace

    from gtsam_rsvio.simulation import load_config, parse_effects, simulate, write_sequence

    path = Path(config_file) if config_file else config_path("sim")
    cfg = load_config(path, preset)
    over = {"profile": profile}
    if duration_s is not None:
        over["duration_s"] = duration_s
    if seed is not None:
        over["seed"] = seed
    if mode is not None:
        over["mode"] = mode
    cfg = replace(cfg, **over)
    if line_delay_us is not None:
        cfg = replace(cfg, camera=replace(cfg.camera, line_delay_us=line_delay_us))
    cfg = replace(cfg, effects=parse_effects(effects, cfg.effects)).validate()
    click.echo(f"simulating {cfg.profile}, {cfg.duration_s:g} s, {cfg.mode}, seed {cfg.seed}, "
               f"line delay {cfg.camera.line_delay_us:g} us, effects {cfg.effects.active() or 'none'}")
    if faults:
        from gtsam_rsvio.simulation.faults import parse_faults, simulate_with_faults

        parsed = parse_faults(faults)
        click.echo("faults: " + ", ".join(f.spec() for f in parsed))
        result = simulate_with_faults(cfg, parsed, progress=not no_progress)
    else:
        result = simulate(cfg, progress=not no_progress)
    out = write_sequence(result, out_dir, overwrite=overwrite, progress=not no_progress)
    t = result.truth
    click.echo(f"wrote {out}: {t['frames']} frames, {t['imu_samples']} IMU samples"
               + (f", {t['observations']} observations of {t['landmarks']} landmarks" if cfg.mode == "features" else ""))
