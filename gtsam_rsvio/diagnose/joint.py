"""Joint refinement of the calibration-like parameters on a reference trajectory (issue 16 item 1).

The catalogue (:mod:`.catalogue`) names one effect at a time. Here every calibration-like
parameter is estimated in ONE least-squares problem, with the joint covariance, and each one is
reported as separable or "not separable on this motion" with its correlated partner.

Parameter vector (all SI; every entry a DEVIATION from the given calibration, 0 = as calibrated)::

    theta = [ d_offset (s), d_line_delay (s/row), d_fx, d_fy, d_cx, d_cy (px),
              d_k1, d_k2 [, d_p1, d_p2] (1)                          camera block, 6-10 entries
              E_g (3x3, row major, 1 and rad), G (3x3, rad/s per m/s^2),
              b_g (3, rad/s), b'_g (3, rad/s^2)                       gyro block, 24
              E_a (3x3, row major), b_a (3, m/s^2), b'_a (3, m/s^3) ] accel block, 15

(``k1, k2`` on an equidistant camera, no distortion entry on a pinhole one; ``p1, p2`` on a
radial-tangential one). ``E = M - I`` is the sensor matrix of the simulator's and the
catalogue's model (:mod:`gtsam_rsvio.simulation.imu`, ``M = diag(1 + s) (I + L)``): its diagonal
is the scale error, its off-diagonal the axis misalignment (small angles), the full 3x3 per
sensor (nine free entries, not the simulator's lower-triangular pattern). The biases and their
linear drifts are nuisance parameters: estimated, not reported as calibration.

Residuals, on the FIXED reference trajectory ``T_W_B(t)`` (the estimator's batch-refined one or
the ground truth's, :mod:`.reference`):

- visual (px), by :func:`.visual.residuals` (the rolling-shutter row times and projection of
  ``_visual_kernel``; landmarks re-triangulated for every theta, i.e. profiled out), with the
  camera model's ``fx, fy, cx, cy, k1, k2, p1, p2`` replaced by the calibration + theta (the raw
  pixel is undistorted with them), offset and line delay the calibration's + theta; the residual
  is the landmark's projection distorted by that camera minus the raw pixel (raw pixels, where
  the noise is: :func:`visual_residuals`). Robust: Huber IRLS
  (k = 1.345 robust sigmas, as :func:`.visual.fit_camera_parameters`), weight 0 beyond
  ``REJECT_K`` = 10 robust sigmas;
- gyro (rad/s), by :func:`.imu.imu_residuals` (weight 0 beyond ``REJECT_K`` robust sigmas per
  axis: an estimated reference's spline can be wild near a gap; measured 3146 m/s^2 RMS accel
  residual on one), ``r_g = omega_meas - omega_B(t) -
  (E_g omega_B + G f_B + b_g + b'_g (t - mean t))``;
- accel (m/s^2): ``r_a = a_meas - f_B(t) - (E_a f_B + b_a + b'_a (t - mean t))``;
- priors: ``theta_i / sigma_prior_i`` (:data:`PRIOR_SIGMA`, with units; the calibration is the
  prior mean, so weakly observed intrinsics stay at the calibration instead of wandering).

Jacobian: the IMU residuals are linear in their block, the Jacobian is the design matrix
``[omega_B, f_B, 1, t - mean t]`` (exact). The visual residuals go through the re-triangulation,
so their Jacobian is taken by CENTRAL differences with the steps :data:`FD_STEP` (0.1 ms,
0.1 us/row, 0.1 px, 1e-3 for k1 k2, 1e-4 for p1 p2; truncation error O(h^2): the residuals are
smooth in theta where the set of valid observations does not change, and only observations valid
at every perturbed theta enter). The time offset does not enter the IMU residuals (the IMU is the
clock), so on a fixed trajectory the Hessian is block-diagonal between camera, gyro and accel
blocks: the coupling of camera and IMU parameters goes through the trajectory, which
``diagnose`` carries on the estimator's reference by applying the estimate to the sequence
(:func:`corrected_sequence`), refining the reference again and fitting again
(``run._joint``, ``DiagnoseConfig.joint_refinements``), not through this Hessian.

Solution: ``H d = -g`` with ``H = sum_groups J^T W J / sigma^2 + P^-1`` where ``sigma`` is each
group's MEASURED residual scale at the current iterate (1.4826 MAD: visual in px, gyro and
accel per axis), ``W`` the Huber weights (1 for IMU rows) and
``P = diag(PRIOR_SIGMA^2)``; solved in units of the prior sigmas (conditioning). The IMU blocks
take the Gauss-Newton step (exact: linear); the camera block a Levenberg-Marquardt step bounded
by :data:`MAX_STEP`. Start (:func:`joint_on_reference`): the offset of a 1 ms grid
(:func:`coarse_offset`), then offset, line delay and k1 alone, then everything (measured there:
the ten-parameter problem has a smaller basin than the offset's). The
covariance is ``C = H^-1`` at the solution: the inverse Gauss-Newton Hessian scaled by the
measured residual variances; ``std_i = sqrt(C_ii)``, ``rho_ij = C_ij / (std_i std_j)``.

Separability (per reported parameter): "not separable on this motion" when

- ``max_j |rho_ij| > CORRELATION_THRESHOLD`` (0.95): then the conditional std (the partner held
  known) is ``sqrt(1 - rho^2) = 0.31`` of the marginal one: 90 % of the parameter's variance
  is its partner's; the partner (nuisance parameters included: a
  g-sensitivity column that trades with the gyro bias under a constant gravity is reported with
  the bias) and rho are reported. 0.95 is a convention, not a derived bound; or
- ``std_i > STD_FRACTION_THRESHOLD * sigma_prior_i`` (0.5): the data hold the parameter less
  than three times as tightly as the prior (``std / sigma_prior = 1 / sqrt(1 + I sigma_prior^2)``,
  0.5 at data information ``I = 3 / sigma_prior^2``), so the estimate is mostly the prior's.

Plausibility: an estimate beyond ``PLAUSIBLE_PRIOR_SIGMAS`` (3) prior sigmas is flagged
``plausible: false`` (listed in ``implausible``) and not applied for the re-refinement.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.diagnose import imu as imu_mod
from gtsam_rsvio.diagnose import visual as vis

log = logging.getLogger(__name__)

CORRELATION_THRESHOLD = 0.95
STD_FRACTION_THRESHOLD = 0.5
# an estimate beyond this many prior sigmas is flagged implausible (the priors are a few times
# the real-device ranges: such a value says the reference, not the sensor, is off) and is not
# applied to the sequence for the re-refinement
PLAUSIBLE_PRIOR_SIGMAS = 3.0

# Prior sigmas of the deviations from the calibration (units in the comment). Chosen a few times
# above real devices' spread (gtsam_rsvio.simulation.config.EFFECT_RANGES) so they do not bias a
# real effect, and tight enough that the problem stays well posed on poor motion.
PRIOR_SIGMA = {
    "time_offset": 0.02,          # s (EFFECT_RANGES: up to 10 ms)
    "line_delay": 20e-6,          # s/row (EFFECT_RANGES mismatch: up to 15 us/row)
    "fx": 5.0, "fy": 5.0,         # px (~1 % of a 460 px focal length)
    "cx": 5.0, "cy": 5.0,         # px
    "k1": 0.05, "k2": 0.05,       # 1 (EFFECT_RANGES distortion mismatch: up to 0.05 on k1)
    "p1": 2e-3, "p2": 2e-3,       # 1 (typical |p| of a calibrated lens: < 1e-3)
    "E_scale": 0.05,              # 1, diagonal of E_g, E_a (as reference.INTRINSICS_SCALE_PRIOR_SIGMA)
    "E_misalignment": 0.05,       # rad, off-diagonal of E_g, E_a
    "G": 5e-3,                    # rad/s per m/s^2 (EFFECT_RANGES: up to 1e-3)
    "b_g": 0.1, "db_g": 0.1,      # rad/s, rad/s^2 (nuisance; refine_reference's bias prior)
    "b_a": 1.0, "db_a": 1.0,      # m/s^2, m/s^3 (nuisance)
}
FD_STEP = {"time_offset": 1e-4, "line_delay": 1e-7, "fx": 0.1, "fy": 0.1, "cx": 0.1, "cy": 0.1,
           "k1": 1e-3, "k2": 1e-3, "p1": 1e-4, "p2": 1e-4}
UNIT = {"time_offset": "s", "line_delay": "s/row", "fx": "px", "fy": "px", "cx": "px", "cy": "px",
        "k1": "1", "k2": "1", "p1": "1", "p2": "1"}
HUBER_K = 1.345
FD_JUMP_PX = 5.0   # one FD step moves a smooth residual by < 1 px (0.1 ms at 1000 px/s: 0.1 px)
# a visual residual beyond REJECT_K robust sigmas gets weight 0 (its loss is flat there). Far from
# the solution a few landmarks triangulate wildly: medium-1 with k1 0.037 off, RMS 36-34000 px
# against a robust sigma of 0.81 px, and their Jacobian rows steered the step (measured). A
# Gaussian residual exceeds 10 sigma with probability 1.5e-23: no effect at the solution.
REJECT_K = 10.0
# largest camera-block step of one iteration (the whole step is scaled down to respect it), as
# visual._MAX_STEP for offset and line delay; a few prior-free sigmas of real devices otherwise
MAX_STEP = {"time_offset": 5e-3, "line_delay": 5e-6, "fx": 2.0, "fy": 2.0, "cx": 2.0, "cy": 2.0,
            "k1": 0.02, "k2": 0.02, "p1": 1e-3, "p2": 1e-3}
# Levenberg-Marquardt on the camera block: damping lambda (relative to the Hessian's diagonal),
# x10 on a step that does not lower the cost, /10 on one that does; LM_TRIES per iteration
LM_LAMBDA_START = 1e-3
LM_LAMBDA_MIN = 1e-6
LM_TRIES = 6
STOP_FRACTION = 0.01   # converged when every step is below this fraction of its parameter's std
DISTORTION = {"radtan": ("k1", "k2", "p1", "p2"), "equidistant": ("k1", "k2"), "pinhole": ()}
AXES = "xyz"


@dataclass(frozen=True)
class JointConfig:
    """Settings of the joint refinement (module docstring)."""

    iterations: int = 10
    # the first stage (offset, line delay, k1) is cheap (6 residual evaluations per iteration);
    # on an images-mode estimator reference (line delay 29.47 us not in the calibration) it
    # was still moving after 10 (5.95 ms) and settled at 18 (5.33 ms, the reference's bias)
    stage_one_iterations: int = 20
    correlation_threshold: float = CORRELATION_THRESHOLD
    std_fraction_threshold: float = STD_FRACTION_THRESHOLD
    visual: bool = True
    imu: bool = True


@dataclass
class Layout:
    """Names, units, prior sigmas and the reported flag of every entry of theta."""

    names: list
    units: list
    prior: np.ndarray
    reported: np.ndarray
    camera: list          # names of the camera block, in order (its indices are 0..len-1)
    gyro0: int            # first index of the gyro block
    acc0: int

    def index(self, name: str) -> int:
        return self.names.index(name)


def layout_for(camera) -> Layout:
    names, units, prior, rep = [], [], [], []
    cam = ["time_offset", "line_delay", "fx", "fy", "cx", "cy"] + list(DISTORTION.get(getattr(camera, "name", ""), ()))
    for n in cam:
        names.append(n); units.append(UNIT[n]); prior.append(PRIOR_SIGMA[n]); rep.append(True)
    gyro0 = len(names)
    for sensor in ("gyro", "acc"):
        if sensor == "acc":
            acc0 = len(names)
        for i in range(3):
            for j in range(3):
                names.append(f"{sensor}_E_{AXES[i]}{AXES[j]}")
                units.append("1" if i == j else "rad")
                prior.append(PRIOR_SIGMA["E_scale" if i == j else "E_misalignment"]); rep.append(True)
        if sensor == "gyro":
            for i in range(3):
                for j in range(3):
                    names.append(f"gyro_G_{AXES[i]}{AXES[j]}"); units.append("rad s^-1 / (m s^-2)")
                    prior.append(PRIOR_SIGMA["G"]); rep.append(True)
        b, db, u = ("b_g", "db_g", "rad/s") if sensor == "gyro" else ("b_a", "db_a", "m/s^2")
        for i in range(3):
            names.append(f"{sensor}_bias_{AXES[i]}"); units.append(u); prior.append(PRIOR_SIGMA[b]); rep.append(False)
        for i in range(3):
            names.append(f"{sensor}_bias_drift_{AXES[i]}"); units.append(u + "/s"); prior.append(PRIOR_SIGMA[db])
            rep.append(False)
    return Layout(names, units, np.array(prior), np.array(rep), cam, gyro0, acc0)


def camera_with(model: vis.VisualModel, cam_names, d) -> tuple[vis.VisualModel, tuple]:
    """The visual model with the camera's intrinsics and distortion moved by ``d`` (the camera
    block of theta) and the ``theta`` of :func:`.visual.residuals` (offset, line delay, 0)."""
    c = model.camera
    kw = {n: getattr(c, n) + float(x) for n, x in zip(cam_names, d) if n not in ("time_offset", "line_delay")}
    cam = dataclasses.replace(c, **kw) if kw else c
    i_off, i_td = cam_names.index("time_offset"), cam_names.index("line_delay")
    return (dataclasses.replace(model, camera=cam),
            (model.time_offset_s + float(d[i_off]), model.line_delay_s + float(d[i_td]), 0.0))


def visual_residuals(model: vis.VisualModel, tracks: vis.TrackTable, cam_names, d) -> vis.VisualResiduals:
    """:func:`.visual.residuals` at the camera block ``d``, taken in RAW pixels: the landmarks'
    normalized-plane projections through the camera at ``d`` (``CameraModel.distort``) minus the
    raw pixel, where the pixel noise is. (The normalized-plane residual times a focal length has
    a noise level that moves with ``fx, fy, k1, ...``; its least squares then trades fit for noise
    scale: measured +0.45 px on fy, 3.5 std, on clean medium-1 at 0.5 px noise, with a pinhole
    camera too, and 30x less at 0.1 px noise.)"""
    m, th = camera_with(model, cam_names, d)
    res = vis.residuals(m, tracks, th)
    r = np.full_like(res.r_px, np.nan)
    v = res.valid
    if v.any():
        with np.errstate(over="ignore", invalid="ignore"):   # a wild landmark's huge xy overflows
            r[v] = m.camera.distort(res.xy_pred[v]) - tracks.uv_raw[v]
    res.valid = v & np.isfinite(r).all(axis=1)
    r[~res.valid] = np.nan
    res.r_px = r
    return res


def _visual_jacobian(model, tracks, cam_names, d, frozen=None):
    """Central-difference Jacobian (N*2, n_cam) of the visual residuals (zero columns for the
    ``frozen`` entries), the residuals (N*2,) and the mask of the observations valid at every
    evaluation."""
    r0 = visual_residuals(model, tracks, cam_names, d)
    ok = r0.valid.copy()
    cols = []
    for j, n in enumerate(cam_names):
        if frozen is not None and frozen[j]:
            cols.append(np.zeros_like(r0.r_px))
            continue
        h = FD_STEP[n]
        dp, dm = d.copy(), d.copy()
        dp[j] += h
        dm[j] -= h
        rp = visual_residuals(model, tracks, cam_names, dp)
        rm = visual_residuals(model, tracks, cam_names, dm)
        ok &= rp.valid & rm.valid
        cols.append((rp.r_px - rm.r_px) / (2.0 * h))
    # an observation whose residual moves by more than FD_JUMP_PX over one step is not smooth
    # there (a landmark near degenerate flips between triangulations; measured on an estimator
    # reference: Jacobian column norms 1e22-1e26 that swamped the normal equations)
    for c, n in zip(cols, cam_names):
        ok &= np.isfinite(c).all(axis=1) & (np.abs(c).max(axis=1) * FD_STEP[n] < FD_JUMP_PX)
    J = np.stack([c[ok].ravel() for c in cols], axis=1)
    return r0, ok, J


def _imu_design(t, omega, f_B):
    tc = (t - t.mean())[:, None]
    one = np.ones((len(t), 1))
    return np.hstack([omega, f_B, one, tc]), np.hstack([f_B, one, tc])


def _imu_block(X, k_mats: int):
    """The (3n, p) Jacobian of the prediction (n,3), raveled sample-major, of a linear IMU block
    with the design ``X`` (n, 3 k_mats + 2), in the layout's order: ``k_mats`` 3x3 matrices
    row-major, then the bias and the drift per axis."""
    n, q = X.shape
    p = 3 * q
    J = np.zeros((3 * n, p))
    # theta order: for each matrix m (k_mats of them) its 9 entries row-major, then 3 biases, 3 drifts
    for i in range(3):
        rows = slice(i, 3 * n, 3)   # residual component i of every sample (samples x axes, row major)
        for m in range(k_mats):
            for j in range(3):
                J[rows, m * 9 + i * 3 + j] = X[:, m * 3 + j]
        J[rows, k_mats * 9 + i] = X[:, k_mats * 3]
        J[rows, k_mats * 9 + 3 + i] = X[:, k_mats * 3 + 1]
    return J


def _huber(a: np.ndarray) -> float:
    """Sum of the Huber loss of whitened residuals ``a`` (k = HUBER_K), flat beyond REJECT_K."""
    a = np.minimum(np.abs(a), REJECT_K)
    return float(np.sum(np.where(a <= HUBER_K, 0.5 * a * a, HUBER_K * a - 0.5 * HUBER_K ** 2)))


def fit(model: vis.VisualModel | None, tracks: vis.TrackTable | None, imu_data, config: JointConfig = JointConfig(),
        camera=None, theta0=None, free_camera=None) -> dict:
    """The joint Gauss-Newton on a fixed reference (module docstring).

    ``imu_data``: ``(t, omega_B, f_B, r_gyro, r_acc)`` of :func:`.imu.imu_residuals` or None;
    ``theta0``: the start (deviations; default 0, the calibration); ``free_camera``: names of the
    camera block left free (default all; the others stay at ``theta0``). The IMU blocks take the
    Gauss-Newton step (they are linear); the camera block a Levenberg-Marquardt step (damping
    ``LM_*``), scaled down to stay within :data:`MAX_STEP`, accepted when the camera cost (Huber
    visual at this iteration's residual scale + prior) decreases. Returns ``theta``
    (deviations), ``cov``, the layout, the residual scales and diagnostics (``converged``: the
    Gauss-Newton step was below ``STOP_FRACTION`` of every std)."""
    t_wall = time.perf_counter()
    lay = layout_for(camera if camera is not None else model.camera)
    P = len(lay.names)
    theta = np.zeros(P) if theta0 is None else np.asarray(theta0, float).copy()
    nc = len(lay.camera)
    max_step = np.array([MAX_STEP[n] for n in lay.camera])
    frozen = np.zeros(P, bool)
    if free_camera is not None:
        frozen[:nc] = [n not in free_camera for n in lay.camera]
    use_v = config.visual and model is not None and tracks is not None and tracks.n_tracks > 0
    use_i = config.imu and imu_data is not None and len(imu_data[0]) > 10
    if use_i:
        t, omega, f_B, r_g, r_a = imu_data
        Xg, Xa = _imu_design(t, omega, f_B)
        Jg = _imu_block(Xg, 2)
        Ja = _imu_block(Xa, 1)
        yg, ya = r_g.ravel(), r_a.ravel()
    blocks = [(Jg, yg, lay.gyro0, "gyro"), (Ja, ya, lay.acc0, "acc")] if use_i else []
    sig = {}
    n_obs = 0
    it = 0
    converged = False
    rejected = 0
    lam = LM_LAMBDA_START
    S = lay.prior                             # steps are solved in units of the prior sigmas
    H = np.diag(1.0 / S ** 2)
    for it in range(1, config.iterations + 1):
        H = np.diag(1.0 / S ** 2)
        g = theta / S ** 2
        imu_w = {}
        if use_v:
            r0, ok, Jv = _visual_jacobian(model, tracks, lay.camera, theta[:nc], frozen[:nc])
            rv = r0.r_px[ok].ravel()
            s_v = max(vis.robust_sigma(rv), vis.SIGMA_FLOOR_PX)
            a_v = np.abs(rv) / s_v
            w = np.where(a_v > REJECT_K, 0.0, HUBER_K / np.maximum(a_v, HUBER_K))
            H[:nc, :nc] += Jv.T @ (Jv * w[:, None]) / s_v ** 2
            g[:nc] += Jv.T @ (w * rv) / s_v ** 2
            sig["visual_px"] = s_v
            n_obs = int(ok.sum())
        for J, y, a0, name in blocks:
            sl = slice(a0, a0 + J.shape[1])
            e = (y - J @ theta[sl]).reshape(-1, 3)
            s_ax = np.maximum(1.4826 * np.median(np.abs(e - np.median(e, axis=0)), axis=0), 1e-300)
            wr = np.where(np.abs(e) > REJECT_K * s_ax, 0.0, 1.0 / s_ax ** 2).ravel()
            imu_w[name] = wr
            H[sl, sl] += J.T @ (J * wr[:, None])
            g[sl] -= J.T @ (wr * e.ravel())
            sig[f"{name}_per_axis"] = s_ax.tolist()
        if frozen.any():    # a frozen entry: no step (its prior row and column only)
            H[frozen, :] = 0.0
            H[:, frozen] = 0.0
            H[frozen, frozen] = 1.0 / S[frozen] ** 2
            g[frozen] = 0.0
        Hs = H * S[:, None] * S[None, :]
        step = -S * np.linalg.solve(Hs, g * S)          # Gauss-Newton; exact for the linear IMU blocks
        std = np.sqrt(np.diag(np.linalg.inv(Hs))) * S
        if np.all(np.abs(step) < STOP_FRACTION * std):
            theta = theta + step
            converged = True
            break
        if use_v:   # the camera block (no coupling to the IMU blocks in H): Levenberg-Marquardt
            Hc, gc, Sc = Hs[:nc, :nc], g[:nc] * S[:nc], S[:nc]
            r_old = r0.r_px
            for _ in range(LM_TRIES):
                dc = -Sc * np.linalg.solve(Hc + lam * np.diag(np.diag(Hc)), gc)
                big = np.max(np.abs(dc) / max_step)
                if big > 1.0:
                    dc /= big
                new = visual_residuals(model, tracks, lay.camera, theta[:nc] + dc)
                m = ok & new.valid
                c_new = _huber(new.r_px[m].ravel() / s_v) + 0.5 * float(np.sum(((theta[:nc] + dc) / Sc) ** 2))
                c_old = _huber(r_old[m].ravel() / s_v) + 0.5 * float(np.sum((theta[:nc] / Sc) ** 2))
                if c_new < c_old:
                    lam = max(lam / 10.0, LM_LAMBDA_MIN)
                    break
                lam *= 10.0
                rejected += 1
            else:
                dc = np.zeros(nc)   # no decrease at any damping: stay (a minimum within the FD noise)
            step[:nc] = dc
        theta = theta + step
        if use_v and not np.any(step[:nc]):
            break
    # the covariance of the last linearization (converged: its step was below STOP_FRACTION std)
    Hs = H * S[:, None] * S[None, :]
    cov = np.linalg.inv(Hs) * S[:, None] * S[None, :]
    return {"theta": theta, "cov": cov, "layout": lay, "sigma": sig, "iterations": it, "converged": converged,
            "rejected_steps": rejected, "n_visual_obs": n_obs,
            "n_imu_samples": int(len(imu_data[0])) if use_i else 0, "visual": bool(use_v), "imu": bool(use_i),
            "wall_s": time.perf_counter() - t_wall}


def separability(result: dict, config: JointConfig = JointConfig(), calibration: dict | None = None) -> dict:
    """The report's ``joint`` section: per reported parameter its estimate (deviation and, for the
    camera block, the absolute value), std, unit, prior sigma, separable flag and the partners
    with ``|rho|`` above the threshold; derived scale / misalignment scalars; settings."""
    lay, th, C = result["layout"], result["theta"], result["cov"]
    std = np.sqrt(np.diag(C))
    rho = C / np.outer(std, std)
    params = []
    for i, n in enumerate(lay.names):
        if not lay.reported[i]:
            continue
        partners = [{"name": lay.names[j], "correlation": float(rho[i, j])} for j in np.argsort(-np.abs(rho[i]))
                    if j != i and abs(rho[i, j]) > config.correlation_threshold]
        frac = float(std[i] / lay.prior[i])
        reasons = []
        if partners:
            p = partners[0]
            reasons.append(f"|correlation| {abs(p['correlation']):.3f} with {p['name']} "
                           f"> {config.correlation_threshold}")
        if frac > config.std_fraction_threshold:
            reasons.append(f"std {frac:.2f} of its prior sigma > {config.std_fraction_threshold}")
        plausible = bool(abs(th[i]) <= PLAUSIBLE_PRIOR_SIGMAS * lay.prior[i])
        e = {"name": n, "estimate": float(th[i]), "std": float(std[i]), "unit": lay.units[i],
             "prior_sigma": float(lay.prior[i]), "std_over_prior": frac, "separable": not reasons,
             "reason": "; ".join(reasons) or None, "correlated_with": partners, "plausible": plausible}
        if calibration and n in calibration:
            e["calibration"] = float(calibration[n])
            e["value"] = float(calibration[n] + th[i])
        params.append(e)
    derived = {}
    P = len(th)
    for s in ("gyro", "acc"):
        i0 = lay.index(f"{s}_E_xx")
        derived[f"{s}_scale"] = _linear(th, C, _scale_weights(P, i0))
        derived[f"{s}_misalignment_lower_pattern"] = _linear(th, C, _misalignment_weights(P, i0))
    return {"parameters": params, "derived": derived, "correlation_threshold": config.correlation_threshold,
            "std_fraction_threshold": config.std_fraction_threshold, "residual_sigma": result["sigma"],
            "iterations": result["iterations"], "converged": result.get("converged"),
            "rejected_steps": result.get("rejected_steps"), "n_visual_obs": result["n_visual_obs"],
            "n_imu_samples": result["n_imu_samples"], "wall_s": result["wall_s"],
            "not_separable": [p["name"] for p in params if not p["separable"]],
            "implausible": [p["name"] for p in params if not p["plausible"]],
            "names": lay.names, "correlation": rho.tolist()}


def _scale_weights(P, i0):
    w = np.zeros(P)
    w[[i0, i0 + 4, i0 + 8]] = 1.0 / 3.0          # trace(E) / 3
    return w


def _misalignment_weights(P, i0):
    w = np.zeros(P)                               # (E_yx - E_zx + E_zy) / 3: the simulator's pattern
    w[i0 + 3], w[i0 + 6], w[i0 + 7] = 1.0 / 3.0, -1.0 / 3.0, 1.0 / 3.0
    return w


def _linear(th, C, w) -> dict:
    return {"estimate": float(w @ th), "std": float(np.sqrt(w @ C @ w))}


COARSE_OFFSET_STEP_S = 1e-3     # the grid of coarse_offset: 1 ms steps over +-2 prior sigmas (40 ms)
STAGE_ONE = ("time_offset", "line_delay", "k1")   # the camera parameters of the catalogue's fit


def coarse_offset(model: vis.VisualModel, tracks: vis.TrackTable) -> float:
    """The deviation of the time offset, on a grid of ``COARSE_OFFSET_STEP_S`` over
    ``+-2 PRIOR_SIGMA['time_offset']``, that minimizes the robust sigma of the visual residuals
    (line delay and camera as calibrated): a start inside Gauss-Newton's basin. Half a step
    (0.5 ms) is well inside it: the catalogue's own fit moves 5 ms per iteration."""
    span = 2.0 * PRIOR_SIGMA["time_offset"]
    grid = np.arange(-span, span + 0.5 * COARSE_OFFSET_STEP_S, COARSE_OFFSET_STEP_S)
    sig = [vis.robust_sigma(vis.residuals(model, tracks, (model.time_offset_s + d, model.line_delay_s, 0.0)).r_px)
           for d in grid]
    return float(grid[int(np.nanargmin(sig))])


def calibration_values(cal, lay: Layout) -> dict:
    """The calibration's value of each camera-block parameter (the prior mean)."""
    out = {"time_offset": float(cal.time_offset_s), "line_delay": float(cal.line_delay_s or 0.0)}
    for n in lay.camera[2:]:
        out[n] = float(getattr(cal.camera, n))
    return out


def joint_on_reference(seq, spline, t_lo: float, t_hi: float, config: JointConfig = JointConfig(),
                       max_seconds: float | None = None, start: dict | None = None) -> dict:
    """Tracks and IMU residuals of ``seq`` on ``spline`` over ``[t_lo, t_hi]`` s, then :func:`fit`
    from ``start`` (name -> deviation; the rest 0). Without ``start``: the offset of
    :func:`coarse_offset`, then the fit of ``STAGE_ONE`` (offset, line delay, k1: the catalogue's
    camera parameters) alone, then everything. Measured: from 0 the ten-parameter Gauss-Newton
    did not reach fast-1's -8.5 ms and -11.8 us/row (stuck at -0.08 ms); the catalogue's
    three-parameter fit from 0 did not reach fast-1's -9 ms and -12 us/row (+0.06 ms, 3.5 px);
    with the offset from the grid and before ``REJECT_K``, neither fit reached medium-1's -8.5 ms
    and k1 -0.037 (-10.3 ms / k1 -0.003 and -9.7 ms / -0.002, 0.76-0.84 px, 10 iterations); with
    both, stage one converged in 9 iterations to -8.53 ms / -0.0372, the whole fit in 4 more."""
    t0_ns = int(seq.imu.t_ns[0])
    cal = seq.calibration
    tracks = vis.track_table(seq.features, t0_ns, t_lo, t_hi)
    model = vis.VisualModel(spline, cal.camera, np.asarray(cal.T_B_C), float(cal.line_delay_s or 0.0),
                            float(cal.time_offset_s))
    imu_data = imu_mod.imu_residuals(seq.imu, spline, t0_ns, seq.gravity_m_s2)
    if max_seconds is not None:
        m = imu_data[0] <= max_seconds
        imu_data = tuple(x[m] for x in imu_data)
    lay = layout_for(cal.camera)
    if start is None:
        start = {"time_offset": coarse_offset(model, tracks)}
        stage1 = [n for n in STAGE_ONE if n in lay.camera]
        th = np.zeros(len(lay.names))
        th[0] = start["time_offset"]
        first = fit(model, tracks, None, dataclasses.replace(config, iterations=config.stage_one_iterations),
                    theta0=th, free_camera=stage1)
        start = {n: first["theta"][lay.index(n)] for n in stage1}
    theta0 = np.zeros(len(lay.names))
    for n, v in (start or {}).items():
        theta0[lay.index(n)] = float(v)
    return fit(model, tracks, imu_data, config, theta0=theta0)


def corrected_sequence(seq, result: dict, base_config):
    """``(sequence, estimator config)`` with the whole joint estimate applied as known: offset,
    line delay, intrinsics and distortion in the calibration (the observations' normalized
    coordinates undistorted again with the new camera), the raw IMU corrected by the sensor
    matrices ``gyro' = M_g^-1 (gyro - G acc')``, ``acc' = M_a^-1 acc`` (the accelerometer reading
    stands in for the specific force in the g-sensitivity term; its bias is left in, as the
    estimator estimates it). An implausible entry (:func:`plausible_part`) is not applied."""
    from gtsam_rsvio.datasets.sequence import FrameObservations, ImuSamples

    lay, th = result["layout"], plausible_part(result)
    cal = seq.calibration
    d = dict(zip(lay.names, th))
    cam_kw = {n: getattr(cal.camera, n) + d[n] for n in lay.camera[2:]}
    cam = dataclasses.replace(cal.camera, **cam_kw)
    td = float(cal.line_delay_s or 0.0) + d["line_delay"]
    cal2 = dataclasses.replace(cal, camera=cam, time_offset_s=cal.time_offset_s + d["time_offset"], line_delay_s=td)
    cfg = dataclasses.replace(base_config, line_delay_init_s=td)
    feats = [FrameObservations(o.t_ns, o.feature_ids, o.uv_raw, cam.undistort(o.uv_raw) if len(o) else o.xy_norm)
             for o in seq.features]
    g0, a0 = lay.index("gyro_E_xx"), lay.index("acc_E_xx")
    M_g = np.eye(3) + th[g0:g0 + 9].reshape(3, 3)
    G = th[g0 + 9:g0 + 18].reshape(3, 3)
    M_a = np.eye(3) + th[a0:a0 + 9].reshape(3, 3)
    acc = np.linalg.solve(M_a, seq.imu.acc_m_s2.T).T
    gyro = np.linalg.solve(M_g, (seq.imu.gyro_rad_s - acc @ G.T).T).T
    seq2 = dataclasses.replace(seq, calibration=cal2, features=feats, imu=ImuSamples(seq.imu.t_ns, gyro, acc))
    return seq2, cfg


def plausible_part(result: dict) -> np.ndarray:
    """theta with the entries beyond ``PLAUSIBLE_PRIOR_SIGMAS`` prior sigmas set to 0. Measured
    on an images-mode estimator reference whose accelerometer residual was 0.4 m/s^2 (15x the
    noise): accelerometer E entries of -0.26..-0.41 (5-8 prior sigmas); applied, they made the
    re-refinement diverge (line delay 0.80 s/row)."""
    lay, th = result["layout"], np.asarray(result["theta"], float)
    return np.where(np.abs(th) <= PLAUSIBLE_PRIOR_SIGMAS * lay.prior, th, 0.0)


def compose(first: dict, second: dict) -> dict:
    """The estimate of a second fit made on the sequence corrected by the first: the deviations
    add (first order for the sensor matrices: ``(I + E1)(I + E2) ~ I + E1 + E2``, exact enough at
    the 1e-2 sizes the priors allow, second-order terms below 1e-4); the covariance is the
    second's (conditional on the reference the second fit ran on)."""
    out = dict(second)
    out["theta"] = first["theta"] + second["theta"]
    out["applied"] = first["theta"]
    return out
