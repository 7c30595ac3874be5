"""Front end on the simulator's rolling-shutter images, scored against the truth.

Acceptance (issue 5): profile ``fast-1``, 20 s, image mode, the settings below:
  * at least 100 tracked features per frame on average,
  * at most 1 % of tracked points more than 2 px from the truth projection at their row time,
  * median track length at least 10 frames.

Truth of a track: its first pixel ``uv0`` in frame ``k0`` is back-projected through the TRUE
camera at its row time ``t_k0 + v0 * line_delay`` onto the room's wall (the renderer's own ray
cast), giving the 3D texture point it started on; in every later frame that point is projected
with the rolling-shutter projection (row time solved self-consistently, the simulator's
``project_rs``) and compared with the tracked pixel. The first observation of each track is
exact by construction and is not counted.

Settings: the front end of ``configs/sim_images.yaml`` (each switchable below): KLT window 11 px
and 4 pyramid levels (paper: 21 px, 3), KLT started from the measured-gyro rotation (without it
most tracks are lost at fast-1's 15-75 px/frame), anchor re-tracking every 10 frames with a 7 px
window (against frame-to-frame drift), and a detection margin: new corners only 80 px inside the
image edge, plus two frames of the last median image motion on the side it moves to (paper:
2 px). Large windows straddle wall edges and deform under fast rolling-shutter motion.
Measured on this machine, seed 0, 20 s, 400 frames each:

  profile   features/frame   > 2 px   median err   median track length (without the margin)
  fast-1        150           0.13 %    0.26 px      10   (3)
  medium-1      150           0.26 %    0.23 px      36   (7)
  slow-1        150           0.16 %    0.20 px      65   (28)
  fast-2        150           0.86 %    0.32 px       6

fast-1 seeds 1 and 2: median length 10 and 10, 0.23 % and 0.18 % > 2 px. The margin is what
makes the tracks long: without it the tracking is as accurate (0.18 % > 2 px) but the median is
3, because under the 2.2 Hz hand shake a corner born near the edge leaves the image within a
frame or two; those short tracks were most of the tracks (7271 tracks in 400 frames, against
4090 with the margin, at the same 150 per frame). The simulator's feature mode, which spawns
landmarks at random pixels anywhere, has the same problem (median 4, printed as a reference).
On the estimator (Ctrl-VIO on the same images, keyframe APE, fast-1 seeds 0/1/2 and fast-2 seed
0): 1.46 / 4.52 / 1.77 / 1.73 cm without the margin, 1.28 / 4.30 / 1.35 / 1.32 cm with it; the
line delay is within 0.02 us of the truth in all eight runs. The paper's front end (``--paper``:
21 px, 3 levels, no anchors, no margin; gyro start kept) gets 3.3 % > 2 px and a median of 3.

High resolution (issue 14): ``--resolution 1280x720`` renders a camera of twice the focal length
(917 / 915 px, same distortion; the 16:9 image has a narrower vertical field, so tracks are
shorter: the simulator's ideal tracker's median is 5 frames here too) with the settings scaled by
:func:`settings_for_resolution` (distances x2; at full resolution KLT window 21, anchor window 13,
5 levels; with ``--downscale 0.5`` the 640x360 tracked image keeps the 11 / 7 px windows and 4
levels). fast-1, seed 0, 10 s, 200 frames, errors in full-resolution pixels:

  downscale   features/frame   > 2 px   median err   p99      tracking wall ms/frame (loaded machine)
  1.0             139           2.40 %    0.36 px    2.73 px      128
  0.5             126           1.81 %    0.45 px    2.28 px       52

Tracking on the half-size image costs 0.09 px of median error (0.45 px is 0.22 px of the tracked
640x360 image, about the 640x480 run's 0.26 px) and has fewer gross errors (> 2 px); the CPU cost
is in ``benchmarks/frontend.py`` (1280x720: 23.9 ms full, 10.8 ms at 0.5). Both runs miss the
640x480 bars, which are in 640-wide pixels (1 % > 2 px, median length 10, the latter beyond this
field of view's ideal tracker).

Run: ``python benchmarks/frontend_sim.py [--duration 20] [--profile fast-1] [--seed 0] [--paper] [--window 21
--pyramid-levels 3] [--detection-margin 0 --detection-horizon 0] [--no-gyro] [--camera-rate 30] [--resolution 1280x720 --downscale 0.5]``
(about 15 s).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

BARS = {"mean_per_frame": 100.0, "frac_over_2px": 0.01, "median_track_length": 10.0}


def sim_images_frontend():
    """The front end of ``configs/sim_images.yaml`` (the settings this benchmark's bars use)."""
    from gtsam_rsvio.datasets.config import load_config

    return load_config("sim_images").frontend


def scaled_camera(camera, width_px: int, height_px: int):
    """The simulator's camera at another resolution: focal lengths scaled by ``width_px / 640``
    (the same horizontal field of view), principal point at the image centre, the same
    distortion (it acts on normalized coordinates) and line delay per row."""
    from dataclasses import replace

    k = width_px / camera.width_px
    fx, fy, _, _ = camera.intrinsics_px
    return replace(camera, width_px=width_px, height_px=height_px,
                   intrinsics_px=(fx * k, fy * k, 0.5 * (width_px - 1), 0.5 * (height_px - 1)))


def settings_for_resolution(cfg, width_px: int, downscale: float = 1.0):
    """The 640x480 front end ``cfg`` for a ``width_px``-wide camera of proportionally larger focal
    length: distances (min distance, border, margins, thresholds) in full-resolution pixels scaled
    by ``k = width_px / 640`` (the same angles); the KLT / anchor windows (patches of the tracked
    image) and pyramid scaled by ``k * downscale``: at ``downscale = 1 / k`` the tracked image is
    the 640-wide one and the windows are ``cfg``'s own."""
    from dataclasses import replace

    k = width_px / 640.0
    z = k * downscale

    def odd(w):
        return max(3, int(round(w * z)) | 1) if w else 0

    return replace(cfg, min_distance_px=cfg.min_distance_px * k, border_px=cfg.border_px * k,
                   detection_margin_px=cfg.detection_margin_px * k, fb_threshold_px=cfg.fb_threshold_px * k,
                   anchor_max_shift_px=cfg.anchor_max_shift_px * k, klt_window_px=odd(cfg.klt_window_px),
                   anchor_window_px=odd(cfg.anchor_window_px),
                   klt_pyramid_levels=cfg.klt_pyramid_levels + int(round(np.log2(z))), downscale=downscale)


def evaluate(profile: str = "fast-1", duration_s: float = 20.0, seed: int = 0, frontend_config=None,
             gyro_prediction: bool = True, progress: bool = False, camera_rate_hz: float | None = None,
             resolution_px: tuple[int, int] | None = None) -> dict:
    """Run the front end over the rendered frames and score it (see the module docstring).

    ``gyro_prediction``: start KLT from the rotation predicted by the sequence's MEASURED gyro
    (noisy, biased; integrated between mid-row times, ``gtsam_rsvio.frontend.prediction``).
    ``resolution_px``: render at ``(width, height)`` with :func:`scaled_camera` (default 640x480)."""
    from gtsam_rsvio.frontend import FeatureTracker, track_length_stats
    from gtsam_rsvio.frontend.prediction import gyro_rotation
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.features import project_rs
    from gtsam_rsvio.simulation.render import pixel_bearings
    from gtsam_rsvio.simulation.scene import ray_box_distance
    from gtsam_rsvio.simulation.simulate import simulate

    from dataclasses import replace

    cfg_sim = SimConfig(profile=profile, duration_s=duration_s, seed=seed, mode="images")
    if camera_rate_hz is not None:
        cfg_sim = replace(cfg_sim, camera=replace(cfg_sim.camera, rate_hz=camera_rate_hz))
    if resolution_px is not None:
        cfg_sim = replace(cfg_sim, camera=scaled_camera(cfg_sim.camera, *resolution_px))
    r = simulate(cfg_sim, observations=False)
    cam_conf, cam_true = r.camera_configured, r.camera_true
    room, bearings = r._room(), pixel_bearings(cam_true)
    T_B_C, ld = r.T_B_C, r.line_delay_true_s   # truth for scoring; the tracker gets the configured camera
    tracker = FeatureTracker(cam_conf, frontend_config or sim_images_frontend())
    start: dict[int, np.ndarray] = {}          # id -> 3D wall point of its first pixel
    errors, ages, points, ids_scored, obs = [], [], [], [], []
    t_track = 0.0
    for k in range(len(r.frame_t_cam_ns)):
        img = r.render(k, room, bearings)
        R_pred = None
        if gyro_prediction and k > 0:
            mid_ns = int(0.5 * (cam_conf.height - 1) * r.sequence.calibration.line_delay_s * 1e9)
            # camera stamps -> IMU clock with the offset the estimator is told (camchain: 0)
            t0_imu = int(r.frame_t_cam_ns[k - 1]) + mid_ns + int(r.sequence.calibration.time_offset_s * 1e9)
            R_pred = gyro_rotation(r.sequence.imu, t0_imu, t0_imu + int(r.frame_t_cam_ns[k] - r.frame_t_cam_ns[k - 1]),
                                   r.sequence.calibration.T_B_C[:3, :3])
        t0 = time.perf_counter()
        ob = tracker.process(img, int(r.frame_t_cam_ns[k]), R_pred)
        t_track += time.perf_counter() - t0
        obs.append(ob)
        t_f = r.frame_time_imu_s(k)
        new = np.array([i not in start for i in ob.feature_ids.tolist()], bool)
        if new.any():
            uv0 = ob.uv_raw[new]
            xy = cam_true.undistort(uv0)
            ev = r.spline.evaluate(t_f + uv0[:, 1] * ld)
            R_W_C = ev.R_W_B @ T_B_C[:3, :3]
            o = ev.p_W_B + ev.R_W_B @ T_B_C[:3, 3]
            d = np.einsum("nij,nj->ni", R_W_C, np.column_stack([xy, np.ones(len(xy))]))
            X = o + ray_box_distance(o, d, room.lo_m, room.hi_m)[:, None] * d
            for i, x in zip(ob.feature_ids[new].tolist(), X):
                start[i] = x
        old = ~new
        if old.any():
            X = np.array([start[i] for i in ob.feature_ids[old].tolist()])
            uv_t, _, _, ok = project_rs(r.spline, cam_true, T_B_C, X, t_f, ld, v_init=ob.uv_raw[old, 1])
            e = np.linalg.norm(ob.uv_raw[old] - uv_t, axis=1)
            errors.append(np.where(ok, e, np.inf))
            ages.append(tracker.track_lengths[old] - 1)
            points.append(X)
            ids_scored.append(ob.feature_ids[old])
        if progress and k % 50 == 0:
            print(f"  frame {k}: {len(ob)} features", flush=True)
    st = track_length_stats(obs)
    err = np.concatenate(errors) if errors else np.zeros(0)
    return {"profile": profile, "duration_s": duration_s, "frames": st["frames"], "tracks": st["tracks"],
            "mean_per_frame": st["mean_per_frame"], "median_track_length": st["median_track_length"],
            "frac_over_2px": float((err > 2.0).mean()) if err.size else 1.0,
            "median_error_px": float(np.median(err)) if err.size else float("nan"),
            "p99_error_px": float(np.percentile(err, 99)) if err.size else float("nan"),
            "observations_scored": int(err.size), "ms_per_frame_tracking": 1e3 * t_track / max(1, st["frames"]),
            "tracker_stats": tracker.stats,
            "_errors_px": err, "_ages_frames": np.concatenate(ages) if ages else np.zeros(0, int), "_obs": obs,
            "_points_W": np.concatenate(points) if points else np.zeros((0, 3)), "_room": room,
            "_ids": np.concatenate(ids_scored) if ids_scored else np.zeros(0, int)}


def ideal_tracker_median_length(profile: str, duration_s: float, seed: int, camera_rate_hz=None) -> float:
    """Median track length of the simulator's feature mode (perfect tracking) on the same motion."""
    from dataclasses import replace

    from gtsam_rsvio.frontend import track_length_stats
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    c = SimConfig(profile=profile, duration_s=duration_s, seed=seed, mode="features")
    if camera_rate_hz is not None:
        c = replace(c, camera=replace(c.camera, rate_hz=camera_rate_hz))
    return track_length_stats(simulate(c).sequence.features)["median_track_length"]


def passes(res: dict) -> dict:
    return {"mean_per_frame": res["mean_per_frame"] >= BARS["mean_per_frame"],
            "frac_over_2px": res["frac_over_2px"] <= BARS["frac_over_2px"],
            "median_track_length": res["median_track_length"] >= BARS["median_track_length"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="fast-1")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-gyro", action="store_true", help="plain KLT from the previous positions (paper)")
    ap.add_argument("--pyramid-levels", type=int, default=None, help="klt_pyramid_levels (paper: 3)")
    ap.add_argument("--window", type=int, default=None, help="klt_window_px (paper: 21)")
    ap.add_argument("--anchor", type=int, default=None, help="anchor_refresh_frames (0 = off, paper)")
    ap.add_argument("--anchor-window", type=int, default=None, help="anchor_window_px (0: the KLT window)")
    ap.add_argument("--detection-margin", type=float, default=None, help="detection_margin_px (0: border only, paper)")
    ap.add_argument("--detection-horizon", type=float, default=None, help="detection_horizon_frames (0: off, paper)")
    ap.add_argument("--paper", action="store_true", help="start from the paper's front end instead of configs/sim_images.yaml")
    ap.add_argument("--camera-rate", type=float, default=None, help="camera rate [Hz] (simulator default 20)")
    ap.add_argument("--resolution", default=None, help="WxH, e.g. 1280x720: render a camera of proportional focal "
                                                        "length; the settings scaled by settings_for_resolution")
    ap.add_argument("--downscale", type=float, default=1.0, help="frontend.downscale (track on the resized image)")
    ap.add_argument("--json", default=None, help="also write the figures here")
    a = ap.parse_args()
    from dataclasses import replace

    from gtsam_rsvio.frontend import FrontendConfig

    over = {k: v for k, v in (("klt_pyramid_levels", a.pyramid_levels), ("klt_window_px", a.window),
                              ("anchor_refresh_frames", a.anchor), ("anchor_window_px", a.anchor_window),
                              ("detection_margin_px", a.detection_margin),
                              ("detection_horizon_frames", a.detection_horizon)) if v is not None}
    cfg = replace(FrontendConfig() if a.paper else sim_images_frontend(), **over)
    res_px = tuple(int(v) for v in a.resolution.lower().split("x")) if a.resolution else None
    if res_px is not None or a.downscale != 1.0:
        cfg = settings_for_resolution(cfg, res_px[0] if res_px else 640, a.downscale)
    print(f"front end: {cfg}; gyro prediction: {not a.no_gyro}; resolution {res_px or (640, 480)}")
    t0 = time.perf_counter()
    c0 = time.process_time()
    res = evaluate(a.profile, a.duration, a.seed, cfg, gyro_prediction=not a.no_gyro, progress=True,
                   camera_rate_hz=a.camera_rate, resolution_px=res_px)
    print(f"process CPU {time.process_time() - c0:.1f} s (rendering included)")
    ok = passes(res)
    for k, v in res.items():
        if not k.startswith("_"):
            print(f"{k:24s} {v}")
    err, age = res["_errors_px"], res["_ages_frames"]
    for a0, a1 in ((1, 1), (2, 3), (4, 7), (8, 15), (16, 10**9)):
        m = (age >= a0) & (age <= a1)
        if m.any():
            print(f"  age {a0:2d}..{min(a1, 999):3d} frames: n {m.sum():6d}  median {np.median(err[m]):.3f} px  "
                  f"> 2 px {100 * (err[m] > 2).mean():.2f} %")
    for k, good in ok.items():
        print(f"{'PASS' if good else 'FAIL'} {k}: {res[k]:.4g} (bar {BARS[k]})")
    print(f"wall time {time.perf_counter() - t0:.1f} s")
    ideal = ideal_tracker_median_length(a.profile, a.duration, a.seed, a.camera_rate)
    print(f"reference: the simulator's ideal feature tracker, same motion: median track length {ideal:g} frames")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(dict({k: v for k, v in res.items() if not k.startswith("_") and k != "tracker_stats"},
                           resolution=list(res_px or (640, 480)), downscale=a.downscale, bars=BARS, passes=ok,
                           ideal_median_track_length=ideal), fh, indent=1, default=str)
    return 0 if all(ok.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
