"""Numeric option types checked at parse time, so a bad value is refused by click naming the option.

click's ``FloatRange`` lets ``nan`` through (every comparison with nan is false) and ``inf`` too;
:class:`FiniteFloat` refuses both and holds the lower bound. ``POSITIVE_S`` etc. are the shared
instances the commands use.
"""

from __future__ import annotations

import math

import click


class FiniteFloat(click.ParamType):
    """A finite float, optionally ``> lower`` (``strict``) or ``>= lower``."""

    name = "float"

    def __init__(self, lower: float | None = None, strict: bool = False):
        self.lower = lower
        self.strict = strict

    def convert(self, value, param, ctx):
        if isinstance(value, float) and math.isfinite(value) and self._in_range(value):
            return value
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x):
            self.fail(f"{value!r} is not finite", param, ctx)
        if not self._in_range(x):
            self.fail(f"{value!r} must be {'>' if self.strict else '>='} {self.lower:g}", param, ctx)
        return x

    def _in_range(self, x: float) -> bool:
        if self.lower is None:
            return True
        return x > self.lower if self.strict else x >= self.lower


class KnotSpacing(click.ParamType):
    """The knot spacing: seconds ``> 0``, or ``auto`` (measured from the IMU; returned as the
    string, since the option's None means "not given": the config file's value stays), parsed
    as a config file's (:func:`~gtsam_rsvio.estimator.knot_spacing.parse_knot_spacing`)."""

    name = "float|auto"

    def convert(self, value, param, ctx):
        from gtsam_rsvio.errors import ConfigError
        from gtsam_rsvio.estimator.knot_spacing import parse_knot_spacing

        try:
            x = parse_knot_spacing(value, "the knot spacing")
        except ConfigError as err:
            self.fail(str(err), param, ctx)
        return "auto" if x is None else x


POSITIVE = FiniteFloat(0.0, strict=True)          # seconds, spacings, durations
KNOT_SPACING = KnotSpacing()                      # seconds, or auto: measured from the IMU (None)
NON_NEGATIVE = FiniteFloat(0.0)                   # line delays (0: global shutter start)
FINITE = FiniteFloat()
POSITIVE_INT = click.IntRange(min=1)              # frame counts, runs, jobs
