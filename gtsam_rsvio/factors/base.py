"""Shared plumbing for the factor builders: spline layout, noise, robust kernels, shape checks.

Every factor of :mod:`gtsam_rsvio.factors` is a ``gtsam.CustomFactor`` whose callback is a
module-level function bound with :func:`functools.partial` (bound methods leak, see the facts
note). :func:`make_factor` is the single place where such factors are created; with
``validate=True`` (or the environment variable ``GTSAM_RSVIO_VALIDATE=1``) the callback runs
inside :class:`ShapeCheckedCallback`, which turns every crash mode of the facts note (wrong
number of rows, unassigned block, 1-D block, wrong columns, non-finite values, an error
vector whose length differs from the noise model) into a :class:`FactorShapeError`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Callable, Sequence

import gtsam
import numpy as np

from gtsam_rsvio.errors import ConfigError, FactorShapeError, SplineRangeError
from gtsam_rsvio.keys import key_name
from gtsam_rsvio.trajectory.knots import KnotLayout  # noqa: F401 (re-exported: factors.KnotLayout)
from gtsam_rsvio.trajectory.spline import SplineLayout  # noqa: F401 (re-exported: factors.SplineLayout)


class FactorSupportError(SplineRangeError):
    """Measurement times outside the control points a factor can use.

    Raised when a factor is built (IMU samples spanning segments, a time before the first
    knot) and by :meth:`VisualBatch.linearize <gtsam_rsvio.factors.visual_batch.VisualBatch.linearize>`
    when a row time leaves the window's control points. Never raised while a gtsam optimizer
    evaluates a factor: the visual CustomFactors clamp the line delay and time offset to the
    range they were built for and add a penalty instead (``visual`` module docstring), because
    an exception inside ``ISAM2.update`` or a smoother's ``update`` leaves it unusable.
    """


@dataclass(frozen=True)
class RobustKernel:
    """An M-estimator on the whitened residual norm: ``kind`` 'huber' or 'cauchy', ``k`` its
    threshold in sigmas (gtsam's convention: Huber loss x^2/2 below k, k|x| - k^2/2 above;
    Cauchy loss k^2/2 log(1 + x^2/k^2))."""

    kind: str
    k: float

    def __post_init__(self):
        if self.kind not in ("huber", "cauchy"):
            raise ConfigError(f"RobustKernel.kind must be 'huber' or 'cauchy', got {self.kind!r}")
        if not (self.k > 0 and math.isfinite(self.k)):
            raise ConfigError(f"RobustKernel.k must be positive and finite, got {self.k!r}")

    @property
    def code(self) -> int:
        return 1 if self.kind == "huber" else 2

    def gtsam(self, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        """``base`` wrapped in the equivalent gtsam robust noise model."""
        if self.kind == "huber":
            est = gtsam.noiseModel.mEstimator.Huber.Create(self.k)
        else:
            est = gtsam.noiseModel.mEstimator.Cauchy.Create(self.k)
        return gtsam.noiseModel.Robust.Create(est, base)


def noise_model(sigma: float | Sequence[float], dim: int, robust: RobustKernel | None = None):
    """Isotropic (scalar sigma) or diagonal noise of ``dim`` rows, optionally robust."""
    sig = np.atleast_1d(np.asarray(sigma, dtype=np.float64))
    if not (np.isfinite(sig).all() and (sig > 0).all()):
        raise ConfigError(f"noise sigmas must be positive and finite, got {sig!r}")
    if sig.size == 1:
        base = gtsam.noiseModel.Isotropic.Sigma(dim, float(sig[0]))
    elif sig.size == dim:
        base = gtsam.noiseModel.Diagonal.Sigmas(sig)
    else:
        raise ConfigError(f"{sig.size} sigmas given for a {dim}-row noise model")
    return base if robust is None else robust.gtsam(base)


# ---- shape-validating wrapper ------------------------------------------------------------------

def validation_enabled(validate: bool | None) -> bool:
    if validate is not None:
        return bool(validate)
    return os.environ.get("GTSAM_RSVIO_VALIDATE", "") not in ("", "0")


class ShapeCheckedCallback:
    """Wraps a CustomFactor callback; shape errors become :class:`FactorShapeError`.

    ``dims[i]`` is the tangent dimension of key i, ``rows`` the expected error length. The
    wrapped callback writes into a Python list first; only checked blocks reach gtsam, so a
    wrong block can never crash the interpreter. A callable object (not a bound method of a
    CustomFactor subclass), so factors holding it are freed.
    """

    def __init__(self, fn: Callable, dims: Sequence[int], rows: int, name: str):
        self.fn = fn
        self.dims = tuple(int(d) for d in dims)
        self.rows = int(rows)
        self.name = name

    def __call__(self, this, values, H):
        keys = this.keys()
        if len(keys) != len(self.dims):
            raise FactorShapeError(f"{self.name}: factor has {len(keys)} keys, expected {len(self.dims)}")
        blocks = None if H is None else [None] * len(keys)
        e = self.fn(this, values, blocks)
        if isinstance(e, tuple):
            raise FactorShapeError(f"{self.name}: callback returned a tuple; return the error only")
        e = np.asarray(e)
        if e.ndim != 1 or e.shape[0] != self.rows:
            raise FactorShapeError(f"{self.name}: error has shape {e.shape}, expected ({self.rows},)")
        if not np.isfinite(e).all():
            raise FactorShapeError(f"{self.name}: error is not finite: {e}")
        if H is not None:
            for i, (k, d) in enumerate(zip(keys, self.dims)):
                J = blocks[i]
                where = f"{self.name}: H[{i}] (key {key_name(k)})"
                if J is None:
                    raise FactorShapeError(f"{where} was not assigned")
                J = np.asarray(J)
                if J.ndim != 2:
                    raise FactorShapeError(f"{where} is {J.ndim}-D with shape {J.shape}; must be 2-D")
                if J.shape != (self.rows, d):
                    raise FactorShapeError(f"{where} has shape {J.shape}, expected ({self.rows}, {d})")
                if J.dtype != np.float64:
                    raise FactorShapeError(f"{where} has dtype {J.dtype}, expected float64")
                if not np.isfinite(J).all():
                    raise FactorShapeError(f"{where} is not finite")
                H[i] = J
        return e


def make_factor(noise, keys: Sequence[int], fn: Callable, dims: Sequence[int],
                name: str, validate: bool | None = None) -> gtsam.CustomFactor:
    """The one constructor of this package's CustomFactors (optionally shape-checked)."""
    keys = [int(k) for k in keys]
    if len(set(keys)) != len(keys):
        raise FactorShapeError(f"{name}: duplicate keys {[key_name(k) for k in keys]}")
    if len(dims) != len(keys):
        raise FactorShapeError(f"{name}: {len(dims)} dims for {len(keys)} keys")
    if validation_enabled(validate):
        fn = ShapeCheckedCallback(fn, dims, noise.dim(), name)
    return gtsam.CustomFactor(noise, keys, fn)
