"""The IMU noise the window's own residuals measure: the run's second noise check (issue 13).

Before the run, :func:`~gtsam_rsvio.estimator.preflight.check_imu` measures the white noise from
the raw data (a still stretch, else the high-frequency residual) and uses it. That level says
nothing about what the estimator then makes of the samples. This check reads the solved
residuals instead.

When keyframe ``s`` leaves the window, the raw IMU factors of its interval ``[t_s, t_s1)`` have
been solved in every window that held them (up to 11); their residuals (eq. 10)

    e_g = omega_B(t) - omega_meas + b_g,    e_a = R_W_B(t)^T (a_W(t) - g_W) - a_meas + b_a

are then as final as they get. Per sensor the whitened mean square is accumulated over the run,

    chi2_g = sum |e_g|^2 / (3 N sigma_g^2),    sigma_g = sigma_g_c sqrt(rate)   (discrete, per sample)

and likewise ``chi2_a``. With the right model each sample's residual is white noise minus the
part the fit absorbs. Per knot interval ``dt`` the spline has 3 rotational and 3 translational
degrees of freedom against ``3 rate dt`` residuals of each sensor. At most the share
``f = 1 / (rate dt)`` is absorbed (all of it if nothing else constrained the spline; vision
constrains it too), so ``E[chi2] >= 1 - f``. The reported ratio

    ratio = sqrt(chi2 / (1 - f))

estimates ``sigma_true / sigma_used``; the correction over-states the fit's share (vision
constrains the spline too). Measured with the true noise given (seed 3, 15 s, feature mode,
knots 0.05 s): gyro 1.03 / 1.01 and accelerometer 1.07 / 0.98 on medium-1 / slow-1; with the
gyro stated 4x too low, 4.11. On fast-1 it also measures the spline's misfit: accelerometer
3.8x at 0.03 s knots, gyro 6.1x and accelerometer 10.4x at 0.05 s (issue 19's 10 sigma).
A ratio beyond
:data:`~gtsam_rsvio.datasets.imu_quality.ImuQualityConfig.noise_factor` (3x) either way is
reported in ``events.log`` and ``summary.json`` (``imu_residuals``). Above it, the samples are
noisier than the model the window uses, or the spline cannot follow the motion at this knot
spacing (a smaller spacing tells the two apart: the misfit falls with it, the noise does not).
Below it, the model the window uses is too pessimistic.

The check writes its verdict once ``WARN_AFTER_S`` seconds of samples are in, and its final
figures at the end of the run. It does not re-weight the window: a noise model changed mid-run
would leave the marginalization priors built under the old one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_rsvio.datasets.imu_quality import ImuQualityConfig

#: seconds of IMU samples read before the first verdict (10 s at 200 Hz: 2000 samples a sensor,
#: the ratio's standard error ~ 1/sqrt(2 x 6000) = 1 %)
WARN_AFTER_S = 10.0


@dataclass
class ImuResidualCheck:
    """Accumulates the leaving keyframes' raw IMU residuals (module docstring)."""

    gyro_sigma: float         # per-sample sigma the window uses, rad/s
    acc_sigma: float          # m/s^2
    rate_hz: float
    knot_dt_s: float          # the spacing until add() says otherwise (adaptive knots), s
    factor: float = ImuQualityConfig.noise_factor   # a ratio beyond this (or below its inverse) disagrees
    sum_g: float = 0.0        # sum of |e_g / sigma_g|^2
    sum_a: float = 0.0
    samples: int = 0
    warned: bool = False
    sum_share: float = 0.0    # sum over samples of their interval's absorbed share
    dt_range_s: tuple = ()    # (min, max) knot spacing of the intervals added, s

    @classmethod
    def for_noise(cls, noise, knot_dt_s: float, factor: float = ImuQualityConfig.noise_factor) -> "ImuResidualCheck":
        return cls(float(noise.gyro_sigma_discrete), float(noise.acc_sigma_discrete), float(noise.rate_hz),
                   float(knot_dt_s), float(factor))

    def add(self, factors, values, knot_dt_s: float | None = None) -> None:
        """Raw IMU factors (6 rows a sample: gyro, then accelerometer) at ``values``, of one
        interval whose knots are ``knot_dt_s`` apart on average (default: ``self.knot_dt_s``)."""
        dt = self.knot_dt_s if knot_dt_s is None else float(knot_dt_s)
        share = self._share(dt)
        for f in factors:
            e = np.asarray(f.unwhitenedError(values), dtype=np.float64).reshape(-1, 2, 3)
            self.sum_g += float(np.sum(e[:, 0] ** 2)) / self.gyro_sigma ** 2
            self.sum_a += float(np.sum(e[:, 1] ** 2)) / self.acc_sigma ** 2
            self.samples += e.shape[0]
            self.sum_share += share * e.shape[0]
            self.dt_range_s = (dt, dt) if not self.dt_range_s else (min(self.dt_range_s[0], dt),
                                                                     max(self.dt_range_s[1], dt))

    def _share(self, dt_s: float) -> float:
        return min(0.5, 1.0 / (self.rate_hz * dt_s))

    @property
    def absorbed_share(self) -> float:
        """The fit's share ``f = 1 / (rate dt)`` of each sensor's residual dof, at most 0.5
        (the samples' mean over their intervals' knot spacings)."""
        return self.sum_share / self.samples if self.samples else self._share(self.knot_dt_s)

    def _knots_text(self) -> str:
        lo, hi = self.dt_range_s or (self.knot_dt_s, self.knot_dt_s)
        return f"{lo:g} s knots" if abs(hi - lo) < 1e-9 else f"{lo:.3g}-{hi:.3g} s knots"

    def ratios(self) -> tuple[float, float]:
        """(gyro, accelerometer) ``sqrt(chi2 / (1 - f))``; nan before any sample."""
        if not self.samples:
            return float("nan"), float("nan")
        k = 3.0 * self.samples * (1.0 - self.absorbed_share)
        return float(np.sqrt(self.sum_g / k)), float(np.sqrt(self.sum_a / k))

    def disagrees(self) -> tuple[bool, bool]:
        g, a = self.ratios()
        return (bool(g > self.factor or g < 1.0 / self.factor), bool(a > self.factor or a < 1.0 / self.factor))

    def message(self) -> str:
        g, a = self.ratios()
        dg, da = self.disagrees()
        s = (f"IMU residuals of the solved window ({self.samples} samples): gyro {g:.2f}x, accelerometer "
             f"{a:.2f}x the noise model in use")
        if not (dg or da):
            return s + f" (within {self.factor:g}x)"
        which = " and ".join(n for n, d in (("gyro", dg), ("accelerometer", da)) if d)
        high = [n for n, d, x in (("gyro", dg, g), ("accelerometer", da, a)) if d and x > 1.0]
        low = [n for n, d, x in (("gyro", dg, g), ("accelerometer", da, a)) if d and x < 1.0]
        why = []
        if high:
            why.append(f"{' and '.join(high)}: the samples are noisier than the model, or the spline cannot follow "
                       f"the motion at {self._knots_text()} (a smaller knot spacing tells them apart)")
        if low:
            why.append(f"{' and '.join(low)}: the model is more pessimistic than the samples")
        verb = "disagrees" if " and " not in which else "disagree"
        return s + f": the {which} {verb} beyond {self.factor:g}x; " + "; ".join(why)

    def due(self) -> bool:
        """True once, when ``WARN_AFTER_S`` of samples are in (the first verdict)."""
        if self.warned or self.samples < WARN_AFTER_S * self.rate_hz:
            return False
        self.warned = True
        return True

    def report(self) -> dict:
        g, a = self.ratios()
        dg, da = self.disagrees()
        return {"samples": int(self.samples), "gyro_ratio": g, "acc_ratio": a, "absorbed_share": self.absorbed_share,
                "gyro_disagrees": dg, "acc_disagrees": da, "factor": self.factor}
