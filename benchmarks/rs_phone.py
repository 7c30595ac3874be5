"""Rolling-shutter readout measured from a gyro and a video (``gtsam_rsvio.diagnose.gyro_readout``):
first on the simulator, where the truth is known, then on the two real phone clips in
``../shared/data`` (no ground truth; the recorders' readouts are hypotheses to test).

Simulator: 20 frames (1 s) of fast-1 and medium-1 from t = 4 s, seed 3, feature mode, the
sequence's gyro (noise and bias on); truth 29.47 us per row, no time offset, R_G_C = T_B_C.
Phones:
  gyro-frames  20 frames of a car's windscreen camera, 800x600 at 30 fps, 412 Hz gyro; the
               repository's script says 33.312 ms readout (15.139 ms commented out). The dashboard
               (rows 430+) moves with the camera and is masked.
  mars         25 frames (22 inside the gyro log) of a hand-held Honor V10, 720x1280 portrait,
               100 Hz gyro; the recorder's metadata say 20.733 ms readout. Every readout axis is
               tried (the portrait video's rows need not be the sensor's).
Measured on this machine (readout = line delay x lines along the readout axis):

  clip                  readout [ms]      offset [ms]      cost: free (global shutter; hypotheses)     px per ms
  sim fast-1            13.93 +- 0.16      0.14 +- 0.10    252 (526; truth 14.15 ms: 252)              1.44
  sim medium-1          14.37 +- 0.95     -0.51 +- 0.61    271 (290; truth: 271)                       0.51
  gyro-frames (v)       31.47 +- 0.26     -2.80 +- 0.10    144 (382; 33.312 ms: 145, 15.139 ms: 228)   0.18
  mars v / u / -v / -u  -5.9 / 5.6 / 0.0 / -1.2 (+- 0.4-0.6)  102 / 120 / 133 / 127 (125-134; 20.733 ms: 129-163)  0.04
  (at 887916e, results/rs_phone.md: mars -2.13 / 0.14 / 1.94 / 2.40 ms, costs 104 / 144 / 128 / 134; the
  other rows within 0.01 ms of these; readout_checks now flags the negative one)

The car clip is decided: a global shutter costs 2.7x, the 15.139 ms alternative 1.6x, the
script's 33.312 ms 0.6 % more than the free 31.5 ms (formal SE 0.26 ms; the difference, 7 SE,
is within what a 0.12 % skew, the image resizing and the constant-velocity translation model
can shift). The Honor clip is not: one millisecond of readout moves its features by 0.04 px
(it barely rotates). Its fits with the line delay held at 0 should not depend on the readout
axis but end at costs 125-134 (local minima in offset, rotation and bias), a spread as large as
the readout's own effect; an earlier start found readout 18.8 ms on -v at cost 102, this one
-5.9 ms on v at the same cost. These data can not tell the recorder's 20.733 ms from 0 (a
phone's video pipeline may also correct the rolling shutter). The car clip gives 31.47 ms from
one offset start and from five; earlier variants of the model gave 30.9-32.0 ms.

Run: ``python benchmarks/rs_phone.py [--skip-sim] [--skip-mars]`` (about 9 min; the Honor clip's four axes take 7 of them).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from gtsam_rsvio.diagnose.gyro_readout import fit_readout, readout_from_clip
from gtsam_rsvio.diagnose.readout_checks import window_flags

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GYRO_FRAMES_K = (573.8534, 575.0448, 406.0101, 309.0112)   # the repository's script, 800x600
DASHBOARD_ROW = 430


def sim_case(profile: str, n_frames: int = 20, seed: int = 3, t_start_s: float = 4.0) -> dict:
    from scipy.spatial.transform import Rotation

    from gtsam_rsvio.simulation.config import SimConfig
    from gtsam_rsvio.simulation.simulate import simulate

    r = simulate(SimConfig(profile=profile, duration_s=t_start_s + 4.0, seed=seed))
    seq = r.sequence
    tf = np.array([f.t_ns for f in seq.features])
    k0 = int(np.searchsorted(tf, r.t0_ns + int(t_start_s * 1e9)))
    t0 = tf[k0]
    fit = fit_readout(seq.features[k0:k0 + n_frames], (tf[k0:k0 + n_frames] - t0) * 1e-9,
                      (seq.imu.t_ns - t0) * 1e-9, seq.imu.gyro_rad_s, seq.calibration.camera,
                      hypotheses={"truth": r.line_delay_true_s})
    R_err = np.degrees(np.linalg.norm(Rotation.from_matrix(r.T_B_C[:3, :3].T @ fit.R_G_C).as_rotvec()))
    return {"fit": fit, "truth_s": r.line_delay_true_s, "R_err_deg": float(R_err), "R_true": r.T_B_C[:3, :3]}


def gyro_frames_case():
    import cv2

    from gtsam_rsvio.camera.models import PinholeCamera
    from gtsam_rsvio.datasets.phone import load_gyro_frames
    from gtsam_rsvio.frontend import FrontendConfig

    c = load_gyro_frames(SHARED / "rs-phone-gyro-frames")
    c.camera = PinholeCamera(*GYRO_FRAMES_K, width=800, height=600)
    mask = np.full((600, 800), 255, np.uint8)
    mask[DASHBOARD_ROW:] = 0
    mpath = Path("/tmp") / "gtsam_rsvio_gyro_frames_mask.png"
    cv2.imwrite(str(mpath), mask)
    fit, _ = readout_from_clip(c, FrontendConfig(max_features=300, mask_path=str(mpath)),
                               hypotheses={"33.312 ms": 33.312e-3 / 600, "15.139 ms": 15.139e-3 / 600})
    return fit


def mars_case(axis: str):
    from gtsam_rsvio.datasets.phone import load_mars_logger
    from gtsam_rsvio.frontend import FrontendConfig

    return readout_from_clip(load_mars_logger(SHARED / "rs-phone-honorv10"), FrontendConfig(max_features=300),
                             readout_axis=axis)[0]


ROWS: list[dict] = []   # every printed row, for --json


def _row(name, fit, extra="", R_given=None):
    """One clip's fit, with its plausibility flags (``diagnose.readout_checks``; ``R_given``: a
    known camera-gyro rotation, the simulator's)."""
    hyp = ", ".join(f"{k}: {v['cost']:.0f}" for k, v in fit.hypotheses.items())
    flags = window_flags(fit, R_given)
    print(f"{name:22s} readout {fit.readout_s * 1e3:7.2f} +- {fit.readout_se_s * 1e3:.2f} ms  offset "
          f"{fit.time_offset_s * 1e3:6.2f} +- {fit.time_offset_se_s * 1e3:.2f} ms  cost {fit.cost:.0f} ({hyp})  "
          f"{fit.rs_px_per_ms:.2f} px/ms  median {fit.median_residual_px:.3f} px {extra}"
          + (f"  IMPLAUSIBLE: {'; '.join(flags)}" if flags else ""), flush=True)
    ROWS.append({"name": name, "readout_ms": fit.readout_s * 1e3, "readout_se_ms": fit.readout_se_s * 1e3,
                 "offset_ms": fit.time_offset_s * 1e3, "cost": fit.cost, "px_per_ms": fit.rs_px_per_ms,
                 "gyro_bias_rad_s": float(np.linalg.norm(fit.gyro_bias_rad_s)), "flags": flags,
                 "hypotheses_cost": {k: v["cost"] for k, v in fit.hypotheses.items()}, "note": extra})


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-sim", action="store_true")
    ap.add_argument("--skip-mars", action="store_true")
    ap.add_argument("--json", default=None, help="also write every row here")
    a = ap.parse_args()
    t0 = time.perf_counter()
    if not a.skip_sim:
        for prof in ("fast-1", "medium-1"):
            c = sim_case(prof)
            _row(f"sim {prof}", c["fit"], f"(truth {c['truth_s'] * 480e3:.2f} ms; R_G_C error {c['R_err_deg']:.2f} deg)",
                 R_given=c["R_true"])
    if (SHARED / "rs-phone-gyro-frames").is_dir():
        _row("gyro-frames (v)", gyro_frames_case())
    else:
        print("gyro-frames: skipped (../shared/data/rs-phone-gyro-frames not present)")
    if not a.skip_mars and (SHARED / "rs-phone-honorv10").is_dir():
        for axis in ("v", "u", "-v", "-u"):
            _row(f"mars ({axis})", mars_case(axis))
    print(f"wall {time.perf_counter() - t0:.0f} s")
    if a.json:
        import json

        Path(a.json).write_text(json.dumps(ROWS, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
