"""EuRoC V1_01 measured vs simulated: where the simulator's sensor model departs from real data.

Measured: the gtsam wheel's ``eqvio_processed_30s.csv`` (real 200 Hz ADIS16448 IMU and real KLT
tracks of EuRoC V1_01) with the OpenVINS vicon2gt ground truth (20 Hz).
Simulated: the SAME motion (a spline fitted to that ground truth) and the same sensors: the
project's IMU model (:func:`gtsam_rsvio.simulation.imu.synthesize_imu`) with the EuRoC
``sensor.yaml`` densities and the ground truth's biases; the visual side re-projects the
landmarks triangulated from the real tracks along the same motion through the same camera, with
the simulator's pixel noise model (isotropic Gaussian).

Both streams go through the same analyses (:mod:`.imu`, :mod:`.visual`): IMU residuals against
the ground-truth motion (level per axis in the vibration band, spectrum, Allan deviation, shape),
visual residuals (level, tails, dependence on row, image speed and track age), camera-IMU timing.
For each departure, the extension of the simulator and its parameters are fitted to the
measurement and the distance between distributions is measured before and after.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gtsam_rsvio.diagnose import imu as im
from gtsam_rsvio.diagnose import visual as vis
from gtsam_rsvio.factors import _visual_kernel as vk

HP_HZ = 8.0   # high-pass for the vibration-band residual (the 0.1 s ground-truth spline is below it)


def _highpass(x, rate_hz, f_hz=HP_HZ):
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, f_hz, btype="highpass", fs=rate_hz, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _w1(a, b):
    from scipy.stats import ks_2samp, wasserstein_distance

    a, b = np.ravel(a), np.ravel(b)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    return {"wasserstein": float(wasserstein_distance(a, b)), "ks": float(ks_2samp(a, b).statistic)}


def fit_vibration(r: np.ndarray, rate_hz: float, white_density: float, band=(HP_HZ, 95.0)) -> dict:
    """Resonant-vibration parameters of one sensor's residual: centre (the PSD peak, smoothed),
    Q (centre / half-power width), RMS (root of the band power above the white floor)."""
    f, p = im.psd(r - r.mean(0), rate_hz, nperseg=512)
    pm = p.mean(axis=1)
    m = (f >= band[0]) & (f <= band[1])
    floor = 2.0 * white_density ** 2
    ex = np.clip(pm - floor, 0.0, None)
    k = np.convolve(ex, np.ones(3) / 3, mode="same")
    i = int(np.argmax(np.where(m, k, -1)))
    half = k[i] / 2
    lo = i
    while lo > 0 and k[lo] > half:
        lo -= 1
    hi = i
    while hi < len(k) - 1 and k[hi] > half:
        hi += 1
    width = max(f[hi] - f[lo], f[1] - f[0])
    df = f[1] - f[0]
    return {"center_hz": float(f[i]), "q": float(f[i] / width), "rms": float(np.sqrt(ex[m].sum() * df)),
            "band_power": float(pm[m].sum() * df), "white_band_power": float(floor * (band[1] - band[0]))}


def imu_study(seq, seed: int = 0, gt_knot_s: float = 0.1) -> dict:
    """IMU: measured vs simulated (plain model) vs simulated (with the fitted vibration)."""
    from gtsam_rsvio.diagnose.reference import groundtruth_spline
    from gtsam_rsvio.simulation.config import EffectsConfig, ImuConfig
    from gtsam_rsvio.simulation.imu import synthesize_imu

    ref = groundtruth_spline(seq, dt_s=gt_knot_s)
    sp = ref.spline
    t0 = int(seq.imu.t_ns[0])
    n = seq.imu_noise
    gt = seq.groundtruth
    bg = np.nanmean(gt.bias_gyro_rad_s, axis=0) if gt.bias_gyro_rad_s is not None else np.zeros(3)
    ba = np.nanmean(gt.bias_acc_m_s2, axis=0) if gt.bias_acc_m_s2 is not None else np.zeros(3)
    imu_cfg = ImuConfig(rate_hz=n.rate_hz, gyroscope_noise_density=n.gyroscope_noise_density,
                        gyroscope_random_walk=n.gyroscope_random_walk,
                        accelerometer_noise_density=n.accelerometer_noise_density,
                        accelerometer_random_walk=n.accelerometer_random_walk,
                        bias_gyro_init_rad_s=tuple(bg), bias_acc_init_m_s2=tuple(ba))
    t_rel = (seq.imu.t_ns - t0) * 1e-9
    keep = (t_rel >= sp.t_min + 0.2) & (t_rel < sp.t_max - 0.2)
    t_ns = seq.imu.t_ns[keep]
    from gtsam_rsvio.datasets.sequence import ImuSamples

    meas = ImuSamples(t_ns, seq.imu.gyro_rad_s[keep], seq.imu.acc_m_s2[keep])

    def simulated(effects, stream):
        g, a, _ = synthesize_imu(sp, t_ns, t0, imu_cfg, effects, seq.gravity_m_s2, np.random.default_rng([seed, stream]))
        return ImuSamples(t_ns, g, a)

    def analyse(samples):
        t, w, f, rg, ra = im.imu_residuals(samples, sp, t0, seq.gravity_m_s2, margin_s=0.0)
        rate = n.rate_hz
        out = {}
        for name, r, dens in (("gyro", rg, n.gyroscope_noise_density), ("acc", ra, n.accelerometer_noise_density)):
            hp = _highpass(r, rate)
            f_, p_ = im.psd(r - r.mean(0), rate, nperseg=512)
            tau, adev = im.allan_deviation(r - r.mean(0), rate)
            out[name] = {"hp": hp, "psd_f": f_, "psd": p_, "tau": tau, "adev": adev,
                         "std_hp_per_axis": hp.std(axis=0).tolist(),
                         "std_hp_white_expected": float(np.sqrt(2 * dens ** 2 * (rate / 2 - HP_HZ))),
                         "std_full_per_axis": (r - r.mean(0)).std(axis=0).tolist(),
                         "shape_hp": im.shape_stats(hp), "vibration": fit_vibration(r, rate, dens)}
        return out

    measured = analyse(meas)
    plain = analyse(simulated(EffectsConfig(), 0))
    # extension 1, the simulator as it is: one resonant AR(2) vibration (accelerometer RMS and
    # centre fitted; the gyroscope's RMS follows by the density ratio, as EffectsConfig defines it)
    vib_a = measured["acc"]["vibration"]
    ext_effects = EffectsConfig(colored_imu_noise=per_axis_rms(measured["acc"], n.accelerometer_noise_density),
                                colored_imu_noise_center_hz=vib_a["center_hz"], colored_imu_noise_q=max(vib_a["q"], 0.5))
    extended = analyse(simulated(ext_effects, 0))
    # extension 2 (proposed simulator change): per-sensor, per-axis vibration RMS and centre
    from gtsam_rsvio.simulation.imu import colored_noise

    base = simulated(EffectsConfig(), 0)
    rng = np.random.default_rng([seed, 5])
    per_axis = {}
    add = {}
    for sname in ("gyro", "acc"):
        m = measured[sname]
        white = m["std_hp_white_expected"] ** 2
        rms_axis = np.sqrt(np.clip(np.asarray(m["std_hp_per_axis"]) ** 2 - white, 0.0, None))
        v = m["vibration"]
        c = colored_noise(rng, len(t_ns), n.rate_hz, v["center_hz"], max(v["q"], 0.5), 1.0) * rms_axis[None, :]
        add[sname] = c
        per_axis[sname] = {"rms_per_axis": rms_axis.tolist(), "center_hz": v["center_hz"], "q": v["q"]}
    extended2 = analyse(ImuSamples(t_ns, base.gyro_rad_s + add["gyro"], base.acc_m_s2 + add["acc"]))
    holdout = holdout_consistency(meas, sp, t0, seq.gravity_m_s2, n)
    dist = {}
    for label, sim in (("plain", plain), ("extended", extended), ("extended_per_axis", extended2)):
        dist[label] = {s: _w1(measured[s]["hp"], sim[s]["hp"]) for s in ("gyro", "acc")}
    return {"measured": measured, "simulated": plain, "simulated_extended": extended,
            "simulated_extended_per_axis": extended2, "extension": dataclasses.asdict(ext_effects),
            "extension_per_axis": per_axis, "holdout_consistency": holdout, "distance": dist, "spline": sp}


def holdout_consistency(meas, sp, t0: int, gravity: float, n) -> dict:
    """Measured / predicted residual variance above 8 Hz on the second half of the data, per
    axis: for the datasheet white-noise model, and for the per-axis vibration model fitted on the
    first half only (a held-out check of the noise model's consistency)."""
    t, w, f, rg, ra = im.imu_residuals(meas, sp, t0, gravity, margin_s=0.0)
    h = len(t) // 2
    out = {}
    for name, r, dens in (("gyro", rg, n.gyroscope_noise_density), ("acc", ra, n.accelerometer_noise_density)):
        hp = _highpass(r, n.rate_hz)
        white = 2.0 * dens ** 2 * (n.rate_hz / 2 - HP_HZ)
        v1, v2 = hp[:h].var(axis=0), hp[h:].var(axis=0)
        out[name] = {"ratio_datasheet": (v2 / white).tolist(), "ratio_fitted_first_half": (v2 / v1).tolist()}
    return out


def per_axis_rms(acc_analysis: dict, density: float) -> float:
    """The vibration's RMS per axis (the simulator's ``colored_imu_noise`` unit): the root of the
    mean per-axis band excess over the white floor."""
    hp_var = np.asarray(acc_analysis["std_hp_per_axis"]) ** 2
    white = acc_analysis["std_hp_white_expected"] ** 2
    return float(np.sqrt(max(np.mean(hp_var - white), 0.0)))


def visual_study(seq, spline, seed: int = 0, seconds: float = 30.0) -> dict:
    """Visual residuals on the ground-truth motion: measured tracks vs simulated re-projections."""
    t0 = int(seq.imu.t_ns[0])
    cal = seq.calibration
    all_tracks = vis.track_table(seq.features, t0, spline.t_min + 0.1, min(spline.t_max - 0.2, seconds))
    # cam0 is a global-shutter camera: the line delay stays 0, the offset is free; tracks with a
    # residual beyond 5 robust sigmas are set aside and the offset re-fitted without them
    model = vis.VisualModel(spline, cal.camera, np.asarray(cal.T_B_C), 0.0, 0.0)
    free = (True, False, False)
    fit0 = vis.fit_camera_parameters(model, all_tracks, free=free)
    bad, _ = vis.outlier_tracks(fit0["residuals"], all_tracks, 5.0)
    tracks = all_tracks.select_tracks(~bad)
    fit = vis.fit_camera_parameters(model, tracks, fit0["theta"], free=free)
    meas = fit["residuals"]
    sig = vis.robust_sigma(meas.r_px)
    rng = np.random.default_rng([seed, 7])

    def reproject(noise_fn):
        """The same landmarks (fitted from the inlier tracks), rows, times and motion; new noise."""
        th = fit["theta"]
        ok = meas.valid
        t_row = vk.row_times(np.ascontiguousarray(tracks.t_frame_s[ok]), np.ascontiguousarray(tracks.uv_raw[ok, 1]),
                             float(th[1]), float(th[0]), vk.MODE_RS)
        uv = np.full_like(tracks.uv_raw, np.nan)
        ev = spline.evaluate(t_row)
        T = np.asarray(cal.T_B_C, dtype=np.float64)
        xy, z = vk.project_points(np.ascontiguousarray(ev.R_W_B), np.ascontiguousarray(ev.p_W_B),
                                  np.ascontiguousarray(meas.landmarks_W[tracks.track[ok]]),
                                  np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))
        xy[z <= 0] = np.nan   # behind the camera: no pixel (as CameraModel.project)
        uv[ok] = cal.camera.distort(xy) + noise_fn(int(ok.sum()))
        sim_tracks = dataclasses.replace(tracks, uv_raw=np.where(np.isfinite(uv), uv, tracks.uv_raw))
        return vis.residuals(model, sim_tracks, fit["theta"]), sim_tracks

    # Gaussian pixel noise scaled so the simulated residual's robust sigma matches the measured one
    # (a landmark triangulated from its own track absorbs part of the noise)
    probe, _ = reproject(lambda m: rng.normal(0.0, sig, (m, 2)))
    shrink = sig / max(vis.robust_sigma(probe.r_px), 1e-9)
    sim_plain, _ = reproject(lambda m: rng.normal(0.0, sig * shrink, (m, 2)))
    from scipy.stats import t as student_t

    rv = meas.r_px[meas.valid]
    nu, loc, scale = student_t.fit(rv[np.abs(rv) < 30 * sig].ravel(), floc=0.0)
    probe_t, _ = reproject(lambda m: student_t.rvs(nu, scale=scale, size=(m, 2), random_state=rng))
    shrink_t = sig / max(vis.robust_sigma(probe_t.r_px), 1e-9)
    sim_t, _ = reproject(lambda m: student_t.rvs(nu, scale=scale * shrink_t, size=(m, 2), random_state=rng))

    def describe(res):
        r = res.r_px[res.valid]
        sg = vis.robust_sigma(res.r_px)
        a = np.abs(r) / sg
        return {"sigma_px": sg, "rms_px": float(np.sqrt(np.mean(r ** 2))),
                "q99_over_sigma": float(np.quantile(a, 0.99)), "q999_over_sigma": float(np.quantile(a, 0.999)),
                "frac_over_5sigma": float(np.mean(a > 5)), "dependence": dependence(res, tracks), "r": r}

    out = {"measured": describe(meas), "simulated": describe(sim_plain), "simulated_student_t": describe(sim_t),
           "student_t": {"nu": float(nu), "scale_px": float(scale)}, "theta": fit["theta"].tolist(),
           "theta_se": fit["se"].tolist(), "outlier_track_fraction": float(bad.mean()),
           "n_tracks": all_tracks.n_tracks, "n_inlier_tracks": tracks.n_tracks, "n_obs": int(meas.valid.sum()),
           "sigma_at_zero_offset_px": vis.robust_sigma(vis.residuals(model, tracks, (0.0, 0.0, 0.0)).r_px)}
    out["distance"] = {"plain": _w1(out["measured"]["r"], out["simulated"]["r"]),
                       "student_t": _w1(out["measured"]["r"], out["simulated_student_t"]["r"])}
    return out


def dependence(res, tracks, n_bins: int = 5) -> dict:
    """Robust residual sigma in quantile bins of image row, image speed and track age."""
    out = {}
    ok = res.valid
    for name, x in (("row_px", tracks.uv_raw[:, 1]), ("speed_px_s", res.image_speed_px_s),
                    ("age_frames", tracks.age.astype(float))):
        xs = x[ok & np.isfinite(x)]
        rs = res.r_px[ok & np.isfinite(x)]
        edges = np.unique(np.quantile(xs, np.linspace(0, 1, n_bins + 1)))
        idx = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, len(edges) - 2)
        out[name] = {"bin_center": [float(np.median(xs[idx == b])) for b in range(len(edges) - 1)],
                     "sigma_px": [vis.robust_sigma(rs[idx == b]) for b in range(len(edges) - 1)]}
    return out
