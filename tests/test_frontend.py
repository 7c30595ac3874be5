"""Front end (paper III-B) on synthetic images with known motion, and on three real EuRoC
frames copied into tests/data (tests/data/euroc_v1_01_cam0/SOURCE.txt)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from gtsam_rsvio.camera.models import PinholeCamera, RadTanCamera
from gtsam_rsvio.datasets.euroc import read_euroc_camera_yaml
from gtsam_rsvio.datasets.sequence import ImageFrame
from gtsam_rsvio.errors import ConfigError, InputError
from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig, TrackedFeatures, track_length_stats

W, H = 640, 480
CAM = PinholeCamera(fx=400.0, fy=400.0, cx=319.5, cy=239.5, width=W, height=H)
EUROC3 = Path(__file__).parent / "data" / "euroc_v1_01_cam0"


def texture(seed=0, w=W + 200, h=H + 200):
    """Multi-scale blurred noise: corners everywhere, deterministic."""
    r = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for sigma, amp in ((1.5, 0.5), (4.0, 1.0), (10.0, 1.5)):
        img += amp * cv2.GaussianBlur(r.standard_normal((h, w)).astype(np.float32), (0, 0), sigma)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def view(tex, dx, dy):
    """The 640x480 window of ``tex`` whose origin is at (100 + dx, 100 + dy): content moves by (-dx, -dy)."""
    M = np.array([[1, 0, -(100 + dx)], [0, 1, -(100 + dy)]], np.float64)
    return cv2.warpAffine(tex, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_subpixel_translation_tracked_exactly_with_stable_ids():
    tex = texture(1)
    tr = FeatureTracker(CAM, FrontendConfig())
    shifts = [(0.0, 0.0), (1.3, -0.7), (3.1, -1.2), (4.0, 0.6), (6.5, 2.25)]
    obs = [tr.process(view(tex, dx, dy), 1_000 + 50_000_000 * k) for k, (dx, dy) in enumerate(shifts)]
    first = obs[0]
    assert len(first) == 150                                      # max features on a rich texture
    for k in range(1, len(shifts)):
        ob = obs[k]
        common, i0, ik = np.intersect1d(first.feature_ids, ob.feature_ids, return_indices=True)
        assert len(common) >= 130, k                              # the same ids carry on
        d = ob.uv_raw[ik] - first.uv_raw[i0]
        expect = -np.array(shifts[k])
        err = np.linalg.norm(d - expect, axis=1)
        assert np.median(err) < 0.05 and err.max() < 0.3, (k, np.median(err), err.max())
    lengths = dict(zip(tr.ids.tolist(), tr.track_lengths.tolist()))
    assert max(lengths.values()) == len(shifts)
    stats = track_length_stats(obs)
    assert stats["frames"] == 5 and stats["median_track_length"] == 5.0


def test_max_features_min_distance_and_observation_coordinates():
    cam = RadTanCamera(fx=458.654, fy=457.296, cx=367.215 - 56, cy=248.375, width=W, height=H,
                       k1=-0.28340811, k2=0.07395907, p1=0.00019359, p2=1.76187114e-05)
    cfg = FrontendConfig(max_features=80, min_distance_px=30.0)
    ob = FeatureTracker(cam, cfg).process(texture(2)[:H, :W], 0)
    assert 60 <= len(ob) <= 80
    d = np.linalg.norm(ob.uv_raw[:, None] - ob.uv_raw[None], axis=2) + np.eye(len(ob)) * 1e9
    assert d.min() >= 30.0 - 1.0                                  # goodFeaturesToTrack's integer-pixel grid
    np.testing.assert_allclose(cam.distort(ob.xy_norm), ob.uv_raw, atol=1e-6)
    # undistorted coordinates differ from the naive pinhole inverse where distortion is strong
    naive = (ob.uv_raw - [cam.cx, cam.cy]) / [cam.fx, cam.fy]
    assert np.abs(ob.xy_norm - naive).max() > 0.01


def test_forward_backward_check_drops_occluded_features():
    tex, other = texture(3), texture(4)
    tr = FeatureTracker(CAM, FrontendConfig())
    a = view(tex, 0, 0)
    b = view(tex, 2.0, 1.0)
    b[:, W // 2:] = view(other, 0, 0)[:, W // 2:]                 # right half: unrelated new content
    ob0 = tr.process(a, 0)
    ob1 = tr.process(b, 50_000_000)
    survivors = np.isin(ob1.feature_ids, ob0.feature_ids)
    i0 = np.searchsorted(ob0.feature_ids, ob1.feature_ids[survivors])
    moved = ob1.uv_raw[survivors] - ob0.uv_raw[i0]
    err = np.linalg.norm(moved - [-2.0, -1.0], axis=1)
    x0 = ob0.uv_raw[i0, 0]
    left = x0 < W // 2 - 15                                      # windows entirely in the unchanged half
    assert err[left].max() < 0.3
    right0 = int((ob0.uv_raw[:, 0] > W // 2 + 15).sum())
    wrong = int((err[x0 > W // 2 + 15] > 0.5).sum())
    # measured (seed 3): 82 features on the right, 79 rejected (74 by the check, 5 by KLT status),
    # 4 self-consistent false matches survive; bar: at most 10 %
    assert right0 >= 60 and wrong <= 0.1 * right0, (right0, wrong)
    assert tr.stats.rejected_fb >= 0.8 * right0


def test_fb_threshold_is_what_rejects():
    """With a huge threshold the same occlusion lets wrong tracks through: the check is doing the work."""
    tex, other = texture(3), texture(4)
    b = view(tex, 2.0, 1.0)
    b[:, W // 2:] = view(other, 0, 0)[:, W // 2:]
    loose = FeatureTracker(CAM, FrontendConfig(fb_threshold_px=1e6))
    ob0 = loose.process(view(tex, 0, 0), 0)
    ob1 = loose.process(b, 1)
    surv = np.isin(ob1.feature_ids, ob0.feature_ids)
    i0 = np.searchsorted(ob0.feature_ids, ob1.feature_ids[surv])
    err = np.linalg.norm(ob1.uv_raw[surv] - ob0.uv_raw[i0] - [-2.0, -1.0], axis=1)
    assert err.max() > 2.0


def test_border_and_mask(tmp_path):
    tex = texture(5)
    mask = np.full((H, W), 255, np.uint8)
    mask[:, : W // 3] = 0
    mpath = tmp_path / "mask.png"
    cv2.imwrite(str(mpath), mask)
    tr = FeatureTracker(CAM, FrontendConfig(mask_path=str(mpath), border_px=10.0))
    for k, dx in enumerate(np.linspace(0, 60, 7)):                # content moves left, into the mask
        ob = tr.process(view(tex, dx, 0), k + 1)
        assert (ob.uv_raw[:, 0] >= W // 3 - 0.5).all()
        assert CAM.in_image(ob.uv_raw, border_px=10.0).all()
    assert tr.stats.rejected_border > 0
    with pytest.raises(InputError, match="mask"):
        FeatureTracker(CAM, FrontendConfig(mask_path=str(tmp_path / "none.png")))


def test_ids_never_reused_and_new_features_fill_up():
    tex = texture(6)
    tr = FeatureTracker(CAM, FrontendConfig())
    seen = set()
    last_ids = None
    for k, dx in enumerate(range(0, 200, 25)):                    # 25 px per frame: features leave the left edge
        ob = tr.process(view(tex, dx, 0), k + 1)
        new = set(ob.feature_ids.tolist()) - (set(last_ids) if last_ids is not None else set())
        assert not (new & seen), "an id came back"
        seen |= set(ob.feature_ids.tolist())
        last_ids = ob.feature_ids.tolist()
        assert len(ob) >= 140
        assert np.all(np.diff(ob.feature_ids) != 0)


def test_bad_frames_and_config():
    tr = FeatureTracker(CAM)
    with pytest.raises(InputError, match="camera is 640x480"):
        tr.process(np.zeros((10, 10), np.uint8), 0)
    with pytest.raises(InputError, match="8-bit grey"):
        tr.process(np.zeros((H, W), np.float32), 0)
    tr.process(np.zeros((H, W), np.uint8), 5)                     # a black frame: no features, no crash
    with pytest.raises(InputError, match="does not increase"):
        tr.process(np.zeros((H, W), np.uint8), 5)
    with pytest.raises(ConfigError, match="klt_window_px"):
        FrontendConfig(klt_window_px=20)
    with pytest.raises(dataclasses.FrozenInstanceError):
        FrontendConfig().max_features = 3


def test_real_euroc_frames_from_tests_data():
    cal = read_euroc_camera_yaml(EUROC3 / "sensor.yaml")
    frames = [ImageFrame(int(p.stem), p) for p in sorted(EUROC3.glob("*.png"))]
    assert len(frames) == 3
    obs = list(TrackedFeatures(frames, cal["camera"]))
    counts = [len(o) for o in obs]
    assert counts[0] == 150 and min(counts) >= 140
    common = np.intersect1d(obs[0].feature_ids, obs[2].feature_ids)
    assert len(common) >= 100                                    # the drone barely moves in these 4.7 s
    for o in obs:
        ok = np.isfinite(o.xy_norm).all(axis=1)
        assert ok.all()
        np.testing.assert_allclose(cal["camera"].distort(o.xy_norm), o.uv_raw, atol=1e-6)


def test_with_tracks_on_a_loaded_sequence(tmp_path):
    """Loader -> front end: a tiny EuRoC folder of textured frames gets lazy, re-iterable tracks."""
    from gtsam_rsvio.datasets.euroc import load_euroc
    from gtsam_rsvio.frontend import with_tracks
    from test_datasets_writers import write_euroc

    root = write_euroc(tmp_path / "s", n_imu=80, n_cam=3)
    tex = texture(8, 200, 150)
    for k, f in enumerate(sorted((root / "mav0/cam0/data").glob("*.png"))):
        cv2.imwrite(str(f), tex[10 + k:58 + k, 20 + 2 * k:84 + 2 * k])
    seq = with_tracks(load_euroc(root), FrontendConfig(max_features=20, min_distance_px=5, klt_window_px=7,
                                                      klt_pyramid_levels=1), gyro_prediction=True)
    a, b = list(seq.features), list(seq.features)
    assert [len(o) for o in a] == [len(o) for o in b] and len(a[0]) >= 10
    np.testing.assert_array_equal(a[2].uv_raw, b[2].uv_raw)           # deterministic re-run
    assert len(np.intersect1d(a[0].feature_ids, a[2].feature_ids)) >= 5


def test_anchor_refinement_bounds_drift_on_noisy_frames():
    """60 frames of a slowly panning texture with strong noise: plain frame-to-frame KLT drifts
    like a random walk; re-tracking from an anchor frame (refreshed every 10) keeps it bounded."""
    tex = texture(9)
    r = np.random.default_rng(9)
    shifts = [(0.37 * k, 0.11 * k) for k in range(60)]
    frames = [np.clip(view(tex, dx, dy) + r.normal(0, 12, (H, W)), 0, 255).astype(np.uint8) for dx, dy in shifts]
    out = {}
    for name, cfg in (("plain", FrontendConfig(clahe=False)), ("anchor", FrontendConfig(clahe=False, anchor_refresh_frames=10))):
        tr = FeatureTracker(CAM, cfg)
        obs = [tr.process(f, k + 1) for k, f in enumerate(frames)]
        first, last = obs[0], obs[-1]
        common, i0, i1 = np.intersect1d(first.feature_ids, last.feature_ids, return_indices=True)
        err = np.linalg.norm(last.uv_raw[i1] - first.uv_raw[i0] + np.array(shifts[-1]), axis=1)
        out[name] = (len(common), np.median(err), tr.stats.anchor_refined)
    assert out["plain"][0] >= 50 and out["anchor"][0] >= 50
    assert out["plain"][2] == 0 and out["anchor"][2] > 1000
    # measured (seed 9): median error after 60 frames 0.36 px plain, 0.16 px with anchors
    assert out["anchor"][1] < 0.7 * out["plain"][1], out


def test_tracks_written_and_read_back(tmp_path):
    """Front-end tracks -> the feature-track csv -> read_feature_tracks: the same observations."""
    from gtsam_rsvio.datasets.common import read_feature_tracks, write_feature_tracks

    tex = texture(10)
    tr = FeatureTracker(CAM, FrontendConfig(max_features=40))
    obs = [tr.process(view(tex, 1.5 * k, 0.5 * k), 1_000_000_000 + 50_000_000 * k) for k in range(4)]
    n = write_feature_tracks(tmp_path / "features" / "data.csv", obs)
    assert n == sum(len(o) for o in obs)
    back = read_feature_tracks(tmp_path / "features" / "data.csv", CAM, np.array([o.t_ns for o in obs]))
    for a, b in zip(obs, back):
        np.testing.assert_array_equal(a.feature_ids, b.feature_ids)
        np.testing.assert_allclose(b.uv_raw, a.uv_raw, atol=1e-8)
        np.testing.assert_allclose(b.xy_norm, a.xy_norm, atol=1e-9)


def test_detection_margin_keeps_new_corners_inside_but_not_tracked_ones():
    """New corners start at least ``detection_margin_px`` inside the edge; features already
    tracked may move out to ``border_px`` and are not thinned away by the margin."""
    tex = texture(9)
    margin = 60.0
    tr = FeatureTracker(CAM, FrontendConfig(detection_margin_px=margin))
    born: dict[int, np.ndarray] = {}
    near_edge_tracked = 0
    for k, dx in enumerate(range(0, 120, 8)):                     # content moves left 8 px per frame
        ob = tr.process(view(tex, dx, 0), k + 1)
        for i, uv in zip(ob.feature_ids.tolist(), ob.uv_raw):
            if i not in born:
                born[i] = uv
            elif uv[0] < margin - 1.0:
                near_edge_tracked += 1
    starts = np.array(list(born.values()))
    assert len(starts) > 150
    assert (starts[:, 0] >= margin - 1.0).all() and (starts[:, 0] <= W - margin).all()
    assert (starts[:, 1] >= margin - 1.0).all() and (starts[:, 1] <= H - margin).all()
    assert near_edge_tracked > 100                                # measured: tracked features cross the margin


def test_detection_horizon_widens_the_margin_on_the_side_the_content_moves_to():
    """Content moving left at 8 px/frame with a 5-frame horizon: no corner is born within
    2 + 40 px of the left edge; the right edge keeps the plain border."""
    tex = texture(10)
    tr = FeatureTracker(CAM, FrontendConfig(detection_horizon_frames=5.0))
    births_left = []
    ids_seen: set[int] = set()
    for k, dx in enumerate(range(0, 120, 8)):
        ob = tr.process(view(tex, dx, 0), k + 1)
        new = np.array([i not in ids_seen for i in ob.feature_ids.tolist()], bool)
        ids_seen |= set(ob.feature_ids.tolist())
        if k >= 2:                                               # the motion is known from frame 1 on
            births_left += ob.uv_raw[new, 0].tolist()
    assert len(births_left) > 20
    assert min(births_left) >= 2 + 5 * 8 - 1.0, min(births_left)
    assert max(births_left) > W - 1 - 40                          # corners are still born at the right edge
    with pytest.raises(ConfigError, match="detection_horizon_frames"):
        FrontendConfig(detection_horizon_frames=-1.0)
    with pytest.raises(ConfigError, match="detection_margin_px"):
        FrontendConfig(detection_margin_px=-1.0)


def test_the_dataset_configs_frontend_section_reaches_the_tracker(tmp_path):
    """``run --config``: the ``frontend:`` section of the dataset config is the tracker's
    configuration (it was once read and then ignored), and the run records it."""
    import json

    from click.testing import CliRunner

    from gtsam_rsvio.cli import main
    from gtsam_rsvio.datasets.config import load_config
    from gtsam_rsvio.datasets.euroc import load_euroc
    from gtsam_rsvio.estimator.ctrl_vio import EstimatorConfig
    from gtsam_rsvio.estimator.runner import run_sequence
    from test_datasets_writers import write_euroc

    root = write_euroc(tmp_path / "s", n_imu=80, n_cam=3)
    tex = texture(11, 200, 150)
    for k, f in enumerate(sorted((root / "mav0/cam0/data").glob("*.png"))):
        cv2.imwrite(str(f), tex[10 + k:58 + k, 20 + 2 * k:84 + 2 * k])
    seq = load_euroc(root)
    fe = FrontendConfig(max_features=7, min_distance_px=5, klt_window_px=7, klt_pyramid_levels=1)
    from gtsam_rsvio.errors import EstimationError

    with pytest.raises(EstimationError, match="never initialized"):   # 3 frames: tracked, too few to start
        run_sequence(seq, EstimatorConfig(), tmp_path / "out", max_frames=3, frontend=fe)
    counts = [len(o) for o in seq.features]
    assert seq.features.config == fe and max(counts) == 7, counts

    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset:\n  format: euroc\nfrontend:\n  max_features: 9\n  detection_margin_px: 3.0\n")
    res = CliRunner().invoke(main, ["run", str(root), "--config", str(cfg), "--out", str(tmp_path / "cli"),
                                    "--no-progress"])
    resolved = json.loads((tmp_path / "cli" / "config.json").read_text())
    assert resolved["frontend"] == load_config(cfg).frontend.as_dict(), res.output
    assert resolved["frontend"]["max_features"] == 9 and resolved["frontend"]["detection_margin_px"] == 3.0


def test_run_skips_a_missing_image_only_when_asked_and_reports_it(tmp_path):
    """``run --on-missing-image skip``: the documented skip is counted in summary.json; the
    default is an error naming the file."""
    import json

    from click.testing import CliRunner

    from gtsam_rsvio.cli import main
    from test_datasets_writers import write_euroc

    root = write_euroc(tmp_path / "s", n_imu=80, n_cam=4)
    tex = texture(12, 200, 150)
    files = sorted((root / "mav0/cam0/data").glob("*.png"))
    for k, f in enumerate(files):
        cv2.imwrite(str(f), tex[10 + k:58 + k, 20 + 2 * k:84 + 2 * k])
    files[2].unlink()
    res = CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "err"), "--no-progress"])
    assert res.exit_code == 1 and files[2].name in res.output and "missing" in res.output, res.output
    CliRunner().invoke(main, ["run", str(root), "--out", str(tmp_path / "skip"), "--no-progress",
                              "--on-missing-image", "skip"])
    summary = json.loads((tmp_path / "skip" / "summary.json").read_text())
    assert summary["skipped_input"] == {"missing_image": 1}


def _outage_run(config, grey_frames=3):
    """A texture moving 2 px per frame, ``grey_frames`` uniform grey frames (an outage: no
    corner, nothing tracks), then the texture again where the motion has taken it."""
    tex = texture(4)
    tr = FeatureTracker(CAM, config)
    obs = []
    for k in range(4 + grey_frames + 2):
        img = np.full((H, W), 128, np.uint8) if 4 <= k < 4 + grey_frames else view(tex, 2.0 * k, 1.0 * k)
        obs.append(tr.process(img, 1_000 + 50_000_000 * k))
    return tr, obs


def test_tracks_survive_an_outage_with_their_ids():
    """After 3 grey frames (0.2 s from the last textured frame, inside reacquire_max_s = 2 s)
    the features of the last textured frame are found again with their ids, where the motion
    put them: the content moved by (-8, -4) px over the 4 frames. Bounds: the translation
    test's median 0.05 px; its 0.3 px maximum (steps up to 2.5 px) widened to 0.5 px for this
    one 9 px step (measured 0.34). With re-acquisition off every id after the outage is new."""
    tr, obs = _outage_run(FrontendConfig())
    before, after = obs[3], obs[7]
    assert len(obs[4]) == 0 and len(obs[6]) == 0                 # the outage: nothing tracked or detected
    common, i0, i1 = np.intersect1d(before.feature_ids, after.feature_ids, return_indices=True)
    assert len(common) >= 100 and tr.stats.reacquired == len(common)
    err = np.linalg.norm(after.uv_raw[i1] - before.uv_raw[i0] - np.array([-8.0, -4.0]), axis=1)
    assert np.median(err) < 0.05 and err.max() < 0.5, (np.median(err), err.max())
    _, off = _outage_run(FrontendConfig(reacquire_max_s=0.0))
    assert len(np.intersect1d(off[3].feature_ids, off[7].feature_ids)) == 0


def test_no_reacquisition_after_reacquire_max_s():
    """An outage longer than reacquire_max_s (0.1 s here; 3 grey frames span 0.2 s between the
    last textured frame and the next) starts new tracks."""
    tr, obs = _outage_run(FrontendConfig(reacquire_max_s=0.1))
    assert len(np.intersect1d(obs[3].feature_ids, obs[7].feature_ids)) == 0 and tr.stats.reacquired == 0


def test_reacquisition_leaves_an_outage_free_sequence_unchanged():
    """Without an outage the tracker is the paper's: the same observations with it on and off."""
    tex = texture(5)
    runs = []
    for cfg in (FrontendConfig(), FrontendConfig(reacquire_max_s=0.0)):
        tr = FeatureTracker(CAM, cfg)
        runs.append([tr.process(view(tex, 1.7 * k, -0.9 * k), 1_000 + 50_000_000 * k) for k in range(8)])
    for a, b in zip(*runs):
        assert np.array_equal(a.feature_ids, b.feature_ids) and np.array_equal(a.uv_raw, b.uv_raw)
