"""Keyframe parallax thresholds are angles (issue 14, item 7): the estimator's and the
initializer's keyframe decisions depend on the normalized-plane parallax only, so the same motion
gives the same keyframes on a 460 px and a 906 px camera; the ``_px`` config keys are pixels at
the 460 px reference focal length (VINS-Mono's FOCAL_LENGTH), ``_rad`` keys give the angle."""

from __future__ import annotations

import numpy as np
import pytest

from gtsam_rsvio.camera.models import PinholeCamera
from gtsam_rsvio.datasets.sequence import CameraCalibration, FrameObservations
from gtsam_rsvio.estimator.initialization.config import InitConfig
from gtsam_rsvio.estimator.initialization.initializer import Initializer
from gtsam_rsvio.estimator.keyframes import REFERENCE_FOCAL_PX, KeyframeConfig, second_newest_is_keyframe
from gtsam_rsvio.estimator.runner import estimator_config_from_dict


def _frame(t, xy, cam):
    xy = np.asarray(xy, float)
    return FrameObservations(t, np.arange(len(xy), dtype=np.int64),
                             np.column_stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy]), xy)


def _cam(f):
    return PinholeCamera(fx=f, fy=f, cx=640.0, cy=360.0, width=1280, height=720)


@pytest.mark.parametrize("shift_rad, keyframe", [(0.95 * 10 / 460, False), (1.05 * 10 / 460, True)])
def test_estimator_keyframe_is_the_same_on_any_focal_length(shift_rad, keyframe):
    base = np.random.default_rng(0).uniform(-0.3, 0.3, (40, 2))
    cfg = KeyframeConfig()                                     # 10 px at 460 px: 0.0217 rad
    for f in (460.0, 906.0):
        cam = _cam(f)
        frames = [_frame(0, base, cam), _frame(1, base + [shift_rad, 0.0], cam), _frame(2, base, cam)]
        # in the 906 px camera's own pixels the parallax is ~20 px, yet the decision is the 460 px one
        px = np.linalg.norm(frames[1].uv_raw - frames[0].uv_raw, axis=1).mean()
        assert px == pytest.approx(shift_rad * f)
        assert second_newest_is_keyframe(frames, cfg) is keyframe, f


def test_angle_key_overrides_and_pixel_key_keeps_its_meaning():
    assert KeyframeConfig().min_parallax_norm() == 10.0 / REFERENCE_FOCAL_PX
    assert KeyframeConfig(min_parallax_px=20.0).min_parallax_norm() == 20.0 / 460.0
    assert KeyframeConfig(min_parallax_rad=0.01).min_parallax_norm() == 0.01
    cfg = estimator_config_from_dict({"keyframe_parallax_px": 12.0})
    assert cfg.keyframe.min_parallax_norm() == 12.0 / 460.0
    cfg = estimator_config_from_dict({"keyframe_parallax_rad": 0.03})
    assert cfg.keyframe.min_parallax_norm() == 0.03
    assert InitConfig().keyframe_parallax_norm() == 15.0 / 460.0
    assert InitConfig(keyframe_parallax_rad=0.02).keyframe_parallax_norm() == 0.02


def test_initializer_window_is_the_same_on_any_focal_length():
    """Frames alternate small (0.5x threshold) and large (1.5x) steps of the same bearings: the
    small ones are dropped from the initializer's window on both cameras."""
    base = np.random.default_rng(1).uniform(-0.3, 0.3, (60, 2))
    thr = InitConfig().keyframe_parallax_norm()
    steps = np.cumsum([0.0, 1.5, 0.5, 1.5, 0.5, 1.5, 0.5]) * thr
    kept = {}
    for f in (460.0, 906.0):
        cam = _cam(f)
        init = Initializer(CameraCalibration(camera=cam, T_B_C=np.eye(4), rate_hz=20.0))
        for k, s in enumerate(steps):
            init.add_frame(_frame(1000 + k, base + [s, 0.0], cam))
        kept[f] = [fr.t_ns for fr in init.frames]
    assert kept[460.0] == kept[906.0]
    assert len(kept[460.0]) < len(steps)                      # something was dropped
