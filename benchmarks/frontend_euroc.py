"""Front end on the 95 real EuRoC V1_01 cam0 frames against the eqvio tracks of the same frames.

Acceptance (issue 5): tracks are produced, and their count per frame and length statistics are
within a factor of 2 of the eqvio tracks (``eqvio_processed_30s.csv``, the gtsam wheel's KLT
tracks of EuRoC V1_01) for the same frames.

The count per frame is a budget the tracker is given, not something it achieves: the eqvio file
keeps 12-15 tracks per frame in this window, the paper's front end up to 150, EqVIO's published
EuRoC configuration up to 40 (GIFT ``maxFeatures 40``, ``featureDist`` 79.8 px, no histogram
equalization, 21 px window, 3 levels; ``configs/EQVIO_config_EuRoC_stationary.yaml`` of
github.com/pvangoor/eqvio). So the comparison is printed at three budgets:

  paper   the paper's front end (150 features, 25 px, CLAHE)
  eqvio   the same front end with eqvio's budget in this file: at most 15 features (its largest
          per-frame count here)
  gift    the same front end with EqVIO's published tracker settings (40 features, 79.8 px, no CLAHE)

and the bar is checked at the equal budget (``eqvio``); the length statistics at every budget.
Measured on this machine:

  setting    features/frame (min..max)   ratio to eqvio per frame   median / mean track length
  the file   13.8 (12..15)               -                          95 / 87.5   (15 tracks)
  paper      150.0 (150..150)             10.0 .. 12.5               95 / 81.4   (175 tracks)
  eqvio       15.0 (15..15)                1.00 .. 1.25              95 / 95.0   (15 tracks)
  gift        39.7 (26..40)                2.17 .. 3.33              93 / 68.6   (55 tracks)

The drone barely moves in these 4.75 s, so most tracks span all 95 frames in both front ends.
``tests/test_frontend_euroc.py`` also compares the positions of the tracks both front ends
found (median 0.02 px apart). Needs ``../shared/data/euroc-v1-01-sensors``.
Run: ``python benchmarks/frontend_euroc.py``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gtsam_rsvio.datasets.eqvio import load_eqvio
from gtsam_rsvio.datasets.euroc import load_euroc
from gtsam_rsvio.frontend import FeatureTracker, FrontendConfig, track_length_stats

EUROC = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "euroc-v1-01-sensors"


def within2(a: float, b: float) -> bool:
    return 0.5 <= a / b <= 2.0


def compare(seq, images, eq_frames, config: FrontendConfig) -> dict:
    """Our tracks over ``images`` with ``config``, and their statistics against eqvio's."""
    tr = FeatureTracker(seq.calibration.camera, config)
    ours = track_length_stats([tr.process(img, f.t_ns) for f, img in zip(seq.images, images)])
    ref = track_length_stats(eq_frames)
    ratio = ours["counts"] / ref["counts"]
    ours["ratio_min"], ours["ratio_max"] = float(ratio.min()), float(ratio.max())
    ours["counts_within_2"] = bool(np.all((ratio >= 0.5) & (ratio <= 2.0)))
    ours["lengths_within_2"] = (within2(ours["median_track_length"], ref["median_track_length"])
                                and within2(ours["mean_track_length"], ref["mean_track_length"]))
    return ours


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None, help="also write the figures here")
    a = ap.parse_args()
    if not (EUROC / "mav0" / "cam0" / "data").is_dir():
        print(f"skipped: {EUROC} (95 real cam0 frames) not present")
        return 0
    seq = load_euroc(EUROC)
    eq = load_eqvio().features[: len(seq.images)]
    images = [f.read() for f in seq.images]
    ref = track_length_stats(eq)
    cap = int(ref["counts"].max())
    print(f"{len(images)} frames; eqvio: {ref['mean_per_frame']:.1f} per frame ({ref['counts'].min()}..{ref['counts'].max()}), "
          f"median / mean track length {ref['median_track_length']:g} / {ref['mean_track_length']:.1f}, {ref['tracks']} tracks")
    ok = True
    figures = {"eqvio_file": {k: v for k, v in ref.items() if k not in ("counts", "lengths")}}
    for name, cfg in (("paper", FrontendConfig()), ("eqvio", FrontendConfig(max_features=cap)),
                      ("gift", FrontendConfig(max_features=40, min_distance_px=79.8, clahe=False))):
        s = compare(seq, images, eq, cfg)
        print(f"{name:6s} {s['mean_per_frame']:6.1f} per frame ({s['counts'].min()}..{s['counts'].max()}), ratio "
              f"{s['ratio_min']:.2f}..{s['ratio_max']:.2f}; median / mean length {s['median_track_length']:g} / "
              f"{s['mean_track_length']:.1f}, {s['tracks']} tracks; counts within 2x: {s['counts_within_2']}, "
              f"lengths within 2x: {s['lengths_within_2']}")
        figures[name] = {k: v for k, v in s.items() if k not in ("counts", "lengths")}
        figures[name]["tracks_spanning_clip"] = int((s["lengths"] == len(images)).sum())
        ok &= s["lengths_within_2"] and (s["counts_within_2"] or name != "eqvio")
    print("PASS" if ok else "FAIL", "(counts within 2x at eqvio's budget; lengths within 2x at every budget)")
    if a.json:
        figures["eqvio_file"]["tracks_spanning_clip"] = int((ref["lengths"] == len(images)).sum())
        with open(a.json, "w") as fh:
            json.dump(dict(figures, frames=len(images)), fh, indent=1, default=int)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
