"""Acceptance on the 95 real EuRoC V1_01 cam0 frames in ../shared (skipped without it): the
front end's tracks against the gtsam wheel's eqvio KLT tracks for the same 95 frames.

The eqvio file keeps 12-15 tracks per frame in this window (the EqVIO filter's own tracker
settings), the paper's front end 150: their counts per frame can not be within a factor of 2
with the paper's ``max_features``. So the count bar is checked with ``max_features`` set to
eqvio's own per-frame maximum in the window, the length statistics with both settings, and the
positions of the tracks that both front ends found are compared directly.
"""

from __future__ import annotations

import numpy as np
import pytest

import sys
from pathlib import Path

from conftest import SHARED
from gtsam_rsvio.datasets.eqvio import load_eqvio
from gtsam_rsvio.datasets.euroc import load_euroc
from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig, track_length_stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from frontend_euroc import compare, within2  # noqa: E402

EUROC = SHARED / "data" / "euroc-v1-01-sensors"
pytestmark = pytest.mark.skipif(not (EUROC / "mav0" / "cam0" / "data").is_dir(),
                                reason="../shared/data/euroc-v1-01-sensors (95 real cam0 frames) not present")


@pytest.fixture(scope="module")
def data():
    seq = load_euroc(EUROC)
    eq = load_eqvio().features[: len(seq.images)]
    images = [f.read() for f in seq.images]
    return seq, eq, images


def _run(seq, images, cfg):
    tr = FeatureTracker(seq.calibration.camera, cfg)
    return [tr.process(img, f.t_ns) for f, img in zip(seq.images, images)]


def test_same_frames(data):
    seq, eq, _ = data
    assert len(seq.images) == 95
    dt = np.array([f.t_ns for f in seq.images]) - np.array([f.t_ns for f in eq])
    assert np.abs(dt).max() < 1000          # eqvio's decimal seconds vs EuRoC's ns: < 1 us apart


def test_counts_and_lengths_within_factor_2_of_eqvio(data):
    seq, eq, images = data
    ref = track_length_stats(eq)
    cap = int(ref["counts"].max())           # 15 in this window
    ours = compare(seq, images, eq, FrontendConfig(max_features=cap))
    assert within2(ours["mean_per_frame"], ref["mean_per_frame"])
    assert np.all(ours["counts"] >= 0.5 * ref["counts"]) and np.all(ours["counts"] <= 2 * ref["counts"])
    assert within2(ours["median_track_length"], ref["median_track_length"])
    assert within2(ours["mean_track_length"], ref["mean_track_length"])
    paper = compare(seq, images, eq, FrontendConfig())
    assert paper["mean_per_frame"] == 150.0                       # the paper's cap, always filled here
    assert within2(paper["median_track_length"], ref["median_track_length"])
    assert within2(paper["mean_track_length"], ref["mean_track_length"])


def test_shared_tracks_agree_with_eqvio_positions(data):
    """Features both front ends picked in frame 0 (within 2 px) are followed to the same place."""
    seq, eq, images = data
    obs = _run(seq, images, FrontendConfig())
    e0, o0 = eq[0], obs[0]
    d = np.linalg.norm(e0.uv_raw[:, None] - o0.uv_raw[None], axis=2)
    match = np.flatnonzero(d.min(axis=1) < 2.0)
    assert len(match) >= 5                                         # measured: 7 of 12
    errs = []
    for a in match:
        oid = o0.feature_ids[d[a].argmin()]
        offset = e0.uv_raw[a] - o0.uv_raw[d[a].argmin()]
        for k in range(1, len(obs)):
            ie = np.flatnonzero(eq[k].feature_ids == e0.feature_ids[a])
            io = np.flatnonzero(obs[k].feature_ids == oid)
            if ie.size and io.size:
                errs.append(np.linalg.norm(eq[k].uv_raw[ie[0]] - obs[k].uv_raw[io[0]] - offset))
    errs = np.array(errs)
    assert errs.size >= 5 * 90
    # measured: median 0.02 px, max 0.11 px (eqvio's pixels re-distorted with EuRoC's radtan)
    assert np.median(errs) < 0.1 and errs.max() < 0.5, (np.median(errs), errs.max())
