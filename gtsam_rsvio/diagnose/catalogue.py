"""The catalogue of unmodelled effects: statistic, decision rule, estimate, correction.

Every test estimates the effect's magnitude with the effect added to the model on the fixed
reference trajectory (:mod:`.visual` for the camera side, :mod:`.imu` for the IMU side) and
decides ``detected = |estimate| > threshold``. The statistic is ``|estimate|`` in SI units, so the
threshold is a magnitude: half the smallest magnitude of a real device
(:data:`gtsam_rsvio.simulation.config.EFFECT_RANGES`), which makes the 20 % estimate tolerance and
the decision compatible. The false-alarm rate is stated per test from the spread of the estimate
on clean sequences (``NULL_SIGMA``, MEASURED by ``benchmarks/model_study.py --detection`` on
clean medium-1 sequences, see docs/model-study.md) under a Gaussian null:
``P_fa = 2 (1 - Phi(threshold / sigma_null))``.

The effect found (``run._pick``: camera parameters first, then outlier tracks, then the largest
``statistic / threshold``) is added to the model (:func:`corrected_sequence`) and the reference
re-run; its final estimate is the applied value plus what the re-run still measures, when the
re-run explains the data better (``run.diagnose_sequence``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gtsam_rsvio.datasets.sequence import ImuSamples, Sequence

# name -> (unit, threshold). Thresholds: half the smallest real-device magnitude.
TESTS = {
    "time_offset": ("s", 1.5e-3),
    "line_delay_mismatch": ("s", 2.5e-6),
    "distortion_mismatch": ("1", 5e-3),
    "imu_scale": ("1", 2.5e-3),
    "imu_misalignment": ("rad", 5e-4),
    "colored_imu_noise": ("m s^-2", 0.025),
    "outlier_tracks": ("1", 0.025),
}

# Standard deviation of each estimate on CLEAN sequences, per reference. MEASURED: 10 clean
# medium-1 sequences of 6 s (simulator seeds 200..209), ``benchmarks/model_study.py --only
# detection`` (docs/figures/model_study.json, detection.groundtruth.null_sigma). With 10 samples
# the sigma itself is uncertain by ~25 %; the rates below are the Gaussian extrapolation, the
# measured count is 0 false alarms in 10 clean sequences. Estimator reference (the product path:
# Ctrl-VIO, then the batch refinement): 10 clean medium-1 sequences of 10 s, same seeds,
# detection.estimator.null_sigma; measured 1 false alarm in 10 (misalignment, -0.000504 against
# 0.0005: its stated rate is 7 %, every other test's below 1e-6).
NULL_SIGMA = {
    "groundtruth": {"time_offset": 3.98e-05, "line_delay_mismatch": 1.42e-07, "distortion_mismatch": 7.51e-05,
                    "imu_scale": 1.03e-04, "imu_misalignment": 9.75e-05, "colored_imu_noise": 4.44e-03,
                    "outlier_tracks": 6.41e-04},
    "estimator": {"time_offset": 2.26e-05, "line_delay_mismatch": 1.14e-07, "distortion_mismatch": 7.38e-05,
                  "imu_scale": 3.05e-04, "imu_misalignment": 2.77e-04, "colored_imu_noise": 2.30e-03,
                  "outlier_tracks": 6.15e-04},
}


def false_alarm_rate(name: str, reference: str) -> float | None:
    sig = NULL_SIGMA.get(reference, {}).get(name)
    if not sig:
        return None
    z = TESTS[name][1] / sig
    return float(math.erfc(z / math.sqrt(2.0)))


def _confidence(name: str, statistic: float, reference: str, se: float | None) -> float:
    """P(|estimate| < statistic) under the null: 1 - the p-value of the observed statistic."""
    sig = NULL_SIGMA.get(reference, {}).get(name) or se
    if not sig or not np.isfinite(sig) or sig <= 0:
        return float("nan")
    return float(math.erf(statistic / (sig * math.sqrt(2.0))))


def entry(name, estimate, se=None, reference="estimator", extra=None) -> dict:
    unit, thr = TESTS[name]
    stat = abs(float(estimate))
    return {"name": name, "statistic": stat, "threshold": thr, "detected": bool(stat > thr), "decidable": True,
            "estimate": float(estimate), "standard_error": None if se is None else float(se), "unit": unit,
            "confidence": _confidence(name, stat, reference, se),
            "false_alarm_rate": false_alarm_rate(name, reference), **(extra or {})}


def corrected_sequence(seq: Sequence, name: str, est: dict, base_config):
    """``(sequence, estimator config)`` with the effect ``name`` added to the model at the
    estimated magnitude (the parameter the estimator would carry, applied as known)."""
    cal = seq.calibration
    cfg = base_config
    if name == "time_offset":
        cal = dataclasses.replace(cal, time_offset_s=cal.time_offset_s + est["estimate"])
    elif name == "line_delay_mismatch":
        td = (cal.line_delay_s or 0.0) + est["estimate"]
        cal = dataclasses.replace(cal, line_delay_s=td)
        cfg = dataclasses.replace(cfg, line_delay_init_s=td)
    elif name == "distortion_mismatch":
        cam = dataclasses.replace(cal.camera, k1=cal.camera.k1 + est["estimate"])
        cal = dataclasses.replace(cal, camera=cam)
        # the observations carry normalized coordinates undistorted with the OLD model
        from gtsam_rsvio.datasets.sequence import FrameObservations

        seq = dataclasses.replace(seq, features=[
            FrameObservations(o.t_ns, o.feature_ids, o.uv_raw, cam.undistort(o.uv_raw) if len(o) else o.xy_norm)
            for o in seq.features])
    elif name in ("imu_scale", "imu_misalignment"):
        M = np.eye(3) + np.asarray(est["gyro_matrix_E"])
        if name == "imu_scale":
            Ma = np.eye(3) * (1.0 + est["estimate"])
        else:
            a = est["estimate"]
            Ma = np.eye(3) + np.array([[0, 0, 0], [a, 0, 0], [-a, a, 0.0]])
        gyro = np.linalg.solve(M, seq.imu.gyro_rad_s.T).T
        acc = np.linalg.solve(Ma, seq.imu.acc_m_s2.T).T
        seq = dataclasses.replace(seq, imu=ImuSamples(seq.imu.t_ns, gyro, acc))
    elif name == "colored_imu_noise":
        n = seq.imu_noise
        bw = est["band_hz"][1] - est["band_hz"][0]
        add_a = est["excess_power_acc"] / (2.0 * bw)
        add_g = est["excess_power_gyro"] / (2.0 * bw)
        seq = dataclasses.replace(seq, imu_noise=dataclasses.replace(
            n, accelerometer_noise_density=math.sqrt(n.accelerometer_noise_density ** 2 + max(add_a, 0.0)),
            gyroscope_noise_density=math.sqrt(n.gyroscope_noise_density ** 2 + max(add_g, 0.0))))
    elif name == "outlier_tracks":
        bad = set(int(i) for i in est["flagged_feature_ids"])
        seq = dataclasses.replace(seq, features=[_drop(obs, bad) for obs in seq.features])
    if cal is not seq.calibration:
        seq = dataclasses.replace(seq, calibration=cal)
    return seq, cfg


def _drop(obs, bad: set):
    from gtsam_rsvio.datasets.sequence import FrameObservations

    keep = np.array([int(i) not in bad for i in obs.feature_ids], dtype=bool)
    return FrameObservations(obs.t_ns, obs.feature_ids[keep], obs.uv_raw[keep], obs.xy_norm[keep])
