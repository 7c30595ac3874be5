"""CtrlVio's parts alone: the landmark map, the window's IMU factors and the health checks
(issue 18: each part read and tested without running the estimator)."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.estimator.config import EstimatorConfig
from gtsam_rsvio.estimator.frames import WindowFrame
from gtsam_rsvio.estimator.health import HealthMonitor
from gtsam_rsvio.estimator.imu_window import WindowImu
from gtsam_rsvio.estimator.landmark_map import CHI2_2DOF_99, LandmarkMap
from gtsam_rsvio.estimator.landmarks import TriangulationConfig
from gtsam_rsvio.estimator.window import FactorWindow
from gtsam_rsvio.errors import EstimationError
from gtsam_rsvio.factors.synthetic import default_extrinsic, wavy_spline
from gtsam_rsvio.keys import inv_depth_key
from gtsam_rsvio.sensors import FrameObservations, ImuNoise

HEIGHT_PX = 480


class RecordingBatch:
    """The part of the visual batch the landmark map talks to: tracks set and removed."""

    def __init__(self):
        self.tracks = {}

    def set_track(self, key, track):
        self.tracks[key] = track

    def remove(self, key):
        self.tracks.pop(key, None)


class WindowDouble:
    """A window as the landmark map sees it: values, a batch and the per-observation chi-square."""

    def __init__(self, chi2=None):
        self.values = gtsam.Values()
        self.batch = RecordingBatch()
        self.chi2 = chi2 or {}

    def observation_chi2(self):
        return self.chi2


def _frame(fid, t_s, ids, xy, rows):
    ids = np.asarray(ids, dtype=np.int64)
    uv = np.column_stack([np.full(len(ids), 100.0), np.asarray(rows, dtype=float)])
    obs = FrameObservations(int(t_s * 1e9), ids, uv, np.asarray(xy, dtype=float))
    return WindowFrame(fid, obs.t_ns, t_s, obs)


def _extrinsic():
    R_BC, p_BC = default_extrinsic()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_BC, p_BC
    return T


# ---- landmark map --------------------------------------------------------------------------

def test_observations_outside_the_image_or_not_finite_are_skipped_and_counted():
    m = LandmarkMap(np.eye(4), HEIGHT_PX, TriangulationConfig())
    w = WindowDouble()
    xy = [[0.0, 0.0], [np.nan, 0.1], [0.1, 0.1], [0.2, 0.2]]
    m.add_observations(w, _frame(0, 0.0, [1, 2, 3, 4], xy, [10.0, 20.0, HEIGHT_PX - 0.5, -1.0]), build=False)
    assert set(m.landmarks) == {1} and m.skipped_observations == 3   # NaN, row > H-1, row < 0
    m.blacklist.add(5)
    m.add_observations(w, _frame(1, 0.05, [1, 5], [[0.0, 0.01], [0.0, 0.0]], [11.0, 12.0]), build=False)
    assert set(m.landmarks) == {1} and sorted(m.landmarks[1].obs) == [0, 1]


def test_a_landmark_in_the_graph_follows_its_observations():
    m = LandmarkMap(np.eye(4), HEIGHT_PX, TriangulationConfig())
    w = WindowDouble()
    for fid in range(3):
        m.add_observations(w, _frame(fid, 0.05 * fid, [7], [[0.01 * fid, 0.0]], [50.0 + fid]), build=True)
    lm = m.landmarks[7]
    m.enter(w, lm, 0.25)
    key = inv_depth_key(7)
    assert w.values.atDouble(key) == 0.25 and list(w.batch.tracks[key].t_frame_s) == [0.05, 0.1]
    m.add_observations(w, _frame(3, 0.15, [7], [[0.03, 0.0]], [53.0]), build=True)
    assert len(w.batch.tracks[key].t_frame_s) == 3
    m.drop_frame(w, 3)                         # a target leaves: the track shrinks
    assert len(w.batch.tracks[key].t_frame_s) == 2 and lm.in_graph
    m.drop_frame(w, 0)                         # its anchor leaves: out of the graph, kept
    assert not lm.in_graph and key not in w.batch.tracks and not w.values.exists(key) and 7 in m.landmarks
    m.drop_frame(w, 1)
    m.drop_frame(w, 2)                         # no observation left: gone
    assert 7 not in m.landmarks


def test_outliers_and_bad_depths_leave_after_a_solve():
    tri = TriangulationConfig()
    m = LandmarkMap(np.eye(4), HEIGHT_PX, tri)
    w = WindowDouble()
    for fid in range(4):
        m.add_observations(w, _frame(fid, 0.05 * fid, [1, 2, 3], [[0.0, 0.0]] * 3, [10.0] * 3), build=False)
    m.enter(w, m.landmarks[1], 0.2)
    m.enter(w, m.landmarks[2], 0.2)
    m.enter(w, m.landmarks[3], 1.5 / tri.min_depth_m)          # nearer than the minimum depth
    # landmark 1: its second target fails the test (just above the 99 % quantile), the others
    # pass (one exactly at it); landmark 2: every target fails
    w.chi2 = {inv_depth_key(1): np.array([CHI2_2DOF_99, CHI2_2DOF_99 + 1e-6, 0.1]),
              inv_depth_key(2): np.full(3, 100.0)}
    m.reject_outliers(w, w.chi2)
    assert sorted(m.landmarks[1].obs) == [0, 1, 3] and m.landmarks[1].in_graph
    assert len(w.batch.tracks[inv_depth_key(1)].t_frame_s) == 2
    assert not m.landmarks[2].in_graph and sorted(m.landmarks[2].obs) == [0]
    assert not m.landmarks[3].in_graph and not w.values.exists(inv_depth_key(3))


def test_triangulation_on_the_spline_finds_the_true_depth():
    """Noise-free global-shutter observations of known points from three frames of a known
    spline: the inverse depth of each (anchor camera z) to 1e-6 relative (the midpoint
    triangulation is exact on noise-free rays up to float rounding)."""
    spline = wavy_spline(30, 0.05, seed=3)
    T_B_C = _extrinsic()
    rng = np.random.default_rng(4)
    times = [0.3, 0.45, 0.6]
    ev0 = spline.evaluate(times[0])
    R_W_C0, p_W_C0 = ev0.R_W_B[0] @ T_B_C[:3, :3], ev0.R_W_B[0] @ T_B_C[:3, 3] + ev0.p_W_B[0]
    depth = rng.uniform(3.0, 6.0, size=5)
    p_W = (R_W_C0 @ np.column_stack([rng.uniform(-0.3, 0.3, (5, 2)), np.ones(5)]).T * depth).T + p_W_C0
    m = LandmarkMap(T_B_C, HEIGHT_PX, TriangulationConfig())
    w = WindowDouble()
    for fid, t in enumerate(times):
        ev = spline.evaluate(t)
        R_W_C, p_W_C = ev.R_W_B[0] @ T_B_C[:3, :3], ev.R_W_B[0] @ T_B_C[:3, 3] + ev.p_W_B[0]
        p_C = (R_W_C.T @ (p_W - p_W_C).T).T
        m.add_observations(w, _frame(fid, t, np.arange(5), p_C[:, :2] / p_C[:, 2:], [100.0] * 5), build=False)
    m.triangulate_new(w, spline, td_s=0.0, off_s=0.0)
    got = np.array([w.values.atDouble(inv_depth_key(j)) for j in range(5)])
    np.testing.assert_allclose(got, 1.0 / depth, rtol=1e-6)
    pts = m.points_W(w, spline, 0.0, 0.0)
    np.testing.assert_allclose(np.array([pts[j] for j in range(5)]), p_W, atol=1e-6)


@pytest.mark.parametrize("reanchor", [True, False])
def test_a_landmark_anchored_in_the_leaving_keyframe(reanchor):
    spline = wavy_spline(30, 0.05, seed=3)
    m = LandmarkMap(_extrinsic(), HEIGHT_PX, TriangulationConfig())
    w = WindowDouble()
    for fid in range(3):
        m.add_observations(w, _frame(fid, 0.3 + 0.05 * fid, [1, 2], [[0.0, 0.0], [0.1, 0.0]], [100.0, 100.0]),
                           build=False)
    m.enter(w, m.landmarks[1], 0.25)
    m.landmarks[2].obs.pop(0)                  # landmark 2 starts in frame 1: not anchored in 0
    keys, ids = m.leave_with_keyframe(w, spline, 0, reanchor, 0.0, 0.0)
    assert keys == [inv_depth_key(1)]
    assert sorted(m.landmarks[2].obs) == [1, 2]
    if reanchor:
        assert ids == [1] and not m.landmarks[1].in_graph and sorted(m.landmarks[1].obs) == [1, 2]
        # the hint is the world point it had: 4 m along the anchor ray
        ev = spline.evaluate(0.3)
        T = _extrinsic()
        c_W = ev.R_W_B[0] @ T[:3, 3] + ev.p_W_B[0]
        assert np.linalg.norm(m.landmarks[1].p_W_hint - c_W) == pytest.approx(4.0, rel=1e-12)
    else:
        assert ids == [] and 1 not in m.landmarks and 1 in m.blacklist



def _seen(spline, T_B_C, p_W, t_row_s):
    """Normalized coordinates (N,2) of the world points ``p_W`` (N,3) from the camera at the
    row times ``t_row_s`` (N,): one single-time evaluation of ``spline`` each."""
    xy = []
    for p, t in zip(p_W, t_row_s):
        ev = spline.evaluate(t)
        R_W_C, p_W_C = ev.R_W_B[0] @ T_B_C[:3, :3], ev.R_W_B[0] @ T_B_C[:3, 3] + ev.p_W_B[0]
        p_C = R_W_C.T @ (p - p_W_C)
        xy.append(p_C[:2] / p_C[2])
    return np.array(xy)


def _points_ahead(spline, T_B_C, t_s, depth_m):
    """World points at ``depth_m`` (N,) along rays near the optical axis of the camera at ``t_s``."""
    ev = spline.evaluate(t_s)
    R_W_C, p_W_C = ev.R_W_B[0] @ T_B_C[:3, :3], ev.R_W_B[0] @ T_B_C[:3, 3] + ev.p_W_B[0]
    n = len(depth_m)
    rays = np.column_stack([np.linspace(-0.2, 0.2, n), np.full(n, 0.1), np.ones(n)])
    return (R_W_C @ (rays * np.asarray(depth_m)[:, None]).T).T + p_W_C


def _observe(m, w, spline, T_B_C, fid, t_s, ids, p_W, row_px, td_s=0.0, off_s=0.0):
    rows = np.full(len(ids), float(row_px))
    xy = _seen(spline, T_B_C, p_W, t_s + off_s + rows * td_s)
    m.add_observations(w, _frame(fid, t_s, ids, xy, rows), build=False)


def test_a_failed_candidate_is_tried_again_when_it_gains_an_observation():
    """Two frames 2 ms apart see the point with too little parallax (under 0.02 rad): it stays
    out. A third frame 0.3 s later gives it parallax: the next call triangulates it."""
    spline, T_B_C = wavy_spline(30, 0.05, seed=3), _extrinsic()
    p_W = _points_ahead(spline, T_B_C, 0.3, [4.0])
    m, w = LandmarkMap(T_B_C, HEIGHT_PX, TriangulationConfig()), WindowDouble()
    for fid, t in enumerate([0.3, 0.302]):
        _observe(m, w, spline, T_B_C, fid, t, [1], p_W, 100.0)
    m.triangulate_new(w, spline, td_s=0.0, off_s=0.0)
    assert not m.landmarks[1].in_graph and not w.values.exists(inv_depth_key(1))
    _observe(m, w, spline, T_B_C, 2, 0.6, [1], p_W, 100.0)
    m.triangulate_new(w, spline, td_s=0.0, off_s=0.0)
    assert m.landmarks[1].in_graph
    assert w.values.atDouble(inv_depth_key(1)) == pytest.approx(1.0 / 4.0, rel=1e-6)


def test_a_failed_candidate_is_tried_again_when_its_poses_move():
    """The verdict depends on the row poses, which every solve moves: observations that do not
    fit one spline (rejected) fit another (the one they were made on) and the landmark enters
    with no new observation. A cache skipping failed landmarks until they gain an observation
    fails here (it changed the keyframe APE on medium-1: see ``triangulate_new``)."""
    spline, T_B_C = wavy_spline(30, 0.05, seed=3), _extrinsic()
    p_W = _points_ahead(spline, T_B_C, 0.3, [4.0])
    m, w = LandmarkMap(T_B_C, HEIGHT_PX, TriangulationConfig()), WindowDouble()
    for fid, t in enumerate([0.3, 0.6]):
        _observe(m, w, spline, T_B_C, fid, t, [1], p_W, 100.0)
    m.triangulate_new(w, wavy_spline(30, 0.05, seed=5), td_s=0.0, off_s=0.0)
    assert not m.landmarks[1].in_graph
    m.triangulate_new(w, spline, td_s=0.0, off_s=0.0)
    assert m.landmarks[1].in_graph
    assert w.values.atDouble(inv_depth_key(1)) == pytest.approx(1.0 / 4.0, rel=1e-6)


def test_a_hinted_landmark_takes_its_depth_from_its_anchor_row_pose():
    """Re-anchored landmarks with too little parallax (frames 2 ms apart) enter at the camera z of
    their hint at the anchor's row time ``t + off + row * td``, bit for bit the z from a
    single-time evaluation there (the map evaluates all candidates' row times at once); one
    whose hint is behind the camera stays out; a landmark with parallax beside them
    triangulates (so the hinted ones are not first in the batch)."""
    spline, T_B_C = wavy_spline(30, 0.05, seed=3), _extrinsic()
    td_s, off_s, rows = 3e-5, 2e-3, [150.0, 200.0, 400.0]
    p_W = _points_ahead(spline, T_B_C, 0.3, [5.0, 3.0, 6.0])
    m, w = LandmarkMap(T_B_C, HEIGHT_PX, TriangulationConfig()), WindowDouble()
    times = {0: 0.3, 1: 0.302, 2: 0.6}
    for fid, t in times.items():
        ids = [4, 5, 6] if fid < 2 else [4]     # 4 also in a frame 0.3 s later: parallax
        for j, fid_ in enumerate(ids):
            _observe(m, w, spline, T_B_C, fid, t, [fid_], p_W[j:j + 1], rows[j], td_s, off_s)
    c_W = _points_ahead(spline, T_B_C, 0.3, [0.0])[0]              # the camera centre at 0.3 s
    hint_5, hint_6 = p_W[1] + [0.0, 0.0, 0.3], 2 * c_W - p_W[2]    # 6: mirrored through it
    m.landmarks[5].p_W_hint, m.landmarks[6].p_W_hint = hint_5, hint_6
    m.triangulate_new(w, spline, td_s, off_s)

    def z_C(p, row_px):    # camera z of p at the anchor's row time, one single-time evaluation
        ev = spline.evaluate(0.3 + off_s + row_px * td_s)
        return (T_B_C[:3, :3].T @ (ev.R_W_B[0].T @ (p - ev.p_W_B[0]) - T_B_C[:3, 3]))[2]

    assert z_C(hint_5, rows[1]) > 2.0                               # in front, in the depth range
    assert w.values.atDouble(inv_depth_key(5)) == 1.0 / z_C(hint_5, rows[1])
    assert m.landmarks[4].in_graph and not m.landmarks[6].in_graph
    assert w.values.atDouble(inv_depth_key(4)) == pytest.approx(1.0 / z_C(p_W[0], rows[0]), rel=1e-6)


def test_the_hints_of_leaving_landmarks_are_their_points():
    """Landmarks anchored in the leaving keyframe at different rows get as hint their world point
    (``point_W``: bit for bit, though the map evaluates their row poses at once), 1/lam metres
    along the anchor ray from the anchor camera at its row time; a non-positive inverse depth
    gives no hint. ``points_W`` gives the same points."""
    spline, T_B_C = wavy_spline(30, 0.05, seed=3), _extrinsic()
    td_s, off_s = 3e-5, 2e-3
    m, w = LandmarkMap(T_B_C, HEIGHT_PX, TriangulationConfig()), WindowDouble()
    xy = [[0.0, 0.0], [0.1, -0.05], [-0.2, 0.1], [0.05, 0.05]]
    rows = [10.0, 120.0, 300.0, 470.0]
    for fid in range(3):
        m.add_observations(w, _frame(fid, 0.3 + 0.05 * fid, [1, 2, 3, 4], xy, rows), build=False)
    for lid, lam in zip([1, 2, 3, 4], [0.25, 0.5, 0.1, -0.2]):
        m.enter(w, m.landmarks[lid], lam)
    before = {lid: m.point_W(w, spline, m.landmarks[lid], td_s, off_s) for lid in [1, 2, 3, 4]}
    assert m.points_W(w, spline, td_s, off_s).keys() == {1, 2, 3}
    assert all((m.points_W(w, spline, td_s, off_s)[lid] == before[lid]).all() for lid in [1, 2, 3])
    m.leave_with_keyframe(w, spline, 0, True, td_s, off_s)
    for lid, lam, row, (x, y) in zip([1, 2, 3], [0.25, 0.5, 0.1], rows, xy):
        hint = m.landmarks[lid].p_W_hint
        assert (hint == before[lid]).all()
        ev = spline.evaluate(0.3 + off_s + row * td_s)
        c_W = ev.R_W_B[0] @ T_B_C[:3, 3] + ev.p_W_B[0]
        ray_W = ev.R_W_B[0] @ T_B_C[:3, :3] @ np.array([x, y, 1.0])
        np.testing.assert_allclose(hint, c_W + ray_W / lam, rtol=0, atol=1e-12)
    assert m.landmarks[4].p_W_hint is None and before[4] is None

# ---- IMU factors ---------------------------------------------------------------------------

def _imu(gap=None, rate_hz=200.0):
    t = np.arange(0.0, 2.0, 1.0 / rate_hz)
    if gap is not None:
        t = t[(t < gap[0]) | (t >= gap[1])]
    noise = ImuNoise(1e-3, 1e-5, 1e-2, 1e-4, rate_hz)
    return WindowImu(t, np.zeros((len(t), 3)), np.tile([0.0, 0.0, 9.81], (len(t), 1)), noise, 9.81, 0.1)


def _wf(fid, t_s):
    return WindowFrame(fid, int(t_s * 1e9), t_s, None)


def test_imu_samples_between_frames_are_half_open():
    imu = _imu()
    t, w, a = imu.between(0.1, 0.2)
    assert t[0] == pytest.approx(0.1) and t[-1] < 0.2 and len(t) == 20 and w.shape == a.shape == (20, 3)


def test_imu_moves_keep_one_interval_per_frame_pair():
    spline = wavy_spline(50, 0.05, seed=1)
    imu = _imu()
    win = FactorWindow()
    a, b, c = _wf(0, 0.5), _wf(1, 0.55), _wf(2, 0.6)
    imu.add_interval(win, spline.layout, a, b)
    imu.add_tail(win, spline.layout, b, 0.7)
    imu.new_frame(win, spline.layout, b, c, 0.7)
    n_imu = lambda tag: len(win.factors(lambda x: x == tag))   # noqa: E731
    assert n_imu(("imu", 0)) > 0 and n_imu(("imu", 1)) > 0 and n_imu(("bias", 0)) == n_imu(("bias", 1)) == 1
    assert n_imu(("imu_tail",)) > 0
    imu.join_intervals(win, spline.layout, a, b, c)          # b leaves: one a -> c interval
    assert n_imu(("imu", 1)) == 0 and n_imu(("bias", 1)) == 0 and n_imu(("bias", 0)) == 1
    walk = win.factors(lambda x: x == ("bias", 0))[0]
    assert list(walk.keys()) == [gtsam.symbol("b", 0), gtsam.symbol("b", 2)]


def test_an_interval_over_an_unbridged_gap_is_refused():
    imu = _imu(gap=(1.0, 1.3))           # last sample before it 0.995 s, next 1.3 s: 305 ms
    with pytest.raises(EstimationError, match="IMU gap of 305.0 ms"):
        imu.add_interval(FactorWindow(), wavy_spline(50, 0.05).layout, _wf(0, 0.95), _wf(1, 1.35))


# ---- health --------------------------------------------------------------------------------

def _bias(acc=0.0, gyro=0.0):
    return gtsam.imuBias.ConstantBias(np.array([acc, 0, 0]), np.array([gyro, 0, 0]))


def test_health_names_the_first_failing_check():
    cfg = EstimatorConfig()
    h = HealthMonitor(cfg)
    v = np.zeros(3)
    assert h.failure(0.0, 50, _bias(), v) is None
    assert h.failure(0.0, 50, _bias(gyro=cfg.max_gyro_bias_rad_s * 1.01), v).startswith("gyro bias")
    assert h.failure(0.0, 50, _bias(acc=cfg.max_acc_bias_m_s2 * 1.01), v).startswith("accelerometer bias")
    assert h.failure(0.0, 50, _bias(), np.array([cfg.max_speed_m_s * 1.01, 0, 0])).startswith("speed")
    assert h.failure(0.0, 50, _bias(), np.array([np.nan, 0, 0])).startswith("speed")


def test_a_visual_outage_is_bridged_for_its_allowed_time():
    cfg = replace(EstimatorConfig(), max_visual_outage_s=1.0)
    h = HealthMonitor(cfg)
    few = cfg.min_landmarks - 1
    assert h.failure(10.0, few, _bias(), np.zeros(3)) is None
    assert h.failure(11.0, few, _bias(), np.zeros(3)) is None        # exactly the allowed time
    assert h.failure(11.05, few, _bias(), np.zeros(3)).startswith("visual outage")
    assert h.failure(11.1, cfg.min_landmarks, _bias(), np.zeros(3)) is None   # features back
    assert h.failure(11.2, few, _bias(), np.zeros(3)) is None        # a new outage starts here


def test_the_bound_warning_comes_once_per_segment_after_the_warm_up():
    cfg = EstimatorConfig()
    h = HealthMonitor(cfg)
    lo, hi = cfg.time_offset_bounds_s
    late = cfg.warmup_frames + 1
    assert h.bound_warning(None, hi, cfg.warmup_frames) is None      # still warming up
    assert "online time offset" in h.bound_warning(None, hi, late)
    assert h.bound_warning(None, lo, late) is None                   # once per segment
    h.reset()
    assert "line delay" in h.bound_warning(cfg.line_delay_bounds_s[1], None, late)
    h.reset()
    assert h.bound_warning(0.0, None, late) is None                  # 0 s/row: a global shutter
    assert h.bound_warning(0.5 * sum(cfg.line_delay_bounds_s), 0.0, late) is None


def test_process_noise_on_a_prior_is_a_random_walk_added_to_its_covariance():
    """FactorWindow.marginalize's process noise (the online offset's random walk): the Woodbury
    update must equal inverting, adding q to the coordinate's variance and inverting back, keep
    the prior's mean and its minimum, and leave a prior without information on the coordinate
    as it was. Tolerance: double rounding of a condition number ~1e3 system (1e-9 relative)."""
    from gtsam_rsvio.estimator.window import _add_process_noise

    rng = np.random.default_rng(7)
    A = rng.standard_normal((5, 5))
    H = A @ A.T + 0.5 * np.eye(5)
    g = rng.standard_normal(5)
    f = 3.0
    q, i = 0.37, 2
    H2, g2, f2 = _add_process_noise(H, g, f, i, q)
    P2 = np.linalg.inv(H) + q * np.outer(np.eye(5)[i], np.eye(5)[i])
    np.testing.assert_allclose(H2, np.linalg.inv(P2), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.linalg.solve(H2, g2), np.linalg.solve(H, g), rtol=1e-9, atol=1e-12)
    assert f2 - g2 @ np.linalg.solve(H2, g2) == pytest.approx(f - g @ np.linalg.solve(H, g), rel=1e-9)
    assert H2[i, i] < H[i, i]                      # it forgets: less information on the coordinate
    H0 = H.copy()
    H0[i, :] = H0[:, i] = 0.0
    H3, g3, f3 = _add_process_noise(H0, np.where(np.arange(5) == i, 0.0, g), f, i, q)
    np.testing.assert_array_equal(H3, H0)


def test_the_window_fails_when_new_frames_misfit_for_frames_in_a_row():
    """The visual check (health.py): the newest frame's median reprojection error above
    visual_misfit_px on visual_misfit_frames frames in a row; a frame with too few observations
    neither extends nor breaks the run; a fitting frame breaks it."""
    from gtsam_rsvio.estimator.health import MIN_MISFIT_OBS

    cfg = replace(EstimatorConfig(), visual_misfit_px=5.0, visual_misfit_frames=3, visual_sigma_px=0.5)
    h = HealthMonitor(cfg)
    v = np.zeros(3)
    bad = np.full(20, (5.01 / 0.5) ** 2)          # 5.01 px at sigma 0.5 px
    good = np.full(20, (4.99 / 0.5) ** 2)
    assert h.newest_misfit_px(bad) == pytest.approx(5.01)
    assert h.failure(0.0, 50, _bias(), v, bad) is None
    assert h.failure(0.1, 50, _bias(), v, bad) is None
    assert h.failure(0.2, 50, _bias(), v, good[:MIN_MISFIT_OBS - 1]) is None   # too few: neither breaks
    msg = h.failure(0.3, 50, _bias(), v, bad)                                  # nor extends the run
    assert msg.startswith("the images misfit the window") and "5.0 px" in msg and "3 frames" in msg
    h.reset()
    assert h.failure(0.4, 50, _bias(), v, bad) is None
    assert h.failure(0.5, 50, _bias(), v, good) is None                        # a fitting frame breaks it
    for t in (0.6, 0.7):
        assert h.failure(t, 50, _bias(), v, bad) is None
    assert h.failure(0.8, 50, _bias(), v, bad).startswith("the images misfit the window")
    h.reset()
    assert h.failure(0.9, 50, _bias(), v, bad) is None
    off = HealthMonitor(replace(cfg, visual_misfit_px=None))
    assert all(off.failure(0.1 * k, 50, _bias(), v, bad * 100) is None for k in range(10))


def test_newest_chi2_reads_the_newest_frames_target_observations():
    """LandmarkMap.newest_chi2: per landmark in the graph observed in frame fid (not as its
    anchor), the chi-square at that frame's place in the track's target order."""
    m = LandmarkMap(np.eye(4), HEIGHT_PX, TriangulationConfig())
    w = WindowDouble()
    for fid in range(3):
        ids = [1, 2, 3] if fid < 2 else [1, 3]          # landmark 2 is not seen in frame 2
        m.add_observations(w, _frame(fid, 0.05 * fid, ids, [[0.0, 0.0]] * len(ids), [10.0] * len(ids)), build=False)
    m.add_observations(w, _frame(3, 0.15, [4], [[0.0, 0.0]], [10.0]), build=False)  # 4: anchored in frame 3
    for i in (1, 2, 3):
        m.enter(w, m.landmarks[i], 0.2)
    chi2 = {inv_depth_key(1): np.array([1.0, 2.0]), inv_depth_key(2): np.array([5.0]),
            inv_depth_key(3): np.array([7.0, 8.0])}
    assert sorted(m.newest_chi2(chi2, 2).tolist()) == [2.0, 8.0]     # targets 1, 2: frame 2 is the second
    assert sorted(m.newest_chi2(chi2, 1).tolist()) == [1.0, 5.0, 7.0]
    assert m.newest_chi2(chi2, 0).size == 0                          # every landmark's anchor
    assert m.newest_chi2(chi2, 3).size == 0                          # landmark 4 is not in the graph
