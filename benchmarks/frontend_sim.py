"""Front end on the simulator's rolling-shutter images, scored against the truth.

Acceptance (issue 5): profile ``fast-1``, 20 s, image mode, paper settings:
  * at least 100 tracked features per frame on average,
  * at most 1 % of tracked points more than 2 px from the truth projection at their row time,
  * median track length at least 10 frames.

Truth of a track: its first pixel ``uv0`` in frame ``k0`` is back-projected through the TRUE
camera at its row time ``t_k0 + v0 * line_delay`` onto the room's wall (the renderer's own ray
cast), giving the 3D texture point it started on; in every later frame that point is projected
with the rolling-shutter projection (row time solved self-consistently, the simulator's
``project_rs``) and compared with the tracked pixel. The first observation of each track is
exact by construction and is not counted.

Run: ``python benchmarks/frontend_sim.py [--duration 20] [--profile fast-1] [--seed 0]``
(about 1 min: rendering takes ~50 ms per frame).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

BARS = {"mean_per_frame": 100.0, "frac_over_2px": 0.01, "median_track_length": 10.0}


def evaluate(profile: str = "fast-1", duration_s: float = 20.0, seed: int = 0, frontend_config=None,
             gyro_prediction: bool = True, progress: bool = False) -> dict:
    """Run the front end over the rendered frames and score it (see the module docstring).

    ``gyro_prediction``: start KLT from the rotation predicted by the sequence's MEASURED gyro
    (noisy, biased; integrated between mid-row times, ``gtsam_rsvio.frontend.prediction``)."""
    from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig, track_length_stats
    from gtsam_rsvio.frontend.prediction import gyro_rotation
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.features import project_rs
    from gtsam_rsvio.simulation.render import pixel_bearings
    from gtsam_rsvio.simulation.scene import ray_box_distance
    from gtsam_rsvio.simulation.simulate import simulate

    r = simulate(SimConfig(profile=profile, duration_s=duration_s, seed=seed, mode="images"), observations=False)
    cam_conf, cam_true = r.camera_configured, r.camera_true
    room, bearings = r._room(), pixel_bearings(cam_true)
    T_B_C, ld = r.T_B_C, r.line_delay_true_s   # truth for scoring; the tracker gets the configured camera
    tracker = FeatureTracker(cam_conf, frontend_config or FrontendConfig())
    start: dict[int, np.ndarray] = {}          # id -> 3D wall point of its first pixel
    errors, obs = [], []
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
            "tracker_stats": tracker.stats}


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
    ap.add_argument("--pyramid-levels", type=int, default=None)
    a = ap.parse_args()
    from gtsam_rsvio.frontend import FrontendConfig

    cfg = FrontendConfig() if a.pyramid_levels is None else FrontendConfig(klt_pyramid_levels=a.pyramid_levels)
    print(f"front end: {cfg}; gyro prediction: {not a.no_gyro}")
    t0 = time.perf_counter()
    res = evaluate(a.profile, a.duration, a.seed, cfg, gyro_prediction=not a.no_gyro, progress=True)
    ok = passes(res)
    for k, v in res.items():
        print(f"{k:24s} {v}")
    for k, good in ok.items():
        print(f"{'PASS' if good else 'FAIL'} {k}: {res[k]:.4g} (bar {BARS[k]})")
    print(f"wall time {time.perf_counter() - t0:.1f} s")
    return 0 if all(ok.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
