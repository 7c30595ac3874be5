"""The factor toolkit: Ctrl-VIO's residuals (paper sec. III-B, III-C) as gtsam factors.

Every builder takes plain data (measurements as arrays, the spline layout, keys, noise) and
returns a gtsam factor you can add to any ``gtsam.NonlinearFactorGraph``; the keys follow a
:class:`gtsam_rsvio.keys.KeyScheme` passed as ``keys=`` (default ``r<k>`` Rot3 and ``p<k>``
Point3 control points, ``b<k>`` biases, ``l<j>`` inverse depths, ``d0`` line delay, ``o0`` time
offset; the scheme also fixes the units of ``d0`` and ``o0``). Tangents are gtsam's (right
perturbation), every Jacobian analytic and checked against numerical derivatives.

Visual (:mod:`.visual`, eq. 6, 7, 9):
    :func:`rs_track_factor`, :func:`gs_track_factor`, :func:`cv_track_factor` (one factor per
    landmark, per-observation robust kernel), and the one-observation forms
    :func:`rs_reprojection_factor`, :func:`gs_reprojection_factor`, :func:`cv_reprojection_factor`.
Inertial (:mod:`.inertial`, eq. 10-12):
    :func:`spline_imu_factor` / :func:`spline_imu_factors`, :func:`bias_random_walk_factor`,
    :func:`preintegrate` + :func:`spline_preintegration_factor`.
Priors (:mod:`.priors`): :func:`gauge_prior_factors`, :func:`line_delay_prior_factor`,
    :func:`line_delay_bounds_factor`, :func:`time_offset_prior_factor`,
    :func:`time_offset_bounds_factor` (arguments in seconds); :func:`spline_zero_velocity_factor`
    (:mod:`.zero_velocity`, the device at rest).
Your own graph (:mod:`.graph`): :func:`spline_values`, :func:`spline_values_from_poses`,
    :func:`spline_from_values`, :func:`tracks_from_observations`, :func:`minimal_priors`,
    :func:`weak_priors`; keys from :class:`~gtsam_rsvio.keys.KeyScheme`.
Plumbing (:mod:`.base`): :class:`SplineLayout` (uniform knots), :class:`KnotLayout` (any knots,
    append-only), :class:`RobustKernel`,
    :class:`ShapeCheckedCallback` (``validate=True`` or ``GTSAM_RSVIO_VALIDATE=1``),
    :class:`FactorSupportError`.

Derivations and design notes: ``docs/factors.md``.
"""

from gtsam_rsvio.keys import DEFAULT_KEYS, KeyScheme  # noqa: F401
from gtsam_rsvio.factors.base import (  # noqa: F401
    FactorSupportError,
    KnotLayout,
    RobustKernel,
    ShapeCheckedCallback,
    SplineLayout,
    make_factor,
    noise_model,
)
from gtsam_rsvio.factors.graph import (  # noqa: F401
    minimal_priors,
    spline_from_values,
    spline_values,
    spline_values_from_poses,
    tracks_from_observations,
    weak_priors,
)
from gtsam_rsvio.factors.gauge import spline_gauge_prior_factor  # noqa: F401
from gtsam_rsvio.factors.zero_velocity import spline_zero_velocity_factor  # noqa: F401
from gtsam_rsvio.factors.inertial import (  # noqa: F401
    ImuNoise,
    bias_random_walk_factor,
    preintegrate,
    spline_imu_factor,
    spline_imu_factors,
    spline_preintegration_factor,
)
from gtsam_rsvio.factors.priors import (  # noqa: F401
    bounds_factor,
    gauge_prior_factors,
    line_delay_bounds_factor,
    line_delay_prior_factor,
    mean_row_time_prior_factor,
    time_offset_bounds_factor,
    time_offset_prior_factor,
    yaw_prior_factor,
)
from gtsam_rsvio.factors.visual import (  # noqa: F401
    DEFAULT_LINE_DELAY_RANGE_S,
    SUPPORT_PENALTY,
    Extrinsics,
    Track,
    cv_reprojection_factor,
    cv_track_factor,
    gs_reprojection_factor,
    gs_track_factor,
    rs_reprojection_factor,
    rs_track_factor,
)
