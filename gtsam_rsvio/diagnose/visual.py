"""Visual residuals on a fixed trajectory, with the camera parameters the diagnosis tests.

Model of one observation (``conventions.md``): the raw pixel ``uv`` of feature j in frame k, row
``v = uv[1]``, is exposed at IMU time ``t_k + offset + v * line_delay``; the camera is
``T_W_C(t) = T_W_B(t) T_B_C`` with ``T_W_B`` the reference trajectory (the estimator's, or ground
truth); ``xy = undistort_{k1 + dk1}(uv)`` is its normalized-plane bearing. The parameters
``theta = (offset_s, line_delay_s, dk1)`` are the three camera-side effects of the catalogue.

For given ``theta`` every landmark is re-triangulated (the estimator's midpoint triangulation, then
Gauss-Newton on the reprojection error), so the landmarks are profiled out: ``residuals(theta)`` is the
reprojection error in pixels (normalized plane times the focal length) with the best landmarks
for that ``theta``. :func:`fit_camera_parameters` minimizes it robustly (Huber IRLS, Gauss-Newton
with a numerical Jacobian in three dimensions): this is "adding the effect to the model and
re-solving" with the trajectory held fixed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.estimator.landmarks import triangulate_points
from gtsam_rsvio.factors import _visual_kernel as vk
from gtsam_rsvio.timeutil import to_rel_s

MIN_OBS_PER_TRACK = 4
MIN_DEPTH_M = 1e-3              # an observation of a landmark nearer than this is not a residual
SPLINE_END_MARGIN_S = 1e-9      # row times stay this far before the spline's end (its last
                                # segment is half-open)


@dataclass
class TrackTable:
    """All observations, flattened: per observation its track index, frame time, raw pixel."""

    track: np.ndarray        # (N,) int, index into 0..n_tracks-1
    frame: np.ndarray        # (N,) int, frame index
    t_frame_s: np.ndarray    # (N,) float, camera stamp (row 0) in s since t0 (camera clock)
    uv_raw: np.ndarray       # (N,2)
    age: np.ndarray          # (N,) int, observation index within its track
    feature_ids: np.ndarray  # (n_tracks,) the feature id of each track
    n_tracks: int

    def select_tracks(self, keep: np.ndarray) -> "TrackTable":
        """Only tracks with ``keep[track]`` (re-indexed)."""
        keep = np.asarray(keep, bool)
        new_index = np.cumsum(keep) - 1
        m = keep[self.track]
        return TrackTable(new_index[self.track[m]], self.frame[m], self.t_frame_s[m], self.uv_raw[m],
                          self.age[m], self.feature_ids[keep], int(keep.sum()))


def track_table(frames, t0_ns: int, t_min_s: float = -np.inf, t_max_s: float = np.inf) -> TrackTable:
    """Flatten ``FrameObservations`` (frames with camera stamps in [t_min_s, t_max_s]) into a
    :class:`TrackTable`; tracks with fewer than ``MIN_OBS_PER_TRACK`` observations are dropped."""
    fid_l, frame_l, t_l, uv_l = [], [], [], []
    for k, obs in enumerate(frames):
        t = float(to_rel_s(obs.t_ns, t0_ns))
        if not (t_min_s <= t <= t_max_s) or len(obs) == 0:
            continue
        ok = np.isfinite(obs.uv_raw).all(axis=1)
        fid_l.append(obs.feature_ids[ok])
        frame_l.append(np.full(int(ok.sum()), k))
        t_l.append(np.full(int(ok.sum()), t))
        uv_l.append(obs.uv_raw[ok])
    if not fid_l:
        return TrackTable(np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros((0, 2)), np.zeros(0, int),
                          np.zeros(0, int), 0)
    fid = np.concatenate(fid_l)
    frame = np.concatenate(frame_l)
    t = np.concatenate(t_l)
    uv = np.concatenate(uv_l)
    ids, inv, counts = np.unique(fid, return_inverse=True, return_counts=True)
    keep_track = counts >= MIN_OBS_PER_TRACK
    m = keep_track[inv]
    order = np.lexsort((frame[m], inv[m]))
    new_index = np.cumsum(keep_track) - 1
    tr = new_index[inv[m]][order]
    first = np.r_[0, np.flatnonzero(np.diff(tr)) + 1]
    age = np.arange(len(tr)) - np.repeat(first, np.diff(np.r_[first, len(tr)]))
    return TrackTable(tr, frame[m][order], t[m][order], uv[m][order], age, ids[keep_track], int(keep_track.sum()))


@dataclass(frozen=True)
class VisualModel:
    """The fixed part of the visual model: the reference trajectory and the calibration."""

    spline: object           # SplitSpline T_W_B(t), IMU clock, s since t0
    camera: object           # configured CameraModel (radial-tangential or other; k1 is varied)
    T_B_C: np.ndarray
    line_delay_s: float      # configured line delay (theta[1] is the absolute value)
    time_offset_s: float     # configured offset (theta[0] is the absolute value)


@dataclass
class VisualResiduals:
    r_px: np.ndarray          # (N,2) residuals, NaN where unusable
    valid: np.ndarray         # (N,) bool
    landmarks_W: np.ndarray   # (n_tracks,3)
    image_speed_px_s: np.ndarray  # (N,) |d uv / dt| from the track (finite differences)
    xy_pred: np.ndarray | None = None  # (N,2) the landmarks' projections on the normalized plane


def _camera_with_dk1(camera, dk1: float):
    if dk1 == 0.0 or not hasattr(camera, "k1"):
        return camera
    return dataclasses.replace(camera, k1=camera.k1 + dk1)


def residuals(model: VisualModel, tracks: TrackTable, theta) -> VisualResiduals:
    """Reprojection residuals (pixels) for ``theta = (offset_s, line_delay_s, dk1)``.

    Row times by the factors' kernel (``_visual_kernel.row_times``, rolling shutter), camera
    poses from the reference spline, landmarks by the estimator's triangulation
    (:func:`~gtsam_rsvio.estimator.landmarks.triangulate_points`: the midpoint, then Gauss-Newton
    on the reprojection error, which the midpoint alone is poor at for low parallax), and the
    projection of the kernel (``_visual_kernel.project_points``)."""
    offset, td, dk1 = (float(x) for x in theta)
    cam = _camera_with_dk1(model.camera, dk1)
    xy = cam.undistort(tracks.uv_raw)
    rows = np.ascontiguousarray(tracks.uv_raw[:, 1], dtype=np.float64)
    t_row = vk.row_times(np.ascontiguousarray(tracks.t_frame_s, dtype=np.float64), rows, td, offset, vk.MODE_RS)
    sp = model.spline
    inside = (t_row >= sp.t_min) & (t_row < sp.t_max - SPLINE_END_MARGIN_S) & np.isfinite(xy).all(axis=1)
    N = len(t_row)
    R_W_B = np.zeros((N, 3, 3))
    p_W_B = np.zeros((N, 3))
    if inside.any():
        ev = sp.evaluate(t_row[inside])
        R_W_B[inside], p_W_B[inside] = ev.R_W_B, ev.p_W_B
    R_BC = np.ascontiguousarray(model.T_B_C[:3, :3], dtype=np.float64)
    p_BC = np.ascontiguousarray(model.T_B_C[:3, 3], dtype=np.float64)
    ptr = np.searchsorted(tracks.track, np.arange(tracks.n_tracks + 1))   # tracks.track is sorted
    X = triangulate_points(R_W_B @ R_BC, p_W_B + R_W_B @ p_BC, xy, ptr, inside)
    pred, z = vk.project_points(R_W_B, p_W_B, np.ascontiguousarray(X[tracks.track]), R_BC, p_BC)
    f = 0.5 * (model.camera.fx + model.camera.fy)
    r = (pred - xy) * f
    valid = inside & (z > MIN_DEPTH_M) & np.isfinite(r).all(axis=1)
    r[~valid] = np.nan
    return VisualResiduals(r, valid, X, image_speed(tracks), pred)


def image_speed(tracks: TrackTable) -> np.ndarray:
    """|d uv / dt| per observation (px/s), central differences along the track."""
    uv, t, tr = tracks.uv_raw, tracks.t_frame_s, tracks.track
    sp = np.full(len(t), np.nan)
    if len(t) < 3:
        return sp
    same_prev = np.r_[False, tr[1:] == tr[:-1]]
    same_next = np.r_[tr[:-1] == tr[1:], False]
    i = np.arange(len(t))
    lo = np.where(same_prev, i - 1, i)
    hi = np.where(same_next, i + 1, i)
    dt = t[hi] - t[lo]
    ok = dt > 0
    sp[ok] = np.linalg.norm(uv[hi[ok]] - uv[lo[ok]], axis=1) / dt[ok]
    return sp


def robust_sigma(r: np.ndarray) -> float:
    """1.4826 MAD of the finite residual components (a Gaussian's sigma)."""
    x = r[np.isfinite(r)]
    if x.size == 0:
        return float("nan")
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


# theta = (offset s, line delay s/row, dk1 dimensionless): the numerical Jacobian's steps, the
# largest step of one iteration, and convergence at steps below STOP_FRACTION of the first
_STEP = np.array([1e-4, 1e-6, 1e-3])
_MAX_STEP = np.array([5e-3, 5e-6, 0.02])
STOP_FRACTION = 0.01
_FREE_DEFAULT = (True, True, True)
SIGMA_FLOOR_PX = 1e-12          # the residual scale the Huber weights divide by is at least this
NORMAL_EQUATIONS_JITTER = 1e-12  # added to the diagonal of the (px^2 per unit^2) normal equations


def fit_camera_parameters(model: VisualModel, tracks: TrackTable, theta0=None, free=_FREE_DEFAULT,
                          iterations: int = 8, huber_k: float = 1.345) -> dict:
    """Robust Gauss-Newton over the free entries of ``theta`` with landmarks profiled out.

    Returns ``theta``, its standard errors ``se`` (from the robust-weighted normal equations, with
    the residual scale estimated from the data), the robust residual sigma and the residuals.
    """
    theta = np.array(theta0 if theta0 is not None else (model.time_offset_s, model.line_delay_s, 0.0), float)
    free = np.asarray(free, bool)
    idx = np.flatnonzero(free)
    res = residuals(model, tracks, theta)
    cov = np.full((3, 3), np.nan)
    for _ in range(iterations):
        r0 = res.r_px
        sig = robust_sigma(r0)
        cols = []
        for j in idx:
            th = theta.copy()
            th[j] += _STEP[j]
            cols.append((residuals(model, tracks, th).r_px - r0) / _STEP[j])
        ok = res.valid & np.all([np.isfinite(c).all(axis=1) for c in cols], axis=0)
        a = np.abs(r0[ok]) / max(sig, SIGMA_FLOOR_PX)
        w = huber_k / np.maximum(a, huber_k)  # Huber weights per component: 1 up to k, k / a beyond
        J = np.stack([c[ok].ravel() for c in cols], axis=1)
        wv = w.ravel()
        H = J.T @ (J * wv[:, None])
        g = J.T @ (wv * r0[ok].ravel())
        step = -np.linalg.solve(H + NORMAL_EQUATIONS_JITTER * np.eye(len(idx)), g)
        step = np.clip(step, -_MAX_STEP[idx], _MAX_STEP[idx])
        th_new = theta.copy()
        th_new[idx] += step
        res_new = residuals(model, tracks, th_new)
        cov = np.full((3, 3), np.nan)
        cov[np.ix_(idx, idx)] = np.linalg.inv(H) * sig ** 2
        theta, res = th_new, res_new
        if np.all(np.abs(step) < STOP_FRACTION * _STEP[idx]):
            break
    return {"theta": theta, "se": np.sqrt(np.diag(cov)), "sigma_px": robust_sigma(res.r_px), "residuals": res}


def outlier_tracks(res: VisualResiduals, tracks: TrackTable, k_sigma: float = 5.0):
    """Tracks whose largest residual component exceeds ``k_sigma`` robust sigmas, after removing
    each frame's median residual (an error of the reference pose at that frame moves all of the
    frame's residuals alike; an outlier track moves alone)."""
    r = np.where(res.valid[:, None], res.r_px, np.nan)
    med = np.zeros((int(tracks.frame.max()) + 1 if len(tracks.frame) else 1, 2))
    for k in np.unique(tracks.frame):
        m = tracks.frame == k
        if np.isfinite(r[m]).any():
            med[k] = np.nanmedian(r[m], axis=0)
    r = r - med[tracks.frame]
    sig = robust_sigma(r)
    a = np.nanmax(np.abs(np.nan_to_num(r)), axis=1) / sig
    worst = np.zeros(tracks.n_tracks)
    np.maximum.at(worst, tracks.track, np.nan_to_num(a))
    return worst > k_sigma, worst
