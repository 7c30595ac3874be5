"""The gap map (estimator/gap_map.py): its rolling-shutter residual's Jacobians, a frame posed at
its first row under constant velocity, its body rate from its own readout, and a map grown and
adjusted through a second of frames.

Data: noise-free rolling-shutter projections of random points (seed 3) seen by a body moving
with a constant world velocity and a constant body rate, which is exactly the gap map's motion
model; each observation's row is solved as a fixed point of its own exposure time (to 1e-12 px).
Tolerances: the Jacobians through ``numdiff`` (central differences, its 1e-6 bounds); poses
recovered from exact data to 1e-6 m / 1e-6 rad (the solver's tolerance is ~1e-8 relative on
residuals of ~1e-3 normalized units, far below that); with the rolling shutter ignored the same
frame is posed ~v * (mean row time) = 1 m/s x 240 rows x 30 us = 7 mm off, so the 3 mm bar shows
the model is what makes the difference.
"""

from __future__ import annotations

import numpy as np
import pytest
from numdiff import assert_jacobian, numerical_jacobian, rot_retract

from gtsam_rsvio.estimator.gap_map import GapMap, _exp_rows, residuals_and_jacobians
from gtsam_rsvio.estimator.landmarks import TriangulationConfig
from gtsam_rsvio.sensors import FrameObservations
from gtsam_rsvio.trajectory.so3 import exp_np, log_np

F_PX, CX, CY, H_PX = 460.0, 320.0, 240.0, 480
TD_S = 30e-6
V_W = np.array([1.0, 0.2, 0.1])            # m/s, world
W_B = np.array([0.1, 0.4, -0.2])           # rad/s, body
T_B_C = np.eye(4)
T_B_C[:3, :3] = exp_np(np.array([0.05, -0.03, 0.02]))
T_B_C[:3, 3] = [0.02, -0.01, 0.03]


def body_at(t_s):
    """The body pose at ``t_s`` (constant world velocity, constant body rate from the origin)."""
    return exp_np(W_B * t_s), V_W * t_s


def observe(P_W: np.ndarray, t_s: float, ids: np.ndarray, t_ns: int) -> FrameObservations:
    """Rolling-shutter observations of ``P_W`` by the frame whose first row is at ``t_s``."""
    v_row = np.full(len(P_W), H_PX / 2.0)
    for _ in range(30):
        R_B = _exp_rows(np.outer(t_s + v_row * TD_S, W_B))
        p_B = (t_s + v_row * TD_S)[:, None] * V_W
        R_C = R_B @ T_B_C[:3, :3]
        p_C = np.einsum("nji,nj->ni", R_C, P_W - p_B - R_B @ T_B_C[:3, 3])
        xy = p_C[:, :2] / p_C[:, 2:3]
        v_new = F_PX * xy[:, 1] + CY
        if np.abs(v_new - v_row).max() < 1e-12:
            break
        v_row = v_new
    ok = (p_C[:, 2] > 0.5) & (np.abs(F_PX * xy[:, 0]) < CX) & (v_row >= 0) & (v_row < H_PX)
    uv = np.stack([F_PX * xy[:, 0] + CX, v_row], axis=1)
    return FrameObservations(t_ns, ids[ok], uv[ok], xy[ok])


def points(rng, n):
    """Points 3-8 m in front of the camera at the origin, spread over its view."""
    z = rng.uniform(3.0, 8.0, n)
    xy = rng.uniform(-0.6, 0.6, (n, 2))
    p_C = np.column_stack([xy * z[:, None], z])
    return p_C @ T_B_C[:3, :3].T + T_B_C[:3, 3]


def test_residual_jacobians_match_numerical_derivatives_through_retract():
    rng = np.random.default_rng(1)
    R, p = exp_np(rng.normal(size=3)), rng.normal(size=3)
    v, w, s = rng.normal(size=3), rng.normal(size=3), 0.012
    E = exp_np(w * s)[None]
    R_C = R @ E[0] @ T_B_C[:3, :3]
    P = R @ E[0] @ T_B_C[:3, 3] + p + v * s + R_C @ np.array([0.3, -0.2, 4.0])   # 4 m in front

    def r(R_, p_, P_):
        return residuals_and_jacobians(R_[None], p_[None], v[None], E, np.array([s]), P_[None], np.zeros((1, 2)),
                                       T_B_C, False)[0]

    _, d_th, d_p, d_P = residuals_and_jacobians(R[None], p[None], v[None], E, np.array([s]), P[None],
                                                np.zeros((1, 2)), T_B_C)
    assert_jacobian(d_th[0], numerical_jacobian(lambda x: r(x, p, P), R, rot_retract, 3), "d_r_d_theta")
    assert_jacobian(d_p[0], numerical_jacobian(lambda x: r(R, x, P), p, lambda a, d: a + d, 3), "d_r_d_p")
    assert_jacobian(d_P[0], numerical_jacobian(lambda x: r(R, p, x), P, lambda a, d: a + d, 3), "d_r_d_P")


@pytest.mark.parametrize("line_delay_s, bound_m, rs_model", [(TD_S, 1e-6, True), (0.0, 3e-3, False)])
def test_a_frame_is_posed_at_its_first_row_under_constant_velocity(line_delay_s, bound_m, rs_model):
    rng = np.random.default_rng(3)
    P = points(rng, 80)
    t_s = 0.5
    obs = observe(P, t_s, np.arange(80), 1)
    gm = GapMap(dict(enumerate(P)), T_B_C, TriangulationConfig(), line_delay_s=line_delay_s,
                v_W_B=V_W, omega_B=W_B)
    R, p = gm.track(obs, t_s)
    R_t, p_t = body_at(t_s)
    err_m = np.linalg.norm(p - p_t)
    if rs_model:
        assert err_m < bound_m and np.linalg.norm(log_np(R_t.T @ R)) < 1e-6
    else:
        assert err_m > bound_m      # the readout ignored: the pose sits near the mean row's time


def test_the_map_grows_and_its_frames_stay_on_the_truth():
    """A second at 20 Hz; the map starts with 120 of the points the first frame sees, the others
    enter by triangulation (6 rays) and the adjustment keeps every pose on the truth."""
    rng = np.random.default_rng(3)
    P = np.concatenate([points(rng, 120), points(rng, 200) + V_W * 0.6])   # the second set ahead
    first = observe(P, 0.0, np.arange(len(P)), 0)
    gm = GapMap({int(i): P[i] for i in first.feature_ids if i < 120}, T_B_C, TriangulationConfig(), line_delay_s=TD_S,
                v_W_B=V_W, omega_B=W_B)
    n0 = len(gm.points_W)
    for k in range(21):
        t_s = 0.05 * k
        assert gm.track(observe(P, t_s, np.arange(len(P)), k), t_s) is not None
    gm.adjust()
    assert len(gm.points_W) > n0 + 50
    for f in gm.frames:
        R_t, p_t = body_at(f.t_s)
        assert np.linalg.norm(f.p_W_B - p_t) < 1e-4 and np.linalg.norm(log_np(R_t.T @ f.R_W_B)) < 1e-4
    R, p, v = gm.frame_state(gm.frames[-1].t_ns)
    np.testing.assert_allclose(v, V_W, atol=1e-3)


def test_the_body_rate_comes_from_the_frames_own_readout():
    """Started from a zero rate, the refinement finds the true one from the rows alone (exact
    data: to 1e-4 rad/s, the solver's tolerance through a 14 ms lever), and the pose with it."""
    rng = np.random.default_rng(4)
    P = points(rng, 80)
    gm = GapMap(dict(enumerate(P)), T_B_C, TriangulationConfig(), line_delay_s=TD_S, v_W_B=V_W,
                omega_B=np.zeros(3))
    R, p = gm.track(observe(P, 0.5, np.arange(80), 1), 0.5)
    np.testing.assert_allclose(gm.frames[0].omega_B, W_B, atol=1e-4)
    R_t, p_t = body_at(0.5)
    assert np.linalg.norm(p - p_t) < 1e-6 and np.linalg.norm(log_np(R_t.T @ R)) < 1e-6
