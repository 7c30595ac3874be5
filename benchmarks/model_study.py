"""Issue 7 in one command: the EuRoC V1_01 measured-vs-simulated study and the detection table.

    /tmp/venv/bin/python benchmarks/model_study.py                 # study + figures + detection (10 seeds)
    /tmp/venv/bin/python benchmarks/model_study.py --only study    # the real-data study only
    /tmp/venv/bin/python benchmarks/model_study.py --only euroc-ape   # Ctrl-VIO APE, noise x offset
    /tmp/venv/bin/python benchmarks/model_study.py --only detection --seeds 10 --reference groundtruth

Writes docs/figures/model_study_*.png, docs/figures/model_study.json (every number of
docs/model-study.md) and prints the tables. The detection table hides one effect per sequence:
for each catalogue entry and seed s, the magnitude is drawn with
``draw_effect(np.random.default_rng([1000, s]), [name])`` from the real-device range of
``EFFECT_RANGES``, the sequence is simulated (medium-1, ``--seconds`` s, simulator seed 100 + s)
and diagnosed without being told; clean sequences use seeds 200 + s.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIG = ROOT / "docs" / "figures"
CATALOGUE = ["time_offset", "line_delay_mismatch", "distortion_mismatch", "imu_scale", "imu_misalignment",
             "colored_imu_noise", "outlier_tracks"]


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items() if not isinstance(v, np.ndarray) or v.size < 64}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def run_study(out: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gtsam_rsvio.datasets.eqvio import load_eqvio
    from gtsam_rsvio.diagnose import study

    seq = load_eqvio()
    t = time.perf_counter()
    imu = study.imu_study(seq)
    vis = study.visual_study(seq, imu["spline"])
    print(f"study: {time.perf_counter() - t:.1f} s")
    FIG.mkdir(parents=True, exist_ok=True)
    labels = [("measured", "measured (EuRoC V1_01)", "k"), ("simulated", "simulated, sensor.yaml model", "tab:blue"),
              ("simulated_extended", "+ vibration (EffectsConfig)", "tab:orange"),
              ("simulated_extended_per_axis", "+ vibration per sensor/axis", "tab:green")]
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for j, s in enumerate(("gyro", "acc")):
        for key, lab, c in labels:
            d = imu[key][s]
            ax[0, j].semilogy(d["psd_f"], d["psd"].mean(axis=1), color=c, label=lab, lw=1)
            ax[1, j].loglog(d["tau"], d["adev"].mean(axis=1), color=c, label=lab, lw=1)
        ax[0, j].set_title(f"{s} residual vs ground-truth motion: PSD (mean of axes)")
        ax[0, j].set_xlabel("Hz")
        ax[0, j].set_ylabel("rad^2/s^2/Hz" if s == "gyro" else "m^2/s^4/Hz")
        ax[1, j].set_title(f"{s} residual: Allan deviation")
        ax[1, j].set_xlabel("tau (s)")
    ax[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIG / "model_study_imu_psd_allan.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for j, s in enumerate(("gyro", "acc")):
        lim = 5 * imu["measured"][s]["hp"].std()
        bins = np.linspace(-lim, lim, 121)
        for key, lab, c in labels:
            ax[j].hist(imu[key][s]["hp"].ravel(), bins=bins, histtype="step", color=c, label=lab, density=True)
        ax[j].set_yscale("log")
        ax[j].set_title(f"{s} residual, > {study.HP_HZ:g} Hz (all axes)")
    bins = np.linspace(-15, 15, 121)
    for key, lab, c in (("measured", "measured KLT", "k"), ("simulated", "simulated Gaussian", "tab:blue"),
                        ("simulated_student_t", "simulated Student-t", "tab:red")):
        ax[2].hist(vis[key]["r"].ravel(), bins=bins, histtype="step", color=c, label=lab, density=True)
    ax[2].set_yscale("log")
    ax[2].set_title("visual residual (px), ground-truth motion")
    ax[0].legend(fontsize=7)
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIG / "model_study_distributions.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.5))
    for j, (k, xl) in enumerate((("row_px", "image row (px)"), ("speed_px_s", "image speed (px/s)"),
                                 ("age_frames", "track age (frames)"))):
        for key, lab, c in (("measured", "measured", "k"), ("simulated", "simulated", "tab:blue")):
            d = vis[key]["dependence"][k]
            ax[j].plot(d["bin_center"], d["sigma_px"], "o-", color=c, label=lab)
        ax[j].set_xlabel(xl)
        ax[j].set_ylabel("robust sigma (px)")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(FIG / "model_study_visual_dependence.png", dpi=110)
    plt.close(fig)

    out["imu"] = {k: {s: {kk: vv for kk, vv in imu[k][s].items() if kk not in ("hp", "psd", "psd_f", "tau", "adev")}
                      for s in ("gyro", "acc")} for k, _, _ in labels}
    out["imu"]["allan_at_tau"] = {k: {s: dict(zip([f"{x:.3g}" for x in imu[k][s]["tau"][::4]],
                                                  imu[k][s]["adev"].mean(axis=1)[::4].tolist()))
                                      for s in ("gyro", "acc")} for k, _, _ in labels}
    out["imu"]["distance"] = imu["distance"]
    out["imu"]["extension"] = imu["extension"]
    out["imu"]["extension_per_axis"] = imu["extension_per_axis"]
    out["imu"]["holdout_consistency"] = imu["holdout_consistency"]
    out["visual"] = {k: {kk: vv for kk, vv in vis[k].items() if kk not in ("r", "e")}
                     for k in ("measured", "simulated", "simulated_student_t")}
    for k in ("student_t", "theta", "theta_se", "outlier_track_fraction", "n_tracks", "n_inlier_tracks", "n_obs", "distance", "sigma_at_zero_offset_px"):
        out["visual"][k] = vis[k]
    _print_study(out)


def _print_study(out):
    i = out["imu"]
    print("\nIMU residual vs ground-truth motion, > 8 Hz, std per axis")
    for k in ("measured", "simulated", "simulated_extended", "simulated_extended_per_axis"):
        for s in ("gyro", "acc"):
            d = i[k][s]
            print(f"  {k:30s} {s:4s} {np.round(d['std_hp_per_axis'], 4)} kurt {d['shape_hp']['excess_kurtosis']:.2f} "
                  f"q999/std {d['shape_hp']['q999_over_std']:.2f} peak {d['vibration']['center_hz']:.1f} Hz")
    print("  distances to measured:", json.dumps(i["distance"]))
    print("  held-out variance ratio (2nd half):", json.dumps(i["holdout_consistency"]))
    v = out["visual"]
    print("visual:", {k: (round(v[k]["sigma_px"], 3), round(v[k]["q99_over_sigma"], 2), round(v[k]["q999_over_sigma"], 2), v[k]["frac_over_5sigma"]) for k in ("measured", "simulated", "simulated_student_t")})
    print("  distances:", v["distance"], "student-t", v["student_t"], "theta", v["theta"])


def _detect_case(name: str, s: int, seconds: float, reference: str, profile: str) -> dict:
    """One hidden-effect (or clean) sequence through ``diagnose``: a row of the detection table."""
    from gtsam_rsvio.diagnose import DiagnoseConfig, diagnose_sequence
    from gtsam_rsvio.simulation import EffectsConfig, SimConfig, simulate
    from gtsam_rsvio.simulation.config import draw_effect

    cfg = DiagnoseConfig(reference=reference, max_seconds=seconds, rerun=(reference == "estimator"))
    if name == "none":
        eff, value, sim_seed = {}, 0.0, 200 + s
    else:
        _, value = draw_effect(np.random.default_rng([1000, s]), [name])
        eff, sim_seed = {name: value}, 100 + s
    r = simulate(SimConfig(profile=profile, duration_s=seconds + 0.5, seed=sim_seed, effects=EffectsConfig(**eff)))
    t = time.perf_counter()
    try:
        rep = diagnose_sequence(r.sequence, cfg, reference_spline=r.spline if reference == "groundtruth" else None)
    except Exception as err:  # an estimator failure is a row of the table, not the end of it
        return {"effect": name, "seed": s, "truth": value, "found": f"error: {err}".splitlines()[0],
                "estimate": None, "ok": False}
    est = {e["name"]: e["estimate"] for e in rep["effects"]}
    if name == "none":
        ok = rep["found"] == "none"
        estimate = None
    else:
        estimate = est[name]
        ok = rep["found"] == name and abs(estimate - value) <= 0.2 * abs(value)
    return {"effect": name, "seed": s, "truth": value, "found": rep["found"], "estimate": estimate,
            "ok": bool(ok), "all_estimates": est, "wall_s": time.perf_counter() - t,
            "ape_before": (rep["before"]["ape"] or {}).get("rmse_m"),
            "ape_after": ((rep.get("after") or {}).get("ape") or {}).get("rmse_m")}


def run_detection(out: dict, seeds: int, seconds: float, reference: str, profile: str, effects=None,
                  jobs: int = 1) -> None:
    from concurrent.futures import ProcessPoolExecutor

    names = effects or CATALOGUE
    cases = [(name, s) for name in names for s in range(seeds)] + [("none", s) for s in range(seeds)]
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        futs = [ex.submit(_detect_case, name, s, seconds, reference, profile) for name, s in cases]
        rows = []
        for f in futs:
            row = f.result()
            rows.append(row)
            est = row["estimate"]
            print(f"{row['effect']:22s} seed {row['seed']} truth {row['truth']:+.4g} -> found {row['found']:22s} "
                  f"est {est if est is None else f'{est:+.4g}'} {'OK' if row['ok'] else 'FAIL'} "
                  f"({row.get('wall_s', float('nan')):.1f} s)", flush=True)
    clean = [r for r in rows if r["effect"] == "none" and r.get("all_estimates")]
    null_sigma = {k: float(np.std([r["all_estimates"][k] for r in clean])) for k in CATALOGUE} if clean else {}
    null_mean = {k: float(np.mean([r["all_estimates"][k] for r in clean])) for k in CATALOGUE} if clean else {}
    table = {}
    for name in list(names) + ["none"]:
        rs = [r for r in rows if r["effect"] == name]
        table[name] = {"n": len(rs), "ok": sum(r["ok"] for r in rs),
                       "named": sum(r["found"] == name for r in rs)}
    out.setdefault("detection", {})[reference] = {"rows": rows, "table": table, "null_sigma": null_sigma,
                                                  "null_mean": null_mean, "seconds": seconds, "profile": profile}
    print(f"\nDetection ({reference} reference, {profile}, {seconds} s): effect | named | named and within 20 % | n")
    for name, t in table.items():
        print(f"  {name:22s} {t['named']:3d} {t['ok']:3d} / {t['n']}")
    print("  null sigma (clean):", json.dumps(null_sigma))


def run_euroc_ape(out: dict, seconds=(12.0,)) -> None:
    """Ctrl-VIO on the eqvio window with the datasheet / measured IMU noise and camera-IMU offsets
    (the estimator-side extensions of the study); APE RMSE (SE(3)) per variant."""
    import dataclasses

    from gtsam_rsvio.datasets.eqvio import load_eqvio
    from gtsam_rsvio.diagnose.reference import apply_ape, run_estimator
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig

    seq = load_eqvio()
    seq = dataclasses.replace(seq, features=list(seq.features))
    n = seq.imu_noise
    g = out.get("imu", {}).get("measured", {})
    rms_g = float(np.sqrt(np.mean(np.square(g["gyro"]["std_hp_per_axis"])))) if g else 0.036
    rms_a = float(np.sqrt(np.mean(np.square(g["acc"]["std_hp_per_axis"])))) if g else 0.815
    measured = dataclasses.replace(n, gyroscope_noise_density=rms_g / np.sqrt(n.rate_hz),
                                   accelerometer_noise_density=rms_a / np.sqrt(n.rate_hz))
    off = out.get("visual", {}).get("theta", [0.00369])[0]
    # (noise name, noise, calibrated offset, seconds, online offset from 0)
    variants = [("datasheet", n, 0.0, 30.0, False), ("datasheet", n, off, 30.0, False),
                ("measured", measured, 0.0, 30.0, False), ("measured", measured, 0.0021, 30.0, False),
                ("measured", measured, off, 12.0, False), ("measured", measured, off, 30.0, False),
                ("measured", measured, 0.005, 30.0, False), ("measured", measured, 0.0, 30.0, True)]
    rows = []
    for name, noise, offset, secs, online in variants:
        s2 = dataclasses.replace(seq, imu_noise=noise,
                                 calibration=dataclasses.replace(seq.calibration, time_offset_s=offset))
        online_s = None
        try:
            ref = run_estimator(s2, EstimatorConfig(estimate_time_offset=online), secs)
            ape = (apply_ape(ref, s2) or {}).get("rmse_m")
            online_s = ref.time_offset_s
        except Exception as err:  # a failed run is a row
            ape = None
            print(f"{name} {offset} {secs}: {err}".splitlines()[0])
        rows.append({"noise": name, "time_offset_s": offset, "seconds": secs, "online_offset": online,
                     "online_offset_final_s": online_s, "ape_rmse_m": ape})
        print(f"EuRoC APE: noise {name:9s} offset {offset * 1e3:5.2f} ms {'online' if online else 'fixed '} "
              f"{secs:4.0f} s -> {ape} (online offset {online_s})", flush=True)
    out["euroc_ape"] = rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["study", "detection", "euroc-ape"], default=None)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--profile", default="medium-1")
    ap.add_argument("--reference", choices=["groundtruth", "estimator"], default="groundtruth")
    ap.add_argument("--effects", nargs="*", default=None, help="catalogue entries to hide (default: all)")
    ap.add_argument("--jobs", type=int, default=1, help="detection cases in parallel processes")
    ap.add_argument("--json", default=str(FIG / "model_study.json"))
    a = ap.parse_args(argv)
    path = Path(a.json)
    out = json.loads(path.read_text()) if path.exists() else {}
    if a.only in (None, "study"):
        run_study(out)
    if a.only in (None, "euroc-ape"):
        run_euroc_ape(out)
    if a.only in (None, "detection"):
        run_detection(out, a.seeds, a.seconds, a.reference, a.profile, a.effects, a.jobs)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(out), indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
