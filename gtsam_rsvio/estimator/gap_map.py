"""Visual odometry through an IMU gap: the ended segment's map kept alive by vision alone.

After an IMU gap the window holds no state, but the ended segment's map does (its landmarks'
world points, estimated visual-inertially). :class:`GapMap` follows the frames inside and after
the gap with that map, grows it, and hands the next window a start in the same world frame at
the same metric scale (:func:`~gtsam_rsvio.estimator.segments.bridge_result`).

Rolling shutter. Frame k's stamp is its first row; the raw row ``v`` of an observation is
exposed at ``t_k + s``, ``s = v * td`` with ``td`` the ended segment's line delay
(conventions.md). Without an IMU the body moves with constant velocity over a readout:

    R_W_B(t_k + s) = R_k Exp(omega_k s),   p_W_B(t_k + s) = p_k + v_k s,

``v_k`` (world, m/s) from the neighbouring frames' poses, ``v_k = (p_b - p_a) / (t_b - t_a)``
with ``a, b = k-1, k+1`` (one-sided at the newest frame; the ended segment's last velocity at
the gap's first frame), and ``omega_k`` (body, rad/s) estimated with the frame's pose from its
own readout: the rows of one frame see the rotation over 14 ms, which at 3-6 rad/s (fast-1)
finite differences of poses 50 ms apart missed by up to ~1 rad/s, a few pixels across the
image; with them the map was lost 2.7 s into a 3 s gap (dev seed 51), with the rate estimated it
is not. Ignoring the readout (480 rows x 29 us = 14 ms at 1 m/s and 1 rad/s on
medium-1) biased each PnP pose by ~1 cm and ~0.5 deg, and the points triangulated from those
poses carried the bias on: 20 cm and 2.5 deg after a 3 s gap (measured, medium-1 20 s).

Residual of the observation ``xy`` (undistorted, normalized) of world point ``P_j`` in frame k:

    r = pi(R_W_C(s)^T (P_j - p_W_C(s))) - xy,   R_W_C(s) = R_W_B(t_k+s) R_B_C,
    p_W_C(s) = p_W_B(t_k+s) + R_W_B(t_k+s) p_B_C,   pi(x) = (x_1 / x_3, x_2 / x_3),

whitened by the window's visual sigma and robustified by Huber's loss at 1.345 sigma (95 %
efficiency under Gaussian noise). Poses are perturbed on the right: ``R = R0 Exp(d_theta)``,
``p = p0 + d_p``.

Per frame: RANSAC EPnP picks the inliers among the map points in view and gives the start, on
bearings rotated into the first row's camera with the predicted body rate (on fast-1, 3 rad/s
over a 14 ms readout moves a point ~19 px, beyond the RANSAC threshold: the map was lost 1.2 s
into the gap); the pose then minimizes the robust cost with its velocity predicted from the
previous frame and its body rate free (constant velocity over the readout). A feature not in the map collects its observations in posed
frames and, with ``GAP_MAP_MIN_RAYS`` of them, is triangulated from the row-time camera poses
(:func:`~gtsam_rsvio.estimator.landmarks.triangulate`'s depth, parallax and reprojection checks,
then the point of least reprojection error).

Bundle adjustment: every ``BA_EVERY_FRAMES`` frames the poses of the last ``BA_WINDOW_FRAMES``
frames and the points the gap triangulated seen by them minimize the robust cost over all their
observations; the ended segment's points and the older frames stay fixed (they hold the world
frame and the scale). Linear velocities are re-derived from the adjusted poses and the adjustment runs
once more with them. Without it, each new point took the error of the few PnP poses it was
triangulated from and handed it to the next poses: 12 cm after 3 s even on a global-shutter
camera (measured, medium-1). Observations beyond ``max_error_norm`` afterwards leave their
tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: posed observations a new point needs (3 rays over 0.1 s drifted 30 cm over a 3 s gap on
#: medium-1; its depth must be well determined, the map is all the gap has)
GAP_MAP_MIN_RAYS = 6
#: Huber's constant for 95 % efficiency under Gaussian noise, in sigmas
HUBER_SIGMAS = 1.345
#: bundle adjustment cadence and extent, in frames (0.25 s and 1 s at 20 Hz)
BA_EVERY_FRAMES = 5
BA_WINDOW_FRAMES = 20


def _exp_rows(w: np.ndarray) -> np.ndarray:
    """Exp of many rotation vectors (N,3) -> (N,3,3) (scipy at the boundary: rotvec = so(3))."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def _log(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _skew(q: np.ndarray) -> np.ndarray:
    """[q]x of many vectors (N,3) -> (N,3,3)."""
    z = np.zeros(len(q))
    return np.stack([np.stack([z, -q[:, 2], q[:, 1]], 1), np.stack([q[:, 2], z, -q[:, 0]], 1),
                     np.stack([-q[:, 1], q[:, 0], z], 1)], 1)


def residuals_and_jacobians(R_W_B, p_W_B, v_W_B, E_row, row_s, P_W, xy, T_B_C, jacobians: bool = True):
    """``r`` (N,2) of the module docstring, one row per observation: frame pose ``R_W_B``
    (N,3,3), ``p_W_B`` (N,3), velocity ``v_W_B`` (N,3), ``E_row = Exp(omega_B row_s)`` (N,3,3),
    the point ``P_W`` (N,3). With ``jacobians``, also ``d_r_d_theta``, ``d_r_d_p``, ``d_r_d_P``
    (N,2,3 each; the rotation perturbed on the right, positions additively):

        q = R^T (P - p - v s),   p_C = R_B_C^T (E^T q - p_B_C),
        d p_C / d theta = R_B_C^T E^T [q]x,   d p_C / d p = -R_W_C(s)^T,   d p_C / d P = R_W_C(s)^T.
    """
    R_BC, t_BC = T_B_C[:3, :3], T_B_C[:3, 3]
    q = np.einsum("nji,nj->ni", R_W_B, P_W - p_W_B - v_W_B * row_s[:, None])
    p_C = (np.einsum("nji,nj->ni", E_row, q) - t_BC) @ R_BC
    z = np.where(p_C[:, 2] > 1e-6, p_C[:, 2], 1e-6)        # behind the camera: a large residual
    r = p_C[:, :2] / z[:, None] - xy
    if not jacobians:
        return r
    d_r_d_pC = np.zeros((len(z), 2, 3))
    d_r_d_pC[:, 0, 0] = d_r_d_pC[:, 1, 1] = 1.0 / z
    d_r_d_pC[:, :, 2] = -p_C[:, :2] / z[:, None] ** 2
    R_C_W = np.einsum("ij,nkj->nik", R_BC.T, R_W_B @ E_row)              # R_W_C(s)^T
    d_r_d_P = d_r_d_pC @ R_C_W
    d_r_d_theta = d_r_d_pC @ (R_BC.T @ np.swapaxes(E_row, 1, 2) @ _skew(q))
    return r, d_r_d_theta, -d_r_d_P, d_r_d_P


def reprojection_residuals(R_W_B, p_W_B, v_W_B, omega_B, P_W, frame_idx, point_idx, row_s, xy, T_B_C) -> np.ndarray:
    """``r`` (N,2) of the module docstring for N observations: observation n is of point
    ``P_W[point_idx[n]]`` in frame ``frame_idx[n]`` (poses ``R_W_B``, ``p_W_B``, velocities
    ``v_W_B``, ``omega_B``, one row per frame) at ``row_s[n]`` s after the frame's first row."""
    k = frame_idx
    E = _exp_rows(omega_B[k] * row_s[:, None])
    return residuals_and_jacobians(R_W_B[k], p_W_B[k], v_W_B[k], E, row_s, P_W[point_idx], xy, T_B_C, False)


@dataclass
class GapFrame:
    """A frame posed by the gap map: IMU-clock time (s since ``t0_ns``), its observations
    (``row_s``: each one's row time after the first row), body pose and velocity."""

    t_ns: int
    t_s: float
    feature_ids: np.ndarray
    row_s: np.ndarray
    xy: np.ndarray
    R_W_B: np.ndarray
    p_W_B: np.ndarray
    v_W_B: np.ndarray
    omega_B: np.ndarray
    rate_measured: bool = False      # omega_B from the frame's own readout (its refinement)


class GapMap:
    """The ended segment's map, kept alive through an IMU gap by rolling-shutter visual
    odometry (module docstring). A frame that PnP cannot pose ends it (:attr:`lost`)."""

    def __init__(self, points_W: dict, T_B_C: np.ndarray, triangulation, line_delay_s: float = 0.0,
                 sigma_norm: float = 1.0 / 460.0, v_W_B=None, omega_B=None, max_error_norm: float = 0.01,
                 min_inliers: int = 10):
        self.points_W = {int(k): np.asarray(v, dtype=np.float64) for k, v in points_W.items()}
        self.fixed = set(self.points_W)            # the ended segment's points: never adjusted
        self.T_B_C = np.asarray(T_B_C, dtype=np.float64)
        self.triangulation = triangulation
        self.line_delay_s = float(line_delay_s)
        self.sigma_norm = float(sigma_norm)
        self.max_error_norm = max_error_norm
        self.min_inliers = min_inliers
        self._v0 = np.zeros(3) if v_W_B is None else np.asarray(v_W_B, dtype=np.float64)
        self._w0 = np.zeros(3) if omega_B is None else np.asarray(omega_B, dtype=np.float64)
        self.frames: list[GapFrame] = []
        self._tracks: dict[int, list] = {}         # feature id -> [(frame index, observation index)]
        self.lost = False

    @property
    def frames_posed(self) -> int:
        return len(self.frames)

    # ---- per frame ---------------------------------------------------------------------------
    def track(self, obs, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Pose ``obs`` (its first row at IMU-clock ``t_s``) and grow the map from it:
        ``(R_W_B, p_W_B)`` at its first row, or None when it cannot be posed."""
        if self.lost:
            return None
        ok = np.isfinite(obs.xy_norm).all(axis=1)
        known = np.array([i for i in np.nonzero(ok)[0] if int(obs.feature_ids[i]) in self.points_W], dtype=int)
        w_pred = self.frames[-1].omega_B if self.frames else self._w0
        pose = self._pnp(obs, known, w_pred) if len(known) >= self.min_inliers else None
        if pose is None:
            self.lost = True
            return None
        (R, p), inliers = pose
        v, w = (self.frames[-1].v_W_B, self.frames[-1].omega_B) if self.frames else (self._v0, self._w0)
        f = GapFrame(int(obs.t_ns), float(t_s), np.asarray(obs.feature_ids, dtype=np.int64),
                     np.asarray(obs.uv_raw[:, 1], dtype=np.float64) * self.line_delay_s,
                     np.asarray(obs.xy_norm, dtype=np.float64), R, p, v.copy(), w.copy())
        k = len(self.frames)
        self.frames.append(f)
        self._refine_pose(k, inliers)
        self._update_velocities([k - 1, k])
        use = set(inliers.tolist()) | {i for i in np.nonzero(ok)[0] if int(obs.feature_ids[i]) not in self.points_W}
        for i in sorted(use):
            self._tracks.setdefault(int(obs.feature_ids[i]), []).append((k, int(i)))
        self._triangulate_new(k)
        if len(self.frames) % BA_EVERY_FRAMES == 0:
            self.adjust()
        f = self.frames[k]
        return f.R_W_B.copy(), f.p_W_B.copy()

    def _pnp(self, obs, known: np.ndarray, omega_B: np.ndarray):
        """RANSAC EPnP against the map: ``((R_W_B, p_W_B), inlier indices)``. The bearings are
        first rotated into the first row's camera with the predicted body rate,
        ``R_B_C^T Exp(omega_B s) R_B_C [xy, 1]`` (the readout's rotation: 3 rad/s x 14 ms moves a
        point by ~19 px, beyond the RANSAC threshold; its translation, v s / depth, is left to
        the refinement)."""
        import cv2

        pts = np.array([self.points_W[int(obs.feature_ids[i])] for i in known])
        s = np.asarray(obs.uv_raw[known, 1], dtype=np.float64) * self.line_delay_s
        R_BC = self.T_B_C[:3, :3]
        b = np.column_stack([obs.xy_norm[known], np.ones(len(known))])
        b = np.einsum("nij,nj->ni", R_BC.T @ _exp_rows(omega_B * s[:, None]) @ R_BC, b)
        xy = b[:, :2] / b[:, 2:3]
        ok, rvec, tvec, inl = cv2.solvePnPRansac(pts, xy, np.eye(3), None, reprojectionError=self.max_error_norm,
                                                 iterationsCount=200, flags=cv2.SOLVEPNP_EPNP)
        if not ok or inl is None or len(inl) < self.min_inliers:
            return None
        R_C_W = cv2.Rodrigues(rvec)[0]
        R_W_C, p_W_C = R_C_W.T, -R_C_W.T @ tvec.ravel()
        R_W_B = R_W_C @ self.T_B_C[:3, :3].T
        return (R_W_B, p_W_C - R_W_B @ self.T_B_C[:3, 3]), known[inl[:, 0]]

    def _refine_pose(self, k: int, idx: np.ndarray) -> None:
        """Frame k's pose and body rate minimizing the robust rolling-shutter cost over the map
        points ``idx`` (its observation indices), its linear velocity held."""
        from scipy.optimize import least_squares

        f = self.frames[k]
        n = len(idx)
        P = np.array([self.points_W[int(f.feature_ids[i])] for i in idx])
        s = f.row_s[idx]
        v = np.tile(f.v_W_B, (n, 1))

        def state(x):
            return f.R_W_B @ _exp_rows(x[None, :3])[0], f.p_W_B + x[3:6], f.omega_B + x[6:]

        def res(x):
            R, p, w = state(x)
            E = _exp_rows(w * s[:, None])
            return (residuals_and_jacobians(np.broadcast_to(R, (n, 3, 3)), np.tile(p, (n, 1)), v, E, s, P, f.xy[idx],
                                            self.T_B_C, False) / self.sigma_norm).ravel()

        sol = least_squares(res, np.zeros(9), loss="huber", f_scale=HUBER_SIGMAS, method="trf", max_nfev=50)
        f.R_W_B, f.p_W_B, f.omega_B = state(sol.x)
        f.rate_measured = True

    def _update_velocities(self, ks) -> None:
        """Frames ``ks``' velocities from their neighbours' poses (module docstring)."""
        n = len(self.frames)
        for k in ks:
            if not 0 <= k < n:
                continue
            a, b = max(k - 1, 0), min(k + 1, n - 1)
            if a == b:
                continue
            fa, fb = self.frames[a], self.frames[b]
            dt = fb.t_s - fa.t_s
            self.frames[k].v_W_B = (fb.p_W_B - fa.p_W_B) / dt
            if not self.frames[k].rate_measured:
                self.frames[k].omega_B = _log(fa.R_W_B.T @ fb.R_W_B) / dt

    def _triangulate_new(self, k: int) -> None:
        """Features seen in frame k, not in the map, with enough posed rays: into the map, at the
        point minimizing their reprojection error (:func:`~.landmarks.triangulate_points`' Gauss-
        Newton from the midpoint), once :func:`~.landmarks.triangulate` accepts the rays. The
        midpoint itself (least squares in 3D distances to the rays, not in image errors) is
        biased under pixel noise, and the next frames' PnP takes the bias at once: after a 3 s
        gap on fast-1 (seeds 41, 42, 20 s) the first new pose was 9.1 / 6.2 cm off with the
        midpoint and 3.1 / 0.6 cm with the refined point; 0.2 cm with 0.05 px noise."""
        from gtsam_rsvio.estimator.landmarks import triangulate, triangulate_points

        f = self.frames[k]
        for fid in f.feature_ids.tolist():
            fid = int(fid)
            rays = self._tracks.get(fid)
            if fid in self.points_W or rays is None or len(rays) < GAP_MAP_MIN_RAYS or len(rays) % 2:
                continue
            R_W_C, p_W_C, xy = self._row_cameras(rays)
            if triangulate(R_W_C, p_W_C, xy, self.triangulation) is not None:
                self.points_W[fid] = triangulate_points(R_W_C, p_W_C, xy, np.array([0, len(xy)]))[0]

    def _row_cameras(self, rays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera poses at the row times of the observations ``rays``, and their ``xy``."""
        R_W_C, p_W_C, xy = [], [], []
        T = self.T_B_C
        for k, i in rays:
            f = self.frames[k]
            R = f.R_W_B @ _exp_rows((f.omega_B * f.row_s[i])[None])[0]
            p = f.p_W_B + f.v_W_B * f.row_s[i]
            R_W_C.append(R @ T[:3, :3])
            p_W_C.append(p + R @ T[:3, 3])
            xy.append(f.xy[i])
        return np.array(R_W_C), np.array(p_W_C), np.array(xy)

    # ---- bundle adjustment -------------------------------------------------------------------
    def adjust(self, window_frames: int = BA_WINDOW_FRAMES, passes: int = 2) -> None:
        """The last ``window_frames`` poses and the gap's points they see, adjusted (module
        docstring); velocities re-derived after each pass."""
        n = len(self.frames)
        free_frames = list(range(max(0, n - window_frames), n))
        for _ in range(passes):
            self._adjust_once(free_frames)
            self._update_velocities(range(max(0, free_frames[0] - 1), n))

    def _adjust_once(self, free_frames: list[int]) -> None:
        """One robust adjustment of the frames ``free_frames`` and the gap's points they see,
        velocities held (their row rotations ``Exp(omega s)`` fixed)."""
        from scipy.optimize import least_squares
        from scipy.sparse import csr_matrix

        free_set = set(free_frames)
        free_pts = sorted({fid for fid, tr in self._tracks.items() if fid in self.points_W and fid not in self.fixed
                           and any(k in free_set for k, _ in tr)})
        seen = {int(fid) for k in free_frames for fid in self.frames[k].feature_ids}
        all_pts = free_pts + sorted(seen & self.fixed)
        npt, nf = len(free_pts), len(free_frames)
        obs = [(k, i, j) for j, fid in enumerate(all_pts) for k, i in self._tracks.get(fid, ())
               if j < npt or k in free_set]
        if len(obs) < 6:
            return
        obs = np.array(obs, dtype=np.int64)
        fk, oi, pj = obs[:, 0], obs[:, 1], obs[:, 2]
        N = len(obs)
        row_s = np.array([self.frames[k].row_s[i] for k, i in zip(fk, oi)])
        xy = np.array([self.frames[k].xy[i] for k, i in zip(fk, oi)])
        v = np.array([self.frames[k].v_W_B for k in fk])
        E = _exp_rows(np.array([self.frames[k].omega_B for k in fk]) * row_s[:, None])
        R0 = np.array([f.R_W_B for f in self.frames])
        p0 = np.array([f.p_W_B for f in self.frames])
        P0 = np.array([self.points_W[fid] for fid in all_pts])
        ff = np.array(free_frames, dtype=np.int64)
        col_of_frame = np.full(len(self.frames), -1, dtype=np.int64)
        col_of_frame[ff] = np.arange(nf) * 6
        fcol = col_of_frame[fk]                      # -1: a fixed frame
        pcol = np.where(pj < npt, 6 * nf + 3 * pj, -1)
        # sparse pattern: for each observation, 2 rows x (6 pose + 3 point) columns
        rows = np.repeat(np.arange(2 * N).reshape(N, 2, 1), 9, axis=2)
        cols = np.concatenate([fcol[:, None] + np.arange(6), pcol[:, None] + np.arange(3)], axis=1)
        cols = np.broadcast_to(cols[:, None, :], (N, 2, 9))
        keep = np.concatenate([np.repeat(fcol[:, None] >= 0, 6, 1), np.repeat(pcol[:, None] >= 0, 3, 1)], axis=1)
        keep = np.broadcast_to(keep[:, None, :], (N, 2, 9))
        shape = (2 * N, 6 * nf + 3 * npt)

        def unpack(x):
            d = x[:6 * nf].reshape(nf, 6)
            R, p, P = R0.copy(), p0.copy(), P0.copy()
            R[ff] = R0[ff] @ _exp_rows(d[:, :3])
            p[ff] = p0[ff] + d[:, 3:]
            P[:npt] = P0[:npt] + x[6 * nf:].reshape(npt, 3)
            return R, p, P

        def res(x):
            R, p, P = unpack(x)
            return (residuals_and_jacobians(R[fk], p[fk], v, E, row_s, P[pj], xy, self.T_B_C, False)
                    / self.sigma_norm).ravel()

        def jac(x):
            R, p, P = unpack(x)
            _, d_th, d_p, d_P = residuals_and_jacobians(R[fk], p[fk], v, E, row_s, P[pj], xy, self.T_B_C)
            vals = np.concatenate([d_th, d_p, d_P], axis=2) / self.sigma_norm
            return csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=shape)

        sol = least_squares(res, np.zeros(shape[1]), jac=jac, loss="huber", f_scale=HUBER_SIGMAS, method="trf",
                            tr_solver="lsmr", x_scale="jac", max_nfev=30)
        R, p, P = unpack(sol.x)
        for k in free_frames:
            self.frames[k].R_W_B, self.frames[k].p_W_B = R[k], p[k]
        for j in range(npt):
            self.points_W[free_pts[j]] = P[j]
        # observations that still do not fit leave their tracks
        r = np.linalg.norm(res(sol.x).reshape(-1, 2), axis=1) * self.sigma_norm
        bad = {(int(fk[n]), int(oi[n])) for n in np.nonzero(r > self.max_error_norm)[0]}
        if bad:
            for fid in all_pts:
                tr = self._tracks.get(fid)
                if tr:
                    self._tracks[fid] = [o for o in tr if o not in bad]

    # ---- the next window's start -------------------------------------------------------------
    def frame_state(self, t_ns: int, fit_s: float = 0.5):
        """``(R_W_B, p_W_B, v_W_B)`` of the posed frame stamped ``t_ns``, its velocity the slope
        at its time of a quadratic fitted to the positions of the posed frames within ``fit_s``
        before the newest (20 Hz: 10 frames; central differences of poses a few mm off gave
        velocities a few cm/s off). None when the frame was not posed."""
        k = next((j for j, f in enumerate(self.frames) if f.t_ns == int(t_ns)), None)
        if k is None:
            return None
        f = self.frames[k]
        t = np.array([g.t_s for g in self.frames])
        use = t >= t[-1] - fit_s
        if use.sum() >= 4:
            tc = t[use] - f.t_s
            A = np.stack([np.ones_like(tc), tc, tc ** 2], axis=1)
            v = np.linalg.lstsq(A, np.array([g.p_W_B for g in self.frames])[use], rcond=None)[0][1]
        else:
            v = f.v_W_B
        return f.R_W_B.copy(), f.p_W_B.copy(), np.asarray(v, dtype=np.float64)
