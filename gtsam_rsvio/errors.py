"""The package's one exception root.

Library code raises a subclass of :class:`RsvioError`; only the CLI turns it into an exit
code and a one-line message. Errors about input data name the file and the line.
"""

from __future__ import annotations

from pathlib import Path


class RsvioError(Exception):
    """Root of every exception this package raises on purpose."""


class InputError(RsvioError):
    """Bad input data: a missing file, a malformed line, unsorted times, NaN, a gap.

    The message always names the file (and the 1-based line when there is one).
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = self.path if line is None else f"{self.path}:{line}"
            where += ": "
        super().__init__(where + message)


class OutputError(RsvioError):
    """An output file that cannot be written (read-only folder, full disk, a non-empty ``--out``).

    The message names the file: ``<path>: cannot write (No space left on device)``.
    """

    def __init__(self, message: str, path: str | Path):
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")


class Interrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM after it wrote what it held.

    A ``KeyboardInterrupt`` (not an :class:`RsvioError`), so that ``except Exception`` does not
    swallow it; the CLI exits with the shell's code for the signal, ``128 + signum`` (SIGINT 130,
    SIGTERM 143).
    """

    def __init__(self, signum: int):
        import signal

        self.signum = int(signum)
        self.signal_name = signal.Signals(self.signum).name
        self.exit_code = 128 + self.signum
        super().__init__(f"interrupted by {self.signal_name}")


class ConfigError(RsvioError):
    """An invalid configuration value (names the field and the value)."""


class SplineRangeError(RsvioError, ValueError):
    """A time outside the interval on which the spline is defined."""


class FactorShapeError(RsvioError):
    """A CustomFactor callback returned arrays of the wrong shape (would crash gtsam)."""


class EstimationError(RsvioError):
    """The estimator failed (initialization impossible, divergence that recovery could not fix)."""
