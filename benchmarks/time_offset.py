"""Camera-IMU time offset from zero (``gtsam_rsvio.estimator.initialization.time_offset``): a table
of sequence, true offset, estimate, error, standard error, verdict and compute time.

Cases (``--only`` picks groups):
  euroc   real EuRoC V1_01, gtsam's ``eqvio_processed_30s.csv`` (global shutter), windows of 5 s
          (and 2 s); reference 3.69 ms (``docs/model-study.md``, "Timing": ``t_imu = t_cam + 3.69 ms``
          fitted on the ground-truth motion, the same sign convention as ours).
  sim     simulated feature-mode sequences, 10 s, the first 5 s used, six profiles, hidden
          offsets -80, -20, -5, 0, +5, +20, +80 ms, seeds ``--seeds`` (default 1 2: the test
          seeds; seed 0 was the one the method and thresholds were tuned on), the simulator's
          rolling shutter (29.47 us/row, 480 rows) with the line delay given, and unknown
          (estimated as a nuisance; the error column converts the result to the true line delay,
          ``offset_for_line_delay``, the first-row error with the estimated one is in the name).
          ``--window-s 2`` uses the first 2 s instead.
  images  rendered images through the front end (``with_tracks(seq, None, gyro_prediction=True)``),
          medium-1, fast-1 and slow-1, seed 1, the seven offsets, 6 s rendered, the first 5 s used,
          the line delay given.
  phone   the real rolling-shutter car clip of ``../shared/data/rs-phone-gyro-frames`` (20 frames,
          0.67 s; no ground truth; ``benchmarks/rs_phone.py``'s readout fit is the reference).

Measured on this machine (``--seeds 1 2``, 357 s; errors in ms, "known"/"unknown" the line delay):

  EuRoC V1_01, vs the gyro   6-30 s: +0.36 +- 0.22; ok 5 s windows +0.57 / -0.41 / +0.53, ok 2 s
                             windows -0.68 .. +0.63 (0-5 s: too little rotation; take-off windows:
                             poor fit; 20-26 s: std > 1 ms). Not 3.69 ms: see the module's limits.
  EuRoC, camera vs ground-truth orientation (same tracks): 6-30 s +1.46 +- 0.23.
  simulator, 5 s, 14 per profile   known: max |error| fast-1 0.06, medium-1 0.10, slow-1 0.73,
                             fast-2 0.07, medium-2 0.09, slow-2 0.59 (13/14 ok);
                             unknown (converted to the true line delay): 0.09 / 0.13 / 0.73 / 0.22 /
                             0.10 / 0.47; first-row offset with the estimated line delay: up to
                             1.8 / 0.3 / 1.2 / 2.6 / 2.6 / 5.7.
  simulator, first 2 s, seed 1   known: fast-1 0.57, medium-1 0.58, fast-2 0.17, medium-2 0.54 (4/7
                             ok); slow-1 and slow-2 not ok (std > 1 ms or too little rotation).
  images through the front end, seed 1, seven offsets: medium-1 -0.07 .. -0.02, fast-1 -0.06 ..
                             +0.32 (+0.25 typical: a tracking lag), slow-1 -0.03 .. +0.14.
  phone car clip (no ground truth): -3.13 +- 0.12 with the readout fit's line delay (its own
                             offset: -2.80 +- 0.10); line delay unknown: readout 28.3 ms (fit:
                             31.5), offset -2.01, -3.28 converted to the fit's line delay.
  CPU per call (5 s, 150 tracks): median 0.50 s known, 0.78 s unknown; EuRoC 5 s: 0.18 s.

Simulated data are written under ``--data`` (default /tmp/toff) once and re-read. Compute time is
process CPU time of the call (the machine is shared; wall time is printed as well).

Columns: ``corr`` the camera-gyro rate correlation, ``sep`` the second minimum's separation (residual
variances), ``rate`` the rate variation [rad/s], ``l us`` the line delay used (given or estimated).

Run: ``nice python benchmarks/time_offset.py [--only euroc,sim,images,phone] [--seeds 1 2]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from gtsam_rsvio.estimator.initialization.time_offset import TimeOffsetConfig, calibrate_time_offset

PROFILES = ("fast-1", "medium-1", "slow-1", "fast-2", "medium-2", "slow-2")
OFFSETS_MS = (-80, -20, -5, 0, 5, 20, 80)
EUROC_REFERENCE_S = 3.69e-3
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
HEADER = f"{'sequence':46s} {'true ms':>8s} {'est ms':>9s} {'err ms':>8s} {'std ms':>7s} {'corr':>6s} " \
         f"{'sep':>6s} {'rate':>5s} {'l us':>5s} {'cpu ms':>7s} {'wall ms':>7s}  verdict"


ROWS: list[dict] = []   # every printed row, for --json


def row(name, true_s, est, err_s=None):
    err_s = (est.offset_s - true_s) if err_s is None and true_s is not None else err_s
    t = f"{true_s * 1e3:8.2f}" if true_s is not None else f"{'-':>8s}"
    e = f"{err_s * 1e3:8.3f}" if err_s is not None else f"{'-':>8s}"
    print(f"{name:46s} {t} {est.offset_s * 1e3:9.3f} {e} {est.std_s * 1e3:7.3f} {est.peak_correlation:6.3f} "
          f"{min(est.separation, 9999):6.0f} {est.rate_variation_rad_s:5.2f} {est.line_delay_s * 1e6:5.1f} "
          f"{est.cpu_s * 1e3:7.0f} "
          f"{est.compute_s * 1e3:7.0f}  {est.verdict}", flush=True)
    ROWS.append({"name": name, "true_s": true_s, "offset_s": est.offset_s, "error_s": err_s, "std_s": est.std_s,
                 "line_delay_s": est.line_delay_s, "cpu_s": est.cpu_s, "verdict": est.verdict})
    return err_s


def window(obs, t0_ns, lo_s, hi_s):
    return [o for o in obs if lo_s * 1e9 <= o.t_ns - t0_ns < hi_s * 1e9]


def _gt_as_gyro(seq, t0_ns):
    """The ground truth's body rate (OpenVINS 20 Hz orientation, slerp at 200 Hz, differenced): a
    stand-in gyro on the ground truth's clock, to compare the camera with the ground truth."""
    from scipy.spatial.transform import Rotation, Slerp

    from gtsam_rsvio.datasets.sequence import ImuSamples

    gt = seq.groundtruth
    tg = (gt.t_ns - t0_ns) * 1e-9
    sl = Slerp(tg, Rotation.from_quat(gt.q_W_B_wxyz[:, [1, 2, 3, 0]]))
    ti = np.arange(tg[0], tg[-1] - 0.005, 0.005)
    R = sl(ti)
    w = (R[:-1].inv() * R[1:]).as_rotvec() / 0.005
    return ImuSamples(t0_ns + np.rint((ti[:-1] + 0.0025) * 1e9).astype(np.int64), w, np.zeros_like(w))


def gt_clock_vs_imu_s(seq, t_lo_s=2.0, t_hi_s=30.0, n_sub=20) -> tuple[float, float]:
    """Whether the ground truth's clock is the IMU's: the shift ``tau`` (a ground-truth stamp t is
    the IMU stamp ``t + tau``) minimizing the RMS angle between the ground truth's rotation over
    each of its 50 ms intervals and the gyro integrated over the shifted interval (midpoint rule
    on ``n_sub`` steps, gyro linearly interpolated, the ground truth's own gyro bias removed
    where it has one). Grid of 0.25 ms over +-8 ms, refined by a parabola; returns (tau, RMS rad).
    Measured on V1_01: -0.18 ms against OpenVINS' vicon2gt file (the original EuRoC estimate at
    200 Hz: +0.05 ms), so the ground truth is on the IMU's clock to 0.2 ms."""
    from scipy.spatial.transform import Rotation

    gt, imu = seq.groundtruth, seq.imu
    t0 = int(imu.t_ns[0])
    ti, w = (imu.t_ns - t0) * 1e-9, imu.gyro_rad_s
    tg = (gt.t_ns - t0) * 1e-9
    R = Rotation.from_quat(gt.q_W_B_wxyz[:, [1, 2, 3, 0]])
    k = np.nonzero((tg > t_lo_s) & (tg < t_hi_s))[0]
    k = k[k + 1 < len(tg)]
    R_gt = R[k].inv() * R[k + 1]
    bias = getattr(gt, "bias_gyro_rad_s", None)
    b = np.zeros((len(k), 3)) if bias is None else np.asarray(bias)[k]
    taus = np.arange(-8.0, 8.0 + 1e-9, 0.25) * 1e-3
    rms = []
    for tau in taus:
        ta, tb = tg[k] + tau, tg[k + 1] + tau
        R_imu = Rotation.identity(len(k))
        for j in range(n_sub):
            a, c = ta + (tb - ta) * j / n_sub, ta + (tb - ta) * (j + 1) / n_sub
            m = 0.5 * (a + c)
            wm = np.column_stack([np.interp(m, ti, w[:, i]) for i in range(3)]) - b
            R_imu = R_imu * Rotation.from_rotvec(wm * (c - a)[:, None])
        rms.append(float(np.sqrt(np.mean((R_gt.inv() * R_imu).magnitude() ** 2))))
    rms = np.array(rms)
    i = int(np.clip(np.argmin(rms), 1, len(rms) - 2))
    lo, mid, hi = rms[i - 1], rms[i], rms[i + 1]
    return float(taus[i] + 0.5 * (lo - hi) / (lo - 2 * mid + hi) * 0.25e-3), float(mid)


def euroc_cases(cfg):
    from gtsam_rsvio.datasets.eqvio import load_eqvio

    seq = load_eqvio()
    c = seq.calibration
    obs = list(seq.iter_features())
    t0 = obs[0].t_ns
    gt_gyro = _gt_as_gyro(seq, t0)
    tau, rms = gt_clock_vs_imu_s(seq)
    print(f"  euroc ground-truth clock vs the IMU's (gyro against the ground truth's rotations): "
          f"{tau * 1e3:+.2f} ms (RMS {rms:.1e} rad per 50 ms)")
    errs = []
    for width in (5.0, 2.0):
        for lo in np.arange(0.0, 30.0 - width + 1e-9, width):
            sub = window(obs, t0, lo, lo + width)
            est = calibrate_time_offset(sub, seq.imu, c.T_B_C[:3, :3], line_delay_s=c.line_delay_s,
                                        image_height=c.camera.height, config=cfg)
            err = row(f"euroc V1_01 {lo:4.1f}-{lo + width:4.1f} s", EUROC_REFERENCE_S, est)
            errs.append((width, est.ok, err, est.offset_s))
    sub = window(obs, t0, 6.0, 30.0)
    row("euroc V1_01  6.0-30.0 s", EUROC_REFERENCE_S,
        calibrate_time_offset(sub, seq.imu, c.T_B_C[:3, :3], line_delay_s=0.0, config=cfg))
    # the same camera rotations against the ground truth's orientation instead of the gyro
    for lo, hi in ((10, 15), (15, 20), (25, 30), (6, 30)):
        est = calibrate_time_offset(window(obs, t0, lo, hi), gt_gyro, c.T_B_C[:3, :3], line_delay_s=0.0, config=cfg)
        row(f"euroc camera vs ground truth {lo}-{hi} s", EUROC_REFERENCE_S, est)
    for width in (5.0, 2.0):
        e = np.array([x[3] for x in errs if x[0] == width and x[1]]) * 1e3
        if e.size:
            print(f"  euroc {width:.0f} s windows, ok ones: n={e.size}, offset median {np.median(e):.3f} ms, "
                  f"mean {e.mean():.3f} ms, range {e.min():.2f} .. {e.max():.2f} ms (reference 3.69 ms)")


def sim_path(data: Path, profile, seed, offset_ms, mode="features", duration=10.0):
    from gtsam_rsvio.simulation import SimConfig, parse_effects, simulate, write_sequence

    tag = "img_" if mode == "images" else ""
    out = data / f"{tag}{profile}_s{seed}_o{offset_ms}"
    if not (out / "mav0").exists():
        res = simulate(SimConfig(profile=profile, duration_s=duration, seed=seed, mode=mode,
                                 effects=parse_effects([f"time_offset={offset_ms / 1000}"])))
        write_sequence(res, out)
    return out


def sim_cases(cfg, data: Path, seeds, profiles=PROFILES, offsets=OFFSETS_MS, window_s=5.0):
    import yaml

    from gtsam_rsvio.datasets.detect import load_sequence

    stats = {}
    for profile in profiles:
        for seed in seeds:
            for o in offsets:
                path = sim_path(data, profile, seed, o)
                seq = load_sequence(path, "auto", None)
                truth = yaml.safe_load(open(path / "truth.yaml"))
                true_s, l_true = truth["time_offset_s_true"], truth["line_delay_s_true"]
                c = seq.calibration
                obs = list(seq.iter_features())
                sub = window(obs, obs[0].t_ns, 0.0, window_s)
                for known in (True, False):
                    est = calibrate_time_offset(sub, seq.imu, c.T_B_C[:3, :3],
                                                line_delay_s=l_true if known else None,
                                                image_height=c.camera.height, config=cfg)
                    err = est.offset_for_line_delay(l_true) - true_s
                    tag = "l known" if known else f"l unknown, raw err {(est.offset_s - true_s) * 1e3:+.2f}"
                    row(f"{profile} s{seed} ({tag})", true_s, est, err)
                    stats.setdefault((profile, known), []).append((err, est.ok, est.std_s, est.offset_s - true_s))
    print("\nsummary (error after offset_for_line_delay(true l); ok verdicts only; 'raw': the first-row "
          "offset with the estimated line delay):")
    print(f"{'profile':10s} {'line delay':10s} {'n ok/all':>9s} {'mean ms':>8s} {'sd ms':>7s} {'max|e| ms':>9s} "
          f"{'median std ms':>13s} {'raw max|e| ms':>13s}")
    for (profile, known), v in stats.items():
        e = np.array([x[0] for x in v if x[1]]) * 1e3
        s = np.array([x[2] for x in v if x[1]]) * 1e3
        raw = np.array([x[3] for x in v if x[1]]) * 1e3
        n = f"{e.size}/{len(v)}"
        if e.size:
            print(f"{profile:10s} {'known' if known else 'unknown':10s} {n:>9s} {e.mean():8.3f} {e.std():7.3f} "
                  f"{np.abs(e).max():9.3f} {np.median(s):13.3f} {np.abs(raw).max():13.3f}")
        else:
            print(f"{profile:10s} {'known' if known else 'unknown':10s} {n:>9s}")


def image_cases(cfg, data: Path, seeds=(1,), profiles=("medium-1", "fast-1", "slow-1"), offsets=OFFSETS_MS):
    import yaml

    from gtsam_rsvio.datasets.detect import load_sequence
    from gtsam_rsvio.frontend.tracker import with_tracks

    for profile in profiles:
        for seed in seeds:
            for o in offsets:
                path = sim_path(data, profile, seed, o, mode="images", duration=6.0)
                seq = with_tracks(load_sequence(path, "auto", None), None, gyro_prediction=True)
                truth = yaml.safe_load(open(path / "truth.yaml"))
                true_s, l_true = truth["time_offset_s_true"], truth["line_delay_s_true"]
                c = seq.calibration
                t0 = seq.frame_times_ns()[0]
                sub = []
                for f in seq.iter_features():
                    if f.t_ns - t0 >= 5e9:
                        break
                    sub.append(f)
                est = calibrate_time_offset(sub, seq.imu, c.T_B_C[:3, :3], line_delay_s=l_true,
                                            image_height=c.camera.height, config=cfg)
                row(f"images {profile} s{seed}", true_s, est)


def phone_cases(cfg):
    import cv2

    from gtsam_rsvio.camera.models import PinholeCamera
    from gtsam_rsvio.datasets.phone import load_gyro_frames
    from gtsam_rsvio.datasets.sequence import ImuSamples
    from gtsam_rsvio.diagnose.gyro_readout import readout_from_clip
    from gtsam_rsvio.frontend import FrontendConfig

    root = SHARED / "rs-phone-gyro-frames"
    if not root.exists():
        print(f"phone: {root} not found, skipped")
        return
    # the tracking of benchmarks/rs_phone.py (gyro_frames_case): its intrinsics, the dashboard masked
    clip = load_gyro_frames(root)
    clip.camera = PinholeCamera(573.8534, 575.0448, 406.0101, 309.0112, width=800, height=600)
    mask = np.full((600, 800), 255, np.uint8)
    mask[430:] = 0
    mpath = Path("/tmp") / "gtsam_rsvio_gyro_frames_mask.png"
    cv2.imwrite(str(mpath), mask)
    fit, obs = readout_from_clip(clip, FrontendConfig(max_features=300, mask_path=str(mpath)))
    imu = ImuSamples(clip.gyro_t_ns, clip.gyro_rad_s, np.zeros_like(clip.gyro_rad_s))
    # no extrinsic is given: the camera-to-gyro rotation of the readout fit
    for name, l in (("readout fit's line delay", fit.line_delay_s), ("line delay unknown", None)):
        est = calibrate_time_offset(obs, imu, fit.R_G_C, line_delay_s=l, image_height=600, config=cfg)
        if l is None:
            name += f", raw {est.offset_s * 1e3:+.2f} ms at {est.line_delay_s * 600 * 1e3:.1f} ms readout"
        row(f"phone car clip, {name}", fit.time_offset_s, est, est.offset_for_line_delay(fit.line_delay_s)
            - fit.time_offset_s)
    print(f"  reference: readout fit (rs_phone) offset {fit.time_offset_s * 1e3:.2f} +- "
          f"{fit.time_offset_se_s * 1e3:.2f} ms, readout {fit.readout_s * 1e3:.2f} ms (no ground truth); the "
          f"error column converts to its line delay (offset_for_line_delay)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default="euroc,sim,images,phone")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--profiles", nargs="+", default=list(PROFILES))
    ap.add_argument("--data", type=Path, default=Path("/tmp/toff"))
    ap.add_argument("--window-s", type=float, default=5.0, help="simulated: seconds used from the start")
    ap.add_argument("--json", default=None, help="also write every row here")
    a = ap.parse_args(argv)
    cfg = TimeOffsetConfig()
    print(cfg)
    print(HEADER)
    groups = a.only.split(",")
    if "euroc" in groups:
        euroc_cases(cfg)
    if "sim" in groups:
        sim_cases(cfg, a.data, a.seeds, a.profiles, window_s=a.window_s)
    if "images" in groups:
        image_cases(cfg, a.data)
    if "phone" in groups:
        phone_cases(cfg)
    if a.json:
        import json

        Path(a.json).write_text(json.dumps(ROWS, indent=1, default=str))


if __name__ == "__main__":
    t = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - t:.0f} s")
