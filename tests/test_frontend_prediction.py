"""Gyro-aided KLT: the rotation from gyro samples, and tracking through a fast rotation."""

from __future__ import annotations

import cv2
import numpy as np

from gtsam_rsvio.datasets.sequence import ImuSamples
from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig
from gtsam_rsvio.frontend.prediction import _exp, gyro_rotation
from test_frontend import CAM, H, W, texture


def test_gyro_rotation_constant_rate_and_clipping():
    w = np.array([0.3, -1.2, 2.0])
    t = np.arange(0, 200) * 5_000_000                          # 200 Hz
    imu = ImuSamples(t, np.tile(w, (200, 1)), np.zeros((200, 3)))
    t0, t1 = 12_345_678, 62_345_678                            # 50 ms, not on the sample grid
    R = gyro_rotation(imu, t0, t1)
    np.testing.assert_allclose(R, _exp(w * 0.05), atol=1e-12)
    R_B_C = _exp(np.array([0.1, 0.2, -0.3]))
    np.testing.assert_allclose(gyro_rotation(imu, t0, t1, R_B_C), R_B_C.T @ _exp(w * 0.05) @ R_B_C, atol=1e-12)
    np.testing.assert_allclose(gyro_rotation(imu, t0, t1, bias_gyro_rad_s=w), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(gyro_rotation(imu, t0, t0), np.eye(3))


def _rotated_view(tex, R_C0_C1):
    """Image of the same far texture seen by a camera rotated by R_C0_C1: x1 ~ K R^T K^-1 x0."""
    K = CAM.K
    Hm = K @ R_C0_C1.T @ np.linalg.inv(K)
    return cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT), Hm


def test_prediction_keeps_tracks_through_a_fast_rotation():
    tex = texture(7)[:H, :W]
    R = _exp(np.array([0.03, 0.26, 0.05]))                     # ~105 px of flow at f = 400 px
    img1, Hm = _rotated_view(tex, R)
    results = {}
    for name, R_pred in (("plain", None), ("gyro", R)):
        tr = FeatureTracker(CAM, FrontendConfig())
        ob0 = tr.process(tex, 0)
        ob1 = tr.process(img1, 1, R_pred)
        keep = np.isin(ob0.feature_ids, ob1.feature_ids)
        p = np.column_stack([ob0.uv_raw[keep], np.ones(keep.sum())]) @ Hm.T
        truth = p[:, :2] / p[:, 2:]
        i1 = np.searchsorted(ob1.feature_ids, ob0.feature_ids[keep])
        err = np.linalg.norm(ob1.uv_raw[i1] - truth, axis=1)
        visible = np.all((truth > 25) & (truth < [W - 25, H - 25]), axis=1).sum()
        results[name] = (keep.sum(), err, visible)
    n_gyro, err_gyro, vis = results["gyro"]
    # the warp also foreshortens the patches (15 deg): translation-only KLT is biased by ~0.2 px
    assert n_gyro >= 0.85 * vis and np.median(err_gyro) < 0.5 and err_gyro.max() < 2.0, (n_gyro, vis, err_gyro.max())
    assert results["plain"][0] < 0.5 * n_gyro                  # without the prediction most are lost
