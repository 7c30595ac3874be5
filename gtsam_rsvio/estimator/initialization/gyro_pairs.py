"""Gyro rotation between sample times and consecutive-frame observation pairs.

Shared by the camera-IMU time offset search (:mod:`.time_offset`) and the gyro-video readout
fit (:mod:`gtsam_rsvio.diagnose.gyro_readout`, whose module docstring gives the model):

- :class:`GyroRotation`: ``R_G(t)`` integrated from the first gyro sample with the bias-corrected
  rate averaged over each sample interval, ``R_G(t_{n+1}) = R_G(t_n) Exp(((w_n + w_{n+1}) / 2 - b_g)
  (t_{n+1} - t_n))``, and the geodesic between samples.
- :func:`observation_pairs`: the observations of each track in frames ``k`` and ``k + 1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from gtsam_rsvio.errors import InputError


@dataclass(frozen=True)
class PairObservations:
    """Observation pairs of the same track in consecutive frames ``pair`` and ``pair + 1``:
    raw pixels ``uv1``, ``uv2`` (N,2), normalized ``xy1``, ``xy2`` (N,2), ``pair`` (N,) int."""

    pair: np.ndarray
    uv1: np.ndarray
    uv2: np.ndarray
    xy1: np.ndarray
    xy2: np.ndarray

    def __len__(self) -> int:
        return int(self.pair.shape[0])


def observation_pairs(observations) -> PairObservations:
    """Consecutive-frame pairs of every track in ``observations`` (FrameObservations list)."""
    pair, uv1, uv2, xy1, xy2 = [], [], [], [], []
    for k in range(len(observations) - 1):
        a, b = observations[k], observations[k + 1]
        _, ia, ib = np.intersect1d(a.feature_ids, b.feature_ids, return_indices=True)
        ok = np.isfinite(a.xy_norm[ia]).all(axis=1) & np.isfinite(b.xy_norm[ib]).all(axis=1)
        ia, ib = ia[ok], ib[ok]
        pair.append(np.full(len(ia), k))
        uv1.append(a.uv_raw[ia]), uv2.append(b.uv_raw[ib]), xy1.append(a.xy_norm[ia]), xy2.append(b.xy_norm[ib])
    if not pair or sum(len(p) for p in pair) == 0:
        raise InputError("no feature is tracked between consecutive frames: nothing to fit")
    cat = np.concatenate
    return PairObservations(cat(pair).astype(np.int64), cat(uv1), cat(uv2), cat(xy1), cat(xy2))


class GyroRotation:
    """``R_G(t)`` of the module docstring from gyro samples ``t_s`` (N,), ``w`` (N,3) [rad/s]."""

    def __init__(self, t_s: np.ndarray, w_rad_s: np.ndarray):
        self.t_s = np.asarray(t_s, dtype=np.float64)
        self.w = np.asarray(w_rad_s, dtype=np.float64)
        if self.t_s.ndim != 1 or len(self.t_s) < 2 or np.any(np.diff(self.t_s) <= 0):
            raise InputError("gyro times must be at least 2 strictly increasing samples")
        self._cache: tuple[np.ndarray, tuple] | None = None   # (b_g, table): finite differences and
                                                               # bias-held solves repeat the bias

    def table(self, b_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_G at every sample time (N,3,3) with R_G(t_0) = I, the step rotation vectors
        ((w_n + w_{n+1}) / 2 - b_g) dt_n (N-1,3))``. The average, not ``w_n``: a zero-order hold
        of point samples lags by half a sample period (measured on the simulator: 2.4-2.8 ms of
        spurious time offset at 200 Hz). The last table is reused for the same ``b_g``."""
        b_g = np.asarray(b_g, dtype=np.float64)
        if self._cache is not None and np.array_equal(self._cache[0], b_g):
            return self._cache[1]
        steps_rv = (0.5 * (self.w[:-1] + self.w[1:]) - b_g) * np.diff(self.t_s)[:, None]
        steps = Rotation.from_rotvec(steps_rv).as_matrix()
        R = np.empty((len(self.t_s), 3, 3))
        R[0] = np.eye(3)
        for n in range(len(steps)):
            R[n + 1] = R[n] @ steps[n]
        self._cache = (b_g.copy(), (R, steps_rv))
        return R, steps_rv

    def at(self, table: tuple[np.ndarray, np.ndarray], t_s: np.ndarray) -> np.ndarray:
        """R_G(t) (M,3,3): ``R_G(t_n) Exp(s * step_n)``, the geodesic between the
        samples (their relative rotation is that step); times outside the samples are an error."""
        R, steps_rv = table
        t_s = np.asarray(t_s, dtype=np.float64)
        if t_s.min() < self.t_s[0] or t_s.max() > self.t_s[-1]:
            raise InputError(f"row times {t_s.min():.4f}..{t_s.max():.4f} s leave the gyro's "
                             f"{self.t_s[0]:.4f}..{self.t_s[-1]:.4f} s")
        n = np.clip(np.searchsorted(self.t_s, t_s, side="right") - 1, 0, len(self.t_s) - 2)
        s = (t_s - self.t_s[n]) / (self.t_s[n + 1] - self.t_s[n])
        return R[n] @ Rotation.from_rotvec(steps_rv[n] * s[:, None]).as_matrix()
