"""The ``gtsam-rsvio`` command line: a thin layer over the library.

Only this module turns exceptions into exit codes: a :class:`RsvioError` prints one line and
exits 1 (the traceback with ``--debug``); so does an ``OSError`` about a file the library did not
name itself (the file and the system's reason); a run stopped by SIGINT / SIGTERM
(:class:`~gtsam_rsvio.errors.Interrupted`, after it wrote what it held) exits 130 / 143, a
Ctrl-C anywhere else 130. Heavy imports happen inside the commands.
"""

from __future__ import annotations

import logging
import sys

import click

from gtsam_rsvio import __version__
from gtsam_rsvio.commands._types import POSITIVE
from gtsam_rsvio.errors import Interrupted, RsvioError

log = logging.getLogger("gtsam_rsvio")


def _one_line(err: BaseException) -> str:
    """An OSError as ``<file>: <reason>``; anything else as its message."""
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    return str(err)


class _Group(click.Group):
    """Maps package errors to one-line messages and exit code 1, signals to 128 + signum."""

    def invoke(self, ctx):
        debug = bool(ctx.obj and ctx.obj.get("debug"))
        try:
            return super().invoke(ctx)
        except Interrupted as stop:
            click.echo(f"gtsam-rsvio: {stop}; the outputs so far are written", err=True)
            sys.exit(stop.exit_code)
        except KeyboardInterrupt:
            click.echo("gtsam-rsvio: interrupted", err=True)
            sys.exit(130)
        except (RsvioError, OSError) as err:
            if debug or (isinstance(err, OSError) and err.filename is None):
                raise
            click.echo(f"gtsam-rsvio: error: {_one_line(err)}", err=True)
            sys.exit(1)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="gtsam-rsvio")
@click.option("--debug", is_flag=True, help="Show tracebacks and debug logging.")
@click.option("-v", "--verbose", is_flag=True, help="Info-level logging.")
@click.pass_context
def main(ctx, debug: bool, verbose: bool):
    """Ctrl-VIO: continuous-time visual-inertial odometry for rolling-shutter cameras."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    level = logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


@main.command()
@click.option("--out", type=click.Path(file_okay=False), default="out/demo", show_default=True,
              help="Output folder.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--profile", default="medium-1", show_default=True, help="Simulated motion profile.")
@click.option("--duration", type=POSITIVE, default=10.0, show_default=True, help="Seconds of simulated data.")
def demo(out: str, seed: int, profile: str, duration: float):
    """Run the main job on an embedded simulated sequence (no download)."""
    from gtsam_rsvio.demo import run_demo

    summary = run_demo(out, seed=seed, profile=profile, duration_s=duration,
                       announce=lambda text: click.echo(text, err=True))
    for line in summary:
        click.echo(line)


# Commands of the other packages live in gtsam_rsvio/commands/<name>.py (heavy imports inside
# the command functions) and are registered here, one line each.
from gtsam_rsvio.commands.benchmark import benchmark  # noqa: E402
from gtsam_rsvio.commands.diagnose import diagnose  # noqa: E402
from gtsam_rsvio.commands.evaluate import evaluate  # noqa: E402
from gtsam_rsvio.commands.readout import readout  # noqa: E402
from gtsam_rsvio.commands.run import run  # noqa: E402
from gtsam_rsvio.commands.simulate import simulate_command  # noqa: E402

for _command in (simulate_command, run, evaluate, benchmark, diagnose, readout):
    main.add_command(_command)


if __name__ == "__main__":  # pragma: no cover
    main()
