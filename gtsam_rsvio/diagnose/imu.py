"""IMU residuals against a reference trajectory, and the IMU-side tests' estimators.

Residuals (``conventions.md`` sensor model): ``r_g = omega_meas - omega_B(t)``,
``r_a = a_meas - R_W_B(t)^T (acc_W(t) - g_W)`` with ``omega_B, R_W_B, acc_W`` from the reference
spline. Under the project's model they are bias + white noise of the configured density.

Unmodelled effects and their estimators:

- sensor matrix: ``r_g = E omega_B + b + b' t + n`` by least squares (a 3x3 ``E = M_g - I``, a
  bias and its drift): ``imu_scale = trace(E) / 3``, ``imu_misalignment`` = the projection of
  ``E`` on the simulator's lower-triangular pattern ``L[1,0] = a, L[2,0] = -a, L[2,1] = a``.
  The gyroscope is used: its input ``omega_B`` has zero mean and is decorrelated from the bias,
  the accelerometer's ``f_B`` is dominated by a near-constant gravity and scale trades with bias.
- coloured noise: the residual power in ``[band_lo, band_hi]`` Hz (above the bandwidth of a spline
  with 0.05 s knots, so trajectory errors do not enter) against the white-noise power the
  configured density predicts there; the excess is the vibration's power, its root the RMS.
"""

from __future__ import annotations

import numpy as np

from gtsam_rsvio.timeutil import to_rel_s

BAND_HZ = (8.0, 95.0)


def imu_residuals(imu, spline, t0_ns: int, gravity_m_s2: float, margin_s: float = 0.1):
    """``(t_s, omega_B, f_B, r_gyro, r_acc)`` for the samples inside the spline's valid interval."""
    t = to_rel_s(imu.t_ns, t0_ns)
    m = (t >= spline.t_min + margin_s) & (t < spline.t_max - margin_s)
    t = t[m]
    ev = spline.evaluate(t)
    g_W = np.array([0.0, 0.0, -gravity_m_s2])
    f_B = np.einsum("nji,nj->ni", ev.R_W_B, ev.acc_W - g_W)
    return t, ev.omega_B, f_B, imu.gyro_rad_s[m] - ev.omega_B, imu.acc_m_s2[m] - f_B


def fit_sensor_matrix(x: np.ndarray, r: np.ndarray, t: np.ndarray):
    """Least squares ``r = E x + b + b' (t - mean t)``; returns ``E`` (3,3), its standard errors
    (3,3) and the residual after the fit."""
    tc = t - t.mean()
    A = np.column_stack([x, np.ones(len(t)), tc])
    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
    e = r - A @ coef
    sig = e.std(axis=0)
    cov_unit = np.linalg.inv(A.T @ A)
    se = np.sqrt(np.diag(cov_unit))[:3, None] * sig[None, :]
    return coef[:3].T, se.T, e


def scale_and_misalignment(E: np.ndarray, se: np.ndarray):
    """``(scale, scale_se, misalignment_rad, misalignment_se)`` from ``E`` (see module doc)."""
    s = float(np.trace(E) / 3.0)
    s_se = float(np.sqrt(np.sum(np.diag(se) ** 2)) / 3.0)
    a = float((E[1, 0] - E[2, 0] + E[2, 1]) / 3.0)
    a_se = float(np.sqrt(se[1, 0] ** 2 + se[2, 0] ** 2 + se[2, 1] ** 2) / 3.0)
    return s, s_se, a, a_se


def psd(x: np.ndarray, rate_hz: float, nperseg: int = 256):
    """One-sided Welch PSD per column ((f,), (f, cols)); units^2 / Hz."""
    from scipy.signal import welch

    nperseg = min(nperseg, len(x))
    f, p = welch(x, fs=rate_hz, nperseg=nperseg, axis=0, detrend="linear")
    return f, p


def band_power(x: np.ndarray, rate_hz: float, band=BAND_HZ):
    """Power (variance) per column in ``band`` Hz from the Welch PSD."""
    f, p = psd(x, rate_hz)
    m = (f >= band[0]) & (f <= band[1])
    df = f[1] - f[0]
    return p[m].sum(axis=0) * df


def white_band_power(density: float, band=BAND_HZ) -> float:
    """Variance in ``band`` of white noise with the continuous-time density ``density`` (sampled
    at rate fs its variance is ``density^2 fs``, spread flat over ``[0, fs/2]``: one-sided PSD
    ``2 density^2``)."""
    return 2.0 * density ** 2 * (band[1] - band[0])


def allan_deviation(x: np.ndarray, rate_hz: float, n_taus: int = 20):
    """Overlapping Allan deviation of a rate signal per column: ``(tau_s, adev)``."""
    n = len(x)
    theta = np.cumsum(x, axis=0) / rate_hz
    taus_n = np.unique(np.logspace(0, np.log10(max(n // 9, 2)), n_taus).astype(int))
    out = []
    for m in taus_n:
        tau = m / rate_hz
        d = theta[2 * m:] - 2 * theta[m:-m] + theta[:-2 * m]
        out.append(np.sqrt(0.5 * np.mean(d ** 2, axis=0)) / tau)
    return taus_n / rate_hz, np.array(out)


def shape_stats(x: np.ndarray) -> dict:
    """Distribution shape of a residual (pooled over columns after removing each column's mean):
    std, excess kurtosis, and the 99.9 % |x| quantile in std units (Gaussian: 3.29)."""
    from scipy.stats import kurtosis

    x = np.asarray(x, float)
    x = x - np.nanmean(x, axis=0)
    v = x[np.isfinite(x)].ravel()
    s = float(v.std())
    return {"std": s, "excess_kurtosis": float(kurtosis(v)),
            "q999_over_std": float(np.quantile(np.abs(v), 0.999) / s) if s > 0 else float("nan"),
            "q99_over_std": float(np.quantile(np.abs(v), 0.99) / s) if s > 0 else float("nan")}
