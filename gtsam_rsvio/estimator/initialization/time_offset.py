"""Camera-IMU time offset from zero, before the window starts: feature tracks against the gyro.

Convention (``conventions.md``): ``t_imu = t_cam + time_offset_s``; the row ``v`` of frame k is
exposed at ``t_k + v * l`` (camera clock, ``l`` the line delay [s/row]). This module finds
``time_offset_s`` over a wide range (default +-150 ms) from a few seconds of tracks and the
gyro alone (no accelerometer, no initialization, no depth), in the spirit of VINS-Mono's and
Kalibr's rotation alignment, so that the window's local refinement starts inside its basin.

Stage A, vision: one relative rotation per frame pair (k, k + m), m in ``pair_gaps`` (1, 2, 4, 8
frames: the offset's signal ``omega(t_b) - omega(t_a)`` grows with the interval, the visual
error does not). With unit bearings ``b1_i`` (frame k) and ``b2_i`` (frame k + m) of the pair's
shared tracks, the rotation ``R = R_Ca_Cb`` and the unknown translation direction ``t`` make
``b1_i``, ``R b2_i`` and ``t`` coplanar; each observation leaves the angle of ``R b2_i`` from the
plane spanned by ``t`` and ``b1_i`` (the residual of :mod:`gtsam_rsvio.diagnose.gyro_readout`):

    e_i(R, t) = n_i . (R b2_i),   n_i = (t x b1_i) / |t x b1_i|                    [rad]
    d e_i / d phi = b2_i x (R^T n_i)                  (R Exp(phi), right perturbation)
    d e_i / d t   = b1_i x (R b2_i - n_i e_i) / |t x b1_i|   (then on t's tangent plane)

Levenberg-Marquardt over the 5 unknowns of every pair at once (a pair's residuals depend only on
its own unknowns), from the rotation-only (Kabsch) fit and the eigenvector direction of
``sum c c^T``, ``c = unit(b1 x R b2)``; Cauchy weights, their scale annealed from 3 robust sigmas
of the pair's residuals down to ``cauchy_px``. A rotation-only fit is biased by translation (the
parallax of near points: 20-45 mrad over 8 frames on the simulator), this one is not; the
translation direction is eliminated from the information by its Schur complement, so ``H``
says which axes a translation can mimic.

Stage B, gyro: ``R_B(t)`` integrated exactly between gyro samples (:class:`GyroRotation`). For
a candidate offset ``d`` and gyro bias ``b_g`` (a nuisance, first order, eliminated in closed form)

    r_k(d, b_g) = Log( (R_B_C R_k R_B_C^T)^T  R_B(ta_k + d)^T R_B(tb_k + d) ) - b_g (tb_k - ta_k)
    S(d) = min_b sum_k rho(r_k^T W_k r_k),   W_k = (sigma_vis^2 H_k^-1 + sigma_floor^2 I)^-1 (body frame)

(``rho`` Cauchy; ``sigma_floor`` covers gyro noise, interpolation and model error). ``S`` is
evaluated on a grid (``grid_step_s`` over +-``search_range_s``, pairs of ``coarse_gaps`` only), then
on every pair on a local grid (``local_step_s``) around the coarse minimum, and refined by Brent's
method between the local minimum's neighbours with the robust weights frozen; the standard error
is ``sqrt(2 s^2 / S''(d))`` (central difference; ``s^2 = S_min / dof``: the residual scale measured).

Rolling shutter. With a known line delay ``l > 0`` the first pass places each pair at the mean
row times ``ta_k = t_k + vbar l``; then every bearing is rotated to its frame's first-row time
with the gyro at the coarse offset, ``b' = R_C(t_k)^T R_C(t_k + v l) b`` (``R_C = R_B R_B_C``), stage
A is re-fitted from its rotations and stage B uses ``ta_k = t_k``, ``tb_k = t_k+m``. Without this
the mean-row placement leaves a bias of 0.5-2 ms on the simulator's 14 ms readout (the skew
interacts with the eliminated translation); with it, 0.0-0.2 ms (``benchmarks/time_offset.py``).
With an unknown line delay (``line_delay_s=None``) it is a nuisance: the coarse pass ignores
the rows (``l = 0``: its offset is the mean row's, ``offset + vbar l``), then stage A is re-fitted
on the long pairs (``line_delay_gaps``; the change of the readout's skew between their frames is
what the two-view model can not absorb) for bearings unrolled with candidate ``l`` in
``[0, frame period / rows]`` (``d = d_mean_row - vbar l``), and its robust cost minimized (a grid of
``line_delay_grid`` values and a parabola, twice; measured: within 1-10 us of 29.47 us on the
simulator). The first-row offset then carries the line delay's error times ``vbar`` (1 us is 0.24
ms at row 240); the mean row's offset does not: :meth:`TimeOffsetEstimate.offset_for_line_delay`
converts the result for another line delay. ``estimate_line_delay=False`` stops after the coarse
pass's mean-row offset (its skew bias left: up to ~2 ms on the simulator).

Quality and verdict. ``peak_correlation``: the correlation of the camera's and the gyro's rate
vectors ``theta_k / (tb_k - ta_k)`` (bias removed) at the solution; on the coarse grid, the
second-best correlation peak outside the main lobe and its offset. Robust scale of stage B: the
Cauchy scale is the whitened unit times ``kappa``, the median of ``r^T W r`` at the best
candidate over the chi-square(3) median, shared by all candidates (real tracks err beyond the
floor; otherwise every pair is an outlier and the cost is flat). ``separation``: the coarse
cost of the best local minimum at least ``ambiguity_separation_s`` from the best one, minus the
best's, in residual variances (``S_min / dof``: a chi-square difference); ``cost_ratio`` the
plain ratio. ``rate_variation_rad_s``: the RMS of the gyro rate's deviation from its mean over the
consecutive pairs (a constant rate, or none, determines no offset). Not ``ok``, with the reason:
too few usable frame pairs; too little rotation; an ambiguous peak (``separation`` below
``min_separation``); a poor fit; the minimum at the edge of the range; a standard error above
``max_std_s``.

Cost (process CPU, 5 s of 20 Hz frames with 150 tracks, this 2-core machine shared): median
0.50 s (max 0.80) with the line delay given, 0.78 s (max 1.25) with it unknown; EuRoC's 24
tracks per frame: 0.18 s (``benchmarks/time_offset.py``).

Limits (measured, ``benchmarks/time_offset.py``; numbers there):
- Short pairs at low parallax: when the translation is not separable from a rotation (0.5 px
  noise, a few cm between frames), the two-view fit falls back towards the rotation-only one and
  the rotation about the camera's x and y axes carries ``v / depth`` (0.02-0.03 rad/s on the
  synthetic test's consecutive pairs). Its mean goes into the gyro bias estimate (which is a
  nuisance, not a calibration); the long pairs carry most of the offset's information.
- Unknown line delay: the split between offset and line delay is the weak direction. The mean
  row's offset (``mean_row_offset_s``) is determined about as well as with a known line delay
  (simulator, 5 s, seeds 1-2: within 0.13 ms on fast/medium, 0.73 ms on slow); the line delay
  itself came out 5-16 us low on fast-2, medium-2 and slow-2 (translation during the readout is
  not modelled), moving the first-row ``offset_s`` by up to 2.6 ms (5.7 ms on slow-2). Give the
  line delay when it is known; otherwise start the window from the pair ``(offset_s,
  line_delay_s)``, which puts the mean row at the right time, and let it separate them.
- Translation during the readout is not modelled (the unrolling rotates only).
- A rate that barely varies (hover, constant yaw) determines no offset: the verdict says so;
  call again on a later stretch (EuRoC V1_01's first 5 s are static).
- Real EuRoC V1_01 (eqvio tracks, global shutter): the gyro gives 0.36 +- 0.22 ms over 6-30 s
  (the ok 2-5 s windows -0.7 .. +0.6 ms), the ground truth's orientation used as the gyro 1.46 ms;
  not the 3.69 ms of ``docs/model-study.md`` (a fit of rotation and translation against a 0.1 s
  spline through the 20 Hz ground truth). :mod:`gtsam_rsvio.diagnose.gyro_readout`'s joint fit
  agrees with this module (-0.5 .. +0.3 ms on 2 s clips, line delay held at 0).
- Tracks of the front end on the simulator's fast-1 images read +0.22-0.32 ms (feature mode:
  0.02 ms): a tracking lag along the image motion is a time offset to this method (and to the
  window).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from gtsam_rsvio.errors import ConfigError, InputError
from gtsam_rsvio.estimator.initialization.gyro_pairs import GyroRotation, observation_pairs
from gtsam_rsvio.timeutil import to_rel_s


@dataclass(frozen=True)
class TimeOffsetConfig:
    search_range_s: float = 0.15          # offsets searched: -range .. +range, s
    grid_step_s: float = 0.002            # coarse grid step, s
    coarse_gaps: tuple = (1, 2)           # pair gaps [frames] the coarse grid uses
    fine_gaps: tuple = (1, 2, 4, 8)       # ... and the local search and refinement
    local_step_s: float = 0.001           # local search around the coarse minimum, on every pair
    local_half_width_steps: int = 4
    local_max_walks: int = 6              # re-centre the local grid while its minimum is at an edge
    min_pairs: int = 10                   # usable consecutive frame pairs below: not ok
    min_features_per_pair: int = 8        # shared tracks a pair needs (5 unknowns: rotation + direction)
    pair_gaps: tuple = (1, 2, 4, 8)       # frame pairs (k, k + m) compared, m in frames
    cauchy_px: float = 1.0                # stage A robust scale, px at the focal length
    gauss_newton_iterations: int = 8      # stage A (Levenberg-Marquardt)
    unroll_rolling_shutter: bool = True   # known line delay: bearings to first-row time, pairs re-fitted
    unrolled_iterations: int = 4          # stage A iterations after the unrolling (warm start)
    estimate_line_delay: bool = True      # line delay unknown (None): estimated as a nuisance
    max_readout_fraction: float = 1.0     # its search range: 0 .. this x frame period / rows
    line_delay_gaps: tuple = (4, 8)       # pair gaps [frames] whose stage-A cost the search uses
    line_delay_grid: int = 4              # its first values, evenly spaced (then a parabola, twice)
    line_delay_iterations: int = 2        # stage A iterations per value (warm start)
    sigma_floor_rad: float = 3e-4         # per-pair rotation error added to the visual one, rad
    min_rate_variation_rad_s: float = 0.05  # RMS deviation of the gyro rate from its mean, rad/s
    ambiguity_separation_s: float = 0.02  # minima nearer than this to the best are its basin, s
    min_separation: float = 25.0          # second minimum's cost above the best's, in residual
                                          # variances (a chi-square difference: 25 = "5 sigma")
    min_correlation: float = 0.9          # camera-vs-gyro rate correlation at the solution
    max_std_s: float = 0.001              # standard error above this: not ok, s (1 ms: 3 sigma inside
                                          # the window's basin of a few ms; the simulator: <= 0.97 ms)

    def __post_init__(self):
        if not (self.search_range_s > 0 and 0 < self.grid_step_s < self.search_range_s):
            raise ConfigError(f"need 0 < grid_step_s ({self.grid_step_s}) < search_range_s ({self.search_range_s})")
        if self.min_pairs < 3 or self.min_features_per_pair < 5:
            raise ConfigError("min_pairs must be >= 3 and min_features_per_pair >= 5")


@dataclass(frozen=True)
class TimeOffsetEstimate:
    """Result of :func:`calibrate_time_offset` (seconds, radians; ``t_imu = t_cam + offset_s``)."""

    offset_s: float                       # NaN when nothing could be fitted
    std_s: float                          # formal standard error (residual scale measured)
    ok: bool
    reason: str                           # "" when ok, else why not
    peak_correlation: float               # camera vs gyro rate vectors at offset_s
    second_peak_correlation: float        # best correlation outside the main lobe
    second_peak_offset_s: float
    cost_ratio: float                     # coarse cost of the second minimum / the best one (>= 1)
    separation: float                     # (second - best) coarse cost / residual variance
    rotation_rad: float                   # integral of |omega| over the frames' span
    rate_variation_rad_s: float           # RMS of the gyro rate's deviation from its mean
    gyro_bias_rad_s: tuple                # nuisance estimate (3,)
    n_pairs: int
    n_frames: int
    line_delay_s: float                   # line delay the row times used (given, or estimated)
    line_delay_estimated: bool            # True: not given, estimated here (nuisance; no std)
    mean_row_px: float                    # mean observation row (offset_for_line_delay)
    residual_rms_rad: float               # RMS of |r_k| at the solution (inlier pairs)
    compute_s: float                      # wall time of the call, s
    cpu_s: float                          # process CPU time of the call, s
    grid_offsets_s: np.ndarray = field(repr=False, default=None)
    grid_cost: np.ndarray = field(repr=False, default=None)
    grid_correlation: np.ndarray = field(repr=False, default=None)

    @property
    def verdict(self) -> str:
        return "ok" if self.ok else self.reason

    @property
    def mean_row_offset_s(self) -> float:
        """The offset of the mean observation row, ``offset_s + mean_row_px * line_delay_s``: what
        the data determine when the line delay is unknown (its standard error is ``std_s``)."""
        return self.offset_s + self.mean_row_px * self.line_delay_s

    def offset_for_line_delay(self, line_delay_s: float) -> float:
        """The first-row offset for another line delay: the mean row's time is what the data fix,
        ``offset + mean_row * l`` (see the module docstring's limits)."""
        return self.offset_s - (line_delay_s - self.line_delay_s) * self.mean_row_px


def _not_ok(reason, n_frames, n_pairs=0, t0=None, **kw) -> TimeOffsetEstimate:
    nan = float("nan")
    base = dict(offset_s=nan, std_s=nan, ok=False, reason=reason, peak_correlation=nan,
                second_peak_correlation=nan, second_peak_offset_s=nan, cost_ratio=nan, separation=nan,
                rotation_rad=nan, rate_variation_rad_s=nan, gyro_bias_rad_s=(nan, nan, nan), n_pairs=n_pairs,
                n_frames=n_frames,
                line_delay_s=nan, line_delay_estimated=False, mean_row_px=nan, residual_rms_rad=nan,
                compute_s=0.0 if t0 is None else time.perf_counter() - t0[0],
                cpu_s=0.0 if t0 is None else time.process_time() - t0[1])
    base.update(kw)
    return TimeOffsetEstimate(**base)


# ---------------------------------------------------------------- stage A: camera rotations

def _unit(x):
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-15)


def _segment_sum(x, starts):
    """Sums of ``x`` (N, ...) over contiguous segments beginning at ``starts``."""
    return np.add.reduceat(x, starts, axis=0)


def _segment_median(x, seg, starts):
    """Median of ``x`` (N,) over each contiguous segment (the lower middle element)."""
    order = np.lexsort((x, seg))
    counts = np.diff(np.r_[starts, len(x)])
    return x[order[starts + (counts - 1) // 2]]


def _plane_residuals(R, t, b1, b2, seg):
    """``e_i`` of the module docstring (rad) for per-pair rotations ``R`` (P,3,3) and unit
    translation directions ``t`` (P,3), with the Jacobians ``d e / d phi`` (N,3) (``R Exp(phi)``)
    and ``d e / d t`` (N,3) (of the unnormalized direction; the caller projects on its tangent).
    (The algebraic epipolar residual ``(t x b1) . R b2`` converges faster from the Kabsch start
    but gave 10-40 % larger offset standard errors on the simulator: not used.)"""
    d2 = np.einsum("nij,nj->ni", R[seg], b2)
    u = np.cross(t[seg], b1)
    nu = np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-15)
    n = u / nu
    e = np.einsum("ni,ni->n", n, d2)
    J_phi = np.cross(b2, np.einsum("nji,nj->ni", R[seg], n))          # -n^T R [b2]x
    g_u = (d2 - n * e[:, None]) / nu                                  # d e / d u
    J_t = np.cross(b1, g_u)                                           # u = -[b1]x t: g_u^T (-[b1]x)
    return e, J_phi, J_t


def _eliminated_direction(R, b1, b2, seg, starts, w):
    """The translation direction minimizing ``sum w (c . t)^2``, ``c = unit(b1 x R b2)`` (the
    eigenvector of the smallest eigenvalue): the start of each pair's direction."""
    c = _unit(np.cross(b1, np.einsum("nij,nj->ni", R[seg], b2)))
    M = _segment_sum(w[:, None, None] * c[:, :, None] * c[:, None, :], starts) + 1e-15 * np.eye(3)
    return np.linalg.eigh(M)[1][:, :, 0]


def _tangent_basis(t):
    """(P,3,2) orthonormal basis of the plane orthogonal to each unit ``t``."""
    a = np.where(np.abs(t[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = _unit(np.cross(t, a))
    e2 = np.cross(t, e1)
    return np.stack([e1, e2], axis=2)


def _kabsch(b1, b2, starts):
    """Per pair, the rotation ``R`` minimizing ``sum |b1 - R b2|^2`` (rotation only)."""
    M = _segment_sum(b1[:, :, None] * b2[:, None, :], starts)
    U, _, Vt = np.linalg.svd(M)
    D = np.ones((len(M), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ (D[:, :, None] * Vt)


class PairRotations(NamedTuple):
    """Stage A's result (see :func:`camera_pair_rotations`)."""

    R: np.ndarray            # (P,3,3) R_Ca_Cb
    H: np.ndarray            # (P,3,3) marginal information of the rotation (times sigma^2)
    sigma: float             # robust residual scale, rad
    weights: np.ndarray      # (N,) final Cauchy weights
    cost: float              # robust cost


def camera_pair_rotations(b1, b2, seg, starts, cauchy_rad, iterations=10, R_start=None) -> PairRotations:
    """Stage A: per pair, ``R_Ca_Cb`` (P,3,3) mapping frame b's bearings into frame a and the
    translation direction, by Levenberg-Marquardt on the 5 unknowns of each pair at once
    (rotation right-perturbed, direction on its tangent plane), Cauchy weights re-computed every
    iteration (their scale annealed from the residual level down, see ``pair_scale``), from
    the rotation-only (Kabsch) fit or ``R_start``. Returns the rotations, their marginal
    information ``H`` (P,3,3; the direction eliminated by its Schur complement; in rad^-2 times
    sigma^2), the robust residual scale ``sigma`` [rad], the final Cauchy weights (N,) and the
    robust cost (scale ``cauchy_rad``)."""
    R = _kabsch(b1, b2, starts) if R_start is None else R_start.copy()
    w = np.ones(len(b1))
    t = _eliminated_direction(R, b1, b2, seg, starts, w)
    P = len(starts)
    lam = np.full(P, 1e-3)
    eye5 = np.eye(5)

    def system(R, t, w):
        e, J_phi, J_t = _plane_residuals(R, t, b1, b2, seg)
        B = _tangent_basis(t)
        J = np.concatenate([J_phi, np.einsum("ni,nij->nj", J_t, B[seg])], axis=1)     # (N,5)
        return e, J, B

    def robust_cost(e, scale):
        u = e / scale[seg]
        return _segment_sum(np.log1p(u * u), starts)

    def pair_scale(e):
        """Annealed Cauchy scale: 3 robust sigmas of the pair's residuals at the start, halved
        every iteration down to ``cauchy_rad`` (from the rotation-only start most residuals are
        large; a fixed small scale would down-weight them all and creep)."""
        return np.maximum(cauchy_rad, 3 * 1.4826 * _segment_median(np.abs(e), seg, starts))

    e, J, B = system(R, t, w)
    scale = None
    for it in range(iterations):
        scale = pair_scale(e) if scale is None else np.maximum(cauchy_rad, 0.5 * scale)
        cost = robust_cost(e, scale)
        u = e / scale[seg]
        w = 1.0 / (1.0 + u * u)
        H = _segment_sum(w[:, None, None] * J[:, :, None] * J[:, None, :], starts)
        g = _segment_sum((w * e)[:, None] * J, starts)
        diag = np.einsum("pii->pi", H)
        Hd = H + (lam[:, None] * (diag + 1e-12))[:, :, None] * eye5
        step = -np.linalg.solve(Hd, g[:, :, None])[:, :, 0]
        R_new = R @ Rotation.from_rotvec(step[:, :3]).as_matrix()
        t_new = _unit(t + np.einsum("pij,pj->pi", B, step[:, 3:]))
        e_new, J_new, B_new = system(R_new, t_new, w)
        better = robust_cost(e_new, scale) <= cost
        R[better], t[better], B[better] = R_new[better], t_new[better], B_new[better]
        ob = better[seg]
        e, J = np.where(ob, e_new, e), np.where(ob[:, None], J_new, J)
        lam = np.where(better, np.maximum(lam / 10, 1e-7), lam * 10)
        if np.max(np.abs(step)) < 1e-9:
            break
    u = e / cauchy_rad
    w = 1.0 / (1.0 + u * u)
    H = _segment_sum(w[:, None, None] * J[:, :, None] * J[:, None, :], starts)
    Htt = H[:, 3:, 3:] + 1e-9 * np.trace(H, axis1=1, axis2=2)[:, None, None] * np.eye(2)
    H_rot = H[:, :3, :3] - H[:, :3, 3:] @ np.linalg.solve(Htt, H[:, 3:, :3])
    sigma = 1.4826 * float(np.median(np.abs(e)))
    return PairRotations(R, H_rot, max(sigma, 1e-6), w, float(np.sum(np.log1p((e / cauchy_rad) ** 2))))


def frame_pairs(observations, gaps) -> tuple[np.ndarray, np.ndarray, list]:
    """Pairs of frames ``(k, k + m)`` for every gap ``m`` in ``gaps``: the frame indices ``a``, ``b``
    (P,) and, per pair, ``(uv1, uv2, xy1, xy2)`` of its shared tracks (consecutive pairs of every
    ``m``-th frame, :func:`observation_pairs`)."""
    fa, fb, obs = [], [], []
    n = len(observations)
    for m in gaps:
        for j in range(min(m, n - 1)):
            sub = observations[j::m]
            if len(sub) < 2:
                continue
            try:
                p = observation_pairs(sub)
            except InputError:
                continue
            brk = np.flatnonzero(np.r_[True, np.diff(p.pair) != 0, True])
            for s, e in zip(brk[:-1], brk[1:]):
                i = int(p.pair[s])
                fa.append(j + i * m), fb.append(j + (i + 1) * m)
                obs.append((p.uv1[s:e], p.uv2[s:e], p.xy1[s:e], p.xy2[s:e]))
    return np.array(fa, dtype=np.int64), np.array(fb, dtype=np.int64), obs


# ---------------------------------------------------------------- stage B: gyro comparison

class _GyroComparison:
    """Residuals ``r_k(d)`` for a batch of candidate offsets, bias eliminated (module docstring)."""

    def __init__(self, gyro: GyroRotation, ta, tb, R_cam_B, L):
        self.gyro, self.ta, self.tb = gyro, ta, tb
        self.table = gyro.table(np.zeros(3))
        self.R_cam_B_T = np.transpose(R_cam_B, (0, 2, 1))
        self.L = L                      # (P,3,3) whitening: L^T L = W
        self.dt = tb - ta
        self.theta_cam = Rotation.from_matrix(R_cam_B).as_rotvec()

    def raw(self, d: np.ndarray) -> np.ndarray:
        """``r_k(d, 0)`` (D,P,3)."""
        d = np.atleast_1d(d)
        D, P = len(d), len(self.ta)
        Ra = self.gyro.at(self.table, (self.ta[None] + d[:, None]).ravel()).reshape(D, P, 3, 3)
        Rb = self.gyro.at(self.table, (self.tb[None] + d[:, None]).ravel()).reshape(D, P, 3, 3)
        Rg = np.transpose(Ra, (0, 1, 3, 2)) @ Rb
        E = self.R_cam_B_T[None] @ Rg
        return Rotation.from_matrix(E.reshape(-1, 3, 3)).as_rotvec().reshape(D, P, 3)

    def gyro_rotvec(self, d: float) -> np.ndarray:
        """``Log(R_B(ta + d)^T R_B(tb + d))`` (P,3), no bias removed."""
        Ra = self.gyro.at(self.table, self.ta + d)
        Rb = self.gyro.at(self.table, self.tb + d)
        return Rotation.from_matrix(np.transpose(Ra, (0, 2, 1)) @ Rb).as_rotvec()

    def solve(self, r, w):
        """Bias per candidate (D,3) minimizing ``sum_k w_k |L_k (r_k - b dt_k)|^2``, and the whitened
        residuals (D,P,3)."""
        W = np.transpose(self.L, (0, 2, 1)) @ self.L                       # (P,3,3)
        A = np.einsum("dp,pij->dij", w * self.dt[None] ** 2, W)
        y = np.einsum("dp,pij,dpj->di", w * self.dt[None], W, r)
        b = np.linalg.solve(A + 1e-12 * np.eye(3), y[:, :, None])[:, :, 0]
        z = np.einsum("pij,dpj->dpi", self.L, r - b[:, None, :] * self.dt[None, :, None])
        return b, z

    def robust(self, d, iterations=3, w_fixed=None):
        """Cauchy cost (D,), the weights (D,P), the bias (D,3) and the whitened residuals. The
        Cauchy scale is ``kappa`` times the whitened unit, one ``kappa`` for all candidates: the
        median of ``q = |L r|^2`` at the candidate where it is smallest over the median of a
        chi-square with 3 degrees of freedom (2.366), so that a model error beyond the floor
        (measured on the front end's tracks) does not make every pair an outlier. With
        ``w_fixed``: the weighted least-squares cost with those weights."""
        r = self.raw(d)
        if w_fixed is not None:
            w = np.broadcast_to(w_fixed, r.shape[:2])
            b, z = self.solve(r, w)
            return np.sum(w * np.sum(z * z, axis=2), axis=1), w, b, z, r
        w = np.ones(r.shape[:2])
        kappa = None
        for _ in range(iterations):
            b, z = self.solve(r, w)
            q = np.sum(z * z, axis=2)
            if kappa is None:
                kappa = max(float(np.min(np.median(q, axis=1))) / 2.366, 1e-12)
            w = 1.0 / (1.0 + q / kappa)
        return np.sum(np.log1p(q / kappa), axis=1), w, b, z, r

    def correlation(self, r, b):
        """Correlation of the camera's and the gyro's rate vectors (D,)."""
        wc = self.theta_cam / self.dt[:, None]                                 # (P,3)
        # gyro rotation vector = camera's composed with the residual; to first order their sum
        wg = (self.theta_cam[None] + r - b[:, None, :] * self.dt[None, :, None]) / self.dt[None, :, None]
        ac = wc - wc.mean(axis=0)
        ag = wg - wg.mean(axis=1, keepdims=True)
        num = np.einsum("pi,dpi->d", ac, ag)
        return num / np.sqrt(np.sum(ac * ac) * np.sum(ag * ag, axis=(1, 2)) + 1e-300)


def _comparison(gyro, ta, tb, R_cam, H, sigma_vis, R_B_C, sigma_floor_rad) -> "_GyroComparison":
    """Stage B's residuals for pair rotations ``R_cam`` (camera frame) placed at ``ta``, ``tb``:
    rotations and information to the body frame, the floor added, whitened."""
    R_cam_B = R_B_C[None] @ R_cam @ R_B_C.T[None]
    cov_C = sigma_vis ** 2 * np.linalg.inv(H + 1e-12 * np.eye(3))
    cov_B = R_B_C[None] @ cov_C @ R_B_C.T[None] + sigma_floor_rad ** 2 * np.eye(3)
    C = np.linalg.cholesky(np.linalg.inv(cov_B))                      # W = C C^T
    return _GyroComparison(gyro, ta, tb, R_cam_B, np.transpose(C, (0, 2, 1)))   # L^T L = W


def _unroll(b, t_frame, rows, d, l, gyro, b_g, R_B_C):
    """Bearings ``b`` (N,3) observed at rows ``rows`` rotated to their frame's first-row time:
    ``R_C(t_k)^T R_C(t_k + v l) b = Exp(theta_C) b``, ``R_C = R_B R_B_C``, with the gyro at offset
    ``d``: ``theta_B = (omega(t_k + d + v l / 2) - b_g) v l`` (the rate at the middle of the
    interval, exact to second order in it: a few ms), ``theta_C = R_B_C^T theta_B``, Rodrigues to
    second order (``|theta| < 0.05 rad``)."""
    dt = rows * l
    tm = t_frame + d + 0.5 * dt
    w = np.column_stack([np.interp(tm, gyro.t_s, gyro.w[:, a]) for a in range(3)]) - b_g
    th = (w * dt[:, None]) @ R_B_C                                     # rows: R_B_C^T theta_B
    tb = np.cross(th, b)
    return b + tb + 0.5 * np.cross(th, tb)


def _parabola_search(fun, lo, hi, n=4):
    """Minimum of a scalar ``fun`` on ``[lo, hi]``: ``n`` evenly spaced values, a parabola through
    the best and its neighbours (at a bound: through the bound, its neighbour and their middle),
    then once more on a third of the spacing around its vertex, inside the bounds."""
    x = np.linspace(lo, hi, n)
    y = np.array([fun(v) for v in x])
    k = int(np.argmin(y))
    h = x[1] - x[0]
    if k in (0, n - 1):
        j = 1 if k == 0 else n - 2
        xm = 0.5 * (x[k] + x[j])
        x0 = float(np.clip(_vertex(xm, 0.5 * (x[j] - x[k]), y[k], fun(xm), y[j]), min(x[k], x[j]), max(x[k], x[j])))
    else:
        x0 = _vertex(x[k], h, y[k - 1], y[k], y[k + 1])
    h /= 3
    c = float(np.clip(x0, lo + h, hi - h))
    ys = [fun(v) for v in (c - h, c, c + h)]
    return float(np.clip(_vertex(c, h, *ys), lo, hi))


def _vertex(x1, h, y0, y1, y2):
    den = y0 - 2 * y1 + y2
    return x1 if den <= 0 else x1 + 0.5 * h * (y0 - y2) / den


def _refine(comp, d0, span):
    """Brent's method on ``S(d)`` in ``span`` with the robust weights frozen (re-weighted once at
    the first solution), and the standard error ``sqrt(2 s^2 / S'')`` (module docstring)."""
    w_fix = comp.robust(np.array([d0]))[1][0]

    def S(d):
        return float(comp.robust(np.array([d]), w_fixed=w_fix)[0][0])

    d_hat = d0
    for _ in range(2):
        d_hat = float(minimize_scalar(S, bounds=span, method="bounded", options={"xatol": 1e-6}).x)
        w_fix = comp.robust(np.array([d_hat]))[1][0]
    h = 5e-4
    S0 = S(d_hat)
    curv = (S(d_hat + h) - 2 * S0 + S(d_hat - h)) / h ** 2
    dof = max(1.0, 3 * float(np.sum(w_fix)) - 4)
    std = float(np.sqrt(2 * (S0 / dof) / curv)) if curv > 0 else float("inf")
    return d_hat, std, w_fix


def _basins(cost: np.ndarray, best: int) -> tuple[int, int]:
    """Index range [lo, hi] of the basin of ``best`` (monotone descent to it from both sides)."""
    lo = best
    while lo > 0 and cost[lo - 1] >= cost[lo]:
        lo -= 1
    hi = best
    while hi < len(cost) - 1 and cost[hi + 1] >= cost[hi]:
        hi += 1
    return lo, hi


def _local_minima(c: np.ndarray) -> np.ndarray:
    i = np.arange(1, len(c) - 1)
    m = i[(c[i] < c[i - 1]) & (c[i] <= c[i + 1])]
    return m


def _focal_from_observations(observations) -> float:
    """Focal length [px] from the raw pixels against the normalized coordinates (a line fit per
    axis over every observation; distortion makes it approximate, enough for a robust scale)."""
    uv = np.concatenate([o.uv_raw for o in observations])
    xy = np.concatenate([o.xy_norm for o in observations])
    ok = np.isfinite(xy).all(axis=1) & np.isfinite(uv).all(axis=1)
    f = []
    for a in range(2):
        x, y = xy[ok, a], uv[ok, a]
        if len(x) > 2 and np.ptp(x) > 0:
            f.append(np.polyfit(x, y, 1)[0])
    return float(np.mean(np.abs(f))) if f else 500.0


class _Coarse(NamedTuple):
    grid: np.ndarray
    cost: np.ndarray
    correlation: np.ndarray
    i0: int
    d0: float
    b0: np.ndarray
    second_offset_s: float           # second-best minimum >= ambiguity_separation_s away (NaN: none)
    cost_ratio: float
    separation: float
    second_correlation: float
    second_correlation_offset_s: float


def _coarse_search(coarse: "_GyroComparison", cfg: TimeOffsetConfig) -> _Coarse:
    """The grid over +-``search_range_s``, its best point and the quality of its peak."""
    n_half = int(round(cfg.search_range_s / cfg.grid_step_s))
    grid = np.arange(-n_half, n_half + 1) * cfg.grid_step_s
    cost, w_grid, b_grid, _, r_grid = coarse.robust(grid)
    corr = coarse.correlation(r_grid, b_grid)
    i0 = int(np.argmin(cost))
    # the second-best minimum at least ambiguity_separation_s away (nearer ones are the same
    # basin: the coarse pass's rolling-shutter placement can split it by a few ms)
    outside = [m for m in _local_minima(cost) if abs(grid[m] - grid[i0]) >= cfg.ambiguity_separation_s]
    m2 = min(outside, key=lambda m: cost[m]) if outside else None
    nan, inf = float("nan"), float("inf")
    dof = max(1.0, 3 * float(np.sum(w_grid[i0])) - 4)
    clo, chi = _basins(-corr, int(np.argmax(corr)))
    cmax = [m for m in _local_minima(-corr) if m < clo or m > chi]
    j2 = max(cmax, key=lambda m: corr[m]) if cmax else None
    return _Coarse(grid, cost, corr, i0, float(grid[i0]), b_grid[i0],
                   float(grid[m2]) if m2 is not None else nan,
                   float(cost[m2] / max(cost[i0], 1e-300)) if m2 is not None else inf,
                   float((cost[m2] - cost[i0]) / (cost[i0] / dof)) if m2 is not None else inf,
                   float(corr[j2]) if j2 is not None else nan, float(grid[j2]) if j2 is not None else nan)


def _verdict(cfg: TimeOffsetConfig, rate_var: float, cg: _Coarse, corr_hat: float, d_hat: float,
             std: float) -> str:
    """"" when the offset is determined, else why not (module docstring)."""
    if rate_var < cfg.min_rate_variation_rad_s:
        return f"too little rotation (rate variation {rate_var:.3f} < {cfg.min_rate_variation_rad_s} rad/s)"
    if cg.separation < cfg.min_separation:
        return (f"ambiguous peak (second minimum at {cg.second_offset_s * 1e3:.0f} ms only {cg.separation:.1f} "
                f"residual variances above the best, < {cfg.min_separation})")
    if corr_hat < cfg.min_correlation:
        return f"poor fit (rate correlation {corr_hat:.3f} < {cfg.min_correlation})"
    if cg.i0 in (0, len(cg.grid) - 1) or abs(d_hat) > cfg.search_range_s - cfg.local_step_s:
        return f"minimum at the edge of the search range (+-{cfg.search_range_s} s)"
    if not std <= cfg.max_std_s:
        return f"offset not determined (std {std * 1e3:.2f} ms > {cfg.max_std_s * 1e3:.2f} ms)"
    return ""


# ---------------------------------------------------------------- entry point

def calibrate_time_offset(observations, imu, R_B_C: np.ndarray, line_delay_s: float | None = None,
                          image_height: int | None = None, focal_px: float | None = None,
                          config: TimeOffsetConfig = TimeOffsetConfig()) -> TimeOffsetEstimate:
    """Camera-IMU offset ``t_imu = t_cam + offset_s`` from ``observations`` (consecutive
    :class:`FrameObservations`, a few seconds), ``imu`` (:class:`ImuSamples`, its gyro covering the
    frames +- ``search_range_s``; pairs not covered are dropped) and the camera-to-body rotation
    ``R_B_C``. ``line_delay_s`` [s/row]: the row times (None: unknown, estimated as a nuisance, or
    with ``estimate_line_delay=False`` rows ignored and the mean row's offset returned: module
    docstring). ``image_height`` [rows] bounds the readout (the gyro's end and the line delay's
    search; default: the largest row observed); ``focal_px`` (default: fitted from ``uv_raw``
    against ``xy_norm``) scales the robust threshold.

    The frames' ``t_ns`` are the camera's own stamps (no offset applied): the result is the whole
    offset, not a correction to ``CameraCalibration.time_offset_s``. Typical use, before or at
    initialization, retried on later stretches until ``ok``::

        est = calibrate_time_offset(frames_2_to_5_s, seq.imu, cal.T_B_C[:3, :3], cal.line_delay_s,
                                    cal.camera.height)
        if est.ok:
            cal = dataclasses.replace(cal, time_offset_s=est.offset_s)
            # line delay unknown: est.line_delay_s (estimated) goes with est.offset_s

    Returns a :class:`TimeOffsetEstimate`; ``ok`` False with a ``reason`` when the data do not
    determine the offset. Malformed input (fewer than 2 frames, unsorted times, a wrong
    ``R_B_C``) raises :class:`InputError`."""
    t_start = (time.perf_counter(), time.process_time())
    cfg = config
    observations = list(observations)
    n_frames = len(observations)
    if n_frames < 2:
        raise InputError(f"time offset: {n_frames} frame(s) given, at least 2 consecutive frames are needed")
    R_B_C = np.asarray(R_B_C, dtype=np.float64)
    if R_B_C.shape == (4, 4):
        R_B_C = R_B_C[:3, :3]
    if R_B_C.shape != (3, 3) or not np.allclose(R_B_C.T @ R_B_C, np.eye(3), atol=1e-6):
        raise InputError(f"time offset: R_B_C must be a 3x3 rotation, got shape {R_B_C.shape}")
    t_ns = np.array([o.t_ns for o in observations], dtype=np.int64)
    if np.any(np.diff(t_ns) <= 0):
        k = int(np.flatnonzero(np.diff(t_ns) <= 0)[0])
        raise InputError(f"time offset: frame times not increasing at frame {k + 1} ({t_ns[k]} -> {t_ns[k + 1]} ns)")
    l = 0.0 if line_delay_s is None else float(line_delay_s)
    if not np.isfinite(l) or l < 0:
        raise InputError(f"time offset: line_delay_s must be >= 0 or None, got {line_delay_s!r}")
    t0_ns = int(t_ns[0])
    tf = to_rel_s(t_ns, t0_ns)
    gyro_t = to_rel_s(imu.t_ns, t0_ns)
    pad = cfg.search_range_s + 0.05
    a = max(0, int(np.searchsorted(gyro_t, tf[0] - pad)) - 1)
    b = min(len(gyro_t), int(np.searchsorted(gyro_t, tf[-1] + pad + 0.05)) + 1)
    if b - a < 2:
        return _not_ok("no gyro samples around the frames", n_frames, t0=t_start)
    gyro = GyroRotation(gyro_t[a:b], np.asarray(imu.gyro_rad_s, dtype=np.float64)[a:b])

    fa, fb, pobs = frame_pairs(observations, cfg.pair_gaps)
    if not pobs:
        return _not_ok("no feature is tracked between frames", n_frames, t0=t_start)
    rows = np.concatenate([np.r_[o[0][:, 1], o[1][:, 1]] for o in pobs])
    max_row = float(np.nanmax(rows)) if image_height is None else float(image_height)
    # pairs with enough shared tracks, whose shifted intervals stay inside the gyro
    counts = np.array([len(o[0]) for o in pobs])
    lo_t = gyro.t_s[0] + cfg.search_range_s
    hi_t = gyro.t_s[-1] - cfg.search_range_s - l * max_row
    good = (counts >= cfg.min_features_per_pair) & (tf[fa] >= lo_t) & (tf[fb] <= hi_t)
    n_consecutive = int(np.sum(good & (fb - fa == 1)))
    if n_consecutive < cfg.min_pairs:
        return _not_ok(f"too few usable frame pairs ({n_consecutive} consecutive < {cfg.min_pairs})", n_frames,
                       n_consecutive, t0=t_start)
    idx = np.flatnonzero(good)
    fa, fb = fa[idx], fb[idx]
    cat = np.concatenate
    uv1, uv2 = cat([pobs[i][0] for i in idx]), cat([pobs[i][1] for i in idx])
    b1 = _unit(np.column_stack([cat([pobs[i][2] for i in idx]), np.ones(len(uv1))]))
    b2 = _unit(np.column_stack([cat([pobs[i][3] for i in idx]), np.ones(len(uv1))]))
    seg = np.repeat(np.arange(len(idx)), counts[idx])
    starts = np.r_[0, np.cumsum(counts[idx])[:-1]]
    f = float(focal_px) if focal_px is not None else _focal_from_observations(observations)

    R_cam, H, sigma_vis, w_obs, _ = camera_pair_rotations(b1, b2, seg, starts, cfg.cauchy_px / f,
                                                          cfg.gauss_newton_iterations)
    # row times of each pair: the inlier-weighted mean row in either frame
    wsum = _segment_sum(w_obs, starts)
    v1 = _segment_sum(w_obs * uv1[:, 1], starts) / wsum
    v2 = _segment_sum(w_obs * uv2[:, 1], starts) / wsum
    ta, tb = tf[fa] + v1 * l, tf[fb] + v2 * l
    fine = np.isin(fb - fa, cfg.fine_gaps)
    comp = _comparison(gyro, ta[fine], tb[fine], R_cam[fine], H[fine], sigma_vis, R_B_C, cfg.sigma_floor_rad)

    # coarse grid over the whole range, on the short pairs (a quarter of the cost; the local
    # search below uses them all)
    c = np.isin(fb - fa, cfg.coarse_gaps)
    coarse = _comparison(gyro, ta[c], tb[c], R_cam[c], H[c], sigma_vis, R_B_C, cfg.sigma_floor_rad)
    cg = _coarse_search(coarse, cfg)
    d0, b0 = cg.d0, cg.b0

    l_estimated = False
    if line_delay_s is None and cfg.estimate_line_delay:
        # the line delay unknown: the one whose unrolled bearings fit the two-view geometry best
        # (stage A's robust cost, on the long pairs, which see the readout's skew change most)
        vbar = float(np.mean(np.r_[v1, v2]))
        l_max = cfg.max_readout_fraction * float(np.median(np.diff(tf))) / max_row
        sub = np.isin(fb - fa, cfg.line_delay_gaps)
        if sub.sum() >= cfg.min_pairs:
            o = sub[seg]
            seg_s = np.cumsum(np.r_[True, np.diff(seg[o]) != 0]) - 1
            starts_s = np.flatnonzero(np.r_[True, np.diff(seg_s) != 0])

            def cost_at(l_c):
                d_first = d0 - l_c * vbar
                u1 = _unroll(b1[o], tf[fa[seg[o]]], uv1[o, 1], d_first, l_c, gyro, b0, R_B_C)
                u2 = _unroll(b2[o], tf[fb[seg[o]]], uv2[o, 1], d_first, l_c, gyro, b0, R_B_C)
                return camera_pair_rotations(u1, u2, seg_s, starts_s, cfg.cauchy_px / f, cfg.line_delay_iterations,
                                             R_start=R_cam[sub]).cost

            l = _parabola_search(cost_at, 0.0, l_max, cfg.line_delay_grid)
            d0 = d0 - l * vbar
            l_estimated = True
    if l > 0 and cfg.unroll_rolling_shutter:
        # rolling shutter: every bearing rotated to its frame's first-row time with the gyro at
        # the coarse offset, the pairs re-fitted from their rotations, the rows' times exact
        fa_o, fb_o = fa[seg], fb[seg]
        b1u = _unroll(b1, tf[fa_o], uv1[:, 1], d0, l, gyro, b0, R_B_C)
        b2u = _unroll(b2, tf[fb_o], uv2[:, 1], d0, l, gyro, b0, R_B_C)
        R_cam, H, sigma_vis, w_obs, _ = camera_pair_rotations(b1u, b2u, seg, starts, cfg.cauchy_px / f,
                                                              cfg.unrolled_iterations, R_start=R_cam)
        comp = _comparison(gyro, tf[fa][fine], tf[fb][fine], R_cam[fine], H[fine], sigma_vis, R_B_C,
                           cfg.sigma_floor_rad)
    # local search on every pair, then Brent between the neighbours of its best point
    # (walking on while the best point is at the local grid's edge)
    steps = np.arange(-cfg.local_half_width_steps, cfg.local_half_width_steps + 1) * cfg.local_step_s
    for _ in range(cfg.local_max_walks):
        local = d0 + steps
        local = local[np.abs(local) <= cfg.search_range_s + 1e-12]
        c_loc = comp.robust(local)[0]
        k = int(np.argmin(c_loc))
        d0 = float(local[k])
        if 0 < k < len(local) - 1 or abs(d0) >= cfg.search_range_s - 1e-12:
            break
    span = (local[max(k - 1, 0)], local[min(k + 1, len(local) - 1)])
    d_hat, std, w_fix = _refine(comp, d0, span)
    _, _, b_hat, _, r_hat = comp.robust(np.array([d_hat]), w_fixed=w_fix)
    b_hat = b_hat[0]
    corr_hat = float(comp.correlation(r_hat, b_hat[None])[0])
    inl = w_fix > 0.5
    res_rms = float(np.sqrt(np.mean(np.sum((r_hat[0] - b_hat * comp.dt[:, None]) ** 2, axis=1)[inl]))) \
        if inl.any() else float("nan")
    # excitation, from the gyro alone over the consecutive pairs
    one = (fb - fa)[c] == (fb - fa)[c].min()
    rates = coarse.gyro_rotvec(d_hat)[one] / coarse.dt[one, None] - b_hat
    rate_var = float(np.sqrt(np.mean(np.sum((rates - rates.mean(axis=0)) ** 2, axis=1))))
    sel = (gyro.t_s >= tf[0]) & (gyro.t_s <= tf[-1])
    wb = gyro.w[sel] - b_hat
    rot = float(np.sum(np.linalg.norm(wb[:-1], axis=1) * np.diff(gyro.t_s[sel]))) if sel.sum() > 1 else 0.0

    reason = _verdict(cfg, rate_var, cg, corr_hat, d_hat, std)
    return TimeOffsetEstimate(
        offset_s=d_hat, std_s=std, ok=not reason, reason=reason, peak_correlation=corr_hat,
        second_peak_correlation=cg.second_correlation, second_peak_offset_s=cg.second_correlation_offset_s,
        cost_ratio=cg.cost_ratio, separation=cg.separation, rotation_rad=rot, rate_variation_rad_s=rate_var,
        gyro_bias_rad_s=tuple(float(x) for x in b_hat), n_pairs=len(fa), n_frames=n_frames,
        line_delay_s=l, line_delay_estimated=l_estimated, mean_row_px=float(np.mean(np.r_[v1, v2])),
        residual_rms_rad=res_rms, compute_s=time.perf_counter() - t_start[0],
        cpu_s=time.process_time() - t_start[1], grid_offsets_s=cg.grid,
        grid_cost=cg.cost, grid_correlation=cg.correlation)
