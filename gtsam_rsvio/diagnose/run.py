"""``diagnose``: run the estimator with the current model, test the residuals for the catalogue of
unmodelled effects, name the one found, add it to the model, re-run, report the gain.

:func:`diagnose_sequence` is the library entry point (``gtsam-rsvio diagnose`` calls it);
:func:`write_report` writes ``report.json`` (schema below) and ``report.md``.

``report.json``::

    {"found": "<name>" | "none", "reference": "estimator" | "groundtruth", "sequence": ...,
     "duration_s": ..., "effects": [{"name", "statistic", "threshold", "detected", "decidable",
       "estimate", "unit", "confidence", "false_alarm_rate", "standard_error", "ape_before_m",
       "ape_after_m", "residuals_before", "residuals_after", ...}, ...],
     "before": {"ape": {...} | null, "residuals": {...}},
     "after": {"ape": ..., "residuals": ..., "estimate": ..., "applied": ...} | null,
     "gain": {"ape_rmse_m": before - after, "visual_sigma_px": ..., ...} | null,
     "joint": {"parameters": [{"name", "estimate" (change from the calibration), "std", "unit",
                "prior_sigma", "std_over_prior", "separable", "reason", "correlated_with":
                [{"name", "correlation"}, ...], "calibration", "value"}, ...],
               "derived": {"gyro_scale": {"estimate", "std"}, ...}, "not_separable": [...],
               "correlation_threshold", "std_fraction_threshold", "residual_sigma", "iterations",
               "converged", "refinements", "names", "correlation" (full matrix), "wall_s", ...}}
    (``joint`` only with ``DiagnoseConfig.joint``, ``--joint``; see :mod:`.joint`)
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets.sequence import Sequence
from gtsam_rsvio.diagnose import catalogue as cat
from gtsam_rsvio.diagnose import imu as imu_mod
from gtsam_rsvio.diagnose import visual as vis
from gtsam_rsvio.diagnose.reference import Reference, apply_ape, groundtruth_spline, refine_reference, run_estimator
from gtsam_rsvio.errors import RsvioError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DiagnoseConfig:
    """Settings of one diagnosis."""

    reference: str = "estimator"        # "estimator" (Ctrl-VIO, the product) or "groundtruth" (oracle)
    # data used, s from the first IMU sample (None: all). On the estimator reference 6 s left a
    # misalignment null spread of ~6e-4 rad (2 false alarms in 10 clean sequences, measured);
    # those two sequences give "none" with 10 s
    max_seconds: float | None = 10.0
    rerun: bool = True                  # add the effect found to the model and re-run
    outlier_k_sigma: float = 5.0        # a track is an outlier if a residual exceeds k robust sigmas
    max_reference_gyro_ratio: float = 3.0   # IMU-side tests need a reference that follows the motion
    # batch-refine the estimator's trajectory (finer spline, IMU sensor matrices) before the tests
    refine: bool = True
    refine_knot_dt_s: float = 0.04   # 0.02 s absorbed half of a 20 Hz vibration (measured), 0.04 s keeps it in the residual
    # the joint refinement of every calibration-like parameter (:mod:`.joint`, report section
    # "joint"); on the estimator reference the reference is then refined again with the joint
    # estimate applied and the parameters fitted again, ``joint_refinements`` times
    joint: bool = False
    joint_refinements: int = 1


MIN_REFERENCE_S = 2.0   # tests on a shorter trajectory are not decided
# the visual tests skip this much of the start of the reference spline (its first segment,
# fitted from one side; the refinement's tracks start one knot after it)
REFERENCE_LEAD_S = 0.05
# a re-run's estimate is accepted when its residuals grew by at most this factor (visual sigma in
# px, gyro band-power ratio): a correction that removed the effect does not make them worse
RERUN_MAX_RESIDUAL_RATIO = 1.1


def _reference(seq: Sequence, cfg: DiagnoseConfig, est_cfg, spline=None) -> Reference:
    if spline is not None:
        return Reference(spline, "groundtruth", None, None)
    if cfg.reference == "groundtruth":
        return groundtruth_spline(seq)
    ref = run_estimator(seq, est_cfg, cfg.max_seconds)
    span = ref.spline.t_max - ref.spline.t_min
    if span < MIN_REFERENCE_S:
        from gtsam_rsvio.errors import EstimationError

        raise EstimationError(f"the estimator's trajectory covers only {span:.2f} s (< {MIN_REFERENCE_S} s), "
                              f"too little to test residuals ({'; '.join(ref.events)}); "
                              f"try --reference groundtruth")
    if cfg.refine:
        ref = refine_reference(seq, ref, est_cfg, cfg.refine_knot_dt_s)
    return ref


def analyse(seq: Sequence, ref: Reference, cfg: DiagnoseConfig) -> dict:
    """All test entries and residual statistics of one sequence on one reference trajectory."""
    t0_ns = int(seq.imu.t_ns[0])
    cal = seq.calibration
    sp = ref.spline
    t_hi = sp.t_max if cfg.max_seconds is None else min(sp.t_max, cfg.max_seconds)
    # the estimated reference covers its static start too: the refinement's second solve
    # (reference.REFINE_SOLVES) takes in the tracks that cross the estimator's 1.2 deg tilt step
    tracks = vis.track_table(seq.features, t0_ns, sp.t_min + REFERENCE_LEAD_S, t_hi - 0.1)
    model = vis.VisualModel(sp, cal.camera, np.asarray(cal.T_B_C), float(cal.line_delay_s or 0.0),
                            float(cal.time_offset_s))
    fit = vis.fit_camera_parameters(model, tracks)
    bad, worst = vis.outlier_tracks(fit["residuals"], tracks, cfg.outlier_k_sigma)
    frac = float(bad.mean()) if tracks.n_tracks else 0.0
    if bad.any():  # the camera parameters again without the flagged tracks (outliers bias them)
        fit = vis.fit_camera_parameters(model, tracks.select_tracks(~bad), fit["theta"])
    th, se = fit["theta"], fit["se"]

    t, omega, f_B, r_g, r_a = imu_mod.imu_residuals(seq.imu, sp, t0_ns, seq.gravity_m_s2)
    if cfg.max_seconds is not None:
        m = t <= cfg.max_seconds
        t, omega, f_B, r_g, r_a = t[m], omega[m], f_B[m], r_g[m], r_a[m]
    E, E_se, e_g = imu_mod.fit_sensor_matrix(omega, r_g, t)
    s, s_se, a, a_se = imu_mod.scale_and_misalignment(E, E_se)
    Ea, Ea_se, e_a = imu_mod.fit_sensor_matrix(f_B, r_a, t)
    rate = seq.imu_noise.rate_hz
    pa = imu_mod.band_power(e_a, rate)
    pg = imu_mod.band_power(e_g, rate)
    wa = imu_mod.white_band_power(seq.imu_noise.accelerometer_noise_density)
    wg = imu_mod.white_band_power(seq.imu_noise.gyroscope_noise_density)
    excess_a = float(np.mean(pa - wa))
    excess_g = float(np.mean(pg - wg))
    colored = float(np.sign(excess_a) * np.sqrt(abs(excess_a)))

    # health of an ESTIMATED reference for the IMU-side tests: its gyro residual at 0.5-8 Hz
    # (the motion band, after the sensor-matrix fit) against the configured white noise. On the
    # clean medium-1 sequence the estimator's window spline gives 110-350x (it does not follow
    # the hand shake), the batch-refined one (``refine``) 0.03; on an unrefined reference the
    # scale / misalignment / vibration statistics would measure the trajectory's error, not the
    # sensor's, so those tests are not decided. (Not applied to the ground truth,
    # which follows the motion by definition: there a low-band excess is the sensor's, e.g. the
    # low-frequency skirt of a vibration, ratio ~90 at 0.3 m/s^2.)
    motion_band = (0.5, 8.0)
    lowband_ratio = float(np.mean(imu_mod.band_power(e_g, rate, motion_band))
                          / imu_mod.white_band_power(seq.imu_noise.gyroscope_noise_density, motion_band))
    imu_decidable = ref.source != "estimator" or lowband_ratio <= cfg.max_reference_gyro_ratio
    R = ref.source
    effects = [
        cat.entry("time_offset", th[0] - model.time_offset_s, se[0], R),
        cat.entry("line_delay_mismatch", th[1] - model.line_delay_s, se[1], R,
                  {"line_delay_fit_s": float(th[1]), "line_delay_estimator_s": ref.line_delay_s}),
        cat.entry("distortion_mismatch", th[2], se[2], R),
        cat.entry("imu_scale", s, s_se, R, {"gyro_matrix_E": E.tolist(),
                                            "acc_scale_fit": float(np.trace(Ea) / 3.0)}),
        cat.entry("imu_misalignment", a, a_se, R, {"gyro_matrix_E": E.tolist()}),
        cat.entry("colored_imu_noise", colored, None, R,
                  {"band_hz": list(imu_mod.BAND_HZ), "excess_power_acc": excess_a, "excess_power_gyro": excess_g,
                   "band_power_ratio_acc": float(np.mean(pa) / wa), "band_power_ratio_gyro": float(np.mean(pg) / wg)}),
        cat.entry("outlier_tracks", frac, None, R,
                  {"flagged_feature_ids": [int(i) for i in tracks.feature_ids[bad]], "n_tracks": tracks.n_tracks}),
    ]
    if not imu_decidable:
        for e in effects:
            if e["name"] in IMU_SIDE:
                e["detected"] = False
                e["decidable"] = False
                e["reason"] = (f"reference gyro residual at 0.5-8 Hz is {lowband_ratio:.1f}x the white noise "
                               f"(> {cfg.max_reference_gyro_ratio}): the trajectory does not follow the motion")
    if ref.source == "estimator" and not ref.refined:
        # MEASURED: on 2 clean medium-1 sequences 7.5-7.9 % of the tracks exceed 5 robust sigmas
        # against the estimator's trajectory (0.07 % against the ground truth), above the
        # threshold and above the smallest real-device fraction: the test is not decided there
        e = next(x for x in effects if x["name"] == "outlier_tracks")
        e["detected"] = False
        e["decidable"] = False
        e["reason"] = ("on the estimator's trajectory clean sequences already flag 7.5-7.9 % of tracks "
                       "(measured, docs/model-study.md)")
    # residual statistics of the model AS GIVEN (configured camera parameters, raw IMU): these
    # change when an effect is added to the model; the fitted ones above do not
    res_model = vis.residuals(model, tracks, (model.time_offset_s, model.line_delay_s, 0.0))
    rv = res_model.r_px[res_model.valid]
    rg0, ra0 = r_g - r_g.mean(axis=0), r_a - r_a.mean(axis=0)
    pg0 = imu_mod.band_power(rg0, rate)
    pa0 = imu_mod.band_power(ra0, rate)
    resid = {
        "visual_sigma_px": vis.robust_sigma(res_model.r_px),
        "visual_rms_px": float(np.sqrt(np.mean(rv ** 2))) if rv.size else None,
        "visual_q99_px": float(np.quantile(np.abs(rv), 0.99)) if rv.size else None,
        "visual_n_obs": int(rv.shape[0]), "visual_n_tracks": tracks.n_tracks,
        "visual_sigma_fitted_px": fit["sigma_px"],
        "gyro_std_rad_s": rg0.std(axis=0).tolist(), "acc_std_m_s2": ra0.std(axis=0).tolist(),
        "gyro_rms_rad_s": float(np.sqrt(np.mean(rg0 ** 2))), "acc_rms_m_s2": float(np.sqrt(np.mean(ra0 ** 2))),
        "gyro_band_ratio": float(np.mean(pg0) / wg), "acc_band_ratio": float(np.mean(pa0) / wa),
        "reference_gyro_lowband_ratio": lowband_ratio,
    }
    return {"effects": effects, "residuals": resid}


IMU_SIDE = ("imu_scale", "imu_misalignment", "colored_imu_noise")
CAMERA_PARAMETERS = ("time_offset", "line_delay_mismatch", "distortion_mismatch")


def _pick(effects: list[dict]) -> dict | None:
    """The effect to add to the model first.

    A detected camera parameter goes first, in the order of ``CAMERA_PARAMETERS`` (time offset,
    line delay, distortion): an unmodelled one biases the trajectory every other test runs on.
    Measured on the estimator reference (medium-1, 6 s, 10 seeds per effect): hidden time
    offsets of -7.5 / +4.5 ms also raised distortion (0.019) and gyro scale or misalignment
    statistics above their thresholds, and a hidden distortion of 0.011 raised the scale test;
    picking the largest statistic / threshold named the wrong effect in those 3 of 30 cases.
    Otherwise the largest statistic / threshold, ``outlier_tracks`` last: an unmodelled
    parameter makes whole tracks look wrong (its re-run tests the tracks again). Measured both
    ways on the estimator reference (10 s, 10 seeds): putting outlier tracks before the IMU-side
    effects named 1 more outlier case (10/10) but 3 IMU-scale and vibration cases less, whose
    unmodelled IMU error made 4-10 % of the tracks look like outliers.
    """
    det = [e for e in effects if e["detected"]]
    for name in CAMERA_PARAMETERS:
        hit = [e for e in det if e["name"] == name]
        if hit:
            return hit[0]
    pool = [e for e in det if e["name"] != "outlier_tracks"] or det
    return max(pool, key=lambda e: e["statistic"] / e["threshold"]) if pool else None


def _diagnose_estimator():
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig

    return EstimatorConfig(estimate_time_offset=False, calibrate_time_offset=False, imu_noise_policy="given")


def diagnose_sequence(seq: Sequence, config: DiagnoseConfig = DiagnoseConfig(), estimator_config=None,
                      reference_spline=None) -> dict:
    """Diagnose ``seq``; ``reference_spline`` (tests, study) replaces the reference run."""
    t_wall = time.perf_counter()
    # the reference holds the calibration as given: an online time offset would absorb the
    # catalogue's time_offset effect that diagnose is there to find (issue 16 treats joint fits)
    est_cfg = estimator_config or _diagnose_estimator()
    if seq.calibration is not None and seq.calibration.line_delay_s:
        est_cfg = dataclasses.replace(est_cfg, line_delay_init_s=float(seq.calibration.line_delay_s))
    seq = _materialize(seq)
    ref = _reference(seq, config, est_cfg, reference_spline)
    before = analyse(seq, ref, config)
    before_ape = apply_ape(ref, seq)
    joint_section = _joint(seq, ref, config, est_cfg, reference_spline is None) if config.joint else None
    found = _pick(before["effects"])
    report = {"found": found["name"] if found else "none", "reference": ref.source, "sequence": seq.name,
              "duration_s": config.max_seconds, "effects": before["effects"],
              "before": {"ape": before_ape, "residuals": before["residuals"], "reference_wall_s": ref.wall_s,
                         "events": list(ref.events)},
              "after": None, "gain": None}
    if joint_section is not None:
        report["joint"] = joint_section
    if found and config.rerun:
        seq2, cfg2 = cat.corrected_sequence(seq, found["name"], found, est_cfg)
        ref2 = _reference(seq2, config, cfg2, reference_spline)
        after = analyse(seq2, ref2, config)
        after_ape = apply_ape(ref2, seq2)
        rest = next(e for e in after["effects"] if e["name"] == found["name"])
        applied = found["estimate"]
        final = applied if found["name"] in ("colored_imu_noise", "outlier_tracks") else applied + rest["estimate"]
        found_entry = next(e for e in report["effects"] if e["name"] == found["name"])
        found_entry["estimate_first_pass"] = applied
        found_entry["estimate_remaining_after_rerun"] = rest["estimate"]
        # the re-run refines the estimate only if it explains the data better: a correction
        # that removed the effect leaves less than it applied and lowers the residuals (measured:
        # 2 of 10 hidden gyro scales, re-run diverged, "remaining" -0.35 for 0.0063 applied)
        r0, r1 = before["residuals"], after["residuals"]
        healthy = (abs(rest["estimate"]) < abs(applied)
                   and all(r1[k] <= RERUN_MAX_RESIDUAL_RATIO * r0[k] for k in ("visual_sigma_px", "gyro_band_ratio")))
        found_entry["rerun_accepted"] = bool(healthy)
        found_entry["estimate"] = final if healthy else applied
        report["after"] = {"ape": after_ape, "residuals": after["residuals"], "applied": applied,
                           "remaining": rest["estimate"], "effects": after["effects"]}
        gain = {k: before["residuals"][k] - after["residuals"][k]
                for k in ("visual_sigma_px", "visual_rms_px", "gyro_rms_rad_s", "acc_rms_m_s2", "gyro_band_ratio",
                          "acc_band_ratio")
                if before["residuals"][k] is not None and after["residuals"][k] is not None}
        if before_ape and after_ape:
            gain["ape_rmse_m"] = before_ape["rmse_m"] - after_ape["rmse_m"]
        report["gain"] = gain
    # per effect, as the schema asks: APE and residual statistics before and after adding IT to
    # the model (after = null for the effects not added: only the one found is re-run)
    for e in report["effects"]:
        re_run = report["after"] is not None and e["name"] == report["found"]
        e["ape_before_m"] = before_ape["rmse_m"] if before_ape else None
        e["ape_after_m"] = (report["after"]["ape"] or {}).get("rmse_m") if re_run else None
        e["residuals_before"] = before["residuals"]
        e["residuals_after"] = report["after"]["residuals"] if re_run else None
    report["wall_s"] = time.perf_counter() - t_wall
    return report


def _joint(seq: Sequence, ref: Reference, cfg: DiagnoseConfig, est_cfg, may_refine: bool) -> dict:
    """The report's ``joint`` section (:mod:`.joint`): the joint fit on the reference (started as
    :func:`.joint.joint_on_reference` starts it: a coarse offset grid, then the catalogue's
    three-parameter camera fit; from 0 Gauss-Newton took fast-1's -8.5 ms + -11.8 us/row to
    -2.4 ms, -2.2 us, and the catalogue's fit alone missed -9 ms + -12 us/row); on an
    estimator reference, ``cfg.joint_refinements`` times: the sequence corrected by the estimate
    so far, its reference refined again (the trajectory follows the corrected calibration: this
    is how the camera and IMU parameters meet, through the trajectory), fitted again, composed."""
    from gtsam_rsvio.diagnose import joint as jt

    t_wall = time.perf_counter()
    sp = ref.spline
    t_hi = sp.t_max if cfg.max_seconds is None else min(sp.t_max, cfg.max_seconds)
    lo, hi = sp.t_min + REFERENCE_LEAD_S, t_hi - 0.1
    res = jt.joint_on_reference(seq, sp, lo, hi, max_seconds=cfg.max_seconds)
    steps = [{"theta_first_fit": res["theta"].tolist()}]
    n_ref = cfg.joint_refinements if (may_refine and ref.source == "estimator") else 0
    failed = None
    for _ in range(n_ref):
        seq2, cfg2 = jt.corrected_sequence(seq, res, est_cfg)
        try:
            ref2 = refine_reference(seq2, ref, cfg2, cfg.refine_knot_dt_s)
        except (RsvioError, RuntimeError) as err:   # RuntimeError: gtsam (indeterminate system)
            failed = f"re-refinement of the reference failed: {str(err).strip().splitlines()[0]}"
            log.warning("joint: %s; the fit on the first reference stands", failed)
            break
        sp2 = ref2.spline
        t_hi2 = sp2.t_max if cfg.max_seconds is None else min(sp2.t_max, cfg.max_seconds)
        # started at the corrected calibration (no grid, no first stage: what is left is small)
        res = jt.compose(res, jt.joint_on_reference(seq2, sp2, sp2.t_min + REFERENCE_LEAD_S, t_hi2 - 0.1,
                                                    max_seconds=cfg.max_seconds, start={}))
        steps.append({"remaining": (res["theta"] - res["applied"]).tolist()})
    out = jt.separability(res, calibration=jt.calibration_values(seq.calibration, res["layout"]))
    out["refinements"] = len(steps) - 1
    out["refinement_failed"] = failed
    out["steps"] = steps
    out["wall_s"] = time.perf_counter() - t_wall
    return out


def _materialize(seq: Sequence) -> Sequence:
    """Frames as a list (the tests iterate them several times)."""
    if seq.features is not None and not isinstance(seq.features, list):
        seq = dataclasses.replace(seq, features=list(seq.features))
    return seq


def _clean(x):
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items() if k not in ("flagged_feature_ids",)}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_report(report: dict, out_dir) -> tuple[Path, Path]:
    """``report.json`` and ``report.md`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pj, pm = out / "report.json", out / "report.md"
    pj.write_text(json.dumps(_clean(report), indent=2))
    pm.write_text(report_markdown(report))
    return pj, pm


def _fmt(v, unit=""):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}{(' ' + unit) if unit else ''}"
    return str(v)


def report_markdown(r: dict) -> str:
    lines = [f"# diagnose: {r['sequence']}", "",
             f"**Effect found: `{r['found']}`** (reference trajectory: {r['reference']}, "
             f"{_fmt(r['duration_s'])} s of data)", "",
             "| effect | statistic | threshold | detected | estimate | unit | confidence | P(false alarm) |",
             "|---|---|---|---|---|---|---|---|"]
    for e in r["effects"]:
        lines.append(f"| {e['name']} | {_fmt(e['statistic'])} | {_fmt(e['threshold'])} | "
                     f"{'**yes**' if e['detected'] else 'no'} | {_fmt(e['estimate'])} | {e['unit']} | "
                     f"{_fmt(e['confidence'])} | {_fmt(e['false_alarm_rate'])} |" + ("" if e.get("decidable", True) else " not decided: " + e["reason"]))
    lines += ["", "Decision rule: detected when |estimate| > threshold; the false-alarm rate per test is "
              "2(1 - Phi(threshold / sigma_null)) with sigma_null measured on clean sequences "
              "(gtsam_rsvio/diagnose/catalogue.py).", ""]
    b = r["before"]
    a = r.get("after")
    keys = ["visual_sigma_px", "visual_rms_px", "visual_q99_px", "gyro_rms_rad_s", "acc_rms_m_s2", "gyro_band_ratio",
            "acc_band_ratio"]
    lines += ["## Residuals and APE before / after adding the effect", "",
              "| quantity | before | after |", "|---|---|---|"]
    for k in keys:
        lines.append(f"| {k} | {_fmt(b['residuals'].get(k))} | {_fmt(a['residuals'].get(k) if a else None)} |")
    ape_b = b["ape"]["rmse_m"] if b.get("ape") else None
    ape_a = a["ape"]["rmse_m"] if a and a.get("ape") else None
    lines.append(f"| APE RMSE (m) | {_fmt(ape_b)} | {_fmt(ape_a)} |")
    if a:
        lines += ["", f"Applied estimate {_fmt(a['applied'])}; remaining after re-run {_fmt(a['remaining'])}."]
    if r.get("joint"):
        lines += joint_markdown(r["joint"], r)
    return "\n".join(lines) + "\n"


def joint_markdown(j: dict, r: dict) -> list[str]:
    """The ``joint`` section of report.md."""
    lines = ["", "## Joint refinement (all calibration-like parameters together)", "",
             f"{j['n_visual_obs']} observations, {j['n_imu_samples']} IMU samples, {j['iterations']} Gauss-Newton "
             f"iterations ({'converged' if j.get('converged') else '**not converged**'}), {j['refinements']} "
             f"re-refinement(s) of the reference{' (' + j['refinement_failed'] + ')' if j.get('refinement_failed') else ''}, "
             f"{j['wall_s']:.1f} s. The std is conditional on the reference "
             f"trajectory ({r['reference']}). Not separable "
             f"on this motion: |correlation| > {j['correlation_threshold']} with another parameter, or std > "
             f"{j['std_fraction_threshold']} of the prior sigma (gtsam_rsvio/diagnose/joint.py).", "",
             "| parameter | change from calibration | std | unit | value | separable | correlated with |",
             "|---|---|---|---|---|---|---|"]
    for p in j["parameters"]:
        corr = ", ".join(f"{c['name']} ({c['correlation']:+.3f})" for c in p["correlated_with"][:3])
        sep = "yes" if p["separable"] else "**no**: " + p["reason"]
        if not p.get("plausible", True):
            sep += "; **implausible** (beyond 3 prior sigmas)"
        lines.append(f"| {p['name']} | {_fmt(p['estimate'])} | {_fmt(p['std'])} | {p['unit']} | "
                     f"{_fmt(p.get('value'))} | {sep} | {corr} |")
    lines += ["", "| derived | estimate | std |", "|---|---|---|"]
    for k, v in j["derived"].items():
        lines.append(f"| {k} | {_fmt(v['estimate'])} | {_fmt(v['std'])} |")
    return lines
