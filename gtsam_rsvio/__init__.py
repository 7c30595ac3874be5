"""gtsam_rsvio: Ctrl-VIO (Lang, Lv et al., RA-L 2022) as a GTSAM factor-graph plugin.

Packages, with one-way imports (a package imports only those above it):

- ``errors``, ``keys``, ``timeutil``: the exception root, gtsam key names, int64-ns time.
- ``trajectory``: the split SO(3) x R^3 uniform cumulative cubic B-spline (paper eq. 1-5, 8).
- ``camera``: camera models (pinhole radial-tangential, equidistant / Kannala-Brandt, none).
- ``factors``: rolling-shutter visual, spline IMU, bias walk and preintegration factors.
- ``datasets``, ``frontend``, ``simulation``, ``estimator``, ``evaluation``: built on the above.
"""

import os

# The estimator's linear algebra is dense but small (a few hundred columns): multi-threaded BLAS
# gains nothing there and spins a second core (measured, fast-1 10 s: 10.7 s wall either way,
# 21.3 s CPU with OpenBLAS threads, 10.6 s with one), which halves the throughput of parallel
# benchmark jobs. One BLAS thread unless the user chose otherwise; effective when gtsam_rsvio
# is imported before numpy (the CLI and the benchmark workers do).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

from gtsam_rsvio.errors import RsvioError  # noqa: E402,F401
