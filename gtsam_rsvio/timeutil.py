"""Time conventions: files and public APIs hold absolute time as int64 nanoseconds.

Inside the estimator, time is float64 seconds relative to an origin ``t0_ns`` chosen once
per run. These two functions are the only place where the conversion happens.
"""

from __future__ import annotations

import numpy as np

NS_PER_S = 1_000_000_000


def to_rel_s(t_ns, t0_ns: int):
    """Absolute int64 ns -> float64 seconds since ``t0_ns`` (exact difference, then scale)."""
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)).astype(np.float64) / NS_PER_S


def to_abs_ns(t_rel_s, t0_ns: int):
    """Float64 seconds since ``t0_ns`` -> absolute int64 ns (rounded to the nearest ns)."""
    return np.int64(t0_ns) + np.rint(np.asarray(t_rel_s, dtype=np.float64) * NS_PER_S).astype(np.int64)
