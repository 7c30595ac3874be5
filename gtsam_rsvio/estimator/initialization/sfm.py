"""Up-to-scale structure from motion over the initialization window (VINS-Mono's GlobalSFM).

Frames: the SfM world ``c0`` is the camera frame of the reference frame ``l``; poses are
``T_c0_Ck`` (camera k to c0) with translation in SfM units (``|p_c0_Cn| ~ 1`` for the newest
frame n). Observations are undistorted normalized coordinates ``xy`` = ``p_C[:2] / p_C[2]``;
rolling shutter is ignored here (paper III-D: the discrete-time initialization is good enough
to start the continuous-time window, which then models the row times).

1. Reference frame: the oldest frame l whose shared tracks with the newest frame n number at
   least ``min_correspondences`` and whose mean parallax, ``f |xy_l - pi(R_Cl_Cn [xy_n; 1])|``
   with ``R_Cl_Cn`` from the gyroscope (``rotation_compensated``) or identity, exceeds
   ``min_parallax_px`` (f: the camera's mean focal length).
2. Relative pose from the essential matrix (``cv2.findEssentialMat`` with RANSAC and
   ``cv2.recoverPose`` on normalized coordinates, K = I): ``x_n ~ R_Cn_Cl x_l + t_Cn_Cl``.
3. Triangulation of every track seen in >= 2 posed frames (the midpoint of its rays, the
   estimator's :func:`~gtsam_rsvio.estimator.landmarks.triangulate_points`), kept if in front of
   all of them and reprojecting within ``max_reprojection_px``.
4. PnP (``cv2.solvePnPRansac``, K = I) for frames l+1 .. n-1, then l-1 .. 0, each followed by
   triangulation.
5. Bundle adjustment in gtsam: ``GenericProjectionFactorCal3_S2`` with ``Cal3_S2`` identity
   on normalized coordinates (sigma ``visual_sigma_px / f``, Huber), pose l fixed and the
   translation of pose n held by a prior (the scale gauge).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import gtsam
import numpy as np

from gtsam_rsvio.datasets.sequence import FrameObservations
from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.landmarks import triangulate_points

log = logging.getLogger(__name__)

_CAL_IDENTITY = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)


@dataclass
class Tracks:
    """Observations of the window as a dense table: ``xy[j, k]`` (J,K,2) normalized coordinates
    of track j in frame k, NaN where not observed; ``ids`` (J,) the feature ids."""

    ids: np.ndarray
    xy: np.ndarray

    @classmethod
    def from_frames(cls, frames: list[FrameObservations]) -> "Tracks":
        ids = np.unique(np.concatenate([np.asarray(f.feature_ids, dtype=np.int64) for f in frames]))
        xy = np.full((ids.shape[0], len(frames), 2), np.nan)
        for k, f in enumerate(frames):
            j = np.searchsorted(ids, np.asarray(f.feature_ids, dtype=np.int64))
            xy[j, k] = f.xy_norm
        return cls(ids, xy)

    def seen(self) -> np.ndarray:
        """(J,K) bool: observed and finite."""
        return np.isfinite(self.xy).all(axis=2)


@dataclass
class SfmResult:
    """``R_c0_C`` (K,3,3), ``p_c0_C`` (K,3) SfM units; ``points_c0`` (J,3), NaN where not
    triangulated; ``ref_frame`` l; ``diagnostics``."""

    R_c0_C: np.ndarray
    p_c0_C: np.ndarray
    points_c0: np.ndarray
    ref_frame: int
    diagnostics: dict


def mean_parallax_px(xy_a: np.ndarray, xy_b: np.ndarray, R_a_b: np.ndarray, focal_px: float) -> float:
    """Mean of ``f |xy_a - pi(R_a_b [xy_b; 1])|`` (rotation-compensated parallax, px)."""
    ray = np.hstack([xy_b, np.ones((xy_b.shape[0], 1))]) @ R_a_b.T
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = ray[:, :2] / ray[:, 2:3]
    d = np.linalg.norm(xy_a - proj, axis=1)
    return float(focal_px * np.nanmean(d)) if np.isfinite(d).any() else 0.0


def _reproj_px(R_C_c0, p_C_c0, X, xy, focal_px):
    pc = R_C_c0 @ X + p_C_c0
    if pc[2] <= 1e-6:
        return np.inf
    return float(focal_px * np.linalg.norm(pc[:2] / pc[2] - xy))


class _Sfm:
    def __init__(self, tracks: Tracks, focal_px: float, config: InitConfig):
        self.tracks = tracks
        self.seen = tracks.seen()
        self.f = focal_px
        self.cfg = config
        K = tracks.xy.shape[1]
        self.R_C_c0 = np.full((K, 3, 3), np.nan)   # world (c0) -> camera k
        self.p_C_c0 = np.full((K, 3), np.nan)
        self.posed = np.zeros(K, dtype=bool)
        self.X = np.full((tracks.ids.shape[0], 3), np.nan)

    def set_pose(self, k, R_C_c0, p_C_c0):
        self.R_C_c0[k], self.p_C_c0[k], self.posed[k] = R_C_c0, p_C_c0, True

    def triangulate(self, retry_all: bool = False) -> int:
        thr = self.cfg.max_reprojection_px
        added = 0
        cand = (self.seen & self.posed[None, :]).sum(axis=1) >= 2
        if not retry_all:
            cand &= ~np.isfinite(self.X).all(axis=1)
        tracks = np.nonzero(cand)[0]
        use = self.seen[tracks] & self.posed[None, :]                 # (T,K) the views of each track
        j_obs, k_obs = np.nonzero(use)                                # row-major: grouped by track
        ptr = np.concatenate([[0], np.cumsum(use.sum(axis=1))])
        R_c0_C = np.transpose(self.R_C_c0[k_obs], (0, 2, 1))
        p_c0_C = -np.einsum("nij,nj->ni", R_c0_C, self.p_C_c0[k_obs])
        X_all = triangulate_points(R_c0_C, p_c0_C, self.tracks.xy[tracks[j_obs], k_obs], ptr,
                                   gauss_newton_iterations=0)        # the midpoint of the rays
        for i, j in enumerate(tracks):
            X = X_all[i]
            if not np.isfinite(X).all():
                continue
            views = k_obs[ptr[i]:ptr[i + 1]]
            err = [_reproj_px(self.R_C_c0[k], self.p_C_c0[k], X, self.tracks.xy[j, k], self.f) for k in views]
            if max(err) < thr:
                self.X[j] = X
                added += 1
        return added

    def pnp(self, k: int, guess: int) -> bool:
        have = np.isfinite(self.X).all(axis=1) & self.seen[:, k]
        n = int(have.sum())
        if n < self.cfg.min_pnp_points:
            log.debug("PnP frame %d: only %d triangulated points", k, n)
            return False
        obj = np.ascontiguousarray(self.X[have])
        img = np.ascontiguousarray(self.tracks.xy[have, k])
        rvec0, _ = cv2.Rodrigues(self.R_C_c0[guess])
        tvec0 = self.p_C_c0[guess].reshape(3, 1).copy()
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj, img, np.eye(3), None, rvec0.copy(), tvec0, useExtrinsicGuess=True,
            iterationsCount=200, reprojectionError=self.cfg.ransac_threshold_px / self.f,
            confidence=0.99, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or inl is None or len(inl) < self.cfg.min_pnp_points:
            log.debug("PnP frame %d failed (%s inliers of %d)", k, None if inl is None else len(inl), n)
            return False
        R, _ = cv2.Rodrigues(rvec)
        self.set_pose(k, R, tvec.ravel())
        return True


def select_reference(tracks: Tracks, R_Cl_Cn: list[np.ndarray], focal_px: float,
                     config: InitConfig) -> tuple[int | None, dict]:
    """Oldest frame l < n with enough shared tracks and mean parallax; ``R_Cl_Cn[l]`` is the
    rotation used to compensate parallax. Returns (l or None, parallax of each frame)."""
    seen = tracks.seen()
    n = seen.shape[1] - 1
    par = {}
    for l in range(n):
        common = seen[:, l] & seen[:, n]
        if common.sum() < config.min_correspondences:
            continue
        par[l] = mean_parallax_px(tracks.xy[common, l], tracks.xy[common, n], R_Cl_Cn[l], focal_px)
        if par[l] > config.min_parallax_px:
            return l, par
    return None, par


def run_sfm(tracks: Tracks, l: int, focal_px: float, config: InitConfig) -> SfmResult | str:
    """Steps 2-5 of the module docstring with reference frame l; a string says why it failed."""
    seen = tracks.seen()
    K = seen.shape[1]
    n = K - 1
    common = seen[:, l] & seen[:, n]
    xl = np.ascontiguousarray(tracks.xy[common, l])
    xn = np.ascontiguousarray(tracks.xy[common, n])
    E, mask = cv2.findEssentialMat(xl, xn, np.eye(3), method=cv2.RANSAC, prob=0.999,
                                   threshold=config.ransac_threshold_px / focal_px)
    if E is None or E.shape[0] < 3 or E.shape[1] != 3:
        return "essential matrix not found"
    E = E[:3]  # several solutions come stacked; RANSAC ranks the first best
    n_inl, R, t, mask2 = cv2.recoverPose(E, xl, xn, np.eye(3), mask=mask.copy())
    if n_inl < config.min_essential_inliers:
        return f"essential matrix: {n_inl} inliers < {config.min_essential_inliers}"
    s = _Sfm(tracks, focal_px, config)
    s.set_pose(l, np.eye(3), np.zeros(3))
    s.set_pose(n, R, t.ravel())          # x_Cn = R x_Cl + t, c0 = Cl
    s.triangulate()
    order = list(range(l + 1, n)) + list(range(l - 1, -1, -1))
    for k in order:
        guess = k - 1 if k > l else k + 1
        if not s.pnp(k, guess):
            return f"PnP failed for window frame {k}"
        s.triangulate()
    s.triangulate(retry_all=True)
    n_pts = int(np.isfinite(s.X).all(axis=1).sum())
    if n_pts < config.min_landmarks:
        return f"only {n_pts} triangulated landmarks (< {config.min_landmarks})"
    rmse = bundle_adjust(s, l, n)
    # drop outliers after BA
    for j in np.nonzero(np.isfinite(s.X).all(axis=1))[0]:
        views = np.nonzero(seen[j])[0]
        err = [_reproj_px(s.R_C_c0[k], s.p_C_c0[k], s.X[j], tracks.xy[j, k], focal_px) for k in views]
        if max(err) > config.max_reprojection_px:
            s.X[j] = np.nan
    n_pts = int(np.isfinite(s.X).all(axis=1).sum())
    if n_pts < config.min_landmarks:
        return f"only {n_pts} landmarks survived bundle adjustment (< {config.min_landmarks})"
    R_c0_C = np.transpose(s.R_C_c0, (0, 2, 1))
    p_c0_C = -np.einsum("kij,kj->ki", R_c0_C, s.p_C_c0)
    diag = {"essential_inliers": int(n_inl), "landmarks": n_pts, "ba_rmse_px": rmse,
            "sfm_baseline": float(np.linalg.norm(p_c0_C[n]))}
    return SfmResult(R_c0_C, p_c0_C, s.X, l, diag)


def bundle_adjust(s: _Sfm, l: int, n: int) -> float:
    """Refine camera poses and points (module docstring, step 5); returns the RMSE in px."""
    cfg = s.cfg
    C = lambda k: gtsam.symbol("c", k)  # noqa: E731  camera pose T_c0_Ck
    F = lambda j: gtsam.symbol("f", j)  # noqa: E731  point p_c0 of track row j
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in range(s.posed.shape[0]):
        R_c0_C = s.R_C_c0[k].T
        values.insert(C(k), gtsam.Pose3(gtsam.Rot3(R_c0_C), -R_c0_C @ s.p_C_c0[k]))
    base = gtsam.noiseModel.Isotropic.Sigma(2, cfg.visual_sigma_px / s.f)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(cfg.huber_k), base)
    n_obs = 0
    for j in np.nonzero(np.isfinite(s.X).all(axis=1))[0]:
        values.insert(F(int(j)), gtsam.Point3(s.X[j]))
        for k in np.nonzero(s.seen[j])[0]:
            graph.add(gtsam.GenericProjectionFactorCal3_S2(
                s.tracks.xy[j, k], noise, C(int(k)), F(int(j)), _CAL_IDENTITY))
            n_obs += 1
    graph.add(gtsam.PriorFactorPose3(C(l), values.atPose3(C(l)), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    # scale gauge: the position of frame n (rotation free)
    graph.add(gtsam.PriorFactorPose3(C(n), values.atPose3(C(n)),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([1e3] * 3 + [1e-6] * 3))))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.ba_max_iterations)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    sq = 0.0
    for j in np.nonzero(np.isfinite(s.X).all(axis=1))[0]:
        s.X[j] = result.atPoint3(F(int(j)))
    for k in range(s.posed.shape[0]):
        T = result.atPose3(C(k))
        s.R_C_c0[k] = T.rotation().matrix().T
        s.p_C_c0[k] = -s.R_C_c0[k] @ T.translation()
    for j in np.nonzero(np.isfinite(s.X).all(axis=1))[0]:
        for k in np.nonzero(s.seen[j])[0]:
            e = _reproj_px(s.R_C_c0[k], s.p_C_c0[k], s.X[j], s.tracks.xy[j, k], s.f)
            sq += min(e, 1e6) ** 2
    return float(np.sqrt(sq / max(n_obs, 1)))
