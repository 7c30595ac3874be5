"""Rolling-shutter readout, camera-gyro time offset and rotation from a gyroscope and a video.

A phone gives a rolling-shutter video and a gyroscope, but rarely its line delay (SenseTime:
none; TUM-RSVI: 29.47 us/row from the maker). This module measures it from feature tracks and
the gyro alone, with no accelerometer and no ground truth, in the spirit of gyro-based
rolling-shutter calibration (Karpenko et al. 2011; Ctrl-VIO's own row-time model, eq. (4)).

Model. The gyro frame G is integrated from the clip's first frame (the bias-corrected rate
averaged over each sample interval, geodesic interpolation between sample times):

    R_G(t_{n+1}) = R_G(t_n) Exp(((w_n + w_{n+1}) / 2 - b_g) (t_{n+1} - t_n)),
    R_G(t) = R_G(t_n) Exp(s Log(R_G(t_n)^T R_G(t_{n+1}))),  s = (t - t_n) / (t_{n+1} - t_n).

A feature at raw pixel ``uv`` of frame k was read out at (gyro clock)

    t = t_k + delta + r(uv) * l,

``t_k`` the frame's first-row stamp, ``delta`` the camera-to-gyro offset (``t_gyro = t_cam +
delta``; it also absorbs half the exposure), ``l`` the line delay [s per line] and ``r`` the
readout coordinate (the row ``v`` for a sensor read top to bottom; ``readout_axis`` names
another). The camera looks along ``R_W_C(t) = R_G(t) R_G_C``; its world bearing is
``d = R_W_C(t) [xy; 1]`` with ``xy`` the undistorted normalized coordinate.

Translation is not measured by a gyro and can not be ignored (a car, a walking hand: a pure-
rotation model left a median residual of 1.9 px on the phone clip, this one 0.10 px). Between
frames k and k+1 the camera centre moves on a line, ``c(t) = c_k + (t - t_k) v_k`` with
``v_k`` a unit direction (2 parameters per frame pair, its speed and the depths unknown). The
landmark and the centres ``c(t_1)``, ``c(t_2)`` at the two row times are coplanar with
``v_k``, so each observation pair gives one residual, the angle of ``d_2`` from the plane
spanned by ``v_k`` and ``d_1``, in pixels at the focal length ``f``:

    e = f * (n . d_2) / |d_2|,   n = (v_k x d_1) / |v_k x d_1|         (Cauchy loss, 0.5 px).

Unknowns: ``l``, ``delta``, ``R_G_C`` (right perturbation of a start: the one of the 24
signed axis permutations whose pure-rotation prediction ``xy_2 ~ R_C(t_2)^T R_C(t_1) [xy_1; 1]``
has the smallest median error) and ``b_g``, solved by scipy's trust-region least squares with a
finite-difference Jacobian; the ``v_k`` are eliminated, for any value of those, by a weighted
linear fit (:meth:`_Problem.velocities`). Standard errors come from
``(J^T J)^-1`` of the robust-weighted Jacobian at the solution times the residual variance.
Hypotheses (a global shutter, ``l = 0``; the maker's readout) are tested by re-fitting every
other unknown with ``l`` held and comparing the costs.

Limits: the line delay is seen only through rotation during the readout; a clip that barely
rotates (``|w| l H f`` below a pixel) does not determine it; :func:`fit_readout` reports that
sensitivity (``rs_px_per_ms``: the pixels one millisecond of readout moves a feature, RMS over
the clip) so that a user can tell. A held line delay that fits better than the free fit restarts
it (a local minimum).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from gtsam_rsvio.errors import InputError
from gtsam_rsvio.estimator.initialization.gyro_pairs import GyroRotation, PairObservations, observation_pairs

CAUCHY_SCALE_PX = 0.5
GYRO_PAD_S = 0.1          # gyro kept beyond the frames' span (readout and offset room)
OFFSET_STARTS_S = (-0.03, -0.015, 0.0, 0.015, 0.03)   # camera-gyro offsets the solve starts from
READOUT_AXES = ("v", "-v", "u", "-u")


def signed_permutations() -> list[np.ndarray]:
    """The 24 proper rotations that map axes onto signed axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            M = np.zeros((3, 3))
            M[range(3), perm] = signs
            if np.linalg.det(M) > 0:
                out.append(M)
    return out


@dataclass
class ReadoutFit:
    """Result of :func:`fit_readout` (seconds, radians, pixels; plain floats)."""

    line_delay_s: float
    line_delay_se_s: float
    readout_s: float                   # line delay x lines along the readout axis
    readout_se_s: float                # line_delay_se_s x the same lines
    time_offset_s: float
    time_offset_se_s: float
    R_G_C: np.ndarray
    gyro_bias_rad_s: np.ndarray
    cost: float                        # robust cost at the solution
    median_residual_px: float
    n_pairs: int
    rs_px_per_ms: float                # RMS |w - b_g| f / 1000: pixels 1 ms of readout moves a feature
    hypotheses: dict = field(default_factory=dict)   # name -> {line_delay_s, cost, time_offset_s}

    def as_dict(self) -> dict:
        """JSON-ready: arrays as nested lists."""
        d = asdict(self)
        d["R_G_C"], d["gyro_bias_rad_s"] = self.R_G_C.tolist(), self.gyro_bias_rad_s.tolist()
        return d


class _Problem:
    """The residual as a function of the 8 global unknowns ``[l (us), delta (ms), dtheta (3, rad),
    b_g (3, rad/s)]``, the ``v_k`` eliminated (see :meth:`velocities`)."""

    N_GLOBAL = 8
    ftol = 1e-6          # relative cost change of the outer solve
    IRLS_ITERATIONS = 3

    def __init__(self, obs: PairObservations, gyro: GyroRotation, frame_t_s: np.ndarray, focal_px: float,
                 readout_coord: tuple[np.ndarray, np.ndarray], R0: np.ndarray):
        self.obs, self.gyro, self.tf, self.f = obs, gyro, np.asarray(frame_t_s, float), float(focal_px)
        self.r1, self.r2 = readout_coord
        self.R0 = R0
        self.n_pairs = int(obs.pair.max()) + 1
        self.b1 = np.column_stack([obs.xy1, np.ones(len(obs))])
        self.b2 = np.column_stack([obs.xy2, np.ones(len(obs))])

    def rotations(self, th):
        """``R_W_C`` at the row times of the first and the second observation of every pair."""
        l, delta = th[0] * 1e-6, th[1] * 1e-3
        R_G_C = self.R0 @ Rotation.from_rotvec(th[2:5]).as_matrix()
        tab = self.gyro.table(th[5:8])
        k = self.obs.pair
        return (self.gyro.at(tab, self.tf[k] + delta + self.r1 * l) @ R_G_C,
                self.gyro.at(tab, self.tf[k + 1] + delta + self.r2 * l) @ R_G_C)

    def bearings(self, th):
        R1, R2 = self.rotations(th)
        return np.einsum("nij,nj->ni", R1, self.b1), np.einsum("nij,nj->ni", R2, self.b2)

    def _plane_residual(self, v, d1, d2):
        n = np.cross(v, d1)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return self.f * np.einsum("ni,ni->n", n, d2) / np.linalg.norm(d2, axis=1)

    def velocities(self, d1, d2) -> np.ndarray:
        """Each pair's ``v_k`` (n_pairs,3) for the given bearings: coplanarity ``v . (d_1 x d_2) = 0``
        is linear in ``v``, so ``v_k`` is the eigenvector of the smallest eigenvalue of
        ``sum_i w_i c_i c_i^T`` (``c_i`` the unit ``d_1 x d_2`` of the pair's observations), with
        Cauchy weights ``w_i`` of the residual re-computed ``IRLS_ITERATIONS`` times. No start and
        no local minima in ``v_k`` (a joint solve over them stopped in different minima for
        different starts on both phone clips)."""
        c = np.cross(d1, d2)
        c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-15)
        w = np.ones(len(c))
        k = self.obs.pair
        for _ in range(self.IRLS_ITERATIONS):
            M = np.zeros((self.n_pairs, 3, 3))
            np.add.at(M, k, w[:, None, None] * c[:, :, None] * c[:, None, :])
            M += 1e-12 * np.eye(3)
            v = np.linalg.eigh(M)[1][:, :, 0]
            e = self._plane_residual(v[k], d1, d2) / CAUCHY_SCALE_PX
            w = 1.0 / (1.0 + e * e)
        return v

    def residuals(self, th):
        d1, d2 = self.bearings(th)
        return self._plane_residual(self.velocities(d1, d2)[self.obs.pair], d1, d2)

    def rotation_only_error(self, line_delay_s: float) -> float:
        """Median |predicted - observed| [px] of ``xy_2`` under pure rotation (no fit)."""
        th = np.zeros(self.N_GLOBAL)
        th[0] = line_delay_s * 1e6
        R1, R2 = self.rotations(th)
        p = np.einsum("nji,nj->ni", R2, np.einsum("nij,nj->ni", R1, self.b1))
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.linalg.norm(p[:, :2] / p[:, 2:3] - self.obs.xy2, axis=1)
        return float(np.median(np.where(p[:, 2] > 0, e, np.inf))) * self.f

    def start(self, line_delay_s: float) -> np.ndarray:
        th = np.zeros(self.N_GLOBAL)
        th[0] = line_delay_s * 1e6
        return th

    def solve(self, th0: np.ndarray, hold_line_delay: bool = False, hold_bias: bool = False,
              hold_rotation: bool = False):
        free = np.ones(self.N_GLOBAL, bool)
        free[0] = not hold_line_delay
        free[2:5] = not hold_rotation
        free[5:8] = not hold_bias
        idx = np.flatnonzero(free)

        def fun(x):
            th = th0.copy()
            th[idx] = x
            return self.residuals(th)

        scale = np.array([10.0, 1.0] + [0.01] * 6)[idx]
        r = least_squares(fun, th0[idx], loss="cauchy", f_scale=CAUCHY_SCALE_PX, x_scale=scale,
                          method="trf", ftol=self.ftol)
        th = th0.copy()
        th[idx] = r.x
        return th, r, idx


def _readout_coordinate(uv: np.ndarray, axis: str, width: int, height: int) -> np.ndarray:
    if axis not in READOUT_AXES:
        raise InputError(f"readout_axis must be one of {READOUT_AXES}, not {axis!r}")
    return {"v": uv[:, 1], "-v": height - 1 - uv[:, 1], "u": uv[:, 0], "-u": width - 1 - uv[:, 0]}[axis]


def fit_readout(observations, frame_t_s: np.ndarray, gyro_t_s: np.ndarray, gyro_rad_s: np.ndarray, camera,
                readout_axis: str = "v", line_delay_init_s: float = 0.0, R_G_C_init: np.ndarray | None = None,
                hypotheses: dict | None = None, hold_rotation: bool = False, start: "ReadoutFit | None" = None,
                progress=None) -> ReadoutFit:
    """Fit the model of the module docstring.

    ``observations``: FrameObservations of consecutive frames (a front end's output) whose first-
    row stamps are ``frame_t_s`` (camera clock, s, the same origin as ``gyro_t_s``);
    ``gyro_t_s`` (N,), ``gyro_rad_s`` (N,3) the gyro samples covering every row time;
    ``camera`` the camera model (its ``width``, ``height`` and ``fx, fy``). ``R_G_C_init``: the
    camera-to-gyro rotation to start from (default: the best of the 24 signed axis permutations).
    ``hypotheses``: ``{name: line_delay_s}`` to test (``global shutter: 0`` is always added).
    ``hold_rotation``: keep ``R_G_C_init`` (a known camera-IMU rotation, e.g. a camchain's
    ``R_B_C`` with the gyro in the IMU frame) fixed instead of fitting it. ``start``: a previous
    fit (the neighbouring window of a long clip) to start from, in one solve instead of the
    offset starts; its rotation is the start unless ``R_G_C_init`` is given. ``progress``: a
    callable taking one-line messages (each solve as it ends).
    """
    say = progress or (lambda msg: None)
    if hold_rotation and R_G_C_init is None:
        raise InputError("hold_rotation needs the rotation (R_G_C_init)")
    if start is not None and R_G_C_init is None:
        R_G_C_init = start.R_G_C
    obs = observation_pairs(observations)
    frame_t_s = np.asarray(frame_t_s, dtype=np.float64)
    if len(frame_t_s) != len(observations):
        raise InputError(f"{len(frame_t_s)} frame times for {len(observations)} frames")
    # only the gyro around the clip (the integration is a loop over samples): the frames' span,
    # widened by a frame period and GYRO_PAD_S for the readout and the offset
    gyro_t_s = np.asarray(gyro_t_s, dtype=np.float64)
    span = (frame_t_s[-1] - frame_t_s[0]) / max(1, len(frame_t_s) - 1) + GYRO_PAD_S
    a = max(0, int(np.searchsorted(gyro_t_s, frame_t_s[0] - GYRO_PAD_S)) - 1)
    b = int(np.searchsorted(gyro_t_s, frame_t_s[-1] + span)) + 1
    gyro = GyroRotation(gyro_t_s[a:b], np.asarray(gyro_rad_s, dtype=np.float64)[a:b])
    coord = (_readout_coordinate(obs.uv1, readout_axis, camera.width, camera.height),
             _readout_coordinate(obs.uv2, readout_axis, camera.width, camera.height))
    n_lines = camera.height if readout_axis.endswith("v") else camera.width
    focal = 0.5 * (camera.fx + camera.fy)
    if R_G_C_init is None:
        R_G_C_init = min(signed_permutations(), key=lambda R0: _Problem(obs, gyro, frame_t_s, focal, coord, R0)
                         .rotation_only_error(line_delay_init_s))
    prob = _Problem(obs, gyro, frame_t_s, focal, coord, np.asarray(R_G_C_init, float))
    hr = dict(hold_rotation=hold_rotation)
    say(f"fit: {len(obs)} observation pairs, {len(frame_t_s)} frames, {len(gyro.t_s)} gyro samples")
    starts = []
    if start is None:
        # bias held first: free from the start it trades against R_G_C and the v_k (measured: a
        # local minimum with b_g 0.22 rad/s on the simulator's fast-1); the offset started from
        # several values (on the Honor clip the fits from 0 stopped at costs 123-145, from -15 ms
        # at 102)
        for i, delta0 in enumerate(OFFSET_STARTS_S):
            th0 = prob.start(line_delay_init_s)
            th0[1] = delta0 * 1e3
            starts.append(prob.solve(th0, hold_bias=True, **hr)[:2])
            say(f"fit: offset start {i + 1}/{len(OFFSET_STARTS_S)} ({delta0 * 1e3:+.0f} ms): cost {starts[-1][1].cost:.1f}")
        th = min(starts, key=lambda s: s[1].cost)[0]
    else:
        th = prob.start(start.line_delay_s)
        th[1], th[5:8] = start.time_offset_s * 1e3, start.gyro_bias_rad_s
    th, r, idx = prob.solve(th, **hr)
    say(f"fit: free solve: line delay {th[0]:.3f} us, offset {th[1]:.3f} ms, cost {r.cost:.1f}")
    tests = {"global shutter": 0.0}
    tests.update(hypotheses or {})
    held = {}
    for name, l_h in tests.items():   # from the free solution and from each offset start
        cands = []
        for th_s in [th] + [s[0] for s in starts]:
            th_h = th_s.copy()
            th_h[0] = l_h * 1e6
            cands.append(prob.solve(th_h, hold_line_delay=True, **hr)[:2])
        held[name] = min(cands, key=lambda c: c[1].cost)
        say(f"fit: hypothesis {name} ({l_h * 1e6:.3f} us): cost {held[name][1].cost:.1f}")
    # a held line delay fitting better than the free one means the free solve stopped in a
    # local minimum: start it again from the best held solution
    name_best = min(held, key=lambda n: held[n][1].cost)
    if held[name_best][1].cost < r.cost * (1 - 1e-6):
        th, r, idx = prob.solve(held[name_best][0], **hr)
    J = r.jac.toarray() if hasattr(r.jac, "toarray") else np.asarray(r.jac)
    dof = max(1, len(obs) - len(idx))
    try:   # standard errors of the line delay and offset (the first two free columns: idx starts 0, 1)
        cov = np.linalg.inv(J.T @ J) * (2.0 * r.cost / dof)
        se_l, se_d = np.sqrt(cov[0, 0]) * 1e-6, np.sqrt(cov[1, 1]) * 1e-3
    except np.linalg.LinAlgError:
        se_l = se_d = float("nan")
    res = prob.residuals(th)
    # sensitivity: RMS over pairs of |w - b_g| * f, the pixels one second of readout moves a feature
    t_mid = 0.5 * (frame_t_s[obs.pair] + frame_t_s[obs.pair + 1])
    n_mid = np.clip(np.searchsorted(gyro.t_s, t_mid), 0, len(gyro.t_s) - 1)
    sens = float(np.sqrt(np.mean(np.sum((gyro.w[n_mid] - th[5:8]) ** 2, axis=1)))) * focal
    l = th[0] * 1e-6
    fit = ReadoutFit(line_delay_s=float(l), line_delay_se_s=float(se_l), readout_s=float(l * n_lines),
                     readout_se_s=float(se_l * n_lines),
                     time_offset_s=float(th[1] * 1e-3), time_offset_se_s=float(se_d),
                     R_G_C=prob.R0 @ Rotation.from_rotvec(th[2:5]).as_matrix(), gyro_bias_rad_s=th[5:8].copy(),
                     cost=float(r.cost), median_residual_px=float(np.median(np.abs(res))), n_pairs=len(obs),
                     rs_px_per_ms=sens * 1e-3)
    for name, (th_h, r_h) in held.items():
        l_h = th_h[0] * 1e-6
        fit.hypotheses[name] = {"line_delay_s": float(l_h), "readout_s": float(l_h * n_lines), "cost": float(r_h.cost),
                                "time_offset_s": float(th_h[1] * 1e-3),
                                "median_residual_px": float(np.median(np.abs(prob.residuals(th_h))))}
    return fit


def track_clip(clip, frontend_config=None, margin_s: float = 0.06, progress=None):
    """The front end over the frames of ``clip`` that lie ``margin_s`` inside the gyro log:
    ``(the clip of those frames, their FrameObservations)``; ``progress`` gets a line every 10 %."""
    from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig

    if clip.camera is None:
        raise InputError("the clip has no camera intrinsics (give them)", clip.source)
    sub = clip.within_gyro(margin_s)
    if len(sub.frames) < 2:
        raise InputError(f"fewer than 2 frames lie {margin_s} s inside the gyro log", clip.source)
    tracker = FeatureTracker(clip.camera, frontend_config or FrontendConfig())
    n = len(sub.frames)
    obs = []
    for k, f in enumerate(sub.frames):
        obs.append(tracker.process(f.read(), f.t_ns))
        if progress is not None and (k + 1 == n or (k + 1) % max(1, n // 10) == 0):
            progress(f"tracking: {k + 1}/{n} frames")
    return sub, obs


def readout_from_clip(clip, frontend_config=None, readout_axis: str = "v", margin_s: float = 0.06,
                      hypotheses: dict | None = None) -> tuple[ReadoutFit, list]:
    """Track ``clip`` (a :class:`~gtsam_rsvio.datasets.phone.GyroVideo` with a camera) with the
    front end and fit its readout. Frames are kept whose stamps lie ``margin_s`` inside the gyro
    log (room for the readout and the offset); the recorder's readout, when the clip has one, is
    tested as the hypothesis ``"recorder"``. Returns the fit and the observations."""
    obs, frame_t_s, gyro_t_s, hyp = clip_fit_inputs(clip, frontend_config, readout_axis, margin_s, hypotheses)
    fit = fit_readout(obs, frame_t_s, gyro_t_s, clip.gyro_rad_s, clip.camera, readout_axis=readout_axis,
                      hypotheses=hyp)
    return fit, obs


def clip_fit_inputs(clip, frontend_config, readout_axis: str, margin_s: float, hypotheses: dict | None,
                    progress=None):
    """What a readout fit of ``clip`` takes: the tracks (:func:`track_clip`), frame and gyro times
    in seconds from the first kept frame, and the hypotheses with the recorder's readout (per
    line of ``readout_axis``) as ``"recorder"`` when the clip has one."""
    sub, obs = track_clip(clip, frontend_config, margin_s, progress)
    t0 = sub.frames[0].t_ns
    lines = clip.camera.height if readout_axis.endswith("v") else clip.camera.width
    hyp = dict(hypotheses or {})
    if clip.readout_s is not None:
        hyp.setdefault("recorder", clip.readout_s / lines)
    return obs, (np.array([f.t_ns for f in sub.frames]) - t0) * 1e-9, (clip.gyro_t_ns - t0) * 1e-9, hyp
