"""The smoother's landmark-track factors: the public track factors in the smoother's keys.

:class:`~gtsam_rsvio.estimator.smoother_window.SmootherWindow` sends gtsam one factor per
landmark, built by :func:`track_factor`: the estimator's
:class:`~gtsam_rsvio.factors.visual_batch.VisualBatch` model (mode, spline layout, extrinsics,
sigma, robust kernel, line-delay and offset ranges) as the public factor of
:mod:`gtsam_rsvio.factors.visual` (``rs_track_factor``, ``gs_track_factor``, ``cv_track_factor``,
through :meth:`VisualBatch.factors`), on the keys of :data:`SMOOTHER_KEYS`. Nothing of the
factor's maths lives here; what is the smoother's own is its key scheme:

- inverse depths ``q<n>``, n a serial (a re-anchored or re-triangulated landmark re-enters under
  the same ``l<j>`` while its old inverse depth still waits in the smoother to be marginalized);
- the line delay ``D0`` in us/row and the time offset ``O0`` in ms
  (``line_delay_unit_s = 1e-6``, ``time_offset_unit_s = 1e-3``): the public factor converts
  inside, ``td_s = 1e-6 td_us``, ``d r / d td_us = 1e-6 d r / d td_s`` (and 1e-3 for the
  offset). In s/row the line delay's Hessian diagonal is about 1e12 (the issue 15 measurement)
  beside O(1e3-1e8) for rotations and positions: gtsam's LM damping ``lambda I`` never damps
  it, iSAM2's relinearization threshold never fires for it, and the Schur complements of a
  Cholesky elimination cancel in its column. In us/row it is O(1-10) on a window.

Feasibility inside gtsam's update (an exception raised in a factor during ``smoother.update``
leaves gtsam's smoothers unusable, issue 15) is the public factor's: a line delay or offset
outside the factor's range is clamped into the support of its keys and penalized
(``SUPPORT_PENALTY`` sigmas per row per 1 us/row or 1 ms beyond the range, added after the
robust kernel, with the penalty's gradient pointing back into the range); no evaluation raises.
"""

from __future__ import annotations

import gtsam

from gtsam_rsvio.factors.visual import Track
from gtsam_rsvio.factors.visual_batch import VisualBatch
from gtsam_rsvio.keys import LINE_DELAY_KEY_UNIT_S, TIME_OFFSET_KEY_UNIT_S, KeyScheme

# the smoother's keys: control points and biases as the estimator's (r, p, b), inverse depths
# q<serial>, line delay D0 in us/row, time offset O0 in ms
SMOOTHER_KEYS = KeyScheme(inv_depth="q", line_delay="D", time_offset="O",
                          line_delay_unit_s=LINE_DELAY_KEY_UNIT_S, time_offset_unit_s=TIME_OFFSET_KEY_UNIT_S)


def track_factor(batch: VisualBatch, lam_key: int, track: Track,
                 keys: KeyScheme = SMOOTHER_KEYS) -> gtsam.CustomFactor:
    """The public track factor of ``batch``'s model for ``track`` on the keys of ``keys``.

    Keys: ``keys``' control points supporting the batch's ranges, the inverse depth ``lam_key``
    (1/m), ``keys.line_delay_key()`` (mode rs, in ``keys.line_delay_unit_s`` s/row) and
    ``keys.time_offset_key()`` (when the batch has an offset key; ``keys.time_offset_unit_s`` s).
    The factor is the one :meth:`VisualBatch.factors` builds (``factors.visual``), built here on
    a batch of the same model in these keys.
    """
    view = VisualBatch(batch.mode, batch.layout, batch.extrinsics, batch.sigma, batch.robust,
                       batch.td_known_s, keys.line_delay_key(),  # dropped unless mode rs
                       batch.line_delay_range_s, keys.time_offset_key() if batch.off_key is not None else None,
                       batch.time_offset_range_s, keys)
    view.set_track(lam_key, track)
    return view.factors([lam_key])[0]
