"""The embedded default job behind ``gtsam-rsvio demo`` (no download needed).

Current stage: fits the continuous-time trajectory to a smooth synthetic handheld motion
(angular rates up to ~3 rad/s) and reports the fit error and the evaluation speed. When the
estimator lands, this becomes: simulate a rolling-shutter sequence and run Ctrl-VIO on it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from gtsam_rsvio.errors import InputError
from gtsam_rsvio.trajectory.fit import fit_spline
from gtsam_rsvio.trajectory.so3 import exp_np, log_np


def _synthetic_motion(t: np.ndarray, seed: int):
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.3, 1.2, size=(2, 3))
    ph = rng.uniform(0, 2 * np.pi, size=(2, 3))
    rotvec = 0.6 * np.sin(2 * np.pi * f[0] * t[:, None] + ph[0])
    p = 0.8 * np.sin(2 * np.pi * f[1] * t[:, None] + ph[1])
    R = np.array([exp_np(w) for w in rotvec])
    return R, p


def run_demo(out_dir: str, seed: int = 0) -> list[str]:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create the output folder: {err.strerror}", out) from err
    t = np.arange(0.0, 10.0, 0.005)
    R, p = _synthetic_motion(t, seed)
    t0 = time.perf_counter()
    spline = fit_spline(t, R, p, dt_s=0.05)
    fit_s = time.perf_counter() - t0
    ev = spline.evaluate(t, jacobians=True)
    t1 = time.perf_counter()
    ev = spline.evaluate(t, jacobians=True)
    eval_us = (time.perf_counter() - t1) / len(t) * 1e6
    rot_err = np.array([np.linalg.norm(log_np(a.T @ b)) for a, b in zip(R, ev.R_W_B)])
    pos_err = np.linalg.norm(ev.p_W_B - p, axis=1)
    summary = {
        "samples": int(len(t)),
        "control_points": int(spline.n),
        "fit_seconds": fit_s,
        "rot_err_rms_rad": float(np.sqrt(np.mean(rot_err**2))),
        "pos_err_rms_m": float(np.sqrt(np.mean(pos_err**2))),
        "peak_omega_rad_s": float(np.linalg.norm(ev.omega_B, axis=1).max()),
        "eval_us_per_time_with_jacobians": eval_us,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return [f"{k}: {v:.6g}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items()] + [
        f"wrote {out / 'summary.json'}"
    ]
