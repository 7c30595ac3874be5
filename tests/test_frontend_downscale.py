"""``frontend.downscale`` (issue 14, item 7): detection and KLT on the resized image, observations
in full-resolution raw pixels."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from gtsam_rsvio.camera.models import PinholeCamera, RadTanCamera
from gtsam_rsvio.errors import ConfigError
from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig

W, H = 1280, 720
CAM = PinholeCamera(fx=800.0, fy=800.0, cx=639.5, cy=359.5, width=W, height=H)


def texture(seed=0, w=W + 200, h=H + 200):
    r = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for sigma, amp in ((3.0, 0.5), (8.0, 1.0), (20.0, 1.5)):     # test_frontend's texture at 2x scale
        img += amp * cv2.GaussianBlur(r.standard_normal((h, w)).astype(np.float32), (0, 0), sigma)
    return ((img - img.min()) / (img.max() - img.min()) * 255).astype(np.uint8)


def view(tex, dx, dy):
    M = np.array([[1, 0, -(100 + dx)], [0, 1, -(100 + dy)]], np.float64)
    return cv2.warpAffine(tex, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("s", [0.5, 0.25, 0.6])
def test_pixel_centres_map_back_to_full_resolution(s):
    """A Gaussian blob at a known sub-pixel full-resolution centre, area-resized by ``s``: its
    centroid in the small image, mapped back, is the full-resolution centre. 0.02 px: the
    centroid of a sigma-6 px blob on an 8-bit image (quantization) is good to about 0.005 px."""
    tr = FeatureTracker(CAM, FrontendConfig(downscale=s, clahe=False))
    u0, v0 = 401.37, 250.81
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    img = (250 * np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * 6.0 ** 2))).astype(np.uint8)
    small = cv2.resize(img, (tr._w, tr._h), interpolation=cv2.INTER_AREA).astype(np.float64)
    sv, su = np.mgrid[0:small.shape[0], 0:small.shape[1]]
    c_small = np.array([(small * su).sum(), (small * sv).sum()]) / small.sum()
    np.testing.assert_allclose(tr._to_full(c_small[None]), [[u0, v0]], atol=0.02)
    np.testing.assert_allclose(tr._to_tracked(tr._to_full(c_small[None])), c_small[None], atol=1e-12)


def test_translation_tracked_in_full_resolution_pixels():
    """Known sub-pixel shifts at full resolution are recovered from the half-size image. Bars:
    median 0.1 px, max 0.6 px = test_frontend's full-resolution bars (0.05 / 0.3 px) doubled, one
    pixel of the tracked image being two of the full one."""
    tex = texture(1)
    tr = FeatureTracker(CAM, FrontendConfig(downscale=0.5))
    shifts = [(0.0, 0.0), (2.6, -1.4), (6.2, -2.4), (8.0, 1.2)]
    obs = [tr.process(view(tex, dx, dy), 1_000 + 50_000_000 * k) for k, (dx, dy) in enumerate(shifts)]
    first = obs[0]
    assert len(first) == 150
    assert first.uv_raw[:, 0].max() > 0.75 * W and first.uv_raw[:, 1].max() > 0.75 * H     # full-size coordinates
    for k in range(1, len(shifts)):
        common, i0, ik = np.intersect1d(first.feature_ids, obs[k].feature_ids, return_indices=True)
        assert len(common) >= 120, k
        err = np.linalg.norm(obs[k].uv_raw[ik] - first.uv_raw[i0] + np.array(shifts[k]), axis=1)
        assert np.median(err) < 0.1 and err.max() < 0.6, (k, np.median(err), err.max())
    np.testing.assert_allclose(obs[-1].xy_norm, CAM.undistort(obs[-1].uv_raw))   # the full-resolution camera


def test_min_distance_is_in_full_resolution_pixels():
    tex = texture(2)
    ob = FeatureTracker(CAM, FrontendConfig(downscale=0.5, min_distance_px=60.0)).process(view(tex, 0, 0), 1)
    d = np.linalg.norm(ob.uv_raw[:, None] - ob.uv_raw[None], axis=2) + 1e9 * np.eye(len(ob))
    # OpenCV's minDistance on the half image is 30 px there, 60 px here; 2 px: rounding of corners
    assert d.min() >= 60.0 - 2.0


def test_gyro_prediction_in_tracked_coordinates():
    cam = RadTanCamera(fx=900.0, fy=900.0, cx=639.5, cy=359.5, width=W, height=H, k1=-0.2, k2=0.05, p1=0.0, p2=0.0)
    tr = FeatureTracker(cam, FrontendConfig(downscale=0.5))
    tr.process(view(texture(3), 0, 0), 1)
    np.testing.assert_allclose(tr.predict(np.eye(3)), tr.pts, atol=1e-4)          # identity: no motion
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.0, 0.01, 0.0]).as_matrix()       # yaw 10 mrad: ~9 px at full resolution
    d = tr._to_full(tr.predict(R)) - tr._to_full(tr.pts)
    assert 7.0 < np.median(np.abs(d[:, 0])) < 11.0


def test_downscale_one_is_the_plain_tracker():
    tex = texture(4)
    a = FeatureTracker(CAM, FrontendConfig())
    b = FeatureTracker(CAM, FrontendConfig(downscale=1.0))
    for k, (dx, dy) in enumerate([(0, 0), (1.5, 0.5)]):
        oa, ob = a.process(view(tex, dx, dy), k + 1), b.process(view(tex, dx, dy), k + 1)
        np.testing.assert_array_equal(oa.uv_raw, ob.uv_raw)


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5])
def test_downscale_out_of_range(bad):
    with pytest.raises(ConfigError, match="FrontendConfig.downscale"):
        FrontendConfig(downscale=bad)


def test_config_file_key(tmp_path):
    from gtsam_rsvio.datasets.config import load_config

    p = tmp_path / "c.yaml"
    p.write_text("dataset:\n  format: euroc\nfrontend:\n  downscale: 0.5\n  max_features: 100\n")
    assert load_config(p).frontend == dataclasses.replace(FrontendConfig(), downscale=0.5, max_features=100)
