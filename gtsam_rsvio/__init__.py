"""gtsam_rsvio: Ctrl-VIO (Lang, Lv et al., RA-L 2022) as a GTSAM factor-graph plugin.

Packages, with one-way imports (a package imports only those above it):

- ``errors``, ``keys``, ``timeutil``: the exception root, gtsam key names, int64-ns time.
- ``trajectory``: the split SO(3) x R^3 uniform cumulative cubic B-spline (paper eq. 1-5, 8).
- ``camera``: camera models (pinhole radial-tangential, equidistant / Kannala-Brandt, none).
- ``factors``: rolling-shutter visual, spline IMU, bias walk and preintegration factors.
- ``rotations``, ``sensors``: the quaternion conversion; IMU noise and the sensor data types.
- ``frontend``, then ``datasets``, ``simulation``, ``estimator``, ``evaluation``, ``diagnose``,
  ``commands``: each built on the above (the full order: ``tests/test_import_layers.py``).
"""

import os

# The estimator's linear algebra is dense but small (a few hundred columns): multi-threaded BLAS
# gains nothing there and spins a second core (measured, fast-1 10 s: 10.7 s wall either way,
# 21.3 s CPU with OpenBLAS threads, 10.6 s with one), which halves the throughput of parallel
# benchmark jobs. One BLAS thread unless the user chose otherwise; effective when gtsam_rsvio
# is imported before numpy (the CLI and the benchmark workers do).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def numba_cache_dir() -> str:
    """Where this package's compiled numba kernels (``cache=True``) are kept: the user's
    ``NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/gtsam_rsvio/numba`` (default
    ``~/.cache/gtsam_rsvio/numba``). Never inside the installed package: numba's default writes
    ``__pycache__/*.nbi|nbc`` beside the sources, and in site-packages those files outlive an
    uninstall, leave a namespace package behind and break ``import gtsam_rsvio`` (issue 14)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "gtsam_rsvio", "numba")


def _user_id() -> str:
    return str(os.getuid()) if hasattr(os, "getuid") else "user"


def _writable_dir(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK)


def _use_numba_cache_dir() -> None:
    """numba reads ``NUMBA_CACHE_DIR`` once, when ``numba.core.config`` is imported: set the
    variable for a numba imported later, and numba's config for one imported already (the
    kernels' cache locators read ``config.CACHE_DIR`` when they are first compiled). A default
    folder that cannot be written (a read-only home) becomes ``<tmp>/gtsam_rsvio-numba-<uid>``:
    numba would otherwise fall back to the package's own ``__pycache__``."""
    import sys

    path = numba_cache_dir()
    if not os.environ.get("NUMBA_CACHE_DIR") and not _writable_dir(path):
        import tempfile

        path = os.path.join(tempfile.gettempdir(), f"gtsam_rsvio-numba-{_user_id()}")
    os.environ["NUMBA_CACHE_DIR"] = path
    config = sys.modules.get("numba.core.config")
    if config is not None and not config.CACHE_DIR:
        config.CACHE_DIR = path


_use_numba_cache_dir()

__version__ = "0.1.0"

from gtsam_rsvio.errors import RsvioError  # noqa: E402,F401
