"""Camera models against OpenCV and gtsam, and their analytic Jacobians."""

import cv2
import numpy as np
import pytest

from gtsam_rsvio.camera import EquidistantCamera, PinholeCamera, RadTanCamera, make_camera
from gtsam_rsvio.errors import ConfigError
from numdiff import assert_jacobian, numerical_jacobian

EUROC = RadTanCamera(458.654, 457.296, 367.215, 248.375, 752, 480,
                     k1=-0.28340811, k2=0.07395907, p1=0.00019359, p2=1.76187114e-05)
TUM_RS = EquidistantCamera(739.1654756101043, 739.1438452683457, 625.826167006398, 517.3370973594253,
                           1280, 1024, k1=0.019327620961435945, k2=0.006784242994724914,
                           k3=-0.008658628531456217, k4=0.0051893686731546585)
CAMERAS = [EUROC, TUM_RS, PinholeCamera(500.0, 501.0, 320.0, 240.0, 640, 480)]


def _points(cam, n=200, seed=0):
    """Normalized points whose pixels cover the image (corners included)."""
    rng = np.random.default_rng(seed)
    uv = np.stack([rng.uniform(0, cam.width - 1, n), rng.uniform(0, cam.height - 1, n)], 1)
    uv = np.vstack([uv, [[0, 0], [cam.width - 1, cam.height - 1]]])
    return cam.undistort(uv), uv


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_undistort_inverts_distort_over_the_image(cam):
    xy, uv = _points(cam)
    assert np.isfinite(xy).all()
    # Newton stops at 1e-10 px; 1e-8 px leaves room for the final evaluation's rounding
    np.testing.assert_allclose(cam.distort(xy), uv, atol=1e-8)


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_distort_matches_opencv_and_gtsam(cam):
    xy, _ = _points(cam, seed=1)
    pts = np.hstack([xy, np.ones((len(xy), 1))]).reshape(-1, 1, 3)
    if isinstance(cam, EquidistantCamera):
        ref, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.opencv_distortion())
    else:
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.opencv_distortion())
    # OpenCV works in double; 1e-9 px allows for its different operation order
    np.testing.assert_allclose(cam.distort(xy), ref.reshape(-1, 2), atol=1e-9)
    cal = cam.to_gtsam()
    g = np.array([cal.uncalibrate(p) for p in xy])
    np.testing.assert_allclose(cam.distort(xy), g, atol=1e-9)


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_distort_jacobian(cam):
    xy, _ = _points(cam, n=20, seed=2)
    xy = np.vstack([xy, [[0.0, 0.0], [1e-12, -1e-12]]])
    J = cam.distort_jacobian(xy)
    for n in range(len(xy)):
        num = numerical_jacobian(lambda p: cam.distort(p[None])[0], xy[n], lambda x, d: x + d, 2)
        # pixels are O(1e3): a 1e-6 relative bound
        assert_jacobian(J[n], num, f"{cam.name} point {n}", atol=1e-4)


def test_make_camera_from_dataset_fields():
    cam = make_camera("radial-tangential", [458.654, 457.296, 367.215, 248.375],
                      [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05], 752, 480)
    assert cam == EUROC
    assert isinstance(make_camera("pinhole", [1, 1, 0, 0], [0, 0, 0, 0], 10, 10), PinholeCamera)
    assert isinstance(make_camera("KANNALA_BRANDT", [1, 1, 0, 0], [0.1, 0, 0, 0], 10, 10), EquidistantCamera)
    with pytest.raises(ConfigError, match="unknown camera model"):
        make_camera("orthographic", [1, 1, 0, 0], [], 10, 10)
    with pytest.raises(ConfigError, match="4 coefficients"):
        make_camera("equidistant", [1, 1, 0, 0], [0.1], 10, 10)


def test_project_rejects_points_behind_camera():
    uv = EUROC.project(np.array([[0.1, 0.2, 1.0], [0.1, 0.2, -1.0]]))
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1]).all()


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.name)
def test_undistort_matches_opencv_and_gtsam(cam):
    """The inverse direction: OpenCV's iterative undistortion (run to convergence) agrees to
    1e-12; gtsam's calibrate() stops at its own 1e-5 tolerance, so it agrees to 1e-6 on the
    normalized plane and ours reprojects at least as well as gtsam's."""
    _, uv = _points(cam, seed=3)
    xy = cam.undistort(uv)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    src = uv.reshape(-1, 1, 2)
    if isinstance(cam, EquidistantCamera):
        ref = cv2.fisheye.undistortPoints(src, cam.K, cam.opencv_distortion(), criteria=crit)
    else:
        ref = cv2.undistortPoints(src, cam.K, cam.opencv_distortion(), None, None, criteria=crit)
    np.testing.assert_allclose(xy, ref.reshape(-1, 2), atol=1e-12)
    cal = cam.to_gtsam()
    g = np.array([cal.calibrate(p) for p in uv])
    np.testing.assert_allclose(xy, g, atol=1e-6)
    err_ours = np.abs(cam.distort(xy) - uv).max()
    err_gtsam = np.abs(np.array([cal.uncalibrate(p) for p in g]) - uv).max()
    assert err_ours <= max(err_gtsam, 1e-9)


@pytest.mark.parametrize("intr, dist, wh, match", [
    ([1, 1, 0], [], (10, 10), "4 intrinsics"),
    ([0, 1, 0, 0], [], (10, 10), "focal lengths"),
    ([1, -1, 0, 0], [], (10, 10), "focal lengths"),
    ([1, 1, float("nan"), 0], [], (10, 10), "finite"),
    ([1, 1, 0, 0], [0.1, float("inf"), 0, 0], (10, 10), "finite"),
    ([1, 1, 0, 0], [], (0, 10), "width x height"),
    ([1, 1, 0, 0], ["a", 0, 0, 0], (10, 10), "not a number"),
])
def test_make_camera_rejects_bad_values(intr, dist, wh, match):
    with pytest.raises(ConfigError, match=match):
        make_camera("radtan" if dist else "pinhole", intr, dist, *wh)
