"""Reprojection factors (paper eq. 6, 7, 9): zero at the truth, every Jacobian against numerical
derivatives through retract, RS == GS at zero line delay, support errors, robust costs.

Data: :func:`gtsam_rsvio.factors.synthetic.make_window` (noise-free RS projections whose rows
are solved to 1e-12 px for their own exposure time). Tolerances:

- "zero at the truth": the residual is exactly zero up to the row fixed-point tolerance
  (1e-12 px, i.e. ~1e-15 in normalized units through the line delay) and float64 rounding of the
  projection chain (~1e-15 relative on coordinates of size ~10 m): 1e-10 (normalized) and
  1e-8 px leave orders of margin, while any wrong term (a frame mix-up, a wrong row time) gives
  residuals >= 1e-4.
- Jacobians: ``numdiff.check_factor_jacobians`` (central differences, rtol 1e-6, atol 1e-6 of
  the block's scale; see numdiff's docstring). Steps: 1e-6 for rotations, positions and inverse
  depths; 1e-10 s/row for the line delay (times 480 rows = 5e-8 s, the scale on which the
  trajectory is smooth to ~1e-10 relative) and 1e-7 s for the time offset. Robust track
  factors are not differentiated numerically: their linearization is gtsam's IRLS system, not
  the derivative of their error (as for gtsam's own Robust noise model); a test compares it
  with gtsam's robust single-observation factors instead.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from gtsam_rsvio.factors import (
    RobustKernel,
    SplineLayout,
    Track,
    cv_reprojection_factor,
    cv_track_factor,
    gs_reprojection_factor,
    gs_track_factor,
    rs_reprojection_factor,
    rs_track_factor,
)
from gtsam_rsvio.factors.synthetic import make_window, window_track, window_values
from gtsam_rsvio.keys import DEFAULT_KEYS, inv_depth_key, line_delay_key, time_offset_key
from numdiff import check_factor_jacobians

SIGMA = 1.0 / 460.0  # one pixel on the normalized plane
# steps in key units: 1e-10 s/row and 1e-7 s (module docstring), whatever the keys' unit
STEPS = {line_delay_key(): DEFAULT_KEYS.line_delay_value(1e-10), time_offset_key(): DEFAULT_KEYS.time_offset_value(1e-7)}


@pytest.fixture(scope="module")
def win():
    return make_window(seed=4, n_features=12, rot_amp_rad=0.5)


def _layout(win):
    return SplineLayout(win.spline.dt_s, win.spline.t_origin_s)


def _perturbed(values, seed, scale=1e-2, time_scale=2e-6):
    """A seeded random state near the truth (rotations/positions/inverse depths ~scale, the
    line delay and offset ~time_scale), kept inside the default line-delay range."""
    rng = np.random.default_rng(seed)
    delta = gtsam.VectorValues()
    for k, d in values.dims().items():
        s = scale
        if k == line_delay_key():
            s = DEFAULT_KEYS.line_delay_value(time_scale)
        elif k == time_offset_key():
            s = DEFAULT_KEYS.time_offset_value(time_scale)
        delta.insert(k, rng.normal(size=d) * s)
    return values.retract(delta)


def _ext(win):
    return (win.R_B_C, win.p_B_C)


@pytest.mark.parametrize("pixel", [False, True])
def test_rs_track_is_zero_at_truth(win, pixel):
    v = window_values(win)
    layout = _layout(win)
    for j in win.tracks:
        f = rs_track_factor(layout, _ext(win), inv_depth_key(j), window_track(win, j, pixel),
                            1.0 if pixel else SIGMA, camera=win.camera if pixel else None, validate=True)
        e = f.unwhitenedError(v)
        # whitened by sigma inside (Unit noise model): back to raw units for the bound
        raw = np.abs(e).max() * (1.0 if pixel else SIGMA)
        assert raw < (1e-8 if pixel else 1e-10), (j, raw)


def test_single_observation_factors_are_zero_at_truth_and_match_the_track(win):
    v = window_values(win)
    layout = _layout(win)
    j = next(iter(win.tracks))
    tr = window_track(win, j)
    stacked = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA)
    vp = _perturbed(v, 3)
    parts = []
    for m in range(tr.size):
        f = rs_reprojection_factor(
            layout, _ext(win), inv_depth_key(j),
            (tr.anchor_t_frame_s, tr.anchor_xy, tr.anchor_row_px),
            (tr.t_frame_s[m], tr.meas[m], tr.row_px[m]), SIGMA, validate=True)
        assert np.abs(f.unwhitenedError(v)).max() < 1e-10
        parts.append(f.whitenedError(vp))
    np.testing.assert_allclose(stacked.whitenedError(vp), np.concatenate(parts), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rs_track_jacobians_all_keys(win, seed):
    layout = _layout(win)
    v = window_values(win, time_offset_s=0.0)
    vp = _perturbed(v, seed, scale=1e-2)
    for j in list(win.tracks)[:4]:
        f = rs_track_factor(layout, _ext(win), inv_depth_key(j), window_track(win, j), SIGMA,
                            off_key=time_offset_key(), time_offset_range_s=(-1e-3, 1e-3), validate=True)
        blocks = check_factor_jacobians(f, vp, steps=STEPS)
        # the line-delay and offset blocks are really exercised (not identically zero)
        assert np.abs(blocks[line_delay_key()]).max() > 0
        assert np.abs(blocks[time_offset_key()]).max() > 0


def _split(jf, dims):
    A, b = jf.jacobian()
    out, col = {}, 0
    for k in jf.keys():
        out[k] = A[:, col:col + dims[k]]
        col += dims[k]
    return out, b


def _gtsam_robust_single(layout, win, j, tr, m, robust):
    """The reference: one plain (whitened, Unit-noise) observation factor under gtsam's own
    ``Robust`` noise model (Robust(kernel, Unit) on r / sigma is Robust(kernel, Isotropic(sigma))
    on r), so the comparison is against gtsam's Robust::WhitenSystem, not our code."""
    f = rs_reprojection_factor(
        layout, _ext(win), inv_depth_key(j),
        (tr.anchor_t_frame_s, tr.anchor_xy, tr.anchor_row_px),
        (tr.t_frame_s[m], tr.meas[m], tr.row_px[m]), SIGMA)
    keys = list(f.keys())

    def delegate(this, values, H):  # f's own whitened residual and Jacobian (Unit noise)
        if H is not None:
            A, b = f.linearize(values).jacobian()
            col = 0
            for i, k in enumerate(keys):
                d = values.dims()[k]
                H[i] = np.ascontiguousarray(A[:, col:col + d])
                col += d
        return f.unwhitenedError(values)

    return gtsam.CustomFactor(robust.gtsam(gtsam.noiseModel.Unit.Create(2)), keys, delegate)


@pytest.mark.parametrize("robust", [RobustKernel("huber", 1.345), RobustKernel("cauchy", 2.0)])
def test_robust_track_linearizes_like_gtsam_robust_per_observation(win, robust):
    """The stacked robust factor's linear system (A, b) equals, row pair by row pair, that of one
    gtsam-robust factor per observation (gtsam's Robust::WhitenSystem IRLS weighting)."""
    layout = _layout(win)
    vp = _perturbed(window_values(win), 9, scale=5e-3)
    dims = vp.dims()
    norms = []
    for j in list(win.tracks)[:4]:
        tr = window_track(win, j)
        plain = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA)
        norms.append(np.linalg.norm(plain.whitenedError(vp).reshape(-1, 2), axis=1))
        stacked = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, robust=robust,
                                  validate=True)
        A_s, b_s = _split(stacked.linearize(vp), dims)
        for m in range(tr.size):
            f = _gtsam_robust_single(layout, win, j, tr, m, robust)
            A_m, b_m = _split(f.linearize(vp), dims)
            rows = slice(2 * m, 2 * m + 2)
            np.testing.assert_allclose(b_s[rows], b_m, rtol=1e-10, atol=1e-10)
            for k, blk in A_s.items():
                ref = A_m.get(k, np.zeros_like(blk[rows]))
                np.testing.assert_allclose(blk[rows], ref, rtol=1e-9,
                                           atol=1e-9 * max(1.0, np.abs(ref).max()))
    norms = np.concatenate(norms)
    assert (norms > 3.0).any() and (norms < 1.3).any()  # both sides of the kernels' thresholds


def test_pixel_residual_jacobians(win):
    layout = _layout(win)
    vp = _perturbed(window_values(win), 7)
    for j in list(win.tracks)[:3]:
        f = rs_track_factor(layout, _ext(win), inv_depth_key(j), window_track(win, j, pixel=True),
                            1.0, camera=win.camera, validate=True)
        check_factor_jacobians(f, vp, steps=STEPS)


def test_gs_and_cv_jacobians(win):
    layout = _layout(win)
    vp = _perturbed(window_values(win, time_offset_s=0.0), 11)
    for j in list(win.tracks)[:3]:
        tr = window_track(win, j)
        fg = gs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, off_key=time_offset_key(),
                             time_offset_range_s=(-1e-3, 1e-3), validate=True)
        check_factor_jacobians(fg, vp, steps=STEPS)
        fc = cv_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, win.line_delay_s, validate=True)
        check_factor_jacobians(fc, vp, steps=STEPS)


def test_rs_equals_gs_at_zero_line_delay(win):
    layout = _layout(win)
    v = _perturbed(window_values(win), 5)
    v.update(line_delay_key(), 0.0)
    for j in list(win.tracks)[:5]:
        tr = window_track(win, j)
        frs = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, line_delay_range_s=(0.0, 0.0))
        fgs = gs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA)
        fcv = cv_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, 0.0)
        np.testing.assert_allclose(frs.whitenedError(v), fgs.whitenedError(v), rtol=0, atol=1e-12)
        np.testing.assert_allclose(fcv.whitenedError(v), fgs.whitenedError(v), rtol=0, atol=1e-12)
        assert list(fgs.keys()) == list(frs.keys())[:-1]  # RS has the line delay on top
        A_rs = frs.linearize(v).jacobian()[0]
        A_gs = fgs.linearize(v).jacobian()[0]
        np.testing.assert_allclose(A_rs[:, :A_gs.shape[1]], A_gs, rtol=0, atol=1e-9)


def test_gs_and_cv_are_wrong_on_rs_data_by_the_expected_amount(win):
    """At the truth the GS model misses the RS displacement (pixel-sized); CV's first-order motion
    removes most of it (the rest is the change of velocity over the 19 ms readout)."""
    layout = _layout(win)
    v = window_values(win)
    e_gs, e_cv = [], []
    for j in win.tracks:
        tr = window_track(win, j)
        e_gs.append(gs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA).whitenedError(v))
        e_cv.append(cv_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, win.line_delay_s).whitenedError(v))
    rms_gs = np.sqrt(np.mean(np.concatenate(e_gs) ** 2))
    rms_cv = np.sqrt(np.mean(np.concatenate(e_cv) ** 2))
    assert rms_gs > 1.0          # more than a pixel: the RS effect is really in the data
    assert rms_cv < 0.2 * rms_gs


def test_observation_straddling_a_knot(win):
    """Rows of one frame whose exposure crosses a knot: the support includes both segments, the
    Jacobians (incl. line delay) hold on both sides, and the factor is zero at the truth."""
    layout = _layout(win)
    v = window_values(win)
    knot = layout.t_origin_s + 5 * layout.dt_s
    # anchor just before the knot at a low row, target frame starting before it at a high row
    p_W = win.p_W[next(iter(win.tracks))]
    from gtsam_rsvio.factors.synthetic import observe_rs

    t_a = knot - 2e-3
    t_b = knot - 1e-3
    oa = observe_rs(win.spline, win.R_B_C, win.p_B_C, win.camera, p_W, t_a, win.line_delay_s)
    ob = observe_rs(win.spline, win.R_B_C, win.p_B_C, win.camera, p_W, t_b, win.line_delay_s)
    assert oa is not None and ob is not None
    assert t_b + ob[1][1] * win.line_delay_s > knot  # the target row is exposed after the knot
    ev = win.spline.evaluate(t_a + oa[1][1] * win.line_delay_s)
    p_C = win.R_B_C.T @ (ev.R_W_B[0].T @ (p_W - ev.p_W_B[0]) - win.p_B_C)
    key = inv_depth_key(999)
    v.insert(key, 1.0 / p_C[2])
    tr = Track(t_a, oa[0], oa[1][1], np.array([t_b]), ob[0][None], np.array([ob[1][1]]))
    f = rs_track_factor(layout, _ext(win), key, tr, SIGMA, validate=True)
    assert np.abs(f.unwhitenedError(v)).max() * SIGMA < 1e-10
    n_rot = (len(f.keys()) - 2) // 2
    assert n_rot == 5  # segments 4 and 5 (anchor in 4, target row in 5, range 0..100 us)
    for seed in range(3):
        vp = _perturbed(v, 20 + seed, scale=1e-3, time_scale=1e-6)
        check_factor_jacobians(f, vp, steps=STEPS)
    # the line delay that puts the target row exactly on the knot, +- 1e-9 s/row
    td_knot = (knot - t_b) / ob[1][1]
    for td in (td_knot - 1e-9, td_knot + 1e-9):
        vk = gtsam.Values(v)
        vk.update(line_delay_key(), DEFAULT_KEYS.line_delay_value(td))
        check_factor_jacobians(f, vk, steps=STEPS)  # stencil +-4e-8 s stays on one side (4e-7 s)


def test_leaving_the_range_clamps_and_penalizes(win):
    """Outside its line-delay range the factor holds the rows at the range's end and adds
    SUPPORT_PENALTY per 1 us/row outside to every row's magnitude (visual module docstring);
    a linearization there neither raises nor uses wrong control points, and its Jacobian is
    the derivative of that clamped-and-penalized residual."""
    from gtsam_rsvio.factors.visual import SUPPORT_PENALTY

    layout = _layout(win)
    v = window_values(win)
    j = next(iter(win.tracks))
    f = rs_track_factor(layout, _ext(win), inv_depth_key(j), window_track(win, j), SIGMA,
                        line_delay_range_s=(0.0, 5e-5), validate=True)
    assert np.abs(f.unwhitenedError(v)).max() < 1e-6  # inside its range
    v_hi = gtsam.Values(v)
    v_hi.update(line_delay_key(), DEFAULT_KEYS.line_delay_value(5e-5))
    e_hi = f.unwhitenedError(v_hi)
    v.update(line_delay_key(), DEFAULT_KEYS.line_delay_value(2e-3))  # rows move ~1 s: far outside the keys
    q = SUPPORT_PENALTY * (2e-3 - 5e-5) / 1e-6
    np.testing.assert_allclose(f.unwhitenedError(v), e_hi + np.where(e_hi >= 0, 1.0, -1.0) * q, rtol=1e-12)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(f)
    lin = graph.linearize(v)  # no FactorSupportError
    assert lin.size() == 1
    # rows of ~2e6 sigmas: steps of 1e-4 keep the rounding of the central difference
    # (eps |e| / h ~ 4e-6) below the checker's tolerance (1e-6 of blocks of size ~20)
    steps = {k: 1e-4 for k in f.keys()}
    steps[line_delay_key()] = STEPS[line_delay_key()]
    blocks = check_factor_jacobians(f, v, steps=steps)
    unit = DEFAULT_KEYS.line_delay_unit_s
    np.testing.assert_allclose(np.abs(blocks[line_delay_key()]), SUPPORT_PENALTY * unit / 1e-6, rtol=1e-9)


@pytest.mark.parametrize("robust", [RobustKernel("huber", 1.345), RobustKernel("cauchy", 2.0)])
def test_track_robust_cost_equals_gtsam_robust_per_observation(win, robust):
    """Per-observation robustification inside the stacked factor gives exactly gtsam's robust
    loss summed over single-observation factors (0.5 |e|^2 = rho)."""
    layout = _layout(win)
    vp = _perturbed(window_values(win), 9, scale=5e-3)
    for j in list(win.tracks)[:4]:
        tr = window_track(win, j)
        stacked = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, robust=robust)
        total = 0.0
        for m in range(tr.size):
            f = _gtsam_robust_single(layout, win, j, tr, m, robust)
            total += f.error(vp)
        assert stacked.error(vp) == pytest.approx(total, rel=1e-12)
        # and it is robust: smaller than the Gaussian cost of the same residuals
        plain = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA)
        assert stacked.error(vp) < plain.error(vp)


def test_construction_errors(win):
    layout = _layout(win)
    j = next(iter(win.tracks))
    tr = window_track(win, j)
    with pytest.raises(Exception, match="constant-velocity"):
        from gtsam_rsvio.factors.visual import _build

        _build("cv", layout, _ext(win), inv_depth_key(j), tr, SIGMA, None, None, None,
               time_offset_key(), (0, 0), (0, 0), 1e-5, True, None)
    with pytest.raises(Exception, match="sigma"):
        rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, -1.0)
    with pytest.raises(Exception, match="rotation"):
        rs_track_factor(layout, (np.ones((3, 3)), np.zeros(3)), inv_depth_key(j), tr, SIGMA)
    with pytest.raises(Exception, match="matching"):
        Track(0.1, np.zeros(2), 10.0, np.array([0.2, 0.3]), np.zeros((1, 2)), np.array([1.0, 2.0]))


def test_pixel_factor_with_a_duck_typed_camera(win):
    """Any object with distort/distort_jacobian works (here a pinhole stub scaled by 2)."""

    class Stub:
        def distort(self, xy):
            return 2.0 * np.asarray(xy) + 1.0

        def distort_jacobian(self, xy):
            return np.broadcast_to(2.0 * np.eye(2), (len(xy), 2, 2)).copy()

    layout = _layout(win)
    v = window_values(win)
    j = next(iter(win.tracks))
    tr = window_track(win, j)
    tr_px = Track(tr.anchor_t_frame_s, tr.anchor_xy, tr.anchor_row_px, tr.t_frame_s,
                  2.0 * tr.meas + 1.0, tr.row_px)
    f = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr_px, 2.0 * SIGMA, camera=Stub())
    g = rs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA)
    vp = _perturbed(v, 2)
    np.testing.assert_allclose(f.whitenedError(vp), g.whitenedError(vp), rtol=1e-12, atol=1e-12)
    check_factor_jacobians(f, vp, steps=STEPS)


def test_gs_and_cv_are_zero_at_truth_on_global_shutter_data():
    gs_win = make_window(seed=6, n_features=6, line_delay_s=0.0)
    layout = _layout(gs_win)
    v = window_values(gs_win)
    for j in gs_win.tracks:
        tr = window_track(gs_win, j)
        for f in (gs_track_factor(layout, _ext(gs_win), inv_depth_key(j), tr, SIGMA),
                  cv_track_factor(layout, _ext(gs_win), inv_depth_key(j), tr, SIGMA, 0.0)):
            assert np.abs(f.unwhitenedError(v)).max() * SIGMA < 1e-10


def test_pixel_residual_with_an_equidistant_camera():
    from gtsam_rsvio.camera.models import EquidistantCamera

    cam = EquidistantCamera(fx=380.0, fy=380.0, cx=320.0, cy=256.0, width=640, height=512,
                            k1=0.01, k2=-0.005, k3=0.002, k4=-0.0005)
    w = make_window(seed=8, n_features=4, camera=cam)
    layout = _layout(w)
    v = window_values(w)
    for j in w.tracks:
        f = rs_track_factor(layout, _ext(w), inv_depth_key(j), window_track(w, j, pixel=True), 1.0,
                            camera=cam, validate=True)
        assert np.abs(f.unwhitenedError(v)).max() < 1e-8
        check_factor_jacobians(f, _perturbed(v, 30 + j), steps=STEPS)


def test_gs_and_cv_single_observation_factors_match_their_tracks(win):
    layout = _layout(win)
    vp = _perturbed(window_values(win), 13)
    j = next(iter(win.tracks))
    tr = window_track(win, j)
    anchor = (tr.anchor_t_frame_s, tr.anchor_xy, tr.anchor_row_px)
    gs = gs_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA).whitenedError(vp)
    cv = cv_track_factor(layout, _ext(win), inv_depth_key(j), tr, SIGMA, win.line_delay_s).whitenedError(vp)
    for m in range(tr.size):
        target = (tr.t_frame_s[m], tr.meas[m], tr.row_px[m])
        fg = gs_reprojection_factor(layout, _ext(win), inv_depth_key(j), anchor, target, SIGMA, validate=True)
        fc = cv_reprojection_factor(layout, _ext(win), inv_depth_key(j), anchor, target, SIGMA,
                                    win.line_delay_s, validate=True)
        np.testing.assert_allclose(fg.whitenedError(vp), gs[2 * m:2 * m + 2], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fc.whitenedError(vp), cv[2 * m:2 * m + 2], rtol=1e-12, atol=1e-9)
        check_factor_jacobians(fc, vp, steps=STEPS)
