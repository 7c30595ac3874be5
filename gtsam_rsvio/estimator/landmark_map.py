"""The window's landmarks: their observations, which of them are in the graph, and how they
follow the window's frames.

A landmark is a feature id with its observations in the window's frames (anchor: the first).
It enters the graph (an inverse-depth key ``l<id>`` and a track in the window's
:class:`~gtsam_rsvio.factors.visual_batch.VisualBatch`, eq. 6) once it is triangulated from its
row poses on the spline: each observation's row time is ``t_frame + offset + row * td``
(eq. 4). After a solve, an observation whose whitened residual fails the chi-square test
(2 dof, 99 %) leaves, and so does a landmark outside the depth range.

When a frame leaves, so do its observations: a non-keyframe's (:meth:`LandmarkMap.drop_frame`;
a landmark anchored there leaves the graph and is triangulated again from its remaining
observations) or the oldest keyframe's (:meth:`LandmarkMap.leave_with_keyframe`; a landmark
anchored there is marginalized with it, and by default lives on from its next observation,
keeping its world point as a hint for when the new anchor sees too little parallax).
"""

from __future__ import annotations

import numpy as np

from gtsam_rsvio import factors as fx
from gtsam_rsvio.estimator.frames import WindowFrame
from gtsam_rsvio.estimator.landmarks import (Landmark, Observation, TriangulationConfig, camera_poses,
                                             triangulate_many)
from gtsam_rsvio.keys import inv_depth_key

CHI2_2DOF_99 = 9.21  # chi-square 99 % quantile, 2 degrees of freedom


class LandmarkMap:
    """Landmarks by feature id, with the graph's side of them kept in step (see module docstring).

    ``T_B_C``: 4x4 camera-to-body transform; ``height_px``: image rows (an observation's raw row
    must be inside the image: its exposure time).
    """

    def __init__(self, T_B_C, height_px: int, triangulation: TriangulationConfig):
        self.T_B_C = np.asarray(T_B_C, dtype=float)
        self.height_px = int(height_px)
        self.tri = triangulation
        self.landmarks: dict[int, Landmark] = {}
        self.blacklist: set[int] = set()     # feature ids forgotten for good (no re-anchoring)
        self.skipped_observations = 0        # non-finite or outside the image, over the run

    def clear(self) -> None:
        """A new window: no landmarks (the blacklist and the skip count stay for the run)."""
        self.landmarks = {}

    def in_graph(self) -> list[Landmark]:
        return [lm for lm in self.landmarks.values() if lm.in_graph]

    # ---- observations ------------------------------------------------------------------------
    def add_observations(self, window, wf: WindowFrame, build: bool) -> None:
        """The frame's observations join their landmarks (new ones are made); with ``build``,
        the tracks of landmarks in the graph are updated in the window's batch."""
        o = wf.obs
        ok = (np.isfinite(o.xy_norm).all(axis=1) & np.isfinite(o.uv_raw).all(axis=1)
              & (o.uv_raw[:, 1] >= 0.0) & (o.uv_raw[:, 1] <= self.height_px - 1))
        self.skipped_observations += int((~ok).sum())
        for fid_, xy, uv in zip(o.feature_ids[ok], o.xy_norm[ok], o.uv_raw[ok]):
            fid_ = int(fid_)
            if fid_ in self.blacklist:
                continue
            lm = self.landmarks.get(fid_)
            if lm is None:
                lm = self.landmarks[fid_] = Landmark(fid_)
            lm.obs[wf.fid] = Observation(wf.t_s, xy.copy(), float(uv[1]), uv.copy())
            if build and lm.in_graph:
                self.rebuild_track(window, lm)

    def enter(self, window, lm: Landmark, inv_depth: float) -> None:
        """Put a landmark into the graph at ``inv_depth`` (1/m along its anchor ray)."""
        window.values.insert(inv_depth_key(lm.id), float(inv_depth))
        lm.in_graph = True
        self.rebuild_track(window, lm)

    def rebuild_track(self, window, lm: Landmark) -> None:
        """The landmark's track in the window's visual batch follows its observations."""
        lam = inv_depth_key(lm.id)
        if len(lm.obs) < 2:
            window.batch.remove(lam)
            return
        a = lm.obs[lm.anchor]
        tg = [lm.obs[f] for f in lm.targets()]
        window.batch.set_track(lam, fx.Track(a.t_frame_s, a.xy, a.row_px, np.array([o.t_frame_s for o in tg]),
                                             np.array([o.xy for o in tg]), np.array([o.row_px for o in tg])))

    def take_out(self, window, lm: Landmark) -> None:
        """Remove a landmark's track and inverse depth from the graph (it may re-enter later)."""
        if lm.in_graph:
            window.batch.remove(inv_depth_key(lm.id))
            window.values.erase(inv_depth_key(lm.id))
            lm.in_graph = False

    # ---- geometry ----------------------------------------------------------------------------
    def triangulate_new(self, window, spline, td_s: float, off_s: float) -> None:
        """Triangulate every landmark not yet in the graph from its row poses (one spline
        evaluation and one compiled triangulation for all of them); ``td_s`` the line delay
        (s/row, 0 for a global shutter), ``off_s`` the online time offset.

        A landmark that failed before is tried again even when its observations did not change:
        its verdict (parallax, depths, reprojection) depends on its row poses, which every solve
        moves (and the line delay and offset with them). On medium-1 (20 s, seed 0) such retries
        are about 12 of the 153 candidates a frame; skipping them changed the keyframe APE
        (0.788 -> 0.775 cm) and saved about 0.3 of 18 ms a frame, within the noise: they stay."""
        cands = [lm for lm in self.landmarks.values() if not lm.in_graph and len(lm.obs) >= 2]
        if not cands:
            return
        lo, hi = spline.t_min, spline.t_max
        sel, t, xy, ptr = [], [], [], [0]
        for lm in cands:
            obs = [lm.obs[f] for f in sorted(lm.obs)]   # the anchor (the first frame), then its targets
            tl = [o.t_frame_s + off_s + o.row_px * td_s for o in obs]
            if min(tl) < lo or max(tl) >= hi:
                continue
            sel.append(lm)
            t.extend(tl)
            xy.extend([o.xy for o in obs])
            ptr.append(len(t))
        if not sel:
            return
        # one evaluation serves the triangulation and the hints (the spline is evaluated time
        # by time: a pose is the same bits whether evaluated alone or in a batch)
        ev = spline.evaluate(np.array(t))
        lam = triangulate_many(*camera_poses(ev.R_W_B, ev.p_W_B, self.T_B_C), np.array(xy), np.array(ptr),
                               self.tri)
        for k, (lm, lam_i) in enumerate(zip(sel, lam)):
            if np.isnan(lam_i) and lm.p_W_hint is not None:
                # too little parallax (at rest): a re-anchored track keeps the depth it had
                a = ptr[k]   # its anchor's row pose
                lam_i = self._inverse_depth_from(ev.R_W_B[a], ev.p_W_B[a], lm.p_W_hint)
            if not np.isnan(lam_i):
                self.enter(window, lm, lam_i)

    def point_W(self, window, spline, lm: Landmark, td_s: float, off_s: float) -> np.ndarray | None:
        """World point of an in-graph landmark: its anchor ray at its inverse depth (None when
        the inverse depth is not positive)."""
        return self._anchor_points_W(window, spline, [lm], td_s, off_s)[0]

    def points_W(self, window, spline, td_s: float, off_s: float) -> dict:
        """World points of the landmarks in the graph, by feature id."""
        lms = self.in_graph()
        return {lm.id: p_W for lm, p_W in zip(lms, self._anchor_points_W(window, spline, lms, td_s, off_s))
                if p_W is not None}

    def _anchor_points_W(self, window, spline, lms: list[Landmark], td_s: float,
                         off_s: float) -> list[np.ndarray | None]:
        """:meth:`point_W` of each of ``lms``, their anchors' row poses from one spline evaluation
        (the same bits as one evaluation each: the spline is evaluated time by time)."""
        out: list[np.ndarray | None] = [None] * len(lms)
        use, t = [], []
        for k, lm in enumerate(lms):
            lam = window.values.atDouble(inv_depth_key(lm.id))
            if lam > 0:
                a = lm.obs[lm.anchor]
                use.append((k, a.xy, lam))
                t.append(a.t_frame_s + off_s + a.row_px * td_s)
        if not use:
            return out
        ev = spline.evaluate(np.array(t))
        T = self.T_B_C
        for j, (k, xy, lam) in enumerate(use):
            ray_C = np.array([xy[0], xy[1], 1.0]) / lam
            out[k] = ev.R_W_B[j] @ (T[:3, :3] @ ray_C + T[:3, 3]) + ev.p_W_B[j]
        return out

    def _inverse_depth_from(self, R_W_B: np.ndarray, p_W_B: np.ndarray, p_W: np.ndarray) -> float:
        """Inverse depth along the anchor ray, the body at ``R_W_B``, ``p_W_B`` (the anchor's row
        pose), that best places ``p_W``: 1 / its camera z, if in the depth range; else NaN."""
        T = self.T_B_C
        p_C = T[:3, :3].T @ (R_W_B.T @ (p_W - p_W_B) - T[:3, 3])
        return 1.0 / p_C[2] if self.tri.min_depth_m < p_C[2] < self.tri.max_depth_m else float("nan")

    # ---- after a solve -----------------------------------------------------------------------
    def newest_chi2(self, chi2: dict, fid: int) -> np.ndarray:
        """The chi-square (``window.observation_chi2()``) of frame ``fid``'s observations of the
        landmarks in the graph (their target observations in that frame)."""
        out = []
        for lm in self.in_graph():
            x2 = chi2.get(inv_depth_key(lm.id))
            if x2 is not None and fid in lm.obs and fid != lm.anchor:
                out.append(x2[lm.targets().index(fid)])
        return np.array(out)

    def reject_outliers(self, window, chi2: dict) -> None:
        """Depth out of range: the landmark leaves the graph; an observation failing the
        chi-square test (``CHI2_2DOF_99``; ``chi2`` is ``window.observation_chi2()``): it leaves
        its track."""
        lam_lo, lam_hi = 1.0 / self.tri.max_depth_m, 1.0 / self.tri.min_depth_m
        for lm in self.in_graph():
            lam = window.values.atDouble(inv_depth_key(lm.id))
            if not (lam_lo < lam < lam_hi):
                self.take_out(window, lm)
                continue
            x2 = chi2.get(inv_depth_key(lm.id))
            if x2 is None:
                continue
            bad = np.nonzero(x2 > CHI2_2DOF_99)[0]
            if len(bad) == 0:
                continue
            targets = lm.targets()
            for b in bad:
                del lm.obs[targets[b]]
            if len(lm.obs) < 2:
                self.take_out(window, lm)
            else:
                self.rebuild_track(window, lm)

    # ---- frames leaving ----------------------------------------------------------------------
    def drop_frame(self, window, fid: int) -> None:
        """A non-keyframe leaves: its observations go; a landmark anchored there leaves the
        graph (it is triangulated again from the rest), one with no observation left is gone."""
        for lm in list(self.landmarks.values()):
            if fid not in lm.obs:
                continue
            was_anchor = lm.anchor == fid
            del lm.obs[fid]
            if not lm.obs:
                del self.landmarks[lm.id]
            elif was_anchor:
                self.take_out(window, lm)
            elif lm.in_graph:
                self.rebuild_track(window, lm)

    def leave_with_keyframe(self, window, spline, fid: int, reanchor: bool, td_s: float,
                            off_s: float) -> tuple[list[int], list[int]]:
        """The oldest keyframe ``fid`` is marginalized: its observations go. Returns (inverse-depth
        keys to marginalize with it: landmarks anchored there and in the graph, re-anchored ids).
        With ``reanchor`` such a landmark lives on from its next observation with its world
        point as ``p_W_hint`` (VINS-Mono: its later observations are then used twice, once in
        the prior); without, its feature id is forgotten. Call :meth:`prune_reanchored` after
        the marginalization."""
        keys, reanchored = [], []
        if reanchor:   # the hints, before any observation goes
            leaving = [lm for lm in self.landmarks.values() if lm.in_graph and lm.anchor == fid]
            hints = dict(zip((lm.id for lm in leaving),
                             self._anchor_points_W(window, spline, leaving, td_s, off_s)))
        for lm in list(self.landmarks.values()):
            if fid not in lm.obs:
                continue
            if lm.anchor == fid and lm.in_graph:
                keys.append(inv_depth_key(lm.id))
                if reanchor:
                    lm.p_W_hint = hints[lm.id]
                    del lm.obs[fid]
                    lm.in_graph = False
                    reanchored.append(lm.id)
                else:
                    self.blacklist.add(lm.id)
                    del self.landmarks[lm.id]
            else:
                del lm.obs[fid]
                if not lm.obs:
                    del self.landmarks[lm.id]
        return keys, reanchored

    def prune_reanchored(self, ids: list[int]) -> None:
        """Re-anchored landmarks with fewer than two observations left are gone (their track
        factor left with the marginalization)."""
        for lid in ids:
            if len(self.landmarks[lid].obs) < 2:
                del self.landmarks[lid]
