"""Image mode: rows rendered at their own times (a vertical edge bends under yaw), blur, texture."""

from __future__ import annotations

import numpy as np
import pytest

from gtsam_rsvio.camera.models import PinholeCamera
from gtsam_rsvio.simulation import config_from_dict, simulate
from gtsam_rsvio.simulation.config import _R_B_C_NOMINAL
from gtsam_rsvio.simulation.render import pixel_bearings, render_frame
from gtsam_rsvio.simulation.scene import make_room
from gtsam_rsvio.trajectory.spline import SplitSpline

FX = 450.0
CAM = PinholeCamera(FX, FX, 319.5, 239.5, 640, 480)
T_B_C = np.eye(4)
T_B_C[:3, :3] = _R_B_C_NOMINAL          # camera z = body x, camera x = -body y
WALL_X_M = 4.0                          # the +x wall of the default room
TEXEL_M = 0.005


def _edge_room():
    """Texture: a linear ramp 50 -> 200 over 8 texels centred at column -0.5 (y = -2.5 mm on the
    +x wall; bilinear sampling makes the wall's brightness exactly linear across it), dark for
    y < 0, bright for y > 0: a straight vertical edge in the world."""
    S = 2048
    c = np.arange(S)
    c_signed = np.where(c < S // 2, c, c - S)
    col = 125.0 + 75.0 * np.clip((c_signed + 0.5) / 4.0, -1.0, 1.0)
    tex = np.tile(col.astype(np.float32), (S, 1))
    return make_room(texel_m=TEXEL_M, texture=tex)


def _yaw_spline(omega_rad_s, t_c_s):
    """Pure yaw about world z at a constant rate through yaw 0 at t_c, from p = (0, 0, 1.5) m. Control
    points are samples of the linear yaw, which the cumulative B-spline reproduces exactly."""
    dt, n = 0.01, 60
    t_cp = -0.1 + (np.arange(n) - 1) * dt
    yaw = omega_rad_s * (t_cp - t_c_s)
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw), 1
    return SplitSpline(dt, -0.1, R, np.tile([0.0, 0.0, 1.5], (n, 1)))


def _edge_columns(img, rows, level=125.0):
    """Sub-pixel column where each row crosses ``level`` (linear interpolation, near the centre)."""
    out = []
    for v in rows:
        r = img[v, 200:440].astype(float)
        j = np.nonzero(np.sign(r[:-1] - level) != np.sign(r[1:] - level))[0]
        assert len(j) == 1, f"row {v}: {len(j)} crossings"
        j = j[0]
        out.append(200 + j + (level - r[j]) / (r[j + 1] - r[j]))
    return np.array(out)


@pytest.mark.parametrize("line_delay_s", [69.44e-6, 29.47e-6])
def test_vertical_edge_bends_under_yaw_by_the_line_delay(line_delay_s):
    """Under yaw rate omega a world-vertical edge at the image centre moves at du/dt = f_x omega
    (1 + x^2) (x its normalized coordinate, ~5e-3 here); row v is exposed ld * v later, so the
    edge's column in the image drifts by du/dv = f_x omega ld per row: 0.094 px/row for 3 rad/s and
    69.44 us (30 px over the 320 rows used). Exact prediction per row:
    ``u(v) = c_x - f_x tan(atan2(y_e, 4 m) - omega (t_f + v ld - t_c))``."""
    omega, t_c = 3.0, 0.2
    t_f = t_c - 239.5 * line_delay_s                     # row 239.5 sees yaw 0
    spline = _yaw_spline(omega, t_c)
    img = render_frame(_edge_room(), pixel_bearings(CAM), spline, T_B_C, t_f, line_delay_s)
    rows = np.arange(80, 400)                            # rows where the ray hits the wall
    u = _edge_columns(img, rows)
    slope = np.polyfit(rows, u, 1)[0]
    predicted = FX * omega * line_delay_s
    assert slope == pytest.approx(predicted, rel=0.002)   # measured 0.02 %
    y_e = -0.5 * TEXEL_M
    u_pred = CAM.cx - FX * np.tan(np.arctan2(y_e, WALL_X_M) - omega * (t_f + rows * line_delay_s - t_c))
    np.testing.assert_allclose(u, u_pred, atol=1e-3)     # measured 2e-5 px
    # the same motion with a global shutter: a straight edge
    img_gs = render_frame(_edge_room(), pixel_bearings(CAM), spline, T_B_C, t_c, 0.0)
    slope_gs = np.polyfit(rows, _edge_columns(img_gs, rows), 1)[0]
    assert abs(slope_gs) < 1e-3 * predicted / 0.094


@pytest.fixture(scope="module")
def fast_images():
    cfg = config_from_dict({"profile": "fast-1", "duration_s": 4.0, "mode": "images", "images": {"texture_px": 1024}})
    return simulate(cfg)


def test_frames_have_trackable_texture(fast_images):
    import cv2

    img = fast_images.render(60)
    assert img.dtype == np.uint8 and img.shape == (480, 640)
    assert img.std() > 25
    corners = cv2.goodFeaturesToTrack(img, 300, 0.01, 25)
    assert corners is not None and len(corners) >= 150
    # KLT follows them into the next frame (the front end can run on these pixels)
    nxt = fast_images.render(61)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(img, nxt, corners, None, winSize=(21, 21), maxLevel=3)
    assert st.sum() > 0.7 * len(corners)


def test_images_are_reproducible(fast_images):
    a = fast_images.render(40)
    b = fast_images.render(40)
    assert np.array_equal(a, b)
    other = simulate(config_from_dict({"profile": "fast-1", "duration_s": 4.0, "mode": "images", "seed": 1,
                                     "images": {"texture_px": 1024}}))
    assert not np.array_equal(a, other.render(40))


def test_exposure_blur_smooths_the_image(fast_images):
    blurred = simulate(config_from_dict({"profile": "fast-1", "duration_s": 4.0, "mode": "images",
                                         "images": {"image_noise_grey": 0.0, "texture_px": 1024},
                                         "effects": {"exposure_blur": 0.01}}))
    sharp = simulate(config_from_dict({"profile": "fast-1", "duration_s": 4.0, "mode": "images",
                                       "images": {"image_noise_grey": 0.0, "texture_px": 1024}}))
    k = 60
    kb = int(np.searchsorted(blurred.frame_t_cam_ns, sharp.frame_t_cam_ns[k]))   # same stamp
    assert blurred.frame_t_cam_ns[kb] == sharp.frame_t_cam_ns[k]
    a, b = sharp.render(k).astype(float), blurred.render(kb).astype(float)

    def sharpness(img):
        import cv2

        return cv2.Laplacian(img.astype(np.float32), cv2.CV_32F).var()

    # 10 ms at ~2 rad/s smears by ~10 px: the Laplacian energy drops (measured to 0.22), the mean
    # brightness does not (the average of the sub-sample images)
    assert sharpness(b) < 0.4 * sharpness(a)
    assert abs(a.mean() - b.mean()) < 1.0
    assert blurred.truth["exposure_s"] == 0.01


def test_image_noise_level(fast_images):
    """uint8 frame minus the noise-free render: std = sqrt(sigma^2 + 1/12) (noise plus rounding)."""
    from gtsam_rsvio.simulation.render import pixel_bearings as pb

    r = fast_images
    k = 50
    clean = render_frame(r._room(), pb(r.camera_true), r.spline, r.T_B_C, r.frame_time_imu_s(k), r.line_delay_true_s)
    diff = r.render(k).astype(float) - clean
    inside = (clean > 10) & (clean < 245)                    # away from clipping
    sigma = r.config.images.image_noise_grey
    assert abs(diff[inside].mean()) < 0.02
    assert diff[inside].std() == pytest.approx(np.sqrt(sigma ** 2 + 1 / 12), rel=0.02)


def test_klt_flow_in_images_matches_the_feature_geometry():
    """The two modes share one geometry: KLT on rendered frames k -> k+1 moves each corner where
    the rolling-shutter projection of its wall point (ray-cast from frame k's row time) lands in
    frame k+1 (the feature-mode solver). Measured (medium-1, ~20 px flow): median 0.10 px, 90 %
    0.25 px - KLT's own accuracy at this flow (a global-shutter render gives the same); the
    global-shutter prediction misses the same tracks by 2.9 px median."""
    import cv2

    from gtsam_rsvio.simulation.features import project_rs
    from gtsam_rsvio.simulation.scene import ray_box_distance

    res = simulate(config_from_dict({"profile": "medium-1", "duration_s": 6.0, "mode": "images",
                                     "images": {"image_noise_grey": 0.0, "texture_px": 1024}}))
    k = 100
    a, b = res.render(k), res.render(k + 1)
    pts = cv2.goodFeaturesToTrack(a, 200, 0.01, 20, blockSize=7)[:, 0, :].astype(np.float64)
    tracked, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts.astype(np.float32), None, winSize=(21, 21), maxLevel=3,
                                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-3))
    ok = st[:, 0] == 1
    pts, tracked = pts[ok], tracked[ok].astype(np.float64)
    ev = res.spline.evaluate(res.frame_time_imu_s(k) + pts[:, 1] * res.line_delay_true_s)
    R_W_C = ev.R_W_B @ res.T_B_C[:3, :3]
    o = ev.p_W_B + ev.R_W_B @ res.T_B_C[:3, 3]
    xy = res.camera_true.undistort(pts)
    d = np.einsum("nij,nj->ni", R_W_C, np.column_stack([xy, np.ones(len(xy))]))
    L = o + ray_box_distance(o, d, res._room().lo_m, res._room().hi_m)[:, None] * d
    uv, _, _, good = project_rs(res.spline, res.camera_true, res.T_B_C, L, res.frame_time_imu_s(k + 1),
                                res.line_delay_true_s)
    err = np.linalg.norm(uv[good] - tracked[good], axis=1)
    flow = np.linalg.norm(uv[good] - pts[good], axis=1)
    assert len(err) > 100 and np.median(flow) > 3.0               # the scene really moved
    assert np.median(err) < 0.2 and np.percentile(err, 90) < 0.5
    uv_gs, _, _, _ = project_rs(res.spline, res.camera_true, res.T_B_C, L, res.frame_time_imu_s(k + 1), 0.0)
    assert np.median(np.linalg.norm(uv_gs[good] - tracked[good], axis=1)) > 5 * np.median(err)
