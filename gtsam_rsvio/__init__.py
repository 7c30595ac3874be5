"""gtsam_rsvio: Ctrl-VIO (Lang, Lv et al., RA-L 2022) as a GTSAM factor-graph plugin.

Packages, with one-way imports (a package imports only those above it):

- ``errors``, ``keys``, ``timeutil``: the exception root, gtsam key names, int64-ns time.
- ``trajectory``: the split SO(3) x R^3 uniform cumulative cubic B-spline (paper eq. 1-5, 8).
- ``camera``: camera models (pinhole radial-tangential, equidistant / Kannala-Brandt, none).
- ``factors``: rolling-shutter visual, spline IMU, bias walk and preintegration factors.
- ``datasets``, ``frontend``, ``simulation``, ``estimator``, ``evaluation``: built on the above.
"""

__version__ = "0.1.0"

from gtsam_rsvio.errors import RsvioError  # noqa: E402,F401
