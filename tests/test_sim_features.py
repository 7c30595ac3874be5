"""Feature mode: rolling-shutter-consistent pixels, the tracker model, and the visual effects."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from gtsam_rsvio.simulation import config_from_dict, simulate
from gtsam_rsvio.simulation.features import project_rs


def _sim(profile="fast-1", duration_s=2.0, noise_px=0.0, seed=0, **effects):
    cfg = config_from_dict({"profile": profile, "duration_s": duration_s, "seed": seed,
                            "features": {"pixel_noise_px": noise_px}, "effects": effects})
    return simulate(cfg)


def _reproject(res, k, obs, line_delay_s, camera=None, time_offset_s=None):
    """Project each landmark with the truth pose at the time its STORED row fixes."""
    camera = camera or res.camera_true
    off = res.config.effects.time_offset if time_offset_s is None else time_offset_s
    t_f = float((obs.t_ns - res.t0_ns) / 1e9) + off
    L = np.array([res.landmarks_W[int(i)] for i in obs.feature_ids])
    ev = res.spline.evaluate(t_f + obs.uv_raw[:, 1] * line_delay_s)
    p_B = np.einsum("nji,nj->ni", ev.R_W_B, L - ev.p_W_B)
    p_C = (p_B - res.T_B_C[:3, 3]) @ res.T_B_C[:3, :3]
    return camera.project(p_C)


def _max_reprojection_px(res, line_delay_s, camera=None, time_offset_s=None):
    worst = 0.0
    for k, obs in enumerate(res.sequence.features):
        if len(obs):
            uv = _reproject(res, k, obs, line_delay_s, camera, time_offset_s)
            worst = max(worst, float(np.abs(uv - obs.uv_raw).max()))
    return worst


def test_noise_free_pixels_solve_the_rolling_shutter_projection():
    """Each stored pixel equals the projection at t_frame + v_stored * line_delay, < 1e-6 px."""
    res = _sim("fast-1", 2.0)
    assert sum(len(f) for f in res.sequence.features) > 5000
    assert _max_reprojection_px(res, res.line_delay_true_s) < 1e-6
    # non-vacuous: the global-shutter projection (row time = frame time) is off by pixels
    assert _max_reprojection_px(res, 0.0) > 1.0


def test_project_rs_converges_from_a_bad_start():
    res = _sim("fast-2", 1.5)
    obs = res.sequence.features[-1]
    L = np.array([res.landmarks_W[int(i)] for i in obs.feature_ids])
    t_f = res.frame_time_imu_s(len(res.sequence.features) - 1)
    uv, t_row, depth, ok = project_rs(res.spline, res.camera_true, res.T_B_C, L, t_f, res.line_delay_true_s,
                                      v_init=np.zeros(len(L)))
    assert ok.all() and (depth > 0).all()
    np.testing.assert_allclose(uv, obs.uv_raw, atol=1e-8)
    np.testing.assert_allclose(t_row, t_f + uv[:, 1] * res.line_delay_true_s, atol=1e-15)


def test_tracker_keeps_about_150_features_with_depth_variety():
    res = _sim("medium-1", 4.0, noise_px=0.5)
    cfg = res.config.features
    counts = np.array([len(f) for f in res.sequence.features])
    assert counts.max() <= cfg.target_per_frame
    assert counts.mean() > 0.95 * cfg.target_per_frame
    W, H = res.camera_true.width, res.camera_true.height
    lengths = Counter()
    for f in res.sequence.features:
        assert np.all(np.diff(f.feature_ids) > 0)                  # unique and sorted
        assert np.all((f.uv_raw >= 0) & (f.uv_raw <= [W - 1, H - 1]))
        assert np.isfinite(f.xy_norm).all()
        lengths.update(f.feature_ids.tolist())
    L = np.array(list(lengths.values()))
    assert L.max() <= cfg.max_track_length_frames
    assert np.median(L) >= 5                                       # medium motion: tracks live long
    # tracks end and new ids appear (a real tracker), ids are never reused across gaps
    frames_of = {}
    for k, f in enumerate(res.sequence.features):
        for i in f.feature_ids.tolist():
            frames_of.setdefault(i, []).append(k)
    assert all(np.all(np.diff(v) == 1) for v in frames_of.values())
    assert len(frames_of) > 2 * cfg.target_per_frame
    # depth variety: depths at the observation times span 0.4 m .. several metres
    depths = []
    for k, ft in enumerate(res.frame_truth):
        ev = res.spline.evaluate(ft.t_row_s)
        L3 = np.array([res.landmarks_W[int(i)] for i in ft.feature_ids])
        p_B = np.einsum("nji,nj->ni", ev.R_W_B, L3 - ev.p_W_B)
        depths.append(((p_B - res.T_B_C[:3, 3]) @ res.T_B_C[:3, :3])[:, 2])
    d = np.concatenate(depths)
    assert d.min() >= cfg.min_depth_m - 1e-9
    assert np.percentile(d, 5) < 1.5 and np.percentile(d, 95) > 3.0
    # pixel noise as configured: stored minus noise-free truth
    err = np.concatenate([f.uv_raw - ft.uv_true for f, ft in zip(res.sequence.features, res.frame_truth)])
    np.testing.assert_allclose(err.std(), cfg.pixel_noise_px, rtol=0.03)


def test_feature_output_is_reproducible():
    a, b, c = _sim("fast-2", 1.0, 0.5, seed=3), _sim("fast-2", 1.0, 0.5, seed=3), _sim("fast-2", 1.0, 0.5, seed=4)
    for fa, fb in zip(a.sequence.features, b.sequence.features):
        assert np.array_equal(fa.feature_ids, fb.feature_ids) and np.array_equal(fa.uv_raw, fb.uv_raw)
    assert not np.array_equal(a.sequence.features[0].uv_raw, c.sequence.features[0].uv_raw)


def test_time_offset_shifts_camera_against_imu():
    """t_imu = t_cam + offset: same camera stamps and IMU, the pixels follow the pose offset later."""
    off = 0.004
    base, eff = _sim("fast-1", 2.0), _sim("fast-1", 2.0, time_offset=off)
    assert np.array_equal(base.sequence.imu.t_ns, eff.sequence.imu.t_ns)
    assert np.array_equal(base.sequence.imu.gyro_rad_s, eff.sequence.imu.gyro_rad_s)
    np.testing.assert_array_equal(base.frame_t_cam_ns[1:5], eff.frame_t_cam_ns[1:5])
    assert _max_reprojection_px(eff, eff.line_delay_true_s) < 1e-6                  # at t_cam + off
    assert _max_reprojection_px(eff, eff.line_delay_true_s, time_offset_s=0.0) > 1.0  # not at t_cam
    k = 5
    np.testing.assert_allclose(eff.frame_truth[k].t_row_s,
                               eff.frame_time_imu_s(k) + eff.frame_truth[k].uv_true[:, 1] * eff.line_delay_true_s)
    assert eff.frame_time_imu_s(k) - base.frame_time_imu_s(k) == pytest.approx(off, abs=1e-12)
    assert eff.truth["time_offset_s_true"] == off and eff.truth["time_offset_s_configured"] == 0.0
    assert eff.sequence.calibration.time_offset_s == 0.0


def test_line_delay_mismatch():
    d = 5e-6
    res = _sim("fast-1", 2.0, line_delay_mismatch=d)
    conf = res.config.camera.line_delay_us / 1e6
    assert res.line_delay_true_s == pytest.approx(conf + d)
    assert res.sequence.calibration.line_delay_s == pytest.approx(conf)           # what the estimator is told
    assert _max_reprojection_px(res, conf + d) < 1e-6
    assert _max_reprojection_px(res, conf) > 0.05                                 # 5 us x 480 rows x fast motion
    assert res.truth["line_delay_s_true"] == pytest.approx(conf + d)


def test_distortion_mismatch():
    dk = 0.02
    res = _sim("medium-2", 1.5, distortion_mismatch=dk)
    assert res.camera_true.k1 == pytest.approx(res.camera_configured.k1 + dk)
    assert res.camera_true.k2 == res.camera_configured.k2
    assert _max_reprojection_px(res, res.line_delay_true_s) < 1e-6
    assert _max_reprojection_px(res, res.line_delay_true_s, camera=res.camera_configured) > 1.0
    assert res.sequence.calibration.camera == res.camera_configured
    assert res.truth["distortion_coefficients_true"][0] == pytest.approx(res.truth["distortion_coefficients_configured"][0] + dk)


def test_outlier_tracks_jump_and_have_the_requested_fraction():
    q = 0.2
    res = _sim("medium-1", 6.0, outlier_tracks=q)
    jump_lo, jump_hi = res.config.features.outlier_jump_px
    outl = set(res.truth["outlier_track_ids"])
    assert abs(res.truth["outlier_fraction_true"] - q) < 0.05      # ~1000 tracks: binomial sd 0.013
    for f, ft in zip(res.sequence.features, res.frame_truth):
        off = np.linalg.norm(f.uv_raw - ft.uv_true, axis=1)
        assert np.all(off[~ft.outlier] < 1e-9)                      # inliers exact (noise off)
        assert np.all((off[ft.outlier] >= jump_lo - 1e-9) & (off[ft.outlier] <= jump_hi + 1e-9))
        assert set(f.feature_ids[ft.outlier].tolist()) <= outl
    base = _sim("medium-1", 6.0)
    assert base.truth["outlier_track_ids"] == [] and base.truth["outlier_fraction_true"] == 0.0


def test_exposure_blur_in_feature_mode_is_the_centroid_over_the_exposure():
    E = 0.008
    res = _sim("fast-1", 3.5, exposure_blur=E)
    sharp = _sim("fast-1", 3.5)
    k = 60                                                   # t = 3 s: at full speed
    obs = res.sequence.features[k]
    K = res.config.images.blur_samples
    L = np.array([res.landmarks_W[int(i)] for i in obs.feature_ids])
    t_row = res.frame_time_imu_s(k) + obs.uv_raw[:, 1] * res.line_delay_true_s
    acc = np.zeros((len(L), 2))
    for j in range(K):
        ev = res.spline.evaluate(t_row + E * ((j + 0.5) / K - 0.5))
        p_B = np.einsum("nji,nj->ni", ev.R_W_B, L - ev.p_W_B)
        acc += res.camera_true.project((p_B - res.T_B_C[:3, 3]) @ res.T_B_C[:3, :3]) / K
    np.testing.assert_allclose(acc, obs.uv_raw, atol=1e-6)
    # and it differs from the sharp projection by a (small, second-order) amount
    assert 1e-4 < np.abs(_reproject(res, k, obs, res.line_delay_true_s) - obs.uv_raw).max() < 5.0
    assert len(sharp.sequence.features[k])


@pytest.mark.parametrize("model,coeffs", [
    ("equidistant", (0.0193, 0.0068, -0.0087, 0.0052)),    # TUM-RSVI cam1 (datasheet digits cut)
    ("pinhole", ()),
])
def test_other_camera_models(model, coeffs, tmp_path):
    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.simulation import write_sequence

    cfg = config_from_dict({"profile": "fast-2", "duration_s": 1.5,
                            "camera": {"distortion_model": model, "distortion_coefficients": coeffs},
                            "features": {"pixel_noise_px": 0.0}})
    res = simulate(cfg)
    assert res.camera_true.name == {"equidistant": "equidistant", "pinhole": "pinhole"}[model]
    assert _max_reprojection_px(res, res.line_delay_true_s) < 1e-6
    write_sequence(res, tmp_path)
    seq = load_sequence(tmp_path)
    # pinhole is written as radial-tangential with zero coefficients (what EuRoC tools expect)
    assert seq.calibration.camera.name == {"equidistant": "equidistant", "pinhole": "radtan"}[model]
    np.testing.assert_allclose(seq.calibration.camera.opencv_distortion(), res.camera_configured.opencv_distortion())
    f = next(iter(seq.iter_features()))
    np.testing.assert_allclose(f.xy_norm, res.camera_configured.undistort(f.uv_raw), atol=1e-9)


def test_spawn_margin_keeps_new_landmarks_inside_the_edge():
    """``spawn_margin_px`` (the front end's detection margin): every track starts at least that
    far inside the image (1 px of slack: the spawn frame's pixel is the landmark's projection at
    its own row time), and the tracks get longer (measured on fast-1, 20 s: median 4 -> 9)."""
    import dataclasses

    from gtsam_rsvio.frontend import track_length_stats
    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    base = SimConfig(profile="fast-1", duration_s=4.0, seed=0, mode="features")
    out = {}
    for m in (0.0, 80.0):
        cfg = dataclasses.replace(base, features=dataclasses.replace(base.features, spawn_margin_px=m))
        frames = simulate(cfg).sequence.features
        first = {}
        for ob in frames:
            for i, uv in zip(ob.feature_ids.tolist(), ob.uv_raw):
                first.setdefault(i, uv)
        uv0 = np.array(list(first.values()))
        out[m] = (uv0, track_length_stats(frames)["median_track_length"])
    uv0, _ = out[80.0]
    assert uv0[:, 0].min() >= 79 and uv0[:, 0].max() <= 640 - 1 - 79
    assert uv0[:, 1].min() >= 79 and uv0[:, 1].max() <= 480 - 1 - 79
    assert out[0.0][0][:, 0].min() < 40                     # without it, tracks start at the edge
    assert out[80.0][1] > out[0.0][1]
