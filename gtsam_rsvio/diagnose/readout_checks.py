"""Is a readout fit a result? Plausibility flags and an error bar that covers the spread (issue 16, item 5).

:func:`~.gyro_readout.fit_readout` always returns numbers; on a real clip they can be wrong
without saying so. One clip of the RealSense recording (issue 16) gave 21.5 +- 1.1 ms with a
camera-gyro rotation 145 degrees off and a gyro bias of 0.19 rad/s; 1.5 s clips of the same
recording gave 26.2, 20.9 and 7.5 ms with stated errors of 0.3-0.8 ms. Here each window's fit is
checked against what a rigid camera on a MEMS gyro can be, and the summary's error bar against
the spread of the windows.

Per window (:func:`window_flags`), a fit is set aside (``ReadoutWindow.flags``, kept out of the
summary like a window that rotated too little) when

- its gyro bias exceeds :data:`MAX_GYRO_BIAS_RAD_S`, twice the bias a gyroscope can have in the
  initializer's prior (``InitConfig.gyro_bias_prior_sigma_rad_s``, 0.05 rad/s): the bias then
  absorbs a misfit (a wrong rotation, motion the model lacks);
- a given camera-gyro rotation (``--camchain``, not held) moved by more than
  :data:`MAX_ROTATION_CHANGE_DEG` in the fit: a calibration is not that far off;
- its readout is negative beyond :data:`NEGATIVE_READOUT_SES` of its formal errors: no sensor
  reads out backwards along the axis the fit was given (the Honor V10 clip of
  ``benchmarks/rs_phone.py`` gave -2.13 +- 0.31 ms on ``v`` at 0.04 px per ms of sensitivity);
- a hypothesis held at its readout fits better than the free fit (cost lower by more than
  :data:`COST_TOLERANCE_REL`): the free fit stopped in a local minimum, its numbers are not the
  minimum's.

Across windows (:func:`rotation_outliers`): a rigid mount has one rotation. The windows' medoid
rotation (the one with the least sum of angles to the others) is the reference: one wrong window
does not move it, where it moves a chordal mean (one 90-degree outlier among five windows moved
it 14 degrees, which set every good window aside). A window whose rotation is more than
:data:`MAX_ROTATION_CHANGE_DEG` from it is set aside (two windows that far apart: both are).
Why 5 degrees: two 0.5 s windows of the simulator's fast-1 agree within 0.35 degrees
(tests/test_readout_windows.py asserts under 1); a wrong axis permutation is 90 degrees off or
more.

Error bar (:func:`spread_check`). Over the ``n`` windows kept, with readouts ``r_i`` and formal
errors ``s_i``, the weighted mean ``r_bar`` has formal error ``(sum 1/s_i^2)^-1/2``; the windows
are independent stretches of the same data, so ``chi2 = sum ((r_i - r_bar) / s_i)^2`` follows
chi-square with ``n - 1`` degrees of freedom when the formal errors are right. The reported
error is the formal one times the Birge ratio ``max(1, sqrt(chi2 / (n - 1)))``: the factor by
which the windows scatter more than their errors say. When ``P(chi2) < SPREAD_P_VALUE`` the
summary says the formal errors understate the spread, and by how much. One window: no spread to
check, and the summary says so. Measured on the simulator (:mod:`.readout_windows`' docstring:
fast-1, four 3 s windows at 14.17 / 14.50 / 14.12 / 14.38 ms, formal errors 0.07-0.08 ms, truth
14.15 ms): chi2 about 17 on 3 dof, a Birge ratio of about 2.4, so the mean's error goes from a
formal 0.04 ms to about 0.09 ms (equal errors of 0.075 ms taken), and its 0.14 ms distance from
the truth goes from 3.8 formal errors to 1.6. Two 0.5 s windows (tests/test_readout_windows.py) scatter 4x their formal errors.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2 as chi2_dist

from gtsam_rsvio.estimator.initialization.config import InitConfig

#: a gyro bias beyond this is the fit absorbing a misfit, not a sensor's (2x the initializer's prior sigma)
MAX_GYRO_BIAS_RAD_S = 2.0 * InitConfig.gyro_bias_prior_sigma_rad_s
#: a camera-gyro rotation further than this from the calibration's or the other windows' (module docstring)
MAX_ROTATION_CHANGE_DEG = 5.0
#: a readout below minus this many formal errors is read backwards: not a sensor's
NEGATIVE_READOUT_SES = 3.0
#: a held hypothesis whose cost is below the free fit's by more than this share contradicts it
COST_TOLERANCE_REL = 1e-4
#: below this chi-square tail probability the windows scatter more than their formal errors allow
SPREAD_P_VALUE = 0.01


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of ``R_a^T R_b``, degrees."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def medoid(Rs: list) -> np.ndarray:
    """The rotation of ``Rs`` with the least sum of angles to the others."""
    cost = [sum(rotation_angle_deg(R, S) for S in Rs) for R in Rs]
    return np.asarray(Rs[int(np.argmin(cost))])


def window_flags(fit, R_given: np.ndarray | None = None, rotation_held: bool = False) -> list[str]:
    """Why one window's fit is not a result (module docstring); empty when it is plausible."""
    flags = []
    b = float(np.linalg.norm(fit.gyro_bias_rad_s))
    if b > MAX_GYRO_BIAS_RAD_S:
        flags.append(f"gyro bias {b:.3f} rad/s beyond {MAX_GYRO_BIAS_RAD_S:g} rad/s (the fit absorbs a misfit)")
    se = fit.readout_se_s
    if np.isfinite(se) and fit.readout_s < -NEGATIVE_READOUT_SES * se:
        flags.append(f"readout {fit.readout_s * 1e3:.2f} +- {se * 1e3:.2f} ms is negative (read backwards)")
    if R_given is not None and not rotation_held:
        a = rotation_angle_deg(R_given, fit.R_G_C)
        if a > MAX_ROTATION_CHANGE_DEG:
            flags.append(f"camera-gyro rotation {a:.1f} deg from the calibration's (more than {MAX_ROTATION_CHANGE_DEG:g})")
    for name, h in fit.hypotheses.items():
        if h["cost"] < fit.cost * (1.0 - COST_TOLERANCE_REL):
            flags.append(f"the held {name} (readout {h['readout_s'] * 1e3:.2f} ms) fits better than the free fit "
                         f"(cost {h['cost']:.1f} < {fit.cost:.1f}): a local minimum")
    return flags


def rotation_outliers(Rs: list) -> list[str | None]:
    """Per rotation, why it is set aside against the others (None: kept); see the module docstring."""
    n = len(Rs)
    if n < 2:
        return [None] * n
    if n == 2:
        a = rotation_angle_deg(Rs[0], Rs[1])
        flag = (f"camera-gyro rotation {a:.1f} deg from the other window's (a rigid mount has one; more than "
                f"{MAX_ROTATION_CHANGE_DEG:g})") if a > MAX_ROTATION_CHANGE_DEG else None
        return [flag, flag]
    R_ref = medoid(Rs)
    out = []
    for R in Rs:
        a = rotation_angle_deg(R_ref, R)
        out.append(f"camera-gyro rotation {a:.1f} deg from the windows' medoid (a rigid mount has one; more than "
                   f"{MAX_ROTATION_CHANGE_DEG:g})" if a > MAX_ROTATION_CHANGE_DEG else None)
    return out


def spread_check(values: np.ndarray, se: np.ndarray) -> dict:
    """Weighted mean, its formal error, the Birge ratio and the error that covers the spread
    (module docstring); ``values`` and ``se`` of the windows kept, same units."""
    v, s = np.asarray(values, dtype=float), np.asarray(se, dtype=float)
    ok = np.isfinite(v) & np.isfinite(s) & (s > 0)
    v, s = v[ok], s[ok]
    if v.size == 0:
        return {"mean": None, "formal_se": None, "birge_ratio": None, "se": None, "chi2": None, "dof": 0,
                "p_value": None, "understated": False, "note": "no window with a finite error"}
    w = 1.0 / s ** 2
    mean = float(np.sum(w * v) / np.sum(w))
    formal = float(np.sum(w) ** -0.5)
    dof = int(v.size - 1)
    if dof == 0:
        return {"mean": mean, "formal_se": formal, "birge_ratio": None, "se": formal, "chi2": None, "dof": 0,
                "p_value": None, "understated": False,
                "note": "one window: its formal error is not checked against a spread"}
    chi2 = float(np.sum(((v - mean) / s) ** 2))
    p = float(chi2_dist.sf(chi2, dof))
    birge = float(np.sqrt(chi2 / dof))
    under = p < SPREAD_P_VALUE
    note = (f"the windows scatter {birge:.1f}x more than their formal errors allow (P = {p:.2g}): the error is scaled "
            f"by that factor" if under else f"the windows' scatter is within their formal errors (P = {p:.2g})")
    return {"mean": mean, "formal_se": formal, "birge_ratio": birge, "se": formal * max(1.0, birge), "chi2": chi2,
            "dof": dof, "p_value": p, "understated": bool(under), "note": note}
